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

from placecell.data.headers import RESTORE, decode_pcd, decode_ply
from placecell.errors import ScanError

MIN_POINTS = 64
"""Fewest points a usable scan may have (a real sweep has tens of thousands)."""

RAW_LAYOUTS = {"nuscenes": ("<f4", 5), "kitti": ("<f4", 4), "bin": ("<f4", 4), "oxford": ("<f8", 3)}
"""Headerless formats: (dtype, values per point). nuScenes float32 × 5, KITTI and generic ``.bin``
float32 × 4, PointNetVLAD's Oxford submaps float64 × 3."""

RECORD_BYTES = {fmt: np.dtype(dt).itemsize * n for fmt, (dt, n) in RAW_LAYOUTS.items()}

FORMATS = ("nuscenes", "kitti", "bin", "oxford", "npy", "pcd", "ply")

KITTI_FOV_UP, KITTI_FOV_DOWN, KITTI_BEAMS = 3.0, -25.0, 64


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
            path, "missing file", f"the listing names this scan but it does not exist: {RESTORE}"
        )
    except OSError as exc:
        return ScanError(path, f"unreadable file: {exc.strerror}", "check the file's permissions")
    return _check_size(path, size, fmt, min_points)


def _check_size(path: Path, size: int, fmt: str, min_points: int) -> ScanError | None:
    if size == 0:
        return ScanError(path, "empty file: 0 bytes", f"the scan holds no points: {RESTORE}")
    rec = RECORD_BYTES.get(fmt)
    if rec is None:
        return None
    if size % rec:
        dtype, n = RAW_LAYOUTS[fmt]
        return ScanError(
            path,
            f"truncated: {size} bytes is not a multiple of {rec} "
            f"({np.dtype(dtype).name} × {n} per point)",
            f"the file was cut short or is not a {fmt} scan: {RESTORE}",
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
            path, "missing file", f"the listing names this scan but it does not exist: {RESTORE}"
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
        cols, organized = decode_pcd(path, data)
        points, drop_nonfinite = _from_columns(cols, path), organized
    else:
        points = _from_columns(decode_ply(path, data), path)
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
