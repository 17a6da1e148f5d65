"""The PointNetVLAD Oxford evaluation of a trained model or Scan Context: AR@1, AR@1 %,
rankings.csv.

The protocol itself (which run is a database for which queries, 25 m positives, 1 % of each
database) is :func:`placecell.evaluation.oxford_protocol.oxford_protocol`; this module runs a
method through it and writes an output folder like :mod:`placecell.evaluation.evaluate` does::

    oxford.json     AR@1, AR@1 %, the mean Recall@N curve (N = 1..25), every pair's numbers
    oxford.md       the headline numbers and a table per database run
    rankings.csv    one row per (pair, query): its top K database tokens and their distances
                    in metres

Every number in ``oxford.json`` is what :func:`recompute_from_csv` gets back from
``rankings.csv`` alone. Scans that fail to load are reported and counted and left out of the
protocol (never silently: ``problems`` in the JSON).

Example::

    from placecell.data import open_dataset
    ds = open_dataset("benchmark_datasets", kind="oxford")
    result = evaluate_oxford(ModelEncoder("runs/oxford/latest"), ds, "runs/oxford-eval",
                             runs=protocol.evaluation_runs(ds.root))
    result["AR@1"], result["AR@1%"]        # in percent, as the papers print them
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from placecell import __version__
from placecell.baselines.scan_context import ScanContext, ScanContextDatabase
from placecell.data.base import Dataset, ProblemLog, ScanRecord
from placecell.errors import DataError
from placecell.evaluation import metrics
from placecell.evaluation import oxford_protocol as protocol
from placecell.evaluation.embed import map_scans, surviving
from placecell.runs import atomic_write_json, atomic_write_text
from placecell.tables import markdown_table

CSV_COLUMNS = (
    "database_run",
    "query_run",
    "database_size",
    "query_token",
    "evaluated",
    "retrieved_tokens",
    "retrieved_distances_m",
)


class OxfordMethod(Protocol):
    """What the Oxford evaluation needs of a method: encode scans, rank each pair's database."""

    def encode(
        self, dataset: Dataset, records: Sequence[ScanRecord]
    ) -> tuple[np.ndarray, ProblemLog]: ...

    def rank(
        self, encodings: np.ndarray, pairs: Sequence[protocol.OxfordPair]
    ) -> list[np.ndarray]: ...

    def describe(self) -> dict[str, Any]: ...


@dataclass
class ModelEncoder:
    """A trained checkpoint (or run folder): embeddings, ranked by exact L2 as PointNetVLAD does."""

    checkpoint: Path | str
    workers: int = 0

    def encode(
        self, dataset: Dataset, records: Sequence[ScanRecord]
    ) -> tuple[np.ndarray, ProblemLog]:
        from placecell.evaluation.embed import embed_records
        from placecell.evaluation.retrieval import EmbedSettings
        from placecell.models.trained import load_trained

        trained = load_trained(self.checkpoint)
        s = EmbedSettings.from_config(trained.config, workers=self.workers)
        self.path = trained.path
        return embed_records(
            trained.model,
            dataset,
            records,
            decimation=s.decimation,
            seed=s.seed,
            batch_size=s.batch_size,
            num_points=s.num_points,
            workers=self.workers,
            description="oxford: embedding",
        )

    def rank(self, encodings: np.ndarray, pairs: Sequence[protocol.OxfordPair]) -> list[np.ndarray]:
        return protocol.rank_by_embedding(pairs, encodings)

    def describe(self) -> dict[str, Any]:
        return {"method": "model", "checkpoint": str(getattr(self, "path", self.checkpoint))}


