"""Things along the kerb that come and go between dates: street works (traffic cones on the road
edge, concrete barriers on the sidewalk), façade scaffolds and movable furniture (bins,
sandwich boards).

Works zones are planned once per map, each on one side of a road for 2-10 weeks; a date shows
the zones open that day. Their density is set so that a keyframe sees about as many barriers
and cones within 50 m as a nuScenes keyframe does (4.5 and 2.9). Furniture stands on fixed
spots every 25 m of kerb; each spot holds a bin or a board on half of the dates, never twice in
quite the same place. Cones, barriers and bins are annotated (``movable_object.*``).

A scaffold covers a standing building's whole frontage, up to its roof, for months: steel
standards every 2.5 m in two rows, a boarded platform every 2 m of height and debris netting on
the outside that lets half of the rays through (porous, like the tree crowns). As New York
counts them, about 0.8 % of buildings stand behind one at any time, each for about 500 days.
It is static clutter in nuScenes' terms (``static.other``), not annotated.

>>> from placecell.sim.profiles import get_profile
>>> from placecell.sim.world import World
>>> w = World("boston-seaport", get_profile("tiny").maps["boston-seaport"], 0)
>>> mesh, boxes = Works(w, w.rng("works")).on(10.0, w.rng("furniture", 0))
>>> mesh.n_faces > 0
True
"""

from __future__ import annotations

import numpy as np

from placecell.sim.meshes import METAL, NETTING, WOOD, Mesh
from placecell.sim.props import (
    BARRIER,
    BARRIER_SIZE,
    BIN,
    BIN_SIZE,
    BOARD,
    CONE,
    CONE_SIZE,
    AgentBox,
    instances,
)
from placecell.sim.props import boxes as part_boxes
from placecell.sim.roads import arclength, point_at, tangents
from placecell.sim.street import KERB

__all__ = ["Works"]

ZONES_PER_KM = 1.0  # works zones open at any time per km of road
ZONE_LENGTH = (20.0, 60.0)
ZONE_DAYS = (14.0, 70.0)
CONE_SPACING, BARRIER_SPACING = 4.0, 2.0
FURNITURE_SPACING, FURNITURE_PRESENT = 25.0, 0.5
WORKS_AGENT, FURNITURE_AGENT = 2_000_000, 3_000_000
SCAFFOLD_SHARE = 0.008  # buildings behind a scaffold at any time (9,000 sheds, ~1.08 M buildings)
SCAFFOLD_DAYS = (100.0, 900.0)  # up for 500 days on average
BAY, LIFT = 2.5, 2.0  # m between standards along the façade, between platforms


