"""``placecell evaluate --method scan-context`` end to end on the simulator's tiny world, its
argument refusals, and the lite variants' configs (contrastive objective, range-image encoder)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from placecell.cli import app
from placecell.config import load_config
from placecell.config.presets import preset_dir
from placecell.evaluation.evaluate import recompute_from_csv

CONFIGS = preset_dir()


@pytest.fixture
def wide(monkeypatch: pytest.MonkeyPatch) -> None:
    """A wide terminal, so error panels and tables are not wrapped mid-message."""
    monkeypatch.setenv("COLUMNS", "250")


def test_scan_context_cli_writes_the_evaluation_files(
    tiny_world: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, wide: None
):
    monkeypatch.chdir(tmp_path)  # the default --out is relative: runs/scan-context-<time>
    res = CliRunner().invoke(
        app, ["evaluate", "--method", "scan-context", "--dataroot", str(tiny_world)]
    )
    assert res.exit_code == 0, res.output
    assert "val queries: Recall@1" in res.output and "mean (MAR)" in res.output
    (out,) = (tmp_path / "runs").glob("scan-context-*")
    assert len(out.name) == len("scan-context-YYYYmmdd-HHMMSS")
    metrics = json.loads((out / "metrics.json").read_text())
    assert (out / "retrievals.csv").is_file() and (out / "metrics.md").is_file()
    assert metrics["method"] == "scan_context" and metrics["protocol"] == "paper"
    assert metrics["split_unit"] == "keyframe" and metrics["cell_size"] == 1.0
    assert metrics["index"]["kind"] == "scan-context"
    assert recompute_from_csv(out / "retrievals.csv") == metrics["metrics"]
    mean = metrics["metrics"]["sets"]["val"]["mean"]
    assert mean["n_queries"] > 0 and 0.0 <= mean["radii"]["18"]["recall@1"] <= 1.0


def test_scan_context_cli_split_options_and_json(tiny_world: Path, tmp_path: Path):
    out = tmp_path / "sc"
    res = CliRunner().invoke(
        app,
        [
            "evaluate",
            "--method",
            "scan-context",
            "--dataroot",
            str(tiny_world),
            "--split-unit",
            "scene",
            "--cell-size",
            "2",
            "--out",
            str(out),
            "--json",
        ],
    )
    assert res.exit_code == 0, res.output
    printed = json.loads(res.output[res.output.index("{") :])
    assert printed["split_unit"] == "scene" and printed["cell_size"] == 2.0
    assert printed["metrics"] == json.loads((out / "metrics.json").read_text())["metrics"]
    assert recompute_from_csv(out / "retrievals.csv") == printed["metrics"]


@pytest.mark.parametrize(
    "args, message",
    [
        (
            ["--method", "scan-context", "--dataroot", "D", "--run", "runs/x"],
            "takes no --run or --checkpoint",
        ),
        (
            ["--method", "scan-context", "--dataroot", "D", "--checkpoint", "x.pt"],
            "takes no --run or --checkpoint",
        ),
        (["--method", "scan-context"], "needs --dataroot"),
        (
            ["--method", "scan-context", "--dataroot", "D", "--cell-size", "0"],
            "--cell-size must be positive",
        ),
        (["--dataroot", "D"], "--method model needs exactly one of --run RUN or --checkpoint CKPT"),
        (
            ["--run", "runs/x", "--checkpoint", "x.pt"],
            "needs exactly one of --run RUN or --checkpoint",
        ),
        (["--method", "nearest"], "nearest"),
        (["--method", "scan-context", "--dataroot", "D", "--protocol", "holdout"], "holdout"),
    ],
)
def test_evaluate_refuses_mismatched_arguments(args: list[str], message: str, wide: None):
    res = CliRunner().invoke(app, ["evaluate", *args])
    assert res.exit_code == 2, res.output
    assert message in " ".join(res.output.replace("│", " ").split())


def test_evaluate_help_shows_the_scan_context_example(wide: None):
    res = CliRunner().invoke(app, ["evaluate", "--help"])
    assert res.exit_code == 0 and "--method scan-context --dataroot" in " ".join(res.output.split())


def test_lite_variant_configs_load():
    contrastive = load_config(CONFIGS / "lite-contrastive.yaml")
    assert contrastive.train.objective == "contrastive"
    assert (contrastive.contrastive.positive_radius, contrastive.contrastive.negative_radius) == (
        10.0,
        25.0,
    )
    assert contrastive.train.batch_size % contrastive.contrastive.scans_per_place == 0
    range_image = load_config(CONFIGS / "lite-range-image.yaml")
    assert range_image.model.encoder == "range_image" and range_image.augment.decimation == 1
    lite = load_config(CONFIGS / "lite.yaml")
    for variant in (contrastive, range_image):  # everything else as lite.yaml
        assert (
            variant.model.preset == lite.model.preset and variant.train.epochs == lite.train.epochs
        )
        assert variant.data == lite.data and variant.eval == lite.eval
