"""``placecell bench learn`` on the tiny world with sweeps: every recipe trains for the same
samples, snapshots are scored at fixed sample counts, and the table is those scores."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from helpers import tiny_overrides
from placecell.cli import app
from placecell.config import load_config
from placecell.config.presets import preset_dir
from placecell.errors import ConfigError
from placecell.studies.compare import plan
from placecell.studies.compare_measure import SNAPSHOT_EVALS
from placecell.studies.learn_report import curves, goal_lines, learn_table, map_table
from placecell.studies.recipes import RECIPES, contrastive_twin, parse_recipes, recipe_overrides
from placecell.studies.runner import run_folders


def test_plan_gives_contrastive_the_twin_with_the_same_views():
    points = plan(["pointnet2"], ["classification", "contrastive"], [0], list(RECIPES))
    names = [p.name for p in points]
    assert "pointnet2-classification-best-seed0" in names
    assert "pointnet2-contrastive-sweeps-seed0" in names
    assert "pointnet2-contrastive-levels-seed0" not in names
    assert len(points) == len(RECIPES) + 3  # contrastive: paper, sweeps, noyaw
    assert contrastive_twin("best+noyaw") == contrastive_twin("noyaw+best") == "sweeps+noyaw"
    assert contrastive_twin("head") == contrastive_twin("soft") == "paper"
    assert contrastive_twin("best") == "sweeps" and contrastive_twin("head-noyaw") == "noyaw"
    assert contrastive_twin("") == "" and contrastive_twin("magic") is None
    # listing only a head change still trains contrastive, on its twin's views
    (twin,) = plan(["pointnet2"], ["contrastive"], [0], ["head-noyaw"])
    assert twin.name == "pointnet2-contrastive-noyaw-seed0"
    with pytest.raises(ConfigError, match="unknown recipe"):
        recipe_overrides("magic")
    best = load_config("lite", recipe_overrides("best"))
    assert best.data.train_sweeps == 4 and len(best.loss.levels) == 2
    assert best.loss.targets == "soft" and best.train.head_optimizer == "sgd"
    for preset in ("lite", "demo", "paper"):  # the paper recipe, whatever a preset's defaults
        paper = load_config(preset, recipe_overrides("paper"))
        assert paper.train.head_optimizer == "same" and paper.train.head_lr is None
        assert paper.loss.levels == [] and paper.loss.targets == "mask"
        assert paper.data.train_sweeps == 0 and paper.augment.yaw
        assert paper.model.neck == "none"  # demo's neck undone too
    assert not load_config("lite", recipe_overrides("head-noyaw")).augment.yaw
    assert load_config("lite", recipe_overrides("head+neck")).model.neck == "batchnorm"
    assert contrastive_twin("head+neck+noyaw") == "noyaw"  # a model change, not a view
    assert contrastive_twin("defaults") == "noyaw"


@pytest.mark.parametrize(
    ("preset", "recipe"), [("lite", "defaults"), ("paper", "defaults"), ("demo", "light")]
)
def test_the_defaults_recipe_is_what_the_presets_train_with(preset: str, recipe: str):
    """The study's ``defaults`` (``light`` for the demo's short budget) means the shipped presets,
    so its rows measure what users get."""
    assert load_config(preset, recipe_overrides(recipe)) == load_config(preset)


def test_recipes_compose_with_plus_and_named_ones_are_their_changes():
    assert recipe_overrides("head+noyaw") == recipe_overrides("head-noyaw")
    assert recipe_overrides("head+levels") == recipe_overrides("head-levels")
    assert recipe_overrides("sweeps+levels+soft+head+head") == recipe_overrides("best")
    combo = load_config("lite", recipe_overrides("head+levels+noyaw"))
    assert combo.train.head_optimizer == "sgd" and len(combo.loss.levels) == 2
    assert not combo.augment.yaw and combo.data.train_sweeps == 0
    # the later of levels and coarse sets the weights; mask4 widens the 1 m mask only
    weights = {
        r: [lv.weight for lv in load_config("lite", recipe_overrides(r)).loss.levels]
        for r in ("levels+coarse", "coarse+levels", "light")
    }
    assert weights == {
        "levels+coarse": [1.0, 1.0],
        "coarse+levels": [0.5, 0.25],
        "light": [0.5, 0.25],
    }
    wide = load_config("lite", recipe_overrides("defaults+mask4"))
    assert [(lv.cell_size, lv.weight) for lv in wide.loss.levels] == [(4.0, 1.0), (16.0, 1.0)]
    assert wide.loss.neighbour_radius == 4
    assert all(lv.neighbour_radius == 1 for lv in wide.loss.levels)
    assert wide.model.neck == "batchnorm" and wide.train.head_lr == 3.0
    assert load_config("lite", ["loss.neighbour_radius=4", *recipe_overrides("paper")]).loss == (
        load_config("paper-exact").loss
    )
    assert parse_recipes(" paper, head+noyaw ,paper") == ["paper", "head+noyaw"]
    for bad in ("head+magic", " , "):
        with pytest.raises(ConfigError, match="--recipes"):
            parse_recipes(bad)


def test_learn_study_on_the_tiny_world(sweep_world: Path, tmp_path: Path):
    out = tmp_path / "learn"
    overrides = tiny_overrides("train.max_steps=6", "train.val_every=0", without=("train.epochs",))
    res = CliRunner().invoke(
        app,
        [
            "bench",
            "learn",
            "--dataroot",
            str(sweep_world),
            "--config",
            str(preset_dir() / "lite.yaml"),
            "--recipes",
            "paper,best+noyaw",
            "--encoders",
            "pointnet2",
            "--seeds",
            "1",
            "--samples",
            "48",
            "--every",
            "16",
            "--out",
            str(out),
            *overrides,
        ],
    )
    assert res.exit_code == 0, (res.output, res.exception)
    result = json.loads((out / "compare.json").read_text())
    methods = {m["method"]: m for m in result["methods"]}
    assert set(methods) == {
        "pointnet2-classification-paper",
        "pointnet2-classification-best+noyaw",
        "pointnet2-contrastive-paper",
        "pointnet2-contrastive-sweeps+noyaw",  # the twin: the same sweeps, no yaw rotation
        "scan-context",
    }
    for name, m in methods.items():
        if name == "scan-context":
            continue
        # the untrained model, then every 16 samples, to 48
        assert sorted(curves(m, "18")) == [0, 16, 32, 48]
        run = Path(run_folders(out, f"{name}-seed0")[0])
        snap = json.loads((run / SNAPSHOT_EVALS / "step-0000004.json").read_text())
        assert curves(m, "9")[32] == [snap["recall@1"]["9"]]
    best_run = Path(run_folders(out, "pointnet2-classification-best+noyaw-seed0")[0])
    cfg = load_config(best_run / "config.yaml")
    assert cfg.data.train_sweeps == 4 and cfg.train.epochs == 1 and not cfg.augment.yaw
    metrics = json.loads((best_run / "metrics.json").read_text())
    assert metrics["listing_problems"]["sweeps"]["drawn"] > 0
    columns, rows = learn_table(result)
    assert columns == [
        "method",
        "seeds",
        "0 k",
        "0.016 k",
        "0.032 k",
        "0.048 k",
        "end",
    ]
    assert learn_table(result, "queries")[0] == columns
    paper = next(r for r in rows if r[0] == "pointnet2-classification-paper")
    c9, c18 = (
        curves(methods["pointnet2-classification-paper"], "9"),
        curves(methods["pointnet2-classification-paper"], "18"),
    )
    assert paper[5] == f"{np.mean(c9[48]):.3f} / {np.mean(c18[48]):.3f}"
    # the goal compares trained models: the untrained point is not a budget
    goals = goal_lines(result)
    assert len(goals) == 8 and all(line.endswith("of 3 budgets") for line in goals)
    assert sum("over all queries" in line for line in goals) == 4
    assert any("best+noyaw against pointnet2-contrastive-sweeps+noyaw" in line for line in goals)
    md = (out / "learn.md").read_text()
    assert "scan-context" in md and "Command: `" in md and "Machine: " in md
    assert md.count("| method | seeds |") == 2  # mean over maps, then over all queries
    maps = {row[1] for row in map_table(result)[1]}
    assert maps and "mean" not in maps and "| method | map | queries |" in md
    assert (out / "learn_curves.png").stat().st_size > 10_000


def test_pooled_recall_weights_each_map_by_its_queries():
    from placecell.studies.learn_report import paper_lines, pooled_end

    def run(seed, a, b):
        return {
            "seed": seed,
            "n_queries": {"big": 9, "tiny": 1, "mean": 10},
            "curve": [
                {"maps": {"big": {"9": 0.0}, "tiny": {"9": 0.0}}},
                {"maps": {"big": {"9": a}, "tiny": {"9": b}}},
            ],
        }

    assert pooled_end(run(0, 1.0, 0.0), "9") == pytest.approx(0.9)  # the mean over maps: 0.5
    weighted = {"runs": [run(0, 1.0, 0.0)]}
    for point, samples in zip(weighted["runs"][0]["curve"], (0, 32)):
        point.update({"samples": samples, "recall@1": {"9": 0.5 if samples else 0.0}})
    assert curves(weighted, "9") == {0: [0.0], 32: [0.5]}
    assert curves(weighted, "9", over="queries") == {0: [0.0], 32: [pytest.approx(0.9)]}
    assert pooled_end({"curve": []}, "9") is None
    method = {"encoder": "e", "objective": "classification"}
    result = {
        "methods": [
            {
                **method,
                "method": "e-classification-paper",
                "runs": [run(0, 0.5, 1), run(1, 0.5, 1)],
            },
            {**method, "method": "e-classification-head", "runs": [run(0, 0.9, 0), run(1, 0.1, 0)]},
        ]
    }
    assert paper_lines(result) == [
        "e-classification-head ahead of the paper recipe over all queries: 1 of 2 seeds at 9 m"
    ]
    # each map at the end, the mean over seeds, with its queries; 18 m was not scored here
    assert map_table(result)[1] == [
        ["e-classification-paper", "big", "9", "0.500 / –"],
        ["e-classification-paper", "tiny", "1", "1.000 / –"],
        ["e-classification-head", "big", "9", "0.500 / –"],
        ["e-classification-head", "tiny", "1", "0.000 / –"],
    ]


def test_snapshots_are_keyed_by_the_budget_they_stand_for():
    from placecell.studies.learn_report import curves

    points = [{"samples": s, "recall@1": {"9": 0.1}} for s in (1984, 3968, 3990)]
    method = {"runs": [{"curve": points}]}
    assert list(curves(method, "9", every=2000)) == [2000, 3990, 4000]  # the last one: the end
    assert list(curves(method, "9")) == [1984, 3968, 3990]


def test_the_recipes_help_names_every_recipe():
    """The CLI keeps its imports light, so --recipes' help lists the names by hand; this keeps
    the list in step with the recipes the study knows."""
    import inspect

    from placecell.cli.bench_learn import learn

    text = inspect.signature(learn).parameters["recipes"].default.help
    missing = [r for r in RECIPES if not re.search(rf"(?<![\w-]){re.escape(r)}(?![\w-])", text)]
    assert not missing, f"--recipes help does not name {missing}"
