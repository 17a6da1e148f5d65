"""Scan Context through the evaluation path of the
learned models: same files, same metrics, comparable."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from helpers import tiny_model
from placecell.baselines.scan_context import ScanContext
from placecell.data import open_dataset
from placecell.evaluation.evaluate import evaluate, recompute_from_csv
from placecell.evaluation.retrieval import EmbedSettings
from placecell.evaluation.retrievals_csv import read_csv
from placecell.evaluation.scan_context import ScanContextIndex, evaluate_scan_context
from placecell.models import build_model
from placecell.places.labels import ClassSpace
from placecell.places.protocols import make_split

PER_MAP = 30  # 27 training scans (the database), 3 validation queries per map


def place_scan(rng: np.random.Generator) -> np.ndarray:
    """A sensor-frame scan of one place: ground plus 40
    'buildings' (columns of points) of random heights."""
    cols = [
        np.column_stack(
            [rng.normal(cx, 0.5, 60), rng.normal(cy, 0.5, 60), rng.uniform(-1.8, h, 60)]
        )
        for cx, cy, h in zip(
            rng.uniform(-45, 45, 40), rng.uniform(-45, 45, 40), rng.uniform(1, 15, 40)
        )
    ]
    ground = np.column_stack([rng.uniform(-50, 50, (400, 2)), np.full(400, -1.8)])
    xyz = np.concatenate([ground, *cols])
    return np.column_stack([xyz, rng.uniform(0, 255, len(xyz))]).astype(np.float32)


def rotate(scan: np.ndarray, angle: float) -> np.ndarray:
    out = scan.copy()
    c, s = math.cos(angle), math.sin(angle)
    out[:, 0], out[:, 1] = c * scan[:, 0] - s * scan[:, 1], s * scan[:, 0] + c * scan[:, 1]
    return out


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two maps of 27 distinct places 10 m apart; the queries: place 3 again,
    place 11 seen turned by 90° (a drive the other way), and a place 500 m
    off (no database scan in its cell). One database scan is truncated."""
    root = tmp_path_factory.mktemp("sc") / "world"
    root.mkdir()
    rng = np.random.default_rng(0)
    rows = ["file,timestamp,x,y,yaw,map"]
    for name in ("a", "b"):
        scans = [place_scan(rng) for _ in range(PER_MAP - 3)]
        poses = [(10.0 * i + 0.3, 0.3, 0.0) for i in range(PER_MAP - 3)]
        scans += [scans[3], rotate(scans[11], math.pi / 2), place_scan(rng)]
        poses += [poses[3], (poses[11][0], poses[11][1], -math.pi / 2), (500.3, 0.3, 0.0)]
        for i, (scan, (x, y, yaw)) in enumerate(zip(scans, poses)):
            scan.tofile(root / f"{name}_{i:03d}.bin")
            rows.append(f"{name}_{i:03d}.bin,{1000 + i},{x},{y},{yaw},{name}")
    (root / "poses.csv").write_text("\n".join(rows) + "\n")
    (root / "a_005.bin").write_bytes(b"\x00" * 12)  # truncated: counted, not fatal
    return root


@pytest.fixture(scope="module")
def result(world: Path, tmp_path_factory: pytest.TempPathFactory) -> dict:
    ds = open_dataset(world)
    return evaluate_scan_context(
        ds, make_split(ds.records), None, tmp_path_factory.mktemp("out") / "sc", workers=1
    )


def test_writes_the_evaluation_files_and_they_recompute(result: dict) -> None:
    out = Path(result["out_dir"])
    for name in (
        "metrics.json",
        "metrics.md",
        "retrievals.csv",
        "plots/recall_vs_k_val.png",
        "plots/recall_vs_radius_val.png",
        "plots/pr_val.png",
    ):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    on_disk = json.loads((out / "metrics.json").read_text())
    assert recompute_from_csv(out / "retrievals.csv") == on_disk["metrics"] == result["metrics"]
    assert result["method"] == "scan_context" and result["scan_context"]["sectors"] == 60
    assert result["index"] == {
        "kind": "scan-context",
        "metric": "column-shift",
        "counts": {"a": 26, "b": 27},
    }
    assert (
        result["problems"]["count"] == 1 and result["problems"]["scans"][0]["token"] == "a_005.bin"
    )
    assert "| Recall@1 |" in (out / "metrics.md").read_text()


def test_revisits_are_found_in_either_direction(result: dict) -> None:
    val = result["metrics"]["sets"]["val"]
    for name in ("a", "b"):
        mm = val["maps"][name]
        assert mm["n_queries"] == 2 and mm["n_unmatched"] == 1
        assert mm["radii"]["2"]["recall@1"] == 1.0
    ret, _ = read_csv(Path(result["out_dir"], "retrievals.csv").read_text())
    top = {
        q: (toks[0], float(s[0])) for q, toks, s in zip(ret.query_token, ret.db_token, ret.score)
    }
    assert top["a_027.bin"][0] == "a_003.bin" and top["a_027.bin"][1] == pytest.approx(
        1.0, abs=1e-6
    )
    assert (
        top["b_028.bin"][0] == "b_011.bin" and top["b_028.bin"][1] > 0.9
    )  # turned by 90°: still the best


def test_the_recall_table_lines_up_with_a_models(world: Path, result: dict, tmp_path: Path) -> None:
    """Same queries, same keys, same layout: the two tables can be put side by side."""
    ds = open_dataset(world)
    model = build_model(tiny_model("model.embedding_dim=8"), num_classes=3, seed=0)
    learned = evaluate(
        model,
        ds,
        make_split(ds.records),
        None,
        tmp_path / "model",
        embed=EmbedSettings(decimation=4, num_points=128),
    )

    def shape(obj: object) -> object:
        return (
            {k: shape(v) for k, v in obj.items()} if isinstance(obj, dict) else type(obj).__name__
        )

    assert shape(learned["metrics"]) == shape(result["metrics"])
    assert learned["k_retrieved"] == result["k_retrieved"]
    a, _ = read_csv((tmp_path / "model" / "retrievals.csv").read_text())
    b, _ = read_csv(Path(result["out_dir"], "retrievals.csv").read_text())
    assert (a.query_token, a.query_set, a.matched.tolist()) == (
        b.query_token,
        b.query_set,
        b.matched.tolist(),
    )


def test_index_pads_when_a_map_has_fewer_scans_than_k() -> None:
    from placecell.data.base import ScanRecord

    recs = [ScanRecord(f"t{i}", "m", "s", i, float(10 * i), 0.0, 0.0, Path("x")) for i in range(3)]
    sc = ScanContext()
    rng = np.random.default_rng(1)
    descs = np.stack([sc.describe(place_scan(rng)) for _ in recs])
    index = ScanContextIndex(descs, recs, ClassSpace.from_records(recs), sc)
    scores, rows = index.search("m", descs[[2, 0]], k=5)
    assert rows.shape == scores.shape == (2, 5)
    assert (
        rows[:, 0].tolist() == [2, 0]
        and (rows[:, 3:] == -1).all()
        and np.isnan(scores[:, 3:]).all()
    )
    assert sorted(rows[0, :3].tolist()) == [0, 1, 2] and index.schema["counts"] == {"m": 3}
