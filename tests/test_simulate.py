"""The simulated nuScenes dataroot: tables, links, files, determinism, markers, devkit."""

from __future__ import annotations

import hashlib
import json
import os
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

from placecell.errors import DataError
from placecell.sim.nuscenes_writer import TABLES
from placecell.sim.profiles import PROFILES, MapProfile, Profile
from placecell.sim.simulate import MARKER, read_marker, simulate

VERSIONS = ("v1.0-trainval", "v1.0-test")
FIELDS = {  # what the devkit and the nuScenes schema need in every record
    "attribute": {"token", "name", "description"},
    "calibrated_sensor": {"token", "sensor_token", "translation", "rotation", "camera_intrinsic"},
    "category": {"token", "name", "description"},
    "ego_pose": {"token", "timestamp", "rotation", "translation"},
    "instance": {
        "token",
        "category_token",
        "nbr_annotations",
        "first_annotation_token",
        "last_annotation_token",
    },
    "log": {"token", "logfile", "vehicle", "date_captured", "location"},
    "map": {"token", "log_tokens", "category", "filename"},
    "sample": {"token", "timestamp", "prev", "next", "scene_token"},
    "sample_annotation": {
        "token",
        "sample_token",
        "instance_token",
        "visibility_token",
        "attribute_tokens",
        "translation",
        "size",
        "rotation",
        "prev",
        "next",
        "num_lidar_pts",
        "num_radar_pts",
    },
    "sample_data": {
        "token",
        "sample_token",
        "ego_pose_token",
        "calibrated_sensor_token",
        "timestamp",
        "fileformat",
        "is_key_frame",
        "height",
        "width",
        "filename",
        "prev",
        "next",
    },
    "scene": {
        "token",
        "log_token",
        "nbr_samples",
        "first_sample_token",
        "last_sample_token",
        "name",
        "description",
    },
    "sensor": {"token", "channel", "modality"},
    "visibility": {"token", "level", "description"},
}


def _load(root: Path, version: str) -> dict[str, list[dict]]:
    return {t: json.loads((root / version / f"{t}.json").read_text()) for t in TABLES}


