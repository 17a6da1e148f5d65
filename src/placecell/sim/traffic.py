"""Other road users within one scene: cars driving their lanes and pedestrians on the sidewalks.

Agents are spawned on the roads near the ego's path, move at constant speed along their lane
through a junction, or along a sidewalk; a candidate whose path would ever overlap the ego's
body is dropped, so the ego never drives through anyone (oncoming cars still pass close by). At each
sweep :meth:`SceneTraffic.at` gives the dynamic mesh for the ray caster and the boxes that become
``sample_annotation`` records.

>>> from placecell.sim.profiles import get_profile
>>> from placecell.sim.world import World
>>> from placecell.sim.drives import plan_drives
>>> w = World("boston-seaport", get_profile("tiny").maps["boston-seaport"], 0)
>>> scene = plan_drives(w)[0].scenes[0]
>>> mesh, boxes = SceneTraffic(w, scene).at(0)
>>> mesh.n_faces >= 0
True
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from placecell.sim.drives import ScenePlan
from placecell.sim.meshes import Mesh
from placecell.sim.props import CARS, PEDESTRIAN, PEDESTRIAN_SIZE, AgentBox, instances
from placecell.sim.roads import arclength, offset_line, point_at, tangents
from placecell.sim.street import KERB

__all__ = ["Agent", "SceneTraffic"]

NEAR_ROAD = 70.0  # roads this close to the ego's path get traffic
VISIBLE = 80.0  # agents farther than this from the sensor are not meshed
ANNOTATE = 50.0  # ... nor annotated (nuScenes annotates within about 50 m)
TRAFFIC_MODELS = ("sedan", "sedan", "hatchback", "suv", "suv", "van", "truck", "bus")
DENSITY = {"paved": (14, 22), "grass": (9, 12)}  # (cars, pedestrians) per scene by ground type
# With the traffic effect: (cars, pedestrians, cyclists) per scene, set so that a keyframe sees
# about nuScenes' share of moving road users within 50 m; vehicles in nuScenes' class mix.
STREET_DENSITY = {"paved": (60, 36, 8), "grass": (40, 22, 5)}
STREET_MODELS = (
    ("sedan",) * 10 + ("hatchback",) * 6 + ("suv",) * 10 + ("van",) * 4 + ("truck",) * 5 + ("bus",)
)
ESCORT_PROB, ESCORT_SECONDS, ESCORT_LAG = 0.6, (4.0, 12.0), (-6.0, 6.0)
CYCLIST_SPEED = (3.5, 6.5)


@dataclass
class Agent:
    """A moving (or standing) road user: path, start arclength, speed and what it looks like."""

    kind: str  # a CARS key or "pedestrian"
    line: np.ndarray  # (P,2) path
    s0: float
    speed: float
    lift: float = 0.0  # pedestrians walk on the raised sidewalk

    def __post_init__(self) -> None:
        self.cum = arclength(self.line)

    def poses(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(xy (T,2), yaw (T,), present (T,)) at ``tau`` seconds after the scene start; a car
        that has driven off the end of its path is gone, a pedestrian waits there."""
        s = self.s0 + self.speed * np.asarray(tau, dtype=np.float64)
        present = (s <= self.cum[-1]) | (self.kind == "pedestrian")
        s = np.minimum(s, self.cum[-1])
        xy = point_at(self.line, s, self.cum)
        d = point_at(self.line, np.minimum(s + 0.5, self.cum[-1]), self.cum) - point_at(
            self.line, np.maximum(s - 0.5, 0.0), self.cum
        )
        return xy, np.arctan2(d[:, 1], d[:, 0]), present


