"""Buildings: a handful of styles with façade relief, placed along the streets, some of them
built or torn down between log dates.

A style is a recipe of boxes in the building's own frame (x along the street, y away from it,
the façade at y = 0): towers with cornices, podiums with set-back towers, offices with floor
slabs, warehouses with loading docks, brick rows with bay windows, L-shaped blocks with
balconies, glass blocks, labs with canopies, housing slabs with balconies and void decks,
shophouses with arcades, bungalows with porches. On each map a few variants of each style are
drawn once and reused for most buildings, so that different streets look alike (the aliasing
that makes real place recognition hard); the rest are one-offs.

>>> from placecell.sim.profiles import get_profile
>>> from placecell.sim.world import World
>>> w = World("singapore-hollandvillage", get_profile("tiny").maps["singapore-hollandvillage"], 0)
>>> len(w.buildings.placed) > 0
True
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from placecell.sim.meshes import BRICK, CONCRETE, FENCE, GLASS, METAL, PLASTER, WOOD, Mesh, box
from placecell.sim.props import boxes, instances
from placecell.sim.roads import arclength, point_at, tangents

__all__ = ["Design", "STYLES", "Buildings", "PlacedBuilding"]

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
VARIANTS_PER_STYLE = 2
ALIASED_VARIANTS, ALIASED_REPEAT = 1, 0.95
ALIASED_STREETS, ALIASED_FRONTAGES = 0.5, 3  # share of street sides that copy a standard frontage


@dataclass
class PlacedBuilding:
    design: int  # index into Buildings.designs
    xyz: np.ndarray  # (3,) façade centre on the ground (z = lowest ground under it)
    yaw: float  # local x axis direction
    born: float  # fraction of the date span at which it stands (<= 0: always)
    gone: float  # fraction at which it is torn down (> 1: never)


class Buildings:
    """Every building of a map with the dates it stands; meshes per date are cached."""

    def __init__(self, world, rng: np.random.Generator) -> None:
        self.world = world
        lay = world.layout
        self.designs: list[Design] = []
        self.shared: dict[str, list[int]] = {}
        # Aliasing: standard designs, one per style, reused almost everywhere.
        variants, self.repeat = (
            (ALIASED_VARIANTS, ALIASED_REPEAT)
            if world.realism.aliasing
            else (VARIANTS_PER_STYLE, lay.style_repeat)
        )
        for name in lay.styles:
            if name not in self.shared:
                self.shared[name] = [
                    self._add(STYLES[name](rng, lay.storeys_scale)) for _ in range(variants)
                ]
        mask, _ = world.keepout
        self.occupied = np.zeros_like(mask)
        self.placed: list[PlacedBuilding] = []
        self._place(rng)
        self._templates: dict[int, Mesh] = {}
        self._cache: dict[bytes, Mesh] = {}

    def _add(self, design: Design) -> int:
        self.designs.append(design)
        return len(self.designs) - 1

    def _pick(self, rng: np.random.Generator) -> int:
        lay = self.world.layout
        name = str(rng.choice(lay.styles))
        if rng.random() < self.repeat:
            return int(rng.choice(self.shared[name]))
        return self._add(STYLES[name](rng, lay.storeys_scale))

    def _footprint_free(self, d: Design, origin: np.ndarray, yaw: float) -> tuple[bool, np.ndarray]:
        """Is the lot (footprint plus a margin) off the roads and other lots? Corners and edge
        midpoints first (most rejections), then a 0.7 m lattice (the cells it will occupy)."""
        c, s = np.cos(yaw), np.sin(yaw)
        x0, x1, y0, y1 = -d.width / 2 - 1.5, d.width / 2 + 1.5, -0.5, d.depth + 1.5

        def world(gx: np.ndarray, gy: np.ndarray) -> np.ndarray:
            return np.column_stack([c * gx - s * gy, s * gx + c * gy]) + origin

        ring = world(
            np.array([x0, x1, x1, x0, 0.0, 0.0, x0, x1, 0.0]),
            np.array([y0, y0, y1, y1, y0, y1, (y0 + y1) / 2, (y0 + y1) / 2, (y0 + y1) / 2]),
        )
        if not self.world.free(ring, self.occupied).all():
            return False, ring
        gx, gy = np.meshgrid(np.arange(x0, x1 + 0.1, 0.7), np.arange(y0, y1 + 0.1, 0.7))
        xy = world(gx.ravel(), gy.ravel())
        return bool(self.world.free(xy, self.occupied).all()), xy

    def _place(self, rng: np.random.Generator) -> None:
        """Walk both sides of every road, putting lots along the frontage where they fit."""
        w, lay = self.world, self.world.layout
        net = w.network
        for ri, road in enumerate(net.roads):
            for side in (1.0, -1.0):  # left / right of the u->v direction
                look = self._frontage_rng(rng)  # the street's look: fill, designs, setbacks
                line = road.line if side > 0 else road.line[::-1]
                cum = arclength(line)
                tang = tangents(line)
                front = net.half_width(ri) + net.sidewalk + 1.5
                s = float(net.radius[road.u if side > 0 else road.v]) + 2.0
                end = cum[-1] - float(net.radius[road.v if side > 0 else road.u]) - 2.0
                while s < end:
                    if look.random() > lay.frontage_fill:
                        s += float(look.uniform(10.0, 25.0))
                        continue
                    probe = np.minimum(s + np.array([1.0, 4.0]), cum[-1])
                    t = tang[np.minimum(np.searchsorted(cum, probe), len(cum) - 1)]
                    ahead = point_at(line, probe, cum) + np.stack([-t[:, 1], t[:, 0]], 1) * (
                        front + 0.5
                    )
                    if not self.world.free(ahead, self.occupied).all():  # taken: walk on
                        s += 4.0
                        continue
                    for _ in range(3):  # a deep design may not fit the block: try others
                        k = self._pick(look)
                        d = self.designs[k]
                        mid = s + d.width / 2
                        t = tang[min(np.searchsorted(cum, mid), len(cum) - 1)]
                        yaw = float(np.arctan2(t[1], t[0]))
                        normal = np.array([-t[1], t[0]])
                        origin = point_at(line, np.array([mid]), cum)[0] + normal * (
                            front + look.uniform(*lay.setback)
                        )
                        ok, cells = self._footprint_free(d, origin, yaw)
                        if ok and mid + d.width / 2 <= end:
                            break
                    else:
                        s += 4.0
                        continue
                    self._occupy(cells)
                    ground = float(w.terrain.height(cells).min()) - 0.3
                    self.placed.append(
                        PlacedBuilding(k, np.array([*origin, ground]), yaw, *self._lifetime(rng))
                    )
                    s += d.width + float(look.uniform(0.0, 6.0))

    def _frontage_rng(self, rng: np.random.Generator) -> np.random.Generator:
        """The stream that decides a street side's look. With aliasing, a share of the street
        sides copy one of a few standard frontages (the same gaps, designs and setbacks in the
        same order: a row of identical slab blocks or warehouses); otherwise ``rng`` itself."""
        if not self.world.realism.aliasing or rng.random() >= ALIASED_STREETS:
            return rng
        return self.world.rng("frontage", int(rng.integers(ALIASED_FRONTAGES)))

    def _occupy(self, xy: np.ndarray) -> None:
        ij = np.floor(xy[:, ::-1]).astype(np.int64)
        ok = (
            (ij[:, 0] >= 0)
            & (ij[:, 0] < self.occupied.shape[0])
            & (ij[:, 1] >= 0)
            & (ij[:, 1] < self.occupied.shape[1])
        )
        self.occupied[ij[ok, 0], ij[ok, 1]] = True

    def _lifetime(self, rng: np.random.Generator) -> tuple[float, float]:
        lay = self.world.layout
        u = rng.random()
        if u < lay.new_building_share:
            return float(rng.uniform(0.15, 0.85)), 2.0
        if u < lay.new_building_share + lay.demolish_share:
            return -1.0, float(rng.uniform(0.15, 0.85))
        return -1.0, 2.0

    def standing(self, frac: float) -> np.ndarray:
        """Which buildings stand at ``frac`` of the map's date span."""
        return np.array([b.born <= frac < b.gone for b in self.placed], dtype=bool)

    def mesh(self, day: float) -> Mesh:
        """Buildings standing on ``day`` (days since the first log), fences around the lots of
        the others (a construction site before, a cleared lot after)."""
        up = self.standing(day / self.world.span_days)
        key = np.packbits(up).tobytes()
        if key not in self._cache:
            self._cache[key] = self._build(up)
        return self._cache[key]

    def _build(self, up: np.ndarray) -> Mesh:
        parts = []
        for k in sorted({b.design for b in self.placed}):
            sel = [b for b, u in zip(self.placed, up) if u and b.design == k]
            if sel:
                if k not in self._templates:
                    self._templates[k] = self.designs[k].mesh()
                parts.append(
                    instances(
                        self._templates[k],
                        np.array([b.xyz for b in sel]),
                        np.array([b.yaw for b in sel]),
                    )
                )
        for b, u in zip(self.placed, up):
            if not u:
                parts.append(_site_fence(self.designs[b.design], b))
        return Mesh.merge(parts)


def _site_fence(d: Design, b: PlacedBuilding) -> Mesh:
    """A 2 m hoarding around the lot of a building that is not standing."""
    w, dp = d.width + 1.0, d.depth + 1.0
    sides = [
        ((0.0, -0.5), (w, 0.08)),
        ((0.0, dp - 0.5), (w, 0.08)),
        ((-w / 2, dp / 2 - 0.5), (0.08, dp)),
        ((w / 2, dp / 2 - 0.5), (0.08, dp)),
    ]
    c, s = np.cos(b.yaw), np.sin(b.yaw)
    out = []
    for (x, y), (l, wd) in sides:
        cx, cy = b.xyz[0] + c * x - s * y, b.xyz[1] + s * x + c * y
        out.append(box((cx, cy), b.xyz[2], (l, wd, 2.3), b.yaw, FENCE))
    return Mesh.merge(out)
