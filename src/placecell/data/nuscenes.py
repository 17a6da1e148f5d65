"""nuScenes adapter: LIDAR_TOP keyframes of every version folder, straight from the JSON tables.

A keyframe is a ``sample_data`` record whose calibrated_sensor → sensor has channel ``LIDAR_TOP``
and ``is_key_frame`` true. Real tables also hold every camera, radar and non-keyframe sweep, with
random tokens and scenes in no particular order, so nothing here assumes order or content.
Pose: the record's ``ego_pose``. Map: sample → scene → log.location.

Speed: plain :mod:`json`, each table read once in one pass that keeps only the records needed
(set look-ups), so the 2.6 M ``sample_data`` and ``ego_pose`` records of v1.0-trainval never all
live as Python objects: memory is about one table's text plus the keyframes.

>>> ds = read(Path("/data/sets/nuscenes"))  # doctest: +SKIP
>>> ds.records[0].map_name                   # doctest: +SKIP
'boston-seaport'
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from placecell.data import points
from placecell.data.base import Dataset, ScanRecord, check_files
from placecell.errors import DataError

CHANNEL = "LIDAR_TOP"
TABLES = ("sensor", "calibrated_sensor", "sample_data", "ego_pose", "sample", "scene", "log")
_REEXTRACT = "re-extract the metadata archive (e.g. v1.0-trainval_meta.tgz) into the dataroot"


def version_folders(root: Path) -> list[str]:
    """Names of the subfolders of ``root`` that hold nuScenes tables (``sample_data.json``)."""
    try:
        return sorted(p.name for p in Path(root).iterdir() if (p / "sample_data.json").is_file())
    except OSError:
        return []


def detect(root: Path) -> bool:
    return bool(version_folders(root))


def split_of(version: str) -> str:
    """``"test"`` for a version folder whose name contains "test", else ``"trainval"``."""
    return "test" if "test" in version.lower() else "trainval"


def yaw_of(rotation: Sequence[float]) -> float:
    """Heading of a w, x, y, z quaternion: angle of the rotated x axis in the x-y plane."""
    w, x, y, z = rotation
    return math.atan2(2.0 * (w * z + x * y), w * w + x * x - y * y - z * z)


_WS = re.compile(r"[ \t\n\r]*")


def iter_table(folder: Path, name: str) -> Iterator[dict[str, Any]]:
    """Records of one table, decoded one at a time so that only the ones kept stay in memory.

    Plain :mod:`json` (``raw_decode`` per record, as fast as one ``json.load``); a missing or broken
    file is a DataError that names it, with the line and column of a syntax error.
    """
    path = folder / f"{name}.json"
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read()
    except FileNotFoundError:
        raise DataError(
            path,
            f"missing table '{name}.json'",
            f"a nuScenes version folder needs {', '.join(t + '.json' for t in TABLES)}: "
            + _REEXTRACT,
        ) from None
    except UnicodeDecodeError:
        raise DataError(path, "not a UTF-8 JSON file", _REEXTRACT) from None
    decode, ws = json.JSONDecoder().raw_decode, _WS.match
    pos = ws(text).end()
    try:
        if text[pos : pos + 1] != "[":
            found = type(json.loads(text)).__name__  # raises for text that is not JSON at all
            raise DataError(path, f"expected a JSON list of records, found a {found}", _REEXTRACT)
        pos = ws(text, pos + 1).end()
        if text[pos : pos + 1] != "]":
            while True:
                record, pos = decode(text, pos)
                yield record
                pos = ws(text, pos).end()
                if text[pos : pos + 1] == "]":
                    break
                if text[pos : pos + 1] != ",":
                    raise json.JSONDecodeError("Expecting ',' delimiter", text, pos)
                pos = ws(text, pos + 1).end()
        end = ws(text, pos + 1).end()
        if end != len(text):
            raise json.JSONDecodeError("Extra data", text, end)
    except json.JSONDecodeError as exc:
        raise DataError(
            path,
            f"not valid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}",
            "the file is damaged or was cut short: " + _REEXTRACT,
        ) from None


@contextmanager
def _fields(path: Path) -> Iterator[None]:
    """Turn a record without an expected field into a DataError naming the table."""
    try:
        yield
    except KeyError as exc:
        raise DataError(path, f"a record lacks the field {exc.args[0]!r}", _REEXTRACT) from None
    except (TypeError, AttributeError, ValueError):
        raise DataError(
            path, "records are not JSON objects with the nuScenes fields", _REEXTRACT
        ) from None


def _dangling(folder: Path, table: str, token: str, ref: str, target: str) -> DataError:
    return DataError(
        folder / f"{table}.json",
        f"record {token} references {ref} that is not in {target}.json",
        "the tables come from different versions or are damaged: " + _REEXTRACT,
    )


def read_version(
    root: Path, version: str, sweeps: bool = False
) -> tuple[list[ScanRecord], dict[str, list[ScanRecord]]]:
    """LIDAR_TOP keyframe records of one version folder, in table order, and with ``sweeps`` the
    non-keyframe sweeps of each keyframe (keyed by its token, in time order).

    A sweep belongs to the keyframe of its ``sample_token``: in nuScenes that is the keyframe
    that follows it, so a keyframe's sweeps all lie between it and the scene's keyframe before it.
    """
    folder = root / version
    with _fields(folder / "sensor.json"):
        lidar = {s["token"] for s in iter_table(folder, "sensor") if s["channel"] == CHANNEL}
    if not lidar:
        raise DataError(
            folder / "sensor.json",
            f"no sensor with channel {CHANNEL}",
            "this reader needs the nuScenes top LiDAR: " + _REEXTRACT,
        )
    with _fields(folder / "calibrated_sensor.json"):
        calib = {
            c["token"]
            for c in iter_table(folder, "calibrated_sensor")
            if c["sensor_token"] in lidar
        }
    with _fields(folder / "sample_data.json"):
        rows = [
            sd
            for sd in iter_table(folder, "sample_data")
            if (sweeps or sd["is_key_frame"]) and sd["calibrated_sensor_token"] in calib
        ]
        needed = {sd["ego_pose_token"] for sd in rows}
    with _fields(folder / "ego_pose.json"):
        poses = {e["token"]: e for e in iter_table(folder, "ego_pose") if e["token"] in needed}
    with _fields(folder / "sample.json"):
        sample_scene = {s["token"]: s["scene_token"] for s in iter_table(folder, "sample")}
    with _fields(folder / "scene.json"):
        scenes = {s["token"]: (s["name"], s["log_token"]) for s in iter_table(folder, "scene")}
    with _fields(folder / "log.json"):
        logs = {
            g["token"]: (g["location"], g.get("logfile") or g["token"])
            for g in iter_table(folder, "log")
        }
    split = split_of(version)
    records: list[ScanRecord] = []
    key_of_sample: dict[str, str] = {}
    others: list[tuple[str, ScanRecord]] = []
    with _fields(folder / "sample_data.json"):
        for sd in rows:
            token = sd["token"]
            pose = poses.get(sd["ego_pose_token"])
            if pose is None:
                raise _dangling(
                    folder, "sample_data", token, f"ego_pose {sd['ego_pose_token']}", "ego_pose"
                )
            scene_token = sample_scene.get(sd["sample_token"])
            if scene_token is None:
                raise _dangling(
                    folder, "sample_data", token, f"sample {sd['sample_token']}", "sample"
                )
            scene = scenes.get(scene_token)
            if scene is None:
                raise _dangling(
                    folder, "sample", sd["sample_token"], f"scene {scene_token}", "scene"
                )
            log = logs.get(scene[1])
            if log is None:
                raise _dangling(folder, "scene", scene_token, f"log {scene[1]}", "log")
            t, q = pose["translation"], pose["rotation"]
            record = ScanRecord(
                token=token,
                map_name=log[0],
                scene=scene[0],
                timestamp=int(sd["timestamp"]),
                x=float(t[0]),
                y=float(t[1]),
                yaw=yaw_of(q),
                path=root / sd["filename"],
                log=log[1],
                split=split,
                fmt="nuscenes",
                translation=(float(t[0]), float(t[1]), float(t[2])),
                rotation=(float(q[0]), float(q[1]), float(q[2]), float(q[3])),
            )
            if sd["is_key_frame"]:
                records.append(record)
                key_of_sample[sd["sample_token"]] = token
            else:
                others.append((sd["sample_token"], record))
    by_key: dict[str, list[ScanRecord]] = {}
    for sample, record in others:
        key = key_of_sample.get(sample)
        if key is not None:  # a sweep whose sample has no LIDAR_TOP keyframe has no place
            by_key.setdefault(key, []).append(record)
    for group in by_key.values():
        group.sort(key=lambda r: (r.timestamp, r.token))
    return records, by_key


def read(
    root: Path,
    versions: Sequence[str] | None = None,
    *,
    min_points: int = points.MIN_POINTS,
    sweeps: bool = False,
) -> Dataset:
    """All LIDAR_TOP keyframes of ``versions`` (default: every version folder), sorted by
    (map, time); with ``sweeps`` also the 20 Hz sweeps of each keyframe (``Dataset.sweeps``)."""
    root = Path(root)
    available = version_folders(root)
    if isinstance(versions, str):
        versions = [versions]
    if versions is None:
        versions = available
        if not versions:
            raise DataError(
                root,
                "no nuScenes version folder here (a subfolder holding sample_data.json)",
                "pass the dataroot that holds v1.0-trainval/ (or v1.0-mini/, v1.0-test/) "
                "and samples/",
            )
    for v in versions:
        if not (root / v).is_dir():
            raise DataError(
                root / v,
                "version folder does not exist",
                f"version folders here: {', '.join(available) or 'none'}",
            )
    records: list[ScanRecord] = []
    notes: list[str] = []
    seen: set[str] = set()
    by_key: dict[str, list[ScanRecord]] = {}
    for v in versions:
        fresh, fresh_sweeps = read_version(root, v, sweeps)
        for key, group in fresh_sweeps.items():
            by_key.setdefault(key, group)
        kept = [r for r in fresh if r.token not in seen]
        if len(kept) < len(fresh):
            notes.append(
                f"{v}: {len(fresh) - len(kept)} keyframes already listed from an earlier version "
                "folder (e.g. v1.0-mini inside v1.0-trainval), listed once"
            )
        seen.update(r.token for r in kept)
        records.extend(kept)
    records.sort(key=lambda r: (r.map_name, r.timestamp, r.token))
    return Dataset(
        name=root.resolve().name,
        root=root,
        records=records,
        problems=check_files(records, min_points),
        kind="nuscenes",
        notes=notes,
        min_points=min_points,
        sweeps=by_key,
        sweep_problems=check_files([r for g in by_key.values() for r in g], min_points),
    )
