"""Ensembles: several checkpoints applied together, their embeddings aggregated into one descriptor.

The paper's out-of-domain section proposes applying the four hold-one-map-out models together
with "yet to be researched" aggregation of the embedding vectors. Two are offered, both on the
L2-normalised member embeddings ``e_i`` (so that no member dominates by its scale):

* ``mean`` — ``normalise(Σ e_i / n)``: one vector of the members' common dimension;
* ``concat`` — ``[e_1, …, e_n] / √n``: unit norm, so its inner product is the mean of the members'
  cosine similarities (the dimension is the sum of theirs).

Either way the descriptor has unit norm and the index searches by inner product (cosine). An
:class:`EnsembleRetriever` is a :class:`placecell.evaluation.evaluate.Retriever`, so an ensemble
goes through :func:`placecell.evaluation.evaluate.evaluate_with` and writes the same files as a
single model. A :class:`Member` caches its embeddings by scan token (the evaluation view is seeded
by the token, so a scan's embedding does not depend on the batch it came in): evaluating ``mean``
and ``concat`` on several splits embeds each scan once per member.

Example::

    members = [Member.load(p) for p in ["a/checkpoints/last.pt", "b/checkpoints/last.pt"]]
    result = evaluate_with(
        EnsembleRetriever(members, "mean"), dataset, split, members[0].config.eval, "runs/ens"
    )

    >>> import numpy as np
    >>> a, b = np.array([[3.0, 4.0]]), np.array([[0.0, 2.0]])
    >>> ([round(v, 3) for v in aggregate([a, b], "concat")[0].tolist()],
    ...  round(float(np.linalg.norm(aggregate([a, b], "mean"))), 6))
    ([0.424, 0.566, 0.0, 0.707], 1.0)
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import datetime
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from placecell.config import Config
from placecell.data.base import Dataset, ProblemLog, ScanProblem, ScanRecord
from placecell.errors import DataError
from placecell.evaluation.retrieval import ModelRetriever, SearchIndex
from placecell.models.trained import Trained
from placecell.places.protocols import Split

AGGREGATIONS = ("mean", "concat")


def l2_normalise(x: np.ndarray, eps: float = 1e-12) -> np.ndarray:
    """Rows of ``x`` scaled to unit length (a zero row stays zero), float32."""
    x = np.asarray(x, dtype=np.float32)
    return x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), eps)


def aggregate(embeddings: Sequence[np.ndarray], how: str) -> np.ndarray:
    """One unit-norm descriptor per row from the members' embeddings (each (N, D_i)), by ``how``."""
    if how not in AGGREGATIONS:
        raise ValueError(f"unknown aggregation {how!r}; choose one of {', '.join(AGGREGATIONS)}")
    if not embeddings:
        raise ValueError("an ensemble needs at least one member's embeddings")
    if len({len(e) for e in embeddings}) != 1:
        raise ValueError(
            f"members embedded different numbers of scans: {[len(e) for e in embeddings]}"
        )
    unit = [l2_normalise(e) for e in embeddings]
    if how == "concat":
        return (np.concatenate(unit, axis=1) / np.float32(np.sqrt(len(unit)))).astype(np.float32)
    dims = sorted({u.shape[1] for u in unit})
    if len(dims) != 1:
        raise ValueError(
            f"mean aggregation needs members of one embedding size, got sizes {dims}; use concat"
        )
    return l2_normalise(np.mean(np.stack(unit), axis=0))


@dataclass
class Member:
    """One checkpoint of an ensemble: its trained model as a ModelRetriever, and a per-token cache.

    A Member is itself a Retriever (the single model, cached), so single-model evaluations of a
    study share its embeddings with the ensembles.
    """

    trained: Trained
    retriever: ModelRetriever
    _rows: dict[str, np.ndarray | ScanProblem] = field(default_factory=dict, repr=False)

    @classmethod
    def load(
        cls, checkpoint: Path | str, device: str = "cpu", workers: int = 0, kind: str = "exact"
    ) -> Member:
        """The model of a checkpoint (or run folder) with its run's evaluation view."""
        from placecell.evaluation.retrieval import EmbedSettings, ModelRetriever
        from placecell.models.trained import load_trained

        trained = load_trained(checkpoint, device)
        embed = EmbedSettings.from_config(trained.config, workers=workers, device=device)
        return cls(trained, ModelRetriever(trained.model, embed, kind))

    @property
    def config(self) -> Any:
        return self.trained.config

    @property
    def path(self) -> Path:
        return Path(self.trained.path)

    @cached_property
    def checksum(self) -> str:
        from placecell.evaluation.index import model_checksum

        return model_checksum(self.trained.model)

    def encode(
        self, dataset: Dataset, records: Sequence[ScanRecord], description: str
    ) -> tuple[np.ndarray, ProblemLog]:
        """The model's embeddings of the loadable ``records``; scans seen before come from the
        cache."""
        todo = list({r.token: r for r in records if r.token not in self._rows}.values())
        if todo:
            emb, problems = self.retriever.encode(dataset, todo, description)
            for p in problems.problems:
                self._rows[p.token] = p
            bad = {p.token for p in problems.problems}
            for rec, row in zip([r for r in todo if r.token not in bad], emb):
                self._rows[rec.token] = row
        got = [self._rows[r.token] for r in records]
        log = ProblemLog([g for g in got if isinstance(g, ScanProblem)])
        rows = [g for g in got if not isinstance(g, ScanProblem)]
        dim = int(getattr(self.trained.model, "embedding_dim", 0))
        return (np.stack(rows).astype(np.float32) if rows else np.zeros((0, dim), np.float32)), log

    def index(
        self, encodings: np.ndarray, records: Sequence[ScanRecord], split: Split
    ) -> SearchIndex:
        return self.retriever.index(encodings, records, split)

    def describe(self) -> dict[str, Any]:
        return self.retriever.describe()