class SceneTraffic:
    """The traffic of one scene, drawn from the scene's own seed."""

    def __init__(self, world, scene: ScenePlan) -> None:
        self.world = world
        self.scene = scene
        rng = np.random.default_rng(scene.seed)
        self.t0 = int(scene.t_us[0])
        self._tau = (scene.t_us - self.t0) / 1e6
        roads = self._near_roads()
        ground = "paved" if world.layout.ground == "paved" else "grass"
        street = world.realism.traffic
        n_cars, n_peds, n_cycles = STREET_DENSITY[ground] if street else (*DENSITY[ground], 0)
        self.models = STREET_MODELS if street else TRAFFIC_MODELS
        self.agents: list[Agent] = []
        self._tracks: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        if roads:
            self._spawn(rng, roads, n_cars, self._car)
            self._spawn(rng, roads, n_peds, self._pedestrian)
            self._spawn(rng, roads, n_cycles, self._cyclist)
        if street and rng.random() < ESCORT_PROB:
            self._escort(rng)

    def _near_roads(self) -> list[int]:
        net = self.world.network
        ego = self.scene.xyz[::10, :2]
        out = []
        for i, road in enumerate(net.roads):
            d = np.linalg.norm(road.line[::4, None, :] - ego[None, :, :], axis=2).min()
            if d < NEAR_ROAD:
                out.append(i)
        return out

    def _spawn(self, rng: np.random.Generator, roads: list[int], n: int, make) -> None:
        for _ in range(3 * n):
            if n == 0:
                return
            agent = make(rng, int(rng.choice(roads)))
            if agent is None:
                continue
            track = agent.poses(self._tau)  # where it is at every sweep of the scene
            if self._clear(agent, track):
                self.agents.append(agent)
                self._tracks.append(track)
                n -= 1

    def _clear(
        self,
        agent: Agent,
        track: tuple[np.ndarray, np.ndarray, np.ndarray],
        along_reach: float | None = None,
    ) -> bool:
        """True if the agent never overlaps the ego's body (checked at every sweep, in the ego
        frame: the body spans about -1..3.1 m along and +-0.9 m across)."""
        xy, _, present = track
        d = xy - self.scene.xyz[:, :2]
        c, s = np.cos(self.scene.yaw), np.sin(self.scene.yaw)
        along, across = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
        reach = (3.0, 1.5) if agent.kind == "pedestrian" else (5.5, 2.4)
        if along_reach is not None:
            reach = (along_reach, 2.6)
        return not np.any(present & (np.abs(along - 1.05) < reach[0]) & (np.abs(across) < reach[1]))

    def _car(self, rng: np.random.Generator, road: int) -> Agent | None:
        net = self.world.network
        direction = int(rng.choice([-1, 1]))
        legs = [net.lane_line(road, direction, int(rng.integers(net.roads[road].lanes)))]
        node = net.end_node(road, direction)
        options = [o for o in net.outgoing(node) if o[0] != road] or net.outgoing(node)
        nxt, ndir = options[int(rng.integers(len(options)))]
        nxt_line = net.lane_line(nxt, ndir, int(rng.integers(net.roads[nxt].lanes)))
        prev = legs[0]
        legs += [
            net.connector(prev[-1], tangents(prev)[-1], nxt_line[0], tangents(nxt_line)[0]),
            nxt_line,
        ]
        line = np.vstack(legs)
        kind = str(rng.choice(self.models))
        length = float(arclength(legs[0])[-1])
        return Agent(kind, line, float(rng.uniform(0.0, length)), float(rng.uniform(3.0, 11.0)))

    def _cyclist(self, rng: np.random.Generator, road: int) -> Agent | None:
        """A cyclist along the kerb-side lane, at urban cycling speed."""
        net = self.world.network
        direction = int(rng.choice([-1, 1]))
        lanes = net.roads[road].lanes
        kerbward = -net.drive_side * 0.3 * net.lane_width  # towards the kerb of its direction
        line = net.lane_line(road, direction, lanes - 1, kerbward)
        if len(line) < 2:
            return None
        s0 = float(rng.uniform(0.0, arclength(line)[-1]))
        return Agent("cyclist", line, s0, float(rng.uniform(*CYCLIST_SPEED)))

    def _escort(self, rng: np.random.Generator) -> None:
        """A truck or bus beside the ego in the adjacent lane of its direction (or ahead in its
        own lane on a road with one lane each way), keeping pace for a few seconds."""
        scene, net = self.scene, self.world.network
        n = len(scene.t_us)
        span = int(rng.uniform(*ESCORT_SECONDS) * 20)
        first = int(rng.integers(0, max(n - span, 1)))
        kind = "bus" if rng.random() < 0.14 else "truck"  # bus 14.5 k, truck 88.5 k boxes
        lag = float(rng.uniform(*ESCORT_LAG))
        tree, ids, _ = self.world._centre_index
        dist, near = tree.query(scene.xyz[first, :2])
        road = net.roads[int(ids[near])]
        c, s = np.cos(scene.yaw), np.sin(scene.yaw)
        fwd, left = np.column_stack([c, s]), np.column_stack([-s, c])
        if road.lanes > 1:
            inner = dist < net.lane_width  # then the adjacent lane is further from the centre
            side = -net.drive_side * (1.0 if inner else -1.0)
            xy = scene.xyz[:, :2] + side * net.lane_width * left + lag * fwd
        else:
            length = CARS[kind].size[0]
            xy = scene.xyz[:, :2] + (length / 2 + 5.0 + abs(lag)) * fwd
        present = np.zeros(n, dtype=bool)
        present[first : first + span] = True
        agent = Agent(kind, xy[present] if present.sum() > 1 else xy, 0.0, 1.0)
        track = (xy, scene.yaw.copy(), present)
        if self._clear(agent, track, CARS[kind].size[0] / 2 + 3.1):
            self.agents.append(agent)
            self._tracks.append(track)

    def _pedestrian(self, rng: np.random.Generator, road: int) -> Agent | None:
        net = self.world.network
        r = net.roads[road]
        cum = arclength(r.line)
        a, b = net.radius[r.u] + 1.0, cum[-1] - net.radius[r.v] - 1.0
        if b - a < 5.0:
            return None
        side = float(rng.choice([-1.0, 1.0]))
        walk = point_at(r.line, np.linspace(a, b, max(int(b - a), 2)), cum)
        walk = offset_line(
            walk, side * (net.half_width(road) + net.sidewalk * rng.uniform(0.3, 0.8))
        )
        if rng.random() < 0.5:
            walk = walk[::-1]
        speed = 0.0 if rng.random() < 0.25 else float(rng.uniform(1.0, 1.6))
        return Agent("pedestrian", walk, float(rng.uniform(0.0, arclength(walk)[-1])), speed, KERB)

    def at(self, k: int) -> tuple[Mesh, list[AgentBox]]:
        """Dynamic mesh and annotation boxes at sweep ``k`` of the scene."""
        ego = self.scene.xyz[k, :2]
        groups: dict[str, list[tuple[np.ndarray, float]]] = {}
        boxes: list[AgentBox] = []
        for i, (agent, track) in enumerate(zip(self.agents, self._tracks)):
            xy, yaw, present = track[0][k], float(track[1][k]), bool(track[2][k])
            dist = float(np.linalg.norm(xy - ego))
            if not present or dist > VISIBLE:
                continue
            groups.setdefault(agent.kind, []).append((xy, yaw))
            if dist <= ANNOTATE:
                z = float(self.world.terrain.height(xy[None])[0]) + agent.lift
                if agent.kind == "pedestrian":
                    w, l, h = PEDESTRIAN_SIZE
                    cat = "human.pedestrian.adult"
                else:
                    l, w, h = CARS[agent.kind].size
                    cat = CARS[agent.kind].category
                boxes.append(
                    AgentBox(
                        i, cat, np.array([xy[0], xy[1], z + h / 2]), (w, l, h), yaw, agent.speed > 0
                    )
                )
        parts = []
        for kind, poses in groups.items():
            xy = np.array([p[0] for p in poses])
            lift = KERB if kind == "pedestrian" else 0.0
            xyz = np.column_stack([xy, self.world.terrain.height(xy) + lift])
            template = PEDESTRIAN if kind == "pedestrian" else CARS[kind].mesh
            parts.append(instances(template, xyz, np.array([p[1] for p in poses])))
        return Mesh.merge(parts), boxes
