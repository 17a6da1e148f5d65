"""`placecell bench oxford` end to end on a tiny
benchmark_datasets fixture: Scan Context and a trained model."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from helpers import write_benchmark
from placecell.cli import app
from placecell.config.presets import preset_dir
from placecell.data import open_dataset, oxford
from placecell.errors import DataError
from placecell.evaluation import oxford_protocol
from placecell.evaluation.oxford import ScanContextEncoder, evaluate_oxford, recompute_from_csv

runner = CliRunner()


@pytest.fixture(scope="module")
def bench_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_benchmark(tmp_path_factory.mktemp("oxford"))


def test_scan_context_through_the_command_finds_every_place(
    bench_root: Path, tmp_path: Path
) -> None:
    out = tmp_path / "sc"
    res = runner.invoke(
        app,
        [
            "bench",
            "oxford",
            "--dataroot",
            str(bench_root),
            "--scan-context",
            "--all-runs",
            "--out",
            str(out),
        ],
    )
    assert res.exit_code == 0, res.output
    result = json.loads((out / "oxford.json").read_text())
    assert result["AR@1"] == pytest.approx(100.0) and result["AR@1%"] == pytest.approx(100.0)
    assert result["pairs"] == 6 and result["method"] == "scan_context"
    assert "AR@1 100.00 %" in (out / "oxford.md").read_text()
    assert recompute_from_csv(out / "rankings.csv")["per_pair"] == result["per_pair"]


def test_csv_numbers_equal_the_protocol_computed_directly(bench_root: Path, tmp_path: Path) -> None:
    ds = open_dataset(bench_root, kind="oxford")
    method = ScanContextEncoder.for_submaps()
    result = evaluate_oxford(method, ds, tmp_path / "a")
    descs, _ = method.encode(ds, ds.records)
    pairs = oxford_protocol.oxford_protocol(ds.records)
    direct = oxford_protocol.oxford_recall(pairs, method.rank(descs, pairs))
    assert result["AR@1"] == pytest.approx(direct["AR@1"]) and result["AR@1%"] == pytest.approx(
        direct["AR@1%"]
    )
    assert result["recall@N"] == pytest.approx(direct["recall@N"])


def test_a_bad_submap_is_counted_and_left_out(bench_root: Path, tmp_path: Path) -> None:
    root = write_benchmark(tmp_path / "copy")
    first = sorted((root / "oxford").iterdir())[0]
    victim = sorted((first / oxford.POINTS_DIR).iterdir())[3]
    victim.write_bytes(b"\0" * 100)  # not a multiple of 24 bytes: corrupt
    result = evaluate_oxford(
        ScanContextEncoder.for_submaps(), open_dataset(root, kind="oxford"), tmp_path / "o"
    )
    assert (
        result["problems"]["count"] == 1 and first.name in result["problems"]["scans"][0]["token"]
    )
    assert result["pairs"] == 6


def test_torn_rankings_file_is_a_clear_error(tmp_path: Path) -> None:
    bad = tmp_path / "rankings.csv"
    bad.write_text("database_run,query_run\nx,y\n")
    with pytest.raises(DataError, match="rankings.csv"):
        recompute_from_csv(bad)


def test_train_on_submaps_with_the_oxford_preset_then_evaluate(
    bench_root: Path, tmp_path: Path
) -> None:
    cfg = yaml.safe_load((preset_dir() / "oxford.yaml").read_text())
    cfg["data"]["dataroot"] = str(bench_root)
    cfg["train"].update(
        {"epochs": 1, "max_steps": 2, "batch_size": 8, "workers": 0, "val_every": 0, "warmup": 0}
    )
    cfg["run"] = {"runs_dir": str(tmp_path / "runs"), "name": "ox"}
    (tmp_path / "ox.yaml").write_text(yaml.safe_dump(cfg))
    res = runner.invoke(app, ["train", "--config", str(tmp_path / "ox.yaml")])
    assert res.exit_code == 0, res.output
    out = tmp_path / "eval"
    res = runner.invoke(
        app,
        [
            "bench",
            "oxford",
            "--dataroot",
            str(bench_root),
            "--all-runs",
            "--checkpoint",
            str(tmp_path / "runs" / "latest"),
            "--out",
            str(out),
        ],
    )
    assert res.exit_code == 0, res.output
    result = json.loads((out / "oxford.json").read_text())
    assert result["method"] == "model" and result["pairs"] == 6 and 0.0 <= result["AR@1"] <= 100.0
    assert recompute_from_csv(out / "rankings.csv")["AR@1"] == pytest.approx(result["AR@1"])


def test_needs_exactly_one_method(bench_root: Path) -> None:
    res = runner.invoke(app, ["bench", "oxford", "--dataroot", str(bench_root)])
    assert res.exit_code != 0 and "--checkpoint or --scan-context" in res.output
