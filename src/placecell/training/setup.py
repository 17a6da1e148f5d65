"""Setting up a training run: the labelled training scans, the objective's batches, the run folder.

Split out of :mod:`placecell.training.loop` so that the loop module holds the loop.
"""

from __future__ import annotations

import os
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch

from placecell.config import Config, TrainConfig, dump
from placecell.data import open_dataset
from placecell.data.base import Dataset, ProblemLog, problem_summary
from placecell.errors import ConfigError, DataError
from placecell.evaluation.retrieval import EmbedSettings, quick_recall
from placecell.places.labels import ClassSpace
from placecell.places.protocols import Split, make_split
from placecell.places.sweeps import training_sweeps
from placecell.runs import RunDir, atomic_write_text, create_run, find_run
from placecell.training import distributed
from placecell.training.data import TrainScans
from placecell.training.levels import build_levels, class_loss
from placecell.training.objectives import ClassificationObjective, ContrastiveObjective, Objective
from placecell.training.sampled_head import build_partial_fc


def prepare_data(cfg: Config) -> tuple[Any, Any, list, np.ndarray, dict[str, Any]]:
    """Dataset, split and the labelled training scans (keyframes, then ``data.train_sweeps``
    sweeps of each, :mod:`placecell.places.sweeps`); scans that failed the listing check are
    left out and reported."""
    per_key = cfg.data.train_sweeps
    dataset = open_dataset(cfg.data.dataroot, sweeps=per_key > 0)
    try:
        split = make_split(
            dataset.records,
            cfg.data.protocol,
            cfg.data.cell_size,
            cfg.data.split_unit,
            cfg.data.holdout_map,
        )
    except ValueError as exc:
        raise ConfigError(
            cfg.data.dataroot,
            f"cannot make the {cfg.data.protocol} split: {exc}",
            "check the data section of the config",
        ) from None
    bad = {p.token: p for p in dataset.problems.problems + dataset.sweep_problems.problems}
    train_records = split.train_records()
    records = [r for r in train_records if r.token not in bad]
    skipped = [bad[r.token] for r in train_records if r.token in bad]
    if not records:
        raise DataError(
            dataset.root,
            f"the {cfg.data.protocol} split has no usable training scans "
            f"({len(train_records)} listed, {len(skipped)} with file problems)",
            "check the dataset (`placecell stats`) and data.protocol / data.holdout_map",
        )
    labels = split.classes.class_ids(records)
    sweeps: dict[str, Any] = {}
    if per_key:
        if not dataset.sweeps:
            raise ConfigError(
                "data.train_sweeps",
                f"{per_key} sweeps per keyframe asked for, but {dataset.root} lists no sweeps",
                "write them (`placecell simulate --sweeps N`, or the nuScenes sweeps archive) "
                "or set data.train_sweeps=0",
            )
        drawn = training_sweeps(dataset.sweeps, records, per_key)
        usable = [r for r in drawn if r.token not in bad]
        skipped += [bad[r.token] for r in drawn if r.token in bad]
        ids = split.classes.class_ids(usable)
        records = records + [r for r, c in zip(usable, ids) if c >= 0]
        labels = np.concatenate([labels, ids[ids >= 0]])
        sweeps = {
            "per_keyframe": per_key,
            "drawn": int((ids >= 0).sum()),
            "outside_training_cells": int((ids < 0).sum()),
            "with_file_problems": len(drawn) - len(usable),
        }
    listing = problem_summary(ProblemLog(skipped))
    if sweeps:
        listing["sweeps"] = sweeps
    return dataset, split, records, labels, listing


def make_batches(objective: Any, scans: TrainScans, cfg: Config, dist: distributed.Dist) -> Any:
    """The objective's batch sampler; refuses (naming train.batch_size) one that gives no batch."""
    problem = ""
    try:
        batches = objective.batches(
            scans.positions, cfg.train.batch_size, dist.world_size, dist.rank, cfg.train.seed
        )
    except ValueError as exc:
        batches, problem = None, f": {exc}"
    if batches is None or batches.steps == 0:
        raise ConfigError(
            "train.batch_size",
            f"{cfg.train.batch_size} is too large: the {len(scans)} training scans "
            f"give no full {objective.name} batch per process "
            f"({dist.world_size} processes){problem}",
            "lower train.batch_size (contrastive: or contrastive.scans_per_place) or use more data",
        )
    return batches


def open_run(cfg: Config, ckpt_path: Path | None, dist: distributed.Dist) -> RunDir:
    """A resumed run continues in its own folder (config rewritten);
    a new one gets a fresh folder."""
    if ckpt_path is not None:
        run = find_run(ckpt_path)
        if dist.is_main:
            atomic_write_text(run.config, dump(cfg))
        return run
    root = create_run(cfg.run.runs_dir, cfg.run.name, dump(cfg)).root if dist.is_main else None
    return RunDir(Path(dist.broadcast(str(root) if root else None)))


def build_objective(cfg: Config, classes: ClassSpace, dim: int | None = None) -> Objective:
    """The objective ``cfg.train.objective`` names, with its loss built from the config.

    ``train.head=sampled`` needs ``dim`` (the model's embedding size) for its
    :class:`~placecell.models.partial_fc.PartialFCHead` (:mod:`placecell.training.sampled_head`).
    """
    if cfg.train.objective == "contrastive":
        return ContrastiveObjective(cfg.contrastive)
    if dim is None and (cfg.train.head == "sampled" or cfg.loss.levels):
        raise ValueError("train.head=sampled and loss.levels: build_objective needs the dim")
    levels = build_levels(cfg, classes, dim) if cfg.loss.levels else None
    if cfg.train.head == "sampled":
        return build_partial_fc(cfg, classes, dim, levels)
    return ClassificationObjective(class_loss(cfg, classes, cfg.loss.neighbour_radius), levels)


def seed_everything(cfg: TrainConfig) -> None:
    """Fixed seeds, thread count and (where torch can) deterministic kernels:
    same seed, same run."""
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    if cfg.deterministic:
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
        torch.use_deterministic_algorithms(True, warn_only=True)
        torch.backends.cudnn.benchmark = False
    random.seed(cfg.seed)
    np.random.seed(cfg.seed % 2**32)
    torch.manual_seed(cfg.seed)


def validate(
    model: torch.nn.Module, dataset: Dataset, split: Split, cfg: Config, device: torch.device
) -> dict[str, Any]:
    """Validation Recall@1 through the evaluate helper, with the training run's eval decimation.

    Runs in a forked torch RNG, so validating (or not) never changes the training that follows.
    """
    embed = EmbedSettings.from_config(cfg, workers=cfg.train.workers, device=str(device))
    devices = [device.index or 0] if device.type == "cuda" else []
    with torch.random.fork_rng(devices=devices):
        return quick_recall(model, dataset, split, cfg.eval, embed=embed)
