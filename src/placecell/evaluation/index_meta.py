"""The database's row table beside a FAISS index: for each vector its token, map, pose and cell.

It is what turns a search result (row numbers) back into places, and it is saved as
``meta.csv`` in an index folder, so a served index needs nothing but its own folder.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from placecell.data.base import ScanRecord
from placecell.errors import DataError
from placecell.places.labels import ClassSpace

META_COLUMNS = ("token", "map", "x", "y", "yaw", "kx", "ky", "m", "class_id")


@dataclass
class IndexMeta:
    """Per database row: identity, pose and cell. ``class_id`` is -1 for a cell outside the class
    space."""

    token: list[str]
    map: list[str]
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    cells: np.ndarray  # (N, 3) int64: kx, ky, m
    class_id: np.ndarray  # (N,) int64
    cell_size: float

    def __len__(self) -> int:
        return len(self.token)

    @classmethod
    def from_records(cls, records: Sequence[ScanRecord], classes: ClassSpace) -> IndexMeta:
        cells = classes.cells_of(records)
        return cls(
            [r.token for r in records],
            [r.map_name for r in records],
            np.array([r.x for r in records], dtype=np.float64),
            np.array([r.y for r in records], dtype=np.float64),
            np.array([r.yaw for r in records], dtype=np.float64),
            cells,
            classes.ids_of_cells(cells),
            classes.cell_size,
        )

    def pose_xy(self, rows: np.ndarray) -> np.ndarray:
        """Exact positions (…, 2) of database rows; NaN for row -1 (padding)."""
        return self._take(np.stack([self.x, self.y], axis=1), rows)

    def cell_xy(self, rows: np.ndarray) -> np.ndarray:
        """Cell centres (…, 2) of database rows, ``((kx + ½) h, (ky + ½) h)`` = φ⁻¹; NaN for
        row -1."""
        return self._take((self.cells[:, :2].astype(np.float64) + 0.5) * self.cell_size, rows)

    def tokens(self, rows: np.ndarray) -> list[list[str]]:
        return [[self.token[i] if i >= 0 else "" for i in row] for row in np.atleast_2d(rows)]

    def _take(self, table: np.ndarray, rows: np.ndarray) -> np.ndarray:
        rows = np.asarray(rows)
        out = np.full(rows.shape + (2,), np.nan)
        ok = rows >= 0
        out[ok] = table[rows[ok]]
        return out

    def write_csv(self, path: Path) -> None:
        with open(path, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(META_COLUMNS)
            for i in range(len(self)):
                kx, ky, m = (int(v) for v in self.cells[i])
                w.writerow(
                    [
                        self.token[i],
                        self.map[i],
                        repr(float(self.x[i])),
                        repr(float(self.y[i])),
                        repr(float(self.yaw[i])),
                        kx,
                        ky,
                        m,
                        int(self.class_id[i]),
                    ]
                )

    @classmethod
    def read_csv(cls, path: Path, cell_size: float) -> IndexMeta:
        with open(path, newline="") as f:
            reader = csv.reader(f)
            header = next(reader, None)
            if header is None or tuple(header) != META_COLUMNS:
                raise DataError(
                    path,
                    f"has columns {header}, expected {list(META_COLUMNS)}",
                    "The index is damaged; rebuild it",
                )
            rows = list(reader)
        col = {name: [r[i] for r in rows] for i, name in enumerate(META_COLUMNS)}
        num = lambda name, dt: np.array(col[name], dtype=dt)  # noqa: E731
        cells = np.stack(
            [num("kx", np.int64), num("ky", np.int64), num("m", np.int64)], axis=1
        ).reshape(-1, 3)
        return cls(
            col["token"],
            col["map"],
            num("x", np.float64),
            num("y", np.float64),
            num("yaw", np.float64),
            cells,
            num("class_id", np.int64),
            cell_size,
        )
