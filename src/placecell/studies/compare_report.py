"""The ``bench compare`` tables and files, from what :mod:`placecell.studies.compare_collect` read.

Per method (encoder × objective, and Scan Context) over its seeds: Recall@1 and Recall@1 % per map
and their mean (MAR) at every evaluated radius from each run's ``eval-last/metrics.json`` (itself
``recompute_from_csv`` of its ``retrievals.csv``), as mean, sample std, min and max over seeds;
the training seconds to reach 95 % of the final Recall@1 at 18 m (from the snapshot curve); the
parameters; the query latency of the first seed; the Recall@1 curve over radii 1–25 m from the
retrievals; per radius the winner; and the loop-closure view over all queries, matched and
unmatched (F1max with its precision and recall per map, then MAR; the counts summed over maps; the
first seed's pooled precision–recall curve). Written atomically as ``compare.json`` and
``compare.md`` with ``recall_vs_time.png``, ``recall_vs_radius.png`` and ``precision_recall.png``.

Example::

    result = collect(Path("runs/compare"), points, header)
    write_compare(result, Path("runs/compare"))
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from placecell.evaluation import plots
from placecell.evaluation.schema import PERCENT_KEYS, PERCENT_LABELS, RECALL_1, pr_key
from placecell.runs import atomic_write_json, atomic_write_text
from placecell.studies import provenance
from placecell.studies.compare_collect import (
    CURVE_RADII,
    ENCODER_LABEL,
    FRACTION_RADIUS,
    POOLED,
    PR_MEANS,
    PR_RADII,
    PR_SUMS,
    RADIUS_TABLE,
    TABLE_RADII,
)
from placecell.tables import duration, markdown_table, millions


def _pm(s: dict[str, Any] | None, digits: int = 3) -> str:
    if not s or s.get("mean") is None:
        return ""
    return f"{s['mean']:.{digits}f}" + (
        f" ± {s['std']:.{digits}f}" if s.get("std") is not None else ""
    )


def _label(m: dict[str, Any]) -> list[str]:
    return [
        m["method"],
        ENCODER_LABEL.get(m["encoder"], m["encoder"]),
        m["objective"] or "training-free",
    ]


def seconds(value: float) -> str:
    """0.04 s, 7.5 s, then the sweep's 45 s / 12.5 min / 6.1 h."""
    return (
        f"{value:.2g} s" if value < 1 else f"{value:.1f} s" if value < 10 else str(duration(value))
    )


def _params(m: dict[str, Any]) -> str:
    if not m["encoder"]:
        return "—"
    return " / ".join(millions(v) or "?" for v in (m["parameters"], m["query_parameters"]))