class Works:
    """The works zones and furniture spots of one map (``rng``: the map's works stream)."""

    def __init__(self, world, rng: np.random.Generator) -> None:
        self.world = world
        net = world.network
        self.lines = [self._trimmed(ri) for ri in range(len(net.roads))]
        lengths = np.array([arclength(line)[-1] if len(line) > 1 else 0.0 for line in self.lines])
        km = float(lengths.sum()) / 1000.0
        span = world.span_days
        mean_days = 0.5 * sum(ZONE_DAYS)
        n = int(rng.poisson(ZONES_PER_KM * km * (span + mean_days) / mean_days))
        usable = np.flatnonzero(lengths > ZONE_LENGTH[0] + 4.0)
        self.zones = []
        for _ in range(n if len(usable) else 0):
            ri = int(rng.choice(usable))
            length = min(float(rng.uniform(*ZONE_LENGTH)), lengths[ri] - 2.0)
            s0 = float(rng.uniform(1.0, lengths[ri] - length - 1.0))
            start = float(rng.uniform(-mean_days, span))
            days = float(rng.uniform(*ZONE_DAYS))
            self.zones.append((ri, float(rng.choice([-1.0, 1.0])), s0, length, start, start + days))
        self.spots = self._furniture_spots(rng)
        self.scaffolds = self._scaffolds(world.rng("scaffolds"))
        self._scaffold_meshes: dict[int, Mesh] = {}

    def _trimmed(self, ri: int) -> np.ndarray:
        net = self.world.network
        road = net.roads[ri]
        cum = arclength(road.line)
        a, b = net.radius[road.u] + 3.0, cum[-1] - net.radius[road.v] - 3.0
        if b - a < 2.0:
            return np.zeros((0, 2))
        return point_at(road.line, np.linspace(a, b, max(int(b - a), 1) + 1), cum)

    def _along(self, ri: int, side: float, s: np.ndarray, offset: float) -> tuple:
        """Points ``offset`` m to ``side`` of road ``ri``'s centre at arclengths ``s``, and the
        road's heading there."""
        line = self.lines[ri]
        cum, t = arclength(line), tangents(line)
        idx = np.minimum(np.searchsorted(cum, s), len(cum) - 1)
        xy = point_at(line, s, cum) + side * offset * np.stack([-t[idx, 1], t[idx, 0]], 1)
        return xy, np.arctan2(t[idx, 1], t[idx, 0])

    def _scaffolds(self, rng: np.random.Generator) -> list[tuple[int, float, float]]:
        """(building, first day, last day) of each scaffold episode that overlaps the dates: an
        episode starts on a uniform day, so the share up on any date is SCAFFOLD_SHARE."""
        span, mean_days = self.world.span_days, 0.5 * sum(SCAFFOLD_DAYS)
        chance = SCAFFOLD_SHARE * (span + mean_days) / mean_days
        out = []
        for i in np.flatnonzero(rng.random(len(self.world.buildings.placed)) < chance):
            start = float(rng.uniform(-mean_days, span))
            out.append((int(i), start, start + float(rng.uniform(*SCAFFOLD_DAYS))))
        return out

    def _scaffold(self, design: int) -> Mesh:
        """A scaffold over the frontage of ``design``, in the building's frame (façade at y=0,
        the street towards -y)."""
        if design not in self._scaffold_meshes:
            d = self.world.buildings.designs[design]
            top, half = max(p[5] for p in d.parts), d.width / 2
            parts = [
                (x - 0.025, x + 0.025, y - 0.025, y + 0.025, 0.0, top, METAL)
                for x in np.linspace(-half, half, int(np.ceil(d.width / BAY)) + 1)
                for y in (-0.35, -1.35)
            ]
            parts += [
                (-half, half, -1.35, -0.35, z - 0.05, z, WOOD) for z in np.arange(LIFT, top, LIFT)
            ]
            parts.append((-half, half, -1.48, -1.45, 0.0, top, NETTING))
            self._scaffold_meshes[design] = part_boxes(np.array(parts))
        return self._scaffold_meshes[design]

    def _furniture_spots(self, rng: np.random.Generator) -> list[tuple[int, float, float, float]]:
        net = self.world.network
        spots = []
        for ri, line in enumerate(self.lines):
            if len(line) < 2:
                continue
            length = float(arclength(line)[-1])
            for side in (-1.0, 1.0):
                for s in np.arange(rng.uniform(0, FURNITURE_SPACING), length, FURNITURE_SPACING):
                    depth = net.half_width(ri) + net.sidewalk * rng.uniform(0.15, 0.85)
                    spots.append((ri, side, float(s), float(depth)))
        return spots

    def on(
        self,
        day: float,
        rng: np.random.Generator,
        construction: bool = True,
        furniture: bool = True,
    ) -> tuple[Mesh, list[AgentBox]]:
        """Mesh and boxes of the works open on ``day`` (days since the first date) and of the
        furniture out on that date (``rng``: the date's furniture stream)."""
        world, net = self.world, self.world.network
        parts: list[Mesh] = []
        boxes: list[AgentBox] = []
        for k, (ri, side, s0, length, start, end) in enumerate(self.zones):
            if not (construction and start <= day < end):
                continue
            road = net.roads[ri]
            edge = road.lanes * net.lane_width + 0.1 if road.parking else net.half_width(ri) - 0.3
            for j, (template, size, spacing, offset, lift, cat) in enumerate(
                (
                    (CONE, CONE_SIZE, CONE_SPACING, edge, 0.0, "movable_object.trafficcone"),
                    (
                        BARRIER,
                        BARRIER_SIZE,
                        BARRIER_SPACING,
                        net.half_width(ri) + 0.4,
                        KERB,
                        "movable_object.barrier",
                    ),
                )
            ):
                s = np.arange(s0, s0 + length, spacing)
                xy, yaw = self._along(ri, side, s, offset)
                ok = world.off_carriageway(xy, 0.0) if j == 1 else np.ones(len(xy), dtype=bool)
                xy, yaw = xy[ok], yaw[ok]
                z = world.terrain.height(xy) + lift
                parts.append(instances(template, np.column_stack([xy, z]), yaw))
                base = WORKS_AGENT + 1000 * (2 * k + j)
                boxes += [
                    AgentBox(
                        base + i, cat, np.array([*xy[i], z[i] + size[2] / 2]), size, yaw[i], False
                    )
                    for i in range(len(xy))
                ]
        if construction:
            placed, frac = self.world.buildings.placed, day / world.span_days
            for i, start, end in self.scaffolds:
                b = placed[i]
                if start <= day < end and b.born <= frac < b.gone:
                    parts.append(instances(self._scaffold(b.design), b.xyz, np.array([b.yaw])))
        if not furniture:
            return Mesh.merge(parts), boxes
        present = rng.random(len(self.spots)) < FURNITURE_PRESENT
        kind = rng.random(len(self.spots)) < 0.6  # a bin, else a sandwich board
        shift = rng.uniform(-2.0, 2.0, len(self.spots))
        for want, template in ((True, BIN), (False, BOARD)):
            idx = np.flatnonzero(present & (kind == want))
            if not len(idx):
                continue
            pts = [self._along(*self._spot(i, shift[i])) for i in idx]
            xy = np.vstack([p[0] for p in pts])
            yaw = np.concatenate([p[1] for p in pts])
            ok = world.off_carriageway(xy, 0.0)
            xy, yaw, idx = xy[ok], yaw[ok], idx[ok]
            z = world.terrain.height(xy) + KERB
            parts.append(instances(template, np.column_stack([xy, z]), yaw))
            if want:
                boxes += [
                    AgentBox(
                        FURNITURE_AGENT + int(i),
                        "movable_object.pushable_pullable",
                        np.array([*xy[m], z[m] + BIN_SIZE[2] / 2]),
                        BIN_SIZE,
                        float(yaw[m]),
                        False,
                    )
                    for m, i in enumerate(idx)
                ]
        return Mesh.merge(parts), boxes

    def _spot(self, i: int, shift: float) -> tuple[int, float, np.ndarray, float]:
        ri, side, s, depth = self.spots[i]
        length = float(arclength(self.lines[ri])[-1])
        return ri, side, np.array([min(max(s + shift, 0.0), length)]), depth
