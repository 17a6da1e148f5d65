"""Writes a small nuScenes dataroot with the quirks of the real tables (test code, one function).

All 13 tables the devkit loads; all 12 sensors in ``sample_data`` with keyframes and non-keyframe
sweeps; random tokens (ego_pose tokens differ from sample_data tokens); scenes whose table order is
not their time order; every table shuffled; several logs, locations and versions.
"""

from __future__ import annotations

import json
import math
import random
from collections.abc import Sequence
from pathlib import Path

import numpy as np

CHANNELS = [
    "CAM_FRONT",
    "CAM_FRONT_RIGHT",
    "CAM_BACK_RIGHT",
    "CAM_BACK",
    "CAM_BACK_LEFT",
    "CAM_FRONT_LEFT",
    "RADAR_FRONT",
    "RADAR_FRONT_LEFT",
    "RADAR_FRONT_RIGHT",
    "RADAR_BACK_LEFT",
    "RADAR_BACK_RIGHT",
    "LIDAR_TOP",
]
LOCATIONS = [
    "boston-seaport",
    "singapore-onenorth",
    "singapore-queenstown",
    "singapore-hollandvillage",
]


def write_nuscenes_fixture(
    root: Path,
    versions: Sequence[str] = ("v1.0-trainval", "v1.0-test"),
    scenes: int = 4,
    samples: int = 5,
    sweeps: int = 2,
    points: int = 64,
    seed: int = 0,
    scans: bool = True,
) -> Path:
    """Write the dataroot at ``root`` (``scenes`` ×
    ``samples`` keyframes per version) and return it."""
    rng, nrng = random.Random(seed), np.random.default_rng(seed)
    tok = lambda: f"{rng.getrandbits(128):032x}"  # noqa: E731
    root = Path(root)
    for version in versions:
        t = {
            name: []
            for name in (
                "category",
                "attribute",
                "visibility",
                "instance",
                "sensor",
                "calibrated_sensor",
                "ego_pose",
                "log",
                "scene",
                "sample",
                "sample_data",
                "sample_annotation",
                "map",
            )
        }
        t["category"] = [
            {"token": tok(), "name": "vehicle.car", "description": "cars", "index": 17}
        ]
        sensors = {ch: tok() for ch in CHANNELS}
        t["sensor"] = [
            {
                "token": s,
                "channel": ch,
                "modality": ch.split("_")[0].lower().replace("cam", "camera"),
            }
            for ch, s in sensors.items()
        ]
        maps: dict[str, list[str]] = {}
        for k in range(scenes):
            if k % 2 == 0:  # two scenes per log, each log its own date and calibration
                log = {
                    "token": tok(),
                    "logfile": f"n{k:03d}-2018-0{1 + k % 9}-1{k % 10}-{version}",
                    "vehicle": "fixture",
                    "date_captured": f"2018-0{1 + k % 9}-1{k % 10}",
                    "location": LOCATIONS[(k // 2) % len(LOCATIONS)],
                }
                t["log"].append(log)
                maps.setdefault(log["location"], []).append(log["token"])
                calib = {ch: tok() for ch in CHANNELS}
                t["calibrated_sensor"] += [
                    {
                        "token": calib[ch],
                        "sensor_token": sensors[ch],
                        "translation": [0.94, 0.0, 1.84],
                        "rotation": [0.707, 0.0, 0.0, 0.707],
                        "camera_intrinsic": [],
                    }
                    for ch in CHANNELS
                ]
            start = 1_530_000_000_000_000 + rng.randrange(10**12)  # scenes not in time order
            scene = {
                "token": tok(),
                "log_token": log["token"],
                "nbr_samples": samples,
                "name": f"scene-{k:04d}",
                "description": "fixture",
                "first_sample_token": "",
                "last_sample_token": "",
            }
            stamps = [start + i * 500_000 for i in range(samples)]
            st = [tok() for _ in stamps]
            t["sample"] += [
                {
                    "token": st[i],
                    "timestamp": ts,
                    "scene_token": scene["token"],
                    "prev": st[i - 1] if i else "",
                    "next": st[i + 1] if i + 1 < samples else "",
                }
                for i, ts in enumerate(stamps)
            ]
            scene["first_sample_token"], scene["last_sample_token"] = st[0], st[-1]
            t["scene"].append(scene)
            x0, y0, h0 = rng.uniform(0, 2000), rng.uniform(0, 2000), rng.uniform(-math.pi, math.pi)
            for ch in CHANNELS:
                chain = []
                for i, ts in enumerate(stamps):
                    for j in range(sweeps + 1 if i + 1 < samples else 1):  # j = 0: the keyframe
                        ts_j = ts + j * 500_000 // (sweeps + 1) + CHANNELS.index(ch) * 1000
                        pose = {"token": tok(), "timestamp": ts_j}
                        d, yaw = (ts_j - start) * 5e-6, h0 + (ts_j - start) * 1e-7
                        pitch, roll = rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03)
                        cy, sy, cp, sp, cr, sr = (
                            math.cos(yaw / 2),
                            math.sin(yaw / 2),
                            math.cos(pitch / 2),
                            math.sin(pitch / 2),
                            math.cos(roll / 2),
                            math.sin(roll / 2),
                        )
                        pose["rotation"] = [
                            cr * cp * cy + sr * sp * sy,
                            sr * cp * cy - cr * sp * sy,
                            cr * sp * cy + sr * cp * sy,
                            cr * cp * sy - sr * sp * cy,
                        ]
                        pose["translation"] = [
                            x0 + d * math.cos(h0),
                            y0 + d * math.sin(h0),
                            rng.uniform(0, 5),
                        ]
                        t["ego_pose"].append(pose)
                        ext = (
                            "jpg"
                            if ch.startswith("CAM")
                            else "pcd.bin"
                            if ch == "LIDAR_TOP"
                            else "pcd"
                        )
                        chain.append(
                            {
                                "token": tok(),
                                "sample_token": st[i + (j > 0)],
                                "ego_pose_token": pose["token"],
                                "calibrated_sensor_token": calib[ch],
                                "timestamp": ts_j,
                                "fileformat": ext.split(".")[0],
                                "is_key_frame": j == 0,
                                "height": 900 if ext == "jpg" else 0,
                                "width": 1600 if ext == "jpg" else 0,
                                "filename": f"{'sweeps' if j else 'samples'}/{ch}/"
                                f"{log['logfile']}__{ch}__{ts_j}.{ext}",
                            }
                        )
                for a, b in zip(chain, chain[1:]):
                    a["next"], b["prev"] = b["token"], a["token"]
                chain[0]["prev"], chain[-1]["next"] = "", ""
                t["sample_data"] += chain
                for sd in chain if scans and ch == "LIDAR_TOP" else []:
                    if sd["is_key_frame"]:
                        cloud = nrng.normal(0, 20, (points, 5)).astype(np.float32)
                        cloud[:, 3], cloud[:, 4] = (
                            nrng.integers(0, 256, points),
                            nrng.integers(0, 32, points),
                        )
                        (root / sd["filename"]).parent.mkdir(parents=True, exist_ok=True)
                        cloud.tofile(root / sd["filename"])
        for loc, logs in maps.items():
            t["map"].append(
                {
                    "token": tok(),
                    "log_tokens": logs,
                    "category": "semantic_prior",
                    "filename": f"maps/{loc}.png",
                }
            )
            (root / "maps").mkdir(parents=True, exist_ok=True)
            (root / f"maps/{loc}.png").write_bytes(
                b"\x89PNG\r\n\x1a\n"
            )  # the devkit only checks it exists
        (root / version).mkdir(parents=True, exist_ok=True)
        for name, table in t.items():
            rng.shuffle(table)
            (root / version / f"{name}.json").write_text(json.dumps(table))
    return root
