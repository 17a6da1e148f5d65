"""End to end: a small untrained model on tiny real
datasets → embeddings, indexes, metrics, files."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from helpers import tiny_model
from placecell.data import open_dataset
from placecell.evaluation.embed import embed_records, surviving
from placecell.evaluation.evaluate import evaluate, recompute_from_csv
from placecell.evaluation.markdown import table_rows
from placecell.evaluation.retrieval import EmbedSettings, quick_recall
from placecell.evaluation.retrievals_csv import read_csv
from placecell.evaluation.schema import pooled
from placecell.models import build_model
from placecell.places.protocols import make_split

# TINY's model, 32 wide after the last level, without dropout
MODEL = tiny_model(
    "model.fc_widths=[32]",
    "model.dropout=0.0",
    "model.levels=[{centroids: 16, radius: 4.0, neighbours: 8, widths: [16]}, "
    "{centroids: null, radius: 70.0, widths: [32]}]",
)
EMBED = EmbedSettings(decimation=2, num_points=96, batch_size=8)


def write_folder_world(root: Path, per_map: int = 30, points: int = 200) -> Path:
    """Two maps, each a loop driven three times (so later
    laps revisit earlier cells), float32 × 4 scans."""
    rng = np.random.default_rng(0)
    root.mkdir(parents=True)
    rows = ["file,timestamp,x,y,yaw,map"]
    for m, name in enumerate(("town", "village")):
        for i in range(per_map):
            a = 2 * math.pi * (i % 10) / 10
            x, y = (
                30 * math.cos(a) + 500 * m + rng.normal(0, 0.2),
                30 * math.sin(a) + rng.normal(0, 0.2),
            )
            scan = rng.normal(0, 15, (points, 4)).astype(np.float32)
            scan[:, 3] = rng.uniform(0, 255, points)
            fname = f"{name}_{i:03d}.bin"
            scan.tofile(root / fname)
            rows.append(f"{fname},{1000 + i},{x!r},{y!r},{a!r},{name}")
    (root / "poses.csv").write_text("\n".join(rows) + "\n")
    return root


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> Path:
    root = write_folder_world(tmp_path_factory.mktemp("eval") / "world")
    (root / "town_003.bin").write_bytes(
        b"\x00" * 10
    )  # a truncated database scan: counted, not fatal
    return root


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return build_model(MODEL, num_classes=5, seed=0)


def test_embed_records_is_seeded_excludes_bad_scans_and_is_worker_independent(world, model):
    ds = open_dataset(world)
    recs = ds.records[:6]
    kw = {"decimation": 2, "seed": 0, "batch_size": 4, "num_points": 96}
    emb, problems = embed_records(model, ds, recs, **kw)
    assert [p.token for p in problems.problems] == ["town_003.bin"]
    kept = surviving(recs, problems)
    assert emb.shape == (5, 16) and emb.dtype == np.float32 and len(kept) == 5
    np.testing.assert_allclose(np.linalg.norm(emb, axis=1), 1.0, rtol=1e-5)
    again, _ = embed_records(model, ds, recs, **{**kw, "batch_size": 2}, workers=1)
    np.testing.assert_allclose(again, emb, rtol=1e-5, atol=1e-6)
    other, _ = embed_records(model, ds, recs, **{**kw, "seed": 1})
    assert not np.allclose(other, emb)
    model.train()
    embed_records(model, ds, recs[:1], **kw)
    assert model.training  # put back in the mode it was in
    model.eval()


def test_evaluate_end_to_end_writes_everything_and_recomputes(world, model, tmp_path: Path):
    ds = open_dataset(world)
    split = make_split(ds.records, protocol="paper")
    out = tmp_path / "eval"
    result = evaluate(model, ds, split, None, out, embed=EMBED)
    for name in (
        "metrics.json",
        "metrics.md",
        "retrievals.csv",
        "plots/recall_vs_k_val.png",
        "plots/recall_vs_radius_val.png",
        "plots/pr_val.png",
    ):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    assert (out / "plots/recall_vs_k_val.png").read_bytes()[:4] == b"\x89PNG"
    assert (
        result["problems"]["count"] == 1
        and result["problems"]["scans"][0]["token"] == "town_003.bin"
    )
    on_disk = json.loads((out / "metrics.json").read_text())
    assert recompute_from_csv(out / "retrievals.csv") == on_disk["metrics"] == result["metrics"]
    val = result["metrics"]["sets"]["val"]
    assert set(val["maps"]) == {"town", "village"}
    # the truncated scan is left out of town's database only
    assert result["index"]["counts"] == {"town": 26, "village": 27}
    assert val["maps"]["town"]["db_size"] == 26
    for rk in ("2", "5", "9", "18", "25"):
        for mm in val["maps"].values():
            row = mm["radii"][rk]
            assert 0.0 <= row["recall@1"] <= row["recall@5"] <= row["recall@10"] <= 1.0
            assert 0.0 <= row["chance@1"] <= 1.0
        assert val["mean"]["radii"][rk]["recall@1"] == pytest.approx(
            np.mean([val["maps"][m]["radii"][rk]["recall@1"] for m in val["maps"]])
        )
    ret, meta = read_csv((out / "retrievals.csv").read_text())
    assert meta["k_retrieved"] == result["k_retrieved"] == 10
    assert set(ret.query_set) == {"val"}
    assert len(ret) == sum(m["n_queries"] + m["n_unmatched"] for m in val["maps"].values())
    # every retrieved token belongs to the query's own map
    for qmap, toks in zip(ret.map_name, ret.db_token):
        assert all(t.startswith(qmap) for t in toks if t)
    md = (out / "metrics.md").read_text()
    assert "| Recall@1 |" in md and "town" in md and "mean" in md
    cols, rows = table_rows(result, "val")
    assert cols[0] == "map" and [r[0] for r in rows] == [
        "town",
        "village",
        "mean (MAR)",
        "all queries",
    ]
    # all queries: every matched val query once, by hand from the CSV (pose distance here)
    every = np.array([q == "val" for q in ret.query_set]) & ret.matched
    r18 = list(ret.radii).index(18.0)
    hits = ret.dist(result["metrics"]["distance"])[every, 0] <= 18.0
    assert rows[-1][1] == int(every.sum()) and rows[-1][3 + r18] == pytest.approx(hits.mean())
    assert "| Recall@1 |" in md and "all queries |" in md


def test_evaluate_on_nuscenes_tables_with_test_queries(tmp_path: Path, model):
    from nuscenes_fixture import write_nuscenes_fixture

    root = write_nuscenes_fixture(tmp_path / "ns", scenes=4, samples=5, sweeps=0, points=128)
    ds = open_dataset(root)
    split = make_split(ds.records)
    result = evaluate(model, ds, split, None, tmp_path / "out", embed=EMBED)
    assert set(result["metrics"]["sets"]) == {"val", "test"}
    assert recompute_from_csv(tmp_path / "out" / "retrievals.csv") == result["metrics"]
    test_maps = result["metrics"]["sets"]["test"]["maps"]
    n_test = sum(len(split.queries(m, "test", matched=None)) for m in split.eval_maps())
    assert sum(m["n_queries"] + m["n_unmatched"] for m in test_maps.values()) == n_test


def test_evaluate_on_the_tiny_simulated_world(tiny_world, model, tmp_path: Path):
    ds = open_dataset(tiny_world)
    split = make_split(ds.records)
    result = evaluate(
        model, ds, split, None, tmp_path / "out", embed=EmbedSettings(decimation=20, num_points=128)
    )
    assert recompute_from_csv(tmp_path / "out" / "retrievals.csv") == result["metrics"]
    assert result["problems"]["count"] == 0
    for qset in ("val", "test"):
        s = result["metrics"]["sets"][qset]
        with_queries = [m for m, mm in s["maps"].items() if mm["n_queries"] > 0]
        assert s["mean"]["n_maps"] == len(with_queries)
        for m, mm in s["maps"].items():
            assert mm["n_queries"] == len(split.queries(m, qset)) and mm["db_size"] == len(
                split.database(m)
            )
            if mm["n_queries"] == 0:  # every query unmatched: no recall, but still a precision
                assert mm["radii"]["18"]["recall@1"] is None and mm["n_unmatched"] > 0
        mean = s["mean"]["radii"]["18"]["recall@1"]
        if with_queries:
            assert mean == pytest.approx(
                np.mean([s["maps"][m]["radii"]["18"]["recall@1"] for m in with_queries])
            )
        else:  # no map has a matched query: no MAR either
            assert mean is None


def test_quick_recall_matches_full_evaluation(world, model, tmp_path: Path):
    ds = open_dataset(world)
    split = make_split(ds.records)
    quick = quick_recall(model, ds, split, None, embed=EMBED)
    full = evaluate(model, ds, split, None, tmp_path / "e", embed=EMBED)["metrics"]["sets"]["val"]
    assert quick["recall@1/18m"] == pytest.approx(full["mean"]["radii"]["18"]["recall@1"])
    assert quick["recall@1/2m"] == pytest.approx(full["mean"]["radii"]["2"]["recall@1"])
    assert quick["town/recall@1/18m"] == pytest.approx(
        full["maps"]["town"]["radii"]["18"]["recall@1"]
    )
    assert quick["n_queries"] == full["mean"]["n_queries"] and quick["n_problems"] == 1
    assert not list(Path(tmp_path).glob("*.json"))  # quick_recall writes nothing


@pytest.fixture(scope="module")
def run_dir(world, tmp_path_factory) -> Path:
    """A run folder with a checkpoint in the train helper's format (untrained weights)."""
    from placecell.config import dump, load_config
    from placecell.runs import create_run
    from placecell.training.checkpoint import save_checkpoint

    cfg = load_config(
        None,
        [
            f"data.dataroot={world}",
            "augment.decimation=2",
            "augment.num_points=96",
            "eval.batch_size=8",
        ],
    )
    cfg.model = MODEL
    split = make_split(open_dataset(world).records)
    run = create_run(tmp_path_factory.mktemp("runs"), "t", dump(cfg))
    net = build_model(MODEL, split.classes.num_classes, seed=0)
    save_checkpoint(
        run.last,
        {
            "model": net.state_dict(),
            "config": cfg.model_dump(mode="json"),
            "epoch": 1,
            "classes": split.classes.to_dict(),
            "class_checksum": split.classes.checksum(),
            "num_classes": split.classes.num_classes,
        },
    )
    return run.root


