"""Training-step cost of each encoder × objective × precision × optimiser;
prints one JSON object and a table.

    .venv/bin/python bench/bench_objectives.py [--threads 2] [--batch 16] [--steps 5]
        [--classes 17061] [--encoders pointnet2 range_image] [--end-to-end]

Step mode (default): one fixed batch, timed (median wall time and process CPU time; on a shared
machine CPU ms/sample with ``--threads 1`` is the number that contention does not inflate) over
``--steps`` optimiser steps after two warm-up steps: forward, the objective's loss (masked
cross-entropy over ``--classes`` classes, or the batch-hard triplet loss on P × 2 places), backward
and Adam. Inputs are what the data pipeline gives each encoder: lite PointNet++ on 1,638 points
(decimation 20), the range-image encoder on a 32 × 1056 image. This isolates what the objective,
bf16 autocast and the fused Adam kernel cost, without file reading.

``--end-to-end`` also runs :func:`placecell.training.loop.train` (lite PointNet++, one loader
worker, no validation) with each objective on bench_train's synthetic world of 34k-point sweeps, so
the samples/s include loading and augmentation.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_train import rate, synthetic_world  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def fake_batch(encoder: str, batch: int, seed: int = 0):
    """A batch as the loader gives it: views of sweep-shaped scans, class ids,
    P × 2 place positions."""
    from placecell.config import AugmentConfig, ModelConfig
    from placecell.models.views import make_view
    from placecell.training.data import Batch

    rng = np.random.default_rng(seed)
    view = make_view(ModelConfig(encoder=encoder), AugmentConfig(decimation=20))
    items = []
    for _ in range(batch):
        az, r = rng.uniform(-np.pi, np.pi, 34_000), rng.uniform(2, 70, 34_000)
        ring = rng.integers(0, 32, 34_000)
        el = np.deg2rad(ring * (41.34 / 31) - 30.67)
        scan = np.stack(
            [
                r * np.cos(el) * np.cos(az),
                r * np.cos(el) * np.sin(az),
                r * np.sin(el),
                rng.uniform(0, 255, 34_000),
                ring,
            ],
            axis=1,
        ).astype(np.float32)
        items.append(view.train(scan, rng))
    places = np.repeat(np.arange(batch // 2), 2)
    pos = np.stack(
        [places * 50.0 + rng.uniform(0, 3, batch), rng.uniform(0, 3, batch), np.zeros(batch)], 1
    )
    return Batch(
        torch.from_numpy(np.stack(items)),
        torch.as_tensor(rng.integers(0, 100, batch)),
        torch.from_numpy(pos),
        [],
    )


def step_case(
    encoder: str, objective: str, precision: str, fused: bool, batch, classes: int, steps: int
) -> dict:
    from placecell.config import load_config
    from placecell.losses import build_loss
    from placecell.models import build_model, count_parameters
    from placecell.training.objectives import ClassificationObjective, ContrastiveObjective
    from placecell.training.optim import build_optimizer

    cfg = load_config(
        None,
        [
            "model.preset=lite",
            f"model.encoder={encoder}",
            f"train.objective={objective}",
            f"train.precision={precision}",
            f"train.fused={str(fused).lower()}",
        ],
    )
    if objective == "classification":
        neighbours = torch.full((classes, 8), -1, dtype=torch.long)
        obj = ClassificationObjective(build_loss(cfg.loss, "linear", neighbours))
    else:
        obj = ContrastiveObjective(cfg.contrastive)
    model = build_model(cfg.model, classes if obj.has_head else None, seed=0)
    opt = build_optimizer(model.parameters(), cfg.train)
    times, cpu = [], []
    for i in range(steps + 2):
        t0, c0 = time.perf_counter(), time.process_time()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bf16"):
            out = obj.loss(model, batch)
        opt.zero_grad(set_to_none=True)
        out.loss.backward()
        opt.step()
        if i >= 2:
            times.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
    s = float(np.median(times))
    return {
        "encoder": encoder,
        "objective": objective,
        "precision": precision,
        "fused_adam": fused,
        "parameters": count_parameters(model),
        "batch": len(batch),
        "s_per_step": round(s, 4),
        "samples_per_s": round(len(batch) / s, 2),
        "cpu_ms_per_sample": round(1e3 * float(np.median(cpu)) / len(batch), 1),
        "loss": round(float(out.loss.item()), 4),
    }


def end_to_end(objective: str, dataroot: Path, runs: Path, threads: int, epochs: int) -> dict:
    from placecell.config import load_config
    from placecell.training.loop import train

    cfg = load_config(
        "lite",
        [
            f"data.dataroot={dataroot}",
            f"run.runs_dir={runs}",
            f"run.name=bench-{objective}",
            "train.device=cpu",
            f"train.threads={threads}",
            "train.workers=1",
            "train.val_every=0",
            f"train.epochs={epochs}",
            "train.warmup=0",
            f"train.objective={objective}",
        ],
    )
    hist = json.loads((train(cfg) / "metrics.json").read_text())["history"]
    steady = hist[1:] if len(hist) > 1 else hist
    return {
        "objective": objective,
        "steps": hist[-1]["step"],
        "samples_per_s": rate(hist),
        "steady_samples_per_s": rate(steady),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--classes", type=int, default=17_061)
    ap.add_argument("--encoders", nargs="+", default=["pointnet2", "range_image"])
    ap.add_argument("--end-to-end", action="store_true")
    ap.add_argument("--epochs", type=int, default=2)
    args = ap.parse_args()
    os.environ.setdefault("PLACECELL_QUIET", "1")
    torch.set_num_threads(args.threads)
    from placecell.console import print_table

    load_before = os.getloadavg()[0]
    cases = [
        (e, o, p, f)
        for e in args.encoders
        for o in ("classification", "contrastive")
        for p in ("fp32", "bf16")
        for f in (True, False)
        if f or (o, p) == ("classification", "fp32")
    ]
    batches = {e: fake_batch(e, args.batch) for e in args.encoders}
    results = [step_case(e, o, p, f, batches[e], args.classes, args.steps) for e, o, p, f in cases]
    e2e = []
    if args.end_to_end:
        with tempfile.TemporaryDirectory() as tmp:
            world = synthetic_world(Path(tmp) / "synthetic")
            e2e = [
                end_to_end(o, world, Path(tmp) / "runs", args.threads, args.epochs)
                for o in ("classification", "contrastive")
            ]
    report = {
        "bench": "objectives",
        "threads": args.threads,
        "classes": args.classes,
        "torch": torch.__version__,
        "cpu": platform.processor() or platform.machine(),
        "cores": os.cpu_count(),
        "load_average_1m": [round(load_before, 2), round(os.getloadavg()[0], 2)],
        "steps": results,
        "end_to_end": e2e,
    }
    print(json.dumps(report))
    print_table(
        f"training step, batch {args.batch}, {args.threads} CPU threads (load "
        f"{report['load_average_1m']})",
        [
            "encoder",
            "objective",
            "precision",
            "fused Adam",
            "params",
            "s/step",
            "samples/s",
            "CPU ms/sample",
        ],
        [
            [
                r["encoder"],
                r["objective"],
                r["precision"],
                r["fused_adam"],
                f"{r['parameters'] / 1e6:.2f} M",
                r["s_per_step"],
                r["samples_per_s"],
                r["cpu_ms_per_sample"],
            ]
            for r in results
        ],
        caption=f"classification: {args.classes:,}-class decoder + masked CE; contrastive: no "
        "decoder, batch-hard triplet loss",
    )
    if e2e:
        print_table(
            "end to end (lite PointNet++, synthetic 34k-point sweeps, 1 loader worker)",
            ["objective", "steps", "samples/s", "steady"],
            [
                [r["objective"], r["steps"], r["samples_per_s"], r["steady_samples_per_s"]]
                for r in e2e
            ],
        )


if __name__ == "__main__":
    main()
