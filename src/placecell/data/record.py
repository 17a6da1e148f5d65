"""The one record type every dataset adapter yields, and the errors a scan can raise."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path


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


class DataError(Exception):
    """A dataset-level problem that stops reading (missing table, not a dataset, ...).

    The message names the file, says what is wrong and what to do.
    """

    def __init__(self, path: Path | str, problem: str, hint: str = "") -> None:
        self.path = Path(path)
        self.problem = problem
        self.hint = hint
        msg = f"{self.path}: {problem}"
        if hint:
            msg += f". {hint}"
        super().__init__(msg)


class ScanError(DataError):
    """A problem with one scan file (missing, truncated, NaN, empty). Counted and reported, not fatal."""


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
