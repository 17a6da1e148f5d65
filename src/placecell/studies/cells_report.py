"""The cell-size study's table, plot and files (cells.md, cells.json, cells.png), from what
:func:`placecell.studies.cells.collect` read."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from placecell.evaluation.schema import ALL, RECALL_1, recall_key
from placecell.runs import atomic_write_json, atomic_write_text
from placecell.studies import provenance
from placecell.tables import duration, markdown_table, plain

CAPTION = (
    "R@1 / R@1 %: exact-pose distance from the query to the retrieved database scan; at "
    "radius R the {qset} queries scored are those with a database scan (exact pose) within R "
    "— the same queries for every h and r, as the database (the training scans) does not "
    "depend on h; R@1 % takes K = 1 % of the map's database. paper R@1: the paper's rule — "
    "distance from the retrieved scan's cell centre (up to h/√2 away, 7.1 m at h = 10 m) over "
    "the matched queries at that h (cell among the training cells), a set that grows with h. "
    "r is in cells: r = 1 masks the 8 neighbours, (2r+1)·h metres across."
)

METRIC_ROWS = (
    ("pose", "2", RECALL_1, "R@1 2 m"),
    ("pose", "9", RECALL_1, "R@1 9 m"),
    ("pose", "18", RECALL_1, "R@1 18 m"),
    ("pose", "18", recall_key("1%db"), "R@1 % 18 m"),
    ("cell", "2", RECALL_1, "paper R@1 2 m"),
    ("cell", "18", RECALL_1, "paper R@1 18 m"),
)


def table(result: dict[str, Any]) -> tuple[list[str], list[list[Any]]]:
    """Per (h, r) a row group: the metrics of METRIC_ROWS per map and their mean, plus the run's
    size and cost."""
    maps = result["maps"]
    columns = [
        "h (m)",
        "r",
        "classes",
        "scans/class",
        "matched queries",
        "train time",
        "metric",
        *maps,
        "mean",
        ALL,
        "status",
    ]
    rows: list[list[Any]] = []
    for e in result["entries"]:
        c = e["census"]["all"]
        matched = f"{c['matched']} of {c['queries']}"
        status = e["status"] if e["status"] != "failed" else f"failed: {e.get('error', '')}"[:80]
        head = [
            f"{e['cell_size']:g}",
            e["radius"],
            c["classes"],
            f"{c['train_scans'] / max(c['classes'], 1):.2f}",
            matched,
            duration(e.get("train_s")),
        ]
        for j, (view, rk, key, label) in enumerate(METRIC_ROWS):
            values = [
                (e.get(view, {}).get(rk, {}).get(key) or {}).get(m) for m in [*maps, "mean", ALL]
            ]
            rows.append(
                [*(head if j == 0 else [""] * len(head)), label, *values, status if j == 0 else ""]
            )
    return columns, rows


def scored_queries(result: dict[str, Any]) -> dict[str, dict[str, int]]:
    """Per radius key, the pose-scored queries per map (the same in every done run; from the
    first)."""
    done = next((e for e in result["entries"] if e["status"] == "done"), None)
    return {rk: done["pose"][rk]["n_queries"] for rk in done["pose"]} if done else {}


def render_markdown(result: dict[str, Any]) -> str:
    """cells.md: provenance lines, what each column means, then the table (pipes escaped)."""
    columns, rows = table(result)
    done = sum(e["status"] == "done" for e in result["entries"])
    counts = "; ".join(
        f"{rk} m: " + ", ".join(f"{m} {q[m]}" for m in result["maps"] if m in q) + f", all {q[ALL]}"
        for rk, q in scored_queries(result).items()
    )
    levels = result.get("levels", [])
    lines = [
        "# placecell cell-size study (grid cell size h × neighbour-mask radius r)",
        "",
        f"- command: `{result['command']}`",
        f"- dataset: `{result['dataroot']}`; base config `{result['config']}`; overrides: "
        f"{', '.join(f'`{o}`' for o in result['overrides']) or 'none'}; grid {result['grid']}",
        f"- {done} of {len(result['entries'])} configurations done; each model scored on its "
        f"last.pt, {result['query_set']} queries",
        f"- {CAPTION.format(qset=result['query_set'])}",
        "- coarser cells trained beside h (`loss.levels`, scaled with h): "
        + (", ".join(f"{lv['multiple']:g} h (weight {lv['weight']:g})" for lv in levels) or "none"),
        f"- queries scored by the R@1 / R@1 % rows: {counts or '–'} (mean: over the maps with "
        "queries, each map once, as the paper's MAR; all: every query once, so a map of "
        "three queries cannot swing it)",
        "- classes, scans/class and matched queries: the split at that h (all maps); train time: "
        "the training loop's wall time (no validation, no checkpoints)",
        f"- machine: {provenance.describe(result['machine'])}",
        "- numbers recomputed from each run's `eval-last/retrievals.csv`; updated "
        f"{result['updated']}",
        "",
        *markdown_table(columns, rows, align=_align, cell=plain),
    ]
    return "\n".join(lines) + "\n"


def _align(column: str) -> str:
    return "l" if column in ("matched queries", "metric", "status") else "r"


def plot(result: dict[str, Any], path: Path) -> Path:
    """cells.png: Recall@1 over all queries at 2 m and 18 m against h (log axis), one line per r;
    dotted: the paper's rule."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from placecell.evaluation.plots import save_figure

    fig, axes = plt.subplots(1, 2, figsize=(10, 4), dpi=110, sharey=True)
    done = [e for e in result["entries"] if e["status"] == "done"]
    nan = lambda v: np.nan if v is None else v  # noqa: E731 - a run with no scored query
    for ax, rk in zip(axes, ("2", "18")):
        for i, r in enumerate(sorted({e["radius"] for e in done})):
            pts = sorted(
                (
                    e["cell_size"],
                    e["pose"][rk][RECALL_1].get(ALL),
                    e["cell"][rk][RECALL_1].get(ALL),
                )
                for e in done
                if e["radius"] == r
            )
            hs = [p[0] for p in pts]
            ax.plot(
                hs,
                [nan(p[1]) for p in pts],
                marker="o",
                color=f"C{i}",
                label=f"r = {r} (exact pose)",
            )
            ax.plot(
                hs,
                [nan(p[2]) for p in pts],
                marker="x",
                linestyle=":",
                color=f"C{i}",
                label=f"r = {r} (paper: cell centre)",
            )
        ax.set_xscale("log")
        sizes = sorted({e["cell_size"] for e in done})
        ax.set_xticks(sizes, [f"{h:g}" for h in sizes])
        ax.minorticks_off()
        ax.set_xlabel("cell size h (m)")
        ax.set_title(f"Recall@1 within {rk} m, all queries")
        ax.set_ylim(0, 1.02)
        ax.grid(True, alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="best")
        else:
            ax.text(
                0.5, 0.5, "no finished runs yet", ha="center", va="center", transform=ax.transAxes
            )
    axes[0].set_ylabel("Recall@1")
    fig.tight_layout()
    return save_figure(plt, fig, path)


def write_cells(result: dict[str, Any], out: Path) -> None:
    """cells.json, cells.md and cells.png, each atomically."""
    plot(result, out / "cells.png")
    atomic_write_text(out / "cells.md", render_markdown(result))
    atomic_write_json(out / "cells.json", result)
