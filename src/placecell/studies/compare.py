"""``placecell bench compare``: classification against contrastive on each encoder, and Scan
Context, on the same queries.

For each encoder × objective × seed one run in the study folder
(``<out>/pointnet2-classification-seed0-<timestamp>/``), built from one base config so that the
two objectives of an encoder differ in ``train.objective`` alone (the ``contrastive`` section is
set in both; the classification run does not use it). Range images take whole sweeps
(``augment.decimation=1``, as the ``lite-range-image`` preset). Each run:

1. a short pilot (``train.max_steps`` = a few steps) measures its steps per epoch and speed, from
   which ``train.snapshot_every`` is chosen for about ``snapshots`` snapshots over the training
   that the schedule (and ``--budget-minutes``, as ``train.max_minutes``) allows; the choice is
   kept in ``<run>/compare-plan.json``;
2. :func:`placecell.studies.runner.ensure_run` resumes it to the end and evaluates ``last.pt``
   fully (``eval-last/``);
3. every snapshot is scored on the val queries (:mod:`placecell.studies.compare_measure`).

Scan Context (training-free) is evaluated once in ``<out>/scan-context/`` with the same eval
settings and split. Query latency is measured on each method's first seed. The table
(:mod:`placecell.studies.compare_report`) is rewritten after every step; running the study again
with the same ``--out`` does only what is missing.

Example::

    points = plan(["pointnet2"], ["classification", "contrastive"], seeds=[0, 1, 2])
    result = run_compare("lite", "worlds/small", points, Path("runs/compare"),
                         budget_minutes=3, snapshots=4)
"""

from __future__ import annotations

import math
import traceback
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, get_args

from placecell.config import Config, ModelConfig, TrainConfig, load_config
from placecell.console import info, warn
from placecell.errors import ConfigError, DataError, PlacecellError
from placecell.runs import RunDir, atomic_write_json
from placecell.studies import provenance
from placecell.studies.compare_collect import SCAN_CONTEXT, collect
from placecell.studies.compare_latency import model_latency, scan_context_latency
from placecell.studies.compare_measure import LATENCY_FILE, evaluate_snapshots, read_snapshots
from placecell.studies.compare_report import write_compare
from placecell.studies.recipes import for_objective, recipe_overrides, sized
from placecell.studies.runner import (
    EVAL_FOLDER,
    REDO_HINT,
    StudyRun,
    ensure_run,
    eval_device,
    read_json,
    run_folders,
)
from placecell.training.logbook import read_training_metrics

ENCODERS = tuple(get_args(ModelConfig.model_fields["encoder"].annotation))
OBJECTIVES = tuple(get_args(TrainConfig.model_fields["objective"].annotation))
# what an encoder needs besides its name: a range image projects the whole sweep, and keeps the
# raw embedding and the decoders at lr 1 (the neck and lr 3 were measured on PointNet++ only)
ENCODER_OVERRIDES = {
    "pointnet2": [],
    "range_image": ["augment.decimation=1", "model.neck=none", "train.head_lr=1.0"],
}
PLAN_FILE = "compare-plan.json"
PILOT_STEPS = 20
CURVE_RADII = (2.0, 9.0, 18.0)


@dataclass(frozen=True)
class ComparePoint:
    """One trained configuration; ``name`` is its run folder's prefix, ``method`` its row in the
    table."""

    encoder: str
    objective: str
    seed: int
    recipe: str = ""  # a recipe of placecell.studies.recipes; "" is the config as it is

    @property
    def method(self) -> str:
        return f"{self.encoder}-{self.objective}" + (f"-{self.recipe}" if self.recipe else "")

    @property
    def name(self) -> str:
        return f"{self.method}-seed{self.seed}"

    def overrides(self) -> list[str]:
        return [
            f"model.encoder={self.encoder}",
            *ENCODER_OVERRIDES.get(self.encoder, []),
            f"train.objective={self.objective}",
            f"train.seed={self.seed}",
            *recipe_overrides(self.recipe),
        ]


