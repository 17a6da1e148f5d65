"""The nuScenes v1.0 tables of a simulated world, as the official devkit reads them.

Per log, :func:`log_tables` turns a :class:`~placecell.sim.drives.LogPlan` plus what the sensor
wrote (file names, annotation boxes with their point counts) into rows of ``log``, ``scene``,
``sample``, ``sample_data``, ``ego_pose``, ``calibrated_sensor``, ``instance`` and
``sample_annotation``; :func:`static_tables` gives ``sensor``, ``category``, ``attribute`` and
``visibility``; :func:`write_version` writes all 13 tables of one version folder, each
atomically (tmp file + ``os.replace``). As in real nuScenes: every token is 32 hex digits (here
from a seeded stream), ``ego_pose`` tokens equal their ``sample_data`` tokens, all 12 sensors
have a calibration per scene, sweeps sit in ``sample_data`` beside the keyframes, file names
are relative to the dataroot, and the scene table is not in time order.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from placecell.sim.body import matrix_to_quat
from placecell.sim.drives import LogPlan
from placecell.sim.sensor import LIDAR_TOP_ROTATION, LIDAR_TOP_TRANSLATION, yaw_to_quat

__all__ = [
    "TABLES",
    "Tokens",
    "SweepFile",
    "Annotation",
    "static_tables",
    "log_tables",
    "map_table",
    "write_version",
    "write_map_png",
    "lidar_filename",
]

TABLES = (
    "attribute",
    "calibrated_sensor",
    "category",
    "ego_pose",
    "instance",
    "log",
    "map",
    "sample",
    "sample_annotation",
    "sample_data",
    "scene",
    "sensor",
    "visibility",
)
VEHICLE = "simulated (placecell)"

CATEGORIES = [
    ("human.pedestrian.adult", "Adult subcategory."),
    ("human.pedestrian.child", "Child subcategory."),
    ("human.pedestrian.wheelchair", "Wheelchairs."),
    ("human.pedestrian.stroller", "Strollers."),
    ("human.pedestrian.personal_mobility", "Small electric or self-propelled vehicles."),
    ("human.pedestrian.police_officer", "Police officer."),
    ("human.pedestrian.construction_worker", "Construction worker."),
    ("animal", "All animals."),
    ("vehicle.car", "Vehicle designed primarily for personal use."),
    ("vehicle.motorcycle", "Gasoline or electric powered 2-wheeled vehicle."),
    ("vehicle.bicycle", "Human or electric powered 2-wheeled vehicle."),
    ("vehicle.bus.bendy", "Bendy bus subcategory."),
    ("vehicle.bus.rigid", "Rigid bus subcategory."),
    ("vehicle.truck", "Vehicles primarily designed to haul cargo."),
    ("vehicle.construction", "Vehicles primarily designed for construction."),
    ("vehicle.emergency.ambulance", "All types of ambulances."),
    ("vehicle.emergency.police", "All types of police vehicles."),
    ("vehicle.trailer", "Any vehicle trailer."),
    ("movable_object.barrier", "Temporary road barrier placed in the scene."),
    ("movable_object.trafficcone", "All types of traffic cone."),
    ("movable_object.pushable_pullable", "Objects that a pedestrian may push or pull."),
    ("movable_object.debris", "Movable object that is left on the driveable surface."),
    ("static_object.bicycle_rack", "Area or device intended to park or secure the bicycles."),
]
ATTRIBUTES = [
    ("vehicle.moving", "Vehicle is moving."),
    ("vehicle.stopped", "Vehicle, with a driver, is stationary."),
    ("vehicle.parked", "Vehicle is stationary with no driver."),
    ("cycle.with_rider", "There is someone on the bicycle or motorcycle."),
    ("cycle.without_rider", "There is NO rider on the bicycle or motorcycle."),
    ("pedestrian.sitting_lying_down", "The human is sitting or lying down."),
    ("pedestrian.standing", "The human is standing."),
    ("pedestrian.moving", "The human is moving."),
]
VISIBILITY = [
    ("1", "v0-40", "visibility of whole object is between 0 and 40%"),
    ("2", "v40-60", "visibility of whole object is between 40 and 60%"),
    ("3", "v60-80", "visibility of whole object is between 60 and 80%"),
    ("4", "v80-100", "visibility of whole object is between 80 and 100%"),
]

_CAM_BASE = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # optical -> ego
# channel: (translation, yaw in degrees, focal length in pixels or None for radar/lidar)
CAMERAS = {
    "CAM_FRONT": ((1.70, 0.016, 1.511), 0.0, 1266.4),
    "CAM_FRONT_RIGHT": ((1.55, -0.493, 1.496), -55.0, 1260.8),
    "CAM_BACK_RIGHT": ((1.04, -0.481, 1.563), -110.0, 1259.7),
    "CAM_BACK": ((0.033, 0.003, 1.575), 180.0, 809.2),
    "CAM_BACK_LEFT": ((1.036, 0.485, 1.566), 110.0, 1256.7),
    "CAM_FRONT_LEFT": ((1.522, 0.494, 1.510), 55.0, 1272.6),
}
RADARS = {
    "RADAR_FRONT": ((3.412, 0.0, 0.5), 0.0),
    "RADAR_FRONT_LEFT": ((2.422, 0.8, 0.78), 90.0),
    "RADAR_FRONT_RIGHT": ((2.422, -0.8, 0.77), -90.0),
    "RADAR_BACK_LEFT": ((-0.562, 0.628, 0.53), 170.0),
    "RADAR_BACK_RIGHT": ((-0.562, -0.618, 0.53), -170.0),
}
SENSORS = (
    [(c, "camera") for c in CAMERAS] + [(r, "radar") for r in RADARS] + [("LIDAR_TOP", "lidar")]
)


class Tokens:
    """32-hex-digit tokens from a seeded generator (random-looking, reproducible)."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng

    def __call__(self) -> str:
        return self.rng.bytes(16).hex()