@dataclass
class EnsembleRetriever:
    """Several members' embeddings aggregated by ``aggregation``, indexed per map by inner
    product."""

    members: list[Member]
    aggregation: str = "mean"
    kind: str = "exact"

    def __post_init__(self) -> None:
        if self.aggregation not in AGGREGATIONS:
            raise ValueError(
                f"unknown aggregation {self.aggregation!r}; choose one of {', '.join(AGGREGATIONS)}"
            )
        if not self.members:
            raise ValueError("an ensemble needs at least one checkpoint")

    def encode(
        self, dataset: Dataset, records: Sequence[ScanRecord], description: str
    ) -> tuple[np.ndarray, ProblemLog]:
        """Each member's embeddings of the scans that every member could load, aggregated."""
        n = len(self.members)
        outs = [
            m.encode(dataset, records, f"{description} (model {i}/{n})")
            for i, m in enumerate(self.members, 1)
        ]
        problems: dict[str, ScanProblem] = {}
        for _, log in outs:
            for p in log.problems:
                problems.setdefault(p.token, p)
        parts = []
        for (
            emb,
            log,
        ) in outs:  # a member's rows are its surviving records; keep those every member has
            own_bad = {p.token for p in log.problems}
            tokens = [r.token for r in records if r.token not in own_bad]
            parts.append(emb[np.array([t not in problems for t in tokens], dtype=bool)])
        return aggregate(parts, self.aggregation), ProblemLog(list(problems.values()))

    def index(
        self, encodings: np.ndarray, records: Sequence[ScanRecord], split: Split
    ) -> SearchIndex:
        from placecell.evaluation.index import PlaceIndex

        return PlaceIndex.build(
            encodings,
            records,
            split.classes,
            model_checksum=self.checksum,
            protocol=split.protocol,
            kind=self.kind,
            metric="ip",
        )

    @property
    def checksum(self) -> str:
        """sha256 of the aggregation and the members' model checksums, in order: an index is tied to
        it."""
        h = hashlib.sha256(f"placecell-ensemble-v1\0{self.aggregation}\0".encode())
        for m in self.members:
            h.update(f"{m.checksum}\0".encode())
        return h.hexdigest()

    def describe(self) -> dict[str, Any]:
        return {
            "embedding": {
                "ensemble": self.aggregation,
                "members": [m.describe()["embedding"] for m in self.members],
            },
            "ensemble": {
                "aggregation": self.aggregation,
                "size": len(self.members),
                "members": [
                    {"checkpoint": str(m.path), "model_checksum": m.checksum} for m in self.members
                ],
            },
        }


def ensemble_split(
    dataset: Dataset, cfg: Config, protocol: str = "paper", holdout_map: str | None = None
) -> Any:
    """The split an ensemble is scored on: ``protocol`` (``holdout`` when ``holdout_map`` is given)
    with the cell size and split unit of ``cfg`` (a member's Config); a bad map name names the
    dataset."""
    from placecell.places.protocols import make_split

    if holdout_map is not None:
        protocol = "holdout"
    try:
        return make_split(
            dataset.records, protocol, cfg.data.cell_size, cfg.data.split_unit, holdout_map
        )
    except ValueError as exc:
        raise DataError(
            dataset.root,
            f"cannot make the {protocol} split: {exc}",
            "pass --holdout-map with one of the dataset's maps (placecell stats lists them)",
        ) from None


def evaluate_ensemble(
    checkpoints: Sequence[Path | str],
    aggregation: str,
    *,
    dataroot: Path | str | None = None,
    protocol: str = "paper",
    holdout_map: str | None = None,
    out_dir: Path | str | None = None,
    device: str = "cpu",
    workers: int = 0,
    index_kind: str = "exact",
) -> dict[str, Any]:
    """Evaluate the ensemble of ``checkpoints`` on ``dataroot`` (default: the first one's
    data.dataroot).

    The split is ``protocol`` (or map ``holdout_map``'s holdout split) with the first checkpoint's
    cell size and split unit, scored with its eval settings; ``out_dir`` defaults to
    ``runs/ensemble-<aggregation>-<YYYYmmdd-HHMMSS>/``. Returns metrics.json's content.
    """
    from placecell.config import home
    from placecell.data import open_dataset
    from placecell.evaluation.evaluate import evaluate_with

    members = [Member.load(c, device, workers, index_kind) for c in checkpoints]
    method = EnsembleRetriever(members, aggregation, index_kind)
    cfg = members[0].config
    dataset = open_dataset(Path(dataroot) if dataroot is not None else cfg.data.dataroot)
    split = ensemble_split(dataset, cfg, protocol, holdout_map)
    if out_dir is None:
        out_dir = home() / "runs" / f"ensemble-{aggregation}-{datetime.now():%Y%m%d-%H%M%S}"
    return evaluate_with(
        method,
        dataset,
        split,
        cfg.eval,
        out_dir,
        extra={"checkpoints": [str(m.path) for m in members]},
    )