SET_KEYS = (
    "data.dataroot",
    "model.encoder",
    "train.objective",
    "train.seed",
    "train.max_minutes",
    "train.snapshot_every",
)


def parse_names(text: str, allowed: Sequence[str], option: str) -> list[str]:
    """``"pointnet2,range_image"`` → the list, each checked against ``allowed`` (a ConfigError names
    the option)."""
    names = list(dict.fromkeys(v.strip() for v in text.split(",") if v.strip()))
    bad = [n for n in names if n not in allowed]
    if not names or bad:
        raise ConfigError(
            option,
            f"unknown {', '.join(map(repr, bad)) or 'empty list'}",
            f"choose from {', '.join(allowed)}",
        )
    return names


def plan(
    encoders: Sequence[str],
    objectives: Sequence[str],
    seeds: Sequence[int],
    recipes: Sequence[str] = ("",),
) -> list[ComparePoint]:
    """Every run, seed outermost: a killed compare has a whole comparison on its first seed
    early. Contrastive training runs each recipe's contrastive twin, the recipe with the same
    data and augmentation (:func:`~placecell.studies.recipes.contrastive_twin`)."""
    return list(
        dict.fromkeys(
            ComparePoint(e, o, s, mine)
            for s in seeds
            for e in encoders
            for o in objectives
            for r in recipes
            if (mine := for_objective(r, o)) is not None
        )
    )


def point_configs(
    config: Path | str | None,
    contrastive_config: Path | str | None,
    dataroot: Path | str,
    points: Sequence[ComparePoint],
    overrides: Sequence[str] = (),
    budget_minutes: float | None = None,
) -> list[Config]:
    """Every run's config, all checked before training; the contrastive section comes from
    ``contrastive_config``."""
    for item in overrides:
        if item.partition("=")[0].strip() in SET_KEYS:
            raise ConfigError(
                f"override {item!r}",
                "bench compare sets this key itself",
                "use --dataroot/--world, --encoders, --objectives, --seeds (train.seed in the "
                "config is the first seed), --budget-minutes and --snapshots instead",
            )
    section = (
        load_config(contrastive_config).contrastive if contrastive_config is not None else None
    )
    root = Path(dataroot).resolve()  # stored configs compare equal from any working folder
    budget = [f"train.max_minutes={float(budget_minutes)}"] if budget_minutes else []
    cfgs = []
    for p in points:
        cfg = load_config(config, [f"data.dataroot={root}", *p.overrides(), *overrides, *budget])
        if section is not None:
            cfg.contrastive = section.model_copy()
        cfgs.append(cfg)
    return cfgs


def snapshot_every(run: RunDir, cfg: Config, snapshots: int) -> int:
    """Steps between snapshots for about ``snapshots`` of them, from the pilot's steps per epoch and
    speed.

    The planned steps are the schedule's (epochs × steps per epoch, or train.max_steps), fewer when
    the budget (train.max_minutes at the pilot's steps per second) ends training earlier. The
    choice is written to ``<run>/compare-plan.json`` and reused, so a resumed run keeps it.
    """
    path = run.root / PLAN_FILE
    if path.is_file():
        return int(read_json(path)["snapshot_every"])
    metrics = read_training_metrics(run.metrics_json, REDO_HINT)
    planned = cfg.train.epochs * int(metrics["steps_per_epoch"])
    if cfg.train.max_steps is not None:
        planned = min(planned, cfg.train.max_steps)
    snaps = read_snapshots(run.root)
    rate = (
        snaps[-1]["step"] / snaps[-1]["train_seconds"]
        if snaps and snaps[-1]["train_seconds"] > 0
        else None
    )
    budget = cfg.train.max_minutes
    if budget and rate:
        planned = min(planned, max(int(rate * budget * 60), 1))
    every = max(math.ceil(planned / max(snapshots, 1)), 1)
    atomic_write_json(
        path,
        {
            "snapshot_every": every,
            "planned_steps": planned,
            "snapshots": snapshots,
            "steps_per_epoch": metrics["steps_per_epoch"],
            "pilot_steps_per_s": rate,
            "max_minutes": budget,
        },
    )
    return every


