"""Studies: the sweep's table equals each run's metrics files, a re-run skips what is done, an
interrupted sweep resumes (a new configuration trains, a stopped one continues from last.pt to the
weights of an uninterrupted run), and the quality table carries every radius and its provenance."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from helpers import assert_same_weights, make_loop_world, tiny_overrides
from placecell.cli import app
from placecell.config import load_config
from placecell.errors import ConfigError
from placecell.studies import provenance
from placecell.studies.runner import run_folders
from placecell.studies.sweep import parse_ints, parse_switches, plan, run_sweep
from placecell.studies.sweep_report import table

# the sweep sets the embedding size and the decimation itself
OVERRIDES = tiny_overrides(
    "train.epochs=1", "train.val_every=0", without=("model.embedding_dim", "augment.decimation")
)
POINTS = plan([16, 8], [2], [True], seeds=[0])  # two configurations


def read(path: Path) -> dict:
    return json.loads(path.read_text())


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_loop_world(tmp_path_factory.mktemp("loop") / "world")


@pytest.fixture(scope="module")
def swept(world: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("sweep") / "sweep"
    # 5 m, not 18 m: every scan of a 6 m-radius loop lies within 18 m of every other
    return out, run_sweep(
        None, world, POINTS, out, OVERRIDES, radius=5.0, command="placecell bench sweep (test)"
    )


def test_plan_and_parsing() -> None:
    points = plan([16, 512], [20, 10], [True, False], seeds=[0, 1])
    assert len(points) == 16 and points[0].name == "emb16-dec20-normon-seed0"
    assert points[0].overrides() == [
        "model.embedding_dim=16",
        "augment.decimation=20",
        "model.normalize=true",
        "train.seed=0",
    ]
    assert parse_ints("16, 512,1024", "--embedding") == [16, 512, 1024]
    assert parse_switches("on,off", "--normalize") == [True, False]
    with pytest.raises(
        ConfigError, match="--embedding: expected a comma-separated list of positive integers"
    ):
        parse_ints("16,big", "--embedding")
    with pytest.raises(ConfigError, match="--normalize"):
        parse_switches("maybe", "--normalize")
    with pytest.raises(
        ConfigError, match="override 'model.embedding_dim=32': the sweep sets this key itself"
    ):
        run_sweep(None, "nowhere", points, Path("unused"), ["model.embedding_dim=32"])


def test_table_has_one_row_group_per_config_equal_to_each_runs_metrics(
    swept: tuple[Path, dict],
) -> None:
    out, result = swept
    assert result == read(out / "sweep.json")
    assert [e["name"] for e in result["entries"]] == [p.name for p in POINTS]
    assert all(e["status"] == "done" and e["action"] == "trained" for e in result["entries"])
    assert (
        result["maps"] == ["loop-a", "loop-b"]
        and result["command"] == "placecell bench sweep (test)"
    )
    columns, rows = table(result)
    assert columns[:4] == ["emb size", "point decim", "emb norm", "metric"]
    assert len(rows) == 2 * len(POINTS)  # a Recall@1 row and a Recall@1 % row per configuration
    for i, entry in enumerate(result["entries"]):
        run = out / entry["run"]
        assert (
            run.name.startswith(entry["name"] + "-") and (run / "checkpoints" / "last.pt").is_file()
        )
        ev, tr = read(run / "eval-last" / "metrics.json"), read(run / "metrics.json")
        val = ev["metrics"]["sets"]["val"]
        r1, r1p = rows[2 * i], rows[2 * i + 1]
        assert r1[:4] == [entry["embedding"], 2, "on", "Recall@1"] and r1p[3] == "Recall@1 %"
        for j, name in enumerate(["loop-a", "loop-b"]):
            assert r1[4 + j] == val["maps"][name]["radii"]["5"]["recall@1"]
            assert r1p[4 + j] == val["maps"][name]["radii"]["5"]["recall@1%cls"]
        assert r1[6] == val["mean"]["radii"]["5"]["recall@1"]
        assert r1[7] == round(tr["history"][0]["seconds"])  # epoch time, whole seconds as the paper
        assert entry["training"]["parameters"] == tr["parameters"] > 0
        assert load_config(run / "config.yaml").model.embedding_dim == entry["embedding"]
    md = (out / "sweep.md").read_text()
    assert "| emb size | point decim | emb norm | metric | loop-a | loop-b | mean |" in md
    assert f"| {rows[0][4]:.3f} | {rows[0][5]:.3f} |" in md


def test_rerun_skips_finished_configs(
    swept: tuple[Path, dict], world: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out, result = swept
    files = [
        out / e["run"] / name
        for e in result["entries"]
        for name in ("checkpoints/last.pt", "eval-last/metrics.json")
    ]
    before = [f.stat().st_mtime_ns for f in files]
    args = [
        "bench",
        "sweep",
        "--config",
        str(_config_file(out)),
        "--dataroot",
        str(world),
        "--embedding",
        "16,8",
        "--decimation",
        "2",
        "--normalize",
        "on",
        "--radius",
        "5",
        "--out",
        str(out),
        *OVERRIDES,
    ]
    monkeypatch.setattr(sys, "argv", ["/venv/bin/placecell", *args])  # what the console script sees
    monkeypatch.setenv("COLUMNS", "200")
    again = CliRunner().invoke(app, args)
    assert again.exit_code == 0, again.output
    assert "Recall@1" in again.output and "loop-a" in again.output  # the rich table
    assert [
        f.stat().st_mtime_ns for f in files
    ] == before  # nothing retrained, nothing re-evaluated
    redone = read(out / "sweep.json")
    assert [e["action"] for e in redone["entries"]] == ["skipped", "skipped"]
    assert [e["recall@1"] for e in redone["entries"]] == [e["recall@1"] for e in result["entries"]]
    assert (
        redone["command"].startswith("placecell bench sweep --config")
        and "--radius 5" in redone["command"]
    )


def _config_file(out: Path) -> Path:
    """An empty YAML file: the sweep's base is the
    defaults, as in the fixture's run_sweep(None, ...)."""
    path = out.parent / "base.yaml"
    path.write_text("{}\n")
    return path


