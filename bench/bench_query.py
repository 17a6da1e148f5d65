"""Query latency: one scan loaded, eval-decimated, embedded and searched (batch 1);
prints JSON and a table.

    .venv/bin/python bench/bench_query.py [--queries 200] [--db 17061] [--threads 2]
        [--presets paper lite]

For each model preset (untrained weights: latency does not depend on them) and each index kind
(exact inner product, HNSW) over a database of realistic size (default 17,061 unit vectors of the
preset's dimension, the paper's class count, in one map), it times per query: reading a 34k-point
nuScenes ``.pcd.bin`` file, the fixed eval view (decimation 20), ``model.embed`` and the search, and
reports p50 / p95 (and the minimum, a floor when the machine is shared) in milliseconds, with the
load average. Goals: total p50 ≤ 50 ms (paper), ≤ 10 ms (lite).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from placecell.augment import eval_view
from placecell.config import AugmentConfig, ModelConfig
from placecell.console import print_table
from placecell.data.base import ScanRecord
from placecell.data.points import load_points
from placecell.evaluation.index import PlaceIndex
from placecell.models import build_model
from placecell.places.labels import ClassSpace

GOAL_MS = {"paper": 50.0, "lite": 10.0}


def fake_sweep(rng: np.random.Generator, n: int = 34_000) -> np.ndarray:
    """A sweep-shaped cloud: ranges 2–70 m over 32 beams, float32 × 5 as in nuScenes files."""
    az = rng.uniform(-np.pi, np.pi, n)
    el = np.deg2rad(rng.integers(0, 32, n) * (41.34 / 31) - 30.67)
    r = rng.uniform(2, 70, n)
    pts = np.stack(
        [
            r * np.cos(el) * np.cos(az),
            r * np.cos(el) * np.sin(az),
            r * np.sin(el),
            rng.uniform(0, 255, n),
            rng.integers(0, 32, n),
        ],
        axis=1,
    )
    return pts.astype(np.float32)


def database(n: int, dim: int, rng: np.random.Generator, kind: str) -> PlaceIndex:
    vecs = rng.normal(size=(n, dim)).astype(np.float32)
    vecs /= np.linalg.norm(vecs, axis=1, keepdims=True)
    xy = rng.uniform(0, 2000, (n, 2))
    recs = [
        ScanRecord(f"db{i}", "bench-map", "s", i, float(xy[i, 0]), float(xy[i, 1]), 0.0, Path("x"))
        for i in range(n)
    ]
    return PlaceIndex.build(
        vecs, recs, ClassSpace.from_records(recs), model_checksum="bench", kind=kind
    )


def pct(values: list[float], q: float) -> float:
    return round(float(np.percentile(np.array(values) * 1e3, q)), 3)


def run(preset: str, kind: str, files: list[Path], db_size: int, warmup: int) -> dict:
    rng = np.random.default_rng(0)
    model = build_model(ModelConfig(preset=preset), num_classes=db_size, seed=0).eval()
    dim = model.embedding_dim
    t0 = time.perf_counter()
    index = database(db_size, dim, rng, kind)
    build_s = time.perf_counter() - t0
    aug = AugmentConfig(decimation=20)
    parts: dict[str, list[float]] = {"load": [], "view": [], "embed": [], "search": [], "total": []}
    with torch.inference_mode():
        for i, path in enumerate([files[j % len(files)] for j in range(warmup)] + files):
            t0 = time.perf_counter()
            pts = load_points(path, "nuscenes")
            t1 = time.perf_counter()
            x = torch.from_numpy(eval_view(pts, aug, path.name))[None]
            t2 = time.perf_counter()
            emb = model.embed(x).numpy()
            t3 = time.perf_counter()
            index.search("bench-map", emb, 10)
            t4 = time.perf_counter()
            if i >= warmup:
                for key, dt in zip(parts, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t4 - t0)):
                    parts[key].append(dt)
    out = {
        "preset": preset,
        "index": kind,
        "dim": dim,
        "db_size": db_size,
        "points_in": aug.points_per_sample,
        "index_build_s": round(build_s, 2),
        "queries": len(files),
    }
    for key, vals in parts.items():
        out[f"{key}_p50_ms"], out[f"{key}_p95_ms"] = pct(vals, 50), pct(vals, 95)
    out["total_min_ms"] = pct(
        parts["total"], 0
    )  # the least-disturbed query: a floor on a shared machine
    out["goal_ms"] = GOAL_MS.get(preset)
    out["meets_goal_p50"] = out["goal_ms"] is not None and out["total_p50_ms"] <= out["goal_ms"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--queries", type=int, default=200)
    ap.add_argument("--db", type=int, default=17_061)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--warmup", type=int, default=10)
    ap.add_argument("--presets", nargs="+", default=["paper", "lite"])
    ap.add_argument("--kinds", nargs="+", default=["exact", "hnsw"])
    args = ap.parse_args()
    import faiss

    torch.set_num_threads(args.threads)
    faiss.omp_set_num_threads(args.threads)
    load_start = os.getloadavg()[0]
    rng = np.random.default_rng(1)
    with tempfile.TemporaryDirectory() as tmp:
        files = []
        for i in range(args.queries):
            path = Path(tmp) / f"q{i:04d}.pcd.bin"
            fake_sweep(rng).tofile(path)
            files.append(path)
        rows = [run(p, k, files, args.db, args.warmup) for p in args.presets for k in args.kinds]
    result = {
        "threads": args.threads,
        "cpu": platform.processor() or platform.machine(),
        "load_average_1m": {"start": load_start, "end": os.getloadavg()[0]},
        "torch": torch.__version__,
        "faiss": faiss.__version__,
        "results": rows,
    }
    print_table(
        f"query latency, ms (batch 1, {args.threads} threads, database {args.db:,})",
        [
            "preset",
            "index",
            "embed p50",
            "search p50",
            "total p50",
            "total p95",
            "total min",
            "goal",
        ],
        [
            [
                r["preset"],
                r["index"],
                r["embed_p50_ms"],
                r["search_p50_ms"],
                r["total_p50_ms"],
                r["total_p95_ms"],
                r["total_min_ms"],
                r["goal_ms"],
            ]
            for r in rows
        ],
    )
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
