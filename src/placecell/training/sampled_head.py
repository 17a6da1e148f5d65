"""``train.head=sampled``: the Partial FC head in the training loop, and its sharded checkpoint.

The model is built without its dense decoder (``PlaceModel.head is None``); the class rows live
in a :class:`~placecell.models.partial_fc.PartialFCHead` outside the DDP-wrapped backbone, sharded
over the torchrun ranks, and are updated by a lazy row optimiser on the run's learning-rate
schedule, chosen as the dense decoder's optimiser would be
(:func:`placecell.training.optim.build_row_optimizer`: :class:`~placecell.models.partial_fc.RowSGD`
for ``train.head_optimizer=sgd``, else :class:`~placecell.models.partial_fc.RowAdam`, at
``train.head_lr`` where it is set). The
backbone keeps its normal optimiser. Validation and evaluation use embeddings only, so they never
see the head.

``train.extra_classes`` pads the head with synthetic distractor cells (a ``roads`` layout of
:func:`~placecell.models.partial_fc.scale_layouts.grid_layout` on a virtual map with no scans):
classes ``C .. C+E-1`` that are only ever negatives. This is how a real training run holds 10⁶–10⁷
rows on a small world; the run's :class:`~placecell.places.labels.ClassSpace` (what checkpoints
store and evaluation checks) stays the real one.

Checkpoint: every rank writes its shard (``PartialFCHead.state_dict()``, format
:data:`placecell.models.partial_fc.shards.FORMAT`) to
``checkpoints/last.head-<step>.rank<r>-of-<W>.pt`` (atomically, streamed to disk: a 10⁶-row shard is
6 GB), then rank 0 writes ``last.pt`` naming those files, then removes older shards. A crash at any
point leaves a ``last.pt`` whose shard files exist. ``last.pt`` stays loadable by ``load_trained``
without them. Resuming with another number of ranks re-shards the saved shards
(:func:`placecell.models.partial_fc.reshard`, memory-mapped).

Example::

    from placecell.config import load_config
    from placecell.training.loop import train
    overrides = ["train.head=sampled", "train.extra_classes=1000000"]
    run = train(load_config("lite", overrides))
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import nn

from placecell.errors import CheckpointError
from placecell.models.partial_fc import PartialFCHead, reshard
from placecell.models.partial_fc.scale_layouts import grid_layout
from placecell.models.partial_fc.shards import FORMAT
from placecell.training.objectives import Objective, StepResult
from placecell.training.optim import build_row_optimizer, build_scheduler, scheduler_state

if TYPE_CHECKING:
    from placecell.config import Config, TrainConfig
    from placecell.places.labels import ClassSpace
    from placecell.training.data import Batch

SHARD = re.compile(r"^last\.head-(\d+)\.rank(\d+)-of-(\d+)\.pt$")


def shard_name(step: int, rank: int, world_size: int) -> str:
    """File name (in ``checkpoints/``) of rank ``rank``'s head shard saved at ``step``."""
    return f"last.head-{step:07d}.rank{rank}-of-{world_size}.pt"


def padded_tables(
    classes: ClassSpace, radius: int, hard: bool, extra: int, seed: int
) -> tuple[int, np.ndarray, np.ndarray | None]:
    """``(num_classes, neighbours, hard_neighbours)`` of the head: the real classes ``0..C-1``,
    then ``extra`` synthetic cells on their own map (their ids offset by C), int32 tables."""
    spaces = [classes] + ([grid_layout(extra, maps=1, seed=seed)] if extra else [])
    total = sum(s.num_classes for s in spaces)

    def table(r: int) -> np.ndarray:
        dtype = np.int32 if total < 2**31 else np.int64
        width = (2 * r + 1) ** 2 - 1
        out, start = np.full((total, width), -1, dtype=dtype), 0
        for space in spaces:
            part = space.neighbour_table(r)
            out[start : start + len(part)] = np.where(part >= 0, part + start, -1)
            start += len(part)
        return out

    return total, table(radius), (table(radius + 1) if hard else None)


class PartialFCObjective(Objective):
    """The paper's masked cross-entropy through the sampled, sharded head (no decoder in the model).

    Accuracy here is the top-1 among the sampled classes outside the mask (the head never
    scores every class during training).
    """

    name, has_head = "classification", False

    def __init__(self, head: PartialFCHead, levels: nn.Module | None = None) -> None:
        super().__init__()
        self.head = head
        self.levels = levels

    def loss(self, model: nn.Module, batch: Batch) -> StepResult:
        emb, _ = model(batch.points)
        with torch.autocast(emb.device.type, enabled=False):  # the softmax over 10⁶ rows in float32
            loss = self.head(emb.float(), batch.labels)
            if self.levels is not None:
                loss = loss + self.levels(emb.float(), batch.labels)
        return StepResult(loss, float(self.head.last_top1.sum().item()), len(batch))


