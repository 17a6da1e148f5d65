"""Scan Context (Kim & Kim, IROS 2018): a training-free place descriptor with
yaw-invariant matching.

A scan becomes a ``rings × sectors`` polar grid (default 20 × 60 over 80 m, the paper's code);
each bin holds the highest point in it. Heights are shifted so that they are non-negative, as in
the authors' code: ``z + lidar_height`` (2.0 m there) with anything still below zero clipped to 0,
or, with ``lidar_height=None``, the height above the scan's lowest point. Empty bins are 0, so an
empty bin and a bin whose points all lie at the floor look alike — the paper's choice.

Retrieval is two-stage, as in the paper: the **ring key** (one number per ring, rotation
invariant; the mean over sectors as in the released code, or the paper's occupancy ratio) picks
``candidates`` database rows through an exact FAISS search, then the **column-shift distance**
re-ranks them: for each of the ``sectors`` circular shifts, the mean cosine distance between the
columns that are non-empty in both descriptors; the minimum over shifts is the distance and its
argmin the yaw estimate. Both stages are vectorised (no Python loop over shifts or candidates);
all shifts at once come from one FFT cross-correlation along the sectors.

Shift convention: ``distance(a, b) -> (d, k)`` means ``np.roll(b, k, axis=1)`` matches ``a`` best,
i.e. the scene in ``a`` appears rotated by ``+k · 360° / sectors`` about z relative to ``b``
(:meth:`ScanContext.yaw` converts a shift to that angle in radians).

>>> import numpy as np
>>> sc = ScanContext()
>>> pts = np.random.default_rng(0).uniform(-40, 40, (5000, 3)).astype(np.float32)
>>> db = ScanContextDatabase(np.stack([sc.describe(pts)]), sc)
>>> res = db.search(sc.describe(pts), k=1)
>>> int(res.rows[0]), float(res.scores[0]) > 0.99
(0, True)
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Literal, NamedTuple

import numpy as np

from placecell.console import track

RingKeyKind = Literal["mean", "occupancy"]

_QUERY_CHUNK = 256  # queries re-ranked at once: bounds the (Q, C, R, S) spectra's memory


class SearchResult(NamedTuple):
    """Ranked matches, best first. Arrays are (k,) for one query, (Q, k) for many.

    ``scores = 1 − distances`` (higher is more similar), the shape the learned models' metrics take.
    """

    distances: np.ndarray
    rows: np.ndarray
    shifts: np.ndarray

    @property
    def scores(self) -> np.ndarray:
        return 1.0 - self.distances


class ScanContext:
    """The descriptor and its distance; parameters default to the paper's released code."""

    def __init__(
        self,
        rings: int = 20,
        sectors: int = 60,
        max_range: float = 80.0,
        candidates: int = 10,
        lidar_height: float | None = 2.0,
        key: RingKeyKind = "mean",
    ) -> None:
        if rings < 1 or sectors < 1 or candidates < 1 or not max_range > 0:
            raise ValueError(
                f"ScanContext needs rings, sectors, candidates >= 1 and max_range > 0; got "
                f"rings={rings}, sectors={sectors}, candidates={candidates}, max_range={max_range}"
            )
        if key not in ("mean", "occupancy"):
            raise ValueError(f"ring key must be 'mean' or 'occupancy', got {key!r}")
        self.rings, self.sectors, self.max_range = rings, sectors, float(max_range)
        self.candidates, self.lidar_height, self.key = candidates, lidar_height, key

    @property
    def shape(self) -> tuple[int, int]:
        return self.rings, self.sectors

    def describe(self, points: np.ndarray) -> np.ndarray:
        """(N, >=3) points in the sensor frame → (rings, sectors) float32 max-height descriptor."""
        pts = np.asarray(points)
        if pts.ndim != 2 or pts.shape[1] < 3:
            raise ValueError(f"points must be an (N, >=3) array of x, y, z, got shape {pts.shape}")
        xyz = pts[:, :3].astype(np.float64)
        if not np.isfinite(xyz).all():
            raise ValueError(
                "points hold NaN or inf; load scans through placecell.data, which rejects "
                "damaged scans, or drop them with points[np.isfinite(points).all(1)]"
            )
        r = np.hypot(xyz[:, 0], xyz[:, 1])
        xyz, r = xyz[r < self.max_range], r[r < self.max_range]
        out = np.zeros(self.rings * self.sectors, dtype=np.float64)
        if len(r):
            ring = np.minimum((r * (self.rings / self.max_range)).astype(np.int64), self.rings - 1)
            theta = np.mod(np.arctan2(xyz[:, 1], xyz[:, 0]), 2.0 * np.pi)
            sector = np.minimum(
                (theta * (self.sectors / (2.0 * np.pi))).astype(np.int64), self.sectors - 1
            )
            offset = self.lidar_height if self.lidar_height is not None else -xyz[:, 2].min()
            # out starts at 0: the max is the bin's highest point, clipped at 0, and 0 where empty
            np.maximum.at(out, ring * self.sectors + sector, xyz[:, 2] + offset)
        return out.reshape(self.rings, self.sectors).astype(np.float32)

    def describe_many(self, scans: Iterable[np.ndarray], total: int | None = None) -> np.ndarray:
        """Describe a sequence of scans (with a progress bar) → (M, rings, sectors) float32."""
        descs = [self.describe(p) for p in track(scans, "scan context", total=total, unit="scans")]
        return np.stack(descs) if descs else np.zeros((0, *self.shape), dtype=np.float32)

    def ring_key(self, desc: np.ndarray) -> np.ndarray:
        """(..., rings, sectors) → (..., rings) rotation-invariant key:
        mean or occupancy per ring."""
        d = np.asarray(desc, dtype=np.float32)
        return (
            (d > 0).mean(axis=-1, dtype=np.float32) if self.key == "occupancy" else d.mean(axis=-1)
        )

    def distance(self, a: np.ndarray, b: np.ndarray) -> tuple[float, int]:
        """Column-shift distance in [0, 1] and the best shift (``np.roll(b, shift, 1)`` ≈ ``a``)."""
        self._check(np.asarray(a)[None], "a")
        self._check(np.asarray(b)[None], "b")
        per_shift = shift_distances(np.asarray(a)[None], np.asarray(b)[None, None])[0, 0]
        best = int(np.argmin(per_shift))
        return float(per_shift[best]), best

    def yaw(self, shift: int | np.ndarray) -> float | np.ndarray:
        """A shift as the rotation (radians, in (−π, π]) of the query scene about z
        relative to the match."""
        angle = np.asarray(shift) * (2.0 * np.pi / self.sectors)
        wrapped = np.pi - np.mod(np.pi - angle, 2.0 * np.pi)
        return float(wrapped) if wrapped.ndim == 0 else wrapped

    def _check(self, descs: np.ndarray, what: str) -> None:
        if descs.ndim != 3 or descs.shape[1:] != self.shape:
            raise ValueError(
                f"{what}: expected Scan Context descriptors of shape (..., {self.rings}, "
                f"{self.sectors}), got {descs.shape[1:] if descs.ndim == 3 else descs.shape}"
            )


