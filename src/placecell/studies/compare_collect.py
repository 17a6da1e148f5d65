"""The ``bench compare`` numbers, read back from the study folder's files every time.

Per method (encoder × objective, and Scan Context) over its seeds: Recall@1 and Recall@1 % per map
and their mean (MAR) at every evaluated radius from each run's ``eval-last/metrics.json`` (itself
``recompute_from_csv`` of its ``retrievals.csv``), as mean, sample std, min and max over seeds;
the training seconds to reach 95 % of the final Recall@1 at 18 m (from the snapshot curve); the
parameters; the query latency of the first seed; the Recall@1 curve over radii 1–25 m; per radius
the winner; and the loop-closure view over all queries, matched and unmatched. The tables and
files are :mod:`placecell.studies.compare_report`'s.

Example::

    result = collect(Path("runs/compare"), points, header)
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from placecell import __version__
from placecell.evaluation.schema import (
    ALL,
    F1MAX,
    PERCENT_KEYS,
    RECALL_1,
    groups,
    pooled_recall,
    pr_key,
    query_set,
    read_evaluation,
    recall_key,
)
from placecell.runs import RunDir, json_safe
from placecell.studies.compare_measure import (
    LATENCY_FILE,
    SNAPSHOT_EVALS,
    novelty_bands,
    pooled_pr_curve,
    radius_curve,
    time_to_fraction,
)
from placecell.studies.runner import (
    EVAL_FOLDER,
    REDO_HINT,
    evaluated,
    run_folders,
    training_numbers,
)
from placecell.tables import map_order

SCAN_CONTEXT = "scan-context"
POOLED = "recall@1_pooled"  # Recall@1 over all matched queries, maps weighted by their queries
QUERY_SET = "val"
TABLE_RADII = ("2", "9", "18")
RADIUS_TABLE = ("2", "5", "9", "18", "25")
CURVE_RADII = tuple(float(r) for r in np.arange(1.0, 25.01, 0.5))
FRACTION, FRACTION_RADIUS = 0.95, "18"
PR_RADII = ("2", "18")
PR_MEANS, PR_SUMS = (
    (F1MAX, pr_key("precision"), pr_key("recall")),
    (
        pr_key("accepted"),
        pr_key("true_positives"),
        pr_key("unmatched_accepted"),
        pr_key("positives"),
    ),
)
ENCODER_LABEL = {"pointnet2": "PointNet++", "range_image": "range image", None: "—"}


def stats(values: Iterable[float | None]) -> dict[str, Any]:
    """Mean, sample standard deviation (None for one value), min, max and count of the non-missing
    values."""
    v = np.array([x for x in values if x is not None], dtype=np.float64)
    if not len(v):
        return {"mean": None, "std": None, "min": None, "max": None, "n": 0}
    return {
        "mean": float(v.mean()),
        "std": float(v.std(ddof=1)) if len(v) > 1 else None,
        "min": float(v.min()),
        "max": float(v.max()),
        "n": len(v),
    }


def _pr_numbers(maps: dict[str, Any]) -> dict[str, Any]:
    """Per radius: F1max, precision and recall at it, mean over maps (MAR); the counts summed over
    maps."""
    out: dict[str, Any] = {"n_unmatched": sum(mm.get("n_unmatched") or 0 for mm in maps.values())}
    for rk in PR_RADII:
        rows = [mm["radii"][rk] for mm in maps.values() if rk in mm.get("radii", {})]
        values = {k: [r[k] for r in rows if r.get(k) is not None] for k in PR_MEANS}
        out[rk] = {
            **{k: float(np.mean(v)) if v else None for k, v in values.items()},
            **{k: sum(r.get(k) or 0 for r in rows) for k in PR_SUMS},
        }
    return out


def eval_numbers(path: Path) -> dict[str, Any]:
    """Recall@1, Recall@1 % and F1max (all queries, matched and unmatched) per map and mean at every
    radius."""
    ev = read_evaluation(path, REDO_HINT)
    s = query_set(ev, QUERY_SET) or {"maps": {}, "mean": {}}
    pk = PERCENT_KEYS[ev.get("percent_of", "classes")]
    rows = groups(s)
    pick = lambda key: {
        name: {rk: row.get(key) for rk, row in mm.get("radii", {}).items()}  # noqa: E731
        for name, mm in rows.items()
    }
    return {
        "eval_file": str(path),
        "class_checksum": ev.get("class_checksum"),
        "percent_of": ev.get("percent_of"),
        "n_queries": {name: mm.get("n_queries") for name, mm in rows.items()},
        RECALL_1: pick(RECALL_1),
        POOLED: {ALL: pooled_recall(rows)},
        "recall@1%": pick(recall_key(pk)),
        "f1max": pick(F1MAX),
        "pr": _pr_numbers(s["maps"]),
    }


def _curve(run: Path) -> list[dict[str, Any]]:
    folder = run / SNAPSHOT_EVALS
    points = (
        [json.loads(p.read_text(encoding="utf-8")) for p in folder.glob("step-*.json")]
        if folder.is_dir()
        else []
    )
    return sorted(points, key=lambda p: p["step"])


def run_entry(
    out: Path, name: str, seed: int | None, action: str | None, error: str | None
) -> dict[str, Any]:
    """One trained run's numbers from its folder: status pending / failed / done."""
    entry: dict[str, Any] = {"name": name, "seed": seed, "status": "pending", "action": action}
    folders = run_folders(out, name)
    if folders:
        run = RunDir(folders[0])
        entry["run"] = run.name
        if run.metrics_json.is_file():
            tr = training_numbers(run.root)
            entry["training"] = {
                k: tr[k]
                for k in ("status", "steps", "parameters", "train_scans", "num_classes", "train_s")
            }
        if error is None and run.last.is_file() and evaluated(run):
            ev = run.root / EVAL_FOLDER
            curve = _curve(run.root)
            numbers = eval_numbers(ev / "metrics.json")
            final = numbers[RECALL_1]["mean"].get(FRACTION_RADIUS)
            entry.update(
                status="done",
                **numbers,
                curve=curve,
                radius_curve=radius_curve(ev / "retrievals.csv", CURVE_RADII, QUERY_SET)["mean"],
                time_to_95_s=time_to_fraction(
                    [(p["train_seconds"], p[RECALL_1].get(FRACTION_RADIUS)) for p in curve],
                    final,
                    FRACTION,
                ),
                train_seconds=curve[-1]["train_seconds"]
                if curve
                else entry.get("training", {}).get("train_s"),
            )
    if error is not None:
        entry.update(status="failed", error=error)
    return entry


