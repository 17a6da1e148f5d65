"""metrics.json, typed: what an evaluation writes and every report reads, with its key names here.

An evaluation folder's ``metrics.json`` is an :class:`Evaluation`; its ``metrics`` is what
:func:`placecell.evaluation.metrics.summarize` computes from ``retrievals.csv``::

    Evaluation  {..., "num_classes", "percent_of", "metrics": Metrics, "files", ...}
    Metrics     {"distance", "radii", "ks", "num_classes", "k_one_percent_classes",
                 "sets": {query set: SetMetrics}}
    SetMetrics  {"maps": {map: MapMetrics}, "mean": MeanMetrics}     (mean = MAR over maps)
    MapMetrics  {"n_queries", "n_unmatched", "db_size", "k": {K name: K}, "radii": {radius: Row}}
    Row         {recall_key(K), chance_key(K) for every K name; pr_key(field) for PR_FIELDS}

K names are the fixed ks (``"1"``, ``"5"``, ``"10"``) and the three 1 % variants of
:data:`PERCENT_KEYS`; radius keys are :func:`radius_key`. Readers build keys with the functions
below instead of spelling them:

>>> recall_key(1), chance_key("1%db"), pr_key("f1max"), radius_key(18.0), percent_key("classes")
('recall@1', 'chance@1%db', 'pr_f1max', '18', 'recall@1%cls')
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, TypedDict

from placecell.errors import DataError

MEAN = "mean"  # the key of the mean over maps beside the map names in reports
ALL = "all"  # the key of the number over all queries pooled (:func:`pooled`) beside it
ALL_QUERIES = "all queries"  # how tables name that number
PERCENT_KEYS = {"classes": "1%cls", "database": "1%db", "queries": "1%q"}
"""``eval.percent_of`` → the K name of its Recall@1 %."""
PERCENT_LABELS = {
    "1%cls": "1 % of the classes (the paper)",
    "1%db": "1 % of the map's database (PointNetVLAD)",
    "1%q": "1 % of the map's queries",
}
PR_FIELDS = (
    "f1max",
    "threshold",
    "precision",
    "recall",
    "positives",
    "accepted",
    "true_positives",
    "unmatched_accepted",
)
"""What :func:`placecell.evaluation.pr.f1_max` reports per map and radius (``pr_<field>``)."""
MEAN_FIELDS = ("f1max",)
"""The PR fields that are averaged over maps (the rest are per map only)."""


def radius_key(radius: float | str) -> str:
    """JSON key of a radius: ``18.0 → "18"``, ``2.5 → "2.5"`` (a key passes through)."""
    return radius if isinstance(radius, str) else f"{float(radius):g}"


def recall_key(k: int | str) -> str:
    """``recall@K``: the share of matched queries with a true place among the top K."""
    return f"recall@{k}"


def chance_key(k: int | str) -> str:
    """``chance@K``: the same for K database scans drawn at random."""
    return f"chance@{k}"


def pr_key(field: str) -> str:
    """``pr_<field>`` of the top-1 precision–recall over all queries, matched and unmatched."""
    if field not in PR_FIELDS:
        raise KeyError(f"{field!r} is not a precision-recall field ({', '.join(PR_FIELDS)})")
    return f"pr_{field}"


def percent_key(percent_of: str) -> str:
    """The Recall@1 % key of ``eval.percent_of`` (``classes`` → ``recall@1%cls``)."""
    return recall_key(PERCENT_KEYS[percent_of])


RECALL_1, CHANCE_1, F1MAX = recall_key(1), chance_key(1), pr_key("f1max")

Row = dict[str, float]
"""One map's (or the mean's) numbers at one radius, keyed by the functions above."""


class MapMetrics(TypedDict):
    n_queries: int
    n_unmatched: int
    db_size: int
    k: dict[str, int]
    radii: dict[str, Row]


class MeanMetrics(TypedDict):
    n_maps: int
    n_queries: int
    radii: dict[str, Row]


class SetMetrics(TypedDict):
    maps: dict[str, MapMetrics]
    mean: MeanMetrics


class Metrics(TypedDict):
    distance: str
    radii: list[float]
    ks: list[int]
    num_classes: int
    k_one_percent_classes: int
    sets: dict[str, SetMetrics]


class Evaluation(TypedDict, total=False):
    placecell_version: str
    created: str
    dataset: dict[str, Any]
    protocol: str
    split_unit: str
    holdout_map: str | None
    description: str
    method: str
    model_checksum: str
    class_checksum: str
    num_classes: int
    cell_size: float
    percent_of: str
    index: dict[str, Any]
    embedding: dict[str, Any]
    k_retrieved: int
    timing: dict[str, Any]
    problems: dict[str, Any]
    metrics: Metrics
    out_dir: str
    checkpoint: dict[str, Any]  # path and epoch of the scored checkpoint
    checkpoints: list[str]  # an ensemble's members
    ensemble: dict[str, Any]
    scan_context: dict[str, Any]
    files: dict[str, Any]


def read_evaluation(path: Path | str, hint: str = "evaluate the run again") -> Evaluation:
    """An evaluation's ``metrics.json`` (or the folder holding it), checked for its metrics;
    ``hint`` is what the error tells the user to do."""
    path = Path(path)
    if path.is_dir():
        path = path / "metrics.json"
    data = read_metrics_file(path, hint)
    if "sets" not in (data.get("metrics") or {}):
        raise DataError(path, "not an evaluation's metrics.json (no metrics.sets)", hint)
    return data  # type: ignore[return-value]


def read_metrics_file(path: Path, hint: str) -> dict[str, Any]:
    """A metrics JSON object; a torn or foreign file is a clear error naming it."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise DataError(
            path, f"cannot read the metrics file ({type(exc).__name__}: {exc})", hint
        ) from None
    if not isinstance(data, dict):
        raise DataError(path, "not a metrics object", hint)
    return data


