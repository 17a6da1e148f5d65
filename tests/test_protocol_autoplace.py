"""AutoPlace's time split (``protocol=autoplace``): earlier dates train and give a 1 m database,
later dates' keyframes are the queries, matched within 9 m."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from placecell.cli import app
from placecell.config import load_config
from placecell.data import open_dataset
from placecell.data.base import ScanRecord
from placecell.places.protocols import DAY_US, date_cut, make_split


def rec(token: str, day: int, second: int, x: float, y: float = 0.0, split: str = "trainval"):
    return ScanRecord(
        token,
        "town",
        f"s{day}",
        day * DAY_US + second * 1_000_000,
        x,
        y,
        0.0,
        Path(f"{token}.bin"),
        split=split,
    )


def autoplace_by_hand(records: list[ScanRecord]) -> dict[str, dict[str, list[str]]]:
    """AutoPlace's preprocess/split.py, written out plainly for one map after another: sort by
    time, cut the dates 70/30, grow the database frame by frame with a nearest-neighbour test
    against every database frame so far (join when farther than 1 m), keep a query when its
    nearest database frame is closer than 9 m."""
    out = {}
    for name in sorted({r.map_name for r in records}):
        recs = sorted(
            (r for r in records if r.map_name == name), key=lambda r: (r.timestamp, r.token)
        )
        days = sorted({r.timestamp // DAY_US for r in recs})
        n_db = min(max(math.floor(len(days) * 0.7), 1), len(days) - 1)
        early = [r for r in recs if r.timestamp // DAY_US < days[n_db]]
        late = [r for r in recs if r.timestamp // DAY_US >= days[n_db]]
        db = [early[0]]
        for r in early[1:]:
            if min(math.dist((r.x, r.y), (d.x, d.y)) for d in db) > 1.0:
                db.append(r)
        near = [q for q in late if min(math.dist((q.x, q.y), (d.x, d.y)) for d in db) < 9.0]
        out[name] = {
            "train": [r.token for r in early],
            "database": [r.token for r in db],
            "queries": sorted(r.token for r in late),
            "matched": sorted(q.token for q in near),
        }
    return out


def split_tokens(split) -> dict[str, dict[str, list[str]]]:
    return {
        name: {
            "train": [r.token for r in ms.train],
            "database": [r.token for r in ms.database],
            "queries": sorted(r.token for r in ms.val + ms.test),
            "matched": sorted(r.token for r in ms.val_matched + ms.test_matched),
        }
        for name, ms in split.maps.items()
    }


def test_a_hand_made_street_splits_as_computed_by_hand() -> None:
    # four dates; dates 0-1 train (⌊0.7·4⌋ = 2), dates 2-3 are queries
    recs = [
        rec("a0", 0, 0, 0.0),
        rec("a1", 0, 1, 0.6),
        rec("a2", 0, 2, 1.5),
        rec("a3", 0, 3, 3.0),
        rec("b0", 1, 0, 0.2),
        rec("b1", 1, 1, 4.5),
        rec("c0", 2, 0, 0.1),
        rec("c1", 2, 1, 12.0),
        rec("c2", 2, 2, 13.4),
        rec("d0", 3, 0, 30.0, split="test"),
        rec("d1", 3, 1, 5.0, split="test"),
    ]
    split = make_split(recs, "autoplace")
    ms = split.maps["town"]
    assert [r.token for r in ms.train] == ["a0", "a1", "a2", "a3", "b0", "b1"]
    # a1 is 0.6 m from a0 and b0 0.2 m: left out; a2 at 1.5 m, a3 at 1.5 m from a2, b1 at 1.5 m join
    assert [r.token for r in ms.database] == ["a0", "a2", "a3", "b1"]
    assert [r.token for r in ms.val] == ["c0", "c1", "c2"] and [r.token for r in ms.test] == [
        "d0",
        "d1",
    ]
    # c1 is 7.5 m from b1 (< 9 m); c2 8.9 m; d0 25.5 m: unmatched; d1 0.5 m
    assert [r.token for r in ms.val_matched] == ["c0", "c1", "c2"]
    assert [r.token for r in ms.test_matched] == ["d1"] and [
        r.token for r in ms.test_unmatched
    ] == ["d0"]
    assert split.classes.num_classes == 4  # the training scans' cells: x = 0, 0, 1, 3, 0, 4


def test_the_tiny_world_splits_as_autoplace_by_hand(tiny_world: Path) -> None:
    records = open_dataset(tiny_world).records
    split = make_split(records, "autoplace")
    assert split_tokens(split) == autoplace_by_hand(records)
    for ms in split.maps.values():
        assert ms.database and {r.token for r in ms.database} <= {r.token for r in ms.train}
        last_train = max(r.timestamp for r in ms.train) // DAY_US
        assert all(q.timestamp // DAY_US > last_train for q in ms.val + ms.test)


def test_dates_are_cut_70_30_with_one_date_at_least_on_each_side() -> None:
    assert date_cut([rec(f"t{d}", d, 0, 0.0) for d in range(10)]) == 7
    assert date_cut([rec(f"t{d}", d, 0, 0.0) for d in range(2)]) == 1
    assert date_cut([rec(f"t{d}", d, 0, 0.0) for d in range(3)]) == 2
    with pytest.raises(ValueError, match="1 date.*use protocol lcpr"):
        date_cut([rec("t0", 5, 0, 0.0), rec("t1", 5, 9, 1.0)])


def test_commands_take_the_protocol_and_refuse_one_date_clearly(
    tiny_world: Path, tmp_path: Path
) -> None:
    ok = CliRunner().invoke(
        app, ["stats", "--dataroot", str(tiny_world), "--protocol", "autoplace", "--json"]
    )
    assert ok.exit_code == 0, ok.output
    folder = tmp_path / "one-day"
    folder.mkdir()
    for i in range(3):
        np.random.default_rng(i).normal(size=(200, 4)).astype("float32").tofile(folder / f"{i}.bin")
    (folder / "poses.csv").write_text("file,timestamp,x,y\n0.bin,0,0,0\n1.bin,1,5,0\n2.bin,2,9,0\n")
    bad = CliRunner().invoke(app, ["stats", "--dataroot", str(folder), "--protocol", "autoplace"])
    assert (
        bad.exit_code != 0 and "use protocol lcpr" in bad.output and "Traceback" not in bad.output
    )


def test_it_scores_by_exact_pose_unless_told_otherwise(tiny_world: Path, tmp_path: Path) -> None:
    assert load_config(None, ["data.protocol=autoplace"]).eval.distance == "pose"
    assert (
        load_config(None, ["data.protocol=autoplace", "eval.distance=cell"]).eval.distance == "cell"
    )
    assert load_config(None).eval.distance == "cell"
    out = tmp_path / "sc"
    args = ["evaluate", "--method", "scan-context", "--dataroot", str(tiny_world)]
    res = CliRunner().invoke(app, [*args, "--protocol", "autoplace", "--out", str(out)])
    assert res.exit_code == 0, res.output
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["protocol"] == "autoplace" and metrics["metrics"]["distance"] == "pose"
