"""Folder adapter: "my own data" in one step — scans plus one CSV of poses.

The folder holds ``.bin`` (float32 x, y, z, intensity), ``.pcd.bin`` (nuScenes float32 × 5),
``.npy``, ``.pcd`` or ``.ply`` scans and a CSV (``poses.csv``, or the only ``*.csv``) with a header:

    file,timestamp,x,y[,z][,yaw][,map]

``file`` is relative to the folder (or absolute); x, y, z in metres, yaw in radians (default 0);
``map`` defaults to the folder's name, and each map is one scene. The timestamp unit follows the
header (``timestamp_s`` / ``timestamp_us``); a plain ``timestamp`` is read as seconds when a value
has a fraction or the median gap between scans is under 1,000, else as microseconds (the choice is
written to ``Dataset.notes``). A bad row is a DataError naming the CSV and the line.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

from placecell.data import points
from placecell.data.base import Dataset, ScanRecord, check_files
from placecell.errors import DataError, ScanError

COLUMNS = ("file", "timestamp", "x", "y", "z", "yaw", "map")
_TIME = ("timestamp", "timestamp_s", "timestamp_us")
_HINT = "the CSV needs a header 'file,timestamp,x,y[,z][,yaw][,map]' and one row per scan"


def _csv_files(root: Path) -> list[Path]:
    try:
        return sorted(p for p in Path(root).iterdir() if p.suffix.lower() == ".csv" and p.is_file())
    except OSError:
        return []


def detect(root: Path) -> bool:
    return bool(_csv_files(root))


def pose_csv(root: Path) -> Path:
    """``poses.csv`` if present, else the folder's only CSV."""
    files = _csv_files(root)
    named = [p for p in files if p.name.lower() == "poses.csv"]
    if named:
        return named[0]
    if len(files) == 1:
        return files[0]
    what = (
        "no CSV file"
        if not files
        else f"{len(files)} CSV files ({', '.join(p.name for p in files)})"
    )
    raise DataError(root, f"{what} and no poses.csv", "name the pose table poses.csv. " + _HINT)


def timestamp_unit(column: str, values: list[float]) -> str:
    """``"s"`` or ``"us"`` for a timestamp column (see the module docstring for the rule)."""
    if column != "timestamp":
        return column.rsplit("_", 1)[1]
    if any(v != math.floor(v) for v in values):
        return "s"
    if values and max(values) >= 1e11:
        return "us"
    ts = sorted(set(values))
    gaps = sorted(b - a for a, b in zip(ts, ts[1:]))
    return "us" if gaps and gaps[len(gaps) // 2] >= 1000 else "s"


def _number(csv_path: Path, line: int, column: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        raise DataError(csv_path, f"line {line}: {column} {text!r} is not a finite number", _HINT)
    return value


def read(root: Path, *, min_points: int = points.MIN_POINTS) -> Dataset:
    """Records from the folder's pose CSV; files that are missing or bad go to problems."""
    root = Path(root)
    csv_path = pose_csv(root)
    default_map = root.resolve().name
    with open(csv_path, newline="", encoding="utf-8-sig") as f:
        rows = list(csv.reader(f))
    if not rows:
        raise DataError(csv_path, "empty CSV", _HINT)
    header = [h.strip().lower() for h in rows[0]]
    unknown = [h for h in header if h not in COLUMNS + _TIME[1:]]
    time_cols = [h for h in header if h in _TIME]
    missing = [c for c in ("file", "x", "y") if c not in header] + (
        [] if time_cols else ["timestamp"]
    )
    if unknown or missing or len(time_cols) > 1 or len(set(header)) < len(header):
        problem = (
            f"unknown column(s) {unknown}"
            if unknown
            else f"missing column(s) {missing}"
            if missing
            else "a column appears twice"
        )
        raise DataError(csv_path, f"line 1: {problem} in header {rows[0]}", _HINT)
    col = {h: i for i, h in enumerate(header)}
    tcol = time_cols[0]
    parsed, seen = [], {}
    for line, row in enumerate(rows[1:], 2):
        if not any(cell.strip() for cell in row):
            continue
        if len(row) != len(header):
            raise DataError(
                csv_path, f"line {line}: {len(row)} fields, the header has {len(header)}", _HINT
            )
        name = row[col["file"]].strip()
        if not name:
            raise DataError(csv_path, f"line {line}: empty file name", _HINT)
        if name in seen:
            raise DataError(
                csv_path,
                f"line {line}: {name} is listed twice (first on line {seen[name]})",
                "keep one row per scan",
            )
        seen[name] = line
        path = Path(name) if Path(name).is_absolute() else root / name
        try:
            fmt = points.format_for_path(path)
        except ScanError as exc:
            raise DataError(csv_path, f"line {line}: {exc.problem}", exc.hint) from None
        vals = {
            c: _number(csv_path, line, c, row[col[c]])
            for c in ("x", "y", "z", "yaw", tcol)
            if c in col
        }
        map_name = row[col["map"]].strip() if "map" in col else ""
        parsed.append((name, path, fmt, vals, map_name or default_map))
    if not parsed:
        raise DataError(csv_path, "the CSV lists no scans", _HINT)
    unit = timestamp_unit(tcol, [p[3][tcol] for p in parsed])
    scale = 1e6 if unit == "s" else 1.0
    records = [
        ScanRecord(
            token=name,
            map_name=m,
            scene=m,
            timestamp=int(round(v[tcol] * scale)),
            x=v["x"],
            y=v["y"],
            yaw=v.get("yaw", 0.0),
            path=path,
            log=m,
            split="all",
            fmt=fmt,
            translation=(v["x"], v["y"], v.get("z", 0.0)),
            rotation=(math.cos(v.get("yaw", 0.0) / 2), 0.0, 0.0, math.sin(v.get("yaw", 0.0) / 2)),
        )
        for name, path, fmt, v, m in parsed
    ]
    records.sort(key=lambda r: (r.map_name, r.timestamp, r.token))
    note = (
        f"{csv_path.name}: column '{tcol}' read as {'seconds' if unit == 's' else 'microseconds'}"
    )
    return Dataset(
        name=default_map,
        root=root,
        records=records,
        problems=check_files(records, min_points),
        kind="folder",
        notes=[note],
        min_points=min_points,
    )
