"""The demo pipeline: one scan's whole path, stage by stage.

``run_demo`` reads as the table of contents of the package: simulate a world → list its scans →
split by time and label cells → train the classifier → index the database and evaluate the
queries. Each stage is one call into the module that owns it; nothing here prints.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from placecell.config import Config, load_config
from placecell.console import info
from placecell.data import open_dataset
from placecell.evaluation.evaluate import evaluate_checkpoint
from placecell.places.protocols import Split, make_split
from placecell.places.table1 import compute_stats
from placecell.sim.simulate import simulate
from placecell.training.loop import train


@dataclass
class DemoResult:
    """What the demo made: the world, its Table 1, the run folder and the evaluation result."""

    dataroot: Path
    stats: dict[str, Any]
    split: Split
    run_dir: Path
    evaluation: dict[str, Any]


def demo_config(config: Path, dataroot: Path, overrides: list[str]) -> Config:
    """The demo's config file with the world's dataroot filled in (overrides win)."""
    return load_config(config, [f"data.dataroot={dataroot}", *overrides])


def run_demo(
    config: Path,
    world: Path,
    profile: str = "small",
    seed: int = 0,
    overrides: list[str] | None = None,
) -> DemoResult:
    """Simulate (if needed), show the data, train, evaluate: the whole method on one machine."""
    dataroot = simulate(profile, seed, world)
    cfg = demo_config(config, dataroot, list(overrides or []))
    dataset = open_dataset(dataroot)
    split = make_split(dataset.records, cfg.data.protocol, cfg.data.cell_size, cfg.data.split_unit)
    stats = compute_stats(dataset, split)
    info(
        f"training {cfg.model.preset} model on {len(split.train_records()):,} scans "
        f"({split.classes.num_classes:,} classes)"
    )
    run_dir = train(cfg)
    evaluation = evaluate_checkpoint(run_dir)
    return DemoResult(dataroot, stats, split, run_dir, evaluation)
