"""PointNetVLAD's Oxford protocol: which run is a database for which queries, and its recall.

Every run is a database; its queries are the scans of every *other* run that lie in the four
test regions (±150 m boxes); a retrieval is correct within 25 m; queries with no database scan
within 25 m are not evaluated; Recall@N and Recall@1 % (K = max(round(|db| / 100), 1)) are
computed per (database, query) pair and averaged over pairs (AR@1, AR@1 %). The published
numbers use 23 of the 45 runs, chosen by index into the sorted run folders: pass
``runs=evaluation_runs(root)`` (the default is every run).

>>> from placecell.data import oxford                                       # doctest: +SKIP
>>> ds = oxford.read(Path("benchmark_datasets"))                             # doctest: +SKIP
>>> pairs = oxford_protocol(ds.good_records(), runs=evaluation_runs(ds.root))  # doctest: +SKIP
>>> oxford_recall(pairs, rank_by_embedding(pairs, emb))["AR@1"]              # doctest: +SKIP
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from placecell.data.base import ScanRecord
from placecell.data.oxford import oxford_folder
from placecell.errors import DataError
from placecell.evaluation import metrics

TEST_REGIONS: tuple[tuple[float, float], ...] = (
    (5735712.768124, 620084.402381),
    (5735611.299219, 620540.270327),
    (5735237.358209, 620543.094379),
    (5734749.303802, 619932.693364),
)

"""Centres (northing, easting) of PointNetVLAD's Oxford test regions."""
REGION_HALF_WIDTH = 150.0
EVAL_RUN_INDICES = (
    5,
    6,
    7,
    9,
    10,
    11,
    12,
    13,
    14,
    15,
    16,
    17,
    18,
    19,
    22,
    24,
    31,
    32,
    33,
    38,
    39,
    43,
    44,
)

"""PointNetVLAD's evaluation runs, as indices into the 45 sorted run folders."""
ALL_RUNS = 45
RADIUS = 25.0
RECALL_N = 25


@dataclass(frozen=True)
class OxfordPair:
    """One (database run, query run) evaluation pair.

    ``database`` / ``queries`` index the records given to :func:`oxford_protocol`; rankings refer
    to positions in ``database``. ``has_positive`` marks the queries that are evaluated.
    """

    database_run: str
    query_run: str
    database: np.ndarray  # (M,) record indices
    queries: np.ndarray  # (Q,) record indices
    database_xy: np.ndarray  # (M, 2) northing, easting
    query_xy: np.ndarray  # (Q, 2)
    has_positive: np.ndarray  # (Q,) bool: a database scan within the radius
    radius: float = RADIUS

    @property
    def k_one_percent(self) -> int:
        return metrics.k_one_percent_database(len(self.database))


def evaluation_runs(root: Path) -> list[str]:
    """PointNetVLAD's 23 evaluation runs: fixed indices into the sorted listing of the ``oxford``
    folder."""
    folder = oxford_folder(root)
    try:
        names = sorted(os.listdir(folder))  # as generate_test_sets.py: every entry, sorted
    except OSError as exc:
        raise DataError(
            folder,
            f"cannot list the runs: {exc.strerror}",
            "pass benchmark_datasets/ or its oxford/",
        ) from None
    if len(names) != ALL_RUNS:
        raise DataError(
            folder,
            f"{len(names)} entries, PointNetVLAD's evaluation runs are indices into the 45 "
            "run folders of the download",
            "restore the full oxford/ folder, or pass runs= explicitly",
        )
    return [names[i] for i in EVAL_RUN_INDICES]


