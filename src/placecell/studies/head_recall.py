"""Recall@1 of the sampled head against the full head, over seeds (goal: within 1 point).

    placecell bench head-recall --dataroot worlds/bench \
        [--config lite] [--seeds 2] [--sample-rate 0.1] [--out runs/head-recall] \
        [--json-out head_recall.json] [KEY=VALUE ...]

Trains the same config with ``train.head=full`` and with ``train.head=sampled
train.sample_rate=R`` for seeds 0 … N−1 (interleaved: full, sampled, full, …, so drifts of the
machine's load hit both heads), each run through :func:`placecell.studies.runner.ensure_run`
in ``<out>/<head>-seed<S>-<timestamp>/`` (rerun with the same ``--out`` and it resumes; finished
runs are only read back), scored on its ``last.pt``. Every number is read from the runs'
``metrics.json`` / ``eval-last/metrics.json``: Recall@1 and Recall@1 % at 2 / 9 / 18 m (mean over
maps, val queries), Recall@1 over all matched queries pooled (each map weighted by its queries: on
a small world one map of three queries moves the mean over maps by a twelfth), training seconds,
samples/s, head bytes per class (sampled: rows + optimiser slots, from metrics.json; full: decoder
weight + bias + their optimiser moments, from last.pt).
Peak RSS is this process's high-water mark (VmHWM, reset before each run) over training and
evaluation, measured only when the run trained in this invocation (kept in ``<out>/peak_rss.json``).
The seed spread (std over seeds) is the yardstick a 1-point difference must be read against.
Trailing ``KEY=VALUE`` overrides apply to every run (e.g. ``train.epochs=1 train.val_every=0``).
Prints a table, then one JSON line on stdout (also written to ``--json-out``, atomically).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
from pathlib import Path
from statistics import mean, stdev
from typing import Any

from placecell.errors import ConfigError, DataError, PlacecellError
from placecell.evaluation import schema
from placecell.evaluation.schema import (
    PERCENT_KEYS,
    RECALL_1,
    radius_key,
    read_evaluation,
    recall_key,
)
from placecell.runs import atomic_write_json
from placecell.studies import provenance
from placecell.studies.runner import REDO_HINT, read_json, training_numbers
from placecell.training.logbook import read_training_metrics

RADII = (2.0, 9.0, 18.0)
POOLED = "recall@1 pooled"  # every matched query counted once, whatever its map
KEYS = (RECALL_1, "recall@1%", POOLED)
OWN_KEYS = ("train.head", "train.sample_rate", "train.seed", "data.dataroot")
HINT = "use --sample-rate, --seeds and --dataroot instead"


class Point:
    """One run of the bench: a head, its sample rate (sampled only) and a seed."""

    def __init__(self, head: str, seed: int, rate: float | None = None) -> None:
        self.head, self.seed, self.rate = head, seed, rate
        self.name = f"full-seed{seed}" if rate is None else f"sampled-r{rate:g}-seed{seed}"

    def overrides(self) -> list[str]:
        rate = [] if self.rate is None else [f"train.sample_rate={self.rate}"]
        return [f"train.head={self.head}", *rate, f"train.seed={self.seed}"]


def _hwm_reset() -> bool:
    """Reset this process's peak RSS (Linux ≥ 4.0); False where it cannot be."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def _hwm_mib() -> float | None:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return round(int(line.split()[1]) / 1024, 1)
    return None


def full_head_bytes(run_dir: Path, num_classes: int) -> float:
    """Bytes per class of the dense decoder in ``last.pt``: weight, bias and their optimiser state.

    The state lives in the run's optimiser or, when the decoders train on their own SGD
    (``train.head_optimizer=sgd``), in ``head_optimizer``: the optimisers are rebuilt from the
    run's config to find the decoder's slots in either, so neither is missed.
    """
    import torch

    from placecell.config import load_config
    from placecell.models import build_model
    from placecell.runs import RunDir
    from placecell.training.optim import build_optimizers

    run = RunDir(run_dir)
    cfg = load_config(run.config)
    ckpt = torch.load(run.last, map_location="cpu", weights_only=True)
    model = build_model(cfg.model, num_classes)
    mine = {id(p) for p in model.head.parameters()}
    tensors = [t for n, t in ckpt["model"].items() if n.startswith("head.")]
    # the coarser levels' decoders come after model.head in either optimiser, so leaving them
    # out of the rebuild keeps the head's slot numbers
    for key, opt in zip(("optimizer", "head_optimizer"), build_optimizers(model, None, cfg.train)):
        if opt is None:
            continue
        params = [p for group in opt.param_groups for p in group["params"]]
        state = (ckpt.get(key) or {}).get("state", {})
        tensors += [
            t
            for i, p in enumerate(params)
            if id(p) in mine
            for t in state.get(i, {}).values()
            if torch.is_tensor(t) and t.dim() > 0
        ]
    return round(sum(t.numel() * t.element_size() for t in tensors) / num_classes, 1)


