"""Table 1 statistics (placecell.places.table1) and the ``placecell stats`` command."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from placecell.data.base import Dataset, ProblemLog, ScanRecord
from placecell.errors import ScanError
from placecell.places.protocols import make_split
from placecell.places.table1 import TABLE1_ROWS, check_scans, compute_stats, table1_rows

MAP_KEYS = {
    "n_train",
    "n_val",
    "n_val_matched",
    "n_test",
    "n_test_matched",
    "classes_db",
    "classes_val",
    "classes_test",
}


def rec(token, map_name, x, y, t, split="trainval") -> ScanRecord:
    return ScanRecord(
        token, map_name, token[:2], t, x, y, 0.0, Path(f"/nowhere/{token}.pcd.bin"), split=split
    )


def synthetic() -> list[ScanRecord]:
    """Two maps; map "b" has no test scans (like Holland Village in the paper)."""
    rng = np.random.default_rng(0)
    out = []
    for name, n, n_test in (("a", 40, 12), ("b", 21, 0)):
        for i in range(n):
            out.append(
                rec(f"{name}v{i}", name, float(rng.uniform(0, 8)), float(rng.uniform(0, 3)), i)
            )
        for i in range(n_test):
            out.append(
                rec(
                    f"{name}t{i}",
                    name,
                    float(rng.uniform(0, 12)),
                    float(rng.uniform(0, 3)),
                    1000 + i,
                    "test",
                )
            )
    return out


def cells(records) -> set:
    return {(int(np.floor(r.x)), int(np.floor(r.y))) for r in records}


def test_compute_stats_schema_and_numbers():
    records = synthetic()
    problems = ProblemLog()
    problems.add(
        records[3], ScanError(records[3].path, "truncated: 7 bytes is not a multiple of 20")
    )
    ds = Dataset("toy", Path("/nowhere"), records, problems)
    split = make_split(records)
    s = compute_stats(ds, split)
    json.dumps(s)  # JSON-ready
    assert s["protocol"] == "paper" and s["cell_size"] == 1.0
    assert s["classes_total"] == split.classes.num_classes
    assert set(s["maps"]) == {"a", "b"}
    for name, n, n_test in (("a", 40, 12), ("b", 21, 0)):
        m = s["maps"][name]
        assert set(m) >= MAP_KEYS
        mine = [r for r in records if r.map_name == name]
        trainval = sorted((r for r in mine if r.split == "trainval"), key=lambda r: r.timestamp)
        train, val = trainval[: n * 9 // 10], trainval[n * 9 // 10 :]
        test = [r for r in mine if r.split == "test"]
        assert (m["n_train"], m["n_val"], m["n_test"]) == (n * 9 // 10, n - n * 9 // 10, n_test)
        assert m["n_val_matched"] == sum(cells([r]) <= cells(train) for r in val)
        assert m["n_test_matched"] == sum(cells([r]) <= cells(train) for r in test)
        assert m["classes_db"] == len(cells(train))
        assert m["classes_val"] == len(cells(val)) and m["classes_test"] == len(cells(test))
        assert m["val_unmatched_fraction"] == pytest.approx(1 - m["n_val_matched"] / m["n_val"])
    assert s["maps"]["b"]["test_unmatched_fraction"] is None
    assert s["maps"]["a"]["n_test_matched"] < 12  # test scans reach x up to 12, training only 8
    assert s["total"]["classes_db"] == s["classes_total"]
    assert s["total"]["classes_per_train_scan"] == pytest.approx(
        s["classes_total"] / s["total"]["n_train"]
    )
    assert s["problems"]["total"] == 1 and s["problems"]["by_kind"] == {"truncated": 1}
    assert s["problems"]["listed"][0]["path"] == str(records[3].path)


def test_table1_rows_blank_test_rows_for_maps_without_test():
    records = synthetic()
    s = compute_stats(Dataset("toy", Path("/nowhere"), records), make_split(records))
    columns, rows = table1_rows(s)
    assert columns == ["", "a", "b", "total"]
    assert [r[0] for r in rows] == [label for label, _ in TABLE1_ROWS]
    by_label = {r[0]: r[1:] for r in rows}
    assert by_label["N Train"] == [36, 18, 54]
    assert by_label["N Test"] == [12, None, 12]
    assert by_label["C_DB"][2] == s["classes_total"]


def write_folder_dataset(root: Path) -> dict[str, Path]:
    """A real folder dataset (scans + poses.csv) on two
    maps, with one NaN scan and one truncated file."""
    rng = np.random.default_rng(1)
    root.mkdir()
    rows, bad = ["file,timestamp_s,x,y,map"], {}
    for m, name in enumerate(("north", "south")):
        for i in range(20):
            f = f"{name}_{i:03d}.bin"
            pts = rng.normal(0, 10, size=(100, 4)).astype(np.float32)
            if (m, i) == (0, 5):
                pts[7, 2] = np.nan
                bad["nan"] = root / f
            data = pts.tobytes()
            if (m, i) == (1, 3):
                data = data[:-6]
                bad["truncated"] = root / f
            (root / f).write_bytes(data)
            rows.append(f"{f},{100 * m + i * 0.5},{(i % 9) * 1.1},{m * 0.2},{name}")
    (root / "poses.csv").write_text("\n".join(rows) + "\n")
    return bad


def test_check_scans_finds_nan_and_skips_listed_problems(tmp_path):
    from placecell.data import open_dataset

    bad = write_folder_dataset(tmp_path / "scans")
    ds = open_dataset(tmp_path / "scans")
    assert [p.path for p in ds.problems.problems] == [bad["truncated"]]  # the listing sees the size
    found = check_scans(ds)
    assert [p.path for p in found.problems] == [bad["nan"]]  # loading sees the NaN, once
    s = compute_stats(ds, make_split(ds.records), found)
    assert s["problems"]["total"] == 2 and s["problems"]["checked_scans"]


def test_cli_stats_json_and_table(tmp_path):
    from placecell.cli import app

    bad = write_folder_dataset(tmp_path / "scans")
    runner = CliRunner()
    res = runner.invoke(
        app, ["stats", "--dataroot", str(tmp_path / "scans"), "--json", "--check-scans"]
    )
    assert res.exit_code == 0, res.output
    s = json.loads(res.stdout)  # exactly one JSON object on stdout
    assert {"protocol", "cell_size", "classes_total", "maps", "problems"} <= set(s)
    assert set(s["maps"]) == {"north", "south"}
    assert all(set(m) >= MAP_KEYS for m in s["maps"].values())
    assert s["maps"]["north"]["n_train"] == 18 and s["maps"]["north"]["n_val"] == 2
    assert s["problems"]["by_kind"] == {"non-finite values": 1, "truncated": 1}
    assert {p["path"] for p in s["problems"]["listed"]} == {str(p) for p in bad.values()}

    res = runner.invoke(
        app,
        ["stats", "--dataroot", str(tmp_path / "scans"), "--protocol", "lcpr", "--cell-size", "2"],
    )
    assert res.exit_code == 0, res.output
    for label in ("N′ Val", "C_q Test", "north", "south", "total", "unmatched", "truncated"):
        assert label in res.stdout

    res = runner.invoke(
        app, ["stats", "--dataroot", str(tmp_path / "scans"), "--protocol", "holdout"]
    )
    assert res.exit_code != 0 and "holdout_map" in res.output


def test_cli_stats_help_has_example():
    from placecell.cli import app

    res = CliRunner().invoke(app, ["stats", "--help"])
    assert res.exit_code == 0 and "placecell stats --dataroot" in res.output


def test_cli_stats_on_nuscenes_dataroot(tmp_path):
    """The paper protocol on a real nuScenes layout:
    version folders give the trainval / test split."""
    from nuscenes_fixture import LOCATIONS, write_nuscenes_fixture
    from placecell.cli import app
    from placecell.data import open_dataset

    root = write_nuscenes_fixture(tmp_path / "nuscenes", scenes=8, samples=10, sweeps=0, points=64)
    res = CliRunner().invoke(app, ["stats", "--dataroot", str(root), "--json"])
    assert res.exit_code == 0, res.output
    s = json.loads(res.stdout)
    assert sorted(s["maps"]) == sorted(LOCATIONS)
    records = open_dataset(root).records
    for loc, m in s["maps"].items():
        trainval = sorted(
            (r for r in records if r.map_name == loc and r.split == "trainval"),
            key=lambda r: (r.timestamp, r.token),
        )
        train, val = trainval[:18], trainval[18:]
        test = [r for r in records if r.map_name == loc and r.split == "test"]
        assert (m["n_train"], m["n_val"], m["n_test"]) == (18, 2, 20)
        assert m["n_val_matched"] == sum(cells([r]) <= cells(train) for r in val)
        assert m["n_test_matched"] == sum(cells([r]) <= cells(train) for r in test)
        expected = (len(cells(train)), len(cells(val)), len(cells(test)))
        assert (m["classes_db"], m["classes_val"], m["classes_test"]) == expected
    assert s["classes_total"] == sum(m["classes_db"] for m in s["maps"].values())
    assert s["problems"]["total"] == 0
