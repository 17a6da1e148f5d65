"""The hold-one-map-out study's tables, holdout.md, holdout.json and the bar plot holdout.png.

Everything here reads the dict that :func:`placecell.studies.holdout.collect` builds from the
evaluations' metrics.json files; nothing is recomputed.

Example::

    result = json.loads(Path("runs/holdout/holdout.json").read_text())
    columns, rows = ood_table(result)
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from placecell.evaluation.schema import (
    ALL,
    ALL_QUERIES,
    MEAN,
    PERCENT_KEYS,
    PERCENT_LABELS,
    RECALL_1,
    radius_key,
)
from placecell.runs import atomic_write_json, atomic_write_text
from placecell.studies import provenance
from placecell.tables import MISSING, duration, fmt, markdown_table

METRICS = ((RECALL_1, "R@1"), ("recall@1%", "R@1 %"))
GROUP_LABELS = {MEAN: "mean (MAR)", ALL: ALL_QUERIES}
PLOT_COLUMNS = ("in-domain", "out-of-domain", "ensemble mean", "ensemble concat")
PLOT_RADII = (18.0, 2.0)

ALL_MAPS = "all-maps"
RADII = (2.0, 9.0, 18.0)


def holdout_name(map_name: str) -> str:
    """The run (and split) name of the model that never saw ``map_name``."""
    return f"holdout-{map_name}"


def _rows(groups: dict[str, dict[str, Any]], columns: list[str]) -> list[list[Any]]:
    """Per row group (a map, then the mean over maps and all queries) a row per radius × metric:
    name, queries, metric, the columns' values."""
    rows: list[list[Any]] = []
    for name, by_col in groups.items():
        first = next((v for v in by_col.values() if v is not None), None)
        n = first["n_queries"] if first is not None else None
        j = 0
        for r in RADII:
            rk = radius_key(r)
            for key, label in METRICS:
                values = [None if by_col.get(c) is None else by_col[c][rk][key] for c in columns]
                rows.append(
                    [name if j == 0 else "", n if j == 0 else "", f"{label} {rk} m", *values]
                )
                j += 1
    return rows


def ood_table(result: dict[str, Any]) -> tuple[list[str], list[list[Any]]]:
    """Per held-out map: in-domain, the fair pair, out-of-domain and the ensembles (see
    :func:`captions`)."""
    cols = list(result["ood_columns"])
    return ["held-out map", "queries", "metric", *cols], _rows(_labelled(result["ood"]), cols)


def paper_table(result: dict[str, Any]) -> tuple[list[str], list[list[Any]]]:
    """The paper split on every map: the all-maps model, each held-out model, the ensembles."""
    models = list(result["paper_models"])
    return ["map", "queries", "metric", *models], _rows(_labelled(result["paper"]), models)


def _labelled(groups: dict[str, Any]) -> dict[str, Any]:
    """The row groups with the two summaries named for the reader."""
    return {GROUP_LABELS.get(k, k): v for k, v in groups.items()}


def captions(result: dict[str, Any]) -> dict[str, str]:
    """What each table's columns are: model, database and queries, exactly."""
    pk = PERCENT_KEYS[result["percent_of"]]
    qset = result["query_set"]
    scans = (
        f"Every column scores the {qset} queries of the held-out map M against the same database: "
        "M's trainval keyframes in time order, the first ⌊0.9·N⌋ the database, the rest the "
        "queries, kept when their 1 m cell holds a database scan (the paper split and M's holdout "
        "split give exactly these scans). "
    )
    ood = (
        scans
        + "in-domain: the all-maps model (trained on the earlier 90 % of every map, M's database "
        "included) on the paper split; all-maps, holdout split: the same model on M's holdout "
        "split, so its Recall@1 % uses the out-of-domain model's K; out-of-domain: the model "
        "trained on the other maps only, which never saw M; ensemble mean / concat: all held-out "
        "models together on M's holdout split — every member but one trained on M, so not "
        f"out-of-domain. Recall@1 % = {PERCENT_LABELS[pk]} of the split (paper split: all maps' "
        "training cells; holdout split: the other maps'). mean (MAR): over held-out maps with "
        "matched queries, each map once; all queries: every held-out map's queries pooled, each "
        "query once."
    )
    paper = (
        f"The paper split on every map ({qset} queries of map m against m's training scans, the "
        "earlier 90 %): all-maps model, each holdout-M model (on map M it is out-of-domain, "
        "marked † in holdout.md: its database there is scans it never saw), the ensembles of the "
        "held-out models. mean (MAR) as in metrics.json: over maps with matched queries, each map "
        "once; all queries: every map's queries pooled, each query once."
    )
    return {"ood": ood, "paper": paper}


