"""Retrieval metrics as pure functions of retrieval results.

Everything here is computed from a :class:`Retrievals` table alone (query positions, the top-K
retrieved database scans with their cell centres, exact poses and scores, and per-query counts
of database scans within each radius), so anyone can recompute every number from
``retrievals.csv`` (:mod:`placecell.evaluation.retrievals_csv` writes and reads it).

Definitions:

- **Recall@K at radius R**: a matched query counts if any of its top K retrieved database scans
  lies within R metres of the query's true position. Distance from the retrieved scan's cell
  centre (the paper's φ⁻¹ rule, ``distance="cell"``, default) or from its exact pose
  (``distance="pose"``). Unmatched queries (cell not among the database cells) are left out, as
  in the paper and LCPR.
- **1 %**: ambiguous in the literature, so all three are reported and labelled. ``1%cls`` =
  ⌊C / 100⌋ classes, min 1 (the paper: 170 of 17,061, which is truncation); ``1%db`` =
  max(round(|db| / 100), 1) per map (PointNetVLAD's ``int(round(len(database) / 100.0))``);
  ``1%q`` = max(round(|queries| / 100), 1) per map and query set.
- **chance@K**: the expected Recall@K of a uniformly random retrieval: for a query with p of the
  n database scans within R, ``1 − C(n−p, K) / C(n, K)``, averaged.
- **MAR**: the mean over maps (with at least one query) of the per-map recall.
- **F1max** (:mod:`placecell.evaluation.pr`): over all queries of a set, matched and unmatched. The
  top-1 retrieval is accepted if its score ≥ τ; TP = accepted and within R, FP = accepted and
  not within R; positives (the recall denominator) = the queries that have a database scan within
  R (every matched query does under the cell distance: its own cell centre is at most h/√2
  away). F1max is the best F1 over τ; ``pr_unmatched_accepted`` counts the unmatched queries
  accepted at its τ (each one a false positive unless its top-1 lies within R).

Scores are "higher is more similar" (inner product, or −L2 distance; see
:mod:`placecell.evaluation.index`).

Example::

    >>> import numpy as np
    >>> d = np.array([[30.0, 1.0], [3.0, 40.0]])
    >>> float(recall(d, 1, 5.0)), float(recall(d, 2, 5.0))
    (0.5, 1.0)
    >>> round(float(chance_recall(np.array([10]), np.array([2]), 1)[0]), 3)
    0.2
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree
from scipy.special import gammaln

from placecell.evaluation.pr import f1_max
from placecell.evaluation.schema import (
    MEAN_FIELDS,
    MapMetrics,
    MeanMetrics,
    Metrics,
    chance_key,
    pr_key,
    radius_key,
    recall_key,
)

RADII: tuple[float, ...] = (2.0, 5.0, 9.0, 18.0, 25.0)
FIXED_KS: tuple[int, ...] = (1, 5, 10)
DISTANCES = ("cell", "pose")


def k_one_percent_classes(num_classes: int) -> int:
    """The paper's top-1 % K: 1 % of the number of classes, truncated (17,061 → 170), min 1."""
    return max(int(num_classes) // 100, 1)


def k_one_percent_database(db_size: int) -> int:
    """PointNetVLAD's top-1 % K: ``max(round(|db| / 100), 1)``."""
    return max(int(round(int(db_size) / 100.0)), 1)


def distances(true_xy: np.ndarray, retrieved_xy: np.ndarray) -> np.ndarray:
    """Euclidean distances (Q, K) from each query (Q, 2) to its retrieved positions (Q, K, 2); NaN
    pads."""
    diff = (
        np.asarray(retrieved_xy, dtype=np.float64)
        - np.asarray(true_xy, dtype=np.float64)[:, None, :]
    )
    return np.sqrt(np.sum(diff * diff, axis=-1))


def hits(dist: np.ndarray, k: int, radius: float) -> np.ndarray:
    """(Q,) bool: does any of the top ``k`` retrievals lie within ``radius``? (NaN never does)."""
    top = np.asarray(dist, dtype=np.float64)[:, : max(int(k), 0)]
    with np.errstate(invalid="ignore"):
        return np.any(top <= radius, axis=1)


def recall(dist: np.ndarray, k: int, radius: float) -> float:
    """Recall@k at ``radius``: the fraction of queries (rows of ``dist``) with a hit; NaN for
    none."""
    if len(dist) == 0:
        return float("nan")
    return float(np.mean(hits(dist, k, radius)))


def recall_curve(dist: np.ndarray, ks: np.ndarray, radius: float) -> np.ndarray:
    """Recall@k for every k in ``ks`` at one radius (for recall-vs-K plots)."""
    if len(dist) == 0:
        return np.full(len(ks), np.nan)
    with np.errstate(invalid="ignore"):
        first = np.where(
            np.asarray(dist) <= radius,
            np.arange(dist.shape[1])[None, :] + 1,
            np.iinfo(np.int64).max,
        )
    rank = first.min(axis=1)  # 1-based rank of the first hit
    return np.array([float(np.mean(rank <= k)) for k in ks])


def chance_recall(db_size: np.ndarray, positives: np.ndarray, k: int) -> np.ndarray:
    """Per query, the Recall@k of a uniformly random retrieval: ``1 − C(n−p, k) / C(n, k)``."""
    n = np.asarray(db_size, dtype=np.float64)
    p = np.asarray(positives, dtype=np.float64)
    kk = np.minimum(float(k), n)
    miss = n - p
    out = np.ones_like(n)
    ok = (miss >= kk) & (n > 0)
    # log C(n−p, k) − log C(n, k), in log space so that k in the hundreds stays exact enough
    log_ratio = (
        gammaln(miss[ok] + 1)
        - gammaln(miss[ok] - kk[ok] + 1)
        - gammaln(n[ok] + 1)
        + gammaln(n[ok] - kk[ok] + 1)
    )
    out[ok] = 1.0 - np.exp(log_ratio)
    out[(n <= 0) | (p <= 0)] = 0.0
    return out


def count_within(query_xy: np.ndarray, db_xy: np.ndarray, radii: tuple[float, ...]) -> np.ndarray:
    """(Q, len(radii)) int: how many database positions lie within each radius of each query."""
    query_xy = np.asarray(query_xy, dtype=np.float64).reshape(-1, 2)
    out = np.zeros((len(query_xy), len(radii)), dtype=np.int64)
    if len(query_xy) == 0 or len(db_xy) == 0:
        return out
    tree = cKDTree(np.asarray(db_xy, dtype=np.float64).reshape(-1, 2))
    for j, r in enumerate(radii):
        out[:, j] = tree.query_ball_point(query_xy, r=float(r), return_length=True)
    return out


@dataclass
class Retrievals:
    """One row per query: who it is, where it truly was, and what the index returned.

    ``db_token`` / ``cell_xy`` / ``pose_xy`` / ``score`` hold the top-K in rank order, padded with
    ``""`` / NaN where a map's database has fewer than K scans. ``positives_cell`` and
    ``positives_pose`` count, per radius of ``radii``, the database scans of the query's map
    whose cell centre / exact pose lies within that radius (for chance level and F1max).
    """

    query_token: list[str]
    map_name: list[str]
    query_set: list[str]
    matched: np.ndarray  # (Q,) bool
    true_xy: np.ndarray  # (Q, 2)
    db_size: np.ndarray  # (Q,) int, size of the query's map database
    positives_cell: np.ndarray  # (Q, R) int
    positives_pose: np.ndarray  # (Q, R) int
    db_token: list[list[str]]  # (Q, K)
    cell_xy: np.ndarray  # (Q, K, 2)
    pose_xy: np.ndarray  # (Q, K, 2)
    score: np.ndarray  # (Q, K)
    radii: tuple[float, ...] = RADII

    def __len__(self) -> int:
        return len(self.query_token)

    def subset(self, mask: np.ndarray) -> Retrievals:
        """The rows where ``mask`` is true."""
        idx = np.flatnonzero(mask)
        pick = lambda seq: [seq[i] for i in idx]  # noqa: E731
        return Retrievals(
            pick(self.query_token),
            pick(self.map_name),
            pick(self.query_set),
            self.matched[idx],
            self.true_xy[idx],
            self.db_size[idx],
            self.positives_cell[idx],
            self.positives_pose[idx],
            pick(self.db_token),
            self.cell_xy[idx],
            self.pose_xy[idx],
            self.score[idx],
            self.radii,
        )

    @classmethod
    def concat(cls, parts: Sequence[Retrievals]) -> Retrievals:
        """Rows of several tables (same K and radii) one after the other."""
        if not parts:
            raise ValueError("nothing to concatenate")
        cat = lambda name: np.concatenate([getattr(p, name) for p in parts])  # noqa: E731
        join = lambda name: [v for p in parts for v in getattr(p, name)]  # noqa: E731
        return cls(
            join("query_token"),
            join("map_name"),
            join("query_set"),
            cat("matched"),
            cat("true_xy"),
            cat("db_size"),
            cat("positives_cell"),
            cat("positives_pose"),
            join("db_token"),
            cat("cell_xy"),
            cat("pose_xy"),
            cat("score"),
            parts[0].radii,
        )

    def dist(self, distance: str = "cell") -> np.ndarray:
        """(Q, K) distances of the retrievals from the true positions under ``distance``."""
        if distance not in DISTANCES:
            raise ValueError(f"distance must be one of {DISTANCES}, got {distance!r}")
        return distances(self.true_xy, self.cell_xy if distance == "cell" else self.pose_xy)

    def positives(self, distance: str = "cell") -> np.ndarray:
        return self.positives_cell if distance == "cell" else self.positives_pose

    def top1_pr_inputs(
        self, radius: float, distance: str = "cell"
    ) -> tuple[np.ndarray, np.ndarray, int]:
        """What :func:`~placecell.evaluation.pr.pr_curve` / :func:`~placecell.evaluation.pr.f1_max`
        take at one evaluated radius: top-1 scores, whether each top-1 lies within it, and the
        positives (queries with a database scan within it)."""
        j = list(self.radii).index(radius)
        top1 = self.score[:, 0] if len(self) else np.zeros(0)
        return (
            top1,
            hits(self.dist(distance), 1, radius),
            int((self.positives(distance)[:, j] > 0).sum()),
        )


def k_needed(
    num_classes: int,
    db_sizes: Sequence[int],
    query_counts: Sequence[int],
    ks: Sequence[int] = FIXED_KS,
) -> int:
    """How many neighbours to retrieve so that every reported K (fixed and all 1 % kinds) is
    covered."""
    return max(
        [
            *ks,
            k_one_percent_classes(num_classes),
            *(k_one_percent_database(n) for n in db_sizes),
            *(k_one_percent_database(n) for n in query_counts),
        ]
    )


MEAN_KEYS = {pr_key(f) for f in MEAN_FIELDS}


def map_metrics(
    ret: Retrievals, num_classes: int, distance: str = "cell", ks: Sequence[int] = FIXED_KS
) -> MapMetrics:
    """Metrics of the queries of ONE map and ONE query set (see the module docstring)."""
    db_size = int(ret.db_size.max()) if len(ret) else 0
    k_cls, k_db = k_one_percent_classes(num_classes), k_one_percent_database(db_size)
    matched = ret.matched.astype(bool)
    k_q = k_one_percent_database(int(matched.sum()))
    ks = {**{str(k): int(k) for k in ks}, "1%cls": k_cls, "1%db": k_db, "1%q": k_q}
    dist, pos = ret.dist(distance)[matched], ret.positives(distance)
    out: MapMetrics = {
        "n_queries": int(matched.sum()),
        "n_unmatched": int((~matched).sum()),
        "db_size": db_size,
        "k": ks,
        "radii": {},
    }
    for j, r in enumerate(ret.radii):
        row: dict[str, float] = {}
        for name, k in ks.items():
            row[recall_key(name)] = recall(dist, k, r)
            chance = chance_recall(ret.db_size[matched], pos[matched, j], k)
            row[chance_key(name)] = float(np.mean(chance)) if len(chance) else float("nan")
        top1, correct, positives = ret.top1_pr_inputs(r, distance)
        best = f1_max(top1, correct, positives)
        best["unmatched_accepted"] = int(
            np.sum(~matched & (top1 >= best["threshold"]))
        )  # NaN τ: none
        row.update({pr_key(key): v for key, v in best.items()})
        out["radii"][radius_key(r)] = row
    return out


def summarize(
    ret: Retrievals, num_classes: int, distance: str = "cell", ks: Sequence[int] = FIXED_KS
) -> Metrics:
    """All metrics: per query set, per map, per radius, plus the mean across maps (MAR)."""
    sets: dict = {}
    for qset in sorted(set(ret.query_set)):
        in_set = np.array([s == qset for s in ret.query_set])
        maps = {}
        for name in sorted({ret.map_name[i] for i in np.flatnonzero(in_set)}):
            mask = in_set & np.array([m == name for m in ret.map_name])
            maps[name] = map_metrics(ret.subset(mask), num_classes, distance, ks)
        sets[qset] = {"maps": maps, "mean": mean_over_maps(maps)}
    return {
        "distance": distance,
        "radii": [float(r) for r in ret.radii],
        "ks": [int(k) for k in ks],
        "num_classes": int(num_classes),
        "k_one_percent_classes": k_one_percent_classes(num_classes),
        "sets": sets,
    }


def mean_over_maps(maps: dict[str, MapMetrics]) -> MeanMetrics:
    """MAR: the unweighted mean of each per-map number over maps that have matched queries (NaN if
    none)."""
    used = [m for m in maps.values() if m["n_queries"] > 0]
    out: MeanMetrics = {
        "n_maps": len(used),
        "n_queries": int(sum(m["n_queries"] for m in used)),
        "radii": {},
    }
    if not maps:
        return out
    first = next(iter(maps.values()))["radii"]
    for rk, row in first.items():
        out["radii"][rk] = {
            key: float(np.mean([m["radii"][rk][key] for m in used])) if used else float("nan")
            for key in row
            if key.startswith((recall_key(""), chance_key(""))) or key in MEAN_KEYS
        }
    return out
