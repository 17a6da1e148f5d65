"""A real training run with the sampled head padded to 10⁶ classes:
memory, step time, bytes per class.

    .venv/bin/python bench/scale/bench_train_head.py [--dataroot worlds/small/nuscenes]
        [--extra-classes 1000000] [--sample-rate 0.1] [--steps 30] [--threads 2]
        [--out train_head.json]

Without ``--dataroot`` it simulates the ``tiny`` world into a temporary folder. Each run is
``placecell train`` in a fresh subprocess (so its peak RSS is its own) with the ``lite`` preset
at 512-d, ``--head sampled --extra-classes E`` (synthetic distractor cells,
:mod:`placecell.training.sampled_head`), ``train.max_steps`` steps and a snapshot every 10 steps;
s/step is the training-loop time between the first and the last snapshot (steps + data, the
first steps' warm-up left out). The baseline in the same invocation is the same run with the
dense head over the world's real classes. Prints a table, then one JSON line on stdout (also
written to ``--out``). The machine is shared: compare ratios within one run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from placecell.runs import atomic_write_text

ROOT = Path(__file__).resolve().parents[2]
LAUNCH = (
    "import atexit, resource, sys\nfrom placecell.cli import main\nsys.argv[0] = 'placecell'\n"
    "atexit.register(lambda: print('PEAK_RSS_KIB', "
    "resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr))\nmain()\n"
)  # the training process's own peak (not its loader workers')


def train_once(
    name: str, dataroot: Path, runs: Path, args: argparse.Namespace, head: list[str]
) -> dict:
    """``placecell train`` in a subprocess; the run's numbers from its metrics.json and
    snapshots.jsonl."""
    overrides = [
        f"data.dataroot={dataroot}",
        f"run.runs_dir={runs}",
        f"run.name={name}",
        "model.embedding_dim=512",
        f"train.max_steps={args.steps}",
        "train.epochs=1000",
        "train.val_every=0",
        "train.log_every=10",
        "train.snapshot_every=10",
        f"train.threads={args.threads}",
        f"train.batch_size={args.batch_size}",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": str(args.threads), "PLACECELL_QUIET": "1"}
    cmd = [
        sys.executable,
        "-c",
        LAUNCH,
        "train",
        "--config",
        "lite",
        *head,
        *overrides,
    ]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{name}: placecell train failed:\n{proc.stderr[-3000:]}")
    peak = int(proc.stderr.rsplit("PEAK_RSS_KIB", 1)[1].split()[0])
    run = (runs / "latest").resolve()
    m = json.loads((run / "metrics.json").read_text())
    snaps = [json.loads(line) for line in (run / "snapshots.jsonl").read_text().splitlines()]
    first, last = snaps[0], snaps[-1]
    s_per_step = (last["train_seconds"] - first["train_seconds"]) / max(
        last["step"] - first["step"], 1
    )
    shards = sorted((run / "checkpoints").glob("last.head-*.pt"))
    h = m["head"]
    return {
        "run": name,
        "head": h["kind"],
        "classes": h.get("classes", m["num_classes"]),
        "real_classes": m["num_classes"],
        "sample_rate": h.get("sample_rate"),
        "steps": m["steps"],
        "status": m["status"],
        "s_per_step": round(s_per_step, 3),
        "train_seconds": round(m["train_seconds"], 1),
        "peak_rss_mib": round(peak / 1024, 1),
        "wall_s": round(wall, 1),
        "head_state_bytes_per_class": h.get("state_bytes_per_class"),
        "head_table_bytes_per_class": h.get("table_bytes_per_class"),
        "head_shard_bytes_on_disk": sum(p.stat().st_size for p in shards),
        "last_loss": m["history"][-1]["loss"] if m["history"] else None,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--dataroot",
        type=Path,
        default=None,
        help="default: simulate the tiny world into a temp dir",
    )
    ap.add_argument("--extra-classes", type=int, default=1_000_000)
    ap.add_argument("--sample-rate", type=float, default=0.1)
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument(
        "--no-baseline", action="store_true", help="skip the dense-head run on the real classes"
    )
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    os.environ.setdefault("COLUMNS", "200")
    from placecell.console import print_table

    with tempfile.TemporaryDirectory(prefix="bench-train-head-") as tmp:
        dataroot = args.dataroot
        if dataroot is None:
            from placecell.sim.simulate import simulate

            dataroot = simulate("tiny", seed=0, out=Path(tmp) / "world" / "nuscenes")
        sampled = [
            "--head",
            "sampled",
            "--sample-rate",
            str(args.sample_rate),
            "--extra-classes",
            str(args.extra_classes),
        ]
        results = (
            [] if args.no_baseline else [train_once("full", dataroot, Path(tmp) / "full", args, [])]
        )
        results.append(train_once("sampled", dataroot, Path(tmp) / "sampled", args, sampled))
    base = results[0] if len(results) > 1 else None
    for r in results:
        if base:
            r["s_per_step_ratio_to_full"] = round(r["s_per_step"] / base["s_per_step"], 2)
    print_table(
        f"training with a sampled head ({args.steps} steps, batch {args.batch_size}, "
        f"{args.threads} threads)",
        [
            "run",
            "classes",
            "rate",
            "s/step",
            "× full",
            "peak RSS MiB",
            "head B/class",
            "shard GiB",
            "wall s",
        ],
        [
            [
                r["run"],
                f"{r['classes']:,}",
                r["sample_rate"] or "–",
                r["s_per_step"],
                r.get("s_per_step_ratio_to_full", "–"),
                r["peak_rss_mib"],
                r["head_state_bytes_per_class"] or "–",
                round(r["head_shard_bytes_on_disk"] / 2**30, 2),
                r["wall_s"],
            ]
            for r in results
        ],
        caption=f"world {dataroot}; load {os.getloadavg()[0]:.1f}",
    )
    out = {
        "bench": "train_head",
        "steps": args.steps,
        "batch_size": args.batch_size,
        "threads": args.threads,
        "dataroot": str(args.dataroot or "simulated tiny"),
        "results": results,
    }
    if args.out:
        atomic_write_text(args.out, json.dumps(out, indent=2) + "\n")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
