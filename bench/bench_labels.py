"""Speed of φ lookups, neighbour tables and protocol splits at scale;
prints one JSON object and a table.

    .venv/bin/python bench/bench_labels.py [--classes 1000000] [--records 200000]

Classes are random distinct cells of a 4-map world dense enough to have neighbours; records are
random drives (timestamps, scenes, a 10 % test split).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from placecell.console import print_table
from placecell.data.base import ScanRecord
from placecell.places.labels import ClassSpace
from placecell.places.protocols import make_split


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def random_space(n_classes: int, seed: int) -> ClassSpace:
    rng = np.random.default_rng(seed)
    side = int(np.sqrt(n_classes / 4 / 0.5)) + 1  # ~50 % of each map's square is occupied
    cells = np.stack(
        [
            rng.integers(-side // 2, side // 2, 2 * n_classes),
            rng.integers(-side // 2, side // 2, 2 * n_classes),
            rng.integers(0, 4, 2 * n_classes),
        ],
        axis=1,
    )
    cells = np.unique(cells, axis=0)
    cells = cells[np.sort(rng.choice(len(cells), size=min(n_classes, len(cells)), replace=False))]
    return ClassSpace(1.0, ["m0", "m1", "m2", "m3"], cells)


def random_records(n: int, seed: int) -> list[ScanRecord]:
    rng = np.random.default_rng(seed)
    xy = np.cumsum(rng.normal(0, 1.0, size=(n, 2)), axis=0) % 2000.0
    maps = rng.integers(0, 4, n)
    ts = rng.permutation(n) * 500_000
    test = rng.random(n) < 0.1
    return [
        ScanRecord(
            f"t{i}",
            f"m{maps[i]}",
            f"scene{ts[i] // 20_000_000}",
            int(ts[i]),
            float(xy[i, 0]),
            float(xy[i, 1]),
            0.0,
            Path(f"{i}.bin"),
            split="test" if test[i] else "trainval",
        )
        for i in range(n)
    ]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--classes", type=int, default=1_000_000)
    ap.add_argument("--records", type=int, default=200_000)
    args = ap.parse_args()
    space = random_space(args.classes, 0)
    rng = np.random.default_rng(1)
    jitter = rng.integers(-1, 2, (1_000_000, 3)) * [1, 1, 0]
    queries = space.cells[rng.integers(0, space.num_classes, 1_000_000)] + jitter
    _, t_lookup = timed(lambda: space.ids_of_cells(queries))
    table, t_nb = timed(lambda: space.neighbour_table(1))
    recs = random_records(args.records, 2)
    sp, t_from = timed(lambda: ClassSpace.from_records(recs))
    _, t_paper = timed(lambda: make_split(recs))
    _, t_scene = timed(lambda: make_split(recs, split_unit="scene"))
    _, t_lcpr = timed(lambda: make_split(recs, protocol="lcpr"))
    result = {
        "classes": space.num_classes,
        "lookup_1e6_cells_s": round(t_lookup, 3),
        "neighbour_table_r1_s": round(t_nb, 3),
        "neighbour_table_mean_neighbours": round(float((table >= 0).sum(1).mean()), 2),
        "records": args.records,
        "from_records_s": round(t_from, 3),
        "split_paper_s": round(t_paper, 3),
        "split_scene_s": round(t_scene, 3),
        "split_lcpr_s": round(t_lcpr, 3),
        "record_classes": sp.num_classes,
    }
    print_table(
        "labels / protocols speed", ["measure", "value"], [[k, v] for k, v in result.items()]
    )
    print(json.dumps(result))


if __name__ == "__main__":
    main()