@dataclass
class ScanContextEncoder:
    """Scan Context on submaps; the default range and height suit PointNetVLAD's [-1, 1] submaps."""

    sc: ScanContext

    @classmethod
    def for_submaps(cls) -> ScanContextEncoder:
        return cls(ScanContext(max_range=1.5, lidar_height=1.0))

    def encode(
        self, dataset: Dataset, records: Sequence[ScanRecord]
    ) -> tuple[np.ndarray, ProblemLog]:
        descs, problems = map_scans(
            dataset,
            records,
            lambda pts, token: self.sc.describe(pts),
            lambda x: x,
            batch_size=64,
            description="oxford: scan context",
        )
        return (descs if descs is not None else np.zeros((0, *self.sc.shape), np.float32)), problems

    def rank(self, encodings: np.ndarray, pairs: Sequence[protocol.OxfordPair]) -> list[np.ndarray]:
        out, dbs = [], {}
        for p in pairs:
            if p.database_run not in dbs:
                dbs[p.database_run] = ScanContextDatabase(encodings[p.database], self.sc)
            k = min(max(protocol.RECALL_N, p.k_one_percent), len(p.database))
            out.append(
                dbs[p.database_run].search_many(encodings[p.queries], k=k).rows
                if len(p.queries)
                else np.zeros((0, k), np.int64)
            )
        return out

    def describe(self) -> dict[str, Any]:
        return {
            "method": "scan_context",
            "max_range": self.sc.max_range,
            "rings": self.sc.rings,
            "sectors": self.sc.sectors,
            "lidar_height": self.sc.lidar_height,
        }


def evaluate_oxford(
    method: OxfordMethod,
    dataset: Dataset,
    out_dir: Path | str,
    *,
    runs: Sequence[str] | None = None,
    all_scans_are_queries: bool = False,
) -> dict[str, Any]:
    """Encode every scan of ``runs``, rank each pair's queries, write the folder; returns
    oxford.json.

    ``runs`` None uses every run; pass
    :func:`placecell.evaluation.oxford_protocol.evaluation_runs` for the 23 of the published
    numbers. ``all_scans_are_queries`` drops the four test regions (data that is not
    Oxford RobotCar in this format).
    """
    out = Path(out_dir)
    chosen = set(runs) if runs is not None else None
    records = [r for r in dataset.records if chosen is None or r.scene in chosen]
    if not records:
        raise DataError(
            Path(dataset.root),
            f"no submaps of the runs {sorted(chosen or [])}",
            "check the run names against the folders in oxford/",
        )
    listed = {
        p.token: p for p in dataset.problems.problems
    }  # failed the listing check: not loaded again
    encodings, problems = method.encode(dataset, [r for r in records if r.token not in listed])
    kept = surviving([r for r in records if r.token not in listed], problems)
    bad = [listed[r.token] for r in records if r.token in listed] + list(problems.problems)
    pairs = protocol.oxford_protocol(
        kept, runs=runs, regions=None if all_scans_are_queries else protocol.TEST_REGIONS
    )
    rankings = method.rank(encodings, pairs)
    out.mkdir(parents=True, exist_ok=True)
    write_rankings(out / "rankings.csv", pairs, rankings, kept)
    result = recompute_from_csv(out / "rankings.csv")
    result.update(
        {
            "placecell_version": __version__,
            "created": datetime.now(UTC).isoformat(timespec="seconds"),
            "dataset": str(dataset.root),
            "runs": sorted({r.scene for r in kept}),
            **method.describe(),
            "problems": {
                "count": len(bad),
                "scans": [
                    {"token": p.token, "path": str(p.path), "problem": p.problem} for p in bad
                ],
            },
            "files": {"rankings": "rankings.csv", "markdown": "oxford.md"},
        }
    )
    atomic_write_json(out / "oxford.json", result)
    atomic_write_text(out / "oxford.md", render_markdown(result))
    return result


