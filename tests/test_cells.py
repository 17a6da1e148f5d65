"""The cell-size study on the tiny world: one command writes md/json/png, class counts
fall as h grows, every number equals what the runs' retrievals.csv give, the pose-scored
queries are the same for every h, and a second call skips every finished run."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from helpers import tiny_overrides
from placecell.cli import app
from placecell.config import load_config
from placecell.errors import ConfigError
from placecell.evaluation.evaluate import recompute_from_csv
from placecell.evaluation.retrievals_csv import read_csv
from placecell.studies.cells import (
    CellPoint,
    cell_configs,
    check_radii,
    parse_floats,
    plan,
    run_cells,
)
from placecell.studies.sweep import parse_ints

OVERRIDES = tiny_overrides("train.epochs=1", "train.max_steps=2", "train.val_every=0")
POINTS = plan([1, 5], [0, 1], grid="cross", centre=(1.0, 1))  # h1-r0, h1-r1, h5-r1


def read(path: Path) -> dict:
    return json.loads(path.read_text())


@pytest.fixture(scope="module")
def study(tiny_world: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("cells") / "cells"
    return out, run_cells(
        None, tiny_world, POINTS, out, OVERRIDES, command="placecell bench cells (test)"
    )


def test_plan_grids_and_parsing() -> None:
    cross = plan([0.5, 1, 2, 5, 10], [0, 1, 2], "cross", centre=(1.0, 1))
    assert [p.name for p in cross] == [
        "h0.5-r1",
        "h1-r0",
        "h1-r1",
        "h1-r2",
        "h2-r1",
        "h5-r1",
        "h10-r1",
    ]
    full = plan([0.5, 1, 2, 5, 10], [0, 1, 2], "full")
    assert len(full) == 15 and set(cross) <= set(full)
    assert CellPoint(0.5, 2).overrides() == ["data.cell_size=0.5", "loss.neighbour_radius=2"]
    assert [p.name for p in POINTS] == ["h1-r0", "h1-r1", "h5-r1"]
    assert parse_floats("0.5, 1,10", "--cell-sizes") == [0.5, 1.0, 10.0]
    assert parse_ints("0,1,2", "--radii", minimum=0) == [0, 1, 2]
    with pytest.raises(
        ConfigError, match="--cell-sizes: expected a comma-separated list of positive numbers"
    ):
        parse_floats("1,0", "--cell-sizes")
    with pytest.raises(
        ConfigError, match="--radii: expected a comma-separated list of integers ≥ 0"
    ):
        parse_ints("1,-1", "--radii", minimum=0)
    with pytest.raises(ConfigError, match="--grid"):
        plan([1], [1], "diagonal")
    with pytest.raises(
        ConfigError, match="override 'data.cell_size=2': the cell-size study sets this key itself"
    ):
        run_cells(None, "nowhere", POINTS, Path("unused"), ["data.cell_size=2"])
    with pytest.raises(ConfigError, match=r"eval.radii \[5.0\] lack 2, 9, 18 m"):
        check_radii(load_config(None, ["eval.radii=[5]"]), "test config")


def test_coarser_levels_keep_their_multiple_of_h(tiny_world: Path) -> None:
    """The lite preset's 4 m and 16 m levels over 1 m cells: at h = 5 m they would not be whole
    multiples of h, so every point's levels scale with h (weights and radii kept)."""
    points = plan([0.5, 1, 5], [1], "cross", centre=(1.0, 1))
    cfgs = cell_configs("lite", tiny_world, points, ["train.epochs=1"])
    sizes = {p.cell_size: [lv.cell_size for lv in c.loss.levels] for p, c in zip(points, cfgs)}
    assert sizes == {0.5: [2.0, 8.0], 1.0: [4.0, 16.0], 5.0: [20.0, 80.0]}
    assert all([lv.weight for lv in c.loss.levels] == [1.0, 1.0] for c in cfgs)
    assert [c.data.cell_size for c in cfgs] == [0.5, 1.0, 5.0]
    # the user's own levels are scaled the same way; none stay none
    mine = cell_configs("lite", tiny_world, points, ["loss.levels=[{cell_size: 2, weight: 1}]"])
    assert [[lv.cell_size for lv in c.loss.levels] for c in mine] == [[1.0], [2.0], [10.0]]
    assert all(not c.loss.levels for c in cell_configs(None, tiny_world, points))


