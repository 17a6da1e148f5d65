"""One configuration of a study, resumable: find its run folder, finish its training, evaluate it
once.

A study (a sweep, a quality run) keeps each configuration's run in its own folder
``<study>/<name>-<timestamp>/``, made by :func:`placecell.training.loop.train` with
``run.runs_dir=<study>`` and ``run.name=<name>``. Running the study again looks the folder up by
name and does only what is missing:

* no run folder, or only folders that died before their first checkpoint → train from scratch;
* a run with ``last.pt`` whose training did not finish → ``train(cfg, resume=run)``, which
  continues to the same weights an uninterrupted run reaches;
* a finished run without an evaluation newer than its ``last.pt`` → evaluate ``last.pt``;
* otherwise nothing: the configuration is done and its numbers are read back from its files.

Studies score ``last.pt`` — the model at the end of its schedule — rather than a ``best.pt``
picked on the very validation queries it would then be scored on.

Example::

    cfg = load_config("lite", ["data.dataroot=/abs/worlds/small", "train.epochs=1"])
    done = ensure_run(cfg, Path("runs/sweep-x"), "emb256-dec20-normon-seed0")
    numbers = training_numbers(done.run_dir)      # epoch time, train time, parameters
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from placecell.config import Config, load_config
from placecell.console import info
from placecell.errors import ConfigError
from placecell.evaluation.schema import read_metrics_file
from placecell.runs import RunDir
from placecell.training.logbook import read_training_metrics
from placecell.training.snapshots import stop_status

EVAL_FOLDER = "eval-last"
# Keys that change how a run executes or how far it goes, not what it trains (a run resumes to the
# same weights whatever they are; snapshots are copies of the weights on the way), so a run made
# with other values still counts as this configuration's run. The stop keys (max_steps, max_minutes)
# are checked by training_done instead: a run stopped earlier than asked is resumed.
NEUTRAL_KEYS = (
    "run.",
    "train.max_steps",
    "train.max_minutes",
    "train.checkpoint_every",
    "train.snapshot_every",
    "train.log_every",
    "train.workers",
    "train.threads",
    "train.val_every",
)


@dataclass
class StudyRun:
    """A configuration's run folder, its evaluation's metrics.json, and what this call had to do."""

    name: str
    run_dir: Path
    eval_json: Path
    action: str  # "trained", "resumed", "evaluated" or "skipped"


REDO_HINT = "delete the run folder to redo this configuration"


def read_json(path: Path) -> dict[str, Any]:
    """A study's own JSON file; a torn or foreign one is a clear error naming the file."""
    return read_metrics_file(path, REDO_HINT)


def run_folders(folder: Path, name: str) -> list[Path]:
    """The run folders of configuration ``name`` in a study folder, best candidate first.

    A folder holding ``last.pt`` beats one without; among equals the newest (its timestamp) wins.
    """
    pattern = re.compile(rf"^{re.escape(name)}-\d{{8}}-\d{{6}}(-\d+)?$")
    found = (
        [p for p in folder.iterdir() if p.is_dir() and not p.is_symlink() and pattern.match(p.name)]
        if folder.is_dir()
        else []
    )
    return sorted(found, key=lambda p: (RunDir(p).last.is_file(), p.name), reverse=True)