def build_partial_fc(
    cfg: Config, classes: ClassSpace, dim: int, levels: nn.Module | None = None
) -> PartialFCObjective:
    """The objective of ``train.head=sampled``: margin and scale from ``model.head`` / ``loss``;
    ``levels`` (dense, small) add the coarser cells' losses."""
    t = cfg.train
    total, nb, hard = padded_tables(
        classes, cfg.loss.neighbour_radius, t.hard_negatives, t.extra_classes, t.seed
    )
    margin = "none" if cfg.model.head == "linear" else cfg.model.head
    head = PartialFCHead(
        dim,
        total,
        nb,
        hard_neighbours=hard,
        sample_rate=t.sample_rate,
        margin=margin,
        scale=cfg.loss.scale,
        m=cfg.loss.margin,
        seed=t.seed,
    )
    return PartialFCObjective(head, levels)


class RowTraining:
    """The head's row optimiser and learning-rate schedule, and its sharded checkpoint."""

    def __init__(self, head: PartialFCHead, cfg: TrainConfig, steps_per_epoch: int) -> None:
        self.head = head
        self.optimizer = build_row_optimizer(head, cfg)
        self.scheduler = build_scheduler(self.optimizer, cfg, steps_per_epoch)

    def step(self) -> None:
        self.optimizer.step()
        self.scheduler.step()

    def summary(self) -> dict[str, Any]:
        """What metrics.json says about the head."""
        h = self.head
        return {
            "kind": "sampled",
            "classes": h.num_classes,
            "sample_rate": h.sample_rate,
            "hard_negatives": h.hard_neighbours is not None,
            "margin": h.margin,
            "optimizer": type(self.optimizer).__name__,
            "shard_classes": h.num_local,
            "state_bytes_per_class": h.state_bytes() / max(h.num_local, 1),
            "table_bytes_per_class": h.table_bytes() / max(h.num_classes, 1),
        }

    # checkpoint ------------------------------------------------------------------------------
    def save_shard(self, checkpoints: Path, step: int) -> dict[str, Any]:
        """Write this rank's shard; returns what ``last.pt`` records about the head
        (every rank's files)."""
        comm = self.head.comm
        _stream_save(self.head.state_dict(), checkpoints / shard_name(step, comm.rank, comm.size))
        return {
            "format": FORMAT,
            "step": step,
            "world_size": comm.size,
            "num_classes": self.head.num_classes,
            "files": [shard_name(step, r, comm.size) for r in range(comm.size)],
            "optimizer": self.optimizer.state_dict(),
            "scheduler": scheduler_state(self.scheduler),
        }

    @staticmethod
    def prune(checkpoints: Path, step: int) -> None:
        """Remove the shards of steps before ``step``
        (called by rank 0 once ``last.pt`` names the new ones)."""
        for path in checkpoints.glob("last.head-*.pt"):
            m = SHARD.match(path.name)
            if m and int(m.group(1)) < step:
                path.unlink(missing_ok=True)

    def restore(self, path: Path, ckpt: dict[str, Any]) -> None:
        """Load this rank's rows (re-sharded when the checkpoint had another number of ranks)."""
        meta = ckpt.get("head")
        if meta is None:
            raise CheckpointError(
                path,
                "the checkpoint has no sampled head (it was trained with train.head=full)",
                "resume with the run's own config or start a new run",
            )
        files = [path.parent / name for name in meta["files"]]
        missing = [f.name for f in files if not f.is_file()]
        if missing:
            raise CheckpointError(
                path,
                f"the sampled head's shard files {missing} are missing (head shards are "
                "kept beside last.pt only)",
                "resume from the run folder (its checkpoints/last.pt)",
            )
        comm = self.head.comm
        if meta["world_size"] == comm.size:
            state = _load_shard(files[comm.rank])
        else:  # another number of ranks: slice this rank's rows out of the memory-mapped shards
            state = reshard([_load_shard(f) for f in files], comm.size, [comm.rank])[0]
        try:
            self.head.load_state_dict(state)
        except ValueError as exc:
            raise CheckpointError(
                files[0], f"the head shard does not fit: {exc}", "start a new run"
            ) from None
        self.optimizer.load_state_dict(meta["optimizer"])
        self.scheduler.load_state_dict(meta["scheduler"])


def _stream_save(obj: Any, path: Path) -> None:
    """``torch.save`` straight to a temporary file, then ``os.replace``: atomic, and no in-memory
    copy of a multi-GB shard (which :func:`placecell.runs.atomic_torch_save` would make)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _load_shard(path: Path) -> dict[str, Any]:
    try:
        return torch.load(path, map_location="cpu", weights_only=True, mmap=True)
    except Exception as exc:
        raise CheckpointError(
            path,
            f"cannot read the head shard ({type(exc).__name__}: {exc})",
            "resume from an intact run folder or start a new run",
        ) from None
