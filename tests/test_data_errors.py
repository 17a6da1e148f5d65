"""Bad input: every error names the file, says what is
wrong and what to do; per-scan problems are counted."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from nuscenes_fixture import write_nuscenes_fixture
from placecell.data import open_dataset
from placecell.errors import DataError, ScanError


@pytest.fixture(scope="module")
def pristine(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_nuscenes_fixture(
        tmp_path_factory.mktemp("nus") / "nuscenes",
        versions=("v1.0-trainval",),
        scenes=2,
        samples=4,
        sweeps=1,
    )


@pytest.fixture
def root(pristine: Path, tmp_path: Path) -> Path:
    return Path(shutil.copytree(pristine, tmp_path / "nuscenes"))


def test_missing_table(root: Path) -> None:
    (root / "v1.0-trainval" / "scene.json").unlink()
    with pytest.raises(DataError) as exc:
        open_dataset(root)
    assert exc.value.path == root / "v1.0-trainval" / "scene.json"
    assert "missing table 'scene.json'" in str(exc.value) and "re-extract" in str(exc.value)


REC = '{"token": "a", "scene_token": "b"}'  # 34 characters; positions as json.loads reports them


@pytest.mark.parametrize(
    "text,where",
    [
        ('[\n  {"token": "a",\n   "timestamp": 1,,\n', "line 3 column 19: Expecting property name"),
        (f"[{REC}\n {REC}]", "line 2 column 2: Expecting ',' delimiter"),
        (f"[{REC}]\n]", "line 2 column 1: Extra data"),
        (f"[\n{REC},\n{REC},", "line 3 column 36: Expecting value"),  # cut short
        ("", "line 1 column 1: Expecting value"),
    ],
)
def test_table_that_does_not_parse_gives_line_and_column(root: Path, text: str, where: str) -> None:
    (root / "v1.0-trainval" / "sample.json").write_text(text)
    with pytest.raises(DataError, match=rf"sample.json: not valid JSON at {where}.*re-extract"):
        open_dataset(root)


def test_table_that_is_not_a_list_and_record_without_field(root: Path) -> None:
    (root / "v1.0-trainval" / "log.json").write_text('{"token": "x"}')
    with pytest.raises(DataError, match=r"log.json: expected a JSON list of records, found a dict"):
        open_dataset(root)
    (root / "v1.0-trainval" / "log.json").write_text('[{"token": "x"}]')
    with pytest.raises(DataError, match=r"log.json: a record lacks the field 'location'"):
        open_dataset(root)


def test_dangling_reference_names_both_tables(root: Path) -> None:
    path = root / "v1.0-trainval" / "ego_pose.json"
    poses = json.loads(path.read_text())
    path.write_text(json.dumps(poses[: len(poses) // 3]))
    with pytest.raises(
        DataError,
        match=r"sample_data.json: record \w+ references ego_pose \w+ that is not in ego_pose.json",
    ):
        open_dataset(root)


@pytest.mark.parametrize(
    "damage,problem",
    [
        (lambda p: p.unlink(), "missing file"),
        (lambda p: p.write_bytes(b""), "empty file: 0 bytes"),
        (
            lambda p: p.write_bytes(p.read_bytes()[:-7]),
            "truncated: 1273 bytes is not a multiple of 20",
        ),
        (lambda p: p.write_bytes(p.read_bytes()[: 20 * 10]), "too few points: 10 < 64"),
    ],
)
def test_bad_scan_file_is_counted_at_listing_and_raises_at_load(
    root: Path, damage, problem: str
) -> None:
    victim = open_dataset(root).records[2]
    damage(victim.path)
    ds = open_dataset(root)
    assert len(ds.records) == 8  # the tables still list it ...
    assert [(p.token, p.path) for p in ds.problems.problems] == [(victim.token, victim.path)]
    assert ds.problems.problems[0].problem.startswith(problem)  # ... and the problem log names it
    assert victim.token not in {r.token for r in ds.good_records()} and len(ds.good_records()) == 7
    with pytest.raises(ScanError) as exc:
        ds.load(ds.records[2])
    assert str(victim.path) in str(exc.value) and problem in str(exc.value)
    assert exc.value.hint  # says what to do
    for r in ds.good_records():  # not fatal: every other scan still loads
        assert ds.load(r).shape == (64, 5)


def test_nan_and_inf_points_raise_at_load(root: Path) -> None:
    ds = open_dataset(root)
    for r, bad in zip(ds.records[:2], (np.nan, np.inf)):
        pts = np.fromfile(r.path, dtype=np.float32).reshape(-1, 5)
        pts[5, 1], pts[9, 3] = bad, bad
        pts.tofile(r.path)
        with pytest.raises(
            ScanError,
            match=rf"{r.path.name}: non-finite values: 2 of 64 points hold NaN or inf\. "
            r"the scan is damaged",
        ):
            ds.load(r)
    assert len(open_dataset(root).problems) == 0  # listing is stat-only: NaNs are found at load


def test_folder_that_is_not_a_dataset(tmp_path: Path) -> None:
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(
        DataError, match="not a dataset folder this reader knows. supported layouts: nuScenes"
    ) as exc:
        open_dataset(tmp_path)
    assert exc.value.path == tmp_path
    with pytest.raises(DataError, match="no nuScenes version folder here"):
        open_dataset(tmp_path, kind="nuscenes")
    with pytest.raises(DataError, match="no sequences/NN/velodyne folders"):
        open_dataset(tmp_path, kind="kitti")
    with pytest.raises(DataError, match="dataset folder does not exist"):
        open_dataset(tmp_path / "nowhere")
    with pytest.raises(DataError, match="unknown dataset kind 'waymo'"):
        open_dataset(tmp_path, kind="waymo")


def test_scan_with_wrong_layout_in_a_folder_dataset(tmp_path: Path) -> None:
    np.zeros((100, 4), np.float32).tofile(tmp_path / "ok.bin")
    (tmp_path / "odd.bin").write_bytes(b"\0" * 1602)
    np.save(tmp_path / "obj.npy", np.zeros((100, 7)))
    (tmp_path / "poses.csv").write_text(
        "file,timestamp,x,y\nok.bin,0,0,0\nodd.bin,1,0,0\nobj.npy,2,0,0\n"
    )
    ds = open_dataset(tmp_path)
    assert ds.problems.counts() == {"truncated": 1}
    with pytest.raises(ScanError, match=r"obj.npy: 7 columns per point, expected 3 to 5"):
        ds.load(ds.records[2])
    assert ds.load(ds.records[0]).shape == (100, 5)
