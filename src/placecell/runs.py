"""Run folders and atomic writes.

Every command that produces results writes one folder, ``runs/<name>-<YYYYmmdd-HHMMSS>/``::

    config.yaml          the resolved config (what actually ran)
    train.log            one line per event, appended and flushed
    checkpoints/         last.pt (every epoch), best.pt (best validation Recall@1)
    metrics.json / .md   results
    plots/               figures
    tb/                  TensorBoard scalars

and points ``runs/latest`` at it. Files that other steps read back (checkpoints, indexes, metrics)
are written atomically — to a temporary file in the same folder, then ``os.replace`` — so that a
crash or ``kill -9`` leaves either the old file or the new one, never half of one.

>>> import tempfile, pathlib
>>> root = pathlib.Path(tempfile.mkdtemp())
>>> atomic_write_json(root / "m.json", {"recall@1": 0.5})
>>> (root / "m.json").read_text().strip().startswith("{")
True
"""

from __future__ import annotations

import io
import json
import math
import os
import tempfile
import time
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

from placecell.errors import DataError

CHECKPOINT_SUFFIX = ".pt"
_UMASK = os.umask(0)
os.umask(_UMASK)


def json_safe(obj: Any) -> Any:
    """NaN/inf → None and numpy scalars → Python, so metrics.json is strict JSON and compares
    equal."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return None if not math.isfinite(float(obj)) else float(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def atomic_write_bytes(path: Path | str, data: bytes) -> None:
    """Write ``data`` to ``path`` so that readers see the old file or the new one, never a torn
    one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; give the file the usual permissions
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: Path | str, text: str) -> None:
    """UTF-8 text through :func:`atomic_write_bytes`."""
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: Path | str, obj: Any) -> None:
    """Indented, key-ordered-as-given JSON through :func:`atomic_write_bytes`."""
    atomic_write_text(path, json.dumps(obj, indent=2, allow_nan=True) + "\n")


def atomic_torch_save(obj: Any, path: Path | str) -> None:
    """``torch.save`` through :func:`atomic_write_bytes` (argument order as ``torch.save``)."""
    import torch

    buf = io.BytesIO()
    torch.save(obj, buf)
    atomic_write_bytes(path, buf.getvalue())


@dataclass(frozen=True)
class RunDir:
    """The paths of one run folder (see the module docstring for the layout)."""

    root: Path

    @property
    def name(self) -> str:
        return self.root.name

    @property
    def config(self) -> Path:
        return self.root / "config.yaml"

    @property
    def log(self) -> Path:
        return self.root / "train.log"

    @property
    def checkpoints(self) -> Path:
        return self.root / "checkpoints"

    @property
    def last(self) -> Path:
        return self.checkpoints / f"last{CHECKPOINT_SUFFIX}"

    @property
    def best(self) -> Path:
        return self.checkpoints / f"best{CHECKPOINT_SUFFIX}"

    @property
    def metrics_json(self) -> Path:
        return self.root / "metrics.json"

    @property
    def metrics_md(self) -> Path:
        return self.root / "metrics.md"

    @property
    def plots(self) -> Path:
        return self.root / "plots"

    @property
    def tensorboard(self) -> Path:
        return self.root / "tb"


def create_run(
    runs_dir: Path | str, name: str, config_yaml: str, now: datetime | None = None
) -> RunDir:
    """Make a fresh run folder, write its resolved config, and point ``runs_dir/latest`` at it.

    Two runs started in the same second get ``-2``, ``-3``, ... suffixes instead of sharing a
    folder.
    """
    runs_dir = Path(runs_dir)
    runs_dir.mkdir(parents=True, exist_ok=True)
    stamp = (now or datetime.now()).strftime("%Y%m%d-%H%M%S")
    base = f"{name}-{stamp}"
    root, n = runs_dir / base, 1
    while True:
        try:
            root.mkdir()
            break
        except FileExistsError:
            n += 1
            root = runs_dir / f"{base}-{n}"
    run = RunDir(root)
    run.checkpoints.mkdir()
    run.plots.mkdir()
    atomic_write_text(run.config, config_yaml)
    point_latest(run)
    return run


def point_latest(run: RunDir) -> None:
    """Atomically repoint ``<runs_dir>/latest`` (a relative symlink) at ``run``."""
    link = run.root.parent / "latest"
    tmp = run.root.parent / f".latest.{os.getpid()}.{time.monotonic_ns()}"
    os.symlink(run.root.name, tmp)
    os.replace(tmp, link)


def find_run(path: Path | str) -> RunDir:
    """The run folder that ``path`` names: a run folder, a ``latest`` link, or a file inside a
    run."""
    path = Path(path)
    if not path.exists():
        raise DataError(
            path, "no such run folder or checkpoint", "pass a folder under runs/ or a .pt file"
        )
    p = path.resolve()
    for candidate in (p, *p.parents):
        if (candidate / "config.yaml").is_file() and (candidate / "checkpoints").is_dir():
            return RunDir(candidate)
    raise DataError(
        path,
        "not inside a run folder (no config.yaml beside a checkpoints/ folder)",
        "pass a folder written by `placecell train`",
    )


def resolve_checkpoint(path: Path | str) -> Path:
    """A checkpoint file from a run folder (its ``last.pt``) or a checkpoint path given directly."""
    path = Path(path)
    if path.is_file():
        return path
    run = find_run(path)
    if not run.last.is_file():
        raise DataError(
            run.last, "the run has no checkpoint yet", "it stopped before its first epoch ended"
        )
    return run.last


class RunLog:
    """``train.log``: timestamped lines, appended and flushed so that a killed run keeps its log."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._f = self.path.open("a", encoding="utf-8")

    def write(self, message: str) -> None:
        stamp = datetime.now().strftime("%Y-%m-%d %H:%M:%S")
        for line in message.splitlines() or [""]:
            self._f.write(f"{stamp} {line}\n")
        self._f.flush()

    def close(self) -> None:
        self._f.close()
