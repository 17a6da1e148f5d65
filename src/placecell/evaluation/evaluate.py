"""Evaluate a model: embed databases and queries, retrieve per map with FAISS, score, write files.

The paper's in-domain evaluation (section 3.5.2), extended: the database scans of each map form that
map's index; every val (and, separately, test) query of map m is searched against map m only; the
top K = max(10, 1 % of classes, 1 % of each database, 1 % of queries) come back;
:mod:`placecell.evaluation.metrics` turns them into Recall@K at 2/5/9/18/25 m, chance level, MAR and
F1max. An output folder gets::

    metrics.json      everything (``"metrics"`` is exactly what recompute_from_csv returns)
    metrics.md        the paper's table layout (Recall@1 / Recall@1 % per map + mean), then all
                      numbers
    retrievals.csv    one row per query with its top K (format in the file's ``#`` header)
    plots/            recall_vs_k_<set>.png, recall_vs_radius_<set>.png, pr_<set>.png

A method that is not a model (Scan Context, :mod:`placecell.evaluation.scan_context`) goes through
the same path as a :class:`Retriever` (encode scans, index them per map) handed to
:func:`evaluate_with`, so its files and numbers are directly comparable.

Example::

    result = evaluate(
        model, dataset, split, cfg.eval, "runs/x/eval", embed=EmbedSettings(decimation=20)
    )
    again = recompute_from_csv("runs/x/eval/retrievals.csv")   # == result["metrics"]
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import asdict
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from placecell import __version__
from placecell.data.base import Dataset, ProblemLog, problem_summary
from placecell.errors import DataError
from placecell.evaluation import metrics as M
from placecell.evaluation import plots
from placecell.evaluation.index import PlaceIndex
from placecell.evaluation.markdown import headline_radius, render_markdown
from placecell.evaluation.retrieval import (
    QUERY_SETS,
    EmbedSettings,
    EvalSource,
    ModelRetriever,
    Retriever,
    build_index,
    embed_queries,
    embed_settings,
    eval_setting,
    retrieve,
)
from placecell.evaluation.retrievals_csv import read_csv, write_csv
from placecell.evaluation.schema import pr_key
from placecell.models.place_model import PlaceModel
from placecell.places.protocols import Split
from placecell.runs import atomic_write_json, atomic_write_text, json_safe

INDEX_FOLDER = "index"  # the database index an evaluation of a checkpoint keeps beside metrics.json


def evaluate(
    model: PlaceModel,
    dataset: Dataset,
    split: Split,
    cfg_eval: EvalSource,
    out_dir: Path | str,
    *,
    embed: EmbedSettings | None = None,
    index_kind: str = "exact",
    extra: dict[str, Any] | None = None,
    keep_index: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Full evaluation of ``model`` on ``split``; writes the output folder and returns
    metrics.json's content.

    ``cfg_eval`` is a :class:`placecell.config.EvalConfig` (radii, ks, distance, percent_of,
    decimation_seed, batch_size), a whole Config (then its augment settings embed too), or None
    for the defaults; ``embed`` sets the decimation and number of points (its seed and batch size
    are taken from an EvalConfig when one is given). ``extra`` is added to metrics.json.
    ``keep_index`` (entries for its schema): also save the database index as ``<out_dir>/index/``,
    which ``placecell localize --index`` serves and query latency reuses without embedding again.
    """
    return evaluate_with(
        ModelRetriever(model, embed_settings(embed, cfg_eval), index_kind),
        dataset,
        split,
        cfg_eval,
        out_dir,
        extra=extra,
        keep_index=keep_index,
    )