def _flat(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in d.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def config_differences(a: Config, b: Config) -> list[str]:
    """The keys (dotted) whose values differ between two configs, leaving out the NEUTRAL_KEYS."""
    fa, fb = _flat(a.model_dump(mode="json")), _flat(b.model_dump(mode="json"))
    keys = sorted(
        k for k in set(fa) | set(fb) if not k.startswith(NEUTRAL_KEYS) and fa.get(k) != fb.get(k)
    )
    return [f"{k}: {fa.get(k)!r} in the run, {fb.get(k)!r} now" for k in keys]


def check_same_config(run: RunDir, cfg: Config) -> None:
    """Refuse to count a run made with other settings as this configuration's run."""
    diff = config_differences(load_config(run.config), cfg)
    if diff:
        raise ConfigError(
            run.config,
            f"this run was made with other settings ({'; '.join(diff[:4])}"
            f"{' …' if len(diff) > 4 else ''})",
            "re-run the study with its original settings, or give it a new --out folder",
        )


def training_done(run: RunDir, cfg: Config) -> bool:
    """Whether the run trained as far as ``cfg`` asks: all epochs, or its ``train.max_steps`` or
    ``train.max_minutes``.

    A run stopped by a limit that ``cfg`` does not set (or sets higher) is not done: it resumes.
    """
    if not run.last.is_file() or not run.metrics_json.is_file():
        return False
    status = read_training_metrics(run.metrics_json, REDO_HINT).get("status", "")
    limits = {
        stop_status(key, value)
        for key in ("max_steps", "max_minutes")
        if (value := getattr(cfg.train, key)) is not None
    }
    return status == "finished" or status in limits


def evaluated(run: RunDir) -> bool:
    """Whether ``eval-last/metrics.json`` exists and was written after the final ``last.pt``."""
    path = run.root / EVAL_FOLDER / "metrics.json"
    return path.is_file() and path.stat().st_mtime_ns >= run.last.stat().st_mtime_ns


def eval_device(cfg: Config) -> str:
    """The device the run trained on also embeds for its evaluation."""
    if cfg.train.device != "auto":
        return cfg.train.device
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"


def ensure_run(cfg: Config, folder: Path, name: str) -> StudyRun:
    """Train (or resume) and evaluate configuration ``name`` in study folder ``folder``, doing only
    what is missing."""
    from placecell.evaluation.evaluate import evaluate_checkpoint
    from placecell.training.loop import train

    cfg = cfg.model_copy(deep=True)
    cfg.run.runs_dir, cfg.run.name = Path(folder), name
    candidates = run_folders(Path(folder), name)
    run = RunDir(candidates[0]) if candidates and RunDir(candidates[0]).last.is_file() else None
    action = "skipped"
    if run is not None:
        check_same_config(run, cfg)
    if run is None:
        if candidates:
            info(f"{name}: {candidates[0].name} stopped before its first checkpoint; training anew")
        run, action = RunDir(train(cfg)), "trained"
    elif not training_done(run, cfg):
        info(f"{name}: resuming {run.name} from its last.pt")
        train(cfg, resume=run.root)
        action = "resumed"
    if not evaluated(run):
        evaluate_checkpoint(
            run.last,
            out_dir=run.root / EVAL_FOLDER,
            device=eval_device(cfg),
            workers=cfg.train.workers,
        )
        action = "evaluated" if action == "skipped" else action
    return StudyRun(name, run.root, run.root / EVAL_FOLDER / "metrics.json", action)


def training_numbers(run_dir: Path) -> dict[str, Any]:
    """Epoch time (mean over epochs), training time (their sum), parameters and epochs, from
    metrics.json.

    Times are the training loop's own (data loading, forward, backward, optimiser), without
    validation or checkpoint writes; an epoch interrupted and resumed counts its resumed part. A run
    stopped inside its first epoch (``train.max_steps``, ``train.max_minutes``) has no epoch
    history: its training time is the run's accumulated ``train_seconds``.
    """
    path = RunDir(Path(run_dir)).metrics_json
    data = read_training_metrics(path, REDO_HINT)
    seconds = [float(h["seconds"]) for h in data.get("history", [])]
    rates = [float(h["samples_per_s"]) for h in data.get("history", [])]
    return {
        "metrics_file": str(path),
        "status": data.get("status"),
        "epochs": len(seconds),
        "steps": data.get("steps"),
        "parameters": data.get("parameters"),
        "num_classes": data.get("num_classes"),
        "train_scans": data.get("train_scans"),
        "epoch_s": sum(seconds) / len(seconds) if seconds else None,
        "train_s": sum(seconds)
        if seconds
        else data.get("train_seconds"),  # stopped mid-epoch: no history
        "samples_per_s": sum(r * s for r, s in zip(rates, seconds)) / sum(seconds)
        if seconds
        else None,
    }
