"""``placecell train``: train a place model from a YAML config plus dotted overrides; resume a run."""

from __future__ import annotations

from pathlib import Path

import typer

from placecell.cli.app import app


@app.command(
    epilog="Examples:  placecell train --config configs/lite.yaml  |  "
    "placecell train --config configs/paper.yaml data.dataroot=worlds/bench train.epochs=40  |  "
    "placecell train --resume runs/latest  (continue a stopped run; add train.epochs=N to extend it)  |  "
    "torchrun --nproc_per_node 2 $(which placecell) train --config configs/lite.yaml  (DDP)",
)
def train(
    overrides: list[str] | None = typer.Argument(
        None, metavar="[KEY.SUB=VALUE]...", help="Config overrides, values as YAML: train.epochs=3 model.preset=lite."
    ),
    config: Path | None = typer.Option(
        None, "--config", "-c", help="YAML config (configs/paper.yaml, lite.yaml, demo.yaml); default: the paper's."
    ),
    resume: Path | None = typer.Option(
        None, "--resume", help="Run folder or checkpoint to continue from (its config.yaml unless --config)."
    ),
) -> None:
    """Train on the training scans of the config's protocol with the masked cross-entropy; writes
    runs/<name>-<timestamp>/ (config, train.log, checkpoints/last.pt + best.pt, metrics, tb/) and
    points runs/latest at it."""
    import os

    from placecell.config import load_config
    from placecell.runs import find_run
    from placecell.train import train as run_training

    if config is None and resume is not None:
        config = find_run(resume).config
    cfg = load_config(config, overrides or [])
    run_dir = run_training(cfg, resume=resume)
    if os.environ.get("RANK", "0") == "0":  # under torchrun, rank 0 speaks for the job
        typer.echo(f"run folder: {run_dir}")