def _hashes(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.fixture()
def micro(monkeypatch) -> str:
    """A few-second profile (3 keyframes per scene, coarse azimuth) for the slow paths."""
    maps = {
        loc: MapProfile(
            extent=m.extent,
            logs=m.logs,
            test_logs=m.test_logs,
            scenes_per_log=(1, 1),
            keyframes_per_scene=(3,),
        )
        for loc, m in PROFILES["tiny"].maps.items()
    }
    monkeypatch.setitem(
        PROFILES, "micro", Profile(name="micro", description="test", n_azimuth=90, maps=maps)
    )
    return "micro"


def test_all_tables_in_both_versions(street_world):
    for version in VERSIONS:
        tables = _load(street_world, version)
        for name, rows in tables.items():
            for row in rows:
                assert FIELDS[name] <= set(row), (version, name, FIELDS[name] - set(row))
        tokens = [r["token"] for name, rows in tables.items() if name != "visibility" for r in rows]
        assert all(re.fullmatch("[0-9a-f]{32}", t) for t in tokens)
        for name, rows in tables.items():
            assert len({r["token"] for r in rows}) == len(rows), name
        assert {p["token"] for p in tables["ego_pose"]} == {
            sd["token"] for sd in tables["sample_data"]
        }
        assert [v["token"] for v in tables["visibility"]] == ["1", "2", "3", "4"]
        sensors = {r["channel"]: r["modality"] for r in tables["sensor"]}
        assert len(sensors) == 12 and sensors["LIDAR_TOP"] == "lidar"
        assert sum(m == "camera" for m in sensors.values()) == 6
        assert sum(m == "radar" for m in sensors.values()) == 5
        for m in tables["map"]:
            assert (street_world / m["filename"]).is_file()
        assert all("simulated" in log["vehicle"] for log in tables["log"])
    test_locations = {log["location"] for log in _load(street_world, "v1.0-test")["log"]}
    assert "singapore-hollandvillage" not in test_locations and len(test_locations) == 3


def test_links_and_files(street_world):
    for version in VERSIONS:
        t = _load(street_world, version)
        samples = {s["token"]: s for s in t["sample"]}
        for scene in t["scene"]:
            assert scene["name"].startswith("scene-") and len(scene["name"]) == 10
            chain, tok = [], scene["first_sample_token"]
            while tok:
                chain.append(samples[tok])
                tok = samples[tok]["next"]
            assert (
                len(chain) == scene["nbr_samples"]
                and chain[-1]["token"] == scene["last_sample_token"]
            )
            assert all(a["timestamp"] < b["timestamp"] for a, b in zip(chain, chain[1:]))
            assert all(b["prev"] == a["token"] for a, b in zip(chain, chain[1:]))
        poses = {p["token"]: p for p in t["ego_pose"]}
        for sd in t["sample_data"]:
            assert sd["is_key_frame"] and sd["filename"].startswith("samples/LIDAR_TOP/")
            assert "__LIDAR_TOP__" in sd["filename"] and sd["filename"].endswith(".pcd.bin")
            assert (
                sd["ego_pose_token"] == sd["token"]
                and poses[sd["token"]]["timestamp"] == sd["timestamp"]
            )
            assert samples[sd["sample_token"]]["timestamp"] == sd["timestamp"]
        sd = t["sample_data"][0]
        pts = np.fromfile(street_world / sd["filename"], dtype=np.float32)
        assert pts.size % 5 == 0
        pts = pts.reshape(-1, 5)
        assert len(pts) > 2000 and pts[:, 3].min() >= 0 and pts[:, 3].max() <= 255
        assert set(np.unique(pts[:, 4]).astype(int)) <= set(range(32))
        assert np.percentile(np.linalg.norm(pts[:, :3], axis=1), 99) <= 70.5


def test_scenes_not_in_time_order_and_annotations(street_world):
    t = _load(street_world, "v1.0-trainval")
    samples = {s["token"]: s for s in t["sample"]}
    first = [samples[s["first_sample_token"]]["timestamp"] for s in t["scene"]]
    assert first != sorted(first)
    anns = t["sample_annotation"]
    assert anns, "moving cars and pedestrians are annotated"
    cats = {c["token"]: c["name"] for c in t["category"]}
    inst = {i["token"]: i for i in t["instance"]}
    assert {cats[inst[a["instance_token"]]["category_token"]] for a in anns} >= {"vehicle.car"}
    assert sum(a["num_lidar_pts"] > 0 for a in anns) > len(anns) / 3


def test_marker_and_readme(street_world):
    marker = read_marker(street_world)
    assert marker["status"] == "complete" and marker["profile"] == "tiny" and marker["seed"] == 0
    assert marker["sparse_sweeps"] == []
    sizes = [p.stat().st_size for p in (street_world / "samples" / "LIDAR_TOP").iterdir()]
    assert len(sizes) == marker["sweeps_written"] and min(sizes) >= 2000 * 20  # never boxed in
    assert "SIMULATED" in (street_world / "README.md").read_text()
    kf = marker["keyframes"]
    assert sum(c["trainval"] + c["test"] for c in kf.values()) == sum(
        len(_load(street_world, v)["sample"]) for v in VERSIONS
    )


def test_same_seed_same_bytes(street_world, tmp_path):
    again = simulate("tiny", seed=0, out=tmp_path / "again")
    assert _hashes(again) == _hashes(street_world)


def test_existing_folders(street_world, tmp_path):
    stamp = (street_world / MARKER).stat().st_mtime_ns
    assert simulate("tiny", seed=0, out=street_world) == street_world  # already there: untouched
    assert (street_world / MARKER).stat().st_mtime_ns == stamp
    with pytest.raises(DataError, match="seed 0"):
        simulate("tiny", seed=1, out=street_world)
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    with pytest.raises(DataError, match="no placecell simulated world"):
        simulate("tiny", seed=0, out=foreign)
    assert (foreign / "notes.txt").read_text() == "mine"


def test_a_world_of_another_revision_is_reused_with_a_warning(micro, tmp_path, capsys):
    """An older simulator's world may be large: it is kept, and the warning says how to get
    the current one."""
    from placecell.sim.simulate import REVISION

    root = simulate(micro, seed=1, out=tmp_path / "w")
    marker = read_marker(root)
    assert marker["revision"] == REVISION
    del marker["revision"]  # as the worlds of revision 1 were written
    (root / MARKER).write_text(json.dumps(marker))
    capsys.readouterr()
    assert simulate(micro, seed=1, out=root) == root
    said = " ".join(capsys.readouterr().err.split())
    assert f"revision 1, not the current {REVISION}" in said and "Delete the folder" in said


def test_half_written_world_is_redone(micro, tmp_path):
    root = simulate(micro, seed=1, out=tmp_path / "w")
    marker = read_marker(root)
    marker["status"] = "writing"
    (root / MARKER).write_text(json.dumps(marker))
    (root / "samples" / "LIDAR_TOP" / "junk.pcd.bin").write_bytes(b"x")
    simulate(micro, seed=1, out=root)
    assert read_marker(root)["status"] == "complete"
    assert not (root / "samples" / "LIDAR_TOP" / "junk.pcd.bin").exists()


def test_sweeps(micro, tmp_path):
    root = simulate(micro, seed=2, out=tmp_path / "s", sweeps=True)
    t = _load(root, "v1.0-trainval")
    keys = [sd for sd in t["sample_data"] if sd["is_key_frame"]]
    sweeps = [sd for sd in t["sample_data"] if not sd["is_key_frame"]]
    assert len(keys) == len(t["sample"]) and len(sweeps) >= 8 * len(keys) // 2
    assert all(sd["filename"].startswith("sweeps/LIDAR_TOP/") for sd in sweeps)
    assert all((root / sd["filename"]).is_file() for sd in sweeps[:20])
    by_token = {sd["token"]: sd for sd in t["sample_data"]}
    sd = keys[-1]
    while sd["prev"]:  # a keyframe's prev chain runs back through the 20 Hz sweeps
        prev = by_token[sd["prev"]]
        assert 40_000 <= sd["timestamp"] - prev["timestamp"] <= 60_000
        sd = prev


def _devkit_python() -> str | None:
    for cand in (
        os.environ.get("PLACECELL_DEVKIT_PYTHON"),
        "/tmp/devkit/bin/python",
        str(Path(__file__).resolve().parents[1] / ".venv-devkit" / "bin" / "python"),
    ):
        if cand and Path(cand).is_file():
            return cand
    return None


@pytest.mark.devkit
def test_official_devkit_loads_it(street_world):
    python = _devkit_python()
    if python is None:
        pytest.skip("nuscenes-devkit venv not found (make devkit, or set PLACECELL_DEVKIT_PYTHON)")
    code = (
        "import sys\nfrom nuscenes.nuscenes import NuScenes\n"
        "from nuscenes.utils.data_classes import LidarPointCloud\n"
        "for v in ('v1.0-trainval', 'v1.0-test'):\n"
        "    n = NuScenes(v, dataroot=sys.argv[1], verbose=False)\n"
        "    s = n.get('sample', n.scene[0]['first_sample_token'])\n"
        "    pc = LidarPointCloud.from_file(n.get_sample_data_path(s['data']['LIDAR_TOP']))\n"
        "    print(v, len(n.sample), *pc.points.shape)\n"
    )
    out = subprocess.run(
        [python, "-c", code, str(street_world)], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    for line in out.stdout.strip().splitlines():
        version, n_samples, rows, n_points = line.split()
        assert int(n_samples) == len(_load(street_world, version)["sample"])
        assert int(rows) == 4 and int(n_points) > 2000  # devkit keeps x, y, z, intensity


@pytest.mark.slow
def test_workers_give_the_same_bytes(street_world, tmp_path):
    parallel = simulate("tiny", seed=0, out=tmp_path / "par", workers=2)
    assert _hashes(parallel) == _hashes(street_world)


def test_some_sweeps_leave_the_keyframes_as_they_were(micro, tmp_path):
    """Two sweeps per keyframe: the keyframes are the same bytes as a world without sweeps, and
    each sweep belongs to the sample of the keyframe after it, as in nuScenes."""
    plain = simulate(micro, seed=3, out=tmp_path / "plain")
    root = simulate(micro, seed=3, out=tmp_path / "two", sweeps=2)
    assert read_marker(root)["sweeps"] == 2
    t = _load(root, "v1.0-trainval")
    keys = {sd["token"]: sd for sd in t["sample_data"] if sd["is_key_frame"]}
    sweeps = [sd for sd in t["sample_data"] if not sd["is_key_frame"]]
    first = sum(1 for sd in keys.values() if not sd["prev"])  # scenes' first keyframes
    assert len(sweeps) == 2 * (len(keys) - first)
    for sd in keys.values():
        assert (plain / sd["filename"]).read_bytes() == (root / sd["filename"]).read_bytes()
    key_of_sample = {sd["sample_token"]: sd for sd in keys.values()}
    for sd in sweeps:
        after = key_of_sample[sd["sample_token"]]
        assert 0 < after["timestamp"] - sd["timestamp"] < 500_000
    with pytest.raises(ValueError, match="0..9"):
        simulate(micro, seed=3, out=tmp_path / "ten", sweeps=10)
