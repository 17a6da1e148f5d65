"""Oxford RobotCar "benchmark_datasets" (PointNetVLAD, CVPR 2018): the dataset adapter.

The format MinkLoc3D, CASSPR, BEVPlace and most LiDAR place-recognition papers report on::

    benchmark_datasets/oxford/<run>/pointcloud_20m/<timestamp>.bin  # evaluation submaps
    benchmark_datasets/oxford/<run>/pointcloud_locations_20m.csv    # timestamp,northing,easting
    (training: pointcloud_20m_10overlap/ and pointcloud_locations_20m_10overlap.csv)

A submap is headerless float64 x, y, z (4,096 points, ground removed, centred and scaled to
[−1, 1] — *not* metres, and not in a sensor frame). Loaded, it becomes the package's (N, 5) float32
with intensity 0 and ring −1 (unknown). Records: token ``<run>/<timestamp>``, map ``"oxford"``,
scene = log = run, ``x`` = northing, ``y`` = easting (UTM metres), yaw 0, split ``"all"``, fmt
``"oxford"``, timestamp in µs as in the file names. ``root`` may be ``benchmark_datasets`` or its
``oxford`` folder.

The evaluation protocol that goes with the format lives in
:mod:`placecell.evaluation.oxford_protocol`.

>>> from placecell.data import oxford                        # doctest: +SKIP
>>> ds = oxford.read(Path("benchmark_datasets"))              # doctest: +SKIP
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from placecell.data import points
from placecell.data.base import Dataset, ProblemLog, ScanRecord
from placecell.errors import DataError, ScanError

POINTS_DIR, LOCATIONS_CSV = "pointcloud_20m", "pointcloud_locations_20m.csv"
TRAIN_POINTS_DIR, TRAIN_LOCATIONS_CSV = (
    "pointcloud_20m_10overlap",
    "pointcloud_locations_20m_10overlap.csv",
)
COLUMNS = ("timestamp", "northing", "easting")

_HINT = (
    "PointNetVLAD's CSVs have the header 'timestamp,northing,easting' and one row per submap: "
    "restore the file from the benchmark_datasets download"
)


def oxford_folder(root: Path) -> Path:
    """The folder that holds the runs: ``root/oxford`` when present, else ``root``."""
    root = Path(root)
    return root / "oxford" if (root / "oxford").is_dir() else root


def _runs(folder: Path, training: bool = False) -> list[Path]:
    """Run folders (sorted): those with the locations CSV or the submap folder."""
    csv_name, pts_dir = (
        (TRAIN_LOCATIONS_CSV, TRAIN_POINTS_DIR) if training else (LOCATIONS_CSV, POINTS_DIR)
    )
    try:
        return sorted(
            d for d in folder.iterdir() if (d / csv_name).is_file() or (d / pts_dir).is_dir()
        )
    except OSError:
        return []


def detect(root: Path) -> bool:
    return any((d / LOCATIONS_CSV).is_file() for d in _runs(oxford_folder(root)))


def check_file(path: Path, min_points: int = points.MIN_POINTS) -> ScanError | None:
    """Listing-time check of one submap (one ``os.stat``), shared with every raw format."""
    return points.check_file(path, "oxford", min_points)


def load(path: Path, min_points: int = points.MIN_POINTS) -> np.ndarray:
    """One submap → (N, 5) float32 x, y, z (normalised units), intensity 0, ring −1;
    raises ScanError."""
    return points.load_points(Path(path), "oxford", min_points)


def _read_locations(csv_path: Path) -> list[tuple[int, float, float]]:
    """(timestamp, northing, easting) rows of one run's locations CSV;
    a bad row is a DataError naming the line."""
    try:
        with open(csv_path, newline="", encoding="utf-8-sig") as f:
            rows = list(csv.reader(f))
    except FileNotFoundError:
        raise DataError(
            csv_path,
            f"missing file: the run has a {csv_path.parent.name} submap folder but no "
            f"{csv_path.name}",
            _HINT,
        ) from None
    except UnicodeDecodeError:
        raise DataError(csv_path, "not a text CSV file", _HINT) from None
    if not rows:
        raise DataError(csv_path, "empty CSV", _HINT)
    header = [h.strip().lower() for h in rows[0]]
    missing = [c for c in COLUMNS if c not in header]
    if missing:
        raise DataError(csv_path, f"line 1: missing column(s) {missing} in header {rows[0]}", _HINT)
    col = [header.index(c) for c in COLUMNS]
    out, seen = [], {}
    for line, row in enumerate(rows[1:], 2):
        if not any(cell.strip() for cell in row):
            continue
        if len(row) != len(header):
            raise DataError(
                csv_path, f"line {line}: {len(row)} fields, the header has {len(header)}", _HINT
            )
        text = [row[i].strip() for i in col]
        try:
            ts, north, east = int(text[0]), float(text[1]), float(text[2])
        except ValueError:
            raise DataError(
                csv_path, f"line {line}: {text} is not an integer timestamp and two numbers", _HINT
            ) from None
        if not (np.isfinite(north) and np.isfinite(east)):
            raise DataError(
                csv_path, f"line {line}: northing/easting {text[1:]} are not finite", _HINT
            )
        if ts in seen:
            raise DataError(
                csv_path,
                f"line {line}: timestamp {ts} is listed twice (first on line {seen[ts]})",
                "keep one row per submap",
            )
        seen[ts] = line
        out.append((ts, north, east))
    return out


def read(root: Path, *, min_points: int = points.MIN_POINTS, training: bool = False) -> Dataset:
    """Records of every run (evaluation submaps, or the overlapping training ones);
    bad files go to problems."""
    root = Path(root)
    folder = oxford_folder(root)
    csv_name, pts_dir = (
        (TRAIN_LOCATIONS_CSV, TRAIN_POINTS_DIR) if training else (LOCATIONS_CSV, POINTS_DIR)
    )
    runs = _runs(folder, training)
    if not runs:
        raise DataError(
            folder,
            f"no run folder with {csv_name}",
            "pass benchmark_datasets/ or benchmark_datasets/oxford/ of the PointNetVLAD download",
        )
    records, problems = [], ProblemLog()
    for run in runs:
        for ts, north, east in _read_locations(run / csv_name):
            rec = ScanRecord(
                token=f"{run.name}/{ts}",
                map_name="oxford",
                scene=run.name,
                timestamp=ts,
                x=north,
                y=east,
                yaw=0.0,
                path=run / pts_dir / f"{ts}.bin",
                log=run.name,
                split="all",
                fmt="oxford",
                translation=(north, east, 0.0),
            )
            records.append(rec)
            err = check_file(rec.path, min_points)
            if err is not None:
                problems.add(rec, err)
    notes = [
        f"{len(runs)} runs from {folder}/*/{csv_name}; coordinates are PointNetVLAD's normalised "
        "[-1, 1] submaps, not metres"
    ]
    return Dataset(
        name="oxford",
        root=root,
        records=records,
        problems=problems,
        kind="oxford",
        notes=notes,
        min_points=min_points,
    )
