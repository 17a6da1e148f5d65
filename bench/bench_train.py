"""End-to-end training throughput and peak memory per model preset;
prints one JSON object and a table.

    .venv/bin/python bench/bench_train.py [--dataroot DIR | --world synthetic|tiny] [--threads 2]
                                          [--presets paper lite] [--epochs 2]

Each preset runs :func:`placecell.training.loop.train` from its preset (CPU, ``--threads``
torch threads, one loader worker, no validation) for ``--epochs`` epochs in a fresh
subprocess, so that peak RSS is the preset's own. Samples/s counts everything a training step
costs: reading the scan files, decimation and augmentation in the worker, collation, forward,
masked cross-entropy, backward and the optimiser step (not the per-epoch checkpoint). "steady"
leaves out the first epoch (worker start-up, first-touch allocations) when there is more than one.

Worlds: ``--dataroot`` any dataset; ``--world tiny`` the simulator's tiny profile (quarter
azimuth resolution, ~5.5k points per scan); ``--world synthetic`` (default) 256 sweep-shaped
34k-point scans on two looping drives, so file reading costs what a real HDL-32E sweep costs.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def synthetic_world(root: Path, scans: int = 256, points: int = 34_000, seed: int = 0) -> Path:
    """A folder dataset of sweep-shaped scans (ranges 2–70 m over 32 beams) along two loops."""
    root.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    rows = ["file,timestamp,x,y,yaw,map"]
    for i in range(scans):
        m, k = i % 2, i // 2
        a = 2 * math.pi * (k % 16) / 16
        az, r = rng.uniform(-np.pi, np.pi, points), rng.uniform(2, 70, points)
        el = np.deg2rad(rng.integers(0, 32, points) * (41.34 / 31) - 30.67)
        cloud = np.stack(
            [
                r * np.cos(el) * np.cos(az),
                r * np.cos(el) * np.sin(az),
                r * np.sin(el),
                rng.uniform(0, 255, points),
            ],
            axis=1,
        ).astype(np.float32)
        np.save(root / f"s{i:04d}.npy", cloud)
        rows.append(
            f"s{i:04d}.npy,{i * 500_000},{20 * math.cos(a) + 500 * m:.3f},"
            f"{20 * math.sin(a):.3f},{a:.3f},loop-{m}"
        )
    (root / "poses.csv").write_text("\n".join(rows) + "\n")
    return root


def rate(epochs: list[dict]) -> float:
    """Samples per second over whole epochs of a run's history."""
    return round(
        sum(h["seconds"] * h["samples_per_s"] for h in epochs) / sum(h["seconds"] for h in epochs),
        2,
    )


def child(preset: str, dataroot: str, threads: int, epochs: int, runs: str) -> dict:
    """One preset's run (in this process); returns its numbers."""
    from placecell.config import load_config
    from placecell.training.loop import train

    cfg = load_config(
        preset,
        [
            f"data.dataroot={dataroot}",
            f"run.runs_dir={runs}",
            f"run.name=bench-{preset}",
            "train.device=cpu",
            f"train.threads={threads}",
            "train.workers=1",
            "train.val_every=0",
            f"train.epochs={epochs}",
            "train.warmup=0",
        ],
    )
    r0 = resource.getrusage(resource.RUSAGE_SELF)
    run = train(cfg)
    r1 = resource.getrusage(resource.RUSAGE_SELF)
    m = json.loads((run / "metrics.json").read_text())
    hist = m["history"]
    steady = hist[1:] if len(hist) > 1 else hist
    self_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    kids_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return {
        "preset": preset,
        "batch_size": cfg.train.batch_size,
        "points_per_sample": cfg.augment.points_per_sample,
        "parameters": m["parameters"],
        "num_classes": m["num_classes"],
        "train_scans": m["train_scans"],
        "epochs": len(hist),
        "steps": m["steps"],
        "samples_per_s": rate(hist),
        "steady_samples_per_s": rate(steady),
        "seconds_per_step": round(cfg.train.batch_size / rate(steady), 3),
        "main_cpu_s_per_sample": round(
            (r1.ru_utime + r1.ru_stime - r0.ru_utime - r0.ru_stime)
            / (m["steps"] * cfg.train.batch_size),
            4,
        ),
        "peak_rss_mb": round(self_kb / 1024, 1),
        "peak_worker_rss_mb": round(kids_kb / 1024, 1),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataroot", type=Path)
    ap.add_argument("--world", choices=["synthetic", "tiny"], default="synthetic")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--presets", nargs="+", default=["paper", "lite"])
    ap.add_argument("--epochs", type=int, default=2)
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--runs", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(
            json.dumps(child(args.child, str(args.dataroot), args.threads, args.epochs, args.runs))
        )
        return

    from placecell.console import print_table

    with tempfile.TemporaryDirectory() as tmp:
        dataroot = args.dataroot
        if dataroot is None and args.world == "tiny":
            from placecell.sim.simulate import simulate

            dataroot = simulate("tiny", seed=0, out=Path(tmp) / "tiny")
        elif dataroot is None:
            dataroot = synthetic_world(Path(tmp) / "synthetic")
        env = {**os.environ, "PLACECELL_QUIET": "1", "OMP_NUM_THREADS": str(args.threads)}
        results = []
        load_before = os.getloadavg()[0]
        for preset in args.presets:
            out = subprocess.run(
                [
                    sys.executable,
                    __file__,
                    "--child",
                    preset,
                    "--dataroot",
                    str(dataroot),
                    "--threads",
                    str(args.threads),
                    "--epochs",
                    str(args.epochs),
                    "--runs",
                    str(Path(tmp) / "runs"),
                ],
                env=env,
                capture_output=True,
                text=True,
                check=False,
            )
            if out.returncode != 0:
                raise SystemExit(f"preset {preset} failed:\n{out.stderr[-3000:]}")
            results.append(json.loads(out.stdout.strip().splitlines()[-1]))
    report = {
        "bench": "train",
        "dataroot": str(args.dataroot or args.world),
        "threads": args.threads,
        "cpu": platform.processor() or platform.machine(),
        "cores": os.cpu_count(),
        "load_average_1m": [round(load_before, 2), round(os.getloadavg()[0], 2)],
        "results": results,
    }
    print(json.dumps(report))
    print_table(
        f"training throughput ({args.threads} CPU threads, 1 loader worker, load "
        f"{report['load_average_1m']})",
        [
            "preset",
            "batch",
            "points",
            "params",
            "samples/s",
            "steady",
            "s/step",
            "cpu s/sample",
            "RSS MB",
        ],
        [
            [
                r["preset"],
                r["batch_size"],
                r["points_per_sample"],
                f"{r['parameters'] / 1e6:.2f} M",
                r["samples_per_s"],
                r["steady_samples_per_s"],
                r["seconds_per_step"],
                r["main_cpu_s_per_sample"],
                r["peak_rss_mb"],
            ]
            for r in results
        ],
        caption="samples/s include file reading, augmentation in the worker, "
        "forward/backward and the optimiser step",
    )


if __name__ == "__main__":
    main()