@dataclass
class Annotation:
    """One annotated agent on one keyframe (nuScenes box conventions: size = w, l, h)."""

    agent: int
    category: str
    attribute: str
    translation: tuple[float, float, float]
    size: tuple[float, float, float]
    yaw: float
    num_lidar_pts: int


@dataclass
class SweepFile:
    """One LiDAR file the sensor wrote: scene, sweep index, path relative to the dataroot."""

    scene: int
    index: int
    filename: str
    is_key_frame: bool
    annotations: list[Annotation] = field(default_factory=list)


def lidar_filename(logfile: str, timestamp: int, key: bool) -> str:
    folder = "samples" if key else "sweeps"
    return f"{folder}/LIDAR_TOP/{logfile}__LIDAR_TOP__{timestamp}.pcd.bin"


def _rz(deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    return np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])


def _calibration(channel: str) -> tuple[list[float], list[float], list]:
    """(translation, rotation w x y z, camera_intrinsic) of a sensor in the ego frame."""
    if channel == "LIDAR_TOP":
        return list(LIDAR_TOP_TRANSLATION), list(LIDAR_TOP_ROTATION), []
    if channel in CAMERAS:
        t, yaw, f = CAMERAS[channel]
        k = [[f, 0.0, 816.0], [0.0, f, 491.0], [0.0, 0.0, 1.0]]
        return list(t), [float(v) for v in matrix_to_quat(_rz(yaw) @ _CAM_BASE)[0]], k
    t, yaw = RADARS[channel]
    return list(t), [float(v) for v in yaw_to_quat(np.deg2rad(yaw))], []


def static_tables(tokens: Tokens) -> dict[str, list[dict]]:
    """``sensor``, ``category``, ``attribute``, ``visibility``: shared by every version."""
    return {
        "sensor": [{"token": tokens(), "channel": c, "modality": m} for c, m in SENSORS],
        "category": [{"token": tokens(), "name": n, "description": d} for n, d in CATEGORIES],
        "attribute": [{"token": tokens(), "name": n, "description": d} for n, d in ATTRIBUTES],
        "visibility": [{"token": t, "level": lv, "description": d} for t, lv, d in VISIBILITY],
    }


def _visibility(points: int) -> str:
    return "4" if points >= 40 else "3" if points >= 15 else "2" if points >= 5 else "1"


