"""Load on the localization service over loopback: latency percentiles, throughput, errors and
memory, at several concurrencies, against a real ``placecell serve`` process.

    .venv/bin/python bench/bench_serve.py --index I (--checkpoint C | --model M) \\
        --scans worlds/small/samples/LIDAR_TOP [--concurrency 1,8,32] [--requests 500] \\
        [--soak 10000] [--markdown docs/results/serve-small/serve.md]

The server listens on a free 127.0.0.1 port; requests are the ``.pcd.bin`` files of ``--scans``
in turn, over as many keep-alive connections as the concurrency (an ``http.client`` thread
each), bounded by ``--requests`` per level and ``--max-seconds`` overall. ``--soak`` more
requests (concurrency 8) measure the server's RSS growth. Prints one JSON object and a table.
"""

from __future__ import annotations

import argparse
import http.client
import json
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import torch

from placecell.console import print_table
from placecell.data.points import MIN_POINTS, decode_points
from placecell.runs import atomic_write_text
from placecell.serve.localizer import Localizer, answers, exported_embedder, torch_embedder
from placecell.studies import provenance
from placecell.tables import markdown_table


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def load(host: str, port: int, bodies: list[bytes], n: int, concurrency: int, deadline: float):
    """``n`` requests over ``concurrency`` keep-alive connections, one client thread each
    (``http.client``: an httpx async client cost about 3 ms a request on the same 2 cores)."""
    latencies: list[float] = []
    errors, sent = 0, 0
    lock = threading.Lock()

    def worker() -> None:
        nonlocal errors, sent
        conn = http.client.HTTPConnection(host, port, timeout=60)
        try:
            while time.monotonic() < deadline:
                with lock:
                    if sent >= n:
                        return
                    i, sent = sent, sent + 1
                t0 = time.perf_counter()
                conn.request("POST", "/localize?k=5", body=bodies[i % len(bodies)])
                res = conn.getresponse()
                res.read()
                with lock:
                    latencies.append((time.perf_counter() - t0) * 1e3)
                    errors += res.status != 200
        finally:
            conn.close()

    threads = [threading.Thread(target=worker) for _ in range(concurrency)]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    wall = time.perf_counter() - t0
    lat = np.array(latencies)
    return {
        "concurrency": concurrency,
        "requests": len(lat),
        "errors": errors,
        "p50_ms": float(np.percentile(lat, 50)),
        "p95_ms": float(np.percentile(lat, 95)),
        "p99_ms": float(np.percentile(lat, 99)),
        "requests_per_s": len(lat) / wall,
    }


def in_process(args: argparse.Namespace, bodies: list[bytes]) -> float:
    """p50 ms of the same work without HTTP (decode, prepare, embed, search), in this process
    while the server idles: the machine's speed in the same run, since the VM's varies."""
    if args.model:
        embedder = exported_embedder(args.model, args.threads)
    else:
        torch.set_num_threads(args.threads)
        embedder = torch_embedder(args.checkpoint)
    localizer = Localizer(embedder, args.index)
    times = []
    for i, body in enumerate(bodies * 2):
        t0 = time.perf_counter()
        answers(localizer, [(decode_points(body, "nuscenes", "scan", MIN_POINTS), "scan")], 5)
        if i >= 20:
            times.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(times))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--index", type=Path, required=True)
    ap.add_argument("--checkpoint", type=Path)
    ap.add_argument("--model", type=Path)
    ap.add_argument("--scans", type=Path, required=True, help="a folder of .pcd.bin scans")
    ap.add_argument("--concurrency", default="1,8,32")
    ap.add_argument("--requests", type=int, default=500)
    ap.add_argument("--soak", type=int, default=0)
    ap.add_argument("--max-seconds", type=float, default=600)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--markdown", type=Path)
    args = ap.parse_args()
    bodies = [p.read_bytes() for p in sorted(args.scans.glob("*.pcd.bin"))[:200]]
    if not bodies:
        sys.exit(f"{args.scans}: no .pcd.bin scans")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    source = (
        ["--checkpoint", str(args.checkpoint)] if args.checkpoint else ["--model", str(args.model)]
    )
    cmd = [
        sys.executable,
        "-m",
        "placecell.cli",
        "serve",
        "--index",
        str(args.index),
        *source,
        "--port",
        str(port),
        "--threads",
        str(args.threads),
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    host = "127.0.0.1"
    url = f"http://{host}:{port}"
    deadline = time.monotonic() + args.max_seconds
    try:
        while True:
            try:
                if httpx.get(f"{url}/health", timeout=1).status_code == 200:
                    break
            except httpx.TransportError:
                if proc.poll() is not None or time.monotonic() > deadline:
                    sys.exit("the server did not start")
                time.sleep(0.2)
        load(host, port, bodies, 20, 1, deadline)  # warm-up
        levels = [int(c) for c in args.concurrency.split(",")]
        rows = [load(host, port, bodies, args.requests, c, deadline) for c in levels]
        alone = in_process(args, bodies)
        soak = None
        if args.soak:
            before = rss_mb(proc.pid)
            run = load(host, port, bodies, args.soak, 8, deadline)
            after = rss_mb(proc.pid)
            soak = {
                **run,
                "rss_before_mb": before,
                "rss_after_mb": after,
                "rss_growth": after / before - 1,
            }
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    result = {
        "source": source,
        "threads": args.threads,
        "levels": rows,
        "soak": soak,
        "in_process_p50_ms": alone,
        "machine": provenance.machine(),
    }
    print(json.dumps(result))
    cols = ["concurrency", "requests", "errors", "p50 ms", "p95 ms", "p99 ms", "requests/s"]
    table = [
        [
            r["concurrency"],
            r["requests"],
            r["errors"],
            f"{r['p50_ms']:.1f}",
            f"{r['p95_ms']:.1f}",
            f"{r['p99_ms']:.1f}",
            f"{r['requests_per_s']:.1f}",
        ]
        for r in rows
    ]
    print_table(f"placecell serve over loopback (in process: p50 {alone:.1f} ms)", cols, table)
    if args.markdown:
        lines = [
            f"Command: `python bench/bench_serve.py --index I {source[0]} M --scans S "
            f"--concurrency {args.concurrency} --requests {args.requests} --soak {args.soak} "
            f"--threads {args.threads}`; machine: {provenance.describe(result['machine'])}.",
            "",
            *markdown_table(cols, table),
            "",
            f"The same work without HTTP (decode, prepare, embed, search), in one process right "
            f"after the levels: p50 {alone:.1f} ms a scan.",
            "",
        ]
        if soak:
            lines += [
                f"Soak: {soak['requests']:,} requests at concurrency 8, {soak['errors']} errors; "
                f"server RSS {soak['rss_before_mb']:.0f} MB → {soak['rss_after_mb']:.0f} MB "
                f"({100 * soak['rss_growth']:+.1f} %).",
                "",
            ]
        atomic_write_text(args.markdown, "\n".join(lines))


if __name__ == "__main__":
    main()
