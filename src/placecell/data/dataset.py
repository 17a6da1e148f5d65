"""One small dataset contract and the dispatch that picks the adapter (kiss-icp style).

Every adapter (``nuscenes``, ``kitti``, ``oxford``, ``folder``) is one module with ``detect(root) -> bool`` and
``read(root, ...) -> Dataset``; the rest of the package only sees :class:`Dataset`.

``records`` holds every scan the source lists, including those whose file failed the cheap
listing check: the tables stay the ground truth (counts match the devkit and the paper's splits),
and the bad ones are named in ``problems``. Use :meth:`Dataset.good_records` to leave them out.

>>> from placecell.data import open_dataset  # doctest: +SKIP
>>> ds = open_dataset(Path("worlds/tiny"))   # doctest: +SKIP
>>> points = ds.load(ds.records[0])          # (N, 5) float32 x, y, z, intensity, ring
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from placecell.data import points
from placecell.data.record import DataError, ProblemLog, ScanRecord

KINDS = ("auto", "nuscenes", "kitti", "oxford", "folder")

LAYOUTS = (
    "supported layouts: nuScenes (DATAROOT/<version>/sample_data.json and the other tables, "
    "scans in DATAROOT/samples/LIDAR_TOP), KITTI odometry (sequences/NN/velodyne/*.bin with "
    "poses/NN.txt and sequences/NN/calib.txt, times.txt), PointNetVLAD's Oxford benchmark_datasets "
    "(oxford/<run>/pointcloud_locations_20m.csv), or a folder of .bin/.npy/.pcd/.ply scans with a CSV "
    "of file,timestamp,x,y[,yaw][,map]"
)


@dataclass
class Dataset:
    """Scan records of one source plus the way to load their points.

    ``name`` is the dataset folder's name (a label for reports), ``kind`` the adapter that read it,
    ``notes`` what the listing decided that a user should know (skipped sequences, duplicates).
    """

    name: str
    root: Path
    records: list[ScanRecord]
    problems: ProblemLog = field(default_factory=ProblemLog)
    kind: str = ""
    notes: list[str] = field(default_factory=list)
    min_points: int = points.MIN_POINTS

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


def open_dataset(root: Path, kind: str = "auto", versions: Sequence[str] | None = None,
                 *, min_points: int = points.MIN_POINTS) -> Dataset:
    """Open a nuScenes dataroot, a KITTI odometry folder, Oxford benchmark_datasets or a scan folder + CSV.

    ``versions`` (nuScenes only) picks version folders; by default every subfolder with the tables.
    """
    from placecell.data import folder, kitti, nuscenes, oxford

    root = Path(root).expanduser()
    adapters = {"nuscenes": nuscenes, "kitti": kitti, "oxford": oxford, "folder": folder}  # detection order
    if kind not in KINDS:
        raise DataError(root, f"unknown dataset kind '{kind}'", f"use one of {', '.join(KINDS)}")
    if not root.is_dir():
        what = "is a file, not a folder" if root.exists() else "does not exist"
        raise DataError(root, f"dataset folder {what}", "pass the dataset's root folder")
    if versions is not None and kind not in ("auto", "nuscenes"):
        raise DataError(root, f"versions={list(versions)} only applies to nuScenes", "leave versions out")
    if kind == "auto":
        kind = next((k for k, mod in adapters.items() if mod.detect(root)), "")
        if not kind:
            if (root / "sample_data.json").exists():
                raise DataError(root, "this is a nuScenes version folder, not the dataroot",
                                f"pass its parent folder {root.parent} (it holds samples/ and the version folders)")
            raise DataError(root, "not a dataset folder this reader knows", LAYOUTS)
    if kind == "nuscenes":
        return nuscenes.read(root, versions, min_points=min_points)
    return adapters[kind].read(root, min_points=min_points)