def log_tables(
    log: LogPlan, files: list[SweepFile], static: dict[str, list[dict]], tokens: Tokens
) -> dict[str, list[dict]]:
    """Rows of every per-log table; ``files`` in time order (keyframes and, if any, sweeps)."""
    sensor_tok = {r["channel"]: r["token"] for r in static["sensor"]}
    cat_tok = {r["name"]: r["token"] for r in static["category"]}
    attr_tok = {r["name"]: r["token"] for r in static["attribute"]}
    out: dict[str, list[dict]] = {
        t: []
        for t in (
            "log",
            "scene",
            "sample",
            "sample_data",
            "ego_pose",
            "calibrated_sensor",
            "instance",
            "sample_annotation",
        )
    }
    log_token = tokens()
    out["log"].append(
        {
            "token": log_token,
            "logfile": log.logfile,
            "vehicle": VEHICLE,
            "date_captured": log.date_captured,
            "location": log.location,
        }
    )
    by_scene: dict[int, list[SweepFile]] = {}
    for f in files:
        by_scene.setdefault(f.scene, []).append(f)
    for scene in log.scenes:
        sfiles = by_scene.get(scene.index, [])
        calib = {}
        for channel, _ in SENSORS:
            t, q, k = _calibration(channel)
            calib[channel] = tokens()
            out["calibrated_sensor"].append(
                {
                    "token": calib[channel],
                    "sensor_token": sensor_tok[channel],
                    "translation": t,
                    "rotation": q,
                    "camera_intrinsic": k,
                }
            )
        scene_token = tokens()
        keys = [f for f in sfiles if f.is_key_frame]
        sample_tok = [tokens() for _ in keys]
        for j, f in enumerate(keys):
            out["sample"].append(
                {
                    "token": sample_tok[j],
                    "timestamp": int(scene.t_us[f.index]),
                    "prev": sample_tok[j - 1] if j else "",
                    "next": sample_tok[j + 1] if j + 1 < len(keys) else "",
                    "scene_token": scene_token,
                }
            )
        sd_tok = [tokens() for _ in sfiles]
        j = -1
        for i, f in enumerate(sfiles):
            if f.is_key_frame:
                j += 1
            sample = sample_tok[j if f.is_key_frame else min(j + 1, len(keys) - 1)]
            ts = int(scene.t_us[f.index])
            out["ego_pose"].append(
                {
                    "token": sd_tok[i],
                    "timestamp": ts,
                    "rotation": [float(v) for v in scene.quat[f.index]],
                    "translation": [float(v) for v in scene.xyz[f.index]],
                }
            )
            out["sample_data"].append(
                {
                    "token": sd_tok[i],
                    "sample_token": sample,
                    "ego_pose_token": sd_tok[i],
                    "calibrated_sensor_token": calib["LIDAR_TOP"],
                    "timestamp": ts,
                    "fileformat": "pcd",
                    "is_key_frame": f.is_key_frame,
                    "height": 0,
                    "width": 0,
                    "filename": f.filename,
                    "prev": sd_tok[i - 1] if i else "",
                    "next": sd_tok[i + 1] if i + 1 < len(sfiles) else "",
                }
            )
        _annotations(out, keys, sample_tok, cat_tok, attr_tok, tokens)
        out["scene"].append(
            {
                "token": scene_token,
                "log_token": log_token,
                "nbr_samples": len(keys),
                "first_sample_token": sample_tok[0] if keys else "",
                "last_sample_token": sample_tok[-1] if keys else "",
                "name": "",
                "description": scene.description,
            }
        )
    return out


def _annotations(
    out: dict,
    keys: list[SweepFile],
    sample_tok: list[str],
    cat_tok: dict,
    attr_tok: dict,
    tokens: Tokens,
) -> None:
    """Instances (one per agent seen in the scene) and their per-keyframe boxes, chained."""
    chains: dict[int, list[tuple[int, Annotation]]] = {}
    for j, f in enumerate(keys):
        for a in f.annotations:
            chains.setdefault(a.agent, []).append((j, a))
    for agent in sorted(chains):
        chain = chains[agent]
        inst, ann_tok = tokens(), [tokens() for _ in chain]
        out["instance"].append(
            {
                "token": inst,
                "category_token": cat_tok[chain[0][1].category],
                "nbr_annotations": len(chain),
                "first_annotation_token": ann_tok[0],
                "last_annotation_token": ann_tok[-1],
            }
        )
        for i, (j, a) in enumerate(chain):
            out["sample_annotation"].append(
                {
                    "token": ann_tok[i],
                    "sample_token": sample_tok[j],
                    "instance_token": inst,
                    "visibility_token": _visibility(a.num_lidar_pts),
                    "attribute_tokens": [attr_tok[a.attribute]] if a.attribute else [],
                    "translation": [float(v) for v in a.translation],
                    "size": [float(v) for v in a.size],
                    "rotation": [float(v) for v in yaw_to_quat(a.yaw)],
                    "prev": ann_tok[i - 1] if i else "",
                    "next": ann_tok[i + 1] if i + 1 < len(chain) else "",
                    "num_lidar_pts": int(a.num_lidar_pts),
                    "num_radar_pts": 0,
                }
            )


def map_table(map_tokens: dict[str, str], logs: dict[str, list[str]]) -> list[dict]:
    """One ``map`` record per location, naming the logs of this version that drove on it."""
    return [
        {
            "token": tok,
            "log_tokens": logs.get(loc, []),
            "category": "semantic_prior",
            "filename": f"maps/{tok}.png",
        }
        for loc, tok in sorted(map_tokens.items())
    ]


def _atomic_json(path: Path, rows: list[dict]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        json.dump(rows, f, indent=0)
    os.replace(tmp, path)


def write_version(root: Path, version: str, tables: dict[str, list[dict]]) -> Path:
    """Write the 13 tables of ``version`` under ``root/version`` (each atomically)."""
    missing = set(TABLES) - set(tables)
    if missing:
        raise ValueError(f"tables missing for {version}: {', '.join(sorted(missing))}")
    folder = Path(root) / version
    folder.mkdir(parents=True, exist_ok=True)
    for name in TABLES:
        _atomic_json(folder / f"{name}.json", tables[name])
    return folder


def write_map_png(path: Path, mask: np.ndarray, upsample: int) -> None:
    """The map's semantic prior at 0.1 m per pixel: ``mask`` rows go up in y, the image's down."""
    from PIL import Image

    img = np.repeat(np.repeat(mask[::-1], upsample, axis=0), upsample, axis=1)
    tmp = path.with_name(path.name + ".tmp")
    Image.fromarray(img.astype(np.uint8) * 255, mode="L").save(tmp, format="PNG", compress_level=1)
    os.replace(tmp, path)
