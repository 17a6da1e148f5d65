"""``placecell bench realism`` on the tiny world: two variants, Scan Context under both
protocols, numbers recomputed from retrievals.csv, the table and the pictures."""

from __future__ import annotations

import json
import shutil

import pytest

from helpers import tiny_overrides
from placecell.evaluation.evaluate import recompute_from_csv
from placecell.studies.realism import PROTOCOLS, all_key, run_realism, variant
from placecell.studies.realism_report import (
    place_pictures,
    realism_table,
    training_lines,
    write_realism,
)


def test_variants_are_named_clearly():
    assert variant("no-vegetation").vegetation is False
    assert variant("clean").enabled() == []
    with pytest.raises(ValueError, match="unknown variant 'no-rain'"):
        variant("no-rain")


def test_realism_study_on_the_tiny_world(tmp_path):
    out = tmp_path / "study"
    result = run_realism(out, profile="tiny", variants=["street", "clean"], command="test")
    rows = result["variants"]
    assert set(rows) == {"street", "clean"}
    assert rows["clean"]["effects_off"] and not rows["street"]["effects_off"]
    for name, row in rows.items():
        assert row["world"]["points_per_sweep"] > 1000
        for protocol in PROTOCOLS:
            again = recompute_from_csv(out / name / f"scan-context-{protocol}" / "retrievals.csv")
            mean = again["sets"]["val"]["mean"]["radii"]
            assert row["scan_context"][protocol]["9"] == mean["9"]["recall@1"]
            # all queries: each map's Recall weighted by its queries, i.e. every query once
            maps = [m for m in again["sets"]["val"]["maps"].values() if m["n_queries"]]
            hits = sum(m["n_queries"] * m["radii"]["9"]["recall@1"] for m in maps)
            n = sum(m["n_queries"] for m in maps)
            assert row["scan_context"][protocol][all_key(9.0)] == (
                pytest.approx(hits / n) if n else None
            )
    assert (
        rows["street"]["world"]["boxes_per_keyframe"] > rows["clean"]["world"]["boxes_per_keyframe"]
    )
    saved = json.loads((out / "realism.json").read_text())
    assert saved["variants"] == json.loads(json.dumps(rows))
    # resuming reads the evaluations back instead of simulating again
    again = run_realism(out, profile="tiny", variants=["street", "clean"], command="test")
    assert again["variants"]["street"]["scan_context"] == rows["street"]["scan_context"]
    shares = [r["share"] for r in rows["street"]["revisits"]]
    assert sum(shares) == pytest.approx(1.0, abs=0.01)
    columns, table = realism_table(result)
    assert "autoplace R@1 9 m" in columns and len(table) == 2
    assert columns[-2:] == ["paper R@1 9 m, all queries", "autoplace R@1 9 m, all queries"]
    text = write_realism(result, out).read_text()
    assert "| street |" in text and "| 0-1 m | same |" in text
    pictures = place_pictures(out, profile="tiny", location="boston-seaport")
    assert all(p.stat().st_size > 10_000 for p in pictures)
    # the lite models, both objectives, both protocols, on one variant (tiny settings); its
    # world was deleted after scoring, so it is simulated again
    shutil.rmtree(out / "worlds" / "street")
    with_models = run_realism(
        out,
        profile="tiny",
        variants=["street"],
        models=["street"],
        model_overrides=tiny_overrides("train.epochs=1"),
        command="test",
    )
    assert (out / "worlds" / "street" / "v1.0-trainval").is_dir()
    models = with_models["variants"]["street"]["models"]
    assert set(models) == {"classification", "contrastive"}
    for objective in models.values():
        assert set(objective) == set(PROTOCOLS)
        assert all(len(p["loss_by_epoch"]) == 1 for p in objective.values())
        # (the tiny world's paper split keeps no validation query: its recall is None)
        assert objective["autoplace"]["9"] is not None, objective
    assert len(realism_table(with_models)[1]) == 4  # Scan Context + 2 models, clean
    curves = training_lines(with_models)
    assert len(curves) == 2 + 4 + 1 and "street, lite classification, paper: loss" in curves[2]
