"""Buildings: a handful of styles with façade relief, placed along the streets, some of them
built or torn down between log dates.

The styles are the recipes of :mod:`placecell.sim.designs`. On each map a few variants of each
style are drawn once and reused for most buildings, so that different streets look alike (the
aliasing that makes real place recognition hard); the rest are one-offs.

>>> from placecell.sim.profiles import get_profile
>>> from placecell.sim.world import World
>>> w = World("singapore-hollandvillage", get_profile("tiny").maps["singapore-hollandvillage"], 0)
>>> len(w.buildings.placed) > 0
True
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from placecell.sim.designs import STYLES, Design
from placecell.sim.meshes import FENCE, Mesh, box
from placecell.sim.props import instances
from placecell.sim.roads import arclength, point_at, tangents

__all__ = ["Buildings", "PlacedBuilding"]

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
