"""Grid cells and class ids: the paper's labelling rule φ and its inverse.

A scan at map-frame ``(x, y)`` on map ``m`` lies in cell ``(kx, ky, m)`` with ``kx = floor(x / h)``,
``ky = floor(y / h)``; map ids are the positions of the map names in their sorted list. The class
id of a cell is its rank in the lexicographic order of all distinct cells of the *training* scans
(the paper, section 3.2.2), so the ids are contiguous ``0 .. C-1`` and φ⁻¹ is a table lookup.

Lookups pack ``(kx, ky, m)`` into one int64 key whose numeric order is the lexicographic order, so
φ is a single :func:`numpy.searchsorted` over the sorted key table: fast for 10⁷ classes.

Example::

    >>> from pathlib import Path
    >>> from placecell.data.base import ScanRecord
    >>> recs = [ScanRecord("a", "town", "s0", 0, 0.5, 2.2, 0.0, Path("a.bin")),
    ...         ScanRecord("b", "town", "s0", 1, -0.5, 2.9, 0.0, Path("b.bin"))]
    >>> space = ClassSpace.from_records(recs)
    >>> space.cells.tolist(), space.class_ids(recs).tolist(), space.centre([0]).tolist()
    ([[-1, 2, 0], [0, 2, 0]], [1, 0], [[-0.5, 2.5]])
"""

from __future__ import annotations

import base64
import hashlib
from collections.abc import Sequence
from typing import Any

import numpy as np

from placecell.data.base import ScanRecord

_KEY_LIMIT = 2**62


def map_index(names: Sequence[str], map_names: Sequence[str]) -> np.ndarray:
    """Map id of each name in ``names`` (position in ``map_names``), -1 for an unknown map."""
    lookup = {name: i for i, name in enumerate(map_names)}
    return np.fromiter((lookup.get(n, -1) for n in names), dtype=np.int64, count=len(names))


