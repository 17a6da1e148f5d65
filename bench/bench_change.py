"""How far more change between dates moves Scan Context: a sensitivity sweep of the street
world's change parameters, beyond their sourced values on purpose.

    .venv/bin/python bench/bench_change.py [--profile small] [--seeds 0,1] \\
        [--grid street,traffic=2,traffic=4,parked=0.95,works=4,escort=1,traffic=2+parked=0.95] \\
        [--out runs/change] [--markdown docs/results/realism-small/change.md]

A grid point is ``street`` (the calibrated world) or knobs joined by ``+``, each ``name=value``:

- ``traffic=S`` scales the moving cars, pedestrians and cyclists per scene by ``S``
  (1 is nuScenes' density of road users within 50 m);
- ``parked=P`` fixes the kerb occupancy of every date at ``P`` (sourced range 0.60-0.90);
- ``works=Z`` opens ``Z`` works zones per km of road (1 in the street world);
- ``escort=E`` is the chance that a bus or truck paces the ego for seconds in the adjacent lane,
  per scene (0.6 in the street world).

Under the paper protocol every query has a training scan in its own 1 m cell, so what can lower
Scan Context there is change at the same pose; this sweep asks how much more of it the world
would need. Each world is simulated with one worker (the knobs patch this process's module
constants; spawned workers would not see them), scored with Scan Context under the paper and
the autoplace protocol, and deleted. Resumable: a seed and point whose scores are in
``--out/change.json`` are not redone.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from typing import Any
from unittest import mock

import sensitivity
from placecell.sim import street, traffic, works
from placecell.studies.realism import all_key


def _scaled(scale: float) -> dict[str, tuple[int, ...]]:
    return {k: tuple(round(n * scale) for n in v) for k, v in traffic.STREET_DENSITY.items()}


# knob -> (module, constant, value -> the constant's patched value)
KNOBS: dict[str, tuple[Any, str, Callable[[float], Any]]] = {
    "traffic": (traffic, "STREET_DENSITY", _scaled),
    "parked": (street, "OCCUPANCY", lambda p: (p, p)),
    "works": (works, "ZONES_PER_KM", float),
    "escort": (traffic, "ESCORT_PROB", float),
}


def parse_point(text: str) -> dict[str, float]:
    """``street`` -> {}; ``traffic=2+parked=0.95`` -> {"traffic": 2.0, "parked": 0.95}."""
    if text == "street":
        return {}
    knobs = {}
    for part in text.split("+"):
        name, sep, value = part.partition("=")
        if not sep or name not in KNOBS:
            raise SystemExit(
                f"grid point {text!r}: {part!r} is not NAME=VALUE with NAME one of "
                f"{', '.join(KNOBS)}"
            )
        knobs[name] = float(value)
    return knobs


@contextlib.contextmanager
def patched(knobs: dict[str, float]) -> Iterator[None]:
    """The module constants of ``knobs`` set for the duration, restored afterwards."""
    with contextlib.ExitStack() as stack:
        for name, value in knobs.items():
            module, constant, convert = KNOBS[name]
            stack.enter_context(mock.patch.object(module, constant, convert(value)))
        yield


COLUMNS = [
    "seed",
    "setting",
    "boxes per keyframe",
    "paper: unmatched val",
    "Scan Context, paper R@1 2 m",
    "Scan Context, paper R@1 9 m",
    "Scan Context, autoplace R@1 9 m",
    "Scan Context, paper R@1 9 m, all queries",
    "Scan Context, autoplace R@1 9 m, all queries",
]


def row(v: dict) -> list[float | None]:
    sc = v["scan_context"]
    return [
        v["world"]["boxes_per_keyframe"],
        v["table1"]["val_unmatched_share"],
        sc["paper"]["2"],
        sc["paper"]["9"],
        sc["autoplace"]["9"],
        sc["paper"].get(all_key(9.0)),  # worlds scored before the pooled numbers have none
        sc["autoplace"].get(all_key(9.0)),
    ]


def fmt(v: list[float | None]) -> list[str]:
    return sensitivity.fmt(v, [1, 2, 3, 3, 3, 3, 3])


def table(done: dict, seeds: list[int], grid: list[str]) -> list[list[str]]:
    """One row per seed and grid point, then the mean over seeds of each point."""
    rows = []
    for point in grid:
        values = [row(done[f"{s}:{point}"]) for s in seeds]
        rows += [[str(s), point, *fmt(v)] for s, v in zip(seeds, values)]
        if len(seeds) > 1:
            rows.append(["mean", point, *fmt(sensitivity.mean(values))])
    return rows


def main() -> None:
    args = sensitivity.arguments(
        __doc__,
        "street,traffic=2,traffic=4,parked=0.95,works=4,escort=1,traffic=2+parked=0.95",
        "runs/change",
    )
    seeds, grid = args.seeds, args.grid.split(",")
    points = {p: parse_point(p) for p in grid}  # every point checked before the first world
    jobs = [
        (
            f"{seed}:{point}",
            f"{args.profile}-seed{seed}-{point.replace('+', '-').replace('=', '')}",
            lambda knobs=knobs: patched(knobs),
            {"seed": seed, "knobs": knobs},
        )
        for seed in seeds
        for point, knobs in points.items()
    ]
    done = sensitivity.sweep(args.out, "change", args.profile, jobs)
    title = f"change between dates against Scan Context ({args.profile})"
    sensitivity.publish(title, COLUMNS, table(done, seeds, grid), args)


if __name__ == "__main__":
    main()