def write_rankings(
    path: Path,
    pairs: Sequence[protocol.OxfordPair],
    rankings: Sequence[np.ndarray],
    records: Sequence[ScanRecord],
) -> None:
    """rankings.csv (atomic): per pair and query, the ranked database tokens and their distances."""
    import io

    buf = io.StringIO()
    buf.write(
        "# placecell Oxford rankings: a query is correct at N if one of its first N distances is "
        f"<= {protocol.RADIUS:g} m; Recall@1 % uses K = max(round(database_size / 100), 1)\n"
    )
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    for p, ranked in zip(pairs, rankings):
        ranked = np.asarray(ranked, dtype=np.int64).reshape(len(p.queries), -1)
        dist = metrics.distances(p.query_xy, p.database_xy[ranked]) if len(p.queries) else ranked
        for qi, q in enumerate(p.queries):
            w.writerow(
                [
                    p.database_run,
                    p.query_run,
                    len(p.database),
                    records[q].token,
                    int(p.has_positive[qi]),
                    " ".join(records[p.database[j]].token for j in ranked[qi]),
                    " ".join(f"{d:.3f}" for d in dist[qi]),
                ]
            )
    atomic_write_text(path, buf.getvalue())


def recompute_from_csv(path: Path | str) -> dict[str, Any]:
    """AR@1, AR@1 % and Recall@N from rankings.csv alone (PointNetVLAD's averaging over pairs)."""
    path = Path(path)
    pairs: dict[tuple[str, str], dict[str, Any]] = {}
    try:
        with path.open(encoding="utf-8") as fh:
            rows = csv.DictReader(line for line in fh if not line.startswith("#"))
            for row in rows:
                key = (row["database_run"], row["query_run"])
                pair = pairs.setdefault(key, {"db": int(row["database_size"]), "dist": []})
                if row["evaluated"] == "1":
                    pair["dist"].append([float(d) for d in row["retrieved_distances_m"].split()])
    except (OSError, KeyError, ValueError) as exc:
        raise DataError(
            path,
            f"not a placecell Oxford rankings file ({type(exc).__name__}: {exc})",
            "re-run `placecell bench oxford` to write it again",
        ) from None
    per_pair = []
    for (db_run, q_run), pair in sorted(pairs.items()):
        k1 = max(int(round(pair["db"] / 100.0)), 1)
        n = min(protocol.RECALL_N, pair["db"])
        entry = {
            "database_run": db_run,
            "query_run": q_run,
            "evaluated": len(pair["dist"]),
            "k_one_percent": k1,
        }
        if pair["dist"]:
            d = np.array([row[: max(n, k1)] for row in pair["dist"]], dtype=np.float64)
            hit = d <= protocol.RADIUS
            entry["recall@N"] = ((np.cumsum(hit[:, :n], axis=1) > 0).mean(axis=0) * 100).tolist()
            entry["recall@1%"] = float(hit[:, :k1].any(axis=1).mean() * 100)
        per_pair.append(entry)
    return protocol.average_pairs(per_pair, protocol.RADIUS)


def render_markdown(result: dict[str, Any]) -> str:
    """oxford.md: the headline (as the papers print it) and the mean per database run."""
    by_db: dict[str, list[dict[str, Any]]] = {}
    for p in result["per_pair"]:
        if p["evaluated"]:
            by_db.setdefault(p["database_run"], []).append(p)
    lines = [
        f"# Oxford (PointNetVLAD protocol): {result.get('method', '?')}",
        "",
        f"- dataset: `{result.get('dataset', '?')}`; {len(result.get('runs', []))} runs, "
        f"{result['pairs']} (database, query) pairs, {result['queries_evaluated']:,} evaluated "
        "queries; positives within "
        f"{result['radius_m']:g} m; 1 % = {result['one_percent_of']}",
        f"- scans that failed to load (left out): {result.get('problems', {}).get('count', 0)}",
        "",
        f"**AR@1 {result['AR@1']:.2f} %, AR@1 % {result['AR@1%']:.2f} %**",
        "",
        *markdown_table(
            ["database run", "pairs", "queries", "AR@1 (%)", "AR@1 % (%)"],
            [
                [
                    db,
                    len(ps),
                    sum(p["evaluated"] for p in ps),
                    f"{np.mean([p['recall@N'][0] for p in ps]):.2f}",
                    f"{np.mean([p['recall@1%'] for p in ps]):.2f}",
                ]
                for db, ps in sorted(by_db.items())
            ],
            align="lrrrr",
        ),
    ]
    return "\n".join(lines) + "\n"
