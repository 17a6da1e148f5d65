"""Human-readable views of an evaluation result: ``metrics.md`` and the console summary table.

Both read the dict that :func:`placecell.evaluation.evaluate.evaluate` returns (metrics.json's
content). ``metrics.md`` has, per query set, the paper's table (rows Recall@1 and Recall@1 %,
columns the maps, their mean and all queries pooled, at 18 m), then every number at every radius,
each radius a row group.
"""

from __future__ import annotations

from typing import Any

from placecell.evaluation.schema import (
    ALL_QUERIES,
    CHANCE_1,
    F1MAX,
    PERCENT_KEYS,
    PERCENT_LABELS,
    RECALL_1,
    pooled_recall,
    radius_key,
    recall_key,
)
from placecell.tables import markdown_table

HEADLINE_RADIUS = 18.0  # the paper's (LCPR's) radius


def headline_radius(radii: list[float]) -> str:
    """The radius key of the paper's tables: 18 m when reported, else the largest."""
    return radius_key(HEADLINE_RADIUS if HEADLINE_RADIUS in radii else max(radii))


def table_rows(result: dict, query_set: str = "val") -> tuple[list[str], list[list[Any]]]:
    """Columns and rows (maps, the mean over maps, then all queries pooled) of the console
    summary: Recall@1 at every radius, Recall@1 %."""
    m = result["metrics"]
    pk = PERCENT_KEYS[result.get("percent_of", "classes")]
    radii = [radius_key(r) for r in m["radii"]]
    hk = headline_radius(m["radii"])
    cols = [
        "map",
        "queries",
        "unmatched",
        *(f"R@1 {r} m" for r in radii),
        f"R@1% {hk} m",
        f"chance@1 {hk} m",
        f"F1max {hk} m",
    ]
    s = m["sets"][query_set]
    rows = []
    for name, mm in [*s["maps"].items(), ("mean (MAR)", s["mean"]), (ALL_QUERIES, pooled_set(s))]:
        rr = mm.get("radii", {})
        get = lambda r, key, rr=rr: rr.get(r, {}).get(key)  # noqa: E731
        rows.append(
            [
                name,
                mm.get("n_queries"),
                mm.get("n_unmatched"),
                *(get(r, RECALL_1) for r in radii),
                get(hk, recall_key(pk)),
                get(hk, CHANCE_1),
                get(hk, F1MAX),
            ]
        )
    return cols, rows


def pooled_set(s: dict) -> dict[str, Any]:
    """A query set's rates over all its queries, each once (maps weighted by their matched
    queries), shaped like its mean: ``n_queries`` / ``n_unmatched`` summed, and ``radii`` with
    Recall@K, Recall@1 % and chance@1 (F1max is no per-query rate and is left out)."""
    maps = s["maps"].values()
    rows = {**s["maps"], "mean": s["mean"]}
    keys = {k for mm in maps for row in mm.get("radii", {}).values() for k in row}
    rates = sorted(k for k in keys if k.startswith(("recall@", "chance@")))
    by_key = {k: pooled_recall(rows, k) for k in rates}
    radii = sorted({rk for v in by_key.values() for rk in v}, key=float)
    return {
        "n_queries": sum(mm["n_queries"] for mm in maps),
        "n_unmatched": sum(mm["n_unmatched"] for mm in maps),
        "radii": {rk: {k: by_key[k].get(rk) for k in rates} for rk in radii},
    }


def _set_lines(qset: str, s: dict, m: dict, pk: str) -> list[str]:
    """The two tables of one query set: the paper's layout at the headline radius, then all."""
    maps = list(s["maps"])
    columns = ["", "", *maps, "mean", ALL_QUERIES]
    mean = s["mean"].get("radii", {})
    everyone = pooled_set(s)

    def cell(rk: str, key: str) -> list[Any]:
        summary = [mean.get(rk, {}).get(key), everyone["radii"].get(rk, {}).get(key)]
        return [s["maps"][n]["radii"][rk].get(key) for n in maps] + summary

    def per_map(field: Any, total: Any = None) -> list[Any]:
        return [field(s["maps"][n]) for n in maps] + [None, total]

    hk = headline_radius(m["radii"])
    paper = [["Recall@1", "", *cell(hk, RECALL_1)], ["Recall@1 %", "", *cell(hk, recall_key(pk))]]
    every = [
        ["queries N′", "", *per_map(lambda x: x["n_queries"], everyone["n_queries"])],
        ["unmatched", "", *per_map(lambda x: x["n_unmatched"], everyone["n_unmatched"])],
        ["database", "", *per_map(lambda x: x["db_size"])],
    ]
    for key, label in [("1%cls", "classes"), ("1%db", "database"), ("1%q", "queries")]:
        every.append([f"K of 1 % {label}", "", *per_map(lambda x, key=key: x["k"][key])])
    keys = [
        (RECALL_1, "Recall@1"),
        (CHANCE_1, "chance@1"),
        *((recall_key(k), f"Recall@{k}") for k in m["ks"] if k != 1),
        (recall_key("1%cls"), "Recall@1 % classes"),
        (recall_key("1%db"), "Recall@1 % database"),
        (recall_key("1%q"), "Recall@1 % queries"),
        (F1MAX, "F1max"),
    ]
    for r in m["radii"]:
        rk = radius_key(r)
        every += [
            [f"**{rk} m**" if i == 0 else "", label, *cell(rk, key)]
            for i, (key, label) in enumerate(keys)
        ]
    return [
        f"## {qset} queries",
        "",
        f"Paper layout, radius {hk} m, 1 % = {PERCENT_LABELS[pk]}:",
        "",
        *markdown_table(columns, paper, escape=False),
        "",
        "All radii:",
        "",
        *markdown_table(columns, every, escape=False),
        "",
    ]


def render_markdown(result: dict) -> str:
    """metrics.md: per query set the paper's table (Recall@1 / Recall@1 % at 18 m), then every
    radius."""
    m = result["metrics"]
    pk = PERCENT_KEYS[result.get("percent_of", "classes")]
    ds, ix = result["dataset"], result["index"]
    distance = (
        "retrieved cell centre (φ⁻¹, the paper)"
        if m["distance"] == "cell"
        else "retrieved exact pose"
    )
    lines = [
        "# placecell evaluation",
        "",
        f"- dataset: `{ds['root']}` ({ds['kind']}); protocol **{result['protocol']}** — "
        f"{result['description']}",
        f"- distance: {distance}; classes C = {m['num_classes']:,}; "
        f"1 % of classes = {m['k_one_percent_classes']}",
        f"- model checksum `{result['model_checksum'][:16]}`; index {ix['kind']} ({ix['metric']}); "
        f"K retrieved {result['k_retrieved']}; scan problems: {result['problems']['count']}",
        "- chance@K = expected Recall@K of a uniformly random retrieval; "
        "F1max counts unmatched queries too",
        "",
    ]
    for qset, s in m["sets"].items():
        lines += _set_lines(qset, s, m, pk)
    return "\n".join(lines) + "\n"
