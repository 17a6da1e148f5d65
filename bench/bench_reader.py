"""Reader speed: keyframes listed per second and scans loaded (decoded to float32) per second.

    .venv/bin/python bench/bench_reader.py  # a nuScenes-scale world made on the fly
    .venv/bin/python bench/bench_reader.py --dataroot /data/sets/nuscenes --load 2000

Without ``--dataroot`` the fixture writer of the tests builds one version folder with
``--keyframes`` LIDAR_TOP keyframes (40 per scene, as nuScenes) and every sensor with ``--sweeps``
non-keyframe records between keyframes (5 gives ~72 sample_data records per keyframe, about
nuScenes' ratio), so listing runs at nuScenes table sizes. Scans there are tiny; the ``--load``
scans picked for the load test are rewritten with ``--scan-points`` points (a nuScenes sweep has
~34.7k). Loads run in a seeded random order with a warm page cache. Prints a JSON object, then a
table.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import random
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from placecell.console import print_table, track  # noqa: E402
from placecell.data import open_dataset  # noqa: E402
from placecell.errors import ScanError


def make_world(root: Path, keyframes: int, sweeps: int, seed: int) -> None:
    from nuscenes_fixture import write_nuscenes_fixture

    write_nuscenes_fixture(
        root,
        versions=("v1.0-trainval",),
        scenes=max(1, keyframes // 40),
        samples=40,
        sweeps=sweeps,
        points=64,
        seed=seed,
    )


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--dataroot", type=Path, help="an existing dataset (any kind open_dataset reads)"
    )
    ap.add_argument("--keyframes", type=int, default=30_000)
    ap.add_argument("--sweeps", type=int, default=5)
    ap.add_argument("--load", type=int, default=1000, help="scans to load")
    ap.add_argument("--scan-points", type=int, default=34_720)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-reader-") as tmp:
        root, write_s = args.dataroot, None
        if root is None:
            root = Path(tmp) / "nuscenes"
            t0 = time.perf_counter()
            child = multiprocessing.Process(
                target=make_world, args=(root, args.keyframes, args.sweeps, args.seed)
            )
            child.start()
            child.join()  # in a child so that the peak memory below is the reader's alone
            write_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        ds = open_dataset(root)
        list_s = time.perf_counter() - t0
        peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        picks = random.Random(args.seed).sample(
            ds.good_records(), min(args.load, len(ds.good_records()))
        )
        if args.dataroot is None:
            rng = np.random.default_rng(args.seed)
            for r in picks:
                rng.normal(0, 20, (args.scan_points, 5)).astype(np.float32).tofile(r.path)
        n_points, failed = 0, 0
        t0 = time.perf_counter()
        for r in track(picks, "loading scans", unit="scans"):
            try:
                n_points += len(ds.load(r))
            except ScanError:
                failed += 1
        load_s = time.perf_counter() - t0
        tables = sorted(root.glob("*/sample_data.json"))
        result = {
            "dataroot": str(args.dataroot)
            if args.dataroot
            else f"fixture world ({args.keyframes} keyframes, sweeps={args.sweeps})",
            "kind": ds.kind,
            "keyframes": len(ds.records),
            "sample_data_mb": round(sum(p.stat().st_size for p in tables) / 2**20, 1),
            "world_write_s": None if write_s is None else round(write_s, 2),
            "list_s": round(list_s, 3),
            "keyframes_per_s": round(len(ds.records) / list_s, 1),
            "list_peak_rss_mb": round(peak_mb, 1),
            "listing_problems": len(ds.problems),
            "scans_loaded": len(picks) - failed,
            "load_failed": failed,
            "mean_points": round(n_points / max(1, len(picks) - failed), 1),
            "load_s": round(load_s, 3),
            "scans_per_s": round(len(picks) / load_s, 1) if load_s else None,
            "mpoints_per_s": round(n_points / load_s / 1e6, 2) if load_s else None,
        }
    print(json.dumps(result, indent=2))
    print_table("reader benchmark", ["metric", "value"], [[k, v] for k, v in result.items()])


if __name__ == "__main__":
    main()