def run_numbers(point: Point, run_dir: Path, eval_json: Path, query_set: str) -> dict[str, Any]:
    """One run's row: recalls at RADII (mean over maps), training cost, head bytes per class."""
    ev = read_evaluation(eval_json, REDO_HINT)
    s = schema.query_set(ev, query_set)
    if s is None:
        raise DataError(
            eval_json,
            f"the evaluation has no {query_set!r} queries "
            f"(it has {', '.join(ev['metrics']['sets'])})",
            "pick --query-set val or test",
        )
    pk = PERCENT_KEYS[ev.get("percent_of", "classes")]
    mean = s["mean"]
    missing = [r for r in RADII if schema.value(mean, r, RECALL_1) is None]
    if missing:
        raise DataError(
            eval_json, f"the evaluation has no radius {missing} m", "keep 2, 9 and 18 in eval.radii"
        )
    everyone = schema.pooled_recall(schema.groups(s))
    tr = training_numbers(run_dir)
    run_metrics = read_training_metrics(run_dir, REDO_HINT)
    head = run_metrics.get("head", {})
    rate = tr["samples_per_s"]
    if rate is None and tr["train_s"]:  # stopped inside its first epoch: no epoch history
        rate = tr["steps"] * run_metrics.get("batch_size", 0) / tr["train_s"]
    return {
        "head": point.head,
        "sample_rate": point.rate,
        "seed": point.seed,
        "name": point.name,
        "run": str(run_dir),
        "status": tr["status"],
        "steps": tr["steps"],
        "num_classes": tr["num_classes"],
        RECALL_1: {radius_key(r): schema.value(mean, r, RECALL_1) for r in RADII},
        "recall@1%": {radius_key(r): schema.value(mean, r, recall_key(pk)) for r in RADII},
        POOLED: {radius_key(r): everyone.get(radius_key(r)) for r in RADII},
        "train_s": tr["train_s"],
        "samples_per_s": rate,
        "head_bytes_per_class": head.get("state_bytes_per_class")
        if point.rate is not None
        else full_head_bytes(run_dir, tr["num_classes"]),
    }


def _stats(values: list[float]) -> dict[str, float | None]:
    return {"mean": mean(values), "std": stdev(values) if len(values) > 1 else None}


def summarise(runs: list[dict[str, Any]]) -> tuple[dict[str, Any], dict[str, Any]]:
    """Per head mean ± std over seeds; sampled − full in points
    (×100) with each head's seed std in points."""
    per_head: dict[str, Any] = {}
    for head in ("full", "sampled"):
        mine = [r for r in runs if r["head"] == head]
        per_head[head] = {
            key: {rk: _stats([r[key][rk] for r in mine]) for rk in mine[0][key]} for key in KEYS
        }
        per_head[head]["seeds"] = [r["seed"] for r in mine]
    pts = lambda v: None if v is None else round(100 * v, 2)
    diff = {
        key: {
            rk: {
                "sampled_minus_full": pts(s["mean"] - per_head["full"][key][rk]["mean"]),
                "std_full": pts(per_head["full"][key][rk]["std"]),
                "std_sampled": pts(s["std"]),
            }
            for rk, s in per_head["sampled"][key].items()
        }
        for key in KEYS
    }
    return per_head, diff


def table(result: dict[str, Any]) -> tuple[list[str], list[list[Any]]]:
    """A row per run; per head the mean and the seed σ;
    then sampled − full and the seed σs in points."""
    radii, per_head, diff = (
        [radius_key(r) for r in RADII],
        result["per_head"],
        result["difference_points"],
    )
    r3 = lambda v: None if v is None else round(v, 3)
    cells = lambda table, f: [f(table[key][k]) for key in KEYS for k in radii]
    blank = [""] * 5
    whole = lambda v: None if v is None else round(v)
    rows = [
        [
            r["head"],
            f"{r['sample_rate']:g}" if r["sample_rate"] else "–",
            r["seed"],
            *cells(r, r3),
            round(r["train_s"], 1),
            round(r["samples_per_s"], 1),
            whole(r["peak_rss_mib"]),
            whole(r["head_bytes_per_class"]),
            r["action"],
        ]
        for r in result["runs"]
    ]
    for head, h in per_head.items():
        rows.append([head, "mean", "", *cells(h, lambda s: r3(s["mean"])), *blank])
        rows.append(
            [
                head,
                "seed σ",
                "",
                *cells(h, lambda s: "–" if s["std"] is None else r3(s["std"])),
                *blank,
            ]
        )
    rows.append(
        ["Δ s−f", "points", "", *cells(diff, lambda d: f"{d['sampled_minus_full']:+.2f}"), *blank]
    )
    rows.append(
        [
            "seed σ f/s",
            "points",
            "",
            *cells(
                diff,
                lambda d: (
                    "–" if d["std_full"] is None else f"{d['std_full']:.1f}/{d['std_sampled']:.1f}"
                ),
            ),
            *blank,
        ]
    )
    columns = [
        "head",
        "rate",
        "seed",
        *(f"{label} {k} m" for label in ("R@1", "R@1%", "R@1 pooled") for k in radii),
        "train s",
        "samples/s",
        "peak RSS MiB",
        "head B/class",
        "action",
    ]
    return columns, rows