def cells_from_xy(
    x: np.ndarray, y: np.ndarray, map_ids: np.ndarray, cell_size: float
) -> np.ndarray:
    """Cells ``(kx, ky, m)`` of positions: ``kx = floor(x / h)``, ``ky = floor(y / h)``;
    (N, 3) int64."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    out = np.empty((x.shape[0], 3), dtype=np.int64)
    out[:, 0] = np.floor(x / cell_size)
    out[:, 1] = np.floor(y / cell_size)
    out[:, 2] = map_ids
    return out


class ClassSpace:
    """The set of training cells in lexicographic order; row ``i`` of :attr:`cells` is class ``i``.

    Built with :meth:`from_records` from the training scans only, so validation and test scans
    in cells never trained on get class id -1.
    """

    def __init__(self, cell_size: float, map_names: Sequence[str], cells: np.ndarray) -> None:
        if not cell_size > 0:
            raise ValueError(f"cell size must be positive, got {cell_size!r}")
        self.cell_size = float(cell_size)
        self.map_names = list(map_names)
        if self.map_names != sorted(set(self.map_names)):
            raise ValueError(f"map names must be sorted and distinct, got {self.map_names}")
        cells = np.ascontiguousarray(cells, dtype=np.int64).reshape(-1, 3)
        if len(cells) and (cells[:, 2].min() < 0 or cells[:, 2].max() >= len(self.map_names)):
            raise ValueError(f"cell map ids must lie in 0..{len(self.map_names) - 1}")
        self.cells = cells
        lo = cells[:, :2].min(axis=0) if len(cells) else np.zeros(2, dtype=np.int64)
        hi = cells[:, :2].max(axis=0) if len(cells) else np.zeros(2, dtype=np.int64)
        self._lo, self._hi = lo, hi
        self._ny = int(hi[1] - lo[1]) + 1
        self._nm = max(len(self.map_names), 1)
        if (
            int(hi[0] - lo[0]) + 3
        ) * self._ny * self._nm >= _KEY_LIMIT:  # margin for neighbour shifts
            raise ValueError(
                "cell coordinates span too far to pack into int64 keys; use a larger cell size"
            )
        self._keys = self._pack(cells)
        if len(self._keys) > 1 and not np.all(np.diff(self._keys) > 0):
            raise ValueError("cells must be distinct and sorted lexicographically by (kx, ky, m)")

    @classmethod
    def from_records(
        cls,
        records: Sequence[ScanRecord],
        cell_size: float = 1.0,
        map_names: Sequence[str] | None = None,
    ) -> ClassSpace:
        """Class space of the distinct cells of ``records`` (the training scans).

        ``map_names`` fixes the map ids (pass every map of the dataset so that ids do not depend
        on which maps have training scans); it defaults to the sorted maps of ``records``.
        """
        present = {r.map_name for r in records}
        names = sorted(set(map_names)) if map_names is not None else sorted(present)
        missing = present - set(names)
        if missing:
            raise ValueError(
                f"records name maps {sorted(missing)} that are not in map_names {names}"
            )
        ids = map_index([r.map_name for r in records], names)
        cells = cells_from_xy(_xs(records), _ys(records), ids, cell_size)
        cells = np.unique(cells, axis=0)  # lexicographic row order, exactly φ's order
        return cls(cell_size, names, cells)

    @property
    def num_classes(self) -> int:
        """C, the number of classes."""
        return int(self.cells.shape[0])

    def __len__(self) -> int:
        return self.num_classes

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ClassSpace):
            return NotImplemented
        return (
            self.cell_size == other.cell_size
            and self.map_names == other.map_names
            and np.array_equal(self.cells, other.cells)
        )

    def __repr__(self) -> str:
        return (
            f"ClassSpace(classes={self.num_classes}, cell_size={self.cell_size}, "
            f"maps={self.map_names})"
        )

    # φ and φ⁻¹ -------------------------------------------------------------------------------
    def cells_of(self, records: Sequence[ScanRecord]) -> np.ndarray:
        """Cells (N, 3) int64 of the records; ``m`` is -1 for a map this space does not know."""
        ids = map_index([r.map_name for r in records], self.map_names)
        return cells_from_xy(_xs(records), _ys(records), ids, self.cell_size)

    def class_ids(self, records: Sequence[ScanRecord]) -> np.ndarray:
        """φ of each record's cell, (N,) int64; -1 where the cell is not a training cell."""
        return self.ids_of_cells(self.cells_of(records))

    def ids_of_cells(self, cells: np.ndarray) -> np.ndarray:
        """φ of cells (K, 3), (K,) int64; -1 for cells that are not classes."""
        cells = np.asarray(cells, dtype=np.int64).reshape(-1, 3)
        out = np.full(len(cells), -1, dtype=np.int64)
        if self.num_classes == 0 or len(cells) == 0:
            return out
        inside = (
            np.all(cells[:, :2] >= self._lo, axis=1)
            & np.all(cells[:, :2] <= self._hi, axis=1)
            & (cells[:, 2] >= 0)
            & (cells[:, 2] < self._nm)
        )
        keys = self._pack(cells[inside])
        pos = np.searchsorted(self._keys, keys)
        hit = pos < len(self._keys)
        hit[hit] = self._keys[pos[hit]] == keys[hit]
        found = np.where(hit, pos, -1)
        out[inside] = found
        return out

    def cell(self, class_ids: Sequence[int] | np.ndarray) -> np.ndarray:
        """φ⁻¹: the cells (K, 3) of class ids; raises IndexError for ids outside 0..C-1."""
        ids = np.asarray(class_ids, dtype=np.int64).reshape(-1)
        if len(ids) and (ids.min() < 0 or ids.max() >= self.num_classes):
            raise IndexError(f"class ids must lie in 0..{self.num_classes - 1}")
        return self.cells[ids]

    def centre(self, class_ids: Sequence[int] | np.ndarray) -> np.ndarray:
        """Map-frame ``(x, y)`` (K, 2) float64 of the cell centres
        ``((kx + 0.5) h, (ky + 0.5) h)``."""
        return (self.cell(class_ids)[:, :2].astype(np.float64) + 0.5) * self.cell_size

    # neighbours -----------------------------------------------------------------------------
    def neighbour_table(self, r: int = 1) -> np.ndarray:
        """Classes within ``r`` cells (Chebyshev) of each class on the same map, itself excluded.

        Shape (C, (2r+1)² - 1) int64; each row lists the neighbour ids in ascending order, then
        -1 padding. The masked cross-entropy gives these classes logit -∞.
        """
        if r < 0:
            raise ValueError(f"neighbour radius must be >= 0, got {r}")
        offsets = [
            (dx, dy) for dx in range(-r, r + 1) for dy in range(-r, r + 1) if (dx, dy) != (0, 0)
        ]
        table = np.full((self.num_classes, len(offsets)), -1, dtype=np.int64)
        filled = np.zeros(self.num_classes, dtype=np.int64)
        ky = self.cells[:, 1]
        for dx, dy in offsets:  # a loop over (2r+1)² - 1 offsets, never over classes
            # A shift by (dx, dy) adds a constant to every packed key, so the needles stay sorted;
            # a ky leaving the key range would wrap into the next kx column, so it is masked.
            ok = (ky + dy >= self._lo[1]) & (ky + dy <= self._hi[1])
            needles = self._keys[ok] + (dx * self._ny + dy) * self._nm
            pos = np.minimum(np.searchsorted(self._keys, needles), len(self._keys) - 1)
            hit = self._keys[pos] == needles
            rows = np.flatnonzero(ok)[hit]
            # Offsets run in (dx, dy) order, as φ does, so each row fills in ascending id order.
            table[rows, filled[rows]] = pos[hit]
            filled[rows] += 1
        return table

    def coarsen(self, factor: int) -> tuple[ClassSpace, np.ndarray]:
        """The space of cells ``factor`` times larger, and each class's coarse class id (C,).

        ``floor(floor(x / h) / k) = floor(x / (k h))`` for a whole ``k``, so a scan's coarse
        cell follows from its fine one, and the coarse ids obey φ as if built from the scans.
        """
        if int(factor) != factor or factor < 1:
            raise ValueError(f"the coarsening factor must be a whole number >= 1, got {factor!r}")
        k = int(factor)
        parents = self.cells.copy()
        parents[:, :2] = np.floor_divide(parents[:, :2], k)
        coarse = ClassSpace(self.cell_size * k, self.map_names, np.unique(parents, axis=0))
        return coarse, coarse.ids_of_cells(parents)

    # persistence ----------------------------------------------------------------------------
    def checksum(self) -> str:
        """sha256 of cell size, map names and cell table: checkpoints refuse another class set."""
        h = hashlib.sha256(b"placecell-classspace-v1\0")
        h.update(np.float64(self.cell_size).tobytes())
        h.update("\0".join(self.map_names).encode() + b"\0")
        h.update(self.cells.astype("<i8").tobytes())
        return h.hexdigest()

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe form; the cell table is base64 of little-endian int64
        (compact for 10⁷ cells)."""
        return {
            "cell_size": self.cell_size,
            "map_names": list(self.map_names),
            "num_classes": self.num_classes,
            "cells": base64.b64encode(self.cells.astype("<i8").tobytes()).decode("ascii"),
            "checksum": self.checksum(),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ClassSpace:
        """Inverse of :meth:`to_dict`; ``cells`` may also be a list of ``[kx, ky, m]``."""
        raw = d["cells"]
        if isinstance(raw, str):
            cells = np.frombuffer(base64.b64decode(raw), dtype="<i8").reshape(-1, 3)
        else:
            cells = np.asarray(raw, dtype=np.int64).reshape(-1, 3)
        space = cls(float(d["cell_size"]), d["map_names"], cells)
        if "checksum" in d and d["checksum"] != space.checksum():
            raise ValueError("class space checksum mismatch: the stored cell table is corrupt")
        return space

    def _pack(self, cells: np.ndarray) -> np.ndarray:
        kx = cells[:, 0] - self._lo[0]
        ky = cells[:, 1] - self._lo[1]
        return (kx * self._ny + ky) * self._nm + cells[:, 2]


def _xs(records: Sequence[ScanRecord]) -> np.ndarray:
    return np.fromiter((r.x for r in records), dtype=np.float64, count=len(records))


def _ys(records: Sequence[ScanRecord]) -> np.ndarray:
    return np.fromiter((r.y for r in records), dtype=np.float64, count=len(records))
