"""Time the simulator per profile: wall time, sweeps/s, million rays/s, bytes on disk.

    .venv/bin/python bench/bench_sim.py --profiles tiny,small [--workers 2] [--keep DIR]

Each profile is written into a fresh folder (a temporary one unless ``--keep``), timed end to
end (world building, drive planning, ray casting, tables, map images). Prints a rich table and
then one JSON object on stdout.
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

import typer

from placecell.console import print_table
from placecell.sim.profiles import get_profile
from placecell.sim.simulate import read_marker, simulate


def _disk_bytes(root: Path) -> int:
    return sum(p.stat().st_size for p in root.rglob("*") if p.is_file())


def bench_profile(name: str, seed: int, out: Path, workers: int | None, sweeps: int) -> dict:
    """Write one profile into ``out`` (must not exist) and measure it."""
    start = time.perf_counter()
    root = simulate(name, seed=seed, out=out, sweeps=sweeps, workers=workers)
    seconds = time.perf_counter() - start
    marker = read_marker(root) or {}
    kf = marker.get("keyframes", {})
    return {
        "profile": name,
        "seed": seed,
        "sweeps_per_keyframe": sweeps,
        "workers": workers,
        "seconds": round(seconds, 2),
        "keyframes_trainval": sum(c["trainval"] for c in kf.values()),
        "keyframes_test": sum(c["test"] for c in kf.values()),
        "sweeps": marker.get("sweeps_written", 0),
        "sweeps_per_s": round(marker.get("sweeps_written", 0) / seconds, 2),
        "mrays_per_s": round(marker.get("rays", 0) / seconds / 1e6, 3),
        "points_per_sweep": round(
            marker.get("points", 0) / max(marker.get("sweeps_written", 1), 1)
        ),
        "n_azimuth": get_profile(name).n_azimuth,
        "bytes_on_disk": _disk_bytes(root),
    }


def main(
    profiles: str = typer.Option("tiny,small", help="comma-separated profile names"),
    seed: int = typer.Option(0, help="world seed"),
    workers: int = typer.Option(0, help="rendering processes (0: the simulator's default)"),
    sweeps: int = typer.Option(0, min=0, max=9, help="also write N 20 Hz sweeps per keyframe"),
    keep: Path | None = typer.Option(None, help="write the worlds under this folder and keep them"),
) -> None:
    """Benchmark `placecell simulate` on the named profiles."""
    results = []
    base = Path(tempfile.mkdtemp(prefix="bench_sim_")) if keep is None else keep
    try:
        for name in profiles.split(","):
            out = base / f"{name}-seed{seed}"
            if out.exists() and keep is None:
                shutil.rmtree(out)
            results.append(bench_profile(name.strip(), seed, out, workers or None, sweeps))
            if keep is None:
                shutil.rmtree(out)
    finally:
        if keep is None:
            shutil.rmtree(base, ignore_errors=True)
    cols = ["profile", "seconds", "keyframes", "sweeps/s", "Mrays/s", "points/sweep", "GB on disk"]
    rows = [
        [
            r["profile"],
            r["seconds"],
            r["keyframes_trainval"] + r["keyframes_test"],
            r["sweeps_per_s"],
            r["mrays_per_s"],
            r["points_per_sweep"],
            round(r["bytes_on_disk"] / 1e9, 3),
        ]
        for r in results
    ]
    print_table(
        "placecell simulate",
        cols,
        rows,
        caption=f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs",
    )
    print(json.dumps({"benchmark": "simulate", "cpus": os.cpu_count(), "results": results}))


if __name__ == "__main__":
    typer.run(main)