def query_set(ev: Evaluation, name: str) -> SetMetrics | None:
    """One query set's metrics (``val``, ``test``), or None when the evaluation has none."""
    return ev["metrics"]["sets"].get(name)


def groups(s: SetMetrics) -> dict[str, MapMetrics | MeanMetrics]:
    """Every map's metrics and, last, the mean over maps under :data:`MEAN`."""
    return {**s["maps"], MEAN: s["mean"]}


def value(group: MapMetrics | MeanMetrics, radius: float | str, key: str) -> float | None:
    """One number of a map (or the mean) at a radius; None where the radius or key is absent."""
    return group["radii"].get(radius_key(radius), {}).get(key)


def pooled(
    maps: dict[str, dict[str, float | None]], counts: dict[str, int | None], radius: str
) -> float | None:
    """Recall at ``radius`` over all queries rather than the mean over maps: each map's value
    weighted by its queries. A map of three queries moves the mean over maps by a twelfth per
    query, so methods are also compared on this steadier number."""
    weights = {
        m: counts[m]
        for m in maps
        if m != MEAN and counts.get(m) and maps[m].get(radius) is not None
    }
    if not weights:
        return None
    return sum(w * maps[m][radius] for m, w in weights.items()) / sum(weights.values())


def pooled_recall(rows: dict[str, Any], key: str = RECALL_1) -> dict[str, float | None]:
    """:func:`pooled` Recall@1 (or another per-query rate, ``key``) at every radius of a query
    set's maps and mean (:func:`groups`)."""
    recall = {
        name: {rk: row.get(key) for rk, row in mm.get("radii", {}).items()}
        for name, mm in rows.items()
    }
    counts = {name: mm.get("n_queries") for name, mm in rows.items()}
    radii = sorted({rk for mm in recall.values() for rk in mm}, key=float)
    return {rk: pooled(recall, counts, rk) for rk in radii}