def test_evaluate_checkpoint_uses_the_run_settings(run_dir):
    from placecell.evaluation.evaluate import evaluate_checkpoint

    result = evaluate_checkpoint(run_dir)
    out = run_dir / "eval-last"
    assert Path(result["out_dir"]) == out and (out / "metrics.json").is_file()
    assert result["checkpoint"]["epoch"] == 1
    assert result["embedding"]["decimation"] == 2 and result["embedding"]["num_points"] == 96
    assert (
        recompute_from_csv(out / "retrievals.csv")
        == json.loads((out / "metrics.json").read_text())["metrics"]
    )
    # the evaluation keeps its database index, ready for localize, with how its vectors were made
    from placecell.evaluation.index import PlaceIndex

    kept = PlaceIndex.load(
        out / "index",
        expect_model_checksum=result["model_checksum"],
        expect_class_checksum=result["class_checksum"],
    )
    assert (
        kept.schema["counts"] == result["index"]["counts"]
        and kept.schema["embedding"] == result["embedding"]
    )


def test_evaluate_checkpoint_refuses_other_data(run_dir, tmp_path: Path):
    from placecell.errors import DataError
    from placecell.evaluation.evaluate import evaluate_checkpoint

    other = write_folder_world(tmp_path / "other", per_map=20)
    with pytest.raises(DataError, match="allow-other-data"):
        evaluate_checkpoint(run_dir, dataroot=other, out_dir=tmp_path / "o")


