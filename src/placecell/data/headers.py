"""The two point-cloud formats with a header, PCD v0.7 and PLY, parsed into named columns.

Each parser reads its header, checks that the data the header promises is there, and returns
x, y, z plus the first intensity and ring field it recognises (:func:`pick_columns`) as an
(N, 3..5) float64 array; :mod:`placecell.data.points` applies the intensity and ring rules and
the validation every format shares.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from placecell.errors import ScanError

RESTORE = "restore it from the original download (re-extract the archive), or fix the path"
"""The fix for a missing or cut-short scan, shared by every format's errors."""
_INTENSITY = ("intensity", "i", "reflectance", "remission", "scalar_intensity")
_RING = ("ring", "scalar_ring", "laser_id", "beam")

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


def decode_pcd(path: Path, data: bytes) -> tuple[np.ndarray, bool]:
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
                f"the file was cut short: {RESTORE}",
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
                f"the file was cut short: {RESTORE}",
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
    return pick_columns(table, path), height > 1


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


def decode_ply(path: Path, data: bytes) -> np.ndarray:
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
                f"the file was cut short: {RESTORE}",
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
                f"the file was cut short: {RESTORE}",
            )
        rows = np.frombuffer(data, dtype=dtype, count=npts, offset=pos)
        table = {n: rows[n].astype(np.float64) for n in names}
    else:
        raise ScanError(
            path,
            f"PLY format '{fmt}' is not supported",
            "use ascii, binary_little_endian or binary_big_endian",
        )
    return pick_columns(table, path)


def pick_columns(table: dict[str, np.ndarray], path: Path) -> np.ndarray:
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
