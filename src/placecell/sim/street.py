"""Everything along the streets: road surface, junctions, sidewalks and kerbs, lane markings,
street lights, traffic signals, signs, fences and hedges, trees (growing over the months) and
the parked cars of each day.

Surfaces follow the terrain: every vertex takes its height from :class:`Terrain`, the road at
the surface, the sidewalk 15 cm above it behind a kerb face.

>>> from placecell.sim.profiles import get_profile
>>> from placecell.sim.world import World
>>> w = World("boston-seaport", get_profile("tiny").maps["boston-seaport"], 0)
>>> w.street.fixed_mesh().n_faces > 1000
True
"""

from __future__ import annotations

import numpy as np

from placecell.sim.meshes import (
    ASPHALT,
    CURB,
    LEAVES,
    ROAD_MARKING,
    SIDEWALK,
    Mesh,
)
from placecell.sim.props import (
    CARS,
    CROWN,
    FENCE_PANEL,
    HEDGE,
    PARKED_CARS,
    SIGN_POST,
    SIGNAL,
    STREET_LIGHT,
    STREET_PARKED,
    TRUNK,
    AgentBox,
    instances,
)
from placecell.sim.roads import PARKING_WIDTH, arclength, offset_line, point_at, resample, tangents

__all__ = ["Street", "KERB"]

KERB = 0.15  # sidewalk height above the road (m)
MARK_LIFT = 0.01  # paint sits this far above the asphalt
PARK_REACH = 45.0  # park trees grow at most this far from a road (m)
CLEARANCE = 4.5  # crowns of mature street trees are pruned this high over the road (m)


def _ribbon(left: np.ndarray, right: np.ndarray, zl: np.ndarray, zr: np.ndarray, mat: int) -> Mesh:
    """A strip of quads between two polylines (left/right of the travel direction), normals up."""
    n = len(left)
    v = np.vstack([np.column_stack([left, zl]), np.column_stack([right, zr])])
    i = np.arange(n - 1, dtype=np.int32)
    f = np.concatenate([np.stack([i, i + n, i + n + 1], 1), np.stack([i, i + n + 1, i + 1], 1)])
    return Mesh(v, f, np.full(len(f), mat, np.uint8))


def _quads(corners: list[np.ndarray], z: list[np.ndarray], mat: int) -> Mesh:
    """Independent quads: ``corners`` = [left start, left end, right start, right end] (K,2)
    each, ``z`` their heights; normals up."""
    a0, a1, b0, b1 = corners
    k = len(a0)
    v = np.concatenate(
        [np.column_stack([p, h]) for p, h in zip((a0, b0, b1, a1), (z[0], z[2], z[3], z[1]))]
    )
    i = np.arange(k, dtype=np.int32)
    f = np.concatenate([np.stack([i, i + k, i + 2 * k], 1), np.stack([i, i + 2 * k, i + 3 * k], 1)])
    return Mesh(v, f, np.full(len(f), mat, np.uint8))


HEDGE_LEAF_ON = 0.15  # an evergreen hedge passes as much light as a dense crown in leaf
PARKED_AGENT = 1_000_000  # annotation ids of parked cars: this plus the parking slot
OCCUPANCY = (0.6, 0.9)  # kerb occupancy on a date with the parked-cars effect