def ensure_point(
    cfg: Config, out: Path, name: str, snapshots: int, every: int | None = None
) -> StudyRun:
    """Pilot (when the configuration has no run yet), choose the snapshot interval, then train to
    the end and evaluate. ``every`` fixes the interval (steps) instead: no pilot."""
    from placecell.training.loop import train

    if every is None and cfg.train.max_steps == 0:
        every = 1  # the untrained model: nothing to pilot, its only snapshot is step 0
    if every is not None:
        full = cfg.model_copy(deep=True)
        full.train.snapshot_every = every
        return ensure_run(full, out, name)
    folders = run_folders(out, name)
    piloted = not folders or not RunDir(folders[0]).last.is_file()
    if piloted:
        pilot = cfg.model_copy(deep=True)
        pilot.run.runs_dir, pilot.run.name = Path(out), name
        limit = math.inf if cfg.train.max_steps is None else cfg.train.max_steps
        pilot.train.max_steps = int(max(1, min(PILOT_STEPS, limit // max(snapshots, 1))))
        pilot.train.snapshot_every = pilot.train.max_steps
        info(f"{name}: pilot of {pilot.train.max_steps} steps (speed and steps per epoch)")
        train(pilot)
        folders = run_folders(out, name)
        if not folders or not RunDir(folders[0]).last.is_file():
            raise DataError(out, f"the pilot of {name} wrote no last.pt", "see its train.log")
    full = cfg.model_copy(deep=True)
    full.train.snapshot_every = snapshot_every(RunDir(folders[0]), cfg, snapshots)
    done = ensure_run(full, out, name)
    if piloted:
        done.action = "trained"  # pilot and the rest: one training from scratch
    return done


def ensure_scan_context(cfg: Config, out: Path, *, latency_queries: int) -> Path:
    """Scan Context on the base config's split and eval settings in ``<out>/scan-context/`` (once),
    with its latency."""
    from placecell.data import open_dataset
    from placecell.evaluation.scan_context import evaluate_scan_context
    from placecell.places.protocols import make_split

    folder = out / SCAN_CONTEXT
    if (folder / "metrics.json").is_file() and (folder / LATENCY_FILE).is_file():
        return folder
    d = cfg.data
    dataset = open_dataset(d.dataroot)
    split = make_split(dataset.records, d.protocol, d.cell_size, d.split_unit, d.holdout_map)
    if not (folder / "metrics.json").is_file():
        info("Scan Context: evaluating (training-free)")
        evaluate_scan_context(dataset, split, cfg.eval, folder, workers=cfg.train.workers)
    scan_context_latency(
        dataset,
        split,
        folder / LATENCY_FILE,
        ks=cfg.eval.ks,
        n_queries=latency_queries,
        workers=cfg.train.workers,
    )
    return folder


def run_compare(
    config: Path | str | None,
    dataroot: Path | str,
    points: Sequence[ComparePoint],
    out: Path,
    overrides: Sequence[str] = (),
    *,
    contrastive_config: Path | str | None = None,
    budget_minutes: float | None = None,
    snapshots: int = 4,
    scan_context: bool = True,
    latency_queries: int = 200,
    command: str | None = None,
    snapshot_evals: bool = True,
    samples: int | None = None,
    snapshot_samples: int | None = None,
) -> dict[str, Any]:
    """Run (or finish) the whole comparison in ``out``; returns (and writes) compare.json's content.

    ``samples`` sizes every run's schedule to about that many training samples (its epochs from
    its own training set, which sweeps make larger), and ``snapshot_samples`` snapshots every
    that many samples: curves against samples seen, compute-matched across recipes.

    A run that fails with an error other than a data / config problem is recorded as failed and
    the comparison goes on; run again to retry it. ``snapshot_evals=False`` trains and evaluates
    the final models only: snapshots are still written, and runs whose snapshots are not scored
    yet have no time to 95 % until a later call scores them.
    """
    out = Path(out)
    if not points and not scan_context:
        raise ConfigError(
            out, "nothing to compare", "give --encoders and --objectives, or --scan-context"
        )
    cfgs = point_configs(config, contrastive_config, dataroot, points, overrides, budget_minutes)
    if samples:
        cfgs = [sized(cfg, samples) for cfg in cfgs]
    base = (
        cfgs[0]
        if cfgs
        else load_config(config, [f"data.dataroot={Path(dataroot).resolve()}", *overrides])
    )
    out.mkdir(parents=True, exist_ok=True)
    header = {
        "command": command or provenance.command_line(),
        "machine": provenance.machine(),
        "config": str(config) if config is not None else None,
        "contrastive_config": str(contrastive_config) if contrastive_config is not None else None,
        "dataroot": str(dataroot),  # as given: the header's command runs from the same folder
        "overrides": list(overrides),
        "budget_minutes": budget_minutes,
        "snapshots": snapshots,
        "scan_context": scan_context,
        "latency_queries": latency_queries,
        "pilot_steps": PILOT_STEPS,
        "snapshot_evals": snapshot_evals,
        "samples": samples,
        "snapshot_samples": snapshot_samples,
    }
    actions: dict[str, str] = {}
    errors: dict[str, str] = {}

    def attempt(name: str, job: Any) -> None:
        try:
            job()
        except PlacecellError:
            raise
        except Exception as exc:  # noqa: BLE001 - one broken run must not lose the rest of the study
            errors[name] = f"{type(exc).__name__}: {exc}"
            warn(f"{name} failed: {errors[name]}\n{traceback.format_exc(limit=3)}")
        write_compare(collect(out, points, header, actions, errors), out)

    if scan_context:
        attempt(
            SCAN_CONTEXT, lambda: ensure_scan_context(base, out, latency_queries=latency_queries)
        )
    for i, (point, cfg) in enumerate(zip(points, cfgs), 1):
        info(f"[{i}/{len(points)}] {point.name}")

        def job(point: ComparePoint = point, cfg: Config = cfg) -> None:
            every = max(snapshot_samples // cfg.train.batch_size, 1) if snapshot_samples else None
            done = ensure_point(cfg, out, point.name, snapshots, every)
            actions[point.name] = done.action
            steps = read_training_metrics(done.run_dir, REDO_HINT)["steps"]
            if snapshot_evals:
                evaluate_snapshots(
                    done.run_dir,
                    CURVE_RADII,
                    device=eval_device(cfg),
                    workers=cfg.train.workers,
                    final=(int(steps), done.eval_json),
                )

        attempt(point.name, job)
    from placecell.evaluation.evaluate import INDEX_FOLDER

    firsts: dict[str, tuple[ComparePoint, Config]] = {}
    for point, cfg in zip(points, cfgs):
        firsts.setdefault(point.method, (point, cfg))  # latency: each method's first seed
    for method, (point, cfg) in firsts.items():
        if point.name not in actions:  # failed
            continue
        run = RunDir(run_folders(out, point.name)[0])
        attempt(
            f"{method} latency",
            lambda run=run, cfg=cfg: model_latency(
                run.last,
                run.root / LATENCY_FILE,
                n_queries=latency_queries,
                device=eval_device(cfg),
                workers=cfg.train.workers,
                threads=cfg.train.threads,
                index_dir=run.root / EVAL_FOLDER / INDEX_FOLDER,
            ),
        )
    return read_json(out / "compare.json")