def evaluate_with(
    method: Retriever,
    dataset: Dataset,
    split: Split,
    cfg_eval: EvalSource,
    out_dir: Path | str,
    *,
    extra: dict[str, Any] | None = None,
    keep_index: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """:func:`evaluate` for any :class:`Retriever`: the same retrieval, metrics and files."""
    out_dir = Path(out_dir)
    radii = tuple(float(r) for r in eval_setting(cfg_eval, "radii", M.RADII))
    ks = tuple(int(k) for k in eval_setting(cfg_eval, "ks", M.FIXED_KS))
    distance = eval_setting(cfg_eval, "distance", "cell")
    timing: dict[str, float] = {}
    t0 = time.perf_counter()
    index, problems = build_index(method, dataset, split)
    timing["embed_database_s"] = time.perf_counter() - t0
    sets = []
    for which in QUERY_SETS:
        t0 = time.perf_counter()
        recs, flags, emb, qp = embed_queries(method, dataset, split, which)
        problems.problems += qp.problems
        timing[f"embed_{which}_s"] = time.perf_counter() - t0
        if recs:
            sets.append((which, recs, flags, emb))
    if not sets:
        raise DataError(
            dataset.root,
            "the split has no val or test queries that could be loaded",
            "check the protocol and the dataset (placecell stats prints the split)",
        )
    counts = [
        int(sum(1 for r, f in zip(recs, flags) if f and r.map_name == m))
        for _, recs, flags, _ in sets
        for m in split.eval_maps()
    ]
    k = M.k_needed(split.classes.num_classes, list(index.schema["counts"].values()), counts, ks)
    t0 = time.perf_counter()
    ret = M.Retrievals.concat(
        [retrieve(index, emb, recs, flags, which, k, radii) for which, recs, flags, emb in sets]
    )
    timing["retrieve_s"] = time.perf_counter() - t0
    meta = {
        "format": "placecell-retrievals",
        "version": 1,
        "num_classes": split.classes.num_classes,
        "distance": distance,
        "ks": list(ks),
        "k_retrieved": k,
        "score": index.schema["score"],
    }
    result = {
        "placecell_version": __version__,
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "dataset": {
            "name": getattr(dataset, "name", ""),
            "root": str(getattr(dataset, "root", "")),
            "kind": getattr(dataset, "kind", ""),
        },
        "protocol": split.protocol,
        "split_unit": split.split_unit,
        "holdout_map": split.holdout_map,
        "description": split.description,
        "model_checksum": index.schema["model_checksum"],
        "class_checksum": split.classes.checksum(),
        "num_classes": split.classes.num_classes,
        "cell_size": split.classes.cell_size,
        "percent_of": eval_setting(cfg_eval, "percent_of", "classes"),
        "index": {
            "kind": index.schema["kind"],
            "metric": index.schema["metric"],
            "counts": index.schema["counts"],
        },
        **method.describe(),
        "k_retrieved": k,
        "timing": timing,
        "problems": problem_summary(problems),
        "metrics": json_safe(M.summarize(ret, split.classes.num_classes, distance, ks)),
        "out_dir": str(out_dir),
        **(extra or {}),
    }
    write_outputs(result, ret, meta, out_dir)
    if keep_index is not None:
        index.schema.update(keep_index)
        index.schema["match_threshold"] = json_safe(match_thresholds(result["metrics"], radii))
        index.save(out_dir / INDEX_FOLDER)
    return result


def match_thresholds(metrics: dict[str, Any], radii: Sequence[float]) -> dict[str, Any]:
    """Per map, the score at which the validation queries' top-1 reaches F1max (at 18 m, or the
    largest radius below it): the service's "this place is on the map" line."""
    radius = max((r for r in radii if r <= 18.0), default=max(radii))
    rk = f"{float(radius):g}"
    maps = metrics.get("sets", {}).get("val", {}).get("maps", {})
    return {
        "radius": radius,
        "query_set": "val",
        "rule": "F1max of the top-1 score",
        "maps": {
            name: m["radii"][rk].get(pr_key("threshold"))
            for name, m in maps.items()
            if rk in m["radii"]
        },
    }


def write_outputs(result: dict, ret: M.Retrievals, meta: dict, out_dir: Path) -> None:
    """retrievals.csv, metrics.json, metrics.md and the plots, each written atomically."""
    plot_dir = out_dir / "plots"
    distance = result["metrics"]["distance"]
    files = {
        "retrievals": str(out_dir / "retrievals.csv"),
        "metrics_json": str(out_dir / "metrics.json"),
        "metrics_md": str(out_dir / "metrics.md"),
        "plots": [],
    }
    atomic_write_text(out_dir / "retrievals.csv", write_csv(ret, meta))
    radius = float(headline_radius(list(ret.radii)))
    for qset in sorted(set(ret.query_set)):
        sub = ret.subset(np.array([s == qset for s in ret.query_set]))
        files["plots"] += [
            str(p)
            for p in (
                plots.recall_vs_k(
                    sub,
                    plot_dir / f"recall_vs_k_{qset}.png",
                    radius,
                    distance,
                    f"{qset}: Recall@K within {radius:g} m",
                ),
                plots.recall_vs_radius(
                    sub,
                    plot_dir / f"recall_vs_radius_{qset}.png",
                    1,
                    distance,
                    f"{qset}: Recall@1 vs radius",
                ),
                plots.precision_recall(
                    sub,
                    plot_dir / f"pr_{qset}.png",
                    radius,
                    distance,
                    f"{qset}: precision-recall within {radius:g} m",
                ),
            )
        ]
    result["files"] = files
    atomic_write_text(out_dir / "metrics.md", render_markdown(result))
    atomic_write_json(out_dir / "metrics.json", result)


def recompute_from_csv(path: Path | str) -> dict[str, Any]:
    """Every metric again from ``retrievals.csv`` alone; equals metrics.json's ``"metrics"``."""
    path = Path(path)
    if not path.is_file():
        raise DataError(
            path, "no such retrievals file", "pass the retrievals.csv of an evaluation folder"
        )
    try:
        ret, meta = read_csv(path.read_text(encoding="utf-8"), str(path))
    except ValueError as exc:
        raise DataError(
            path, str(exc).removeprefix(f"{path}: "), "pass a file written by placecell evaluate"
        ) from None
    return json_safe(
        M.summarize(ret, int(meta["num_classes"]), meta["distance"], tuple(meta["ks"]))
    )


def load_for_eval(
    checkpoint: Path | str,
    dataroot: Path | str | None = None,
    device: str = "cpu",
    allow_other_data: bool = False,
) -> tuple[Any, Any, Any]:
    """The trained model of a checkpoint (or run folder), its dataset and the run's split of it.

    The split must give the class set the model was trained with, unless ``allow_other_data``
    (out-of-domain evaluation on another dataset).
    """
    from placecell.data import open_dataset
    from placecell.models.trained import load_trained
    from placecell.places.protocols import make_split

    trained = load_trained(checkpoint, device)
    d = trained.config.data
    dataset = open_dataset(Path(dataroot) if dataroot is not None else d.dataroot)
    split = make_split(dataset.records, d.protocol, d.cell_size, d.split_unit, d.holdout_map)
    if not allow_other_data and split.classes.checksum() != trained.classes.checksum():
        raise DataError(
            dataset.root,
            f"this data gives {split.classes.num_classes} classes (checksum "
            f"{split.classes.checksum()[:12]}…), the checkpoint {trained.path} was trained on "
            f"{trained.classes.num_classes} ({trained.classes.checksum()[:12]}…)",
            f"evaluate on the run's dataroot ({d.dataroot}) or pass --allow-other-data for "
            "out-of-domain evaluation",
        )
    return trained, dataset, split


def evaluate_checkpoint(
    checkpoint: Path | str,
    *,
    dataroot: Path | str | None = None,
    out_dir: Path | str | None = None,
    device: str = "cpu",
    workers: int = 0,
    index_kind: str = "exact",
    allow_other_data: bool = False,
) -> dict[str, Any]:
    """:func:`evaluate` a checkpoint or run folder with the run's own settings.

    ``out_dir`` defaults to ``<run>/eval-<checkpoint name>/`` (beside ``checkpoints/``).
    """
    from placecell.runs import find_run

    trained, dataset, split = load_for_eval(checkpoint, dataroot, device, allow_other_data)
    if out_dir is None:
        try:
            out_dir = find_run(trained.path).root / f"eval-{trained.path.stem}"
        except DataError:
            out_dir = trained.path.parent / f"eval-{trained.path.stem}"
    embed = EmbedSettings.from_config(trained.config, workers=workers, device=device)
    return evaluate(
        trained.model,
        dataset,
        split,
        trained.config.eval,
        out_dir,
        embed=embed,
        index_kind=index_kind,
        extra={"checkpoint": {"path": str(trained.path), "epoch": trained.epoch}},
        keep_index=_index_provenance(embed, trained.path),
    )


def index_checkpoint(
    checkpoint: Path | str,
    dataroot: Path | str | None,
    out: Path | str,
    *,
    kind: str = "exact",
    device: str = "cpu",
    workers: int = 0,
) -> tuple[PlaceIndex, ProblemLog]:
    """Embed the split's database scans with a checkpoint's model and save the index folder at
    ``out``."""
    trained, dataset, split = load_for_eval(checkpoint, dataroot, device)
    embed = EmbedSettings.from_config(trained.config, workers=workers, device=device)
    index, problems = build_index(ModelRetriever(trained.model, embed, kind), dataset, split)
    index.schema.update(_index_provenance(embed, trained.path))
    index.save(out)
    return index, problems


def _index_provenance(embed: EmbedSettings, checkpoint: Path) -> dict[str, Any]:
    """What an index folder records of how its vectors were made (localize embeds queries the same
    way)."""
    return {"embedding": asdict(embed), "checkpoint": str(checkpoint)}
