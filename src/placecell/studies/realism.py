"""The calibration study of the simulator: how much each street effect costs the methods.

For each variant of the world (``street``: every effect; ``clean``: none; ``no-<effect>``: all
but one) the study simulates the world, scores Scan Context under each protocol and, for the
variants named in ``models``, trains the lite model with both objectives for a fixed budget and
scores it the same way. Every number is recomputed from the evaluation's ``retrievals.csv``.
Worlds are reused when complete and can be deleted after scoring (``keep_worlds=False``) so that a
10 GB benchmark world never waits beside the next one. The study folder is resumable: a variant
whose evaluations exist is read back, not redone.

Example::

    result = run_realism(Path("runs/realism"), profile="small", variants=["street", "clean"])
    columns, rows = realism_table(result)
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from placecell import __version__
from placecell.config import Config, load_config
from placecell.console import info
from placecell.data import open_dataset
from placecell.evaluation.evaluate import recompute_from_csv
from placecell.evaluation.scan_context import evaluate_scan_context
from placecell.evaluation.schema import (
    MEAN,
    RECALL_1,
    groups,
    pooled_recall,
    radius_key,
    value,
)
from placecell.places.protocols import make_split
from placecell.runs import RunDir
from placecell.sim.realism import EFFECTS, Realism
from placecell.sim.simulate import read_marker, simulate
from placecell.studies import provenance
from placecell.studies.realism_revisits import revisit_breakdown
from placecell.studies.runner import REDO_HINT, ensure_run
from placecell.training.logbook import read_training_metrics

__all__ = ["run_realism", "score_world", "variant", "all_key", "VARIANTS", "RADII", "OBJECTIVES"]

RADII = (2.0, 9.0, 18.0)
PROTOCOLS = ("paper", "autoplace")
OBJECTIVES = {"classification": "lite", "contrastive": "lite-contrastive"}
VARIANTS = ("street", "clean", *(f"no-{e}" for e in EFFECTS))


def variant(name: str) -> Realism:
    """``street``, ``clean`` or ``no-<effect>`` as a :class:`Realism`; a clear error otherwise."""
    if name in ("street", "clean"):
        return Realism.preset(name)
    if name.startswith("no-") and name[3:] in EFFECTS:
        return Realism.preset("street", off=[name[3:]])
    raise ValueError(f"unknown variant {name!r}; choose from {', '.join(VARIANTS)}")


def _recalls(eval_dir: Path, query_set: str) -> dict[str, float | None]:
    """Recall@1 at :data:`RADII` recomputed from ``retrievals.csv``: the mean over maps under
    ``"2"``, ``"9"``, ``"18"`` and over all queries, each once, under :func:`all_key`."""
    s = recompute_from_csv(eval_dir / "retrievals.csv")["sets"][query_set]
    everyone = pooled_recall(groups(s))
    out = {f"{r:g}": value(s[MEAN], r, RECALL_1) for r in RADII}
    return out | {all_key(r): everyone.get(radius_key(r)) for r in RADII}


def all_key(radius: float) -> str:
    """The key of Recall@1 over all queries at ``radius`` beside the mean over maps."""
    return f"all {radius:g}"


def _scan_context(root: Path, protocol: str, out: Path) -> None:
    if (out / "retrievals.csv").is_file():
        return
    dataset = open_dataset(root)
    split = make_split(dataset.records, protocol, 1.0, "keyframe")
    cfg_eval = Config.model_validate({"data": {"protocol": protocol}}).eval
    evaluate_scan_context(dataset, split, cfg_eval, out)


def _world_stats(root: Path) -> dict[str, Any]:
    """Points per sweep and annotations per keyframe of a written world."""
    marker = read_marker(root) or {}
    boxes = keyframes = 0
    for version in ("v1.0-trainval", "v1.0-test"):
        table = root / version / "sample_annotation.json"
        if table.is_file():
            boxes += len(json.loads(table.read_text()))
        keyframes += sum(
            c.get(version.split("-")[1], 0) for c in marker.get("keyframes", {}).values()
        )
    sweeps = max(int(marker.get("sweeps_written", 0)), 1)
    return {
        "points_per_sweep": round(int(marker.get("points", 0)) / sweeps),
        "boxes_per_keyframe": round(boxes / max(keyframes, 1), 1),
        "keyframes": keyframes,
        "gigabytes": round(int(marker.get("bytes", 0)) / 1e9, 2),
    }


def _table1(root: Path) -> dict[str, Any]:
    """The paper protocol's Table 1 ratios of a written world: the share of validation queries
    without a training scan in their cell, and classes per training scan (about 1/3 and 1/2 on
    nuScenes, the paper's Table 1)."""
    split = make_split(open_dataset(root).records, "paper")
    val = sum(len(split.queries(m, "val", None)) for m in split.maps)
    kept = sum(len(split.queries(m, "val", True)) for m in split.maps)
    train = len(split.train_records())
    return {
        "val_queries": val,
        "val_matched": kept,
        "val_unmatched_share": round(1 - kept / max(val, 1), 3),
        "classes_per_scan": round(split.classes.num_classes / max(train, 1), 3),
    }


def _models(
    root: Path, folder: Path, overrides: Sequence[str], query_set: str
) -> dict[str, dict[str, dict[str, Any]]]:
    """Both objectives under both protocols, each a fixed-budget run in ``folder``, with the
    mean training loss of every epoch."""
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for objective, preset in OBJECTIVES.items():
        for protocol in PROTOCOLS:
            cfg = load_config(
                preset, [f"data.dataroot={root.resolve()}", f"data.protocol={protocol}", *overrides]
            )
            done = ensure_run(cfg, folder, f"{objective}-{protocol}")
            scores: dict[str, Any] = dict(_recalls(done.eval_json.parent, query_set))
            history = read_training_metrics(RunDir(done.run_dir).metrics_json, REDO_HINT)
            losses = [float(h["loss"]) for h in history.get("history", [])]
            scores["loss_by_epoch"] = losses  # a fixed budget: say how far training went
            out.setdefault(objective, {})[protocol] = scores
    return out


def run_realism(
    out: Path,
    profile: str = "small",
    seed: int = 0,
    variants: Sequence[str] = VARIANTS,
    models: Sequence[str] = (),
    model_overrides: Sequence[str] = ("train.epochs=3",),
    keep_worlds: bool = True,
    query_set: str = "val",
    command: str = "",
) -> dict[str, Any]:
    """Simulate and score every variant; writes ``realism.json`` after each one and returns it."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for name in list(variants) + list(models):
        variant(name)  # unknown names fail before hours of work
    path = out / "realism.json"
    result: dict[str, Any] = json.loads(path.read_text()) if path.is_file() else {}
    result.update(
        profile=profile,
        seed=seed,
        query_set=query_set,
        radii=list(RADII),
        protocols=list(PROTOCOLS),
        model_overrides=list(model_overrides),
        placecell_version=__version__,
        machine=provenance.machine(),
        command=command,
    )
    rows = result.setdefault("variants", {})
    for name in variants:
        realism = variant(name)
        root = out / "worlds" / name
        row = rows.get(name, {})
        scored = all(
            (out / name / f"scan-context-{p}" / "retrievals.csv").is_file() for p in PROTOCOLS
        )
        if not scored:
            info(f"[bold]{name}[/bold]: simulating the {profile} world ({realism.name})")
            started = time.perf_counter()
            simulate(profile, seed, root, realism=realism)
            row["simulate_seconds"] = row.get("simulate_seconds") or round(
                time.perf_counter() - started, 1
            )
            scores = score_world(root, out / name, query_set)
            row.update({k: scores[k] for k in ("world", "table1", "revisits")})
            row["cpus"] = os.cpu_count()
        elif name in models and "models" not in row and not root.is_dir():
            info(f"[bold]{name}[/bold]: simulating the {profile} world again for the models")
            simulate(profile, seed, root, realism=realism)  # the same seed gives the same bytes
        if root.is_dir():  # what the world's files say (skipped once the world is deleted)
            if "table1" not in row:
                row["table1"] = _table1(root)
            if "revisits" not in row:
                row["revisits"] = revisit_breakdown(
                    root, out / name / "scan-context-autoplace", query_set
                )
        row["effects_off"] = [e for e in EFFECTS if not getattr(realism, e)]
        row["scan_context"] = {
            p: _recalls(out / name / f"scan-context-{p}", query_set) for p in PROTOCOLS
        }
        if name in models:
            row["models"] = _models(root, out / name, model_overrides, query_set)
        rows[name] = row
        _write(path, result)
        if not keep_worlds and root.exists():
            shutil.rmtree(root)
    return result


def score_world(root: Path, folder: Path, query_set: str = "val") -> dict[str, Any]:
    """What the calibration reads off one written world: Scan Context under each protocol
    (evaluations in ``folder/scan-context-<protocol>``, reused when present), the paper
    protocol's Table 1 ratios and the autoplace breakdown by kind of revisit."""
    for protocol in PROTOCOLS:
        _scan_context(root, protocol, folder / f"scan-context-{protocol}")
    return {
        "world": _world_stats(root),
        "table1": _table1(root),
        "revisits": revisit_breakdown(root, folder / "scan-context-autoplace", query_set),
        "scan_context": {p: _recalls(folder / f"scan-context-{p}", query_set) for p in PROTOCOLS},
    }


def _write(path: Path, result: dict[str, Any]) -> None:
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(result, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, path)
