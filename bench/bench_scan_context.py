"""Scan Context speed: descriptor time per scan and search time per query over a
5,000-scan database.

The scans are real simulator sweeps (Embree ray casting, full-resolution HDL-32E, ~30k points) at
random places and headings on the roads of one simulated map (``small`` profile, Boston layout),
so the ring keys and column statistics look like real data. Queries are re-scans on a *later log
date* (other parked cars, grown trees) about 1 m (per axis) from a database scan, at a random
heading. Next to the timings it prints Recall@1 at 5 and 10 m and the median yaw error of the
matched shift — sanity checks of the baseline on simulated streets, not benchmark results.

Prints a table, then one JSON line on stdout (``--out`` also writes it, atomically).

    OMP_NUM_THREADS=1 .venv/bin/python bench/bench_scan_context.py --n 5000 --queries 200
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from placecell.baselines import ScanContext, ScanContextDatabase
from placecell.console import print_table, track
from placecell.sim.profiles import get_profile
from placecell.sim.raycast import Raycaster
from placecell.sim.roads import point_at
from placecell.sim.sensor import HDL32E, pose_matrix, sensor_to_map, yaw_to_quat
from placecell.sim.world import World

LOCATION = "boston-seaport"


def road_poses(world: World, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 4) x, y, z, yaw: random places on the road centre lines
    (length-weighted), random heading."""
    roads = world.network.roads
    lengths = np.array([r.length for r in roads])
    pick = rng.choice(len(roads), size=n, p=lengths / lengths.sum())
    out = np.zeros((n, 4))
    for i, r in enumerate(pick):
        line = roads[r].line
        out[i, :2] = point_at(line, np.array([rng.uniform(0, roads[r].length)]))[0]
    out[:, 2] = world.terrain.height(out[:, :2])
    out[:, 3] = rng.uniform(-np.pi, np.pi, n)
    return out


def sweeps(
    rc: Raycaster, poses: np.ndarray, rng: np.random.Generator, what: str
) -> list[np.ndarray]:
    sensor = HDL32E()
    return [
        sensor.sweep(rc, sensor_to_map(pose_matrix(p[:3], yaw_to_quat(p[3]))), rng)
        for p in track(poses, what, unit="sweeps")
    ]


