"""``placecell bench learn``'s table and curves, from the compare study's ``compare.json``.

Samples seen is the unit: every run snapshots every ``snapshot_samples`` samples and each
snapshot is scored on the validation queries (Recall@1 at 9 and 18 m). The tables give those
numbers per recipe (mean over seeds) at each budget, twice: as the mean over maps, and over all
validation queries at once (``over="queries"``: each map weighted by its queries, so a map of
three queries cannot swing the comparison). ``learn_curves.png`` draws the mean over maps
against samples seen and against training seconds, with Scan Context (training-free) as a line.
The goal lines compare recipes at equal budgets on both measures.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import numpy as np

from placecell.evaluation.schema import MEAN, RECALL_1, pooled
from placecell.runs import atomic_write_text
from placecell.studies import provenance
from placecell.studies.compare_collect import POOLED, SCAN_CONTEXT
from placecell.studies.recipes import contrastive_twin

RADII = ("9", "18")
Over = Literal["maps", "queries"]
MEASURES: dict[str, str] = {"maps": "mean over maps", "queries": "over all queries"}


def curves(
    method: dict[str, Any], radius: str, every: int | None = None, over: Over = "maps"
) -> dict[int, list[float]]:
    """Samples seen → that snapshot's Recall@1 at ``radius`` for every seed that reached it.

    With ``every``, snapshots are keyed by the budget they stand for: the nearest multiple of
    ``every`` within 5 % of it (a snapshot every 2,000 samples lands on 1,984 with batches of
    32). The end of a run's schedule, its last point, keeps its own count. ``over="queries"``
    weighs each map's Recall by its queries (:func:`~placecell.evaluation.schema.pooled`)."""
    out: dict[int, list[float]] = {}
    for run in method["runs"]:
        points = run.get("curve") or []
        counts = run.get("n_queries") or {}
        for i, point in enumerate(points):
            value = (
                point[RECALL_1].get(radius)
                if over == "maps"
                else pooled(point.get("maps", {}), counts, radius)
            )
            if value is not None and point.get("samples") is not None:
                step = every if i < len(points) - 1 else None
                out.setdefault(_budget(int(point["samples"]), step), []).append(float(value))
    return dict(sorted(out.items()))


def _budget(samples: int, every: int | None) -> int:
    if not every:
        return samples
    nearest = round(samples / every) * every
    return nearest if nearest and abs(samples - nearest) <= 0.05 * every else samples


def seconds_curve(method: dict[str, Any], radius: str) -> list[tuple[float, float]]:
    """(training seconds, Recall@1) of the first seed's snapshots."""
    runs = [r for r in method["runs"] if r.get("curve")]
    return [(p["train_seconds"], p[RECALL_1][radius]) for p in runs[0]["curve"]] if runs else []


def pooled_end(run: dict[str, Any], radius: str) -> float | None:
    """Recall@1 at ``radius`` over all validation queries (not a mean over maps) at the end of a
    run, from its last snapshot: :func:`~placecell.evaluation.schema.pooled`."""
    curve = run.get("curve") or []
    maps = curve[-1].get("maps", {}) if curve else {}
    return pooled(maps, run.get("n_queries") or {}, radius)


def _pooled(method: dict[str, Any], radius: str) -> dict[int, float]:
    """Seed → :func:`pooled_end` of that seed's run."""
    out = {}
    for run in method["runs"]:
        value = pooled_end(run, radius)
        if value is not None and run.get("seed") is not None:
            out[int(run["seed"])] = value
    return out


def scan_context(result: dict[str, Any], over: Over = "maps") -> dict[str, float]:
    for m in result["methods"]:
        if m["method"] == SCAN_CONTEXT and m["status"] == "done":
            recall = m[RECALL_1]["mean"] if over == "maps" else m[POOLED]["all"]
            return {r: recall[r]["mean"] for r in RADII if r in recall}
    return {}


def learn_table(result: dict[str, Any], over: Over = "maps") -> tuple[list[str], list[list[str]]]:
    """One row per method: Recall@1 at 9 / 18 m at every ``--every`` budget (mean over seeds),
    and at the end of its schedule (whose sample count depends on its training set)."""
    trained = [m for m in result["methods"] if m["method"] != SCAN_CONTEXT]
    every = result.get("snapshot_samples") or 1
    budgets = sorted({s for m in trained for s in curves(m, RADII[0], every) if s % every == 0})
    rows = []
    for m in trained:
        c9, c18 = curves(m, "9", every, over), curves(m, "18", every, over)
        cells = [
            f"{np.mean(c9[b]):.3f} / {np.mean(c18[b]):.3f}" if b in c9 and b in c18 else "–"
            for b in budgets
        ]
        c9, c18 = curves(m, "9", over=over), curves(m, "18", over=over)  # the end: its own count
        end = max(c9, default=None)
        last = (
            f"{np.mean(c9[end]):.3f} / {np.mean(c18[end]):.3f} ({end / 1000:.1f} k)"
            if end is not None and end in c18
            else "–"
        )
        rows.append([m["method"], str(len(m["seeds"]) or len(m["runs"])), *cells, last])
    sc = scan_context(result, over)
    if sc:
        line = f"{sc.get('9', float('nan')):.3f} / {sc.get('18', float('nan')):.3f}"
        rows.append([SCAN_CONTEXT, "–", *([line] * (len(budgets) + 1))])
    return ["method", "seeds", *[f"{b / 1000:g} k" for b in budgets], "end"], rows


