"""The sections of the run configuration, one pydantic model each, and the whole :class:`Config`.

Every section forbids unknown keys, so a typo fails at once with the key's name instead of
silently training with a default. Defaults are the paper's (batch 64, embedding 512, decimation
20, normalisation on); the ``lite`` and ``demo`` presets shrink them for CPUs.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from placecell.config.model import ModelConfig


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)


class AugmentConfig(BaseModel):
    """Augmentation settings; defaults are the paper's
    (decimation 20) plus mild yaw/jitter/dropout."""

    model_config = ConfigDict(extra="forbid")

    decimation: int = Field(
        default=20, ge=1, description="keep 1/k of the points (paper: 1, 5, 10, 20)"
    )
    yaw: bool = Field(default=True, description="random rotation about z (training only)")
    jitter_sigma: float = Field(default=0.02, ge=0, description="Gaussian xyz jitter σ, metres")
    jitter_clip: float = Field(default=0.05, ge=0, description="jitter clipped to ±clip metres")
    dropout: float = Field(default=0.1, ge=0, lt=1, description="drop up to this fraction more")
    num_points: int | None = Field(
        default=None, ge=1, description="points per sample; None: nominal // k"
    )
    nominal_points: int = Field(
        default=32768, ge=1, description="nominal sweep size (HDL-32E ≈ 34k)"
    )

    @property
    def points_per_sample(self) -> int:
        """Rows per batched sample: ``num_points`` or ``nominal_points // decimation``."""
        return self.num_points or max(1, self.nominal_points // self.decimation)


class LevelConfig(BaseModel):
    """One coarser level of cells (``loss.levels``): its own decoder on the shared embedding."""

    model_config = ConfigDict(extra="forbid")

    cell_size: float = Field(gt=0, description="metres; a whole multiple of data.cell_size")
    weight: float = Field(1.0, ge=0, description="its cross-entropy's weight in the sum")
    neighbour_radius: int = Field(1, ge=0, description="its mask radius, in its own cells")


class LossConfig(BaseModel):
    """Loss settings; the margin type follows ``model.head``
    (see :func:`placecell.losses.build_loss`)."""

    model_config = ConfigDict(extra="forbid")

    targets: Literal["mask", "soft"] = Field(
        "mask",
        description="mask: neighbour cells at -inf (the paper); soft: the target mass spread "
        "over nearby cells by a Gaussian of their distance (sigma)",
    )
    sigma: float = Field(1.0, gt=0, description="targets=soft: the Gaussian's sigma, metres")
    levels: list[LevelConfig] = Field(
        default_factory=list,
        description="coarser cells trained beside the data.cell_size ones, e.g. "
        "[{cell_size: 4, weight: 0.5}, {cell_size: 16, weight: 0.25}]",
    )

    neighbour_radius: int = Field(
        default=1, ge=0, description="mask classes within r cells (1: 8 cells)"
    )
    scale: float = Field(default=64.0, gt=0, description="logit scale s for CosFace / ArcFace")
    margin: float | None = Field(
        default=None, ge=0, description="m; None: 0.4 CosFace, 0.5 ArcFace"
    )


class ContrastiveConfig(BaseModel):
    """Triplet settings (``train.objective=contrastive``); defaults:
    MinkLoc3D's margin, 10 m / 25 m."""

    model_config = ConfigDict(extra="forbid")

    positive_radius: float = Field(
        10.0, gt=0, description="same map and within this many metres: a positive"
    )
    negative_radius: float = Field(
        25.0, gt=0, description="another map or beyond this many metres: a negative"
    )
    margin: float = Field(0.2, gt=0, description="triplet margin on Euclidean embedding distances")
    scans_per_place: int = Field(
        2, ge=2, description="K scans per place in a batch (batch = P places × K)"
    )

    @model_validator(mode="after")
    def _check(self) -> ContrastiveConfig:
        if self.negative_radius < self.positive_radius:
            raise ValueError(
                f"negative_radius ({self.negative_radius}) must be at least positive_radius "
                f"({self.positive_radius})"
            )
        return self


class DataConfig(_Section):
    """Which dataset and which protocol."""

    dataroot: Path = Path("worlds/small/nuscenes")
    protocol: Literal["paper", "lcpr", "autoplace", "holdout"] = "paper"
    split_unit: Literal["keyframe", "scene"] = "keyframe"
    cell_size: float = Field(1.0, gt=0, description="grid cell size h in metres")
    holdout_map: str | None = None
    train_sweeps: int = Field(
        0,
        ge=0,
        le=9,
        description="nuScenes: also train on this many 20 Hz sweeps before each training "
        "keyframe, each labelled by its own pose (database and queries stay keyframes)",
    )

    @model_validator(mode="after")
    def _holdout_needs_map(self) -> DataConfig:
        if self.protocol == "holdout" and not self.holdout_map:
            raise ValueError("protocol 'holdout' needs data.holdout_map (the map to hold out)")
        return self


class TrainConfig(_Section):
    """Optimisation and the training loop."""

    epochs: int = Field(100, ge=1)
    batch_size: int = Field(64, ge=2, description="per process; BatchNorm needs at least 2")
    lr: float = Field(1e-3, gt=0)
    weight_decay: float = Field(1e-4, ge=0)
    optimizer: Literal["adam", "adamw", "sgd"] = "adam"
    momentum: float = Field(0.9, ge=0, description="sgd only")
    scheduler: Literal["cosine", "step", "none"] = "cosine"
    warmup: int = Field(0, ge=0, description="linear warm-up steps before the schedule")
    step_epochs: int = Field(30, ge=1, description="step scheduler: epochs between decays")
    gamma: float = Field(0.1, gt=0, description="step scheduler: decay factor")
    workers: int = Field(
        2, ge=0, description="DataLoader worker processes (0 = in the main process)"
    )
    seed: int = 0
    device: Literal["auto", "cpu", "cuda"] = "auto"
    threads: int | None = Field(
        None, ge=1, description="torch CPU threads (None = torch's default)"
    )
    deterministic: bool = True
    val_every: int = Field(1, ge=0, description="validate every N epochs (0 = never)")
    log_every: int = Field(50, ge=1, description="log and TensorBoard scalars every N steps")
    checkpoint_every: int | None = Field(None, ge=1, description="also write last.pt every N steps")
    max_steps: int | None = Field(
        None,
        ge=0,
        description="stop after this many steps in total; the schedule still spans all epochs "
        "(0: save the untrained model as last.pt and stop, the baseline training has to beat)",
    )
    batchnorm: Literal["batch", "frozen"] = Field(
        "batch",
        description="batch: BatchNorm normalises with batch statistics and tracks running ones "
        "(the paper); frozen: every BatchNorm of the encoder keeps its initial statistics (mean 0, "
        "var 1) and only its affine γ, β train; the embedding neck (model.neck) keeps tracking",
    )
    trainable: Literal["all", "embedding"] = Field(
        "all",
        description="all: every weight trains (the paper); embedding: only the encoder's last "
        "linear layer and the decoders train, on the encoder's initial (random) features with "
        "its BatchNorms at their initial statistics (the embedding neck keeps tracking)",
    )
    objective: Literal["classification", "contrastive"] = Field(
        "classification",
        description="masked cross-entropy over cells (paper) or triplet loss (contrastive section)",
    )
    precision: Literal["fp32", "bf16"] = Field(
        "fp32", description="bf16: autocast the model's forward pass"
    )
    fused: bool = Field(
        True, description="adam/adamw: torch's fused kernel where the device has one"
    )
    head_lr: float | None = Field(
        None, gt=0, description="the class decoders' learning rate (None: train.lr)"
    )
    head_weight_decay: float | None = Field(
        None, ge=0, description="the class decoders' weight decay (None: train.weight_decay)"
    )
    head_optimizer: Literal["same", "sgd"] = Field(
        "same",
        description="same: the decoders in train.optimizer; sgd: their own SGD with "
        "train.momentum, as face recognition trains its classifier",
    )
    head: Literal["full", "sampled"] = Field(
        "full",
        description="classification: the dense decoder in the model (full) or a Partial FC head "
        "whose class rows are sharded over the torchrun ranks, "
        "sampled per step and updated lazily (sampled)",
    )
    sample_rate: float = Field(
        0.1,
        gt=0,
        le=1,
        description="head=sampled: fraction of each shard's negative "
        "rows sampled per step (the batch's positives are always in)",
    )
    hard_negatives: bool = Field(
        False,
        description="head=sampled: always sample the ring of cells just outside "
        "the mask radius (loss.neighbour_radius + 1)",
    )
    extra_classes: int = Field(
        0,
        ge=0,
        description="head=sampled, scale tests only: pad the head with this many "
        "synthetic distractor cells on a virtual map without scans (no evaluation sees them)",
    )
    snapshot_every: int | None = Field(
        None,
        ge=1,
        description="at step 0, every N steps and at the end write "
        "checkpoints/step-<NNNNNNN>.pt and a line of snapshots.jsonl",
    )
    max_minutes: float | None = Field(
        None,
        gt=0,
        description="stop when the training loop's own time (steps and "
        "data, not validation; carried through resumes) reaches this many minutes",
    )

    @property
    def has_decoder(self) -> bool:
        """Whether the model carries the dense class decoder: classification with the full head.

        The sampled head keeps its class rows outside the model, and contrastive training has none.
        """
        return self.objective == "classification" and self.head == "full"


class EvalConfig(_Section):
    """Retrieval evaluation and the validation run during training."""

    radii: list[float] = Field(default_factory=lambda: [2.0, 5.0, 9.0, 18.0, 25.0])
    ks: list[int] = Field(default_factory=lambda: [1, 5, 10])
    decimation_seed: int = 0
    batch_size: int = Field(64, ge=1)
    distance: Literal["cell", "pose"] = Field(
        "cell",
        description="cell: the retrieved cell's centre (the paper); pose: the exact pose "
        "(the default under data.protocol=autoplace)",
    )
    percent_of: Literal["classes", "database", "queries"] = "classes"


class RunConfig(_Section):
    """Where results go: ``<runs_dir>/<name>-<timestamp>/``. The name is a plain file name;
    ``+`` is allowed for the learning study's combined recipes (``head+levels``)."""

    runs_dir: Path = Path("runs")
    name: str = Field("train", pattern=r"^[A-Za-z0-9_.+-]+$")


class Config(_Section):
    """The whole resolved configuration of a run."""

    data: DataConfig = Field(default_factory=DataConfig)
    model: ModelConfig = Field(default_factory=ModelConfig)
    augment: AugmentConfig = Field(default_factory=AugmentConfig)
    loss: LossConfig = Field(default_factory=LossConfig)
    contrastive: ContrastiveConfig = Field(default_factory=ContrastiveConfig)
    train: TrainConfig = Field(default_factory=TrainConfig)
    eval: EvalConfig = Field(default_factory=EvalConfig)
    run: RunConfig = Field(default_factory=RunConfig)

    @model_validator(mode="after")
    def _sections_fit(self) -> Config:
        if self.data.protocol == "autoplace" and "distance" not in self.eval.model_fields_set:
            # AutoPlace scores by exact pose: its queries have no cell of their own to share
            self.eval.distance = "pose"
        for level in self.loss.levels:
            ratio = level.cell_size / self.data.cell_size
            if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 2:
                raise ValueError(
                    f"loss.levels cell_size {level.cell_size} must be a whole multiple (2x or "
                    f"more) of data.cell_size {self.data.cell_size}, so that each cell lies in "
                    "one coarser cell"
                )
        if self.train.head == "sampled" and self.loss.targets == "soft":
            raise ValueError(
                "loss.targets=soft needs the dense head (train.head=full); the sampled head "
                "keeps the mask"
            )
        if self.train.head == "full" and self.train.extra_classes:
            raise ValueError(
                f"train.extra_classes={self.train.extra_classes} pads the sampled head only; "
                "set train.head=sampled (or train.extra_classes=0)"
            )
        if self.train.objective != "contrastive":
            return self
        if self.train.head == "sampled":
            raise ValueError(
                "train.head=sampled is a class head, which train.objective=contrastive does not "
                "have; use train.objective=classification or train.head=full"
            )
        k = self.contrastive.scans_per_place
        if self.train.batch_size % k:
            raise ValueError(
                f"train.batch_size ({self.train.batch_size}) must be a multiple of "
                f"contrastive.scans_per_place ({k}): a batch is P places × K scans"
            )
        if self.model.head != "linear":
            raise ValueError(
                f"model.head={self.model.head} is a class decoder, which "
                "train.objective=contrastive does not have; leave model.head at linear"
            )
        return self
