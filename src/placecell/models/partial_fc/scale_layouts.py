"""Synthetic class spaces of 10⁵–10⁸ cells, without ray casting, for scaling the class head.

Driving data covers a thin line of cells; a densely mapped city covers its streets wall to wall,
and satellite or survey data whole areas (the paper's §5.3). These layouts give a
:class:`~placecell.places.labels.ClassSpace` of exactly ``num_classes`` cells with such a shape, so
the neighbour table is realistic (most cells have all 8 neighbours):

* ``"roads"`` — a street grid per map: avenues and cross streets 8–24 cells wide, blocks
  60–140 cells apart, plus two diagonal boulevards; about 80 % of the cells have 8 neighbours;
* ``"area"`` — one filled blob per map with a wavy border; almost every cell has 8 neighbours.

Each map's cells are produced column by column (vectorised over a chunk of columns) until the
map holds its share, so the cost is linear in ``num_classes`` (10⁷ cells: a few seconds).

Example::

    >>> space = grid_layout(10_000, maps=2, seed=0)
    >>> space.num_classes, space.map_names
    (10000, ['map-0', 'map-1'])
    >>> nb = space.neighbour_table(1)
    >>> float(((nb >= 0).sum(1) == 8).mean()) > 0.6
    True
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

from placecell.places.labels import ClassSpace

Layout = Literal["roads", "area"]
_CHUNK_CELLS = 1 << 22  # cells tested per chunk of columns (bounds the temporary memory)


def grid_layout(
    num_classes: int, maps: int = 4, seed: int = 0, kind: Layout = "roads", cell_size: float = 1.0
) -> ClassSpace:
    """A class space of exactly ``num_classes`` cells spread evenly over ``maps`` maps."""
    if num_classes < maps or maps < 1:
        raise ValueError(f"need num_classes >= maps >= 1, got {num_classes} classes on {maps} maps")
    if kind not in ("roads", "area"):
        raise ValueError(f"layout kind must be 'roads' or 'area', got {kind!r}")
    rng = np.random.default_rng(seed)
    base, extra = divmod(num_classes, maps)
    parts = []
    for m in range(maps):
        want = base + (m < extra)
        origin = rng.integers(-5000, 5000, size=2)
        xy = _roads(want, rng) if kind == "roads" else _area(want, rng)
        cells = np.empty((want, 3), dtype=np.int64)
        cells[:, :2] = xy + origin
        cells[:, 2] = m
        parts.append(cells)
    cells = np.concatenate(parts)
    cells = cells[np.lexsort((cells[:, 2], cells[:, 1], cells[:, 0]))]  # φ's order: (kx, ky, m)
    return ClassSpace(cell_size, [f"map-{m}" for m in range(maps)], cells)


def _bands(length: int, rng: np.random.Generator) -> np.ndarray:
    """A 1-D street mask of ``length`` cells: widths 8–24, starts 60–140 cells apart."""
    count = length // 60 + 2
    starts = np.cumsum(rng.integers(60, 141, size=count)) - rng.integers(0, 60)
    widths = rng.integers(8, 25, size=count)
    delta = np.zeros(length + 1, dtype=np.int64)
    lo, hi = np.clip(starts, 0, length), np.clip(starts + widths, 0, length)
    np.add.at(delta, lo, 1)
    np.add.at(delta, hi, -1)
    return np.cumsum(delta[:-1]) > 0


def _take_columns(want: int, height: int, inside) -> np.ndarray:
    """The first ``want`` cells, in (x, y) order, of the columns x = 0, 1, … where ``inside``."""
    ys = np.arange(height)
    step = max(1, min(_CHUNK_CELLS, 2 * want) // height)
    out, have, x0 = [], 0, 0
    while have < want:
        xs = np.arange(x0, x0 + step)
        i, j = np.nonzero(inside(xs[:, None], ys[None, :]))
        out.append(np.stack([xs[i], ys[j]], axis=1))
        have += len(i)
        x0 += step
        if x0 > 1000 * height + want:  # a shape that never fills up would loop forever
            raise RuntimeError("layout generator found too few cells; this is a bug")
    return np.concatenate(out)[:want]


def _roads(want: int, rng: np.random.Generator) -> np.ndarray:
    height = max(int(math.sqrt(want / 0.3)), 32)  # ~30 % of a street grid's area is street
    cross = _bands(height, rng)
    x_len = 40 * (want // height + 200)  # every column holds >= 1/18 of cross streets
    avenues = _bands(x_len, rng)
    c1, c2 = rng.integers(0, height), rng.integers(height // 2, 2 * height)
    w1, w2 = rng.integers(10, 25, size=2) * math.sqrt(0.5)

    def inside(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        xx = np.minimum(x, x_len - 1)
        return avenues[xx] | cross[y] | (np.abs(x - y - c1) <= w1) | (np.abs(x + y - c2) <= w2)

    return _take_columns(want, height, inside)


def _area(want: int, rng: np.random.Generator) -> np.ndarray:
    radius = math.sqrt(want / math.pi) * 1.1
    lobes, phase = rng.integers(3, 8), rng.uniform(0, 2 * math.pi)
    size = int(2.4 * radius) + 8
    cx = cy = size / 2

    def inside(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        dx, dy = x - cx, y - cy
        border = radius * (1.0 + 0.08 * np.sin(lobes * np.arctan2(dy, dx) + phase))
        return dx * dx + dy * dy <= border * border

    return _take_columns(want, size, inside)
