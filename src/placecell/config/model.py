"""Typed model settings, with the paper's backbone as the default and a small ``lite`` preset.

Fields left ``None`` are filled from the preset by :meth:`ModelConfig.resolved`, so a dumped
config shows what the user chose and the run folder can store what was built.

Why these numbers (paper preset):

* Widths are the standard PointNet++ SSG classifier ([64,64,128] / [128,128,256] /
  [256,512,1024], then FC 1024→512→256). With an embedding FC 256→D and a linear decoder
  D→17,061 this gives 1.8 M / 10.3 M / 19.2 M / 36.9 M / 72.4 M parameters at D = 16 / 512 /
  1024 / 2048 / 4096 — every count of the paper's appendix table (whose "4192" must be 4096).
* Radii are metres. On a 32-beam sweep decimated to ~1,640 points, farthest-point centroids lie
  ~1.2 m apart at level 1 (512 of them) and ~4 m apart at level 2 (128); r = 4 m and 12 m make the
  *median* ball hold about as many points as the neighbour count, as r = 0.2 / 0.4 do for
  1,024-point unit-sphere objects in the original. Near the sensor balls overflow (the first K in
  random point order are kept, a random subset); far away they hold few points (padded).
* The group-all level's ``radius`` is only the scale that divides its coordinates (70 m, the
  sensor's range), so every level's MLP sees coordinates of order one.

``encoder: range_image`` swaps the PointNet++ backbone for the OverlapTransformer-style
:class:`~placecell.models.range_image.RangeImageEncoder` (settings in ``range_image``); the
embedding size, normalisation and decoder stay as configured, so either encoder trains with
either objective. The preset still gives the embedding size; ``levels``/``fc_widths``/``dropout``/
``use_intensity`` are PointNet++ settings and do not apply to it.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class SetAbstractionConfig(BaseModel):
    """One set-abstraction level: sample ``centroids`` by FPS,
    group ``neighbours`` within ``radius``."""

    model_config = ConfigDict(extra="forbid")

    centroids: int | None = Field(
        description="FPS centroids; None groups all points (the last level)"
    )
    radius: float = Field(gt=0, description="ball radius in metres (group-all: coordinate scale)")
    neighbours: int | None = Field(default=None, ge=1, description="points kept per ball")
    widths: list[int] = Field(min_length=1, description="shared-MLP output widths")

    @model_validator(mode="after")
    def _check(self) -> SetAbstractionConfig:
        if (self.centroids is None) != (self.neighbours is None):
            raise ValueError("set centroids and neighbours together (both None = group all points)")
        if self.centroids is not None and self.centroids < 1:
            raise ValueError(f"centroids must be >= 1, got {self.centroids}")
        if min(self.widths) < 1:
            raise ValueError(f"MLP widths must be positive, got {self.widths}")
        return self

    @property
    def group_all(self) -> bool:
        return self.centroids is None


def _sa(
    centroids: int | None, radius: float, neighbours: int | None, widths: list[int]
) -> SetAbstractionConfig:
    return SetAbstractionConfig(
        centroids=centroids, radius=radius, neighbours=neighbours, widths=widths
    )


PRESETS: dict[str, dict] = {
    "paper": {
        "embedding_dim": 512,
        "levels": [
            _sa(512, 4.0, 32, [64, 64, 128]),
            _sa(128, 12.0, 64, [128, 128, 256]),
            _sa(None, 70.0, None, [256, 512, 1024]),
        ],
        "fc_widths": [512, 256],
    },
    "lite": {
        "embedding_dim": 256,
        "levels": [
            _sa(256, 4.0, 16, [32, 32, 64]),
            _sa(64, 12.0, 32, [64, 64, 128]),
            _sa(None, 70.0, None, [128, 256, 512]),
        ],
        "fc_widths": [256],
    },
}


class RangeImageConfig(BaseModel):
    """The range-image encoder: projection of the sweep (HDL-32E by default) and network widths."""

    model_config = ConfigDict(extra="forbid")

    rows: int = Field(default=32, ge=1, description="image rows = beams (HDL-32E: 32)")
    cols: int = Field(default=1056, ge=1, description="azimuth columns")
    fov_up: float = Field(default=10.67, description="elevation of the top row, degrees")
    fov_down: float = Field(default=-30.67, description="elevation of the bottom row, degrees")
    channels: list[int] = Field(
        default_factory=lambda: [16, 32, 64, 128, 128],
        min_length=1,
        description="stride-2 conv blocks down the rows",
    )
    feature_dim: int = Field(default=256, ge=1, description="column feature width")
    transformer_layers: int = Field(default=1, ge=0, description="column-mixing transformer layers")
    heads: int = Field(default=4, ge=1, description="attention heads (must divide feature_dim)")
    pooling: Literal["gem", "netvlad"] = "gem"
    clusters: int = Field(default=16, ge=1, description="NetVLAD clusters")
    range_scale: float = Field(default=80.0, gt=0, description="metres per unit of network input")

    @model_validator(mode="after")
    def _check(self) -> RangeImageConfig:
        if self.fov_up <= self.fov_down:
            raise ValueError(f"fov_up ({self.fov_up}) must be above fov_down ({self.fov_down})")
        if self.feature_dim % self.heads:
            raise ValueError(f"heads ({self.heads}) must divide feature_dim ({self.feature_dim})")
        if min(self.channels) < 1:
            raise ValueError(f"channels must be positive, got {self.channels}")
        return self


class ModelConfig(BaseModel):
    """Encoder, embedding and decoder settings;
    defaults are the paper's best model (512-d, L2 on)."""

    model_config = ConfigDict(extra="forbid")

    preset: Literal["paper", "lite"] = "paper"
    encoder: Literal["pointnet2", "range_image"] = Field(
        default="pointnet2",
        description="PointNet++ on points (paper) or a range-image CNN/transformer",
    )
    embedding_dim: int | None = Field(
        default=None, ge=1, description="None: the preset's (512 / 256)"
    )
    normalize: bool = Field(default=True, description="L2-normalise the embedding (paper's best)")
    neck: Literal["none", "batchnorm"] = Field(
        default="none",
        description="batchnorm: standardise each embedding channel (BatchNorm without γ, β) "
        "before the L2 normalisation and the decoder",
    )
    use_intensity: bool = Field(default=False, description="feed column 3 (intensity) as a feature")
    intensity_scale: float = Field(default=1.0 / 255.0, gt=0, description="intensity multiplier")
    head: Literal["linear", "cosface", "arcface"] = Field(
        default="linear", description="linear decoder (paper) or cosine decoder for margin losses"
    )
    levels: list[SetAbstractionConfig] | None = Field(
        default=None, description="None: the preset's"
    )
    fc_widths: list[int] | None = Field(default=None, description="FC layers before the embedding")
    dropout: float = Field(default=0.4, ge=0, lt=1, description="dropout after each FC layer")
    range_image: RangeImageConfig = Field(
        default_factory=RangeImageConfig, description="encoder: range_image"
    )

    @model_validator(mode="after")
    def _check(self) -> ModelConfig:
        if self.levels is not None:
            if not self.levels or not self.levels[-1].group_all:
                raise ValueError(
                    "the last set-abstraction level must group all points (centroids: null)"
                )
            if any(lv.group_all for lv in self.levels[:-1]):
                raise ValueError("only the last set-abstraction level may group all points")
        if self.fc_widths is not None and any(w < 1 for w in self.fc_widths):
            raise ValueError(f"fc_widths must be positive, got {self.fc_widths}")
        if self.encoder == "range_image" and self.use_intensity:
            raise ValueError(
                "use_intensity is a PointNet++ input feature; "
                "the range-image encoder sees ranges only"
            )
        return self

    def resolved(self) -> ModelConfig:
        """A copy with every ``None`` field filled from the preset."""
        preset = PRESETS[self.preset]
        return self.model_copy(
            update={
                "embedding_dim": self.embedding_dim or preset["embedding_dim"],
                "levels": [lv.model_copy(deep=True) for lv in (self.levels or preset["levels"])],
                "fc_widths": list(
                    self.fc_widths if self.fc_widths is not None else preset["fc_widths"]
                ),
            }
        )

    @property
    def in_features(self) -> int:
        """Per-point feature channels besides xyz."""
        return 1 if self.use_intensity else 0
