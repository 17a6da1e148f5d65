"""What ``bench compare`` measures beyond a run's own evaluation: the learning curve, time to 95 %,
latency, radius curve.

* :func:`evaluate_snapshots` scores every training snapshot (``<run>/snapshots.jsonl``, written by
  ``train.snapshot_every``) on the val queries against the full database — the same embeddings and
  retrieval as :func:`placecell.evaluation.retrieval.quick_recall` — and caches each result as
  ``<run>/eval-snapshots/step-<N>.json``, skipped when it is newer than its checkpoint (the final
  snapshot, the model of ``last.pt``, is read from the run's full evaluation instead);
* :func:`time_to_fraction` reads the curve: the training seconds of the first snapshot whose
  Recall@1 reaches a fraction of the final one;
* the latency (:mod:`placecell.studies.compare_latency`) times single queries through the real
  path (load the scan, its eval view, embed or describe it, search the map's index);
* :func:`radius_curve` recomputes Recall@1 at any radius from an evaluation's ``retrievals.csv``;
  :func:`pooled_pr_curve` the precision–recall curve of its top-1 over all queries of all maps, and
  :func:`novelty_bands` how the top-1 fares by the distance from the query to the database.

Example::

    # curve: [{"step", "train_seconds", "recall@1": {...}}]
    curve = evaluate_snapshots(run_dir, radii=(2.0, 9.0, 18.0))
    t95 = time_to_fraction([(p["train_seconds"], p["recall@1"]["18"]) for p in curve], final=0.8)
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from placecell.console import track
from placecell.errors import DataError
from placecell.evaluation import metrics as M
from placecell.evaluation import schema
from placecell.evaluation.pr import f1_max, pr_curve
from placecell.evaluation.retrievals_csv import read_csv
from placecell.evaluation.schema import RECALL_1, query_set, radius_key, read_evaluation
from placecell.runs import atomic_write_json
from placecell.studies.runner import REDO_HINT

SNAPSHOT_EVALS = "eval-snapshots"
LATENCY_FILE = "latency.json"


def read_snapshots(run_dir: Path) -> list[dict[str, Any]]:
    """The run's snapshots.jsonl, one entry per step (a step written twice by a resumed run: the
    later line)."""
    path = Path(run_dir) / "snapshots.jsonl"
    if not path.is_file():
        return []
    by_step: dict[int, dict[str, Any]] = {}
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if not line.strip():
            continue
        try:
            entry = json.loads(line)
            by_step[int(entry["step"])] = entry
        except (ValueError, KeyError, TypeError) as exc:
            raise DataError(
                path,
                f"line {n} is not a snapshot record ({type(exc).__name__}: {exc})",
                "delete the run folder to redo this configuration",
            ) from None
    return [by_step[s] for s in sorted(by_step)]


def _point(snap: dict[str, Any]) -> dict[str, Any]:
    return {
        "step": int(snap["step"]),
        "epoch": snap.get("epoch"),
        "samples": snap.get("samples"),
        "train_seconds": float(snap["train_seconds"]),
        "checkpoint": snap["path"],
    }


def is_fresh(result: Path, source: Path) -> bool:
    return result.is_file() and result.stat().st_mtime_ns >= source.stat().st_mtime_ns


def _from_full_eval(path: Path, radii: Sequence[float]) -> dict[str, Any]:
    """The curve point of the final model from its full evaluation (the same matched val queries and
    MAR)."""
    val = query_set(read_evaluation(path, REDO_HINT), "val")
    if val is None:
        raise DataError(path, "the evaluation has no val queries", "evaluate the run again")
    get = lambda mm: {radius_key(r): schema.value(mm, r, RECALL_1) for r in radii}  # noqa: E731
    return {
        "n_queries": val["mean"]["n_queries"],
        RECALL_1: get(val["mean"]),
        "maps": {m: get(mm) for m, mm in val["maps"].items() if mm["n_queries"]},
        "from": str(path),
    }


def evaluate_snapshots(
    run_dir: Path,
    radii: Sequence[float] = (2.0, 9.0, 18.0),
    *,
    device: str = "cpu",
    workers: int = 0,
    final: tuple[int, Path] | None = None,
) -> list[dict[str, Any]]:
    """Val Recall@1 (mean over maps) of every snapshot of a run, evaluating only those without a
    fresh cache file.

    ``final``: (last step, its full evaluation's metrics.json); the snapshot of that step is the
    final model, so its point is read from that evaluation instead of embedding everything again.
    """
    from placecell.evaluation.evaluate import load_for_eval
    from placecell.evaluation.retrieval import EmbedSettings, quick_recall
    from placecell.models.trained import load_trained
    from placecell.runs import json_safe

    run_dir = Path(run_dir)
    data = None  # (dataset, split), opened at the first snapshot that needs scoring
    curve = []
    for snap in track(read_snapshots(run_dir), "snapshot evaluations", unit="snapshot"):
        ckpt = run_dir / snap["path"]
        out = run_dir / SNAPSHOT_EVALS / f"{Path(snap['path']).stem}.json"
        if (
            not ckpt.is_file() and out.is_file()
        ):  # the checkpoint was deleted after scoring: keep its score
            curve.append(json.loads(out.read_text(encoding="utf-8")))
            continue
        if not ckpt.is_file():
            raise DataError(
                ckpt,
                "snapshots.jsonl names this checkpoint but it does not exist",
                "delete the run folder to redo this configuration",
            )
        if (
            not is_fresh(out, ckpt)
            and final is not None
            and int(snap["step"]) == final[0]
            and is_fresh(final[1], ckpt)
        ):
            atomic_write_json(out, {**_point(snap), **_from_full_eval(final[1], radii)})
        elif not is_fresh(out, ckpt):
            if data is None:
                trained, dataset, split = load_for_eval(ckpt, device=device)
                data = (dataset, split)
            else:
                trained = load_trained(ckpt, device)
            embed = EmbedSettings.from_config(trained.config, workers=workers, device=device)
            got = quick_recall(
                trained.model, data[0], data[1], trained.config, embed=embed, radii=tuple(radii)
            )
            atomic_write_json(
                out,
                json_safe(
                    {
                        **_point(snap),
                        "n_queries": got["n_queries"],
                        RECALL_1: {radius_key(r): got[f"recall@1/{r:g}m"] for r in radii},
                        "maps": {
                            m: {radius_key(r): got[f"{m}/recall@1/{r:g}m"] for r in radii}
                            for m in {k.split("/")[0] for k in got if k.count("/") == 2}
                        },
                    }
                ),
            )
        curve.append(json.loads(out.read_text(encoding="utf-8")))
    return curve


def time_to_fraction(
    curve: Sequence[tuple[float, float | None]], final: float | None, fraction: float = 0.95
) -> float | None:
    """Training seconds of the first curve point (seconds, recall) with recall ≥ ``fraction`` ×
    ``final``.

    None when there is no final value or no point reaches it. No interpolation: the answer is a
    measured snapshot, so it is exact to within one snapshot interval.

    >>> time_to_fraction([(10.0, 0.2), (20.0, 0.5), (30.0, 0.58), (40.0, 0.6)], final=0.6)
    30.0
    """
    if final is None:
        return None
    goal = fraction * final
    for seconds, value in sorted(curve, key=lambda p: p[0]):
        if value is not None and value >= goal - 1e-12:
            return float(seconds)
    return None


def radius_curve(csv_path: Path, radii: Sequence[float], query_set: str = "val") -> dict[str, Any]:
    """Recall@1 at every radius of ``radii`` per map and their mean (MAR), from an evaluation's
    retrievals.csv.

    The distance (cell centre or exact pose) is the one the evaluation used (the file's meta line);
    only matched queries count, as in metrics.json, so the values at the evaluated radii are equal
    to it.
    """
    sub, meta = _read_set(csv_path, query_set)
    sub = sub.subset(sub.matched.astype(bool))
    dist, names = sub.dist(meta["distance"]), np.array(sub.map_name)
    maps = {m: [M.recall(dist[names == m], 1, r) for r in radii] for m in sorted(set(sub.map_name))}
    mean = [
        float(np.mean([v[i] for v in maps.values()])) if maps else None for i in range(len(radii))
    ]
    return {
        "radii": [float(r) for r in radii],
        "distance": meta["distance"],
        "maps": maps,
        "mean": mean,
    }


@lru_cache(maxsize=16)
def _parsed(path: str, mtime_ns: int, size: int) -> tuple[M.Retrievals, dict[str, Any]]:
    """A retrievals.csv parsed once per version of the file: the study's table is rebuilt after
    every step."""
    try:
        return read_csv(Path(path).read_text(encoding="utf-8"), path)
    except (OSError, ValueError) as exc:
        raise DataError(
            Path(path),
            f"cannot read the retrievals ({exc})",
            "delete the evaluation folder to redo it",
        ) from None


def _read_set(csv_path: Path, query_set: str) -> tuple[M.Retrievals, dict[str, Any]]:
    try:
        st = Path(csv_path).stat()
    except OSError as exc:
        raise DataError(
            Path(csv_path),
            f"cannot read the retrievals ({exc})",
            "delete the evaluation folder to redo it",
        ) from None
    ret, meta = _parsed(str(csv_path), st.st_mtime_ns, st.st_size)
    return ret.subset(np.array([s == query_set for s in ret.query_set], dtype=bool)), meta


def novelty_bands(
    csv_path: Path, near: float = 2.0, far: float = 18.0, query_set: str = "val"
) -> list[dict[str, Any]]:
    """How the top-1 fares by how new the query's place is, all maps pooled.

    Bands: matched (the paper's queries); unmatched with a database scan within ``near``; unmatched
    whose nearest database scan is ``near``–``far`` away; unmatched with none within ``far``. Per
    band: the count, the fraction whose top-1 lies within ``near`` and within ``far``, and the
    median top-1 score (what a loop-closure threshold has to separate).
    """
    sub, meta = _read_set(csv_path, query_set)
    radii = list(sub.radii)
    within = lambda r: sub.positives(meta["distance"])[:, radii.index(r)] > 0  # noqa: E731
    matched, close, reach = sub.matched.astype(bool), within(near), within(far)
    dist, top1 = sub.dist(meta["distance"]), sub.score[:, 0]
    bands = [
        ("matched", matched),
        (f"unmatched, a database scan within {near:g} m", ~matched & close),
        (f"unmatched, nearest database scan {near:g}–{far:g} m", ~matched & ~close & reach),
        (f"unmatched, none within {far:g} m", ~matched & ~reach),
    ]
    out = []
    for name, mask in bands:
        n = int(mask.sum())
        rate = lambda r, mask=mask, n=n: float(M.hits(dist[mask], 1, r).mean()) if n else None  # noqa: E731
        out.append(
            {
                "band": name,
                "queries": n,
                f"top1_within_{near:g}": rate(near),
                f"top1_within_{far:g}": rate(far),
                "median_score": float(np.nanmedian(top1[mask]))
                if n and not np.isnan(top1[mask]).all()
                else None,
            }
        )
    return out


def pooled_pr_curve(csv_path: Path, radius: float, query_set: str = "val") -> dict[str, Any]:
    """Precision and recall of the top-1 over the score threshold, all queries of every map pooled.

    Matched and unmatched queries alike, under the evaluation's distance, with the definitions of
    :mod:`placecell.evaluation.pr`. Pooling treats the maps as one drive, so its F1max differs from
    the per-map F1max that metrics.json averages (both are reported).
    """
    sub, meta = _read_set(csv_path, query_set)
    inputs = sub.top1_pr_inputs(radius, meta["distance"])
    curve, best = pr_curve(*inputs), f1_max(*inputs)
    return {
        "radius": float(radius),
        "distance": meta["distance"],
        "n_queries": len(sub),
        "n_unmatched": int((~sub.matched.astype(bool)).sum()),
        "positives": inputs[2],
        "precision": curve["precision"].tolist(),
        "recall": curve["recall"].tolist(),
        "f1max": best["f1max"],
    }
