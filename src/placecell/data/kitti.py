"""KITTI odometry adapter: one sequence = one map (``kitti-NN``), split ``"all"``.

Layout: ``sequences/NN/velodyne/*.bin`` (float32 × 4), ``sequences/NN/calib.txt`` (``Tr``: velodyne
→ camera 0), ``sequences/NN/times.txt`` (seconds) and ``poses/NN.txt`` (3 × 4 camera-0 poses in the
first camera-0 frame; SemanticKITTI's ``sequences/NN/poses.txt`` works too).

The LiDAR pose of frame i is ``Tr⁻¹ · P_i · Tr``: the velodyne pose expressed in the first
velodyne frame, whose x points forward, y left and z up, so x, y lie in the horizontal plane.
Sequences without poses (KITTI's test sequences 11–21) are skipped and named in ``notes``.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from placecell.data import points
from placecell.data.base import Dataset, ScanRecord, check_files
from placecell.errors import DataError

_CALIB_HINT = "download data_odometry_calib.zip and extract it over the dataset folder"


def _sequences(root: Path) -> list[Path]:
    seq = Path(root) / "sequences"
    try:
        return sorted(d for d in seq.iterdir() if (d / "velodyne").is_dir())
    except OSError:
        return []


def detect(root: Path) -> bool:
    return bool(_sequences(root))


def _rows(path: Path, width: int, hint: str) -> np.ndarray:
    """Whitespace-separated numbers, ``width`` per line; a bad line is a DataError naming it."""
    try:
        lines = path.read_text().splitlines()
    except FileNotFoundError:
        raise DataError(path, "missing file", hint) from None
    out = []
    for i, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            vals = [float(v) for v in line.split()]
        except ValueError:
            vals = []
        if len(vals) != width:
            raise DataError(
                path, f"line {i}: expected {width} numbers, found {line.strip()[:60]!r}", hint
            )
        out.append(vals)
    return np.asarray(out, dtype=np.float64).reshape(-1, width)


def velo_to_cam(calib: Path) -> np.ndarray:
    """The 4 × 4 ``Tr`` (velodyne → camera 0) of a sequence's calib.txt."""
    try:
        lines = calib.read_text().splitlines()
    except FileNotFoundError:
        raise DataError(calib, "missing calibration file", _CALIB_HINT) from None
    for i, line in enumerate(lines, 1):
        key, _, rest = line.partition(":")
        if key.strip() == "Tr":
            try:
                vals = [float(v) for v in rest.split()]
            except ValueError:
                vals = []
            if len(vals) != 12:
                raise DataError(calib, f"line {i}: Tr needs 12 numbers", _CALIB_HINT)
            return np.vstack([np.reshape(vals, (3, 4)), [0.0, 0.0, 0.0, 1.0]])
    raise DataError(calib, "no 'Tr:' line (velodyne → camera transform)", _CALIB_HINT)


def quaternion(r: np.ndarray) -> tuple[float, float, float, float]:
    """w, x, y, z of a 3 × 3 rotation matrix (Shepperd's method, w ≥ 0)."""
    tr = r[0, 0] + r[1, 1] + r[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = (0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s)
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = ((r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s)
    elif r[1, 1] > r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        q = ((r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        q = ((r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s)
    sign = -1.0 if q[0] < 0 else 1.0
    return tuple(float(sign * v) for v in q)  # type: ignore[return-value]


def lidar_poses(cam_poses: np.ndarray, tr: np.ndarray) -> np.ndarray:
    """(N, 3, 4) camera-0 poses → (N, 4, 4) velodyne poses in the first velodyne frame."""
    p = np.zeros((len(cam_poses), 4, 4))
    p[:, :3, :] = cam_poses
    p[:, 3, 3] = 1.0
    return np.linalg.inv(tr) @ p @ tr


def read_sequence(root: Path, seq: Path) -> tuple[list[ScanRecord], str | None]:
    """Records of one sequence, or none and a note when it has no ground-truth poses."""
    name = seq.name
    pose_file = next(
        (p for p in (root / "poses" / f"{name}.txt", seq / "poses.txt") if p.is_file()), None
    )
    if pose_file is None:
        return (
            [],
            f"sequence {name}: no poses/{name}.txt, "
            "skipped (KITTI has ground truth for 00–10 only)",
        )
    hint = f"{pose_file} comes from data_odometry_poses.zip: re-extract it"
    poses = lidar_poses(
        _rows(pose_file, 12, hint).reshape(-1, 3, 4), velo_to_cam(seq / "calib.txt")
    )
    times = _rows(seq / "times.txt", 1, _CALIB_HINT)[:, 0]
    if len(times) != len(poses):
        raise DataError(
            seq / "times.txt",
            f"{len(times)} timestamps but {len(poses)} poses in {pose_file}",
            "the two files come from different sequences: " + _CALIB_HINT,
        )
    records = []
    for i, (t, pose) in enumerate(zip(times, poses)):
        x, y, z = (float(v) for v in pose[:3, 3])
        records.append(
            ScanRecord(
                token=f"kitti-{name}-{i:06d}",
                map_name=f"kitti-{name}",
                scene=name,
                timestamp=int(round(t * 1e6)),
                x=x,
                y=y,
                yaw=math.atan2(pose[1, 0], pose[0, 0]),
                path=seq / "velodyne" / f"{i:06d}.bin",
                log=name,
                split="all",
                fmt="kitti",
                translation=(x, y, z),
                rotation=quaternion(pose[:3, :3]),
            )
        )
    n_files = sum(1 for e in os.scandir(seq / "velodyne") if e.name.endswith(".bin"))
    note = None
    if n_files > len(records):
        note = (
            f"sequence {name}: {n_files - len(records)} velodyne files beyond the "
            f"{len(records)} poses, not listed"
        )
    return records, note


def read(root: Path, *, min_points: int = points.MIN_POINTS) -> Dataset:
    """Every KITTI odometry sequence with poses;
    velodyne files that are missing or bad go to problems."""
    root = Path(root)
    seqs = _sequences(root)
    if not seqs:
        raise DataError(
            root / "sequences",
            "no sequences/NN/velodyne folders",
            "pass the KITTI odometry 'dataset' folder (it holds sequences/ and poses/)",
        )
    records: list[ScanRecord] = []
    notes: list[str] = []
    for seq in seqs:
        recs, note = read_sequence(root, seq)
        records.extend(recs)
        if note:
            notes.append(note)
    if not records:
        raise DataError(
            root / "poses",
            "no sequence has ground-truth poses",
            "download data_odometry_poses.zip (sequences 00–10) and extract it here",
        )
    records.sort(key=lambda r: (r.map_name, r.timestamp, r.token))
    return Dataset(
        name=root.resolve().name,
        root=root,
        records=records,
        problems=check_files(records, min_points),
        kind="kitti",
        notes=notes,
        min_points=min_points,
    )
