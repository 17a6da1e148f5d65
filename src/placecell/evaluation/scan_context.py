"""Scan Context through the learned models' retrieval and metrics path: the same files, comparable
numbers.

:func:`evaluate_scan_context` describes every database and query scan (whole scans, no decimation:
the descriptor's max-height bins are what the method is), indexes each map's database in its own
:class:`~placecell.baselines.scan_context.ScanContextDatabase` (ring-key candidates, then
column-shift re-ranking) and hands both to :func:`placecell.evaluation.evaluate.evaluate_with`,
which writes ``metrics.json`` / ``metrics.md`` / ``retrievals.csv`` / ``plots/`` exactly as for a
model. Scores are ``1 − distance`` (higher is more similar), so F1max thresholds work as for
embeddings. A query needs more candidates than ``candidates`` when K is larger (Recall@1 %): the
ring-key stage then returns K rows to re-rank.

Example::

    from placecell.data import open_dataset
    from placecell.places.protocols import make_split
    ds = open_dataset("worlds/small/nuscenes")
    result = evaluate_scan_context(ds, make_split(ds.records), None, "runs/scan-context")
    result["metrics"]["val"]["mean"]["radii"]["18"]["recall@1"]
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from placecell.baselines.scan_context import ScanContext, ScanContextDatabase
from placecell.data.base import Dataset, ProblemLog, ScanRecord
from placecell.evaluation.embed import map_scans
from placecell.evaluation.evaluate import evaluate_with
from placecell.evaluation.index_meta import IndexMeta
from placecell.evaluation.retrieval import EvalSource
from placecell.places.labels import ClassSpace
from placecell.places.protocols import Split


def scan_context_params(sc: ScanContext) -> dict[str, Any]:
    """The settings that decide a Scan Context retrieval (recorded in metrics.json)."""
    return {
        "rings": sc.rings,
        "sectors": sc.sectors,
        "max_range": sc.max_range,
        "candidates": sc.candidates,
        "lidar_height": sc.lidar_height,
        "key": sc.key,
    }


class ScanContextIndex:
    """Per-map Scan Context databases with :class:`~placecell.evaluation.index.PlaceIndex`'s search
    interface."""

    def __init__(
        self,
        descs: np.ndarray,
        records: Sequence[ScanRecord],
        classes: ClassSpace,
        sc: ScanContext,
        protocol: str = "paper",
    ) -> None:
        if len(descs) != len(records):
            raise ValueError(f"{len(descs)} descriptors for {len(records)} records")
        self.meta = IndexMeta.from_records(records, classes)
        names = np.array(self.meta.map)
        self._rows = {m: np.flatnonzero(names == m) for m in sorted(set(self.meta.map))}
        self._dbs = {m: ScanContextDatabase(descs[rows], sc) for m, rows in self._rows.items()}
        params = scan_context_params(sc)
        digest = hashlib.sha256(json.dumps(params, sort_keys=True).encode()).hexdigest()
        self.schema = {
            "format": "scan-context",
            "kind": "scan-context",
            "metric": "column-shift",
            "score": "1 - Scan Context distance",
            "model_checksum": f"scan-context-{digest}",
            "protocol": protocol,
            "params": params,
            "counts": {m: int(len(rows)) for m, rows in self._rows.items()},
        }

    @property
    def maps(self) -> list[str]:
        return list(self._rows)

    def rows_of(self, map_name: str) -> np.ndarray:
        return self._rows[map_name]

    def search(self, map_name: str, descs: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Top-``k`` of each (rings, sectors) query among one map: scores (Q, k) (NaN pads), global
        rows (-1 pads)."""
        res = self._dbs[map_name].search_many(descs, k)
        n = len(descs)
        scores, rows = np.full((n, k), np.nan, np.float32), np.full((n, k), -1, np.int64)
        got = res.rows.shape[1]
        scores[:, :got] = res.scores
        rows[:, :got] = self._rows[map_name][res.rows]
        return scores, rows


class _Describe:
    """``(points, token) -> descriptor``: picklable for DataLoader workers."""

    def __init__(self, sc: ScanContext) -> None:
        self.sc = sc

    def __call__(self, points: np.ndarray, token: str) -> np.ndarray:
        return self.sc.describe(points)


@dataclass
class ScanContextRetriever:
    """Scan Context as a :class:`placecell.evaluation.evaluate.Retriever`."""

    sc: ScanContext
    batch_size: int = 64
    workers: int = 0

    def encode(
        self, dataset: Dataset, records: Sequence[ScanRecord], description: str
    ) -> tuple[np.ndarray, ProblemLog]:
        descs, problems = map_scans(
            dataset,
            records,
            _Describe(self.sc),
            lambda x: x,
            batch_size=self.batch_size,
            workers=self.workers,
            description=f"scan context: {description}",
        )
        return (descs if descs is not None else np.zeros((0, *self.sc.shape), np.float32)), problems

    def index(
        self, encodings: np.ndarray, records: Sequence[ScanRecord], split: Split
    ) -> ScanContextIndex:
        return ScanContextIndex(encodings, records, split.classes, self.sc, split.protocol)

    def describe(self) -> dict[str, Any]:
        return {"method": "scan_context", "scan_context": scan_context_params(self.sc)}


def evaluate_scan_context(
    dataset: Dataset,
    split: Split,
    cfg_eval: EvalSource,
    out_dir: Path | str,
    *,
    sc: ScanContext | None = None,
    workers: int = 0,
    batch_size: int = 64,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Evaluate Scan Context on ``split`` like :func:`placecell.evaluation.evaluate.evaluate` a
    model; returns metrics.json's content.

    ``cfg_eval``: an :class:`~placecell.config.EvalConfig`, a whole Config, or None (radii, ks,
    distance, percent_of as for models). ``sc`` defaults to the paper's 20 × 60, 80 m, 10
    candidates.
    """
    method = ScanContextRetriever(sc if sc is not None else ScanContext(), batch_size, workers)
    return evaluate_with(method, dataset, split, cfg_eval, out_dir, extra=extra)
