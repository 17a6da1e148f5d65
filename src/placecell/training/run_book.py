"""What a run's log says about it when it opens: the summary ``metrics.json`` carries and the
first lines of ``train.log`` (the data, the classes, the model, the head, any skipped scans).

Split out of :mod:`placecell.training.loop` so that the trainer holds the training; ``trainer``
is the loop's :class:`~placecell.training.loop.Trainer` (typed loosely: this module sits below
the loop).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from placecell.models import count_parameters


def open_book(
    trainer: Any,
    ckpt_path: Path | None,
    ckpt: dict[str, Any] | None,
    n_train: int,
    listing: dict[str, Any],
) -> None:
    """Fill the run's summary and write its opening lines (resumed runs: their logbook first)."""
    book, cfg, params = trainer.book, trainer.cfg, count_parameters(trainer.model)
    if ckpt is not None:
        book.load_state(ckpt["logbook"])
        book.write(
            f"resumed from {ckpt_path} at epoch {trainer.prog.epoch}, step {trainer.prog.step}"
        )
    book.summary = {
        "run": trainer.run_dir.name,
        "dataset": str(trainer.dataset.root),
        "protocol": trainer.split.description,
        "train_scans": n_train,
        "num_classes": trainer.classes.num_classes,
        "parameters": params,
        "epochs": cfg.train.epochs,
        "steps_per_epoch": trainer.steps,
        "batch_size": cfg.train.batch_size,
        "world_size": trainer.dist.world_size,
        "device": str(trainer.device),
        "listing_problems": listing,
        "class_checksum": trainer.classes.checksum(),
        "objective": cfg.train.objective,
        "encoder": cfg.model.encoder,
        "precision": cfg.train.precision,
        "optimizer": {
            "kind": cfg.train.optimizer,
            "fused": bool(trainer.opt.main.defaults.get("fused")),
        },
        "head": trainer.rows.summary() if trainer.rows is not None else {"kind": "full"},
    }
    if trainer.rows is not None:
        book.write(
            f"sampled head: {trainer.rows.head.num_classes:,} classes "
            f"({cfg.train.extra_classes:,} synthetic distractors), "
            f"sample rate {cfg.train.sample_rate}, {trainer.rows.head.num_local:,} rows here"
        )
    book.write(
        f"training {n_train} scans in {trainer.classes.num_classes} classes, "
        f"{params:,} parameters "
        f"({cfg.model.encoder}, {cfg.train.objective}, {cfg.train.precision}), "
        f"{trainer.steps} steps/epoch × {cfg.train.epochs} epochs "
        f"on {trainer.device} × {trainer.dist.world_size}"
    )
    if "sweeps" in listing:
        sw = listing["sweeps"]
        book.write(
            f"with {sw['drawn']} sweeps ({sw['per_keyframe']} per training keyframe at most; "
            f"{sw['outside_training_cells']} more lie in cells no training keyframe holds "
            "and have no class, left out)"
        )
    if listing["count"]:
        book.write(f"{listing['count']} training scans skipped at listing: {listing['by_kind']}")
