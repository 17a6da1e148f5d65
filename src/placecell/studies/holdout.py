"""Hold one map out (the paper's out-of-domain future work), the four models as an ensemble, and the
model trained on all maps blindly — one resumable study.

Runs, each a folder ``<out>/<name>-<timestamp>/`` made by
:func:`placecell.studies.runner.ensure_run`:

* ``all-maps`` — the paper protocol on every map (the "train on all four blindly" model), scored
  on the paper split (``eval-last/``);
* ``holdout-<M>`` for each held-out map M — trained on the other maps only
  (``data.protocol=holdout``), scored on M's holdout split: database M's earlier ⌊0.9·N⌋ trainval
  keyframes, queries its later ones, in time order (``eval-last/``).

Further evaluations, each a full evaluation folder (metrics.json, retrievals.csv, plots) under
``<out>/evals/<model>_on_<split>/`` through :func:`placecell.evaluation.evaluate.evaluate_with`,
redone only when a checkpoint is newer or the members changed: the all-maps model on each M's
holdout split (the fair pair of the out-of-domain number: same scans, same K), each held-out model
on the paper split (all maps), and the ensembles of the held-out models (``mean``, ``concat``, see
:mod:`placecell.evaluation.ensemble`) on the paper split and on each holdout split.

The tables (:mod:`placecell.studies.holdout_report`) read every number from those metrics.json
files.

Example::

    result = run_holdout(
        "lite", "worlds/small", Path("runs/holdout"), overrides=["train.epochs=2"]
    )
    columns, rows = ood_table(result)
"""

from __future__ import annotations

from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from placecell import __version__
from placecell.config import Config, load_config
from placecell.console import info
from placecell.data.base import Dataset
from placecell.errors import ConfigError, DataError
from placecell.evaluation.ensemble import AGGREGATIONS, EnsembleRetriever, Member, ensemble_split
from placecell.evaluation.schema import (
    ALL,
    MEAN,
    PERCENT_KEYS,
    RECALL_1,
    Evaluation,
    groups,
    query_set,
    radius_key,
    read_evaluation,
    recall_key,
    value,
)
from placecell.runs import RunDir
from placecell.studies import provenance
from placecell.studies.holdout_report import ALL_MAPS, RADII, holdout_name, write_study
from placecell.studies.runner import (
    REDO_HINT,
    StudyRun,
    ensure_run,
    eval_device,
    read_json,
    training_numbers,
)
from placecell.tables import map_order

PAPER = "paper"
STUDY_KEYS = ("data.protocol", "data.holdout_map", "data.dataroot")
EVALS = "evals"


def ensemble_name(aggregation: str) -> str:
    return f"ensemble-{aggregation}"


def parse_maps(text: str | None) -> list[str] | None:
    """``"a,b"`` → ``["a", "b"]``; None or empty → None (every map)."""
    names = [m.strip() for m in (text or "").split(",") if m.strip()]
    return list(dict.fromkeys(names)) or None


def study_configs(
    config: Path | str | None,
    dataroot: Path | str,
    map_names: Sequence[str],
    maps: Sequence[str] | None = None,
    overrides: Sequence[str] = (),
) -> tuple[list[str], dict[str, Config]]:
    """The held-out maps and every run's config (``all-maps`` first), all checked before training.

    ``map_names`` are the dataset's maps; ``maps`` the ones to hold out (default: all).
    """
    root = Path(dataroot).resolve()
    for item in overrides:
        if item.partition("=")[0].strip() in STUDY_KEYS:
            raise ConfigError(
                f"override {item!r}",
                "the holdout study sets this key itself",
                "use --dataroot and --maps instead",
            )
    names = sorted(map_names, key=map_order)
    if len(names) < 2:
        raise DataError(
            root,
            f"hold-one-map-out needs at least two maps, the dataset has {names}",
            "use a dataset with several maps (the nuScenes layout has four)",
        )
    chosen = names if maps is None else list(maps)
    unknown = [m for m in chosen if m not in names]
    if unknown or not chosen:
        raise DataError(
            root,
            f"--maps names {unknown or 'no map'}; the dataset's maps are {', '.join(names)}",
            "pass --maps with names from this list, comma-separated",
        )
    base = load_config(config, [f"data.dataroot={root}", *overrides])
    missing = [r for r in RADII if r not in base.eval.radii]
    if missing:
        raise ConfigError(
            config or "defaults",
            f"eval.radii {base.eval.radii} lacks {missing}",
            "the holdout tables report 2, 9 and 18 m; keep them in eval.radii",
        )
    base.data.protocol = (
        PAPER  # the blind all-maps model uses the paper protocol whatever the config says
    )
    base.data.holdout_map = None
    cfgs = {ALL_MAPS: base}
    for m in chosen:
        cfg = base.model_copy(deep=True)
        cfg.data.holdout_map = m
        cfg.data.protocol = "holdout"
        cfgs[holdout_name(m)] = cfg
    return chosen, cfgs