def map_table(result: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    """One row per method and map: Recall@1 at 9 / 18 m at the end of each run's schedule (mean
    over seeds) and the map's validation queries, so that a mean over maps can be read back to
    the maps that move it."""
    trained = [m for m in result["methods"] if m["method"] != SCAN_CONTEXT]
    rows = []
    for m in trained:
        ends = [r["curve"][-1] for r in m["runs"] if r.get("curve")]
        counts = next((r["n_queries"] for r in m["runs"] if r.get("n_queries")), {})
        for name in sorted({k for e in ends for k in e.get("maps", {}) if k != MEAN}):
            values = [[e.get("maps", {}).get(name, {}).get(r) for e in ends] for r in RADII]
            cell = " / ".join(
                f"{np.mean(vs):.3f}" if None not in vs else "–" for vs in values
            )  # a map missing from one seed's end is not averaged over the others
            rows.append([m["method"], name, str(counts.get(name, "–")), cell])
    return ["method", "map", "queries", "end, 9 m / 18 m"], rows


def paper_lines(result: dict[str, Any]) -> list[str]:
    """Each classification recipe against the paper's on the same seeds, over all queries."""
    by = {m["method"]: m for m in result["methods"] if m["method"] != SCAN_CONTEXT}
    lines = []
    for name, m in by.items():
        paper = by.get(f"{m['encoder']}-{m['objective']}-paper")
        if paper is None or paper is m or m["objective"] != "classification":
            continue
        parts = []
        for r in RADII:
            mine, theirs = _pooled(m, r), _pooled(paper, r)
            common = sorted(set(mine) & set(theirs))
            if common:
                ahead = sum(mine[s] > theirs[s] for s in common)
                parts.append(f"{ahead} of {len(common)} seeds at {r} m")
        if parts:
            lines.append(f"{name} ahead of the paper recipe over all queries: {', '.join(parts)}")
    return lines


def goal_lines(result: dict[str, Any]) -> list[str]:
    """Classification against contrastive on the same views (the recipe's contrastive twin: its
    changes to the data and augmentation alone) at every trained budget, per encoder and
    recipe."""
    by = {m["method"]: m for m in result["methods"] if m["method"] != SCAN_CONTEXT}
    every = result.get("snapshot_samples")
    lines = []
    for name, m in by.items():
        if m["objective"] != "classification":
            continue
        recipe = name.removeprefix(f"{m['encoder']}-classification").lstrip("-")
        same_views = contrastive_twin(recipe)
        if same_views is None:
            continue
        twin_name = "-".join(filter(None, [m["encoder"], "contrastive", same_views]))
        twin = by.get(twin_name)
        if twin is None:
            continue
        for over, r in ((o, r) for o in MEASURES for r in RADII):
            mine, theirs = curves(m, r, every, over), curves(twin, r, every, over)
            common = [b for b in mine if b in theirs and b > 0]  # 0: both untrained
            if not common:
                continue
            wins = sum(np.mean(mine[b]) >= np.mean(theirs[b]) for b in common)
            lines.append(
                f"{name} against {twin_name} at {r} m, {MEASURES[over]}: at least as good at "
                f"{wins} of {len(common)} budgets"
            )
    return lines


def _markdown_table(columns: list[str], rows: list[list[str]]) -> list[str]:
    table = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    return table + ["| " + " | ".join(row) + " |" for row in rows]


def render_markdown(result: dict[str, Any]) -> str:
    return "\n".join(
        [
            "# Learning study: Recall@1 against samples seen",
            "",
            f"Command: `{result.get('command', '?')}`",
            "",
            f"Machine: {provenance.describe(result.get('machine', {}))}",
            "",
            "Validation queries, Recall@1 at 9 m / 18 m, mean over maps (and over seeds), at each "
            "snapshot. One cosine schedule per run spans the largest budget, so the smaller "
            "budgets are snapshots on the way, not runs scheduled for them; the last column is "
            "the end of each run's schedule.",
            "",
            *_markdown_table(*learn_table(result, "maps")),
            "",
            "The same snapshots over all validation queries at once (each map weighted by its "
            "queries; the mean over seeds):",
            "",
            *_markdown_table(*learn_table(result, "queries")),
            "",
            "Each map at the end of each run's schedule (the mean over seeds):",
            "",
            *_markdown_table(*map_table(result)),
            "",
            *[f"- {line}" for line in goal_lines(result) + paper_lines(result)],
            "",
            "The curves are in `learn_curves.png` beside this file.",
            "",
        ]
    )


def plot(result: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(12, 8.5), sharey="row")
    sc = scan_context(result)
    for row, r in enumerate(RADII):
        for m in result["methods"]:
            if m["method"] == SCAN_CONTEXT:
                continue
            c = curves(m, r)
            style = "-" if m["objective"] == "classification" else "--"
            if c:
                axes[row, 0].plot(
                    list(c), [np.mean(v) for v in c.values()], style, marker="o", label=m["method"]
                )
            t = seconds_curve(m, r)
            if t:
                axes[row, 1].plot(*zip(*t), style, marker="o", label=m["method"])
        for col, xlabel in enumerate(("samples seen", "training seconds (first seed)")):
            ax = axes[row, col]
            if r in sc:
                ax.axhline(sc[r], color="black", linestyle=":", label="Scan Context")
            ax.set_xlabel(xlabel)
            ax.set_ylabel(f"val Recall@1 at {r} m")
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)


def write_learn(result: dict[str, Any], out: Path) -> None:
    """``learn.md`` and ``learn_curves.png`` in the study folder (atomic writes)."""
    plot(result, out / "learn_curves.png")
    atomic_write_text(out / "learn.md", render_markdown(result))