def scan_context_entry(out: Path, error: str | None) -> dict[str, Any]:
    """Scan Context's single evaluation (seeds do not apply)."""
    folder = out / SCAN_CONTEXT
    entry: dict[str, Any] = {
        "name": SCAN_CONTEXT,
        "seed": None,
        "status": "pending",
        "run": SCAN_CONTEXT,
    }
    if error is None and (folder / "metrics.json").is_file():
        entry.update(
            status="done",
            **eval_numbers(folder / "metrics.json"),
            curve=[],
            time_to_95_s=None,
            train_seconds=None,
            training={"parameters": None},
            radius_curve=radius_curve(folder / "retrievals.csv", CURVE_RADII, QUERY_SET)["mean"],
        )
    if error is not None:
        entry.update(status="failed", error=error)
    return entry


def over_seeds(runs: list[dict[str, Any]], key: str) -> dict[str, dict[str, dict[str, Any]]]:
    """``{map or "mean": {radius: stats}}`` of one metric over the runs."""
    names = sorted({n for r in runs for n in r[key]})
    return {
        n: {
            rk: stats(r[key].get(n, {}).get(rk) for r in runs)
            for rk in sorted({rk for r in runs for rk in r[key].get(n, {})}, key=float)
        }
        for n in names
    }


def method_entry(
    method: str,
    encoder: str | None,
    objective: str | None,
    runs: list[dict[str, Any]],
    latency_file: Path | None,
) -> dict[str, Any]:
    """A method's summary over its done runs (seeds)."""
    done = [r for r in runs if r["status"] == "done"]
    summary = {key: over_seeds(done, key) for key in (RECALL_1, "recall@1%", "f1max", POOLED)}
    pr = {
        rk: {k: stats(r["pr"][rk][k] for r in done) for k in (*PR_MEANS, *PR_SUMS)}
        for rk in PR_RADII
    }
    pr["n_unmatched"] = stats(r["pr"]["n_unmatched"] for r in done)
    first = done[0] if done else None
    pr_csv = Path(first["eval_file"]).with_name("retrievals.csv") if first else None
    curves = [r["radius_curve"] for r in done]
    latency = (
        json.loads(latency_file.read_text(encoding="utf-8"))
        if latency_file and latency_file.is_file()
        else None
    )
    return {
        "method": method,
        "encoder": encoder,
        "objective": objective,
        "seeds": [r["seed"] for r in done],
        "status": "done"
        if done and len(done) == len(runs)
        else "partial"
        if done
        else runs[0]["status"],
        "runs": runs,
        **summary,
        "pr": pr,
        "pr_curve": pooled_pr_curve(pr_csv, float(FRACTION_RADIUS), QUERY_SET) if pr_csv else None,
        "novelty": novelty_bands(pr_csv, float(PR_RADII[0]), float(PR_RADII[-1]), QUERY_SET)
        if pr_csv
        else [],
        "time_to_95_s": stats(r["time_to_95_s"] for r in done),
        "train_seconds": stats(r["train_seconds"] for r in done),
        "parameters": next((r["training"]["parameters"] for r in done), None),
        "query_parameters": (latency or {}).get("encoder_parameters"),
        "latency": latency,
        "radius_curve": {
            "radii": list(CURVE_RADII),
            RECALL_1: [stats(c[i] for c in curves)["mean"] for i in range(len(CURVE_RADII))],
        },
    }