def main_table(result: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    """Per method: MAR Recall@1 / @1 % at 2, 9, 18 m, F1max, time to 95 %, spread, parameters,
    latency, status."""
    columns = [
        "method",
        "encoder",
        "objective",
        "seeds",
        *(f"R@1 {r} m" for r in TABLE_RADII),
        *(f"R@1 % {r} m" for r in TABLE_RADII),
        "F1max 18 m",
        "time to 95 % (18 m)",
        "R@1 18 m std, min–max",
        "params (train / query)",
        "latency p50 (ms)",
        "status",
    ]
    rows = []
    for m in result["methods"]:
        mean1, mean_p = m[RECALL_1].get("mean", {}), m["recall@1%"].get("mean", {})
        s18 = mean1.get("18", {})
        spread = (f"{s18['std']:.3f}, " if s18.get("std") is not None else "") + (
            f"{s18['min']:.3f}–{s18['max']:.3f}" if s18.get("min") is not None else ""
        )
        t95 = m["time_to_95_s"]
        lat = (m.get("latency") or {}).get("encode+search_p50_ms")
        rows.append(
            [
                *_label(m),
                str(len(m["seeds"])) if m["encoder"] else "—",
                *(_pm(mean1.get(r)) for r in TABLE_RADII),
                *(_pm(mean_p.get(r)) for r in TABLE_RADII),
                _pm(m.get("f1max", {}).get("mean", {}).get("18")),
                (
                    seconds(t95["mean"])
                    + (f" ± {seconds(t95['std'])}" if t95["std"] is not None else "")
                )
                if t95["mean"] is not None
                else ""
                if m["encoder"]
                else "—",
                spread,
                _params(m),
                f"{lat:.1f}" if lat is not None else "",
                m["status"],
            ]
        )
    return columns, rows


def pooled_table(result: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    """Per method: Recall@1 over all matched queries (maps weighted by their queries) at 2, 9 and
    18 m, mean ± std over seeds, and the matched queries it counts."""
    counts = next(
        (r["n_queries"] for m in result["methods"] for r in m["runs"] if r.get("n_queries")), {}
    )
    n = sum(v or 0 for k, v in counts.items() if k != "mean")
    columns = ["method", "seeds", *(f"R@1 {r} m" for r in TABLE_RADII), "queries"]
    rows = [
        [
            m["method"],
            str(len(m["seeds"])) if m["encoder"] else "—",
            *(_pm(m.get(POOLED, {}).get("all", {}).get(r)) for r in TABLE_RADII),
            str(n),
        ]
        for m in result["methods"]
    ]
    return columns, rows


def map_table(result: dict[str, Any], rk: str) -> tuple[list[str], list[list[str]]]:
    """At one radius: per method a Recall@1 row and a Recall@1 % row, a column per map and the
    mean."""
    columns = ["method", "metric", *result["maps"], "mean"]
    rows = []
    for m in result["methods"]:
        for j, key in enumerate((RECALL_1, "recall@1%")):
            rows.append(
                [
                    m["method"] if j == 0 else "",
                    "Recall@1" if j == 0 else "Recall@1 %",
                    *(_pm(m[key].get(name, {}).get(rk)) for name in [*result["maps"], "mean"]),
                ]
            )
    return columns, rows


def radius_table(result: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    """The match-radius table: mean Recall@1 (MAR) at 2, 5, 9, 18, 25 m per method."""
    columns = ["method", *(f"{r} m" for r in RADIUS_TABLE)]
    return columns, [
        [m["method"], *(_pm(m[RECALL_1].get("mean", {}).get(r)) for r in RADIUS_TABLE)]
        for m in result["methods"]
    ]


def unmatched_table(result: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    """Per method and radius: F1max with P and R at it (MAR), and the queries accepted at its τ
    (summed over maps)."""
    columns = [
        "method",
        "radius",
        "F1max",
        "precision",
        "recall",
        "positives",
        "accepted",
        "correct",
        "unmatched accepted (of unmatched)",
    ]
    rows = []
    for m in result["methods"]:
        n_un = (m["pr"].get("n_unmatched") or {}).get("mean")
        for rk in PR_RADII:
            pr = m["pr"].get(rk, {})
            counts = {
                k: f"{pr[k]['mean']:.0f}" if pr.get(k, {}).get("mean") is not None else ""
                for k in PR_SUMS
            }
            rows.append(
                [
                    m["method"],
                    f"{rk} m",
                    *(_pm(pr.get(k)) for k in PR_MEANS),
                    counts[pr_key("positives")],
                    counts[pr_key("accepted")],
                    counts[pr_key("true_positives")],
                    counts[pr_key("unmatched_accepted")]
                    + (f" (of {n_un:.0f})" if n_un is not None else ""),
                ]
            )
    return columns, rows


def novelty_table(result: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    """Per method (first seed, maps pooled) and novelty band: queries, top-1 within 2 and 18 m,
    median top-1 score."""
    near, far = PR_RADII[0], PR_RADII[-1]
    columns = [
        "method",
        "queries: place",
        "n",
        f"top-1 within {near} m",
        f"top-1 within {far} m",
        "median top-1 score",
    ]
    fmt = lambda v: "" if v is None else f"{v:.3f}"  # noqa: E731
    return columns, [
        [
            m["method"] if i == 0 else "",
            b["band"],
            str(b["queries"]),
            fmt(b[f"top1_within_{near}"]),
            fmt(b[f"top1_within_{far}"]),
            fmt(b["median_score"]),
        ]
        for m in result["methods"]
        for i, b in enumerate(m.get("novelty") or [])
    ]


def verdict_lines(result: dict[str, Any]) -> list[str]:
    """'Who wins at each radius' and, per encoder, classification against contrastive, in words."""
    lines = []
    for w in result["winners"]:
        tail = (
            ""
            if not w["runner_up"]
            else f", tied with {w['runner_up']}"
            if w["margin"] == 0
            else f", ahead of {w['runner_up']} by {w['margin']:.3f}"
        )
        lines.append(
            f"- {w['radius']} m: **{w['winner']}** wins with Recall@1 {w['value']:.3f}{tail}"
        )
    for enc, diffs in result["objective_duels"].items():
        parts = [
            f"{rk} m {'classification' if d > 0 else 'contrastive' if d < 0 else 'tie'} ({d:+.3f})"
            for rk, d in diffs.items()
            if d is not None
        ]
        lines.append(
            f"- {ENCODER_LABEL.get(enc, enc)}: classification − contrastive: {', '.join(parts)}"
        )
    return lines


def _md(columns: list[str], rows: list[list[str]]) -> list[str]:
    return [*markdown_table(columns, rows, cell=str), ""]


def render_markdown(result: dict[str, Any]) -> str:
    """compare.md: provenance, the main table, the per-map tables, the radius table and the
    verdicts."""
    pk = PERCENT_KEYS.get(result.get("percent_of") or "classes", "1%cls")
    stops = [
        f"`{o}`"
        for o in result["overrides"]
        if o.partition("=")[0].strip() in ("train.epochs", "train.max_steps")
    ]
    budget = (
        f"{result['budget_minutes']:g} min of training loop each"
        if result["budget_minutes"]
        else f"the config's schedule{' with ' + ', '.join(stops) if stops else ''}"
    )
    lines = [
        "# placecell compare: classification vs contrastive vs Scan Context",
        "",
        f"- command: `{result['command']}`",
        f"- dataset: `{result['dataroot']}`; base config `{result['config']}` (contrastive section "
        f"from `{result['contrastive_config']}`); overrides: "
        f"{', '.join(f'`{o}`' for o in result['overrides']) or 'none'}",
        f"- training: {budget}; {result['snapshots']} evenly spaced snapshot(s) per run besides "
        f"the pilot's (step {result.get('pilot_steps', '?')}); each model scored on its last.pt",
        f"- {result['query_set']} queries against the full database of their map; values: mean ± "
        f"sample std over seeds; Recall@1 % = {PERCENT_LABELS[pk]}; latency: p50 per query of "
        f"embed (or describe) + search, first seed, {result['latency_queries']} queries",
        f"- machine: {provenance.describe(result['machine'])}",
        "- read from each run's `eval-last/metrics.json`, `eval-snapshots/` and `retrievals.csv`; "
        f"updated {result['updated']}",
        "",
    ]
    if not result["same_queries"]:
        lines += [
            "**Warning: the evaluations used different class spaces (splits); the numbers are not "
            "comparable.**",
            "",
        ]
    lines += ["## Mean over maps (MAR)", "", *_md(*main_table(result))]
    lines += [
        "## All matched queries pooled",
        "",
        "Each map weighted by its queries: a map of a few queries moves the mean over maps far "
        "more per query than a large one.",
        "",
        *_md(*pooled_table(result)),
    ]
    for rk in TABLE_RADII:
        lines += [f"## Per map within {rk} m", "", *_md(*map_table(result, rk))]
    lines += [
        "## Match radius (Recall@1, MAR)",
        "",
        *_md(*radius_table(result)),
        "Who wins at each radius:",
        "",
        *verdict_lines(result),
        "",
        "![Recall@1 vs radius](recall_vs_radius.png)",
        "",
        "## Unmatched queries: precision, recall and F1max of the top-1 over the score threshold",
        "",
        "All queries of the set, matched and unmatched. Per map: F1max over thresholds τ (accept "
        "the top-1 if its score ≥ τ), with the precision and recall at that τ; recall's "
        "denominator (positives) is the queries with a database scan within the radius. F1max, "
        "precision and recall: mean over maps, then ± std over seeds; the counts: at each map's "
        "F1max τ, summed over maps, mean over seeds. The plot pools the first seed's queries of "
        "all maps into one curve (its F1max in the legend).",
        "",
        *_md(*unmatched_table(result)),
        "![precision-recall](precision_recall.png)",
        "",
        "By how new the place is (first seed, every map's queries pooled; the bands use the "
        "evaluation's distance to the nearest database scan):",
        "",
        *_md(*novelty_table(result)),
        "## Recall@1 within 18 m against training time",
        "",
        "![Recall@1 vs training time](recall_vs_time.png)",
        "",
    ]
    if result["errors"]:
        lines += ["## Failed", "", *(f"- {k}: {v}" for k, v in result["errors"].items()), ""]
    return "\n".join(lines)


def write_compare(result: dict[str, Any], out: Path) -> None:
    """compare.json, compare.md and the two plots, each written atomically."""
    trained = [m for m in result["methods"] if m["encoder"]]
    plots.recall_vs_time(
        {
            m["method"]: [
                [(p["train_seconds"], p[RECALL_1].get(FRACTION_RADIUS)) for p in r["curve"]]
                for r in m["runs"]
                if r["status"] == "done"
            ]
            for m in trained
        },
        out / "recall_vs_time.png",
        f"Recall@1 within {FRACTION_RADIUS} m",
    )
    plots.recall_vs_radius_methods(
        {m["method"]: m["radius_curve"][RECALL_1] for m in result["methods"]},
        list(CURVE_RADII),
        out / "recall_vs_radius.png",
        marks=[float(r) for r in RADIUS_TABLE],
    )
    plots.precision_recall_methods(
        {m["method"]: m["pr_curve"] for m in result["methods"] if m.get("pr_curve")},
        out / "precision_recall.png",
        float(FRACTION_RADIUS),
    )
    atomic_write_text(out / "compare.md", render_markdown(result))
    atomic_write_json(out / "compare.json", result)
