"""Training throughput, peak memory and query latency of the place model (paper and lite presets).

Synthetic but realistic input: a 32-beam sweep (-30.67°..+10.67°, 1,084 azimuth steps, 70 m
range) ray-cast analytically against a ground plane and a street of box buildings, cars and
poles, ~33k points, then the training view (decimation k, dropout, yaw, jitter). One training
step = forward + masked cross-entropy (17,061 classes, 8 neighbours) + backward + Adam (fused).
Each case runs in its own process so that its peak RSS is its own.

    .venv/bin/python bench/bench_model.py                      # paper + lite, fp32 + bf16, CPU
    .venv/bin/python bench/bench_model.py --cases lite --precisions fp32 --steps 5
    .venv/bin/python bench/bench_model.py --device cuda --threads 16

Prints a table and, as the last stdout line, one JSON object (``--out`` also writes it).
Goals on 2 CPU threads: paper ≥ 8 samples/s and ≤ 50 ms per query; lite ≥ 40 samples/s and
≤ 10 ms per query. The machine may be shared: the table reports what was measured.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault(
    "COLUMNS", "150"
)  # before rich's console exists: keep the table whole in logs

import numpy as np  # noqa: E402
import torch  # noqa: E402

from placecell.augment import eval_view, train_view
from placecell.config import (
    AugmentConfig,  # noqa: E402
    ModelConfig,  # noqa: E402
)
from placecell.console import print_table, track  # noqa: E402
from placecell.losses import MaskedCrossEntropy  # noqa: E402
from placecell.models import build_model, count_parameters
from placecell.models.sampling import ball_query, farthest_point_sample, index_points  # noqa: E402
from placecell.runs import atomic_write_text

NUM_CLASSES = 17061
GOALS = {  # samples/s on 2 threads, ms per query
    "paper": {"samples_per_s": 8.0, "latency_p50_ms": 50.0},
    "lite": {"samples_per_s": 40.0, "latency_p50_ms": 10.0},
}


def synthetic_scan(
    rng: np.random.Generator, height: float = 1.84, max_range: float = 70.0
) -> np.ndarray:
    """(N, 5) float32 x, y, z, intensity, ring of an HDL-32E-like sweep down a street of boxes."""
    beams, steps = 32, 1084
    elev = np.deg2rad(np.linspace(-30.67, 10.67, beams))
    azim = np.linspace(-np.pi, np.pi, steps, endpoint=False) + rng.uniform(0, 2 * np.pi / steps)
    e, a = np.meshgrid(elev, azim, indexing="ij")
    d = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], -1).reshape(-1, 3)
    ring = np.repeat(np.arange(beams), steps)
    boxes: list[tuple[float, ...]] = []
    for side in (-1, 1):  # two rows of buildings with gaps and set-backs
        x = -90.0
        while x < 90:
            w, back, depth, h = (
                rng.uniform(8, 30),
                rng.uniform(7, 14),
                rng.uniform(8, 20),
                rng.uniform(5, 25),
            )
            y0, y1 = sorted((side * back, side * (back + depth)))
            boxes.append((x, y0, -height, x + w, y1, h - height))
            x += w + rng.uniform(0, 6)
    for _ in range(int(rng.integers(4, 14))):  # parked cars
        cx, cy = rng.uniform(-50, 50), rng.choice([-1, 1]) * rng.uniform(3, 6)
        boxes.append((cx - 2.2, cy - 0.9, -height, cx + 2.2, cy + 0.9, 1.5 - height))
    for _ in range(int(rng.integers(6, 20))):  # poles
        cx, cy = rng.uniform(-60, 60), rng.choice([-1, 1]) * rng.uniform(6, 7.5)
        boxes.append(
            (cx - 0.15, cy - 0.15, -height, cx + 0.15, cy + 0.15, rng.uniform(3, 8) - height)
        )
    lo, hi = np.array(boxes)[:, :3], np.array(boxes)[:, 3:]
    with np.errstate(divide="ignore", invalid="ignore"):  # ray-box slabs
        inv = 1.0 / d
        t0, t1 = lo[None] * inv[:, None], hi[None] * inv[:, None]
        near, far = np.minimum(t0, t1).max(-1), np.maximum(t0, t1).min(-1)
        t_box = np.where((near <= far) & (near > 0), near, np.inf).min(-1)
        t_ground = np.where(d[:, 2] < 0, -height / d[:, 2], np.inf)
    t = np.minimum(t_box, t_ground)
    ok = t < max_range
    rng_t = t[ok] + rng.normal(0, 0.02, ok.sum())
    wall = t_box[ok] < t_ground[ok]
    intensity = np.where(wall, 60.0, 20.0) + rng.uniform(0, 40, ok.sum())
    pts = np.column_stack([d[ok] * rng_t[:, None], intensity, ring[ok]]).astype(np.float32)
    return pts[rng.random(len(pts)) > 0.02]  # dropouts


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def _sampling_ms(model: torch.nn.Module, points: torch.Tensor, device: torch.device) -> float:
    """FPS + ball query of every level for one batch (what the MLPs do not cost)."""
    xyz = points[..., :3].contiguous()
    _sync(device)
    start = time.perf_counter()
    for level in model.encoder.levels:
        if level.cfg.group_all:
            break
        centres = index_points(xyz, farthest_point_sample(xyz, level.cfg.centroids))
        ball_query(xyz, centres, level.cfg.radius, level.cfg.neighbours)
        xyz = centres
    _sync(device)
    return (time.perf_counter() - start) * 1e3


def _latency_ms(
    model: torch.nn.Module, query: torch.Tensor, device: torch.device, amp: bool
) -> list[float]:
    """Wall milliseconds of 200 single-scan embeddings (after 10 warm-up runs)."""
    out = []
    with torch.inference_mode(), torch.autocast(device.type, dtype=torch.bfloat16, enabled=amp):
        for i in range(10 + 200):
            _sync(device)
            start = time.perf_counter()
            model.embed(query)
            _sync(device)
            if i >= 10:
                out.append((time.perf_counter() - start) * 1e3)
    return out


def run_case(
    preset: str, device_name: str, precision: str, batch: int, steps: int, warmup: int, seed: int
) -> dict:
    """Measure one (preset, device, precision) case in this process."""
    device = torch.device(device_name)
    rng = np.random.default_rng(seed)
    aug = AugmentConfig()
    scans = [synthetic_scan(rng) for _ in range(16)]
    t0 = time.perf_counter()
    views = [train_view(scans[i % len(scans)], aug, rng) for i in range(batch * 2)]
    augment_ms = (time.perf_counter() - t0) * 1e3 / len(views)
    batches = [
        torch.from_numpy(np.stack(views[i * batch : (i + 1) * batch])).to(device) for i in range(2)
    ]
    labels = torch.from_numpy(rng.integers(0, NUM_CLASSES, size=batch)).to(device)
    neighbours = torch.from_numpy(rng.integers(-1, NUM_CLASSES, size=(NUM_CLASSES, 8)))
    model = build_model(ModelConfig(preset=preset), NUM_CLASSES, seed=seed).to(device)
    loss_fn = MaskedCrossEntropy(neighbours).to(device)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3, fused=True)
    amp = precision == "bf16"

    def step(points: torch.Tensor) -> None:
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=amp):
            _, logits = model(points)
        loss = loss_fn(logits.float(), labels)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    model.train()
    times, cpu = [], []
    for i in range(warmup + steps):
        _sync(device)
        start, cpu_start = time.perf_counter(), time.process_time()
        step(batches[i % 2])
        _sync(device)
        if i >= warmup:
            times.append(time.perf_counter() - start)
            cpu.append(time.process_time() - cpu_start)
    sampling = _sampling_ms(model, batches[0], device)

    model.eval()
    query = torch.from_numpy(eval_view(scans[0], aug, "bench-query")).unsqueeze(0).to(device)
    lat = _latency_ms(model, query, device, amp)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # a server answering one query per core
    lat1 = _latency_ms(model, query, device, amp) if device.type == "cpu" else lat
    torch.set_num_threads(threads)
    t0 = time.perf_counter()
    for i in range(20):
        eval_view(scans[i % len(scans)], aug, f"tok{i}")
    prep_ms = (time.perf_counter() - t0) * 1e3 / 20

    med = statistics.median(times)
    peak = (
        torch.cuda.max_memory_allocated() / 2**20
        if device.type == "cuda"
        else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    )
    return {
        "preset": preset,
        "device": device_name,
        "precision": precision,
        "threads": torch.get_num_threads(),
        "batch": batch,
        "points": int(batches[0].shape[1]),
        "scan_points_mean": float(np.mean([len(s) for s in scans])),
        "params": count_parameters(model),
        "encoder_params": count_parameters(model.encoder),
        "step_s_median": med,
        "step_s_min": min(times),
        "samples_per_s": batch / med,
        "samples_per_s_best": batch / min(times),
        "cpu_s_per_sample": statistics.median(cpu) / batch,
        "sampling_ms_per_batch": sampling,
        "peak_mem_mib": peak,
        "peak_mem_kind": "cuda_max_allocated" if device.type == "cuda" else "rss",
        "latency_p50_ms": float(np.percentile(lat, 50)),
        "latency_p95_ms": float(np.percentile(lat, 95)),
        "latency_1thread_p50_ms": float(np.percentile(lat1, 50)),
        "latency_1thread_p95_ms": float(np.percentile(lat1, 95)),
        "augment_ms_per_scan": augment_ms,
        "eval_view_ms_per_scan": prep_ms,
        "load_avg_1min": os.getloadavg()[0],
    }


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--cases", default="paper,lite", help="comma-separated presets")
    p.add_argument("--precisions", default="fp32,bf16", help="fp32 and/or bf16 (autocast)")
    p.add_argument("--device", default="auto", help="cpu, cuda or auto")
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--steps", type=int, default=0, help="timed steps (0: 3 paper / 10 lite on CPU)")
    p.add_argument("--warmup", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    p.add_argument(
        "--one", default=None, help=argparse.SUPPRESS
    )  # internal: run one case, print JSON
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    device = (
        args.device if args.device != "auto" else ("cuda" if torch.cuda.is_available() else "cpu")
    )

    if args.one:
        preset, precision = args.one.split(":")
        steps = args.steps or (3 if preset == "paper" and device == "cpu" else 10)
        print(
            json.dumps(
                run_case(preset, device, precision, args.batch, steps, args.warmup, args.seed)
            )
        )
        return

    results = []
    cases = [(p, q) for p in args.cases.split(",") for q in args.precisions.split(",")]
    for preset, precision in track(cases, "bench cases", unit="case"):
        cmd = [sys.executable, __file__, "--one", f"{preset}:{precision}", "--device", device,
               "--threads", str(args.threads), "--batch", str(args.batch),
               "--steps", str(args.steps), "--warmup", str(args.warmup),
               "--seed", str(args.seed)]  # fmt: skip
        env = {**os.environ, "OMP_NUM_THREADS": str(args.threads)}
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
        if proc.returncode:
            sys.exit(f"bench case {preset}:{precision} failed:\n{proc.stderr}")
        results.append(json.loads(proc.stdout.strip().splitlines()[-1]))
    for r in results:
        goal = GOALS.get(r["preset"], {})
        r["goal_samples_per_s"] = goal.get("samples_per_s")
        r["goal_latency_p50_ms"] = goal.get("latency_p50_ms")
        r["meets_goals"] = (
            bool(goal)
            and r["samples_per_s"] >= goal["samples_per_s"]
            and r["latency_p50_ms"] <= goal["latency_p50_ms"]
        )
    print_table(
        f"place model on {device}, {args.threads} threads, batch {args.batch}",
        [
            "case",
            "samples/s",
            "best",
            "CPU ms/smp",
            "FPS+ball ms",
            "peak MiB",
            "p50 ms",
            "p95 ms",
            "1-thr p50",
            "load",
        ],
        [
            [
                f"{r['preset']} {r['precision']}",
                r["samples_per_s"],
                r["samples_per_s_best"],
                r["cpu_s_per_sample"] * 1e3,
                r["sampling_ms_per_batch"],
                round(r["peak_mem_mib"]),
                r["latency_p50_ms"],
                r["latency_p95_ms"],
                r["latency_1thread_p50_ms"],
                r["load_avg_1min"],
            ]  # fmt: skip
            for r in results
        ],
        caption=(
            "samples/s from the median step (best: fastest); CPU ms/smp: process CPU time per "
            "sample, which a busy machine inflates less than wall time; FPS+ball: sampling of one "
            "batch; p50/p95: one-scan query latency (1-thr: with one thread); goals (2 threads): "
            "paper 8/s & 50 ms, lite 40/s & 10 ms; load: 1-min load average"
        ),
    )
    blob = json.dumps(
        {"bench": "model", "device": device, "threads": args.threads, "cases": results}
    )
    if args.out:
        atomic_write_text(args.out, blob + "\n")
    print(blob)


if __name__ == "__main__":
    main()