def test_study_writes_its_files_and_classes_fall_with_h(study: tuple[Path, dict]) -> None:
    out, result = study
    assert result == read(out / "cells.json")
    assert (out / "cells.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [e["name"] for e in result["entries"]] == [p.name for p in POINTS]
    assert all(e["status"] == "done" and e["action"] == "trained" for e in result["entries"])
    census = result["census"]
    assert census["1"]["all"]["classes"] > census["5"]["all"]["classes"] > 0
    for m, c in census["1"]["maps"].items():
        assert c["classes"] >= census["5"]["maps"][m]["classes"]
        # 5 m cells are unions of 1 m cells: a query matched at 1 m is matched at 5 m
        assert (
            c["matched"] <= census["5"]["maps"][m]["matched"]
            and c["queries"] == census["5"]["maps"][m]["queries"]
        )
    for e in result["entries"]:
        run = out / e["run"]
        assert load_config(run / "config.yaml").data.cell_size == e["cell_size"]
        assert load_config(run / "config.yaml").loss.neighbour_radius == e["radius"]
        assert e["training"]["num_classes"] == e["num_classes"] == e["census"]["all"]["classes"]
        assert e["training"]["train_scans"] == e["census"]["all"]["train_scans"]
        assert read(run / "eval-last" / "metrics.json")["cell_size"] == e["cell_size"]
    md = (out / "cells.md").read_text()
    assert "| h (m) | r | classes | scans/class | matched queries | train time | metric |" in md
    assert (
        "exact-pose distance" in md and "cell centre" in md and "placecell bench cells (test)" in md
    )
    assert result["levels"] == [] and "beside h (`loss.levels`, scaled with h): none" in md


def test_numbers_equal_the_runs_retrievals(study: tuple[Path, dict]) -> None:
    out, result = study
    scored = []
    for e in result["entries"]:
        csv = out / e["run"] / "eval-last" / "retrievals.csv"
        paper = recompute_from_csv(csv)["sets"]["val"]
        ret, _ = read_csv(csv.read_text())
        for rk, r in (("2", 2.0), ("9", 9.0), ("18", 18.0)):
            for m, mm in paper["maps"].items():
                assert (
                    e["cell"][rk]["recall@1"][m] == mm["radii"][rk]["recall@1"]
                )  # the paper's rule
                assert (
                    e["cell"][rk]["n_queries"][m]
                    == mm["n_queries"]
                    == e["census"]["maps"][m]["matched"]
                )
                # exact pose, the queries with a database scan within r (by hand from the CSV)
                rows = np.array(
                    [s == "val" and n == m for s, n in zip(ret.query_set, ret.map_name)]
                )
                rows &= ret.positives_pose[:, list(ret.radii).index(r)] > 0
                got = e["pose"][rk]["recall@1"][m]
                if rows.any():
                    assert got == pytest.approx(float(np.mean(ret.dist("pose")[rows, 0] <= r)))
                else:
                    assert got is None
                assert e["pose"][rk]["n_queries"][m] == int(rows.sum())
            # all queries: every scored val query once, whatever its map
            every = np.array([s == "val" for s in ret.query_set])
            every &= ret.positives_pose[:, list(ret.radii).index(r)] > 0
            assert e["pose"][rk]["n_queries"]["all"] == int(every.sum())
            assert e["pose"][rk]["recall@1"]["all"] == pytest.approx(
                float(np.mean(ret.dist("pose")[every, 0] <= r))
            )
        scored.append({rk: e["pose"][rk]["n_queries"] for rk in e["pose"]})
    assert all(s == scored[0] for s in scored)  # the same queries for every h and r
    assert sum(scored[0]["18"].values()) > 0


def test_rerun_skips_finished_runs(
    study: tuple[Path, dict], tiny_world: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out, result = study
    files = [
        out / e["run"] / name
        for e in result["entries"]
        for name in ("checkpoints/last.pt", "eval-last/metrics.json")
    ]
    before = [f.stat().st_mtime_ns for f in files]
    base = out.parent / "base.yaml"
    base.write_text("{}\n")
    args = [
        "bench",
        "cells",
        "--config",
        str(base),
        "--dataroot",
        str(tiny_world),
        "--cell-sizes",
        "1,5",
        "--radii",
        "0,1",
        "--grid",
        "cross",
        "--out",
        str(out),
        *OVERRIDES,
    ]
    monkeypatch.setattr(sys, "argv", ["/venv/bin/placecell", *args])
    monkeypatch.setenv("COLUMNS", "250")
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    assert "R@1 9 m" in res.output and "R@1 18 m" in res.output and "paper R@1 2 m" in res.output
    assert [f.stat().st_mtime_ns for f in files] == before
    again = read(out / "cells.json")
    assert [e["action"] for e in again["entries"]] == ["skipped"] * len(POINTS)
    assert [e["pose"] for e in again["entries"]] == [e["pose"] for e in result["entries"]]
    assert (
        again["command"].startswith("placecell bench cells --config") and again["grid"] == "cross"
    )