def test_interrupted_sweep_resumes(swept: tuple[Path, dict], world: Path, tmp_path: Path) -> None:
    reference, _ = swept
    out = tmp_path / "sweep"
    # the first configuration is killed after 3 of its 8 steps (max_steps stands in for the kill)
    first = run_sweep(None, world, POINTS[:1], out, [*OVERRIDES, "train.max_steps=3"], radius=5.0)
    assert first["entries"][0]["training"]["status"] == "stopped at train.max_steps=3"
    run = out / first["entries"][0]["run"]
    again = run_sweep(None, world, POINTS, out, OVERRIDES, radius=5.0)
    assert [e["action"] for e in again["entries"]] == ["resumed", "trained"]
    assert all(e["status"] == "done" for e in again["entries"])
    assert out / again["entries"][0]["run"] == run and len(run_folders(out, POINTS[0].name)) == 1
    assert f"resumed from {run / 'checkpoints' / 'last.pt'}" in (run / "train.log").read_text()
    for entry, ref in zip(again["entries"], read(reference / "sweep.json")["entries"]):
        assert_same_weights(
            out / entry["run"] / "checkpoints" / "last.pt",
            reference / ref["run"] / "checkpoints" / "last.pt",
        )
        assert entry["recall@1"] == ref["recall@1"]  # same weights, same evaluation


def test_a_run_with_other_settings_is_refused(swept: tuple[Path, dict], world: Path) -> None:
    out, _ = swept
    with pytest.raises(
        ConfigError, match=r"other settings \(train.lr: 0.001 in the run, 0.005 now"
    ):
        run_sweep(None, world, POINTS[:1], out, [*OVERRIDES, "train.lr=0.005"])


def test_quality_table_every_radius_with_provenance(
    world: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "quality"
    args = [
        "bench",
        "quality",
        "--config",
        str(_config_file(out)),
        "--dataroot",
        str(world),
        "--out",
        str(out),
        *OVERRIDES,
        "model.embedding_dim=16",
        "augment.decimation=2",
    ]
    monkeypatch.setattr(sys, "argv", ["/venv/bin/placecell", *args])
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    q = read(out / "quality.json")
    assert (
        q["command"].startswith("placecell bench quality --config") and "--dataroot" in q["command"]
    )
    assert (
        q["machine"]["cpu"] == provenance.cpu_model()
        and q["machine"]["torch"]
        and q["machine"]["cores"] >= 1
    )
    ev = read(Path(q["eval_file"]))
    for qset, tab in q["tables"].items():
        for name in ["loop-a", "loop-b"]:
            for r in ("2", "5", "9", "18", "25"):
                got = ev["metrics"]["sets"][qset]["maps"][name]["radii"][r]
                assert (
                    tab[name][r]["recall@1"] == got["recall@1"]
                    and tab[name][r]["recall@1%"] == got["recall@1%cls"]
                )
    md = (out / "quality.md").read_text()
    assert (
        "| map | queries | metric | 2 m | 5 m | 9 m | 18 m | 25 m |" in md
        and q["machine"]["cpu"] in md
    )


def test_a_failing_point_is_recorded_and_the_grid_goes_on(
    swept: tuple[Path, dict], world: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import shutil

    from placecell.studies import sweep

    out = tmp_path / "sweep"
    shutil.copytree(swept[0], out)  # copy2 keeps the mtimes: both runs stay trained and evaluated
    real = sweep.ensure_run

    def first_breaks(cfg, folder, name):  # noqa: ANN001, ANN202 - ensure_run's signature
        if name == POINTS[0].name:
            raise RuntimeError("out of memory (simulated)")
        return real(cfg, folder, name)

    monkeypatch.setattr(sweep, "ensure_run", first_breaks)
    result = run_sweep(None, world, POINTS, out, OVERRIDES, radius=5.0)
    assert [e["status"] for e in result["entries"]] == ["failed", "done"]
    assert result["entries"][0]["error"] == "RuntimeError: out of memory (simulated)"
    assert result["entries"][1]["action"] == "skipped" and "recall@1" not in result["entries"][0]
    _, rows = table(result)
    assert rows[0][-1] == "failed: RuntimeError: out of memory (simulated)"


def test_training_numbers_of_a_run_stopped_in_its_first_epoch_use_train_seconds(
    tmp_path: Path,
) -> None:
    from placecell.studies.runner import training_numbers

    (tmp_path / "metrics.json").write_text(
        json.dumps(
            {
                "status": "stopped at train.max_minutes=2.0",
                "history": [],
                "train_seconds": 118.5,
                "steps": 40,
            }
        )
    )
    numbers = training_numbers(tmp_path)
    assert numbers["train_s"] == 118.5 and numbers["epochs"] == 0 and numbers["epoch_s"] is None


def test_a_published_command_names_no_folder_of_this_machine(tmp_path):
    work = tmp_path / "work"
    argv = [
        "placecell",
        "bench",
        "realism",
        "--out",
        str(work / "runs" / "r"),
        f"data.dataroot={work / 'worlds' / 's'}",
        "--scans",
        "/elsewhere/scans",
    ]
    got = provenance.command_line(argv, cwd=work)
    assert got == (
        "placecell bench realism --out runs/r data.dataroot=worlds/s --scans /elsewhere/scans"
    )
