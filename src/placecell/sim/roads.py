"""The road graph of a simulated map: junctions, two-way roads with lanes, and lane geometry.

A :class:`RoadNetwork` is an undirected graph whose edges are :class:`Road` polylines (node
``u`` to node ``v``). A car drives a *directed* road ``(road, +1)`` (u→v) or ``(road, -1)``
(v→u) in lane ``0..lanes-1`` (0 next to the centre line); lanes sit on the right of the travel
direction for right-hand traffic and on the left for left-hand traffic. Lane polylines stop at
the junction radius; :meth:`RoadNetwork.connector` joins two lanes through a junction.

>>> import numpy as np
>>> from placecell.sim.layouts import LAYOUTS
>>> net = grid_network(LAYOUTS["boston-seaport"], (400.0, 300.0), np.random.default_rng(0))
>>> net.lane_line(0, 1, 0).shape[1]
2
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from placecell.sim.layouts import Layout

__all__ = [
    "Road",
    "RoadNetwork",
    "grid_network",
    "resample",
    "arclength",
    "tangents",
    "offset_line",
    "point_at",
]

PARKING_WIDTH = 2.3
MARGIN = 45.0  # junctions stay this far inside the map extent


def arclength(line: np.ndarray) -> np.ndarray:
    """(P,) cumulative length along a (P,2|3) polyline, starting at 0."""
    seg = np.linalg.norm(np.diff(line[:, :2], axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def point_at(line: np.ndarray, s: np.ndarray, cum: np.ndarray | None = None) -> np.ndarray:
    """Points at arclengths ``s`` (clipped to the line) by linear interpolation."""
    cum = arclength(line) if cum is None else cum
    s = np.clip(s, 0.0, cum[-1])
    return np.stack([np.interp(s, cum, line[:, k]) for k in range(line.shape[1])], axis=-1)


def resample(line: np.ndarray, step: float) -> np.ndarray:
    """The polyline with vertices every ~``step`` metres (end points kept)."""
    cum = arclength(line)
    n = max(int(np.ceil(cum[-1] / step)), 1)
    return point_at(line, np.linspace(0.0, cum[-1], n + 1), cum)


def tangents(line: np.ndarray) -> np.ndarray:
    """(P,2) unit tangents at the vertices (central differences)."""
    d = np.gradient(line[:, :2], axis=0)
    return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)


def offset_line(line: np.ndarray, offset: float | np.ndarray) -> np.ndarray:
    """The polyline moved sideways by ``offset`` metres (positive = to the left of travel)."""
    t = tangents(line)
    left = np.stack([-t[:, 1], t[:, 0]], axis=1)
    return line[:, :2] + left * np.asarray(offset, dtype=np.float64).reshape(-1, 1)


@dataclass
class Road:
    """One two-way road: centre line from node ``u`` to ``v`` (vertices every ~2 m)."""

    u: int
    v: int
    line: np.ndarray
    lanes: int
    major: bool
    parking: bool

    @property
    def length(self) -> float:
        return float(arclength(self.line)[-1])


class RoadNetwork:
    """Junction nodes (N,2), roads, and the lane geometry the drives and the traffic follow."""

    def __init__(
        self,
        nodes: np.ndarray,
        roads: list[Road],
        lane_width: float,
        sidewalk: float,
        drive_side: int,
    ) -> None:
        self.nodes = np.asarray(nodes, dtype=np.float64)
        self.roads = roads
        self.lane_width = lane_width
        self.sidewalk = sidewalk
        self.drive_side = drive_side
        self.incident: list[list[tuple[int, int]]] = [[] for _ in range(len(self.nodes))]
        for i, r in enumerate(roads):
            self.incident[r.u].append((i, 1))  # leaving u along +1
            self.incident[r.v].append((i, -1))  # leaving v along -1
        self.radius = np.array([self._junction_radius(n) for n in range(len(self.nodes))])

    def half_width(self, road: int) -> float:
        """Kerb-to-centre distance: the lanes of one direction plus a parking strip if any."""
        r = self.roads[road]
        return r.lanes * self.lane_width + (PARKING_WIDTH if r.parking else 0.0)

    def _junction_radius(self, node: int) -> float:
        widths = [self.half_width(r) for r, _ in self.incident[node]]
        return (max(widths) + 2.0) if len(widths) > 2 else (max(widths, default=0.0) * 0.5 + 1.0)

    def start_node(self, road: int, direction: int) -> int:
        r = self.roads[road]
        return r.u if direction > 0 else r.v

    def end_node(self, road: int, direction: int) -> int:
        r = self.roads[road]
        return r.v if direction > 0 else r.u

    def directed_line(self, road: int, direction: int) -> np.ndarray:
        line = self.roads[road].line
        return line if direction > 0 else line[::-1]

    def lane_offset(self, road: int, lane: int) -> float:
        """Signed sideways offset (left positive) of lane ``lane``'s centre from the centre line."""
        return -self.drive_side * (lane + 0.5) * self.lane_width

    def lane_line(self, road: int, direction: int, lane: int, lateral: float = 0.0) -> np.ndarray:
        """Centre of a lane between the two junctions (trimmed by the junction radii)."""
        line = self.directed_line(road, direction)
        cum = arclength(line)
        a = self.radius[self.start_node(road, direction)]
        b = cum[-1] - self.radius[self.end_node(road, direction)]
        if b - a < 2.0:  # very short road: keep its middle
            a, b = 0.5 * cum[-1] - 1.0, 0.5 * cum[-1] + 1.0
        keep = (cum > a) & (cum < b)
        trimmed = np.vstack(
            [point_at(line, np.array([a]), cum), line[keep], point_at(line, np.array([b]), cum)]
        )
        return offset_line(trimmed, self.lane_offset(road, lane) + lateral)

    def outgoing(self, node: int) -> list[tuple[int, int]]:
        """Directed roads ``(road, direction)`` that leave ``node``."""
        return list(self.incident[node])

    def turn_angle(self, road_in: int, dir_in: int, road_out: int, dir_out: int) -> float:
        """Heading change (radians, -pi..pi, left positive) through the junction."""
        a = self.directed_line(road_in, dir_in)
        b = self.directed_line(road_out, dir_out)
        h0 = np.arctan2(*(a[-1] - a[-3])[::-1])
        h1 = np.arctan2(*(b[2] - b[0])[::-1])
        return float((h1 - h0 + np.pi) % (2 * np.pi) - np.pi)

    def connector(
        self,
        end_in: np.ndarray,
        dir_in: np.ndarray,
        start_out: np.ndarray,
        dir_out: np.ndarray,
        step: float = 1.0,
    ) -> np.ndarray:
        """A cubic Bezier from the end of one lane to the start of the next
        (interior points only)."""
        gap = float(np.linalg.norm(start_out - end_in))
        handle = max(0.4 * gap, 2.0)
        if float(np.dot(dir_in, dir_out)) < -0.7:  # U-turn: swing wide
            handle = max(handle, 2.5 * self.lane_width)
        c1, c2 = end_in + dir_in * handle, start_out - dir_out * handle
        n = max(int(np.ceil((gap + handle) / step)), 3)
        t = np.linspace(0.0, 1.0, n + 1)[1:-1, None]
        return (
            (1 - t) ** 3 * end_in
            + 3 * (1 - t) ** 2 * t * c1
            + 3 * (1 - t) * t**2 * c2
            + t**3 * start_out
        )

    @property
    def total_length(self) -> float:
        return float(sum(r.length for r in self.roads))


