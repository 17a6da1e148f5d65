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

from placecell.sim.drives import LogPlan
from placecell.sim.nuscenes_writer import Annotation, SweepFile, Tokens, lidar_filename, log_tables
from placecell.sim.raycast import Raycaster
from placecell.sim.sensor import HDL32E, pose_matrix, sensor_to_map
from placecell.sim.traffic import AgentBox, SceneTraffic
from placecell.sim.world import World

__all__ = ["LogResult", "render_log", "points_in_box"]


SPARSE = 1000  # a sweep with fewer points is reported (the sensor was boxed in by something)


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


def points_in_box(points_map: np.ndarray, box: AgentBox) -> int:
    """How many (N,3) map-frame points fall inside an annotation box."""
    d = points_map - box.center
    c, s = np.cos(box.yaw), np.sin(box.yaw)
    along, across = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
    w, l, h = box.size
    return int(
        np.count_nonzero(
            (np.abs(along) <= l / 2) & (np.abs(across) <= w / 2) & (np.abs(d[:, 2]) <= h / 2)
        )
    )


def _attribute(box: AgentBox) -> str:
    if box.category.startswith("human"):
        return "pedestrian.moving" if box.moving else "pedestrian.standing"
    return "vehicle.moving" if box.moving else "vehicle.stopped"


def render_log(
    world: World,
    log: LogPlan,
    n_azimuth: int,
    root: Path,
    static: dict[str, list[dict]],
    sweeps: bool = False,
) -> Generator[None, None, LogResult]:
    """Ray-cast every keyframe (and, with ``sweeps``, every 20 Hz sweep between keyframes) of
    ``log``, writing ``samples/LIDAR_TOP`` / ``sweeps/LIDAR_TOP`` files under ``root``."""
    caster = Raycaster(world.static_mesh(log.date_index))
    sensor = HDL32E(n_azimuth=n_azimuth)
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
            if not (key or sweeps):
                continue
            ego = pose_matrix(scene.xyz[k], scene.quat[k])
            s2m = sensor_to_map(ego)
            dynamic, boxes = traffic.at(k)
            rng = world.rng("sensor", log.index, scene.index, k)
            pts = sensor.sweep(caster, s2m, rng, dynamic, ego)
            name = lidar_filename(log.logfile, int(scene.t_us[k]), key)
            data = pts.astype("<f4", copy=False).tobytes()
            (root / name).write_bytes(data)
            anns = []
            if key and boxes:
                in_map = pts[:, :3].astype(np.float64) @ s2m[:3, :3].T + s2m[:3, 3]
                anns = [
                    Annotation(
                        b.agent,
                        b.category,
                        _attribute(b),
                        tuple(b.center),
                        b.size,
                        b.yaw,
                        points_in_box(in_map, b),
                    )
                    for b in boxes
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