def _md_table(columns: list[str], rows: list[list[Any]], mark_own_map: bool = False) -> list[str]:
    """The table; with ``mark_own_map`` a † marks the held-out model on its own (unseen) map."""
    texts, group = [], None
    for r in rows:
        group = r[0] or group
        own = [
            mark_own_map and j >= 3 and c == holdout_name(str(group)) for j, c in enumerate(columns)
        ]
        texts.append([fmt(v) + (" †" if mark and v is not None else "") for v, mark in zip(r, own)])
    return markdown_table(columns, texts, align="lrl" + "r" * (len(columns) - 3), escape=False)


def render_markdown(result: dict[str, Any]) -> str:
    """holdout.md: provenance, the out-of-domain table, the paper-split table, the runs."""
    cap = captions(result)
    distance = (
        "retrieved cell centre (φ⁻¹, the paper)"
        if result["distance"] == "cell"
        else "retrieved exact pose"
    )
    lines = [
        "# placecell hold-one-map-out study (out-of-domain, ensembles, all maps blindly)",
        "",
        f"- command: `{result['command']}`",
        f"- dataset: `{result['dataroot']}`; base config `{result['config']}`; overrides: "
        f"{', '.join(f'`{o}`' for o in result['overrides']) or 'none'}",
        f"- held-out maps: {', '.join(result['maps'])}; {result['query_set']} queries; distance: "
        f"{distance}",
        f"- machine: {provenance.describe(result['machine'])}",
        "- every number read from the evaluations' `metrics.json` (= recompute_from_csv of their "
        f"retrievals.csv); updated {result['updated']}",
        "",
        "## Out-of-domain: each held-out map",
        "",
        cap["ood"],
        "",
        *_md_table(*ood_table(result)),
        "",
        "## In-domain: the paper split, every map",
        "",
        cap["paper"],
        "",
        *_md_table(*paper_table(result), mark_own_map=True),
        "",
        "## Runs",
        "",
        *markdown_table(
            ["run", "trained on", "scans", "classes", "train time", "folder"],
            [
                [
                    name,
                    "every map" if name == ALL_MAPS else f"all but {name.removeprefix('holdout-')}",
                    run["training"].get("train_scans"),
                    run["training"].get("num_classes"),
                    duration(run["training"].get("train_s")) or MISSING,
                    f"`{run['run']}`",
                ]
                for name, run in result["runs"].items()
            ],
            align="llrrrl",
            escape=False,
        ),
        "",
        "## Evaluations",
        "",
        *markdown_table(
            ["evaluation", "classes", "file"],
            [[k, e["num_classes"], f"`{e['file']}`"] for k, e in result["evaluations"].items()],
            align="lrl",
            escape=False,
        ),
    ]
    return "\n".join(lines) + "\n"


def plot(result: dict[str, Any], path: Path) -> Path:
    """Per held-out map (then the mean over maps and over all queries), Recall@1 bars at 18 m and
    2 m: in-domain, out-of-domain, ensembles."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from placecell.evaluation.plots import save_figure

    groups = [g for g in (*result["maps"], MEAN, ALL) if g in result["ood"]]
    fig, axes = plt.subplots(
        1, len(PLOT_RADII), figsize=(5.2 * len(PLOT_RADII), 4.2), dpi=110, sharey=True
    )
    width = 0.8 / len(PLOT_COLUMNS)
    x = np.arange(len(groups))
    n = [(result["ood"][g]["out-of-domain"] or {}).get("n_queries") for g in groups]
    names = [GROUP_LABELS.get(g, g) for g in groups]
    labels = [f"{g} (n={k})" if k is not None else g for g, k in zip(names, n)]
    for ax, radius in zip(np.atleast_1d(axes), PLOT_RADII):
        rk = radius_key(radius)
        for i, col in enumerate(PLOT_COLUMNS):
            got = [result["ood"][g][col] for g in groups]
            values = [
                np.nan if v is None or v[rk][RECALL_1] is None else v[rk][RECALL_1] for v in got
            ]
            ax.bar(x + (i - (len(PLOT_COLUMNS) - 1) / 2) * width, values, width, label=col)
        ax.set_xticks(x, labels, rotation=20, ha="right", fontsize=8)
        ax.set_ylim(0, 1.02)
        ax.set_title(f"{result['query_set']} Recall@1 within {radius:g} m")
        ax.grid(True, axis="y", alpha=0.3)
    np.atleast_1d(axes)[0].set_ylabel("Recall@1 on the held-out map's queries")
    handles, names = np.atleast_1d(axes)[0].get_legend_handles_labels()
    fig.legend(handles, names, loc="lower center", ncol=len(PLOT_COLUMNS), fontsize=8)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    return save_figure(plt, fig, path)


def write_study(result: dict[str, Any], out: Path) -> None:
    """holdout.png, holdout.md and holdout.json (last, so that it names the plot), each
    atomically."""
    result["files"] = {
        "md": str(out / "holdout.md"),
        "json": str(out / "holdout.json"),
        "plot": str(plot(result, out / "holdout.png")),
    }
    atomic_write_text(out / "holdout.md", render_markdown(result))
    atomic_write_json(out / "holdout.json", result)
