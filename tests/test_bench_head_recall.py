"""The head-recall study (``placecell bench head-recall``) on the tiny world: both heads trained a
few steps, scored, compared."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from helpers import make_loop_world, tiny_config, tiny_overrides
from placecell.errors import ConfigError
from placecell.studies import head_recall
from placecell.training.loop import train

FEW_STEPS = tiny_overrides("train.max_steps=3", "train.epochs=1", "train.val_every=0")


def test_bench_compares_sampled_with_full_head_and_resumes(
    tiny_world: Path, tmp_path: Path
) -> None:
    bench = head_recall
    argv = [
        "--config",
        "lite",
        "--dataroot",
        str(tiny_world),
        "--seeds",
        "1",
        "--out",
        str(tmp_path / "study"),
        "--json-out",
        str(tmp_path / "out.json"),
        *FEW_STEPS,
    ]
    result = bench.main(argv)
    assert json.loads((tmp_path / "out.json").read_text()) == json.loads(json.dumps(result))
    runs = {r["head"]: r for r in result["runs"]}
    assert set(runs) == {"full", "sampled"} and runs["sampled"]["sample_rate"] == 0.1
    for r in runs.values():
        assert r["steps"] == 3 and r["action"] == "trained" and r["head_bytes_per_class"] > 0
        assert r["train_s"] > 0 and r["samples_per_s"] > 0 and r["peak_rss_mib"] > 0  # VmHWM: Linux
        for key in ("recall@1", "recall@1%", head_recall.POOLED):
            assert set(r[key]) == {"2", "9", "18"} and all(0.0 <= v <= 1.0 for v in r[key].values())
            assert (
                r[key]["2"] <= r[key]["9"] <= r[key]["18"]
            )  # a larger radius accepts more retrievals
        rows = (Path(r["run"]) / "eval-last" / "retrievals.csv").read_text().splitlines()
        matched = [
            row
            for row in csv.DictReader(ln for ln in rows if ln[:1] != "#")
            if row["query_set"] == "val" and row["matched"] == "1"
        ]
        for radius in ("2", "9", "18"):  # pooled: the share of all matched val queries found
            hits = sum(float(row["dist_cell"].split(";")[0]) <= float(radius) for row in matched)
            assert r[head_recall.POOLED][radius] == pytest.approx(hits / len(matched))
    for key in ("recall@1", "recall@1%", head_recall.POOLED):
        for radius, d in result["difference_points"][key].items():
            expected = 100 * (runs["sampled"][key][radius] - runs["full"][key][radius])
            assert d["sampled_minus_full"] == pytest.approx(expected, abs=0.01)
            assert d["std_full"] is None  # one seed: no spread
    again = bench.main(argv)  # same --out: nothing is trained again, the numbers are read back
    assert [r["action"] for r in again["runs"]] == ["skipped", "skipped"]
    for key in (
        "recall@1",
        "peak_rss_mib",
        "head_bytes_per_class",
    ):  # peak RSS kept from the run that trained
        assert [r[key] for r in again["runs"]] == [r[key] for r in result["runs"]]


@pytest.mark.parametrize(
    ("overrides", "tensors"),
    [
        ([], 3),  # one Adam over everything (the paper): weight, bias, two moments each
        (["train.head_optimizer=sgd", "train.head_lr=1.0"], 2),  # own SGD: one momentum buffer
        (["train.head_optimizer=sgd", "loss.levels=[{cell_size: 4, weight: 0.5}]"], 2),
    ],
)
def test_full_head_bytes_count_the_optimiser_state_wherever_it_lives(
    tmp_path: Path, overrides: list[str], tensors: int
) -> None:
    world = make_loop_world(tmp_path / "world")
    run = train(tiny_config(world, tmp_path / "runs", "train.max_steps=2", *overrides))
    classes = json.loads((run / "metrics.json").read_text())["num_classes"]
    # TINY's 16-d embedding: a class is 16 weights and one bias, fp32
    assert head_recall.full_head_bytes(run, classes) == tensors * (16 + 1) * 4


@pytest.mark.parametrize(
    "override", ["train.head=sampled", "train.sample_rate=0.5", "train.seed=3"]
)
def test_bench_refuses_overrides_of_the_keys_it_sets(tmp_path: Path, override: str) -> None:
    with pytest.raises(ConfigError, match="sets this key itself"):
        head_recall.main(["--dataroot", str(tmp_path), "--out", str(tmp_path / "study"), override])
