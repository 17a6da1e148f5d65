"""nuScenes reader on a fixture with the real tables' quirks (all sensors, sweeps, random order)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from nuscenes_fixture import write_nuscenes_fixture
from placecell.data import Dataset, open_dataset
from placecell.data.nuscenes import yaw_of
from placecell.errors import DataError


@pytest.fixture(scope="module")
def root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_nuscenes_fixture(
        tmp_path_factory.mktemp("nus") / "nuscenes", scenes=4, samples=5, sweeps=2
    )


def expected_keyframes(root: Path, version: str) -> dict[str, dict]:
    """The keyframes the other way round: sample → its
    LIDAR_TOP sample_data (as the devkit links them)."""
    tables = {
        n: json.loads((root / version / f"{n}.json").read_text())
        for n in ("sensor", "calibrated_sensor", "sample", "sample_data")
    }
    lidar = {s["token"] for s in tables["sensor"] if s["channel"] == "LIDAR_TOP"}
    calib = {c["token"] for c in tables["calibrated_sensor"] if c["sensor_token"] in lidar}
    by_sample = {
        sd["sample_token"]: sd
        for sd in tables["sample_data"]
        if sd["is_key_frame"] and sd["calibrated_sensor_token"] in calib
    }
    return {by_sample[s["token"]]["token"]: by_sample[s["token"]] for s in tables["sample"]}


def test_lists_lidar_top_keyframes_of_every_version(root: Path) -> None:
    ds = open_dataset(root)
    assert isinstance(ds, Dataset) and ds.kind == "nuscenes" and len(ds.problems) == 0
    want = {**expected_keyframes(root, "v1.0-trainval"), **expected_keyframes(root, "v1.0-test")}
    assert {r.token for r in ds.records} == set(want) and len(ds.records) == len(want) == 40
    for r in ds.records:
        assert r.path == root / want[r.token]["filename"]
        assert r.path.parent == root / "samples" / "LIDAR_TOP" and r.fmt == "nuscenes"
        assert r.timestamp == want[r.token]["timestamp"]
    assert {r.split for r in ds.records} == {"trainval", "test"}
    assert sum(r.split == "test" for r in ds.records) == 20


def test_records_sorted_by_map_then_time_although_tables_are_not(root: Path) -> None:
    recs = open_dataset(root).records
    keys = [(r.map_name, r.timestamp) for r in recs]
    assert keys == sorted(keys)
    scenes = json.loads((root / "v1.0-trainval" / "scene.json").read_text())
    samples = {
        s["token"]: s["timestamp"]
        for s in json.loads((root / "v1.0-trainval" / "sample.json").read_text())
    }
    starts = [samples[s["first_sample_token"]] for s in scenes]
    assert starts != sorted(starts)  # the fixture really has scenes out of time order


def test_pose_map_scene_and_log_follow_the_references(root: Path) -> None:
    v = root / "v1.0-trainval"
    sd = {s["token"]: s for s in json.loads((v / "sample_data.json").read_text())}
    poses = {p["token"]: p for p in json.loads((v / "ego_pose.json").read_text())}
    sample = {s["token"]: s for s in json.loads((v / "sample.json").read_text())}
    scene = {s["token"]: s for s in json.loads((v / "scene.json").read_text())}
    log = {g["token"]: g for g in json.loads((v / "log.json").read_text())}
    for r in open_dataset(root, versions=["v1.0-trainval"]).records:
        pose = poses[sd[r.token]["ego_pose_token"]]
        sc = scene[sample[sd[r.token]["sample_token"]]["scene_token"]]
        assert r.translation == tuple(pose["translation"]) and r.rotation == tuple(pose["rotation"])
        assert (r.x, r.y) == tuple(pose["translation"][:2])
        assert (r.scene, r.map_name, r.log) == (
            sc["name"],
            log[sc["log_token"]]["location"],
            log[sc["log_token"]]["logfile"],
        )
        w, x, y, z = pose["rotation"]
        heading = np.array([1 - 2 * (y * y + z * z), 2 * (x * y + w * z)])  # first column of R
        assert r.yaw == pytest.approx(np.arctan2(heading[1], heading[0]), abs=1e-12)


def test_yaw_of_quaternion() -> None:
    half = 0.6
    assert yaw_of((np.cos(half), 0.0, 0.0, np.sin(half))) == pytest.approx(1.2)
    assert yaw_of((0.0, 0.0, 0.0, 1.0)) == pytest.approx(np.pi)
    assert yaw_of((2.0, 0.0, 0.0, 0.0)) == 0.0  # not normalised: same heading


def test_load_returns_the_file_points(root: Path) -> None:
    ds = open_dataset(root)
    r = ds.records[3]
    pts = ds.load(r)
    assert pts.dtype == np.float32 and pts.shape == (64, 5)
    np.testing.assert_array_equal(pts, np.fromfile(r.path, dtype=np.float32).reshape(-1, 5))


def test_versions_argument_and_test_split(root: Path) -> None:
    test = open_dataset(root, kind="nuscenes", versions=["v1.0-test"])
    assert len(test.records) == 20 and {r.split for r in test.records} == {"test"}
    assert [r.token for r in open_dataset(root, versions="v1.0-test").records] == [
        r.token for r in test.records
    ]
    with pytest.raises(
        DataError, match="v1.0-mini.*version folder does not exist.*v1.0-test, v1.0-trainval"
    ):
        open_dataset(root, versions=["v1.0-mini"])


def test_a_version_inside_another_is_listed_once(root: Path, tmp_path: Path) -> None:
    copy = tmp_path / "nus"
    shutil.copytree(root / "v1.0-trainval", copy / "v1.0-mini")
    shutil.copytree(root / "v1.0-trainval", copy / "v1.0-trainval")
    (copy / "samples").symlink_to(root / "samples")
    ds = open_dataset(copy)
    assert len(ds.records) == 20 and len({r.token for r in ds.records}) == 20
    assert any("already listed" in n for n in ds.notes)


def test_version_folder_instead_of_dataroot_says_pass_the_parent(root: Path) -> None:
    with pytest.raises(DataError, match="pass its parent folder"):
        open_dataset(root / "v1.0-test")
