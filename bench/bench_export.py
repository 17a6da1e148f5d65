"""Latency per scan of the embedding model: torch eager (FPS in torch, and in numpy as
``placecell serve --checkpoint`` runs it) against the exported ONNX (onnxruntime) and
TorchScript models, on the same prepared inputs, in one process.

    .venv/bin/python bench/bench_export.py --checkpoint runs/latest [--scans 200] [--threads 2]

Each model embeds the same ``--scans`` prepared inputs one at a time (batch 1, what a robot
asks), after ``--warmup`` calls; the pre-step (seeded decimation to the model's point count) is
timed apart, since every model needs it. Prints one JSON object and a table: median and p95
milliseconds, and each exported model's speed relative to eager. Timings on a shared machine
are noisy; compare the ratios of one run.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from placecell.console import print_table
from placecell.evaluation.retrieval import EmbedSettings
from placecell.models.trained import load_trained
from placecell.runs import atomic_write_text
from placecell.serve.export import export_model, load_exported
from placecell.serve.localizer import torch_embedder
from placecell.studies import provenance


def timed(fn, inputs, warmup: int) -> list[float]:
    for x in inputs[:warmup]:
        fn(x)
    out = []
    for x in inputs:
        t0 = time.perf_counter()
        fn(x)
        out.append((time.perf_counter() - t0) * 1e3)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", type=Path, required=True)
    ap.add_argument("--scans", type=int, default=200)
    ap.add_argument("--warmup", type=int, default=10)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--markdown", type=Path, help="also write the table here, with the machine")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    trained = load_trained(args.checkpoint)
    model = trained.model.eval()
    rng = np.random.default_rng(0)
    scans = [rng.normal(0, 20, (34_000, 5)).astype(np.float32) for _ in range(args.scans)]
    rows, result = [], {"checkpoint": str(args.checkpoint), "threads": args.threads}
    with tempfile.TemporaryDirectory() as tmp:
        exported = {
            fmt: load_exported(
                export_model(args.checkpoint, Path(tmp) / f"m.{fmt}", fmt), threads=args.threads
            )
            for fmt in ("onnx", "torchscript")
        }
        first = exported["onnx"]
        t0 = time.perf_counter()
        inputs = [first.prepare(s, f"scan{i}")[None] for i, s in enumerate(scans)]
        prep_ms = (time.perf_counter() - t0) * 1e3 / len(scans)

        def eager(x: np.ndarray) -> np.ndarray:
            with torch.inference_mode():
                return model.embed(torch.from_numpy(x)).numpy()

        times = {
            "eager": timed(eager, inputs, args.warmup),
            "eager, FPS in numpy": timed(
                torch_embedder(args.checkpoint).embed, inputs, args.warmup
            ),
        }
        for fmt, m in exported.items():
            times[fmt] = timed(m.embed, inputs, args.warmup)
    base = float(np.median(times["eager"]))
    for name, t in times.items():
        med, p95 = float(np.median(t)), float(np.percentile(t, 95))
        result[name] = {"median_ms": med, "p95_ms": p95, "speed_vs_eager": base / med}
        rows.append([name, f"{med:.2f}", f"{p95:.2f}", f"{base / med:.2f}×"])
    result["prepare_ms"] = prep_ms
    result["embedding_settings"] = vars(EmbedSettings.from_config(trained.config))
    print(json.dumps(result, default=str))
    if args.markdown:
        lines = [
            f"Command: `python bench/bench_export.py --checkpoint C --scans {args.scans} "
            f"--threads {args.threads}` on a lite checkpoint; "
            f"machine: {provenance.describe(provenance.machine())}.",
            "",
            "| model | median ms | p95 ms | speed vs eager |",
            "|---|---|---|---|",
            *[f"| {' | '.join(r)} |" for r in rows],
            "",
            "`eager` is the checkpoint's `embed` (FPS in torch); `eager, FPS in numpy` is what "
            "`placecell serve --checkpoint` runs. The exported models' times include their FPS "
            "pre-step (numpy, outside the graph); "
            f"the view (seeded decimation of a 34k-point scan) takes {prep_ms:.2f} ms more "
            "for every model.",
            "",
        ]
        atomic_write_text(args.markdown, "\n".join(lines))
    print_table(
        f"embedding latency per scan, batch 1 ({args.threads} threads); pre-step {prep_ms:.2f} ms",
        ["model", "median ms", "p95 ms", "speed vs eager"],
        rows,
    )


if __name__ == "__main__":
    main()
