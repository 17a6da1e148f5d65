"""Datasets: adapters (nuScenes, KITTI odometry, Oxford benchmark_datasets, folder + CSV)
behind one contract.

:func:`open_dataset` detects the layout and hands the folder to the adapter that reads it
(kiss-icp style: one module per dataset); everything downstream sees :class:`Dataset`.

>>> from placecell.data import open_dataset  # doctest: +SKIP
>>> ds = open_dataset(Path("/data/sets/nuscenes"))  # kind="auto"  # doctest: +SKIP
>>> len(ds.records), ds.problems.counts()  # listing-time problems  # doctest: +SKIP
>>> ds.load(ds.records[0]).shape  # (N, 5) x, y, z, intensity, ring  # doctest: +SKIP
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from placecell.data import folder, kitti, nuscenes, oxford, points
from placecell.data.base import Dataset, ProblemLog, ScanProblem, ScanRecord, problem_summary
from placecell.data.points import MIN_POINTS, load_points
from placecell.errors import DataError

__all__ = [
    "MIN_POINTS",
    "Dataset",
    "ProblemLog",
    "ScanProblem",
    "ScanRecord",
    "load_points",
    "open_dataset",
    "problem_summary",
]

KINDS = ("auto", "nuscenes", "kitti", "oxford", "folder")

LAYOUTS = (
    "supported layouts: nuScenes (DATAROOT/<version>/sample_data.json and the other tables, "
    "scans in DATAROOT/samples/LIDAR_TOP), KITTI odometry (sequences/NN/velodyne/*.bin with "
    "poses/NN.txt and sequences/NN/calib.txt, times.txt), PointNetVLAD's Oxford benchmark_datasets "
    "(oxford/<run>/pointcloud_locations_20m.csv), or a folder of .bin/.npy/.pcd/.ply scans with a "
    "CSV of file,timestamp,x,y[,yaw][,map]"
)


def open_dataset(
    root: Path,
    kind: str = "auto",
    versions: Sequence[str] | None = None,
    *,
    min_points: int = points.MIN_POINTS,
    sweeps: bool = False,
) -> Dataset:
    """Open a nuScenes dataroot, a KITTI odometry folder,
    Oxford benchmark_datasets or a scan folder + CSV.

    ``versions`` (nuScenes only) picks version folders; by default every subfolder with the tables.
    ``sweeps`` (nuScenes only) also lists the 20 Hz sweeps between keyframes (``Dataset.sweeps``).
    """
    root = Path(root).expanduser()
    adapters = {
        "nuscenes": nuscenes,
        "kitti": kitti,
        "oxford": oxford,
        "folder": folder,
    }  # detection order
    if kind not in KINDS:
        raise DataError(root, f"unknown dataset kind '{kind}'", f"use one of {', '.join(KINDS)}")
    if not root.is_dir():
        what = "is a file, not a folder" if root.exists() else "does not exist"
        raise DataError(root, f"dataset folder {what}", "pass the dataset's root folder")
    if versions is not None and kind not in ("auto", "nuscenes"):
        raise DataError(
            root, f"versions={list(versions)} only applies to nuScenes", "leave versions out"
        )
    if kind == "auto":
        kind = next((k for k, mod in adapters.items() if mod.detect(root)), "")
        if not kind:
            if (root / "sample_data.json").exists():
                raise DataError(
                    root,
                    "this is a nuScenes version folder, not the dataroot",
                    f"pass its parent folder {root.parent} (it holds "
                    "samples/ and the version folders)",
                )
            raise DataError(root, "not a dataset folder this reader knows", LAYOUTS)
    if kind == "nuscenes":
        return nuscenes.read(root, versions, min_points=min_points, sweeps=sweeps)
    if sweeps:
        raise DataError(
            root,
            f"asked for the 20 Hz sweeps between keyframes, but this is a {kind} dataset, "
            "where every scan is already a record",
            "set data.train_sweeps=0 (sweeps exist in nuScenes only)",
        )
    return adapters[kind].read(root, min_points=min_points)