def _unit_columns(desc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Columns scaled to unit length (0 where empty) and the mask of non-empty columns."""
    norm = np.linalg.norm(desc, axis=-2, keepdims=True)
    unit = np.divide(desc, norm, out=np.zeros_like(desc), where=norm > 0)
    return unit, norm[..., 0, :] > 0


def shift_distances(queries: np.ndarray, candidates: np.ndarray) -> np.ndarray:
    """Column-shift distance of every query to each of its candidates at every circular shift.

    ``queries`` (Q, R, S), ``candidates`` (Q, C, R, S) → (Q, C, S) where entry ``[q, c, k]``
    compares ``queries[q]`` with ``np.roll(candidates[q, c], k, axis=-1)``: 1 − the mean cosine
    similarity over the columns non-empty in both (1 where no column is shared).

    The sum over columns of the cosines at shift k is a circular cross-correlation along the
    sectors (summed over rings), so all shifts come from one FFT: O(S log S), not O(S²), per pair.
    """
    qu, qv = _unit_columns(np.asarray(queries, dtype=np.float64))
    cu, cv = _unit_columns(np.asarray(candidates, dtype=np.float64))
    s = qu.shape[-1]
    # sum_j a[j] · b[(j − k) mod S] for every k  ⇔  irfft(rfft(a) · conj(rfft(b)))
    spec = np.einsum("qrf,qcrf->qcf", np.fft.rfft(qu, axis=-1), np.conj(np.fft.rfft(cu, axis=-1)))
    sims = np.fft.irfft(spec, n=s, axis=-1)
    both = np.fft.rfft(qv.astype(np.float64), axis=-1)[:, None] * np.conj(
        np.fft.rfft(cv.astype(np.float64), axis=-1)
    )
    shared = np.rint(np.fft.irfft(both, n=s, axis=-1))  # integer counts of shared non-empty columns
    return 1.0 - np.divide(sims, shared, out=np.zeros_like(sims), where=shared > 0)


class ScanContextDatabase:
    """Scan Context descriptors of a database, searched ring-key first,
    then by column-shift distance."""

    def __init__(self, descs: np.ndarray, sc: ScanContext | None = None) -> None:
        import faiss

        descs = np.ascontiguousarray(descs, dtype=np.float32)
        self.sc = sc if sc is not None else ScanContext()
        self.sc._check(descs, "database")
        self.descs = descs
        self.index = faiss.IndexFlatL2(self.sc.rings)  # exact: the ring key is only 20-d
        self.index.add(np.ascontiguousarray(self.sc.ring_key(descs)))

    def __len__(self) -> int:
        return len(self.descs)

    def search(self, query_desc: np.ndarray, k: int = 1) -> SearchResult:
        """Best ``k`` rows for one (rings, sectors) descriptor → arrays of shape (k,)."""
        res = self.search_many(np.asarray(query_desc)[None], k)
        return SearchResult(res.distances[0], res.rows[0], res.shifts[0])

    def search_many(self, query_descs: np.ndarray, k: int = 1) -> SearchResult:
        """Best ``k`` rows (ranked by column-shift distance) for each of Q
        descriptors → (Q, k) arrays.

        ``max(candidates, k)`` rows per query come from the ring-key search; ``k`` is capped at the
        database size.
        """
        queries = np.ascontiguousarray(query_descs, dtype=np.float32)
        self.sc._check(queries, "queries")
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        n_q, k = len(queries), min(k, len(self))
        n_c = min(max(self.sc.candidates, k), len(self))
        dist = np.ones((n_q, k), dtype=np.float32)
        rows = np.zeros((n_q, k), dtype=np.int64)
        shifts = np.zeros((n_q, k), dtype=np.int64)
        if n_q == 0 or k == 0:
            return SearchResult(dist, rows, shifts)
        _, cand = self.index.search(np.ascontiguousarray(self.sc.ring_key(queries)), n_c)
        for lo in range(0, n_q, _QUERY_CHUNK):
            hi = min(lo + _QUERY_CHUNK, n_q)
            per_shift = shift_distances(queries[lo:hi], self.descs[cand[lo:hi]])  # (q, C, S)
            best_shift = per_shift.argmin(axis=-1)
            best = np.take_along_axis(per_shift, best_shift[..., None], axis=-1)[..., 0]
            order = np.argsort(best, axis=1, kind="stable")[:, :k]
            dist[lo:hi] = np.take_along_axis(best, order, axis=1)
            rows[lo:hi] = np.take_along_axis(cand[lo:hi], order, axis=1)
            shifts[lo:hi] = np.take_along_axis(best_shift, order, axis=1)
        return SearchResult(dist, rows, shifts)
