"""KITTI odometry adapter: camera poses + Tr become
ground-plane LiDAR poses; rings and intensity."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from placecell.data import open_dataset
from placecell.data.kitti import quaternion
from placecell.data.nuscenes import yaw_of
from placecell.errors import DataError, ScanError

# KITTI-like velodyne → camera: x_cam = -y_velo, y_cam = -z_velo, z_cam = x_velo, plus an offset.
TR = np.array(
    [[0.0, -1.0, 0.0, -0.004], [0.0, 0.0, -1.0, -0.076], [1.0, 0.0, 0.0, -0.27], [0, 0, 0, 1.0]]
)


def lidar_truth(n: int) -> np.ndarray:
    """Ground-truth velodyne poses in the first velodyne frame: drive forward while turning left."""
    out = []
    for i in range(n):
        yaw = 0.1 * i
        c, s = math.cos(yaw), math.sin(yaw)
        out.append(
            np.array(
                [[c, -s, 0, 2.0 * i], [s, c, 0, 0.5 * i * i], [0, 0, 1, 0.01 * i], [0, 0, 0, 1]]
            )
        )
    return np.array(out)


def write_kitti(
    root: Path, seq: str = "00", n: int = 4, points: int = 200, poses: bool = True
) -> Path:
    d = root / "sequences" / seq
    (d / "velodyne").mkdir(parents=True)
    (d / "calib.txt").write_text(
        "P0: "
        + " ".join(["0"] * 12)
        + "\nTr: "
        + " ".join(f"{v:.12e}" for v in TR[:3].ravel())
        + "\n"
    )
    (d / "times.txt").write_text("".join(f"{0.1 * i + 0.0000004:.6e}\n" for i in range(n)))
    rng = np.random.default_rng(int(seq))
    for i in range(n):
        az, el = rng.uniform(-np.pi, np.pi, points), np.radians(rng.uniform(-24.9, 2.9, points))
        r = rng.uniform(3, 60, points)
        pts = np.stack(
            [
                r * np.cos(el) * np.cos(az),
                r * np.cos(el) * np.sin(az),
                r * np.sin(el),
                rng.uniform(0, 0.99, points),
            ],
            1,
        ).astype(np.float32)
        pts.tofile(d / "velodyne" / f"{i:06d}.bin")
    if poses:
        cam = np.array(
            [TR @ t @ np.linalg.inv(TR) for t in lidar_truth(n)]
        )  # camera-0 poses, frame 0 = identity
        (root / "poses").mkdir(exist_ok=True)
        (root / "poses" / f"{seq}.txt").write_text(
            "".join(" ".join(f"{v:.12e}" for v in p[:3].ravel()) + "\n" for p in cam)
        )
    return root


def test_poses_become_ground_plane_lidar_poses(tmp_path: Path) -> None:
    ds = open_dataset(write_kitti(tmp_path / "kitti"))
    assert ds.kind == "kitti" and len(ds.records) == 4 and len(ds.problems) == 0
    for r, t in zip(ds.records, lidar_truth(4)):
        assert (r.x, r.y) == pytest.approx((t[0, 3], t[1, 3]), abs=1e-9)
        assert r.translation[2] == pytest.approx(t[2, 3], abs=1e-9)
        assert r.yaw == pytest.approx(math.atan2(t[1, 0], t[0, 0]), abs=1e-9)
        assert yaw_of(r.rotation) == pytest.approx(r.yaw, abs=1e-9)
    r = ds.records[2]
    assert (r.map_name, r.scene, r.split, r.fmt, r.token) == (
        "kitti-00",
        "00",
        "all",
        "kitti",
        "kitti-00-000002",
    )
    assert [r.timestamp for r in ds.records] == [0, 100000, 200000, 300000]


def test_points_get_0_255_intensity_and_rings_rising_with_elevation(tmp_path: Path) -> None:
    ds = open_dataset(write_kitti(tmp_path / "kitti"), kind="kitti")
    pts = ds.load(ds.records[0])
    raw = np.fromfile(ds.records[0].path, dtype=np.float32).reshape(-1, 4)
    assert pts.shape == (200, 5) and pts.dtype == np.float32
    np.testing.assert_allclose(pts[:, 3], raw[:, 3] * 255, rtol=1e-6)
    assert (
        pts[:, 4].min() >= 0 and pts[:, 4].max() <= 63 and np.all(pts[:, 4] == np.round(pts[:, 4]))
    )
    elev = np.arctan2(pts[:, 2], np.hypot(pts[:, 0], pts[:, 1]))
    order = np.argsort(elev)
    assert np.all(np.diff(pts[order, 4]) >= 0)
    assert pts[order[0], 4] <= 1 and pts[order[-1], 4] >= 62


def test_one_map_per_sequence_and_sequences_without_poses_are_noted(tmp_path: Path) -> None:
    root = write_kitti(tmp_path / "kitti", "00")
    write_kitti(root, "03", n=3)
    write_kitti(root, "11", n=2, poses=False)
    ds = open_dataset(root)
    assert ds.maps() == ["kitti-00", "kitti-03"] and len(ds.records) == 7
    assert any("sequence 11" in n and "skipped" in n for n in ds.notes)


def test_missing_velodyne_file_is_a_problem_not_a_crash(tmp_path: Path) -> None:
    root = write_kitti(tmp_path / "kitti")
    (root / "sequences/00/velodyne/000001.bin").unlink()
    ds = open_dataset(root)
    assert len(ds.records) == 4 and ds.problems.counts() == {"missing file": 1}
    assert [r.token for r in ds.good_records()] == [
        "kitti-00-000000",
        "kitti-00-000002",
        "kitti-00-000003",
    ]
    with pytest.raises(ScanError, match="000001.bin: missing file"):
        ds.load(ds.records[1])


def test_bad_pose_line_and_missing_calib_name_the_file(tmp_path: Path) -> None:
    root = write_kitti(tmp_path / "kitti")
    poses = root / "poses" / "00.txt"
    lines = poses.read_text().splitlines()
    poses.write_text("\n".join(lines[:2] + ["1 2 3"] + lines[3:]) + "\n")
    with pytest.raises(DataError, match=r"poses/00.txt: line 3: expected 12 numbers"):
        open_dataset(root)
    poses.write_text("\n".join(lines) + "\n")
    (root / "sequences/00/calib.txt").unlink()
    with pytest.raises(
        DataError, match=r"calib.txt: missing calibration file. download data_odometry_calib"
    ):
        open_dataset(root)


def test_quaternion_round_trip() -> None:
    for yaw, axis in [(0.3, 2), (2.9, 0), (-3.0, 1), (3.14159, 2)]:
        c, s = math.cos(yaw), math.sin(yaw)
        r = np.eye(3)
        i, j = [k for k in range(3) if k != axis]
        r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
        w, x, y, z = quaternion(r)
        back = np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
            ]
        )
        np.testing.assert_allclose(back, r, atol=1e-12)
