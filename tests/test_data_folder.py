"""Folder adapter and the point decoders: every format round-trips to (N, 5) float32."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from placecell.data import load_points, open_dataset
from placecell.errors import DataError, ScanError

N = 80


def cloud(seed: int, cols: int = 5) -> np.ndarray:
    rng = np.random.default_rng(seed)
    pts = rng.normal(0, 10, (N, 5)).astype(np.float32)
    pts[:, 3], pts[:, 4] = rng.integers(0, 256, N), rng.integers(0, 32, N)
    return pts[:, :cols]


def write_pcd(path: Path, pts: np.ndarray, binary: bool, height: int = 1) -> None:
    fields = ["x", "y", "z", "intensity", "ring"][: pts.shape[1]]
    types, sizes = ["F"] * len(fields), ["4"] * len(fields)
    if len(fields) == 5:
        types[4], sizes[4] = "U", "2"  # ring as uint16, as Velodyne drivers write it
    head = (
        f"# .PCD v0.7\nVERSION 0.7\nFIELDS {' '.join(fields)}\nSIZE {' '.join(sizes)}\n"
        f"TYPE {' '.join(types)}\n"
        f"COUNT {' '.join(['1'] * len(fields))}\nWIDTH {len(pts) // height}\nHEIGHT {height}\n"
        f"VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(pts)}\nDATA {'binary' if binary else 'ascii'}\n"
    )
    if binary:
        dt = np.dtype([(f, "<u2" if t == "U" else "<f4") for f, t in zip(fields, types)])
        rec = np.empty(len(pts), dt)
        for i, f in enumerate(fields):
            rec[f] = pts[:, i]
        path.write_bytes(head.encode() + rec.tobytes())
    else:
        path.write_text(head + "".join(" ".join(f"{v:.9g}" for v in row) + "\n" for row in pts))


def write_ply(path: Path, pts: np.ndarray, fmt: str) -> None:
    names = ["x", "y", "z", "intensity", "ring"][: pts.shape[1]]
    head = (
        f"ply\nformat {fmt} 1.0\ncomment test\nelement vertex {len(pts)}\n"
        + "".join(f"property float {n}\n" for n in names)
        + "element face 0\nproperty list uchar int vertex_indices\n"
        "end_header\n"
    )
    if fmt == "ascii":
        path.write_text(head + "".join(" ".join(f"{v:.9g}" for v in row) + "\n" for row in pts))
    else:
        path.write_bytes(head.encode() + pts.astype(">f4" if "big" in fmt else "<f4").tobytes())


def test_every_format_round_trips(tmp_path: Path) -> None:
    full = cloud(0)
    cases = {
        "a.pcd.bin": "nuscenes",
        "b.npy": "npy",
        "c.pcd": "pcd",
        "d.pcd": "pcd",
        "e.ply": "ply",
        "f.ply": "ply",
        "g.ply": "ply",
    }
    full.tofile(tmp_path / "a.pcd.bin")
    np.save(tmp_path / "b.npy", full.astype(np.float64))
    write_pcd(tmp_path / "c.pcd", full, binary=False)
    write_pcd(tmp_path / "d.pcd", full, binary=True)
    write_ply(tmp_path / "e.ply", full, "ascii")
    write_ply(tmp_path / "f.ply", full, "binary_little_endian")
    write_ply(tmp_path / "g.ply", full, "binary_big_endian")
    for name, fmt in cases.items():
        pts = load_points(tmp_path / name, fmt)
        assert pts.dtype == np.float32 and pts.shape == (N, 5), name
        np.testing.assert_allclose(pts, full, rtol=1e-6, err_msg=name)


def test_missing_columns_get_defaults_and_unit_intensity_is_scaled(tmp_path: Path) -> None:
    xyz_i = cloud(1, 4)
    xyz_i[:, 3] /= 255.0  # a 0–1 source
    xyz_i.tofile(tmp_path / "k.bin")
    pts = load_points(tmp_path / "k.bin", "bin")
    np.testing.assert_allclose(pts[:, 3], xyz_i[:, 3] * 255, rtol=1e-5)
    assert np.all(pts[:, 4] == -1)  # unknown sensor: ring unknown
    np.save(tmp_path / "xyz.npy", cloud(2, 3))
    pts = load_points(tmp_path / "xyz.npy", "npy")
    assert np.all(pts[:, 3] == 0) and np.all(pts[:, 4] == -1)
    write_pcd(tmp_path / "xyzi.pcd", cloud(3, 4), binary=True)
    np.testing.assert_allclose(load_points(tmp_path / "xyzi.pcd", "pcd")[:, 3], cloud(3, 4)[:, 3])


def test_organized_pcd_drops_no_return_nans_but_a_flat_one_raises(tmp_path: Path) -> None:
    pts = cloud(4)
    pts[::10, :3] = np.nan
    write_pcd(tmp_path / "org.pcd", pts, binary=True, height=8)
    assert load_points(tmp_path / "org.pcd", "pcd").shape == (N - N // 10, 5)
    write_pcd(tmp_path / "flat.pcd", pts, binary=True)
    with pytest.raises(ScanError, match=r"flat.pcd: non-finite values: 8 of 80 points"):
        load_points(tmp_path / "flat.pcd", "pcd")


def test_folder_with_csv_lists_maps_times_and_yaw(tmp_path: Path) -> None:
    root = tmp_path / "my-drive"
    root.mkdir()
    for i in range(3):
        cloud(i, 4).tofile(root / f"s{i}.bin")
    write_ply(root / "s3.ply", cloud(3), "binary_little_endian")
    (root / "poses.csv").write_text(
        "file,timestamp,x,y,yaw,map\n"
        "s2.bin,10.5,3,4,0.5,town\ns0.bin,10.0,1,2,0,\ns1.bin,10.25,2,3,-1,\n"
        "s3.ply,11.0,5,6,1.0,town\n"
    )
    ds = open_dataset(root)
    assert ds.kind == "folder" and len(ds.problems) == 0
    assert [(r.token, r.map_name, r.timestamp) for r in ds.records] == [
        ("s0.bin", "my-drive", 10_000_000),
        ("s1.bin", "my-drive", 10_250_000),
        ("s2.bin", "town", 10_500_000),
        ("s3.ply", "town", 11_000_000),
    ]
    r = ds.records[1]
    assert (r.x, r.y, r.yaw, r.scene, r.split, r.fmt) == (2.0, 3.0, -1.0, "my-drive", "all", "bin")
    assert ds.load(ds.records[3]).shape == (N, 5)
    assert any("read as seconds" in n for n in ds.notes)


@pytest.mark.parametrize(
    "column,values,unit",
    [
        ("timestamp", ["1533151603547590", "1533151604047590"], "microseconds"),
        ("timestamp", ["0", "500000"], "microseconds"),  # relative µs
        ("timestamp", ["1700000000", "1700000001"], "seconds"),  # epoch seconds, integer
        ("timestamp_us", ["5", "6"], "microseconds"),
        ("timestamp_s", ["5", "6"], "seconds"),
    ],
)
def test_timestamp_unit_detection(
    tmp_path: Path, column: str, values: list[str], unit: str
) -> None:
    for i in range(2):
        cloud(i, 4).tofile(tmp_path / f"s{i}.bin")
    (tmp_path / "poses.csv").write_text(
        f"file,{column},x,y\n" + "".join(f"s{i}.bin,{v},0,0\n" for i, v in enumerate(values))
    )
    ds = open_dataset(tmp_path, kind="folder")
    scale = 1 if unit == "microseconds" else 1_000_000
    assert [r.timestamp for r in ds.records] == [int(v) * scale for v in values]
    assert any(f"read as {unit}" in n for n in ds.notes)


@pytest.mark.parametrize(
    "body,match",
    [
        ("file,timestamp,x\na.bin,0,1\n", r"poses.csv: line 1: missing column\(s\) \['y'\]"),
        (
            "file,timestamp,x,y,heading\na.bin,0,1,2,3\n",
            r"line 1: unknown column\(s\) \['heading'\]",
        ),
        (
            "file,timestamp,x,y\na.bin,0,1,2\nb.bin,1,oops,2\n",
            r"poses.csv: line 3: x 'oops' is not a finite number",
        ),
        ("file,timestamp,x,y\na.bin,0,1\n", r"line 2: 3 fields, the header has 4"),
        (
            "file,timestamp,x,y\na.bin,0,1,2\na.bin,1,1,2\n",
            r"line 3: a.bin is listed twice \(first on line 2\)",
        ),
        ("file,timestamp,x,y\na.las,0,1,2\n", r"line 2: unknown scan format '.las'"),
        ("file,timestamp,x,y\n", r"the CSV lists no scans"),
    ],
)
def test_bad_csv_rows_name_the_file_and_line(tmp_path: Path, body: str, match: str) -> None:
    (tmp_path / "poses.csv").write_text(body)
    with pytest.raises(DataError, match=match):
        open_dataset(tmp_path)


def test_two_csvs_without_poses_csv_is_an_error(tmp_path: Path) -> None:
    (tmp_path / "a.csv").write_text("file,timestamp,x,y\n")
    (tmp_path / "b.csv").write_text("file,timestamp,x,y\n")
    with pytest.raises(DataError, match="2 CSV files .* name the pose table poses.csv"):
        open_dataset(tmp_path)


def test_oxford_submaps_are_float64_xyz(tmp_path: Path) -> None:
    xyz = np.random.default_rng(5).uniform(-1, 1, (N, 3))
    xyz.tofile(tmp_path / "1400000000000000.bin")
    pts = load_points(tmp_path / "1400000000000000.bin", "oxford")
    np.testing.assert_allclose(pts[:, :3], xyz, rtol=1e-6)
    assert np.all(pts[:, 3] == 0) and np.all(pts[:, 4] == -1)
    (tmp_path / "cut.bin").write_bytes(xyz.tobytes()[:-8])
    with pytest.raises(
        ScanError, match=r"cut.bin: truncated: 1912 bytes is not a multiple of 24 \(float64 × 3"
    ):
        load_points(tmp_path / "cut.bin", "oxford")