def main(argv: list[str] | None = None, command: str | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(
        prog="placecell bench head-recall", description=__doc__.splitlines()[0]
    )
    ap.add_argument("--config", default="lite")
    ap.add_argument("--dataroot", type=Path, required=True)
    ap.add_argument("--seeds", type=int, default=2, help="seeds 0 … N−1 for each head")
    ap.add_argument("--sample-rate", type=float, default=0.1)
    ap.add_argument("--query-set", default="val")
    ap.add_argument("--out", type=Path, default=Path("runs/head-recall"))
    ap.add_argument("--json-out", type=Path, default=None)
    ap.add_argument("overrides", nargs="*", metavar="KEY=VALUE")
    args = ap.parse_args(argv)
    for item in args.overrides:
        if item.partition("=")[0].strip() in OWN_KEYS:
            raise ConfigError(
                f"override {item!r}", "the head-recall bench sets this key itself", HINT
            )
    if args.seeds < 1:
        raise ConfigError(
            "--seeds", f"expected at least 1 seed, got {args.seeds}", "e.g. --seeds 2"
        )
    os.environ.setdefault("COLUMNS", "200")
    from placecell.console import print_table, track
    from placecell.studies.runner import ensure_run
    from placecell.studies.sweep import point_configs

    points = [
        p
        for s in range(args.seeds)
        for p in (Point("full", s), Point("sampled", s, args.sample_rate))
    ]
    cfgs = point_configs(
        args.config, args.dataroot, points, args.overrides, hint=HINT, study="head-recall bench"
    )
    rss_file = args.out / "peak_rss.json"
    args.out.mkdir(parents=True, exist_ok=True)
    rss: dict[str, Any] = read_json(rss_file) if rss_file.is_file() else {}
    runs = []
    for point, cfg in track(list(zip(points, cfgs)), "head-recall runs", unit="run"):
        measured = _hwm_reset()
        done = ensure_run(cfg, args.out, point.name)
        if measured and done.action in ("trained", "resumed"):
            rss[point.name] = {
                "peak_rss_mib": _hwm_mib(),
                "action": done.action,
                "run": done.run_dir.name,
            }
            atomic_write_json(rss_file, rss)
        row = run_numbers(point, done.run_dir, done.eval_json, args.query_set)
        got = rss.get(point.name, {})
        row.update(
            action=done.action,
            peak_rss_mib=got.get("peak_rss_mib") if got.get("run") == done.run_dir.name else None,
        )
        runs.append(row)
    per_head, diff = summarise(runs)
    if command is None:
        command = shlex.join(
            [sys.executable, "-m", __name__, *(sys.argv[1:] if argv is None else argv)]
        )
    result = {
        "bench": "head_recall",
        "command": command,
        "machine": provenance.machine(),
        "config": str(args.config),
        "dataroot": str(args.dataroot),  # as given, like the command beside it
        "overrides": args.overrides,
        "sample_rate": args.sample_rate,
        "seeds": args.seeds,
        "query_set": args.query_set,
        "out": str(args.out),
        "runs": runs,
        "per_head": per_head,
        "difference_points": diff,
    }
    print_table(
        f"Recall@1: sampled head (rate {args.sample_rate:g}) vs full head, {args.seeds} seed(s)",
        *table(result),
        caption=f"{args.query_set} queries, mean over maps (R@1 pooled: all matched queries); "
        f"last.pt of each run in {args.out}; "
        "Δ s−f: sampled − full; seed σ f/s: std over seeds of full / sampled; goal: "
        "|Δ R@1 18 m| ≤ 1 point",
    )
    if args.json_out:
        atomic_write_json(args.json_out, result)
    print(json.dumps(result))
    return result


def run_script() -> None:
    """``python -m placecell.studies.head_recall …`` (and the bench script): a placecell error is
    one line and exit code 2, as on the command line."""
    try:
        main()
    except PlacecellError as exc:  # a bad option, override or run file: the message says what to do
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None


if __name__ == "__main__":
    run_script()
