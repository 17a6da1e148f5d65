"""How far revisit geometry alone moves Scan Context: a sensitivity sweep of the drives' two
revisit parameters, outside their calibrated values on purpose.

    .venv/bin/python bench/bench_revisits.py [--profile small] [--seeds 0,1] \\
        [--grid 0.6:0.5,0.3:0.5,0.0:0.5,0.0:1.0,0.0:2.0] [--out runs/revisits] \\
        [--markdown docs/results/realism-small/revisits.md]

Each grid point ``same_lane:reverse`` sets the chance that a later pass keeps the lane driven
most before, and how much the other direction of a familiar street draws the route (the street
world's calibrated values are 0.6 and 0.5). For each seed and point the world is simulated
(one worker: the parameters are set in this process, and spawned workers would plan the drives
without them), scored with Scan Context under the paper and the autoplace protocol, and
deleted. The table puts each Recall@1 at 9 m beside the paper protocol's Table 1 ratio that
the calibration holds, the share of validation queries with no training scan in their 1 m cell
(0.35 of the validation and 0.60 of the test queries on nuScenes, the paper's Table 1), with
the mean over seeds of each point. Resumable: a seed and point whose scores are in
``--out/revisits.json`` are not redone.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path
from unittest import mock

from placecell.console import print_table
from placecell.runs import atomic_write_text
from placecell.sim import drives
from placecell.sim.simulate import simulate
from placecell.studies import provenance
from placecell.studies.realism import score_world
from placecell.tables import markdown_table


def parse_grid(text: str) -> list[tuple[float, float]]:
    points = []
    for item in text.split(","):
        lane, reverse = (float(v) for v in item.split(":"))
        points.append((lane, reverse))
    return points


def share(revisits: list[dict], offset: str, direction: str) -> float:
    """The share of the autoplace queries in one revisit bin (offset, direction)."""
    total = sum(r["queries"] for r in revisits) or 1
    mine = [r for r in revisits if r["offset_m"] == offset and r["direction"] == direction]
    return sum(r["queries"] for r in mine) / total


COLUMNS = [
    "seed",
    "same lane",
    "reverse",
    "paper: unmatched val",
    "autoplace: nearest 0-1 m, same way",
    "autoplace: nearest 3-9 m, other way",
    "Scan Context, paper R@1 9 m",
    "Scan Context, autoplace R@1 9 m",
]


def row(v: dict) -> list[float]:
    sc = v["scan_context"]
    return [
        v["table1"]["val_unmatched_share"],
        share(v["revisits"], "0-1", "same"),
        share(v["revisits"], "3-9", "opposite"),
        sc["paper"]["9"],
        sc["autoplace"]["9"],
    ]


def table(done: dict, seeds: list[int], grid: list[tuple[float, float]]) -> list[list[str]]:
    """One row per seed and grid point, then the mean over seeds of each point."""
    rows = []
    for lane, reverse in grid:
        values = [row(done[f"{s}:{lane:g}:{reverse:g}"]) for s in seeds]
        for s, v in zip(seeds, values):
            rows.append([str(s), f"{lane:g}", f"{reverse:g}", *fmt(v)])
        if len(seeds) > 1:
            mean = [sum(col) / len(col) for col in zip(*values)]
            rows.append(["mean", f"{lane:g}", f"{reverse:g}", *fmt(mean)])
    return rows


def fmt(v: list[float]) -> list[str]:
    return [*(f"{x:.2f}" for x in v[:3]), *(f"{x:.3f}" for x in v[3:])]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="small")
    ap.add_argument("--seeds", default="0")
    ap.add_argument("--grid", default="0.6:0.5,0.3:0.5,0.0:0.5,0.0:1.0,0.0:2.0")
    ap.add_argument("--out", type=Path, default=Path("runs/revisits"))
    ap.add_argument("--markdown", type=Path)
    args = ap.parse_args()
    seeds, grid = [int(s) for s in args.seeds.split(",")], parse_grid(args.grid)
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "revisits.json"
    done = json.loads(path.read_text()) if path.is_file() else {}
    for seed in seeds:
        for lane, reverse in grid:
            key = f"{seed}:{lane:g}:{reverse:g}"
            if key in done:
                continue
            name = f"{args.profile}-seed{seed}-lane{lane:g}-reverse{reverse:g}"
            root = args.out / "worlds" / name
            with (
                mock.patch.object(drives, "REVISIT_SAME_LANE", lane),
                mock.patch.object(drives, "REVISIT_REVERSE", reverse),
            ):
                simulate(args.profile, seed, root, workers=1)
            scores = score_world(root, args.out / name)
            done[key] = {"seed": seed, "same_lane": lane, "reverse": reverse, **scores}
            shutil.rmtree(root)
            atomic_write_text(path, json.dumps(done, indent=2, sort_keys=True) + "\n")

    rows = table(done, seeds, grid)
    print_table(f"revisit geometry against Scan Context ({args.profile})", COLUMNS, rows)
    if args.markdown:
        machine = provenance.describe(provenance.machine())
        lines = [
            f"Command: `python bench/bench_revisits.py --profile {args.profile} --seeds "
            f"{args.seeds} --grid {args.grid}`; machine: {machine}.",
            "",
            *markdown_table(COLUMNS, rows),
            "",
        ]
        atomic_write_text(args.markdown, "\n".join(lines))


if __name__ == "__main__":
    main()