def winners(
    methods: list[dict[str, Any]], radii: Sequence[str] = RADIUS_TABLE
) -> list[dict[str, Any]]:
    """Per radius: the method with the best mean Recall@1 (MAR) and its lead over the next one."""
    out = []
    for rk in radii:
        ranked = sorted(
            (
                (m[RECALL_1].get("mean", {}).get(rk, {}).get("mean"), m["method"])
                for m in methods
                if m[RECALL_1].get("mean", {}).get(rk, {}).get("mean") is not None
            ),
            reverse=True,
        )
        if ranked:
            out.append(
                {
                    "radius": rk,
                    "winner": ranked[0][1],
                    "value": ranked[0][0],
                    "runner_up": ranked[1][1] if len(ranked) > 1 else None,
                    "margin": ranked[0][0] - ranked[1][0] if len(ranked) > 1 else None,
                }
            )
    return out


def objective_duels(
    methods: list[dict[str, Any]], radii: Sequence[str] = RADIUS_TABLE
) -> dict[str, dict[str, Any]]:
    """Per encoder with both objectives done: classification minus contrastive mean Recall@1 (MAR)
    per radius."""
    by = {(m["encoder"], m["objective"]): m for m in methods}
    out: dict[str, dict[str, Any]] = {}
    for enc in dict.fromkeys(m["encoder"] for m in methods if m["encoder"]):
        cls, con = by.get((enc, "classification")), by.get((enc, "contrastive"))
        if cls and con:
            get = lambda m, rk: m[RECALL_1].get("mean", {}).get(rk, {}).get("mean")  # noqa: E731
            out[enc] = {
                rk: (get(cls, rk) - get(con, rk))
                if get(cls, rk) is not None and get(con, rk) is not None
                else None
                for rk in radii
            }
    return out


def collect(
    out: Path,
    points: Sequence[Any],
    header: dict[str, Any],
    actions: dict[str, str] | None = None,
    errors: dict[str, str] | None = None,
) -> dict[str, Any]:
    """compare.json's content from the files in ``out`` (``points``: the plan's ComparePoints)."""
    actions, errors = actions or {}, errors or {}
    methods = []
    for method in dict.fromkeys(p.method for p in points):
        pts = [p for p in points if p.method == method]
        runs = [
            run_entry(out, p.name, p.seed, actions.get(p.name), errors.get(p.name)) for p in pts
        ]
        first = RunDir(out / runs[0]["run"]) if runs[0].get("run") else None
        methods.append(
            method_entry(
                method,
                pts[0].encoder,
                pts[0].objective,
                runs,
                first.root / LATENCY_FILE if first else None,
            )
        )
    if header.get("scan_context"):
        sc = scan_context_entry(out, errors.get(SCAN_CONTEXT))
        methods.append(
            method_entry(SCAN_CONTEXT, None, None, [sc], out / SCAN_CONTEXT / LATENCY_FILE)
        )
    done = [r for m in methods for r in m["runs"] if r["status"] == "done"]
    checks = sorted({r["class_checksum"] for r in done})
    maps = sorted(
        {
            n
            for r in done
            for n, row in r[RECALL_1].items()  # maps with val queries
            if n != "mean" and any(v is not None for v in row.values())
        },
        key=map_order,
    )
    return json_safe(
        {
            "format": "placecell-compare",
            "version": 1,
            "placecell_version": __version__,
            "updated": datetime.now(UTC).isoformat(timespec="seconds"),
            **header,
            "query_set": QUERY_SET,
            "percent_of": done[0]["percent_of"] if done else None,
            "maps": maps,
            "same_queries": len(checks) <= 1,
            "errors": errors,
            "methods": methods,
            "winners": winners([m for m in methods if m["status"] != "pending"]),
            "objective_duels": objective_duels(methods),
        }
    )


# the tables -------------------------------------------------------------------------------------