def in_regions(
    xy: np.ndarray,
    regions: Sequence[tuple[float, float]] | None = TEST_REGIONS,
    half_width: float = REGION_HALF_WIDTH,
) -> np.ndarray:
    """(N,) bool: inside any square test region (strict bounds, as PointNetVLAD); all True for
    ``None``."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    if regions is None:
        return np.ones(len(xy), dtype=bool)
    c = np.asarray(regions, dtype=np.float64).reshape(-1, 2)
    return (np.abs(xy[:, None, :] - c[None]) < half_width).all(axis=2).any(axis=1)


def oxford_protocol(
    records: Sequence[ScanRecord],
    runs: Sequence[str] | None = None,
    radius: float = RADIUS,
    regions: Sequence[tuple[float, float]] | None = TEST_REGIONS,
    half_width: float = REGION_HALF_WIDTH,
) -> list[OxfordPair]:
    """Every run against every other run (see the module docstring).

    ``runs`` defaults to every run in ``records``; pass :func:`evaluation_runs` for
    PointNetVLAD's 23. ``regions=None`` makes every scan a query (data other than Oxford
    RobotCar).
    """
    from scipy.spatial import cKDTree

    by_run: dict[str, list[int]] = {}
    for i, rec in enumerate(records):
        by_run.setdefault(rec.scene, []).append(i)
    chosen = sorted(by_run) if runs is None else list(runs)
    unknown = [r for r in chosen if r not in by_run]
    if unknown:
        raise ValueError(f"runs {unknown} have no records; known runs: {sorted(by_run)}")
    if len(chosen) < 2:
        raise ValueError(f"the Oxford protocol needs at least two runs, got {chosen}")
    idx = {r: np.asarray(by_run[r], dtype=np.int64) for r in chosen}
    xy = {
        r: np.array([(records[i].x, records[i].y) for i in idx[r]], dtype=np.float64)
        for r in chosen
    }
    query_mask = {r: in_regions(xy[r], regions, half_width) for r in chosen}
    if not any(m.any() for m in query_mask.values()):
        raise ValueError(
            "no scan lies in the Oxford test regions; pass regions=None to use every scan as a "
            "query (data other than Oxford RobotCar)"
        )
    pairs = []
    for db in chosen:
        tree = cKDTree(xy[db])
        for q in chosen:
            if q == db:
                continue
            qxy = xy[q][query_mask[q]]
            near = tree.query(qxy, k=1)[0] <= radius if len(qxy) else np.zeros(0, dtype=bool)
            pairs.append(
                OxfordPair(db, q, idx[db], idx[q][query_mask[q]], xy[db], qxy, near, float(radius))
            )
    return pairs


def pair_recall(pair: OxfordPair, ranked: np.ndarray, max_n: int = RECALL_N) -> dict:
    """Recall@1..N (%) and Recall@1 % (%) of one pair from its (Q, K) ranked database positions."""
    ranked = np.asarray(ranked, dtype=np.int64)
    if ranked.ndim != 2 or len(ranked) != len(pair.queries):
        raise ValueError(
            f"pair {pair.database_run} ← {pair.query_run}: "
            f"ranked must be ({len(pair.queries)}, K), "
            f"got {ranked.shape}"
        )
    k1 = pair.k_one_percent
    if ranked.shape[1] < min(k1, len(pair.database)):
        raise ValueError(
            f"pair {pair.database_run} ← {pair.query_run}: {ranked.shape[1]} ranks given, "
            f"Recall@1% needs {k1}"
        )
    ev = pair.has_positive
    dist = metrics.distances(pair.query_xy[ev], pair.database_xy[ranked[ev]])
    n = min(max_n, ranked.shape[1])
    return {
        "database_run": pair.database_run,
        "query_run": pair.query_run,
        "evaluated": int(ev.sum()),
        "k_one_percent": k1,
        "recall@N": (metrics.recall_curve(dist, np.arange(1, n + 1), pair.radius) * 100).tolist(),
        "recall@1%": metrics.recall(dist, k1, pair.radius) * 100,
    }


def oxford_recall(
    pairs: Sequence[OxfordPair], rankings: Sequence[np.ndarray], max_n: int = RECALL_N
) -> dict:
    """AR@1, AR@1 % and the mean Recall@N curve over pairs (pairs without evaluated queries are left
    out, counted)."""
    if len(pairs) != len(rankings):
        raise ValueError(f"{len(pairs)} pairs but {len(rankings)} rankings")
    per_pair = [pair_recall(p, r, max_n) for p, r in zip(pairs, rankings)]
    return average_pairs(per_pair, float(pairs[0].radius) if pairs else RADIUS)


def average_pairs(per_pair: list[dict], radius: float) -> dict:
    """PointNetVLAD's averaging: AR@1, AR@1 % and the Recall@N curve over the pairs with evaluated
    queries (the others are counted, not averaged)."""
    used = [p for p in per_pair if p["evaluated"] > 0]
    n = min((len(p["recall@N"]) for p in used), default=0)
    curve = np.mean([p["recall@N"][:n] for p in used], axis=0) if used else np.zeros(0)
    return {
        "AR@1": float(curve[0]) if n else float("nan"),
        "AR@1%": float(np.mean([p["recall@1%"] for p in used])) if used else float("nan"),
        "recall@N": curve.tolist(),
        "pairs": len(used),
        "pairs_without_queries": len(per_pair) - len(used),
        "queries_evaluated": int(sum(p["evaluated"] for p in used)),
        "radius_m": radius,
        "one_percent_of": "database size per pair: max(round(|db| / 100), 1) (PointNetVLAD)",
        "per_pair": per_pair,
    }


def rank_by_embedding(
    pairs: Sequence[OxfordPair], embeddings: np.ndarray, k: int = RECALL_N
) -> list[np.ndarray]:
    """Per pair, (Q, K) database positions ranked by exact L2 distance (PointNetVLAD's KD-tree on
    embeddings).

    ``embeddings`` (len(records), D) is row-aligned with the records given to
    :func:`oxford_protocol`; K = max(k, the pair's 1 % K), capped at the database size.
    """
    import faiss

    emb = np.ascontiguousarray(embeddings, dtype=np.float32)
    indexes: dict[str, faiss.IndexFlatL2] = {}
    out = []
    for p in pairs:
        if p.database_run not in indexes:
            indexes[p.database_run] = faiss.IndexFlatL2(emb.shape[1])
            indexes[p.database_run].add(np.ascontiguousarray(emb[p.database]))
        kk = min(max(k, p.k_one_percent), len(p.database))
        if len(p.queries) == 0:
            out.append(np.zeros((0, kk), dtype=np.int64))
            continue
        out.append(
            indexes[p.database_run]
            .search(np.ascontiguousarray(emb[p.queries]), kk)[1]
            .astype(np.int64)
        )
    return out
