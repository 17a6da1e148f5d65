"""Building designs: a handful of styles as recipes of boxes with façade relief.

A style is a recipe of boxes in the building's own frame (x along the street, y away from it,
the façade at y = 0): towers with cornices, podiums with set-back towers, offices with floor
slabs, warehouses with loading docks, brick rows with bay windows, L-shaped blocks with
balconies, glass blocks, labs with canopies, housing slabs with balconies and void decks,
shophouses with arcades, bungalows with porches. :mod:`placecell.sim.buildings` draws and places
them.

>>> d = STYLES["slab"](__import__("numpy").random.default_rng(0), 1.0)
>>> d.width > 0 and d.mesh().n_faces > 0
True
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from placecell.sim.meshes import BRICK, CONCRETE, GLASS, METAL, PLASTER, WOOD, Mesh
from placecell.sim.props import boxes

__all__ = ["Design", "Part", "STYLES"]

Part = tuple[float, float, float, float, float, float, int]  # x0, x1, y0, y1, z0, z1, material


@dataclass
class Design:
    """A building recipe: boxes in the local frame, its frontage ``width`` and ``depth``."""

    parts: list[Part]
    width: float
    depth: float

    def mesh(self) -> Mesh:
        return boxes(np.array(self.parts, dtype=np.float64))


def _cornice(p: list[Part], x0: float, x1: float, y0: float, y1: float, top: float, m: int) -> None:
    p.append((x0 - 0.4, x1 + 0.4, y0 - 0.4, y1 + 0.4, top - 0.6, top, m))


def _balconies(
    p: list[Part],
    x0: float,
    x1: float,
    floors: np.ndarray,
    depth: float,
    rng: np.random.Generator,
    rail: int = GLASS,
    slab: int = CONCRETE,
) -> None:
    """Balcony slabs with railings on the façade, in 1-3 runs per floor."""
    runs = int(rng.integers(1, 4))
    edges = np.linspace(x0 + 1.0, x1 - 1.0, 2 * runs + 1)
    for z in floors:
        for k in range(runs):
            a, b = edges[2 * k], edges[2 * k + 1]
            p.append((a, b, -depth, 0.0, z, z + 0.2, slab))
            p.append((a, b, -depth, -depth + 0.06, z + 0.2, z + 1.1, rail))


def _arcade(p: list[Part], x0: float, x1: float, height: float, spacing: float, m: int) -> None:
    """Pillars along a recessed ground floor (the upper floors overhang it)."""
    n = max(int(round((x1 - x0) / spacing)), 1)
    for x in np.linspace(x0 + 0.25, x1 - 0.25, n + 1):
        p.append((x - 0.25, x + 0.25, 0.0, 0.5, 0.0, height, m))


def _bays(
    p: list[Part], x0: float, x1: float, z0: float, z1: float, spacing: float, m: int
) -> None:
    """Protruding bay windows / pilasters on the façade."""
    for x in np.arange(x0 + spacing / 2, x1 - 1.0, spacing):
        p.append((x - 1.4, x + 1.4, -0.8, 0.0, z0, z1, m))


def _block(
    p: list[Part],
    w: float,
    d: float,
    storeys: int,
    hs: float,
    m: int,
    rng: np.random.Generator,
    recess: float = 0.0,
    roof: int = CONCRETE,
) -> float:
    """A main volume with an optional recessed ground floor; returns the roof height."""
    top = storeys * hs
    if recess > 0:
        p.append((-w / 2, w / 2, recess, d, 0.0, hs, GLASS))
        p.append((-w / 2, w / 2, 0.0, d, hs, top, m))
        _arcade(p, -w / 2, w / 2, hs, float(rng.uniform(4.0, 7.0)), m)
    else:
        p.append((-w / 2, w / 2, 0.0, d, 0.0, top, m))
    if rng.random() < 0.6:  # rooftop plant room
        cx, cy = rng.uniform(-w / 4, w / 4), rng.uniform(d / 4, 3 * d / 4)
        p.append((cx - w / 8, cx + w / 8, cy - d / 8, cy + d / 8, top, top + 3.0, roof))
    return top


def _facade(rng: np.random.Generator) -> int:
    """Wall material of a main volume: mostly opaque (a LiDAR sees little of a glass wall)."""
    return int(rng.choice([CONCRETE, PLASTER, BRICK, GLASS], p=[0.4, 0.25, 0.2, 0.15]))


def _tower(rng, s):
    w, d, n = rng.uniform(20, 30), rng.uniform(20, 30), int(rng.integers(10, 22) * s)
    p: list[Part] = []
    top = _block(p, w, d, n, 3.6, _facade(rng), rng, recess=2.0)
    for z in np.arange(5, n, 5) * 3.6:
        p.append((-w / 2 - 0.3, w / 2 + 0.3, -0.3, d + 0.3, z, z + 0.5, CONCRETE))
    _cornice(p, -w / 2, w / 2, 0.0, d, top, CONCRETE)
    return Design(p, w, d)


def _podium(rng, s):
    w, d = rng.uniform(35, 50), rng.uniform(28, 40)
    p: list[Part] = []
    base = _block(p, w, d, 3, 4.0, rng.choice([CONCRETE, BRICK]), rng, recess=2.5)
    tw, td, n = w * rng.uniform(0.4, 0.6), d * rng.uniform(0.4, 0.6), int(rng.integers(6, 14) * s)
    cx = rng.uniform(-(w - tw) / 2, (w - tw) / 2)
    p.append(
        (
            cx - tw / 2,
            cx + tw / 2,
            d - td - 2.0,
            d - 2.0,
            base,
            base + n * 3.5,
            rng.choice([GLASS, CONCRETE, PLASTER]),
        )
    )
    _cornice(p, -w / 2, w / 2, 0.0, d, base, CONCRETE)
    return Design(p, w, d)


def _office(rng, s):
    w, d, n = rng.uniform(28, 45), rng.uniform(18, 30), int(rng.integers(4, 9) * s)
    p: list[Part] = [(-w / 2 + 0.5, w / 2 - 0.5, 0.5, d - 0.5, 0.0, n * 3.8, _facade(rng))]
    for z in np.arange(1, n + 1) * 3.8:
        p.append((-w / 2, w / 2, 0.0, d, z - 0.45, z, CONCRETE))
    for x in np.linspace(-w / 2 + 0.3, w / 2 - 0.3, int(w // 8) + 1):
        p.append((x - 0.3, x + 0.3, 0.0, 0.6, 0.0, n * 3.8, CONCRETE))
    return Design(p, w, d)


def _warehouse(rng, s):
    w, d, h = rng.uniform(40, 60), rng.uniform(28, 40), rng.uniform(7, 10)
    p: list[Part] = [(-w / 2, w / 2, 0.0, d, 0.0, h, rng.choice([METAL, BRICK]))]
    for x in np.arange(-w / 2 + 5, w / 2 - 4, 8.0):
        p.append((x - 1.6, x + 1.6, -1.8, 0.0, 0.0, 1.2, CONCRETE))
    p.append((-w / 2, w / 2, -0.6, 0.0, h - 0.8, h, METAL))
    return Design(p, w, d)


def _brick_row(rng, s):
    units, uw, d = int(rng.integers(3, 6)), rng.uniform(6.0, 7.5), rng.uniform(11, 14)
    w = units * uw
    p: list[Part] = []
    for k in range(units):
        x0 = -w / 2 + k * uw
        n = int(rng.integers(3, 5))
        p.append((x0, x0 + uw, 0.0, d, 0.0, n * 3.2, BRICK))
        p.append((x0 + 1.0, x0 + 2.6, -1.6, 0.0, 0.0, 0.9, CONCRETE))  # stoop
        if rng.random() < 0.6:
            p.append((x0 + uw / 2 - 1.3, x0 + uw / 2 + 1.3, -0.8, 0.0, 3.2, n * 3.2 - 0.5, BRICK))
        _cornice(p, x0, x0 + uw, 0.0, d, n * 3.2, CONCRETE)
    return Design(p, w, d)


def _lshape(rng, s):
    w, d1 = rng.uniform(24, 36), rng.uniform(10, 14)
    ww, d = rng.uniform(10, 14), rng.uniform(22, 32)
    n = int(rng.integers(4, 8) * s)
    m = rng.choice([PLASTER, BRICK, CONCRETE])
    side = rng.choice([-1.0, 1.0])
    p: list[Part] = [(-w / 2, w / 2, 0.0, d1, 0.0, n * 3.2, m)]
    x0 = w / 2 - ww if side > 0 else -w / 2
    p.append((x0, x0 + ww, d1, d, 0.0, (n - int(rng.integers(0, 2))) * 3.2, m))
    _balconies(p, -w / 2, w / 2, np.arange(1, n) * 3.2, 1.2, rng, METAL)
    _cornice(p, -w / 2, w / 2, 0.0, d1, n * 3.2, CONCRETE)
    return Design(p, w, d)


def _glass_block(rng, s):
    w, d, n = rng.uniform(25, 40), rng.uniform(22, 36), int(rng.integers(6, 12) * s)
    top = n * 3.8
    p: list[Part] = [(-w / 2, w / 2, 0.0, d, 0.0, top, GLASS)]
    for x in (-w / 2, w / 2):
        for y in (0.0, d):
            p.append((x - 0.6, x + 0.6, y - 0.6, y + 0.6, 0.0, top + 1.0, CONCRETE))
    p.append((-w / 2, w / 2, -1.0, 0.0, 3.8, 4.3, CONCRETE))  # canopy over the entrance
    return Design(p, w, d)


def _lab(rng, s):
    w, d, n = rng.uniform(50, 70), rng.uniform(24, 34), int(rng.integers(2, 5))
    p: list[Part] = []
    top = _block(p, w, d, n, 4.2, CONCRETE, rng, recess=3.0)
    p.append((-8.0, 8.0, -4.0, 0.0, 4.0, 4.4, METAL))
    _bays(p, -w / 2, w / 2, 4.2, top, 9.0, GLASS)
    return Design(p, w, d)


def _slab(rng, s):
    w, d, n = rng.uniform(50, 80), rng.uniform(12, 15), int(rng.integers(10, 17) * s)
    p: list[Part] = []
    top = _block(p, w, d, n, 2.9, PLASTER, rng, recess=3.0)
    _balconies(p, -w / 2, w / 2, np.arange(1, n) * 2.9, 1.4, rng, PLASTER, PLASTER)
    _cornice(p, -w / 2, w / 2, 0.0, d, top, PLASTER)
    return Design(p, w, d)


def _shophouse(rng, s):
    units, uw, d = int(rng.integers(4, 9)), rng.uniform(4.8, 6.0), rng.uniform(14, 20)
    w = units * uw
    p: list[Part] = []
    for k in range(units):
        x0 = -w / 2 + k * uw
        n = int(rng.integers(2, 4))
        p.append((x0, x0 + uw, 2.0, d, 0.0, 3.6, GLASS))
        p.append((x0, x0 + uw, 0.0, d, 3.6, 3.6 + (n - 1) * 3.3, PLASTER))
        p.append((x0, x0 + 0.4, 0.0, 0.4, 0.0, 3.6, PLASTER))
        p.append((x0 + 0.3, x0 + uw - 0.3, -0.3, 0.0, 3.6 + 0.9, 3.6 + 2.3, WOOD))  # shutters
        top = 3.6 + (n - 1) * 3.3
        p.append((x0, x0 + uw, 0.0, 0.3, top, top + 1.0, PLASTER))  # parapet
    return Design(p, w, d)


def _bungalow(rng, s):
    w, d = rng.uniform(11, 16), rng.uniform(11, 16)
    m = rng.choice([PLASTER, WOOD, BRICK])
    p: list[Part] = [
        (-w / 2, w / 2, 2.5, d, 0.0, 6.4, m),
        (-w / 2 + 1, w / 2 - 1, 2.5 + 1, d - 1, 6.4, 7.6, CONCRETE),
        (-w / 3, w / 3, 0.0, 2.5, 2.9, 3.2, WOOD),
    ]
    for x in (-w / 3, w / 3):
        p.append((x - 0.15, x + 0.15, 0.0, 0.3, 0.0, 2.9, WOOD))
    return Design(p, w, d)


STYLES: dict[str, Callable[[np.random.Generator, float], Design]] = {
    "tower": _tower,
    "podium": _podium,
    "office": _office,
    "warehouse": _warehouse,
    "brick_row": _brick_row,
    "lshape": _lshape,
    "glass_block": _glass_block,
    "lab": _lab,
    "slab": _slab,
    "shophouse": _shophouse,
    "bungalow": _bungalow,
}