def ms(values: list[float]) -> dict[str, float]:
    a = np.asarray(values) * 1e3
    return {
        "mean_ms": float(a.mean()),
        "p50_ms": float(np.median(a)),
        "p95_ms": float(np.percentile(a, 95)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=5000, help="database scans")
    ap.add_argument("--queries", type=int, default=200)
    ap.add_argument("--k", type=int, default=25, help="neighbours returned by the batched search")
    ap.add_argument("--profile", default="small", help="simulator profile of the map")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="", help="also write the JSON here (atomic)")
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)

    t0 = time.perf_counter()
    world = World(LOCATION, get_profile(args.profile).maps[LOCATION], args.seed)
    rc_db, rc_q = (
        Raycaster(world.static_mesh(0)),
        Raycaster(world.static_mesh(len(world.dates) - 1)),
    )
    world_s = time.perf_counter() - t0
    db_poses = road_poses(world, args.n, rng)
    q_src = rng.choice(args.n, size=args.queries, replace=False)
    q_poses = db_poses[q_src].copy()
    q_poses[:, :2] += rng.normal(0, 1.0, (args.queries, 2))
    q_poses[:, 2] = world.terrain.height(q_poses[:, :2])
    q_poses[:, 3] = rng.uniform(-np.pi, np.pi, args.queries)
    t0 = time.perf_counter()
    db_scans = sweeps(rc_db, db_poses, rng, "database sweeps")
    q_scans = sweeps(rc_q, q_poses, rng, "query sweeps")
    sweep_s = (time.perf_counter() - t0) / (args.n + args.queries)

    sc = ScanContext()
    threads = _threads()  # also imports faiss before anything is timed
    describe_s, descs = [], []
    for pts in track(db_scans + q_scans, "describe", unit="scans"):
        t = time.perf_counter()
        descs.append(sc.describe(pts))
        describe_s.append(time.perf_counter() - t)
    db_desc, q_desc = np.stack(descs[: args.n]), np.stack(descs[args.n :])
    t = time.perf_counter()
    db = ScanContextDatabase(db_desc, sc)
    build_s = time.perf_counter() - t

    single_s, top1, shift = (
        [],
        np.zeros(args.queries, dtype=np.int64),
        np.zeros(args.queries, dtype=np.int64),
    )
    for i in track(range(args.queries), "search", unit="queries"):
        t = time.perf_counter()
        res = db.search(q_desc[i], k=1)
        single_s.append(time.perf_counter() - t)
        top1[i], shift[i] = res.rows[0], res.shifts[0]
    t = time.perf_counter()
    batch = db.search_many(q_desc, k=args.k)
    batch_s = (time.perf_counter() - t) / args.queries

    err = np.linalg.norm(db_poses[top1, :2] - q_poses[:, :2], axis=1)
    true_rel = q_poses[:, 3] - db_poses[top1, 3]  # query sensor yaw relative to its match
    yaw_err = np.abs(np.angle(np.exp(1j * (-np.asarray(sc.yaw(shift)) - true_rel))))
    ok5 = err <= 5.0
    result = {
        "bench": "scan_context",
        "database": args.n,
        "queries": args.queries,
        "k": args.k,
        "candidates": sc.candidates,
        "descriptor": list(sc.shape),
        "max_range_m": sc.max_range,
        "points_per_scan": float(np.mean([len(p) for p in db_scans])),
        "describe": ms(describe_s),
        "search_k1": ms(single_s),
        "search_many_ms_per_query": batch_s * 1e3,
        "database_build_ms": build_s * 1e3,
        "sim_sweep_ms": sweep_s * 1e3,
        "world_build_s": world_s,
        "recall@1_5m": float(ok5.mean()),
        "recall@1_10m": float((err <= 10.0).mean()),
        "recall@k_5m": float(
            (np.linalg.norm(db_poses[batch.rows, :2] - q_poses[:, None, :2], axis=2) <= 5.0)
            .any(axis=1)
            .mean()
        ),
        "median_yaw_error_deg_matched": float(np.degrees(np.median(yaw_err[ok5])))
        if ok5.any()
        else None,
        "threads": threads,
        "profile": args.profile,
        "seed": args.seed,
    }
    print_table(
        f"Scan Context, {args.n:,} database scans",
        ["measure", "value"],
        [
            ["points per scan", round(result["points_per_scan"])],
            [
                "describe (ms/scan, mean / p95)",
                f"{result['describe']['mean_ms']:.2f} / {result['describe']['p95_ms']:.2f}",
            ],
            [
                "search k=1 (ms/query, mean / p95)",
                f"{result['search_k1']['mean_ms']:.2f} / {result['search_k1']['p95_ms']:.2f}",
            ],
            [f"search_many k={args.k} (ms/query)", round(batch_s * 1e3, 3)],
            ["database build (ms)", round(build_s * 1e3, 2)],
            ["Recall@1 5 m / 10 m", f"{result['recall@1_5m']:.3f} / {result['recall@1_10m']:.3f}"],
            [f"Recall@{args.k} 5 m", result["recall@k_5m"]],
            ["median yaw error, matched (deg)", result["median_yaw_error_deg_matched"]],
        ],
        caption="simulated sweeps; queries on a later log date, ~1 m off, random heading",
    )
    text = json.dumps(result)
    if args.out:
        from placecell.runs import atomic_write_text

        atomic_write_text(args.out, text + "\n")
    print(text)


def _threads() -> int:
    import faiss

    return int(faiss.omp_get_max_threads())


if __name__ == "__main__":
    main()
