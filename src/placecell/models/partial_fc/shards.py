"""Sharded head checkpoints: which classes a rank holds, and re-sharding to another world size.

A Partial FC shard (``PartialFCHead.state_dict()``) is a dict with ``format``, ``num_classes``,
``class_start`` / ``class_stop`` and ``rows``: per-row tensors (the weights and each optimiser
state) whose first dimension is ``class_stop - class_start``. Re-sharding slices and joins those
tensors along the class axis; everything else is copied from the first shard.

Example::

    >>> import torch
    >>> shards = [{"format": FORMAT, "num_classes": 5, "class_start": a, "class_stop": b,
    ...            "rows": {"weight": torch.arange(a, b).float()[:, None]}}
    ...           for a, b in [(0, 3), (3, 5)]]
    >>> [s["rows"]["weight"].flatten().tolist() for s in reshard(shards, 3)]
    [[0.0, 1.0], [2.0, 3.0], [4.0]]
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor

FORMAT = "placecell.partial_fc.v1"


def shard_range(num_classes: int, world_size: int, rank: int) -> tuple[int, int]:
    """Classes ``[start, stop)`` of ``rank``: contiguous, sizes differ by at most one."""
    if world_size < 1 or not 0 <= rank < world_size:
        raise ValueError(f"rank {rank} is not in a world of size {world_size}")
    base, extra = divmod(num_classes, world_size)
    start = rank * base + min(rank, extra)
    return start, start + base + (rank < extra)


def check_shard(
    state: dict[str, Any],
    head: dict[str, Any],
    span: tuple[int, int],
    where: tuple[int, int],
    slots: set[str] | None,
) -> set[str]:
    """Refuse a shard that does not fit this head, saying why; returns its optimiser row names.

    ``head`` holds the head's ``num_classes``, ``dim`` and ``bias``; ``span`` its class range,
    ``where`` its (rank, world size); ``slots`` its optimiser rows (None: accept any).
    """
    if state.get("format") != FORMAT:
        raise ValueError(
            f"not a Partial FC shard (format {state.get('format')!r}, expected {FORMAT!r})"
        )
    for key, mine in head.items():
        if state[key] != mine:
            raise ValueError(
                f"checkpoint shard has {key}={state[key]!r} but this head has {mine!r}"
            )
    saved_span = (state["class_start"], state["class_stop"])
    if tuple(saved_span) != tuple(span):
        raise ValueError(
            f"checkpoint shard holds classes [{saved_span[0]}, {saved_span[1]}) but rank "
            f"{where[0]} of {where[1]} holds [{span[0]}, {span[1]}): re-shard the saved "
            f"shards with placecell.models.partial_fc.reshard(shards, world_size={where[1]})"
        )
    saved = set(state["rows"]) - {"weight"}
    if slots is not None and saved != slots:
        raise ValueError(
            f"checkpoint has optimiser rows {sorted(saved)} but this head has {sorted(slots)}: "
            "build the same row optimiser (e.g. RowAdam(head)) before loading, "
            "or pass strict=False"
        )
    return saved


def reshard(
    shards: Sequence[dict[str, Any]], world_size: int, ranks: Sequence[int] | None = None
) -> list[dict[str, Any]]:
    """The shards of ``world_size`` ranks (or only ``ranks``) from saved shards of any count.

    Rows are sliced per new shard, so memory is one new shard plus the inputs (load the inputs
    with ``torch.load(..., mmap=True)`` to keep them on disk).
    """
    if not shards:
        raise ValueError("reshard needs at least one shard")
    ordered = sorted(shards, key=lambda s: s["class_start"])
    first = ordered[0]
    num_classes, keys = first["num_classes"], set(first["rows"])
    edge = 0
    for s in ordered:
        if s.get("format") != FORMAT or s["num_classes"] != num_classes or set(s["rows"]) != keys:
            raise ValueError(
                "shards disagree on format, number of classes or optimiser rows: "
                "not one head's shards"
            )
        if s["class_start"] != edge:
            raise ValueError(
                f"shards leave a gap or overlap at class {edge} (next starts at {s['class_start']})"
            )
        edge = s["class_stop"]
    if edge != num_classes:
        raise ValueError(f"shards cover classes [0, {edge}) of {num_classes}: a shard is missing")
    out = []
    for rank in range(world_size) if ranks is None else ranks:
        lo, hi = shard_range(num_classes, world_size, rank)
        parts = [s for s in ordered if s["class_start"] < hi and s["class_stop"] > lo]
        rows = {k: torch.cat([_slice(s, k, lo, hi) for s in parts]) for k in first["rows"]}
        out.append({**first, "class_start": lo, "class_stop": hi, "rows": rows})
    return out


def _slice(shard: dict[str, Any], key: str, lo: int, hi: int) -> Tensor:
    """The rows of classes ``[lo, hi)`` that ``shard`` holds."""
    start = shard["class_start"]
    return shard["rows"][key][max(lo, start) - start : min(hi, shard["class_stop"]) - start]
