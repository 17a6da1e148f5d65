"""Point-cloud decoders: every scan format becomes one
(N, 5) float32 array x, y, z, intensity, ring.

All validation lives here, so every adapter reports bad scans the same way (a
:class:`~placecell.data.base.ScanError` that names the file, says what is wrong and what to do).

Formats: ``nuscenes`` (``.pcd.bin``, float32 × 5), ``kitti`` (float32 × 4, HDL-64E), ``bin``
(generic float32 × 4), ``oxford`` (PointNetVLAD submaps, float64 × 3), ``npy``, ``pcd``, ``ply``.

Choices (documented because the sources disagree):

- **intensity** is 0–255. KITTI reflectance (0–1) is multiplied by 255. For the generic formats
  (``.bin``, ``.npy``, ``.pcd``, ``.ply``) a scan whose intensities all lie in [0, 1] is scaled
  by 255 too; a missing intensity is 0.
- **ring** is the beam index rising with elevation (ring 0 = lowest beam, as in nuScenes files).
  KITTI files have none: it is derived from elevation with the usual HDL-64E range-image rule
  (RangeNet++ / OverlapTransformer: +3° to −25° in 64 equal bins), an approximation of the laser
  id. Generic formats without a ring field get −1 (unknown).
- **non-finite values** (NaN / inf) mean a damaged scan: :func:`load_points` raises. The one
  exception is an *organized* PCD (``HEIGHT`` > 1), where PCL writes NaN for "no return" by
  convention; those points are dropped, as PCL and Open3D readers do.
- a scan with fewer than ``min_points`` points (default :data:`MIN_POINTS`) is refused.

>>> import numpy as np, tempfile, pathlib
>>> p = pathlib.Path(tempfile.mkdtemp()) / "a.pcd.bin"
>>> np.random.default_rng(0).normal(size=(100, 5)).astype(np.float32).tofile(p)
>>> load_points(p, "nuscenes").shape
(100, 5)
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np

from placecell.errors import ScanError

MIN_POINTS = 64
"""Fewest points a usable scan may have (a real sweep has tens of thousands)."""

RAW_LAYOUTS = {"nuscenes": ("<f4", 5), "kitti": ("<f4", 4), "bin": ("<f4", 4), "oxford": ("<f8", 3)}
"""Headerless formats: (dtype, values per point). nuScenes float32 × 5, KITTI and generic ``.bin``
float32 × 4, PointNetVLAD's Oxford submaps float64 × 3."""

RECORD_BYTES = {fmt: np.dtype(dt).itemsize * n for fmt, (dt, n) in RAW_LAYOUTS.items()}

FORMATS = ("nuscenes", "kitti", "bin", "oxford", "npy", "pcd", "ply")

KITTI_FOV_UP, KITTI_FOV_DOWN, KITTI_BEAMS = 3.0, -25.0, 64

_RESTORE = "restore it from the original download (re-extract the archive), or fix the path"
_INTENSITY = ("intensity", "i", "reflectance", "remission", "scalar_intensity")
_RING = ("ring", "scalar_ring", "laser_id", "beam")


def format_for_path(path: Path) -> str:
    """The decoder name for a file of a generic folder, from its suffix
    (``.pcd.bin`` is nuScenes)."""
    name = path.name.lower()
    if name.endswith(".pcd.bin"):
        return "nuscenes"
    suffix = path.suffix.lower().lstrip(".")
    if suffix not in ("bin", "npy", "pcd", "ply"):
        raise ScanError(
            path,
            f"unknown scan format '.{suffix}'",
            "use .bin (float32 x,y,z,intensity), .pcd.bin (float32 ×5), .npy, .pcd or .ply",
        )
    return suffix


def check_file(path: Path, fmt: str, min_points: int = MIN_POINTS) -> ScanError | None:
    """Cheap listing-time check with one ``os.stat``: missing, empty, truncated, too few points."""
    try:
        size = os.stat(path).st_size
    except FileNotFoundError:
        return ScanError(
            path, "missing file", f"the listing names this scan but it does not exist: {_RESTORE}"
        )
    except OSError as exc:
        return ScanError(path, f"unreadable file: {exc.strerror}", "check the file's permissions")
    return _check_size(path, size, fmt, min_points)