def run_holdout(
    config: Path | str | None,
    dataroot: Path | str,
    out: Path,
    *,
    maps: Sequence[str] | None = None,
    overrides: Sequence[str] = (),
    query_set: str = "val",
    command: str | None = None,
) -> dict[str, Any]:
    """Train what is missing, evaluate what is stale, write holdout.md / .json / .png; returns
    holdout.json's content."""
    from placecell.data import open_dataset
    from placecell.evaluation.retrieval import QUERY_SETS

    if query_set not in QUERY_SETS:
        raise ConfigError(
            "--query-set",
            f"expected one of {', '.join(QUERY_SETS)}, got {query_set!r}",
            "val is the paper's; a map without test scans shows – for test",
        )
    out, root = Path(out), Path(dataroot).resolve()
    dataset = open_dataset(root)
    chosen, cfgs = study_configs(
        config, root, {r.map_name for r in dataset.records}, maps, overrides
    )
    out.mkdir(parents=True, exist_ok=True)
    runs: dict[str, StudyRun] = {}
    for i, (name, cfg) in enumerate(cfgs.items(), 1):
        info(f"[{i}/{len(cfgs)}] {name}")
        runs[name] = ensure_run(cfg, out, name)
    evals = ensure_evaluations(out, runs, chosen, dataset, cfgs[ALL_MAPS])
    header = {
        "command": command or provenance.command_line(),
        "machine": provenance.machine(),
        "config": str(config) if config is not None else None,
        "dataroot": str(dataroot),  # as given: the header's command runs from the same folder
        "overrides": list(overrides),
        "query_set": query_set,
    }
    result = collect(
        chosen, sorted({r.map_name for r in dataset.records}, key=map_order), runs, evals, header
    )
    write_study(result, out)
    return result


def evaluation_plan(maps: Sequence[str]) -> list[tuple[str, list[str], str | None, str]]:
    """The study's own evaluations: (model name, member run names, aggregation or None, split
    name)."""
    held = [holdout_name(m) for m in maps]
    plan: list[tuple[str, list[str], str | None, str]] = [
        (ALL_MAPS, [ALL_MAPS], None, h) for h in held
    ]
    plan += [(h, [h], None, PAPER) for h in held]
    for agg in AGGREGATIONS:
        plan += [(ensemble_name(agg), held, agg, s) for s in (PAPER, *held)]
    return plan


def eval_key(model: str, split: str) -> str:
    return f"{model} on {split}"


def ensure_evaluations(
    out: Path, runs: dict[str, StudyRun], maps: Sequence[str], dataset: Dataset, cfg: Config
) -> dict[str, dict[str, Any]]:
    """Every evaluation of the study,
    ``{key: {"model", "split", "file", "action"}}``; stale ones are redone.

    An evaluation folder is fresh when its metrics.json names the same checkpoints and is newer
    than each of them. Members are loaded once and cache their embeddings across evaluations.
    """
    from placecell.evaluation.evaluate import evaluate_with

    evals = {
        eval_key(ALL_MAPS, PAPER): _entry(
            ALL_MAPS, PAPER, runs[ALL_MAPS].eval_json, runs[ALL_MAPS].action
        )
    }
    for m in maps:
        h = holdout_name(m)
        evals[eval_key(h, h)] = _entry(h, h, runs[h].eval_json, runs[h].action)
    members: dict[str, Member] = {}
    splits: dict[str, Any] = {}
    device = eval_device(cfg)
    for model, names, agg, split_name in evaluation_plan(maps):
        folder = out / EVALS / f"{model}_on_{split_name}"
        checkpoints = [RunDir(runs[n].run_dir).last for n in names]
        action = "skipped"
        if not fresh(folder, checkpoints):
            for n, ckpt in zip(names, checkpoints):
                if n not in members:
                    members[n] = Member.load(ckpt, device, cfg.train.workers)
            if split_name not in splits:
                splits[split_name] = (
                    ensemble_split(dataset, cfg)
                    if split_name == PAPER
                    else ensemble_split(
                        dataset, cfg, holdout_map=split_name.removeprefix("holdout-")
                    )
                )
            method = (
                members[names[0]]
                if agg is None
                else EnsembleRetriever([members[n] for n in names], agg)
            )
            info(f"evaluating {model} on the {split_name} split")
            evaluate_with(
                method,
                dataset,
                splits[split_name],
                cfg.eval,
                folder,
                extra={"checkpoints": [str(c) for c in checkpoints], "study_model": model},
            )
            action = "evaluated"
        evals[eval_key(model, split_name)] = _entry(
            model, split_name, folder / "metrics.json", action
        )
    return evals


def _entry(model: str, split: str, path: Path, action: str) -> dict[str, Any]:
    return {"model": model, "split": split, "file": str(path), "action": action}


def fresh(folder: Path, checkpoints: Sequence[Path]) -> bool:
    """Whether ``folder/metrics.json`` was made from exactly ``checkpoints`` after their last
    write."""
    path = folder / "metrics.json"
    if not path.is_file() or read_json(path).get("checkpoints") != [str(c) for c in checkpoints]:
        return False
    return all(path.stat().st_mtime_ns >= Path(c).stat().st_mtime_ns for c in checkpoints)


