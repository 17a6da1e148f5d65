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

import contextlib
from collections.abc import Iterator
from unittest import mock

import sensitivity
from placecell.sim import drives
from placecell.studies.realism import all_key


def parse_grid(text: str) -> list[tuple[float, float]]:
    points = []
    for item in text.split(","):
        lane, reverse = (float(v) for v in item.split(":"))
        points.append((lane, reverse))
    return points


@contextlib.contextmanager
def revisits(lane: float, reverse: float) -> Iterator[None]:
    """The drives' two revisit constants set while entered."""
    with (
        mock.patch.object(drives, "REVISIT_SAME_LANE", lane),
        mock.patch.object(drives, "REVISIT_REVERSE", reverse),
    ):
        yield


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
    "Scan Context, paper R@1 9 m, all queries",
    "Scan Context, autoplace R@1 9 m, all queries",
]


def row(v: dict) -> list[float | None]:
    sc = v["scan_context"]
    return [
        v["table1"]["val_unmatched_share"],
        share(v["revisits"], "0-1", "same"),
        share(v["revisits"], "3-9", "opposite"),
        sc["paper"]["9"],
        sc["autoplace"]["9"],
        sc["paper"].get(all_key(9.0)),  # worlds scored before the pooled numbers have none
        sc["autoplace"].get(all_key(9.0)),
    ]


def table(done: dict, seeds: list[int], grid: list[tuple[float, float]]) -> list[list[str]]:
    """One row per seed and grid point, then the mean over seeds of each point."""
    rows = []
    for lane, reverse in grid:
        values = [row(done[f"{s}:{lane:g}:{reverse:g}"]) for s in seeds]
        for s, v in zip(seeds, values):
            rows.append([str(s), f"{lane:g}", f"{reverse:g}", *fmt(v)])
        if len(seeds) > 1:
            rows.append(["mean", f"{lane:g}", f"{reverse:g}", *fmt(sensitivity.mean(values))])
    return rows


def fmt(v: list[float | None]) -> list[str]:
    return sensitivity.fmt(v, [2, 2, 2, 3, 3, 3, 3])


def main() -> None:
    args = sensitivity.arguments(
        __doc__, "0.6:0.5,0.3:0.5,0.0:0.5,0.0:1.0,0.0:2.0", "runs/revisits"
    )
    seeds, grid = args.seeds, parse_grid(args.grid)
    jobs = [
        (
            f"{seed}:{lane:g}:{reverse:g}",
            f"{args.profile}-seed{seed}-lane{lane:g}-reverse{reverse:g}",
            lambda lane=lane, reverse=reverse: revisits(lane, reverse),
            {"seed": seed, "same_lane": lane, "reverse": reverse},
        )
        for seed in seeds
        for lane, reverse in grid
    ]
    done = sensitivity.sweep(args.out, "revisits", args.profile, jobs)
    title = f"revisit geometry against Scan Context ({args.profile})"
    sensitivity.publish(title, COLUMNS, table(done, seeds, grid), args)


if __name__ == "__main__":
    main()
