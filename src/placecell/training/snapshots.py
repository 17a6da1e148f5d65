"""Training snapshots (``train.snapshot_every``) and the training clock (``train.max_minutes``).

A snapshot is a checkpoint like ``last.pt`` (loadable by
:func:`~placecell.models.trained.load_trained`) written before the first step (step 0, the
untrained model that every learning curve has to beat), every N steps and at the end of
training to ``<run>/checkpoints/step-<NNNNNNN>.pt``, with one JSON line in
``<run>/snapshots.jsonl`` (wrapped here)::

    {"step": 40, "epoch": 3, "samples": 2560, "train_seconds": 81.2,
     "path": "checkpoints/step-0000040.pt"}

``epoch`` is the (1-based) epoch the step belongs to; ``samples`` the training samples seen by
all ranks; ``train_seconds`` the accumulated wall time of the training loop (steps and data
loading, not validation or checkpoint writes), carried through resumes. Studies read the list
back with :func:`read_snapshots` to plot quality against training time. The file is rewritten
atomically; a resumed run that re-reaches a step replaces that step's line (and any later ones,
from the lost future).
A sampled head's rows are not in a snapshot (evaluation needs embeddings only); resume from
``last.pt``.

>>> import tempfile, pathlib
>>> run = pathlib.Path(tempfile.mkdtemp())
>>> record_snapshot(run, {"step": 5, "epoch": 1, "samples": 40, "train_seconds": 1.5,
...                       "path": snapshot_path(5)})
>>> record_snapshot(run, {"step": 10, "epoch": 2, "samples": 80, "train_seconds": 3.0,
...                       "path": snapshot_path(10)})
>>> [s["path"] for s in read_snapshots(run)]
['checkpoints/step-0000005.pt', 'checkpoints/step-0000010.pt']
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from placecell.errors import DataError
from placecell.runs import atomic_write_text

SNAPSHOTS = "snapshots.jsonl"


def stop_status(key: str, value: float | int) -> str:
    """metrics.json's status of a run stopped by ``train.<key>`` (max_steps, max_minutes);
    studies match on it."""
    return f"stopped at train.{key}={value}"


def snapshot_path(step: int) -> str:
    """Path of the snapshot at ``step``, relative to the run folder."""
    return f"checkpoints/step-{step:07d}.pt"


def read_snapshots(run: Path | str) -> list[dict[str, Any]]:
    """The snapshot lines of a run folder in step order (empty when it wrote none)."""
    path = Path(run) / SNAPSHOTS
    if not path.is_file():
        return []
    out = []
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if not line.strip():
            continue
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError as exc:
            raise DataError(
                path,
                f"line {n} is not JSON ({exc})",
                "the file is written by `placecell train`; "
                "restore it or delete it and the step-*.pt files it lists",
            ) from None
    return out


def record_snapshot(run: Path | str, entry: dict[str, Any]) -> None:
    """Add ``entry`` to ``snapshots.jsonl`` (atomically), replacing lines of that step or later."""
    kept = [s for s in read_snapshots(run) if s["step"] < entry["step"]]
    atomic_write_text(Path(run) / SNAPSHOTS, "".join(json.dumps(s) + "\n" for s in [*kept, entry]))


def last_snapshot_step(run: Path | str) -> int | None:
    snaps = read_snapshots(run)
    return snaps[-1]["step"] if snaps else None


class Clock:
    """Accumulated training-loop seconds: :meth:`lap` adds the time since the last lap (or
    :meth:`resume`), so time spent between :meth:`pause` and :meth:`resume` is not counted."""

    def __init__(self, seconds: float = 0.0) -> None:
        self.seconds = float(seconds)
        self._since: float | None = None

    def resume(self) -> None:
        self._since = time.perf_counter()

    def lap(self) -> float:
        now = time.perf_counter()
        if self._since is not None:
            self.seconds += now - self._since
        self._since = now
        return self.seconds

    def pause(self) -> None:
        self._since = None
