"""Retrieval: a method encodes the database and the queries, and each query searches its own map.

:class:`ModelRetriever` is a trained model with FAISS (Scan Context plugs in through the same
:class:`Retriever` protocol); :func:`retrieve` turns the nearest neighbours into the
:class:`~placecell.evaluation.metrics.Retrievals` every metric is computed from, and
:func:`quick_recall` is the file-less Recall@1 that training validates with.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any, Protocol

import numpy as np

from placecell.config import Config, EvalConfig
from placecell.data.base import Dataset, ProblemLog, ScanRecord
from placecell.errors import DataError
from placecell.evaluation import metrics as M
from placecell.evaluation.embed import embed_records, surviving
from placecell.evaluation.index import PlaceIndex, model_checksum
from placecell.models.place_model import PlaceModel
from placecell.places.protocols import Split

QUERY_SETS = ("val", "test")


@dataclass
class EmbedSettings:
    """How scans become model inputs at evaluation: the fixed seeded decimation and batching."""

    decimation: int = 20
    num_points: int | None = None  # None: AugmentConfig's nominal_points // decimation
    seed: int = 0
    batch_size: int = 64
    workers: int = 0
    device: str | None = None

    @classmethod
    def from_config(cls, cfg: Config, workers: int = 0, device: str | None = None) -> EmbedSettings:
        """The settings of a run's :class:`placecell.config.Config`: its decimation, points, eval
        seed."""
        return cls(
            decimation=cfg.augment.decimation,
            num_points=cfg.augment.points_per_sample,
            seed=cfg.eval.decimation_seed,
            batch_size=cfg.eval.batch_size,
            workers=workers,
            device=device,
        )


EvalSource = EvalConfig | Config | None
"""Where evaluation settings come from: an eval section, a whole run config (its ``eval`` and
its augmentation), or None for the defaults."""


class SearchIndex(Protocol):
    """What retrieval needs of an index: per map, its database rows and a top-K search."""

    @property
    def maps(self) -> list[str]: ...

    def rows_of(self, map_name: str) -> np.ndarray: ...

    def search(
        self, map_name: str, queries: np.ndarray, k: int
    ) -> tuple[np.ndarray, np.ndarray]: ...


class Retriever(Protocol):
    """What evaluation needs of a method: encode scans, index database encodings per map.

    The index answers ``maps``, ``rows_of(map)``, ``search(map, encodings, k) -> (scores, rows)``
    (higher score = more similar), ``meta`` (an
    :class:`~placecell.evaluation.index_meta.IndexMeta`) and
    ``schema`` (``model_checksum``, ``kind``, ``metric``, ``score``, ``counts``), as
    :class:`PlaceIndex` does.
    """

    def encode(
        self, dataset: Dataset, records: Sequence[ScanRecord], description: str
    ) -> tuple[np.ndarray, ProblemLog]:
        """Encodings of the loadable scans among ``records`` (in order) and the problems."""
        ...

    def index(
        self, encodings: np.ndarray, records: Sequence[ScanRecord], split: Split
    ) -> SearchIndex: ...

    def describe(self) -> dict[str, Any]:
        """What metrics.json records about the method (e.g. ``{"embedding": ...}``)."""
        ...


@dataclass
class ModelRetriever:
    """A place model: :func:`embed_records` with ``embed`` settings, a FAISS :class:`PlaceIndex` of
    ``kind``."""

    model: PlaceModel
    embed: EmbedSettings
    kind: str = "exact"

    def encode(
        self, dataset: Dataset, records: Sequence[ScanRecord], description: str
    ) -> tuple[np.ndarray, ProblemLog]:
        return embed_records(
            self.model, dataset, records, description=description, **asdict(self.embed)
        )

    def index(
        self, encodings: np.ndarray, records: Sequence[ScanRecord], split: Split
    ) -> PlaceIndex:
        return PlaceIndex.build(
            encodings,
            records,
            split.classes,
            model_checksum=model_checksum(self.model),
            protocol=split.protocol,
            kind=self.kind,
        )

    def describe(self) -> dict[str, Any]:
        return {"embedding": asdict(self.embed)}


def eval_setting(cfg_eval: EvalSource, name: str, default: Any) -> Any:
    """A field of an EvalConfig (or of a whole Config's ``eval``), or the default."""
    cfg_eval = getattr(cfg_eval, "eval", cfg_eval)
    return getattr(cfg_eval, name, default) if cfg_eval is not None else default


def retrieve(
    index: SearchIndex,
    emb: np.ndarray,
    queries: Sequence[ScanRecord],
    matched: np.ndarray,
    query_set: str,
    k: int,
    radii: Sequence[float],
) -> M.Retrievals:
    """Search every query among its own map's database and tabulate the top ``k`` (see
    Retrievals)."""
    radii = tuple(float(r) for r in radii)
    parts = []
    names = np.array([q.map_name for q in queries])
    for name in sorted(set(names.tolist())):
        sel = np.flatnonzero(names == name)
        qxy = np.array([[queries[i].x, queries[i].y] for i in sel], dtype=np.float64).reshape(-1, 2)
        if name in index.maps:
            scores, rows = index.search(name, emb[sel], k)
            db_rows = index.rows_of(name)
        else:  # a map without database scans: nothing to retrieve, every query unmatched
            scores, rows = (
                np.full((len(sel), k), np.nan, np.float32),
                np.full((len(sel), k), -1, np.int64),
            )
            db_rows = np.zeros(0, dtype=np.int64)
        parts.append(
            M.Retrievals(
                [queries[i].token for i in sel],
                [name] * len(sel),
                [query_set] * len(sel),
                matched[sel].astype(bool),
                qxy,
                np.full(len(sel), len(db_rows), dtype=np.int64),
                M.count_within(qxy, index.meta.cell_xy(db_rows), radii),
                M.count_within(qxy, index.meta.pose_xy(db_rows), radii),
                index.meta.tokens(rows),
                index.meta.cell_xy(rows),
                index.meta.pose_xy(rows),
                scores.astype(np.float64),
                radii,
            )
        )
    return M.Retrievals.concat(parts)


def query_records(split: Split, which: str) -> tuple[list[ScanRecord], np.ndarray]:
    """All queries of one set over the evaluated maps (matched first per map) and their matched
    flags."""
    recs, flags = [], []
    for m in split.eval_maps():
        hit, miss = split.queries(m, which, matched=True), split.queries(m, which, matched=False)
        recs += hit + miss
        flags += [True] * len(hit) + [False] * len(miss)
    return recs, np.array(flags, dtype=bool)


def build_index(
    method: Retriever, dataset: Dataset, split: Split
) -> tuple[SearchIndex, ProblemLog]:
    """Encode the database scans of the evaluated maps and index them per map."""
    db = [r for m in split.eval_maps() for r in split.database(m)]
    emb, problems = method.encode(dataset, db, "database")
    kept = surviving(db, problems)
    if not kept:
        raise DataError(
            dataset.root,
            f"none of the {len(db)} database scans could be loaded ({problems.counts()})",
            "check the scan files (placecell stats lists the problems)",
        )
    return method.index(emb, kept, split), problems


def embed_queries(
    method: Retriever, dataset: Dataset, split: Split, which: str, matched_only: bool = False
) -> tuple[list[ScanRecord], np.ndarray, np.ndarray, ProblemLog]:
    """Encodings of one query set (the loadable scans), their records and matched flags, the
    problems."""
    recs, flags = query_records(split, which)
    if matched_only:
        recs, flags = [r for r, f in zip(recs, flags) if f], flags[flags]
    emb, problems = method.encode(dataset, recs, f"{which} queries")
    bad = {p.token for p in problems.problems}
    keep = np.array([r.token not in bad for r in recs], dtype=bool)
    return surviving(recs, problems), flags[keep], emb, problems


def quick_recall(
    model: PlaceModel,
    dataset: Dataset,
    split: Split,
    cfg_eval: EvalSource = None,
    *,
    embed: EmbedSettings | None = None,
    radii: Sequence[float] = (18.0, 2.0),
) -> dict[str, Any]:
    """Recall@1 (MAR over maps) at 18 m and 2 m on the matched val queries, no files: for training.

    Pass the run's whole Config as ``cfg_eval`` so that queries get the run's eval view.

    Keys: ``"recall@1/18m"``, ``"recall@1/2m"`` (means over maps), ``"<map>/recall@1/18m"`` …,
    ``"n_queries"``, ``"n_problems"``.
    """
    method = ModelRetriever(model, embed_settings(embed, cfg_eval))
    distance = eval_setting(cfg_eval, "distance", "cell")
    index, problems = build_index(method, dataset, split)
    recs, flags, emb, qp = embed_queries(method, dataset, split, "val", matched_only=True)
    out: dict[str, Any] = {"n_queries": len(recs), "n_problems": len(problems) + len(qp)}
    if not recs:
        return {**out, **{f"recall@1/{r:g}m": float("nan") for r in radii}}
    ret = retrieve(index, emb, recs, flags, "val", 1, radii)
    dist = ret.dist(distance)
    names = np.array(ret.map_name)
    for r in radii:
        per_map = {m: M.recall(dist[names == m], 1, r) for m in sorted(set(ret.map_name))}
        out.update({f"{m}/recall@1/{r:g}m": v for m, v in per_map.items()})
        out[f"recall@1/{r:g}m"] = float(np.mean(list(per_map.values())))
    return out


def embed_settings(embed: EmbedSettings | None, cfg_eval: EvalSource) -> EmbedSettings:
    """``embed``, else the defaults; a whole Config gives its own, an EvalConfig its seed and batch
    size."""
    if embed is None and hasattr(cfg_eval, "augment"):
        return EmbedSettings.from_config(cfg_eval)
    embed = EmbedSettings() if embed is None else EmbedSettings(**asdict(embed))
    if cfg_eval is not None:
        embed.seed = int(eval_setting(cfg_eval, "decimation_seed", embed.seed))
        embed.batch_size = int(eval_setting(cfg_eval, "batch_size", embed.batch_size))
    return embed