def _blocks(choices: tuple[float, ...], span: float, rng: np.random.Generator) -> np.ndarray:
    """Grid line positions from -span/2 to +span/2 with block lengths drawn from ``choices``."""
    pos = [0.0]
    while pos[-1] < span:
        pos.append(pos[-1] + float(rng.choice(choices)))
    return np.array(pos) - 0.5 * span


def _spanning_tree(n: int, edges: list[tuple[int, int]], rng: np.random.Generator) -> set[int]:
    """Edge ids of a random spanning forest (Kruskal over random weights)."""
    parent = list(range(n))

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    tree = set()
    for e in rng.permutation(len(edges)):
        a, b = find(edges[e][0]), find(edges[e][1])
        if a != b:
            parent[a] = b
            tree.add(int(e))
    return tree


def _largest_component(n: int, edges: list[tuple[int, int]]) -> np.ndarray:
    """Boolean mask of the nodes in the largest connected component."""
    adj: list[list[int]] = [[] for _ in range(n)]
    for a, b in edges:
        adj[a].append(b)
        adj[b].append(a)
    label = -np.ones(n, dtype=np.int64)
    for start in range(n):
        if label[start] >= 0 or not adj[start]:
            continue
        stack = [start]
        label[start] = start
        while stack:
            a = stack.pop()
            for b in adj[a]:
                if label[b] < 0:
                    label[b] = start
                    stack.append(b)
    if (label >= 0).sum() == 0:
        return np.zeros(n, dtype=bool)
    ids, counts = np.unique(label[label >= 0], return_counts=True)
    return label == ids[np.argmax(counts)]


