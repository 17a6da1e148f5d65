"""Cast the LiDAR for one log: the date's static scene, each scene's traffic, one file per sweep.

:func:`render_log` is a generator that yields once per sweep written (so a progress bar can
count sweeps) and returns a :class:`LogResult` with the rows of the log's tables. Every sweep's
noise comes from its own stream ``(seed, map, "sensor", log, scene, sweep)``, so the bytes do
not depend on the order or the process in which logs are rendered.
"""

from __future__ import annotations

from collections.abc import Generator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from placecell.sim.drives import KEYFRAME_EVERY, LogPlan, ScenePlan
from placecell.sim.nuscenes_writer import Annotation, SweepFile, Tokens, lidar_filename, log_tables
from placecell.sim.props import AgentBox
from placecell.sim.raycast import Raycaster
from placecell.sim.sensor import HDL32E, pose_matrix, sensor_to_map
from placecell.sim.traffic import ANNOTATE, SceneTraffic
from placecell.sim.world import World

__all__ = ["LogResult", "DateSensor", "render_log", "points_in_boxes"]


MAX_SWEEPS = KEYFRAME_EVERY - 1  # 20 Hz sweeps between two 2 Hz keyframes
SPARSE = 1000  # a sweep with fewer points is reported (the sensor was boxed in by something)
WET_DAYS = {"boston": 126 / 365, "singapore": 167 / 365}  # rain days a year


def wet_share(world: World) -> float:
    """The chance that a log date is rain-wet in the world's city."""
    return WET_DAYS[world.location.split("-")[0]]


def _previous_pose(scene: ScenePlan, k: int) -> np.ndarray:
    """The ego pose one sweep period before sweep ``k`` (extrapolated for the first sweep)."""
    if k > 0:
        return pose_matrix(scene.xyz[k - 1], scene.quat[k - 1])
    a, b = pose_matrix(scene.xyz[0], scene.quat[0]), pose_matrix(scene.xyz[1], scene.quat[1])
    return a @ np.linalg.solve(b, a)  # the step from 0 to 1, taken backwards from 0


@dataclass
class LogResult:
    """What rendering one log produced: table rows, sweeps written, rays cast, points kept, and
    the files of sweeps with fewer than :data:`SPARSE` points (counted, never dropped)."""

    location: str
    index: int
    rows: dict[str, list[dict]]
    sweeps: int
    rays: int
    points: int
    bytes: int
    sparse: list[str]


def points_in_boxes(points_map: np.ndarray, boxes: list[AgentBox]) -> np.ndarray:
    """How many (N,3) map-frame points fall inside each annotation box: (B,) counts. Points
    are first narrowed to each box's bounding circle, so a sweep with many boxes stays cheap."""
    counts = np.zeros(len(boxes), dtype=np.int64)
    if not len(boxes) or not len(points_map):
        return counts
    order = np.argsort(points_map[:, 0], kind="stable")
    xs = points_map[order, 0]
    for i, box in enumerate(boxes):
        w, l, h = box.size
        reach = 0.5 * float(np.hypot(w, l))
        lo, hi = np.searchsorted(xs, [box.center[0] - reach, box.center[0] + reach])
        d = points_map[order[lo:hi]] - box.center
        c, s = np.cos(box.yaw), np.sin(box.yaw)
        along, across = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
        counts[i] = np.count_nonzero(
            (np.abs(along) <= l / 2) & (np.abs(across) <= w / 2) & (np.abs(d[:, 2]) <= h / 2)
        )
    return counts


def _attribute(box: AgentBox) -> str:
    if box.attribute:
        return box.attribute
    if box.category.startswith("movable_object"):
        return ""  # nuScenes gives movable objects no attribute
    if box.category == "vehicle.bicycle":
        return "cycle.with_rider"
    if box.category.startswith("human"):
        return "pedestrian.moving" if box.moving else "pedestrian.standing"
    return "vehicle.moving" if box.moving else "vehicle.stopped"


