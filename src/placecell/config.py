"""The typed run configuration: YAML file, then dotted command-line overrides, checked before any work.

Every section forbids unknown keys, so a typo (``train.epochs`` spelled ``train.epoch``) fails at
once with a message that names the key and where it came from, instead of silently training with
a default. Defaults are the paper's (batch 64, embedding 512, decimation 20, normalisation on);
``configs/lite.yaml`` and ``configs/demo.yaml`` shrink them for CPUs.

>>> cfg = load_config(None, ["train.epochs=3", "model.embedding_dim=256"])
>>> cfg.train.epochs, cfg.model.embedding_dim, cfg.train.batch_size
(3, 256, 64)
>>> load_config(None, ["train.epoch=3"])  # doctest: +ELLIPSIS
Traceback (most recent call last):
...
placecell.config.ConfigError: override 'train.epoch=3': train.epoch: unknown key...
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from placecell.augment import AugmentConfig
from placecell.data.record import DataError
from placecell.losses import LossConfig
from placecell.models import ModelConfig
from placecell.training.objectives import ContrastiveConfig


class ConfigError(DataError):
    """A config file or override that cannot be used; names the source and the key."""


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)


class DataConfig(_Section):
    """Which dataset and which protocol (SPEC §4)."""

    dataroot: Path = Path("worlds/small/nuscenes")
    protocol: Literal["paper", "lcpr", "holdout"] = "paper"
    split_unit: Literal["keyframe", "scene"] = "keyframe"
    cell_size: float = Field(1.0, gt=0, description="grid cell size h in metres")
    holdout_map: str | None = None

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
    workers: int = Field(2, ge=0, description="DataLoader worker processes (0 = in the main process)")
    seed: int = 0
    device: Literal["auto", "cpu", "cuda"] = "auto"
    threads: int | None = Field(None, ge=1, description="torch CPU threads (None = torch's default)")
    deterministic: bool = True
    val_every: int = Field(1, ge=0, description="validate every N epochs (0 = never)")
    log_every: int = Field(50, ge=1, description="log and TensorBoard scalars every N steps")
    checkpoint_every: int | None = Field(None, ge=1, description="also write last.pt every N steps")
    max_steps: int | None = Field(
        None, ge=1, description="stop after this many steps in total; the schedule still spans all epochs"
    )
    objective: Literal["classification", "contrastive"] = Field(
        "classification", description="masked cross-entropy over cells (paper) or triplet loss (contrastive section)"
    )
    precision: Literal["fp32", "bf16"] = Field("fp32", description="bf16: autocast the model's forward pass")
    fused: bool = Field(True, description="adam/adamw: torch's fused kernel where the device has one")
    head: Literal["full", "sampled"] = Field(
        "full", description="classification: the dense decoder in the model (full) or a Partial FC head whose "
        "class rows are sharded over the torchrun ranks, sampled per step and updated lazily (sampled)")
    sample_rate: float = Field(0.1, gt=0, le=1, description="head=sampled: fraction of each shard's negative "
                               "rows sampled per step (the batch's positives are always in)")
    hard_negatives: bool = Field(False, description="head=sampled: always sample the ring of cells just outside "
                                 "the mask radius (loss.neighbour_radius + 1)")
    extra_classes: int = Field(0, ge=0, description="head=sampled, scale tests only: pad the head with this many "
                               "synthetic distractor cells on a virtual map without scans (no evaluation sees them)")
    snapshot_every: int | None = Field(None, ge=1, description="every N steps and at the end write "
                                       "checkpoints/step-<NNNNNNN>.pt and a line of snapshots.jsonl")
    max_minutes: float | None = Field(None, gt=0, description="stop when the training loop's own time (steps and "
                                      "data, not validation; carried through resumes) reaches this many minutes")


class EvalConfig(_Section):
    """Retrieval evaluation (SPEC §5) and the validation run during training."""

    radii: list[float] = Field(default_factory=lambda: [2.0, 5.0, 9.0, 18.0, 25.0])
    ks: list[int] = Field(default_factory=lambda: [1, 5, 10])
    decimation_seed: int = 0
    batch_size: int = Field(64, ge=1)
    distance: Literal["cell", "pose"] = "cell"
    percent_of: Literal["classes", "database", "queries"] = "classes"


class RunConfig(_Section):
    """Where results go: ``<runs_dir>/<name>-<timestamp>/``."""

    runs_dir: Path = Path("runs")
    name: str = Field("train", pattern=r"^[A-Za-z0-9_.-]+$")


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
        if self.train.head == "full" and self.train.extra_classes:
            raise ValueError(f"train.extra_classes={self.train.extra_classes} pads the sampled head only; "
                             "set train.head=sampled (or train.extra_classes=0)")
        if self.train.objective != "contrastive":
            return self
        if self.train.head == "sampled":
            raise ValueError("train.head=sampled is a class head, which train.objective=contrastive does not have; "
                             "use train.objective=classification or train.head=full")
        k = self.contrastive.scans_per_place
        if self.train.batch_size % k:
            raise ValueError(f"train.batch_size ({self.train.batch_size}) must be a multiple of "
                             f"contrastive.scans_per_place ({k}): a batch is P places × K scans")
        if self.model.head != "linear":
            raise ValueError(f"model.head={self.model.head} is a class decoder, which train.objective=contrastive "
                             "does not have; leave model.head at linear")
        return self


def load_config(path: Path | str | None = None, overrides: Sequence[str] = ()) -> Config:
    """Config from a YAML file (or the defaults) plus ``key.sub=value`` overrides (YAML scalars).

    Raises :class:`ConfigError` naming the file or the override and the offending key.
    """
    raw: dict[str, Any] = {}
    source = "defaults"
    if path is not None:
        path = Path(path)
        source = str(path)
        raw = _read_yaml(path)
        _validate(raw, source)
    for item in overrides:
        key, value = _parse_override(item)
        _set_dotted(raw, key, value, item)
    if overrides:
        return _validate(raw, f"{source} with overrides", list(overrides))
    return _validate(raw, source)


def config_from_dict(raw: dict[str, Any], source: str = "config") -> Config:
    """Validate a plain dict (e.g. the config stored in a checkpoint)."""
    return _validate(raw, source)


def dump(cfg: Config) -> str:
    """The config as YAML that :func:`load_config` reads back to an equal config."""
    return yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False, allow_unicode=True)


def _read_yaml(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise ConfigError(path, "config file not found", "pass an existing file, e.g. configs/lite.yaml")
    try:
        raw = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise ConfigError(path, f"not valid YAML: {exc}".replace("\n", " "), "fix the syntax") from None
    if raw is None:
        return {}
    if not isinstance(raw, dict):
        raise ConfigError(path, f"the top level must be a mapping of sections, got {type(raw).__name__}")
    return raw


def _parse_override(item: str) -> tuple[str, Any]:
    key, sep, text = item.partition("=")
    key = key.strip()
    if not sep or not key or any(not part for part in key.split(".")):
        raise ConfigError(
            f"override {item!r}", "expected KEY.SUB=VALUE", "e.g. train.epochs=3 model.embedding_dim=256"
        )
    try:
        value = yaml.safe_load(text) if text.strip() else None
    except yaml.YAMLError:
        value = text  # not a YAML scalar: keep the text, the schema decides whether it fits
    return key, value


def _set_dotted(raw: dict[str, Any], key: str, value: Any, item: str) -> None:
    node = raw
    parts = key.split(".")
    for i, part in enumerate(parts[:-1]):
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            where = ".".join(parts[: i + 1])
            raise ConfigError(f"override {item!r}", f"{where} is a value, not a section")
        node = child
    node[parts[-1]] = value


def _validate(raw: dict[str, Any], source: str, overrides: list[str] | None = None) -> Config:
    try:
        return Config.model_validate(raw)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = ".".join(str(p) for p in err["loc"])
        if overrides:  # name the override that set the bad key, when one did
            source = next((f"override {o!r}" for o in overrides if _same_branch(o.partition("=")[0], loc)), source)
        if err["type"] == "extra_forbidden":
            problem = f"{loc}: unknown key"
        elif not loc:  # a rule across sections: its message names the keys
            problem = str(err["msg"]).removeprefix("Value error, ")
        else:
            problem = f"{loc}: {err['msg']} (got {err.get('input')!r})"
        more = len(exc.errors()) - 1
        if more:
            problem += f" (and {more} more problem{'s' if more > 1 else ''})"
        raise ConfigError(source, problem, "`placecell dump-config` lists every key with its default") from None


def _same_branch(key: str, loc: str) -> bool:
    return key == loc or key.startswith(loc + ".") or loc.startswith(key + ".")