def _bent_line(a: np.ndarray, b: np.ndarray, bend: float, wiggle: float) -> np.ndarray:
    """A smooth curve from a to b: a cubic with side offsets ``bend`` and ``wiggle`` (metres)."""
    d = b - a
    left = np.array([-d[1], d[0]]) / max(float(np.linalg.norm(d)), 1e-9)
    c1 = a + d / 3 + left * (bend + wiggle)
    c2 = a + 2 * d / 3 + left * (bend - wiggle)
    t = np.linspace(0.0, 1.0, 64)[:, None]
    curve = (1 - t) ** 3 * a + 3 * (1 - t) ** 2 * t * c1 + 3 * (1 - t) * t**2 * c2 + t**3 * b
    return resample(curve, 2.0)


def grid_network(
    layout: Layout, extent: tuple[float, float], rng: np.random.Generator
) -> RoadNetwork:
    """A (rotated, jittered, bent, thinned) grid of roads filling ``extent`` = (width, height)."""
    width, height = extent
    span = float(np.hypot(width, height)) + 200.0
    xs, ys = _blocks(layout.blocks_x, span, rng), _blocks(layout.blocks_y, span, rng)
    rot = np.deg2rad(layout.rotation_deg + rng.uniform(-3.0, 3.0))
    c, s = np.cos(rot), np.sin(rot)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    local = np.stack([gx.ravel(), gy.ravel()], axis=1)
    local = local + rng.normal(0.0, layout.jitter, local.shape) if layout.jitter else local
    pts = local @ np.array([[c, s], [-s, c]]) + np.array([width / 2, height / 2])
    inside = (
        (pts[:, 0] > MARGIN)
        & (pts[:, 0] < width - MARGIN)
        & (pts[:, 1] > MARGIN)
        & (pts[:, 1] < height - MARGIN)
    )
    nx, ny = len(xs), len(ys)
    cand: list[tuple[int, int, bool]] = []  # (node a, node b, major)
    for i in range(nx):
        for j in range(ny):
            a = i * ny + j
            if i + 1 < nx:
                cand.append((a, a + ny, j % layout.major_every == 0))
            if j + 1 < ny:
                cand.append((a, a + 1, i % layout.major_every == 0))
    cand = [e for e in cand if inside[e[0]] and inside[e[1]]]
    tree = _spanning_tree(len(pts), [(a, b) for a, b, _ in cand], rng)
    kept = [e for k, e in enumerate(cand) if k in tree or e[2] or rng.random() >= layout.removal]
    alive = _largest_component(len(pts), [(a, b) for a, b, _ in kept])
    kept = [e for e in kept if alive[e[0]]]
    used = np.unique(np.array([[a, b] for a, b, _ in kept]).ravel())
    remap = -np.ones(len(pts), dtype=np.int64)
    remap[used] = np.arange(len(used))
    nodes = pts[used]
    roads = []
    for a, b, major in kept:
        pa, pb = pts[a], pts[b]
        bend = rng.normal(0.0, layout.curvature) if layout.curvature else 0.0
        wiggle = rng.normal(0.0, 0.4 * layout.curvature) if layout.curvature else 0.0
        line = _bent_line(pa, pb, bend, wiggle)
        lanes = layout.major_lanes if major else 1
        parking = (not major or lanes == 1) and rng.random() < layout.parking_prob
        roads.append(Road(int(remap[a]), int(remap[b]), line, lanes, bool(major), bool(parking)))
    return RoadNetwork(nodes, roads, layout.lane_width, layout.sidewalk, layout.drive_side)
