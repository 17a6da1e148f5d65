"""Query latency for ``bench compare``: one scan embedded (or described) and searched, timed.

Each method is timed on the same queries with its first seed: the model's embedding plus the
FAISS search of the database index its evaluation kept (or Scan Context's description plus its
column-shift search), per query, written as ``latency.json`` beside the run.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from placecell.console import track, warn
from placecell.data.base import Dataset
from placecell.errors import PlacecellError, ScanError
from placecell.evaluation.retrieval import Retriever, SearchIndex
from placecell.places.protocols import Split
from placecell.runs import atomic_write_json
from placecell.studies.compare_measure import is_fresh


# latency ----------------------------------------------------------------------------------------
def _pick(records: Sequence[Any], n: int) -> list[Any]:
    """``n`` records spread evenly over the list (all when there are fewer)."""
    if len(records) <= n:
        return list(records)
    return [records[int(i)] for i in np.linspace(0, len(records) - 1, n).round().astype(int)]


def time_queries(
    dataset: Dataset,
    queries: Sequence[Any],
    encode_one: Callable[[np.ndarray, str], np.ndarray],
    index: SearchIndex,
    k: int,
    warmup: int = 5,
) -> dict[str, Any]:
    """Per query: load the scan, encode it (eval view + embed, or a descriptor), search its map;
    p50/p95 in ms.

    Scans that fail to load are counted (``load_failures``), not timed; queries of a map without a
    database are skipped. The first ``warmup`` queries are run but not timed.
    """
    parts: dict[str, list[float]] = {"load": [], "encode": [], "search": [], "encode+search": []}
    failures = 0
    usable = [q for q in queries if q.map_name in index.maps]
    for i, rec in enumerate(track([*usable[:warmup], *usable], "query latency", unit="query")):
        t0 = time.perf_counter()
        try:
            points = dataset.load(rec)
        except ScanError:
            failures += i >= warmup
            continue
        t1 = time.perf_counter()
        enc = encode_one(points, rec.token)
        t2 = time.perf_counter()
        index.search(rec.map_name, enc, k)
        t3 = time.perf_counter()
        if i >= warmup:
            for key, dt in zip(parts, (t1 - t0, t2 - t1, t3 - t2, t3 - t1)):
                parts[key].append(dt * 1e3)
    out: dict[str, Any] = {
        "queries": len(parts["load"]),
        "load_failures": int(failures),
        "k": int(k),
    }
    for key, values in parts.items():
        out[f"{key}_p50_ms"] = float(np.percentile(values, 50)) if values else None
        out[f"{key}_p95_ms"] = float(np.percentile(values, 95)) if values else None
    return out


def _latency_queries(split: Split, n_queries: int) -> list[Any]:
    """``n_queries`` val queries (matched or not) spread over every evaluated map."""
    return _pick(
        [q for m in split.eval_maps() for q in split.queries(m, "val", matched=None)], n_queries
    )


def _latency_index(method: Retriever, dataset: Dataset, split: Split) -> SearchIndex:
    """The method's index of the full database (every evaluated map), embedded here."""
    from placecell.evaluation.embed import surviving

    db = [r for m in split.eval_maps() for r in split.database(m)]
    enc, problems = method.encode(dataset, db, "latency: database")
    return method.index(enc, surviving(db, problems), split)


def _kept_index(folder: Path | None, checkpoint: Path, model: Any, split: Split) -> Any:
    """The index that the checkpoint's evaluation kept (``evaluate(keep_index=…)``), if it is this
    model's; else None."""
    from placecell.evaluation.index import PlaceIndex, model_checksum

    if folder is None or not is_fresh(folder / "schema.json", checkpoint):
        return None
    try:
        index = PlaceIndex.load(
            folder,
            expect_model_checksum=model_checksum(model),
            expect_class_checksum=split.classes.checksum(),
        )
    except PlacecellError as exc:
        warn(f"{exc}; embedding the database again for the latency")
        return None
    return index if set(split.eval_maps()) <= set(index.maps) else None


def model_latency(
    checkpoint: Path,
    out: Path,
    *,
    n_queries: int = 200,
    device: str = "cpu",
    workers: int = 0,
    threads: int | None = None,
    index_dir: Path | None = None,
) -> dict[str, Any]:
    """Latency of a trained model (cached in ``out``, redone when older than the checkpoint).

    ``index_dir``: the index folder its evaluation kept; searched as is instead of embedding the
    database again when it is newer than the checkpoint and holds this model's vectors.
    """
    from functools import partial

    import torch

    from placecell.evaluation.embed import embed_scan
    from placecell.evaluation.evaluate import load_for_eval
    from placecell.evaluation.retrieval import EmbedSettings, ModelRetriever

    if is_fresh(out, checkpoint):
        return json.loads(out.read_text(encoding="utf-8"))
    trained, dataset, split = load_for_eval(checkpoint, device=device)
    embed = EmbedSettings.from_config(trained.config, workers=workers, device=device)
    index = _kept_index(index_dir, checkpoint, trained.model, split)
    source = "kept by the evaluation" if index is not None else "embedded for the latency"
    if index is None:
        index = _latency_index(ModelRetriever(trained.model, embed), dataset, split)
    queries = _latency_queries(split, n_queries)
    one = partial(
        embed_scan,
        trained.model,
        decimation=embed.decimation,
        seed=embed.seed,
        num_points=embed.num_points,
        device=device,
    )
    before = torch.get_num_threads()
    try:
        if threads:
            torch.set_num_threads(threads)
        result = {
            **time_queries(dataset, queries, one, index, max(trained.config.eval.ks)),
            "threads": torch.get_num_threads(),
            "device": device,
            "index": index.schema["kind"],
            "index_source": source,
            "encoder_parameters": sum(p.numel() for p in trained.model.encoder.parameters()),
            "checkpoint": str(checkpoint),
        }
    finally:
        torch.set_num_threads(before)
    atomic_write_json(out, result)
    return result


def scan_context_latency(
    dataset: Dataset,
    split: Split,
    out: Path,
    *,
    ks: Sequence[int],
    n_queries: int = 200,
    workers: int = 0,
) -> dict[str, Any]:
    """Latency of Scan Context (describe + ring-key candidates + column-shift re-ranking), cached in
    ``out``."""
    from placecell.baselines.scan_context import ScanContext
    from placecell.evaluation.scan_context import ScanContextRetriever

    if out.is_file():
        return json.loads(out.read_text(encoding="utf-8"))
    method = ScanContextRetriever(ScanContext(), workers=workers)
    index, queries = _latency_index(method, dataset, split), _latency_queries(split, n_queries)
    result = {
        **time_queries(
            dataset, queries, lambda pts, _tok: method.sc.describe(pts)[None], index, max(ks)
        ),
        "index": index.schema["kind"],
    }
    atomic_write_json(out, result)
    return result
