"""Datasets: adapters (nuScenes, KITTI odometry, folder + CSV) behind one small contract.

>>> from placecell.data import open_dataset  # doctest: +SKIP
>>> ds = open_dataset(Path("/data/sets/nuscenes"))            # kind="auto"
>>> len(ds.records), ds.problems.counts()                     # listing-time problems
>>> ds.load(ds.records[0]).shape                              # (N, 5) x, y, z, intensity, ring
"""

from placecell.data.dataset import Dataset, open_dataset
from placecell.data.points import MIN_POINTS, load_points
from placecell.data.record import DataError, ProblemLog, ScanError, ScanProblem, ScanRecord

__all__ = [
    "MIN_POINTS",
    "DataError",
    "Dataset",
    "ProblemLog",
    "ScanError",
    "ScanProblem",
    "ScanRecord",
    "load_points",
    "open_dataset",
]
