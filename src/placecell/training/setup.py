"""Setting up a training run: the labelled training scans, the objective's batches, the run folder.

Split out of :mod:`placecell.train` so that the loop module holds the loop.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from placecell.config import Config, ConfigError, dump
from placecell.data import open_dataset
from placecell.data.record import DataError, ProblemLog
from placecell.evaluate import problem_summary
from placecell.protocols import make_split
from placecell.runs import RunDir, atomic_write_text, create_run, find_run
from placecell.training import distributed
from placecell.training.data import TrainScans


def prepare_data(cfg: Config) -> tuple[Any, Any, list, np.ndarray, dict[str, Any]]:
    """Dataset, split and the labelled training scans; scans that failed the listing check are left out."""
    dataset = open_dataset(cfg.data.dataroot)
    try:
        split = make_split(dataset.records, cfg.data.protocol, cfg.data.cell_size, cfg.data.split_unit,
                           cfg.data.holdout_map)
    except ValueError as exc:
        raise ConfigError(cfg.data.dataroot, f"cannot make the {cfg.data.protocol} split: {exc}",
                          "check the data section of the config") from None
    bad = {p.token: p for p in dataset.problems.problems}
    train_records = split.train_records()
    records = [r for r in train_records if r.token not in bad]
    skipped = [bad[r.token] for r in train_records if r.token in bad]
    if not records:
        raise DataError(dataset.root, f"the {cfg.data.protocol} split has no usable training scans "
                        f"({len(train_records)} listed, {len(skipped)} with file problems)",
                        "check the dataset (`placecell stats`) and data.protocol / data.holdout_map")
    listing = problem_summary(ProblemLog(skipped))
    return dataset, split, records, split.classes.class_ids(records), listing


def make_batches(objective: Any, scans: TrainScans, cfg: Config, dist: distributed.Dist) -> Any:
    """The objective's batch sampler; refuses (naming train.batch_size) one that gives no batch."""
    problem = ""
    try:
        batches = objective.batches(scans.positions, cfg.train.batch_size, dist.world_size, dist.rank, cfg.train.seed)
    except ValueError as exc:
        batches, problem = None, f": {exc}"
    if batches is None or batches.steps == 0:
        raise ConfigError("train.batch_size", f"{cfg.train.batch_size} is too large: the {len(scans)} training scans "
                          f"give no full {objective.name} batch per process ({dist.world_size} processes){problem}",
                          "lower train.batch_size (contrastive: or contrastive.scans_per_place) or use more data")
    return batches


def open_run(cfg: Config, ckpt_path: Path | None, dist: distributed.Dist) -> RunDir:
    """A resumed run continues in its own folder (config rewritten); a new one gets a fresh folder."""
    if ckpt_path is not None:
        run = find_run(ckpt_path)
        if dist.is_main:
            atomic_write_text(run.config, dump(cfg))
        return run
    root = create_run(cfg.run.runs_dir, cfg.run.name, dump(cfg)).root if dist.is_main else None
    return RunDir(Path(dist.broadcast(str(root) if root else None)))
