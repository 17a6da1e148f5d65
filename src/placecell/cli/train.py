"""``placecell train``: train a place model from a YAML config plus dotted overrides;
resume a run."""

from __future__ import annotations

from pathlib import Path

import typer

from placecell.cli.app import app


@app.command(
    short_help="Train a model; writes runs/<name>-<timestamp>/ and points runs/latest at it.",
    epilog="Examples:  placecell train --config lite  |  "
    "placecell train --config paper data.dataroot=worlds/bench train.epochs=40  |  "
    "placecell train --resume runs/latest  "
    "(continue a stopped run; add train.epochs=N to extend it)  |  "
    "torchrun --standalone --nproc_per_node 2 $(which placecell) "
    "train --config lite --head sampled  "
    "(DDP; the sampled head's class rows are sharded over the processes)  |  "
    "placecell train --config lite --head sampled --sample-rate 0.1 "
    "--extra-classes 1000000  "
    "(a 10^6-class scale test on a small world)",
)
def train(
    overrides: list[str] | None = typer.Argument(
        None,
        metavar="[KEY.SUB=VALUE]...",
        help="Config overrides, values as YAML: train.epochs=3 model.preset=lite.",
    ),
    config: str | None = typer.Option(
        None,
        "--config",
        "-c",
        help="A preset (lite, paper, demo, …: `placecell configs`) or a YAML file; default: "
        "the paper's.",
    ),
    resume: Path | None = typer.Option(
        None,
        "--resume",
        help="Run folder or checkpoint to continue from (its config.yaml unless --config).",
    ),
    head: str | None = typer.Option(
        None,
        "--head",
        help="train.head: full (dense decoder) "
        "or sampled (sharded Partial FC head for 10^6+ cells).",
    ),
    sample_rate: float | None = typer.Option(
        None,
        "--sample-rate",
        help="train.sample_rate: fraction of negative class rows per step (sampled head).",
    ),
    hard_negatives: bool | None = typer.Option(
        None,
        "--hard-negatives/--no-hard-negatives",
        help="train.hard_negatives: always sample the ring just "
        "outside the mask radius (sampled head).",
    ),
    extra_classes: int | None = typer.Option(
        None,
        "--extra-classes",
        help="train.extra_classes: synthetic distractor cells added to the sampled head "
        "(scale tests only; evaluation never sees them).",
    ),
    snapshot_every: int | None = typer.Option(
        None,
        "--snapshot-every",
        help="train.snapshot_every: write checkpoints/step-N.pt + snapshots.jsonl every N steps.",
    ),
    max_minutes: float | None = typer.Option(
        None,
        "--max-minutes",
        help="train.max_minutes: stop after this much training-loop time (kept across resumes).",
    ),
) -> None:
    """Train on the training scans of the config's protocol with the masked cross-entropy; writes
    runs/<name>-<timestamp>/ (config, train.log, checkpoints/last.pt + best.pt, metrics, tb/) and
    points runs/latest at it."""
    import os

    from placecell.config import load_config
    from placecell.runs import find_run
    from placecell.training.loop import train as run_training

    if config is None and resume is not None:
        config = find_run(resume).config
    options = {
        "head": head,
        "sample_rate": sample_rate,
        "hard_negatives": hard_negatives,
        "extra_classes": extra_classes,
        "snapshot_every": snapshot_every,
        "max_minutes": max_minutes,
    }
    flags = [
        f"train.{key}={str(v).lower() if isinstance(v, bool) else v}"
        for key, v in options.items()
        if v is not None
    ]
    cfg = load_config(config, [*(overrides or []), *flags])
    run_dir = run_training(cfg, resume=resume)
    if os.environ.get("RANK", "0") == "0":  # under torchrun, rank 0 speaks for the job
        typer.echo(f"run folder: {run_dir}")