def _check_size(path: Path, size: int, fmt: str, min_points: int) -> ScanError | None:
    if size == 0:
        return ScanError(path, "empty file: 0 bytes", f"the scan holds no points: {_RESTORE}")
    rec = RECORD_BYTES.get(fmt)
    if rec is None:
        return None
    if size % rec:
        dtype, n = RAW_LAYOUTS[fmt]
        return ScanError(
            path,
            f"truncated: {size} bytes is not a multiple of {rec} "
            f"({np.dtype(dtype).name} × {n} per point)",
            f"the file was cut short or is not a {fmt} scan: {_RESTORE}",
        )
    if size // rec < min_points:
        return _too_few(path, size // rec, min_points)
    return None


def _too_few(path: Path, n: int, min_points: int) -> ScanError:
    return ScanError(
        path,
        f"too few points: {n} < {min_points}",
        "the sweep is almost empty (sensor fault or a cropped file): leave it out or re-export it",
    )


def load_points(path: Path, fmt: str, min_points: int = MIN_POINTS) -> np.ndarray:
    """Decode one scan to (N, 5) float32 x, y, z, intensity, ring;
    raise ScanError when it is unusable."""
    path = Path(path)
    if fmt not in FORMATS:
        raise ValueError(f"unknown scan format {fmt!r}; one of {FORMATS}")
    try:
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            problem = _check_size(path, size, fmt, 0)
            if problem is not None:
                raise problem
            data = f.read()
    except FileNotFoundError:
        raise ScanError(
            path, "missing file", f"the listing names this scan but it does not exist: {_RESTORE}"
        ) from None
    except IsADirectoryError:
        raise ScanError(
            path, "not a file but a folder", "point the listing at the scan file itself"
        ) from None
    except PermissionError as exc:
        raise ScanError(
            path, f"unreadable file: {exc.strerror}", "check the file's permissions"
        ) from None
    return decode_points(data, fmt, path, min_points)


def decode_points(
    data: bytes, fmt: str, source: Path | str = "<bytes>", min_points: int = MIN_POINTS
) -> np.ndarray:
    """The bytes of one scan in ``fmt`` → (N, 5) float32, as :func:`load_points` (which reads the
    file and calls this); ``source`` names the scan in errors (a path, or a request)."""
    path = Path(source)
    if fmt not in FORMATS:
        raise ValueError(f"unknown scan format {fmt!r}; one of {FORMATS}")
    problem = _check_size(path, len(data), fmt, 0)
    if problem is not None:
        raise problem
    drop_nonfinite = False
    if fmt in RAW_LAYOUTS:
        dtype, n = RAW_LAYOUTS[fmt]
        raw = np.frombuffer(data, dtype=dtype).reshape(-1, n).copy()
    if fmt == "nuscenes":
        points = raw
    elif fmt == "kitti":
        points = _from_columns(raw, path, intensity_scale=255.0, derive_ring=True)
    elif fmt in ("bin", "oxford"):
        points = _from_columns(raw, path)
    elif fmt == "npy":
        points = _from_columns(_decode_npy(path, data), path)
    elif fmt == "pcd":
        cols, organized = _decode_pcd(path, data)
        points, drop_nonfinite = _from_columns(cols, path), organized
    else:
        points = _from_columns(_decode_ply(path, data), path)
    return _validate(points, path, min_points, drop_nonfinite)


def _validate(points: np.ndarray, path: Path, min_points: int, drop_nonfinite: bool) -> np.ndarray:
    """The one place that decides whether decoded points are usable."""
    if not np.isfinite(points).all():  # one flat pass; rows only when something is wrong
        finite = np.isfinite(points).all(axis=1)
        if drop_nonfinite:
            points = points[finite]
        else:
            bad = int((~finite).sum())
            raise ScanError(
                path,
                f"non-finite values: {bad} of {len(points)} points hold NaN or inf",
                "the scan is damaged: re-export it, or drop those points "
                "(points[np.isfinite(points).all(1)]) and save it again",
            )
    if len(points) < min_points:
        raise _too_few(path, len(points), min_points)
    return np.ascontiguousarray(points, dtype=np.float32)


def _from_columns(
    cols: np.ndarray, path: Path, intensity_scale: float | None = None, derive_ring: bool = False
) -> np.ndarray:
    """(N, 3..5) x, y, z[, intensity][, ring] →
    (N, 5) with the module's intensity and ring rules."""
    n, c = cols.shape
    if not 3 <= c <= 5:
        raise ScanError(
            path,
            f"{c} columns per point, expected 3 to 5 (x, y, z[, intensity][, ring])",
            "save the scan as an N×3, N×4 or N×5 array",
        )
    out = np.zeros((n, 5), dtype=np.float32)
    out[:, :c] = cols
    if c >= 4:
        if intensity_scale is None:
            it = out[:, 3]
            intensity_scale = 255.0 if n and np.nanmin(it) >= 0.0 and np.nanmax(it) <= 1.0 else 1.0
        out[:, 3] *= intensity_scale
    if c < 5:
        out[:, 4] = kitti_ring(out[:, :3]) if derive_ring else -1.0
    return out


def kitti_ring(xyz: np.ndarray) -> np.ndarray:
    """Approximate HDL-64E beam index from elevation (range-image rule, 0 = lowest beam)."""
    elev = np.degrees(np.arctan2(xyz[:, 2], np.hypot(xyz[:, 0], xyz[:, 1])))
    ring = np.floor((elev - KITTI_FOV_DOWN) / (KITTI_FOV_UP - KITTI_FOV_DOWN) * KITTI_BEAMS)
    return np.clip(ring, 0, KITTI_BEAMS - 1).astype(np.float32)


def _decode_npy(path: Path, data: bytes) -> np.ndarray:
    try:
        arr = np.load(io.BytesIO(data), allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise ScanError(
            path,
            f"not a readable .npy array ({exc})",
            "the file is damaged or truncated: save it again with np.save",
        ) from None
    if arr.ndim != 2 or not np.issubdtype(arr.dtype, np.number):
        raise ScanError(
            path,
            f"array of shape {arr.shape} and dtype {arr.dtype}, expected a numeric N×3..5 array",
            "save the points as np.save(path, points) with points of shape (N, 3..5)",
        )
    return arr


_PCD_TYPES = {
    ("F", 4): "f4",
    ("F", 8): "f8",
    ("I", 1): "i1",
    ("I", 2): "i2",
    ("I", 4): "i4",
    ("I", 8): "i8",
    ("U", 1): "u1",
    ("U", 2): "u2",
    ("U", 4): "u4",
    ("U", 8): "u8",
}


def _decode_pcd(path: Path, data: bytes) -> tuple[np.ndarray, bool]:
    """PCD v0.7 (ASCII or binary) → (N, 3..5) columns and whether the cloud is organized."""
    header: dict[str, list[str]] = {}
    pos = 0
    while "DATA" not in header:
        end = data.find(b"\n", pos)
        if end < 0:
            raise ScanError(
                path, "PCD header has no DATA line", "the file is truncated or not a PCD file"
            )
        line = data[pos:end].decode("ascii", "replace").strip()
        pos = end + 1
        if line and not line.startswith("#"):
            key, *vals = line.split()
            header[key.upper()] = vals
    fields = [f.lower() for f in header.get("FIELDS", [])]
    sizes = [int(s) for s in header.get("SIZE", [])]
    types = [t.upper() for t in header.get("TYPE", [])]
    counts = [int(c) for c in header.get("COUNT", ["1"] * len(fields))]
    if not fields or not (len(fields) == len(sizes) == len(types) == len(counts)):
        raise ScanError(
            path,
            "PCD header with inconsistent FIELDS/SIZE/TYPE/COUNT",
            "re-save the cloud with PCL or Open3D",
        )
    height = int(header.get("HEIGHT", ["1"])[0])
    npts = int(header.get("POINTS", [int(header.get("WIDTH", ["0"])[0]) * height])[0])
    mode = header["DATA"][0].lower() if header["DATA"] else ""
    try:
        dtype = np.dtype(
            [
                (f"c{k}", "<" + _PCD_TYPES[(t, s)], (c,) if c > 1 else ())
                for k, (s, t, c) in enumerate(zip(sizes, types, counts))
            ]
        )
    except KeyError:
        raise ScanError(
            path,
            f"PCD field types {list(zip(types, sizes))} not understood",
            "use F (float) or I/U (integer) fields of 1, 2, 4 or 8 bytes",
        ) from None
    if mode == "binary":
        need = npts * dtype.itemsize
        if len(data) - pos < need:
            raise ScanError(
                path,
                f"truncated: {len(data) - pos} data bytes, header promises {need}",
                f"the file was cut short: {_RESTORE}",
            )
        rows = np.frombuffer(data, dtype=dtype, count=npts, offset=pos)
        table = {
            f: rows[f"c{k}"].astype(np.float64) for k, f in enumerate(fields) if counts[k] == 1
        }
    elif mode == "ascii":
        ncols = sum(counts)
        try:
            vals = np.array(data[pos:].split(), dtype=np.float64)
        except ValueError:
            raise ScanError(
                path,
                "PCD ascii data holds a value that is not a number",
                "fix or re-export the file",
            ) from None
        if vals.size != npts * ncols:
            raise ScanError(
                path,
                f"truncated: {vals.size} values, header promises {npts} points × {ncols}",
                f"the file was cut short: {_RESTORE}",
            )
        vals = vals.reshape(npts, ncols)
        starts = np.cumsum([0] + counts[:-1])
        table = {f: vals[:, s] for f, s in zip(fields, starts)}
    else:
        raise ScanError(
            path,
            f"PCD DATA '{mode}' is not supported (only ascii and binary)",
            "convert it: pcl_convert_pcd_ascii_binary in.pcd out.pcd 1",
        )
    return _pick_columns(table, path), height > 1


_PLY_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}


def _decode_ply(path: Path, data: bytes) -> np.ndarray:
    """PLY (ascii, binary_little_endian, binary_big_endian) vertex element → (N, 3..5) columns."""
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise ScanError(
            path, "not a PLY file (no 'ply' magic or no end_header)", "re-export the cloud as PLY"
        )
    lines = data[:end].decode("ascii", "replace").splitlines()
    pos = data.index(b"\n", end) + 1
    fmt, elements = "", []  # elements: [name, count, [(prop, type)]]
    for line in lines[1:]:
        parts = line.split()
        if not parts or parts[0] in ("comment", "obj_info"):
            continue
        if parts[0] == "format":
            fmt = parts[1]
        elif parts[0] == "element":
            elements.append([parts[1], int(parts[2]), []])
        elif parts[0] == "property" and elements:
            if parts[1] == "list":
                elements[-1][2].append(("list", ""))
            else:
                elements[-1][2].append((parts[2], parts[1]))
    if not elements or elements[0][0] != "vertex":
        raise ScanError(
            path, "PLY without a leading 'vertex' element", "export the points as the first element"
        )
    _, npts, props = elements[0]
    if any(t == "" for _, t in props) or any(t not in _PLY_TYPES for _, t in props):
        raise ScanError(
            path,
            f"PLY vertex properties {props} include list or unknown types",
            "export plain scalar vertex properties (float x, y, z, intensity)",
        )
    names = [p for p, _ in props]
    if fmt == "ascii":
        rows = data[pos:].split(b"\n")
        if len(rows) < npts or (npts and len(rows[npts - 1].split()) < len(names)):
            raise ScanError(
                path,
                f"truncated: fewer than the {npts} vertex rows the header promises",
                f"the file was cut short: {_RESTORE}",
            )
        try:
            vals = np.array(b" ".join(rows[:npts]).split(), dtype=np.float64)
        except ValueError:
            raise ScanError(
                path,
                "PLY ascii vertex data holds a value that is not a number",
                "fix or re-export the file",
            ) from None
        if vals.size != npts * len(names):
            raise ScanError(
                path, f"PLY ascii rows do not all hold {len(names)} values", "re-export the file"
            )
        vals = vals.reshape(npts, len(names))
        table = {n: vals[:, i] for i, n in enumerate(names)}
    elif fmt in ("binary_little_endian", "binary_big_endian"):
        order = "<" if fmt == "binary_little_endian" else ">"
        dtype = np.dtype([(n, order + _PLY_TYPES[t]) for n, t in props])
        if len(data) - pos < npts * dtype.itemsize:
            raise ScanError(
                path,
                f"truncated: {len(data) - pos} data bytes, header promises {npts * dtype.itemsize}",
                f"the file was cut short: {_RESTORE}",
            )
        rows = np.frombuffer(data, dtype=dtype, count=npts, offset=pos)
        table = {n: rows[n].astype(np.float64) for n in names}
    else:
        raise ScanError(
            path,
            f"PLY format '{fmt}' is not supported",
            "use ascii, binary_little_endian or binary_big_endian",
        )
    return _pick_columns(table, path)


def _pick_columns(table: dict[str, np.ndarray], path: Path) -> np.ndarray:
    """x, y, z and the first intensity / ring alias present → (N, 3..5);
    ring only after intensity."""
    if not all(k in table for k in "xyz"):
        raise ScanError(
            path, f"fields {sorted(table)} lack x, y or z", "export the cloud with x, y, z fields"
        )
    cols = [table["x"], table["y"], table["z"]]
    intensity = next((table[k] for k in _INTENSITY if k in table), None)
    ring = next((table[k] for k in _RING if k in table), None)
    if intensity is not None or ring is not None:
        cols.append(intensity if intensity is not None else np.zeros_like(cols[0]))
    if ring is not None:
        cols.append(ring)
    return np.stack(cols, axis=1)