# collecting the numbers ---------------------------------------------------------------------------
def numbers(ev: Evaluation, qset: str, name: str) -> dict[str, Any] | None:
    """Recall@1 and Recall@1 % at 2 / 9 / 18 m of one map (or ``"mean"``) of an evaluation; None
    when the evaluation has no such query set or map (Holland Village has no test scans on
    nuScenes)."""
    s = query_set(ev, qset)
    mm = None if s is None else groups(s).get(name)
    if mm is None:
        return None
    pk = PERCENT_KEYS[ev.get("percent_of", "classes")]
    out: dict[str, Any] = {"n_queries": mm.get("n_queries"), "k_1%": mm.get("k", {}).get(pk)}
    for r in RADII:
        out[radius_key(r)] = {
            RECALL_1: value(mm, r, RECALL_1),
            "recall@1%": value(mm, r, recall_key(pk)),
        }
    return out


OOD_COLUMNS = (  # (column key, model, split of the held-out map M; "M" stands for holdout-<M>)
    ("in-domain", ALL_MAPS, PAPER),
    ("all-maps, holdout split", ALL_MAPS, "M"),
    ("out-of-domain", "held-out", "M"),
    ("ensemble mean", ensemble_name("mean"), "M"),
    ("ensemble concat", ensemble_name("concat"), "M"),
)


def collect(
    maps: Sequence[str],
    all_maps: Sequence[str],
    runs: dict[str, StudyRun],
    evals: dict[str, dict[str, Any]],
    header: dict[str, Any],
) -> dict[str, Any]:
    """holdout.json's content: the runs, the evaluations and both tables' numbers, read from the
    files."""
    qset = header.get("query_set", "val")
    loaded = {k: read_evaluation(e["file"], REDO_HINT) for k, e in evals.items()}
    ood: dict[str, Any] = {}
    for m in maps:
        h = holdout_name(m)
        ood[m] = {
            col: numbers(
                loaded[eval_key(h if model == "held-out" else model, h if split == "M" else split)],
                qset,
                m,
            )
            for col, model, split in OOD_COLUMNS
        }
    for group, weigh in ((MEAN, False), (ALL, True)):
        ood[group] = {
            col: mean_numbers([ood[m][col] for m in maps], pooled=weigh)
            for col, _, _ in OOD_COLUMNS
        }
    paper_models = [
        ALL_MAPS,
        *(holdout_name(m) for m in maps),
        *(ensemble_name(a) for a in AGGREGATIONS),
    ]
    paper = {
        name: {model: numbers(loaded[eval_key(model, PAPER)], qset, name) for model in paper_models}
        for name in [*all_maps, MEAN]
    }
    paper[ALL] = {
        model: mean_numbers([paper[m][model] for m in all_maps if paper[m][model]], pooled=True)
        for model in paper_models
    }
    first = loaded[eval_key(ALL_MAPS, PAPER)]
    return {
        "format": "placecell-holdout",
        "version": 1,
        "placecell_version": __version__,
        "updated": datetime.now(UTC).isoformat(timespec="seconds"),
        **header,
        "maps": list(maps),
        "all_maps": list(all_maps),
        "radii": list(RADII),
        "percent_of": first.get("percent_of", "classes"),
        "distance": first["metrics"]["distance"],
        "description": {
            "paper": first["description"],
            "holdout": loaded[eval_key(holdout_name(maps[0]), holdout_name(maps[0]))][
                "description"
            ],
        },
        "runs": {
            name: {
                "run": str(r.run_dir),
                "action": r.action,
                "training": training_numbers(r.run_dir),
            }
            for name, r in runs.items()
        },
        "evaluations": {
            k: {**e, "num_classes": loaded[k]["num_classes"]} for k, e in evals.items()
        },
        "ood": ood,
        "paper": paper,
        "ood_columns": [c for c, _, _ in OOD_COLUMNS],
        "paper_models": paper_models,
    }


def mean_numbers(
    parts: Sequence[dict[str, Any] | None], pooled: bool = False
) -> dict[str, Any] | None:
    """Over the maps with matched queries, each Recall's unweighted mean (MAR: every map once) or,
    ``pooled``, its mean weighted by the maps' queries (every query once, so that a map of three
    queries cannot swing it); None when an evaluation is missing."""
    if not parts or any(p is None for p in parts):
        return None
    parts = [
        p for p in parts if p["n_queries"]
    ]  # as MAR: maps without matched queries do not count
    out: dict[str, Any] = {"n_queries": sum(p["n_queries"] for p in parts), "k_1%": None}
    for r in RADII:
        rk = radius_key(r)
        out[rk] = {}
        for key in (RECALL_1, "recall@1%"):
            values = [p[rk][key] for p in parts]
            weights = [p["n_queries"] if pooled else 1 for p in parts]
            out[rk][key] = (
                None
                if not values or None in values
                else sum(w * v for w, v in zip(weights, values)) / sum(weights)
            )
    return out
