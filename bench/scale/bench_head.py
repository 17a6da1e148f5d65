"""Memory and step time of the Partial FC head from 17k to 10⁷ classes, against the dense 17k head.

    .venv/bin/python bench/scale/bench_head.py [--classes 17061 100000 1000000 10000000]
        [--rates 1.0 0.1] [--extra 1000000:0.02] [--threads 2] [--out head.json]

Each configuration runs in a fresh subprocess (so peak RSS is its own): a ``roads`` grid layout
of C cells on 4 maps (:func:`placecell.models.partial_fc.scale_layouts.grid_layout`), its r = 1
neighbour table, a :class:`~placecell.models.partial_fc.PartialFCHead` (linear logits + bias, the
paper's decoder) with :class:`~placecell.models.partial_fc.RowAdam`, and head steps (forward +
backward + optimiser step) on batch 64 × 512-d. The baseline in the same run is the dense
17,061-class head: ``nn.Linear`` + :class:`~placecell.losses.MaskedCrossEntropy` +
``torch.optim.Adam``. A configuration whose estimated memory exceeds 80 % of ``MemAvailable`` is
skipped and reported as such. The machine is shared: compare the ratios of one run, not absolute
times across runs. Prints a table, then one JSON line on stdout (also written to ``--out``).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path
from statistics import median

from placecell.runs import atomic_write_text

DIM, BATCH, PAPER_CLASSES = 512, 64, 17061
ADAM_BYTES = DIM * 4 * 3 + 4 + 12  # weights, 2 moments, int32 step, bias column (w, m, v)


def rss_mib() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def mem_available_gib() -> float:
    with open("/proc/meminfo") as f:
        for line in f:
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) / 2**20
    return float("nan")


def run_one(cfg: dict) -> dict:
    """One configuration, in this (fresh) process."""
    import torch

    from placecell.losses import MaskedCrossEntropy
    from placecell.models.partial_fc import PartialFCHead, RowAdam
    from placecell.models.partial_fc.scale_layouts import grid_layout

    torch.set_num_threads(cfg["threads"])
    torch.manual_seed(0)
    classes, rate = cfg["classes"], cfg["rate"]
    t0 = time.perf_counter()
    space = grid_layout(classes, maps=4, seed=0)
    table = space.neighbour_table(1)
    layout_s = time.perf_counter() - t0
    rss_before = rss_mib()
    gen = torch.Generator().manual_seed(1)

    def batch():
        emb = torch.nn.functional.normalize(
            torch.randn(BATCH, DIM, generator=gen), dim=1
        ).requires_grad_()
        return emb, torch.randint(0, classes, (BATCH,), generator=gen)

    if cfg["mode"] == "dense":
        head = torch.nn.Linear(DIM, classes)
        loss_fn = MaskedCrossEntropy(table)
        del table, space
        opt = torch.optim.Adam(head.parameters(), lr=1e-3)

        def step() -> None:
            emb, labels = batch()
            opt.zero_grad()
            loss_fn(head(emb), labels).backward()
            opt.step()

        step()
        params = list(head.parameters())
        state = [t for s in opt.state.values() for t in s.values() if torch.is_tensor(t)]
        grads = [p.grad for p in params]  # held between backward and the next zero_grad
        state_bytes = sum(t.numel() * t.element_size() for t in params + state + grads)
        table_bytes = loss_fn.neighbours.numel() * loss_fn.neighbours.element_size()
        sample = classes
    else:
        head = PartialFCHead(DIM, classes, table, sample_rate=rate, margin="none", seed=0)
        del table, space
        opt = RowAdam(head, lr=1e-3)

        def step() -> None:
            emb, labels = batch()
            head(emb, labels).backward()
            opt.step()

        step()
        state_bytes, table_bytes = head.state_bytes(), head.table_bytes()
        sample = len(head.last_class_ids)
    rss_init = rss_mib()
    times: list[float] = []
    cpu: list[float] = []
    t_start = time.perf_counter()
    while len(times) < cfg["min_steps"] or (
        time.perf_counter() - t_start < cfg["min_seconds"] and len(times) < 50
    ):
        t, c = time.perf_counter(), time.process_time()
        step()
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return {
        **cfg,
        "sampled_rows": sample,
        "layout_s": round(layout_s, 2),
        "state_bytes_per_class": round(state_bytes / classes, 1),
        "table_bytes_per_class": round(table_bytes / classes, 1),
        "rss_before_head_mib": round(rss_before, 1),
        "rss_after_first_step_mib": round(rss_init, 1),
        "peak_rss_mib": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "step_ms_median": round(1000 * median(times), 1),
        "step_ms_min": round(1000 * min(times), 1),
        "step_cpu_ms_median": round(1000 * median(cpu), 1),
        "steps_timed": len(times),
    }


def estimate_gib(cfg: dict) -> float:
    """Rough peak of a configuration: head state, a full-size gradient at rate 1, layout, tables."""
    c = cfg["classes"]
    per_class = ADAM_BYTES + (DIM + 1) * 4 * (2 if cfg["rate"] >= 1 else 3 * cfg["rate"]) + 200
    return c * per_class / 2**30 + 0.5


def launch(cfg: dict) -> dict:
    env = {**os.environ, "OMP_NUM_THREADS": str(cfg["threads"]), "PLACECELL_QUIET": "1"}
    cmd = [sys.executable, __file__, "--one", json.dumps(cfg)]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        last = (
            proc.stderr.strip().splitlines()[-1]
            if proc.stderr.strip()
            else f"exit {proc.returncode}"
        )
        return {**cfg, "error": last}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def memory_plan(bytes_per_class: float, sampled_row_bytes: float) -> list[dict]:
    """GiB per GPU for 10⁷ and 10⁸ cells on 8 GPUs at sample rate 0.1, from measured bytes."""
    plans = []
    for cells in (10**7, 10**8):
        shard = cells / 8
        persistent = shard * bytes_per_class / 2**30
        transient = 0.1 * shard * sampled_row_bytes / 2**30
        logits = (
            BATCH * 8 * 0.1 * shard * 4 * 3 / 2**30
        )  # z, softmax (= its gradient), margin temps; N = 512
        total = persistent + transient + logits
        plans.append(
            {
                "cells": cells,
                "gpus": 8,
                "rows_per_gpu": int(shard),
                "persistent_gib": round(persistent, 1),
                "transient_gib": round(transient + logits, 1),
                "total_gib": round(total, 1),
                "dense_adam_gib_per_gpu_if_model_parallel": round(
                    shard * (16 * DIM + 16) / 2**30, 1
                ),
            }
        )
    return plans


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--classes", type=int, nargs="+", default=[PAPER_CLASSES, 10**5, 10**6, 10**7])
    ap.add_argument("--rates", type=float, nargs="+", default=[1.0, 0.1])
    ap.add_argument("--extra", nargs="*", default=["1000000:0.02"], help="more classes:rate points")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--min-steps", type=int, default=5)
    ap.add_argument("--min-seconds", type=float, default=5.0)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--one", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        print(json.dumps(run_one(json.loads(args.one))))
        return
    os.environ.setdefault("COLUMNS", "200")  # a wide table even when stdout is a file
    from placecell.console import print_table, track

    common = {"threads": args.threads, "min_steps": args.min_steps, "min_seconds": args.min_seconds}
    configs = [{"mode": "dense", "classes": PAPER_CLASSES, "rate": 1.0, **common}]
    configs += [
        {"mode": "partial_fc", "classes": c, "rate": r, **common}
        for c in args.classes
        for r in args.rates
    ]
    for point in args.extra:
        c, r = point.split(":")
        configs.append({"mode": "partial_fc", "classes": int(c), "rate": float(r), **common})
    configs.append(
        dict(configs[0])
    )  # the baseline again at the end: shows the drift of the machine's load
    results = []
    for cfg in track(configs, "head configs", unit="config"):
        need, have = estimate_gib(cfg), mem_available_gib()
        if need > 0.8 * have:
            results.append({**cfg, "skipped": f"needs ~{need:.0f} GiB, {have:.0f} GiB available"})
            continue
        results.append(launch(cfg))
    dense = [r for r in results if r["mode"] == "dense" and "step_ms_median" in r]
    base = median(r["step_ms_median"] for r in dense) if dense else None
    base_cpu = median(r["step_cpu_ms_median"] for r in dense) if dense else None
    for r in results:
        if "step_ms_median" in r and base:
            r["ratio_to_dense_17k"] = round(r["step_ms_median"] / base, 2)
            r["cpu_ratio_to_dense_17k"] = round(r["step_cpu_ms_median"] / base_cpu, 2)
    pfc_1e6 = next(
        (
            r
            for r in results
            if r["mode"] == "partial_fc"
            and r["classes"] == 10**6
            and r["rate"] == 0.1
            and "peak_rss_mib" in r
        ),
        None,
    )
    sampled_row_bytes = (
        (pfc_1e6["peak_rss_mib"] - pfc_1e6["rss_before_head_mib"]) * 2**20 / pfc_1e6["sampled_rows"]
        - pfc_1e6["state_bytes_per_class"] * pfc_1e6["classes"] / pfc_1e6["sampled_rows"]
        if pfc_1e6
        else 4 * (DIM + 1) * 4
    )
    summary = {
        "dim": DIM,
        "batch": BATCH,
        "threads": args.threads,
        "configs": results,
        "transient_bytes_per_sampled_row": round(sampled_row_bytes, 1),
        "memory_plan_8_gpus_rate_0.1": memory_plan(
            pfc_1e6["state_bytes_per_class"] if pfc_1e6 else ADAM_BYTES, max(sampled_row_bytes, 0.0)
        ),
    }
    rows = [
        [
            r["mode"],
            r["classes"],
            r["rate"],
            r.get("sampled_rows"),
            r.get("state_bytes_per_class"),
            r.get("table_bytes_per_class"),
            r.get("peak_rss_mib"),
            r.get("step_ms_median"),
            r.get("ratio_to_dense_17k"),
            r.get("step_cpu_ms_median"),
            r.get("cpu_ratio_to_dense_17k"),
            r.get("skipped") or r.get("error"),
        ]
        for r in results
    ]
    print_table(
        "class head: memory and step time (batch 64, 512-d)",
        [
            "head",
            "classes",
            "rate",
            "rows/step",
            "state B/class",
            "table B/class",
            "peak RSS MiB",
            "step ms",
            "× dense",
            "step CPU ms",
            "CPU × dense",
            "note",
        ],
        rows,
        caption=f"{args.threads} CPU threads; each config in a fresh process; × dense: the median "
        "of the dense 17k runs (first and last)",
    )
    print_table(
        "memory per GPU, 8 GPUs, sample rate 0.1 (from the measured bytes)",
        ["cells", "rows/GPU", "persistent GiB", "transient GiB", "total GiB", "dense Adam GiB/GPU"],
        [
            [
                p["cells"],
                p["rows_per_gpu"],
                p["persistent_gib"],
                p["transient_gib"],
                p["total_gib"],
                p["dense_adam_gib_per_gpu_if_model_parallel"],
            ]
            for p in summary["memory_plan_8_gpus_rate_0.1"]
        ],
    )
    line = json.dumps(summary)
    if args.out:
        atomic_write_text(args.out, line + "\n")
    print(line)


if __name__ == "__main__":
    main()