def test_cli_evaluate_index_localize(run_dir, world, tmp_path: Path):
    from typer.testing import CliRunner

    from placecell.cli import app

    runner = CliRunner()
    res = runner.invoke(app, ["evaluate", "--run", str(run_dir), "--out", str(tmp_path / "ev")])
    assert res.exit_code == 0, res.output
    assert (
        "Recall@1" in res.output
        and "town" in res.output
        and (tmp_path / "ev" / "metrics.md").is_file()
    )
    res = runner.invoke(
        app,
        ["index", "--checkpoint", str(run_dir), "--out", str(tmp_path / "idx"), "--kind", "hnsw"],
    )
    assert res.exit_code == 0, res.output
    assert (tmp_path / "idx" / "schema.json").is_file()
    scan = (
        world / "village_004.bin"
    )  # a database scan: the same eval view, so it finds itself first
    res = runner.invoke(
        app,
        [
            "localize",
            "--index",
            str(tmp_path / "idx"),
            "--checkpoint",
            str(run_dir),
            str(scan),
            "--k",
            "3",
            "--json",
        ],
    )
    assert res.exit_code == 0, res.output
    hits = json.loads(res.output)["results"]
    assert (
        len(hits) == 3
        and hits[0]["token"] == "village_004.bin"
        and hits[0]["score"] == pytest.approx(1.0, abs=1e-5)
    )
    res = runner.invoke(
        app,
        [
            "localize",
            "--index",
            str(tmp_path / "ev" / "index"),
            "--checkpoint",
            str(run_dir),
            str(scan),
            "--k",
            "3",
            "--json",
        ],
    )  # the index that evaluate kept serves the same
    assert res.exit_code == 0, res.output
    assert [h["token"] for h in json.loads(res.output)["results"]][:1] == ["village_004.bin"]
    res = runner.invoke(
        app,
        [
            "localize",
            "--index",
            str(tmp_path / "idx"),
            "--checkpoint",
            str(run_dir),
            str(scan),
            "--map",
            "town",
            "--k",
            "2",
            "--json",
        ],
    )
    assert res.exit_code == 0, res.output
    assert [h["map"] for h in json.loads(res.output)["results"]] == ["town", "town"]
    res = runner.invoke(
        app, ["localize", "--index", str(tmp_path / "idx"), "--checkpoint", str(run_dir), str(scan)]
    )
    assert res.exit_code == 0 and "rank" in res.output and "score" in res.output
    res = runner.invoke(app, ["evaluate", "--run", str(run_dir), "--checkpoint", str(run_dir)])
    assert res.exit_code != 0 and "exactly one" in res.output


