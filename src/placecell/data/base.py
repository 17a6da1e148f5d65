"""The dataset contract: the one record type every adapter yields, the dataset and its problem log.

Every adapter (``nuscenes``, ``kitti``, ``oxford``, ``folder``) is one module with
``detect(root) -> bool`` and ``read(root, ...) -> Dataset``; the rest of the package only sees
:class:`Dataset`.

``records`` holds every scan the source lists, including those whose file failed the cheap
listing check: the tables stay the ground truth (counts match the devkit and the paper's splits),
and the bad ones are named in ``problems``. Use :meth:`Dataset.good_records` to leave them out.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from placecell.data import points
from placecell.errors import ScanError


@dataclass(frozen=True, slots=True)
class ScanRecord:
    """One LiDAR scan: where it was taken and how to load it.

    ``x``, ``y``, ``yaw`` are the ego pose in the map frame (metres, radians); ``translation`` and
    ``rotation`` (quaternion w, x, y, z) keep the full pose where the source has one.
    ``split`` names the source split the scan came from (``"trainval"`` or ``"test"`` for nuScenes,
    ``"all"`` for sources without one); protocols decide database and queries from it.
    ``fmt`` selects the point decoder in :mod:`placecell.data.points`.
    """

    token: str
    map_name: str
    scene: str
    timestamp: int  # microseconds
    x: float
    y: float
    yaw: float
    path: Path
    log: str = ""
    split: str = "trainval"
    fmt: str = "nuscenes"
    translation: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotation: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class ScanProblem:
    """A scan that could not be used, kept so that reports can count and list it."""

    token: str
    path: Path
    problem: str


@dataclass
class ProblemLog:
    """Collects per-scan problems so that no bad scan is ever dropped silently."""

    problems: list[ScanProblem] = field(default_factory=list)

    def add(self, record: ScanRecord, error: ScanError) -> None:
        self.problems.append(ScanProblem(record.token, record.path, error.problem))

    def __len__(self) -> int:
        return len(self.problems)

    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for p in self.problems:
            key = p.problem.split(":")[0]
            out[key] = out.get(key, 0) + 1
        return out


@dataclass
class Dataset:
    """Scan records of one source plus the way to load their points.

    ``name`` is the dataset folder's name (a label for reports), ``kind`` the adapter that read it,
    ``notes`` what the listing decided that a user should know (skipped sequences, duplicates).
    ``sweeps`` (nuScenes, when asked for) maps a keyframe's token to the 20 Hz sweeps recorded
    since the keyframe before it, in time order; training may draw them
    (``data.train_sweeps``), while databases and queries stay keyframes. Their listing problems
    are in ``sweep_problems``.
    """

    name: str
    root: Path
    records: list[ScanRecord]
    problems: ProblemLog = field(default_factory=ProblemLog)
    kind: str = ""
    notes: list[str] = field(default_factory=list)
    min_points: int = points.MIN_POINTS
    sweeps: dict[str, list[ScanRecord]] = field(default_factory=dict)
    sweep_problems: ProblemLog = field(default_factory=ProblemLog)

    def load(self, record: ScanRecord) -> np.ndarray:
        """(N, 5) float32 x, y, z, intensity, ring in the sensor frame; raises ScanError."""
        return points.load_points(record.path, record.fmt, self.min_points)

    def good_records(self) -> list[ScanRecord]:
        """The records whose files passed the listing check (``records`` minus ``problems``)."""
        bad = {p.token for p in self.problems.problems}
        return [r for r in self.records if r.token not in bad] if bad else list(self.records)

    def maps(self) -> list[str]:
        """Sorted map names: their positions are the map ids of the cell labels."""
        return sorted({r.map_name for r in self.records})

    def __len__(self) -> int:
        return len(self.records)


def check_files(records: Sequence[ScanRecord], min_points: int = points.MIN_POINTS) -> ProblemLog:
    """Listing-time problems of every record's file (one ``os.stat`` each)."""
    log = ProblemLog()
    for rec in records:
        err = points.check_file(rec.path, rec.fmt, min_points)
        if err is not None:
            log.add(rec, err)
    return log


def problem_summary(problems: ProblemLog, limit: int = 50) -> dict[str, Any]:
    """Counts by kind plus the first ``limit`` bad scans by name (never dropped silently)."""
    return {
        "count": len(problems),
        "by_kind": problems.counts(),
        "scans": [
            {"token": p.token, "path": str(p.path), "problem": p.problem}
            for p in problems.problems[:limit]
        ],
    }