class DateSensor:
    """The HDL-32E on one log date of a world: that day's static scene, wetness and parked cars,
    with the world's sensor effects."""

    def __init__(self, world: World, date_index: int, n_azimuth: int) -> None:
        self.world = world
        realism = world.realism
        self.caster = Raycaster(world.static_mesh(date_index))
        self.sensor = HDL32E(
            n_azimuth=n_azimuth,
            porous=realism.vegetation or realism.construction,
            ego_body=realism.ego_body,
        )
        draw = world.rng("wet", date_index).random()
        self.wet = realism.wet_roads and bool(draw < wet_share(world))
        self.parked = world.static_boxes(date_index)
        self.parked_xy = np.array([b.center[:2] for b in self.parked]).reshape(-1, 2)

    def sweep(
        self, scene: ScenePlan, traffic: SceneTraffic | None, k: int, log_index: int
    ) -> tuple[np.ndarray, list[AgentBox], np.ndarray]:
        """Sweep ``k`` of ``scene`` (with ``traffic``, or none): the points in the sensor
        frame, the boxes to annotate on a keyframe, and the sensor pose."""
        world = self.world
        ego = pose_matrix(scene.xyz[k], scene.quat[k])
        s2m = sensor_to_map(ego)
        dynamic, boxes = traffic.at(k) if traffic is not None else (None, [])
        if scene.key[k] and len(self.parked):
            near = np.linalg.norm(self.parked_xy - scene.xyz[k, :2], axis=1) <= ANNOTATE
            boxes = boxes + [self.parked[i] for i in np.flatnonzero(near)]
        rng = world.rng("sensor", log_index, scene.index, k)
        motion = world.realism.motion_distortion
        start = sensor_to_map(_previous_pose(scene, k)) if motion else None
        pts = self.sensor.sweep(self.caster, s2m, rng, dynamic, ego, start, self.wet)
        return pts, boxes, s2m


def sweep_offsets(sweeps: int) -> list[int]:
    """Which of the nine sweeps between two keyframes (offsets 1..9 of the 20 Hz poses) to write:
    ``sweeps`` of them, evenly spread, e.g. 1 → [5], 2 → [3, 7], 9 → 1..9."""
    if not 0 <= sweeps <= MAX_SWEEPS:
        raise ValueError(f"sweeps must lie in 0..{MAX_SWEEPS} per keyframe, got {sweeps}")
    return [int((i + 1) * KEYFRAME_EVERY / (sweeps + 1) + 0.5) for i in range(sweeps)]


def render_log(
    world: World,
    log: LogPlan,
    n_azimuth: int,
    root: Path,
    static: dict[str, list[dict]],
    sweeps: int = 0,
) -> Generator[None, None, LogResult]:
    """Ray-cast every keyframe (and ``sweeps`` of the nine 20 Hz sweeps before each keyframe but
    a scene's first, :func:`sweep_offsets`) of ``log``, writing ``samples/LIDAR_TOP`` /
    ``sweeps/LIDAR_TOP`` files under ``root``. Each sweep draws from its own seeds, so the
    keyframes are the same bytes whatever ``sweeps`` is."""
    wanted = set(sweep_offsets(sweeps))
    date = DateSensor(world, log.date_index, n_azimuth)
    files: list[SweepFile] = []
    sparse: list[str] = []
    n_sweeps = n_points = n_bytes = 0
    for folder in ("samples", "sweeps") if sweeps else ("samples",):
        (root / folder / "LIDAR_TOP").mkdir(parents=True, exist_ok=True)
    for scene in log.scenes:
        traffic = SceneTraffic(world, scene)
        last_key = int(np.flatnonzero(scene.key)[-1])
        for k in range(last_key + 1):
            key = bool(scene.key[k])
            if not (key or k % KEYFRAME_EVERY in wanted):
                continue
            pts, boxes, s2m = date.sweep(scene, traffic, k, log.index)
            name = lidar_filename(log.logfile, int(scene.t_us[k]), key)
            data = pts.astype("<f4", copy=False).tobytes()
            (root / name).write_bytes(data)
            anns = []
            if key and boxes:
                in_map = pts[:, :3].astype(np.float64) @ s2m[:3, :3].T + s2m[:3, 3]
                counts = points_in_boxes(in_map, boxes)
                anns = [
                    Annotation(
                        b.agent,
                        b.category,
                        _attribute(b),
                        tuple(b.center),
                        b.size,
                        b.yaw,
                        int(n),
                    )
                    for b, n in zip(boxes, counts)
                ]
            files.append(SweepFile(scene.index, k, name, key, anns))
            if len(pts) < SPARSE:
                sparse.append(name)
            n_sweeps += 1
            n_points += len(pts)
            n_bytes += len(data)
            yield
    rows = log_tables(log, files, static, Tokens(world.rng("tokens", log.index)))
    return LogResult(
        log.location,
        log.index,
        rows,
        n_sweeps,
        n_sweeps * 32 * n_azimuth,
        n_points,
        n_bytes,
        sparse,
    )