def test_cli_localize_refuses_an_index_of_another_model(run_dir, world, tmp_path: Path):
    from typer.testing import CliRunner

    from placecell.cli import app
    from placecell.errors import DataError
    from placecell.models.trained import load_checkpoint
    from placecell.training.checkpoint import save_checkpoint

    _, ckpt = load_checkpoint(run_dir)
    other = tmp_path / "other.pt"
    ckpt["model"] = build_model(MODEL, ckpt["num_classes"], seed=1).state_dict()
    save_checkpoint(other, {k: v for k, v in ckpt.items() if k != "format"})
    runner = CliRunner()
    assert (
        runner.invoke(
            app, ["index", "--checkpoint", str(run_dir), "--out", str(tmp_path / "idx")]
        ).exit_code
        == 0
    )
    res = runner.invoke(
        app,
        [
            "localize",
            "--index",
            str(tmp_path / "idx"),
            "--checkpoint",
            str(other),
            str(world / "town_000.bin"),
        ],
    )
    assert isinstance(res.exception, DataError)
    assert str(tmp_path / "idx") in str(res.exception) and "placecell index" in str(res.exception)


def test_pooled_weights_maps_by_their_queries_and_skips_empty_ones() -> None:
    maps = {"a": {"18": 1.0}, "b": {"18": 0.0}, "c": {"18": None}, "d": {"18": 0.5}, "mean": {}}
    counts = {"a": 3, "b": 1, "c": 5, "d": 0, "mean": 9}
    assert pooled(maps, counts, "18") == pytest.approx(0.75)  # 3 of 4 queries; c and d skipped
    assert pooled({"c": {"18": None}}, {"c": 5}, "18") is None
    assert pooled({"a": {"18": 1.0}}, {"a": 0}, "18") is None