class Street:
    """The street furniture of one world; ``occupied`` is the buildings' 1 m raster."""

    def __init__(self, world, occupied: np.ndarray, rng: np.random.Generator) -> None:
        self.world = world
        self.occupied = occupied
        self._fixed_seed = int(rng.integers(2**63))  # fixed_mesh draws from its own stream
        self.trees = self._plant_trees(rng)
        self.slots = self._parking_slots()

    def _z(self, xy: np.ndarray) -> np.ndarray:
        return self.world.terrain.height(xy)

    def _trimmed(self, ri: int, step: float, extra: float = 0.0) -> np.ndarray:
        """Centre line of road ``ri`` without the junction areas (plus ``extra`` metres)."""
        net = self.world.network
        road = net.roads[ri]
        cum = arclength(road.line)
        a, b = net.radius[road.u] + extra, cum[-1] - net.radius[road.v] - extra
        if b - a < step:
            return np.zeros((0, 2))
        return point_at(road.line, np.linspace(a, b, max(int((b - a) / step), 1) + 1), cum)

    # ---- fixed parts --------------------------------------------------------------------------

    def fixed_mesh(self) -> Mesh:
        """Roads, junctions, sidewalks, kerbs, markings, lights, signals, signs and barriers."""
        net, rng = self.world.network, np.random.default_rng(self._fixed_seed)
        parts: list[Mesh] = []
        for ri, road in enumerate(net.roads):
            hw = net.half_width(ri)
            line = resample(road.line, 3.0)
            lft, rgt = offset_line(line, hw), offset_line(line, -hw)
            parts.append(_ribbon(lft, rgt, self._z(lft), self._z(rgt), ASPHALT))
            side = self._trimmed(ri, 3.0, 0.5)
            if len(side) >= 2:
                for sign in (1.0, -1.0):
                    inner, outer = (
                        offset_line(side, sign * hw),
                        offset_line(side, sign * (hw + net.sidewalk)),
                    )
                    zi, zo = self._z(inner), self._z(outer)
                    a, b = (outer, inner) if sign > 0 else (inner, outer)
                    za, zb = (zo, zi) if sign > 0 else (zi, zo)
                    parts.append(_ribbon(a, b, za + KERB, zb + KERB, SIDEWALK))
                    parts.append(_ribbon(inner, inner, zi + KERB, zi, CURB))  # the kerb face
            parts.append(self._markings(ri))
        parts += [self._junction(n) for n in range(len(net.nodes)) if len(net.incident[n]) > 1]
        parts += [self._lights(rng), self._signals(), self._barriers(rng)]
        return Mesh.merge(parts)

    def _junction(self, node: int) -> Mesh:
        net = self.world.network
        r = net.radius[node] + 1.0
        a = np.linspace(0.0, 2 * np.pi, 17)[:-1]
        ring = net.nodes[node] + r * np.column_stack([np.cos(a), np.sin(a)])
        v = np.vstack([np.append(net.nodes[node], 0.0), np.column_stack([ring, np.zeros(16)])])
        v[:, 2] = self._z(v[:, :2]) + 0.005
        i = np.arange(16, dtype=np.int32)
        f = np.stack([np.zeros(16, np.int32), 1 + i, 1 + (i + 1) % 16], 1)
        return Mesh(v, f, np.full(16, ASPHALT, np.uint8))

    def _markings(self, ri: int) -> Mesh:
        """Centre line (double solid on major roads, dashed otherwise), dashed lane dividers
        (3 m painted, 6 m gap) and stop lines where a road meets a real junction."""
        net = self.world.network
        road = net.roads[ri]
        centre = self._trimmed(ri, 1.0)
        if len(centre) < 4:
            return Mesh.empty()
        cum, t = arclength(centre), tangents(centre)
        left = np.stack([-t[:, 1], t[:, 0]], 1)
        solid = [-0.15, 0.15] if road.major else []
        dashed = ([] if road.major else [0.0]) + [
            sg * k * net.lane_width for k in range(1, road.lanes) for sg in (1, -1)
        ]
        parts = [
            _ribbon(
                offset_line(centre, off + 0.06),
                offset_line(centre, off - 0.06),
                self._z(offset_line(centre, off + 0.06)) + MARK_LIFT,
                self._z(offset_line(centre, off - 0.06)) + MARK_LIFT,
                ROAD_MARKING,
            )
            for off in solid
        ]
        starts = np.arange(0.0, cum[-1] - 3.0, 9.0)
        if dashed and len(starts):
            p0, p1 = point_at(centre, starts, cum), point_at(centre, starts + 3.0, cum)
            n = left[np.minimum(np.searchsorted(cum, starts + 1.5), len(cum) - 1)]
            corners = [
                [p + n * (off + side) for p in (p0, p1)] for off in dashed for side in (0.06, -0.06)
            ]
            quads = [np.concatenate([c[j] for c in corners[s::2]]) for s in (0, 1) for j in (0, 1)]
            parts.append(_quads(quads, [self._z(q) + MARK_LIFT for q in quads], ROAD_MARKING))
        stops = []
        for end, direction in ((-1, 1), (0, -1)):  # stop line of each incoming direction
            if len(net.incident[road.v if direction > 0 else road.u]) >= 3:
                p, tt = centre[end], t[end] * direction
                across = -np.array([-tt[1], tt[0]]) * net.drive_side * road.lanes * net.lane_width
                stops.append(
                    [p - tt * 0.2, p + tt * 0.2, p + across - tt * 0.2, p + across + tt * 0.2]
                )
        if stops:
            quads = [np.array([q[j] for q in stops]) for j in range(4)]
            parts.append(_quads(quads, [self._z(q) + MARK_LIFT for q in quads], ROAD_MARKING))
        return Mesh.merge(parts)

    def _kerbside(
        self,
        spacing: float,
        offset_extra: float,
        roads: list[int],
        rng: np.random.Generator,
        jitter: float = 2.0,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Points along both kerbs of ``roads`` every ``spacing`` m,
        with the yaw facing the road."""
        net = self.world.network
        xy, yaw = [], []
        for ri in roads:
            line = self._trimmed(ri, 1.0, 2.0)
            if len(line) < 2:
                continue
            cum, t = arclength(line), tangents(line)
            for sign in (1.0, -1.0):
                s = np.arange(rng.uniform(0, spacing), cum[-1], spacing)
                s = np.clip(s + rng.uniform(-jitter, jitter, len(s)), 0.0, cum[-1])
                idx = np.minimum(np.searchsorted(cum, s), len(cum) - 1)
                left = np.stack([-t[idx, 1], t[idx, 0]], 1)
                xy.append(
                    point_at(line, s, cum) + sign * left * (net.half_width(ri) + offset_extra)
                )
                yaw.append(np.arctan2(-sign * left[:, 1], -sign * left[:, 0]))  # x towards the road
        if not xy:
            return np.zeros((0, 2)), np.zeros(0)
        xy, yaw = np.concatenate(xy), np.concatenate(yaw)
        ok = self.world.off_carriageway(xy)  # near a junction a kerb can lie on a crossing road
        return xy[ok], yaw[ok]

    def _place(self, template: Mesh, xy: np.ndarray, yaw: np.ndarray, lift: float = KERB) -> Mesh:
        return instances(template, np.column_stack([xy, self._z(xy) + lift]), yaw)

    def _lights(self, rng: np.random.Generator) -> Mesh:
        net = self.world.network
        major = [i for i, r in enumerate(net.roads) if r.major]
        xy, yaw = self._kerbside(34.0, 0.6, major, rng, 3.0)
        return self._place(STREET_LIGHT, xy, yaw)

    def _signals(self) -> Mesh:
        """A signal mast at each real junction arm of a major road, a sign post at minor ones."""
        net = self.world.network
        sig_xy, sig_yaw, sign_xy, sign_yaw = [], [], [], []
        for node in range(len(net.nodes)):
            if len(net.incident[node]) < 3:
                continue
            for ri, d in net.incident[node]:
                line = net.directed_line(ri, d)  # leaving the node
                t = tangents(line[:3])[0]
                kerb = np.array([-t[1], t[0]]) * net.drive_side  # the arriving traffic's kerb
                p = (
                    net.nodes[node]
                    + t * (net.radius[node] + 1.0)
                    + kerb * (net.half_width(ri) + 0.8)
                )
                if net.roads[ri].major:
                    sig_xy.append(p)
                    sig_yaw.append(np.arctan2(-kerb[1], -kerb[0]))
                else:
                    sign_xy.append(p)
                    sign_yaw.append(np.arctan2(t[1], t[0]))
        parts = []
        for template, xy, yaw in ((SIGNAL, sig_xy, sig_yaw), (SIGN_POST, sign_xy, sign_yaw)):
            if xy:
                xy, yaw = np.array(xy), np.array(yaw)
                ok = self.world.off_carriageway(xy)  # acute junctions: not on a crossing road
                parts.append(self._place(template, xy[ok], yaw[ok]))
        return Mesh.merge(parts)

    def _barriers(self, rng: np.random.Generator) -> Mesh:
        """Fences and hedges on some stretches behind the sidewalk, where nothing is built."""
        net, lay = self.world.network, self.world.layout
        roads = [i for i in range(len(net.roads)) if rng.random() < lay.fence_prob * 2]
        xy, yaw = self._kerbside(2.5, net.sidewalk + 0.7, roads, rng, 0.0)
        if not len(xy):
            return Mesh.empty()
        ok = self.world.free(xy, self.occupied)
        yaw = yaw + np.pi / 2  # panels run along the street
        hedge = rng.random(len(xy)) < (0.5 if lay.ground == "grass" else 0.1)
        hedges = self._place(HEDGE, xy[ok & hedge], yaw[ok & hedge], 0.0)
        if self.world.realism.vegetation and hedges.n_faces:
            hedges.material[:] = LEAVES[HEDGE_LEAF_ON]
        return Mesh.merge(
            [self._place(FENCE_PANEL, xy[ok & ~hedge], yaw[ok & ~hedge], 0.0), hedges]
        )

    # ---- trees ----------------------------------------------------------------------------------

    def _plant_trees(self, rng: np.random.Generator) -> dict[str, np.ndarray]:
        net, lay, w = self.world.network, self.world.layout, self.world
        roads = [i for i in range(len(net.roads)) if rng.random() < lay.tree_street_prob]
        street_xy, _ = self._kerbside(lay.tree_spacing, 0.75 * net.sidewalk, roads, rng)
        near = w.road_distance <= PARK_REACH  # parks only where a LiDAR on the road can see them
        area_ha = float(near.sum()) / 1e4
        n_park = int(lay.park_trees_per_ha * area_ha)
        cand = rng.uniform((0.0, 0.0), w.extent, (6 * n_park + 1, 2))
        cand = cand[w.free(cand, self.occupied) & w.near_road(cand, PARK_REACH)]
        park = cand[:n_park]
        xy = np.vstack([street_xy, park])
        lift = np.concatenate([np.full(len(street_xy), KERB), np.zeros(len(park))])
        n = len(xy)
        return {
            "xy": xy,
            "z": self._z(xy) + lift,
            "yaw": rng.uniform(0, 2 * np.pi, n),
            "trunk_h": rng.uniform(1.8, 3.6, n),
            "trunk_r": rng.uniform(0.12, 0.3, n),
            "crown": rng.uniform(1.4, 3.4, n),
            "aspect": rng.uniform(0.7, 1.4, n),
            "growth": rng.uniform(0.06, 0.25, n),
        }

    def trees_mesh(
        self,
        frac: float,
        crowns: np.ndarray | None = None,
        sway: np.ndarray | None = None,
        mature: float = 1.0,
    ) -> Mesh:
        """Trunks and crowns with the crown radius grown to ``frac`` of the date span;
        ``crowns`` (n,) gives each crown a material (porous foliage), ``sway`` (n,2) moves it,
        ``mature`` scales the crowns, with the trunk raised so that they clear the road."""
        t = self.trees
        if not len(t["xy"]):
            return Mesh.empty()
        r = t["crown"] * (1.0 + t["growth"] * frac) * mature
        rz = r * t["aspect"]
        trunk_h = t["trunk_h"]
        if mature != 1.0:
            trunk_h = np.maximum(trunk_h, CLEARANCE + 0.2 * rz)
        base = np.column_stack([t["xy"], t["z"]])
        trunks = instances(
            TRUNK,
            base,
            t["yaw"],
            np.column_stack([t["trunk_r"], t["trunk_r"], trunk_h + 0.5 * rz]),
        )
        centre = base + np.column_stack([np.zeros((len(r), 2)), trunk_h + 0.8 * rz])
        if sway is not None:
            centre[:, :2] += sway
        leaves = instances(CROWN, centre, t["yaw"], np.column_stack([r, r, rz]), crowns)
        return Mesh.merge([trunks, leaves])

    # ---- parked cars --------------------------------------------------------------------------

    def _parking_slots(self) -> dict[str, np.ndarray]:
        net = self.world.network
        xy, yaw, owner = [], [], []
        for ri, road in enumerate(net.roads):
            if not road.parking:
                continue
            line = self._trimmed(ri, 1.0, 6.0)
            if len(line) < 2:
                continue
            cum, t = arclength(line), tangents(line)
            s = np.arange(3.0, cum[-1] - 3.0, 6.2)
            idx = np.minimum(np.searchsorted(cum, s), len(cum) - 1)
            heading = np.arctan2(t[idx, 1], t[idx, 0])
            for sign in (1.0, -1.0):
                off = sign * (road.lanes * net.lane_width + 0.5 * PARKING_WIDTH)
                xy.append(offset_line(line, off)[idx] if len(idx) else np.zeros((0, 2)))
                # cars face their side's traffic: right of travel for right-hand traffic
                flip = np.pi if sign * net.drive_side > 0 else 0.0
                yaw.append(heading + flip)
                owner.append(np.full(len(idx), ri))
        if not xy:
            return {"xy": np.zeros((0, 2)), "yaw": np.zeros(0)}
        xy, yaw, owner = np.concatenate(xy), np.concatenate(yaw), np.concatenate(owner)
        ok = self.world.off_carriageway(xy, 1.2, skip_road=owner)  # not on a crossing road
        return {"xy": xy[ok], "yaw": yaw[ok]}

    def parked(self, rng: np.random.Generator, street: bool = False) -> tuple[Mesh, list[AgentBox]]:
        """The cars parked on one day, and their boxes: each slot taken with the layout's
        occupancy, or (``street``) with a kerb occupancy drawn for the day and a nuScenes-like
        mix of vans and trucks."""
        xy, yaw = self.slots["xy"], self.slots["yaw"]
        n = len(xy)
        occupancy = rng.uniform(*OCCUPANCY) if street else self.world.layout.parked_occupancy
        models = STREET_PARKED if street else PARKED_CARS
        taken = rng.random(n) < occupancy
        model = rng.integers(len(models), size=n)
        tan = np.column_stack([np.cos(yaw), np.sin(yaw)])
        pos = (
            xy
            + tan * rng.uniform(-0.5, 0.5, (n, 1))
            + tan[:, ::-1] * [1, -1] * rng.uniform(-0.15, 0.15, (n, 1))
        )
        yaw = yaw + rng.normal(0.0, 0.03, n)
        z = self._z(pos)
        parts, boxes = [], []
        for k, name in enumerate(models):
            sel = taken & (model == k)
            parts.append(instances(CARS[name].mesh, np.column_stack([pos[sel], z[sel]]), yaw[sel]))
            if street:
                length, width, height = CARS[name].size
                boxes += [
                    AgentBox(
                        PARKED_AGENT + int(i),
                        CARS[name].category,
                        np.array([pos[i, 0], pos[i, 1], z[i] + height / 2]),
                        (width, length, height),
                        float(yaw[i]),
                        False,
                        "vehicle.parked",
                    )
                    for i in np.flatnonzero(sel)
                ]
        return Mesh.merge(parts), boxes
