"""bench compare: one command trains both objectives on one encoder, evaluates them and
Scan Context on the same queries, and writes a table whose every number equals a
recomputation from the runs' retrievals.csv; the snapshot curve gives the time to 95 %;
a second call skips everything; only the objective differs between the two objectives'
configs; the runner counts a run stopped by its time budget as done."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from helpers import tiny_overrides
from placecell.cli import app
from placecell.config import load_config
from placecell.config.presets import preset_dir
from placecell.errors import ConfigError
from placecell.evaluation import metrics as M
from placecell.evaluation.evaluate import recompute_from_csv
from placecell.evaluation.retrievals_csv import read_csv
from placecell.runs import RunDir
from placecell.studies.compare import plan, point_configs, run_compare, snapshot_every
from placecell.studies.compare_collect import POOLED, PR_RADII, RADIUS_TABLE, TABLE_RADII, stats
from placecell.studies.compare_measure import (
    evaluate_snapshots,
    radius_curve,
    read_snapshots,
    time_to_fraction,
)
from placecell.studies.runner import config_differences, run_folders, training_done

REPO = Path(__file__).resolve().parents[1]
LITE, CONTRASTIVE = preset_dir() / "lite.yaml", preset_dir() / "lite-contrastive.yaml"
OVERRIDES = tiny_overrides("train.epochs=1", "train.max_steps=4", "train.val_every=0")
POINTS = plan(["pointnet2"], ["classification", "contrastive"], seeds=[0])


def read(path: Path) -> dict:
    return json.loads(path.read_text())


def _csv_lines(folder: Path) -> list[str]:
    return [ln for ln in (folder / "retrievals.csv").read_text().splitlines() if ln[:1] != "#"]


@pytest.fixture(scope="module")
def compared(tiny_world: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("compare") / "cmp"
    res = CliRunner().invoke(
        app,
        [
            "bench",
            "compare",
            "--dataroot",
            str(tiny_world),
            "--config",
            str(LITE),
            "--contrastive-config",
            str(CONTRASTIVE),
            "--seeds",
            "1",
            "--encoders",
            "pointnet2",
            "--snapshots",
            "2",
            "--latency-queries",
            "8",
            "--out",
            str(out),
            *OVERRIDES,
        ],
    )
    assert res.exit_code == 0, (res.output, res.exception)
    return out, read(out / "compare.json")


def _run(out: Path, name: str) -> RunDir:
    return RunDir(run_folders(out, name)[0])


def test_command_writes_the_table_the_plots_and_every_method(compared: tuple[Path, dict]) -> None:
    out, result = compared
    for png in ("recall_vs_time.png", "recall_vs_radius.png", "precision_recall.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [m["method"] for m in result["methods"]] == [
        "pointnet2-classification",
        "pointnet2-contrastive",
        "scan-context",
    ]
    assert (
        all(m["status"] == "done" for m in result["methods"])
        and result["same_queries"]
        and not result["errors"]
    )
    assert [m["runs"][0]["action"] for m in result["methods"][:2]] == ["trained", "trained"]
    for m in result["methods"]:
        lat = m["latency"]
        assert lat["queries"] > 0 and lat["encode+search_p50_ms"] > 0 and lat["load_failures"] == 0
    # a trained method's latency searches the database
    # index its evaluation kept, instead of embedding again
    assert [m["latency"].get("index_source") for m in result["methods"][:2]] == [
        "kept by the evaluation"
    ] * 2
    trained = result["methods"][0]
    assert (
        trained["parameters"] > trained["query_parameters"] > 0
    )  # the class head is training-only
    md = (out / "compare.md").read_text()
    assert (
        "| pointnet2-contrastive | PointNet++ | contrastive | 1 |" in md
        and "Who wins at each radius:" in md
        and "## All matched queries pooled" in md
    )
    assert (
        "schedule with `train.epochs=1`, `train.max_steps=4`; 2 evenly spaced snapshot(s)" in md
    )  # how far runs went
    assert [w["radius"] for w in result["winners"]] == list(RADIUS_TABLE)
    assert set(result["objective_duels"]["pointnet2"]) == set(RADIUS_TABLE)
    best = max(result["methods"], key=lambda m: m["recall@1"]["mean"]["18"]["mean"])["recall@1"][
        "mean"
    ]["18"]["mean"]
    assert next(w for w in result["winners"] if w["radius"] == "18")["value"] == best


def test_every_number_equals_a_recomputation_from_retrievals_csv(
    compared: tuple[Path, dict],
) -> None:
    out, result = compared
    for m in result["methods"]:
        (run,) = m["runs"]
        folder = (
            out / "scan-context"
            if m["method"] == "scan-context"
            else _run(out, run["name"]).root / "eval-last"
        )
        val = recompute_from_csv(folder / "retrievals.csv")["sets"]["val"]
        for name, mm in {**val["maps"], "mean": val["mean"]}.items():
            for rk, row in mm["radii"].items():
                assert run["recall@1"][name][rk] == row["recall@1"]
                assert run["recall@1%"][name][rk] == row["recall@1%cls"]
                assert run["f1max"][name][rk] == row.get("pr_f1max")
                assert (
                    m["recall@1"][name][rk]
                    == {
                        "mean": row["recall@1"],
                        "std": None,
                        "min": row["recall@1"],
                        "max": row["recall@1"],
                        "n": 1,
                    }
                    or row["recall@1"] is None
                )
        curve = m["radius_curve"]
        for rk in RADIUS_TABLE:  # the 1–25 m curve passes through the evaluated radii
            assert curve["recall@1"][curve["radii"].index(float(rk))] == pytest.approx(
                val["mean"]["radii"][rk]["recall@1"]
            )
        assert radius_curve(folder / "retrievals.csv", [18.0])["mean"] == [
            val["mean"]["radii"]["18"]["recall@1"]
        ]
        rows = [r for r in csv.DictReader(_csv_lines(folder)) if r["query_set"] == "val"]
        matched = [r for r in rows if r["matched"] == "1"]
        for rk in TABLE_RADII:  # pooled: the share of all matched queries, whatever their map
            hits = sum(float(r["dist_cell"].split(";")[0]) <= float(rk) for r in matched)
            assert run[POOLED]["all"][rk] == pytest.approx(hits / len(matched))
            assert m[POOLED]["all"][rk]["mean"] == pytest.approx(hits / len(matched))


def test_unmatched_query_table_is_the_per_map_f1max_and_its_counts(
    compared: tuple[Path, dict],
) -> None:
    out, result = compared
    md = (out / "compare.md").read_text()
    assert "## Unmatched queries" in md and "![precision-recall](precision_recall.png)" in md
    for m in result["methods"]:
        (run,) = m["runs"]
        folder = (
            out / "scan-context"
            if m["method"] == "scan-context"
            else _run(out, run["name"]).root / "eval-last"
        )
        maps = recompute_from_csv(folder / "retrievals.csv")["sets"]["val"]["maps"]
        assert m["pr"]["n_unmatched"]["mean"] == sum(mm["n_unmatched"] for mm in maps.values())
        for rk in PR_RADII:
            rows = [mm["radii"][rk] for mm in maps.values()]
            f1 = [
                r["pr_f1max"] for r in rows if r.get("pr_f1max") is not None
            ]  # a map with no positive has none
            assert m["pr"][rk]["pr_f1max"]["mean"] == (pytest.approx(np.mean(f1)) if f1 else None)
            for key in (
                "pr_accepted",
                "pr_true_positives",
                "pr_unmatched_accepted",
                "pr_positives",
            ):
                assert m["pr"][rk][key]["mean"] == sum(r.get(key) or 0 for r in rows)
            if f1:
                assert f"| {m['method']} | {rk} m | {np.mean(f1):.3f} |" in md
        # the plotted curve pools every val query of every map, unmatched ones included
        ret, meta = read_csv((folder / "retrievals.csv").read_text())
        val = ret.subset(np.array([q == "val" for q in ret.query_set]))
        curve = m["pr_curve"]
        assert curve["n_queries"] == len(val) and curve["n_unmatched"] == int(
            (~val.matched.astype(bool)).sum()
        )
        assert len(curve["precision"]) == len(curve["recall"]) > 0 and max(curve["recall"]) <= 1.0
        assert curve["f1max"] == pytest.approx(
            max(
                2 * p * r / (p + r) if p + r else 0.0
                for p, r in zip(curve["precision"], curve["recall"])
            )
        )
        # the novelty bands partition the queries; matched
        # queries reach their Recall@1 of metrics.json
        bands = m["novelty"]
        assert sum(b["queries"] for b in bands) == len(val) and bands[0]["queries"] == int(
            val.matched.sum()
        )
        assert bands[2]["top1_within_2"] in (
            0.0,
            None,
        )  # no database scan within 2 m: never correct there
        assert bands[3]["top1_within_18"] in (0.0, None)  # nor within 18 m
        hit = M.hits(val.subset(val.matched.astype(bool)).dist(meta["distance"]), 1, 18.0).mean()
        assert bands[0]["top1_within_18"] == pytest.approx(hit)
    assert "By how new the place is" in md


def test_snapshot_curve_and_time_to_95(compared: tuple[Path, dict]) -> None:
    out, result = compared
    for m in result["methods"][:2]:
        (run,) = m["runs"]
        rd = _run(out, run["name"])
        assert (
            read(rd.root / "compare-plan.json")["snapshot_every"] == 2
        )  # max_steps 4, about 2 snapshots
        snaps = read_snapshots(rd.root)
        # step 0 is the untrained model; the curve starts there
        assert [s["step"] for s in snaps] == [0, 2, 4] == [p["step"] for p in run["curve"]]
        assert snaps[0]["samples"] == 0 and snaps[0]["train_seconds"] == 0
        assert all(
            (rd.root / "eval-snapshots" / f"step-{s['step']:07d}.json").is_file() for s in snaps
        )
        # the last snapshot is the final model: its point comes from the full evaluation,
        # and scoring the snapshot itself on the val queries gives the same numbers
        assert run["curve"][-1]["from"] == str(rd.root / "eval-last" / "metrics.json")
        last = rd.root / "eval-snapshots" / "step-0000004.json"
        shutil.copy(last, rd.root / "kept.json")
        last.unlink()
        rescored = evaluate_snapshots(rd.root, (2.0, 9.0, 18.0))[-1]
        shutil.move(rd.root / "kept.json", last)
        assert (
            rescored["recall@1"] == pytest.approx(run["curve"][-1]["recall@1"])
            and "from" not in rescored
        )
        assert rescored["recall@1"]["18"] == pytest.approx(run["recall@1"]["mean"]["18"])
        final = run["recall@1"]["mean"]["18"]
        expect = time_to_fraction(
            [(p["train_seconds"], p["recall@1"]["18"]) for p in run["curve"]], final
        )
        assert run["time_to_95_s"] == expect is not None and m["time_to_95_s"]["mean"] == expect
        assert run["train_seconds"] == snaps[-1]["train_seconds"]


def test_second_call_skips_finished_work_and_redoes_only_what_is_missing(
    compared: tuple[Path, dict], tiny_world: Path
) -> None:
    out, _ = compared
    files = [
        p
        for p in out.rglob("*")
        if p.is_file() and p.suffix in (".pt", ".json", ".csv") and p.name not in ("compare.json",)
    ]
    before = {p: p.stat().st_mtime_ns for p in files}
    again = run_compare(
        LITE,
        tiny_world,
        POINTS,
        out,
        OVERRIDES,
        contrastive_config=CONTRASTIVE,
        snapshots=2,
        latency_queries=8,
        command="again",
    )
    assert [m["runs"][0]["action"] for m in again["methods"][:2]] == ["skipped", "skipped"]
    assert {p: p.stat().st_mtime_ns for p in files} == before
    # a compare killed before a snapshot's evaluation
    # and the final evaluation: only those are redone
    rd = _run(out, POINTS[1].name)
    (rd.root / "eval-snapshots" / "step-0000002.json").unlink()
    shutil.rmtree(rd.root / "eval-last")
    # --no-snapshot-evals: the final model is evaluated again, the snapshot is left unscored
    again = run_compare(
        LITE,
        tiny_world,
        POINTS,
        out,
        OVERRIDES,
        contrastive_config=CONTRASTIVE,
        snapshots=2,
        latency_queries=8,
        command="again",
        snapshot_evals=False,
    )
    assert [m["runs"][0]["action"] for m in again["methods"][:2]] == ["skipped", "evaluated"]
    assert (
        not (rd.root / "eval-snapshots" / "step-0000002.json").exists()
        and not again["snapshot_evals"]
    )
    again = run_compare(
        LITE,
        tiny_world,
        POINTS,
        out,
        OVERRIDES,
        contrastive_config=CONTRASTIVE,
        snapshots=2,
        latency_queries=8,
        command="again",
    )
    assert [m["runs"][0]["action"] for m in again["methods"][:2]] == ["skipped", "skipped"]
    assert (rd.root / "eval-snapshots" / "step-0000002.json").is_file()
    changed = {p for p in files if p.exists() and p.stat().st_mtime_ns != before[p]}
    assert changed == {
        rd.root / "eval-snapshots" / "step-0000002.json",
        rd.root / "eval-last" / "metrics.json",
        rd.root / "eval-last" / "retrievals.csv",
        rd.root / "eval-last" / "index" / "schema.json",
        rd.root / "eval-last" / "index" / "meta.csv",
    }


def test_only_the_objective_differs_and_range_images_take_whole_sweeps(tiny_world: Path) -> None:
    points = plan(["pointnet2", "range_image"], ["classification", "contrastive"], seeds=[0, 1])
    assert [p.name for p in points[:4]] == [
        "pointnet2-classification-seed0",
        "pointnet2-contrastive-seed0",
        "range_image-classification-seed0",
        "range_image-contrastive-seed0",
    ]
    cfgs = point_configs(LITE, CONTRASTIVE, tiny_world, points, budget_minutes=2.5)
    for a, b in ((cfgs[0], cfgs[1]), (cfgs[2], cfgs[3])):
        assert [d.split(":")[0] for d in config_differences(a, b)] == ["train.objective"]
    assert config_differences(cfgs[0], cfgs[4]) == ["train.seed: 0 in the run, 1 now"]
    ri, ref = cfgs[2], load_config("lite-range-image")
    assert ri.model == ref.model and ri.augment == ref.augment and ri.train.max_minutes == 2.5
    # the neck and the decoders at lr 3 are PointNet++'s: the range image keeps lr 1, no neck
    assert ri.train.head_lr == 1.0 and cfgs[0].train.head_lr == load_config(LITE).train.head_lr
    assert cfgs[0].contrastive == load_config(CONTRASTIVE).contrastive
    with pytest.raises(ConfigError, match="bench compare sets this key itself"):
        point_configs(LITE, None, tiny_world, points, ["train.objective=contrastive"])


def test_budget_plans_snapshots_from_the_pilot_speed(
    compared: tuple[Path, dict], tmp_path: Path
) -> None:
    out, _ = compared
    run = tmp_path / "copy"
    shutil.copytree(_run(out, POINTS[0].name).root, run)
    (run / "compare-plan.json").unlink()
    last = read_snapshots(run)[-1]
    rate = last["step"] / last["train_seconds"]
    cfg = load_config(
        None,
        [
            *OVERRIDES,
            "train.max_steps=1000",
            "train.epochs=100",
            f"train.max_minutes={12 / rate / 60}",
        ],
    )  # the budget fits about 12 steps
    every = snapshot_every(RunDir(run), cfg, snapshots=3)
    plan_ = read(run / "compare-plan.json")
    assert plan_["planned_steps"] == int(rate * cfg.train.max_minutes * 60) and every == -(
        -plan_["planned_steps"] // 3
    )
    assert snapshot_every(RunDir(run), cfg, snapshots=1) == every  # kept for a resumed run


def test_an_untrained_point_trains_no_step_and_is_done_on_the_next_call(
    tiny_world: Path, tmp_path: Path
) -> None:
    """``train.max_steps=0`` in a study: the model as initialised, fully evaluated, no pilot."""
    out = tmp_path / "untrained"
    overrides = [*tiny_overrides("train.epochs=1", "train.val_every=0"), "train.max_steps=0"]
    args = {"scan_context": False, "latency_queries": 4, "snapshots": 2}
    result = run_compare(LITE, tiny_world, POINTS[:1], out, overrides, **args)
    (run,) = result["methods"][0]["runs"]
    assert run["status"] == "done" and run["action"] == "trained"
    assert run["training"]["steps"] == 0 and [p["step"] for p in run["curve"]] == [0]
    assert run["time_to_95_s"] == 0 and run["train_seconds"] == 0
    again = run_compare(LITE, tiny_world, POINTS[:1], out, overrides, **args)
    assert again["methods"][0]["runs"][0]["action"] == "skipped"


def test_time_to_fraction_on_a_synthetic_curve() -> None:
    curve = [(40.0, 0.60), (10.0, 0.20), (20.0, 0.50), (30.0, 0.571), (50.0, None)]
    assert (
        time_to_fraction(curve, final=0.6) == 30.0
    )  # 0.95 × 0.6 = 0.57: the first snapshot at or above
    assert time_to_fraction(curve, final=0.6, fraction=0.5) == 20.0
    assert (
        time_to_fraction(curve, final=0.9) is None and time_to_fraction(curve, final=None) is None
    )
    assert time_to_fraction([], final=0.5) is None
    assert stats([0.2, None, 0.4]) == {
        "mean": pytest.approx(0.3),
        "std": pytest.approx(0.1414213562),
        "min": 0.2,
        "max": 0.4,
        "n": 2,
    }


def test_runner_counts_a_run_stopped_by_its_time_budget_as_done(tmp_path: Path) -> None:
    run = RunDir(tmp_path / "r-20260101-000000")
    run.last.parent.mkdir(parents=True)
    run.last.write_bytes(b"checkpoint")
    run.metrics_json.write_text(json.dumps({"status": "stopped at train.max_minutes=2.5"}))
    assert training_done(run, load_config(None, ["train.max_minutes=2.5"]))
    assert not training_done(
        run, load_config(None, ["train.max_minutes=5"])
    )  # a larger budget resumes
    assert not training_done(run, load_config(None, []))
    assert (
        config_differences(
            load_config(None, ["train.max_minutes=2", "train.snapshot_every=3"]),
            load_config(None, []),
        )
        == []
    )


@pytest.mark.parametrize(
    "args, message",
    [
        (["--dataroot", "D", "--world", "small"], "exactly one of --dataroot PATH or --world NAME"),
        ([], "exactly one of --dataroot PATH or --world NAME"),
        (
            ["--world", "small", "--encoders", "pointnet2,transformer"],
            "--encoders: unknown 'transformer'",
        ),
        (["--world", "small", "--objectives", ""], "--objectives: unknown empty list"),
    ],
)
def test_bad_options_are_clear_errors(args: list[str], message: str, tmp_path: Path) -> None:
    res = CliRunner().invoke(
        app, ["bench", "compare", "--config", str(LITE), "--out", str(tmp_path / "o"), *args]
    )
    assert isinstance(res.exception, ConfigError) and message in str(res.exception)


def test_help_shows_an_example() -> None:
    res = CliRunner().invoke(app, ["bench", "compare", "--help"], env={"COLUMNS": "250"})
    assert res.exit_code == 0 and "placecell bench compare --world bench" in " ".join(
        res.output.split()
    )
