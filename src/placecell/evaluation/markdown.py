"""Human-readable views of an evaluation result: ``metrics.md`` and the console summary table.

Both read the dict that :func:`placecell.evaluation.evaluate.evaluate` returns (metrics.json's
content). ``metrics.md`` has, per query set, the paper's table (rows Recall@1 and Recall@1 %,
columns the maps and their mean, at 18 m), then every number at every radius, each radius a row
group.
"""

from __future__ import annotations

from typing import Any

from placecell.evaluation import metrics as M
from placecell.evaluation.schema import (
    CHANCE_1,
    F1MAX,
    PERCENT_KEYS,
    PERCENT_LABELS,
    RECALL_1,
    recall_key,
)

HEADLINE_RADIUS = 18.0  # the paper's (LCPR's) radius


def headline_radius(radii: list[float]) -> str:
    """The radius key of the paper's tables: 18 m when reported, else the largest."""
    return M.radius_key(HEADLINE_RADIUS if HEADLINE_RADIUS in radii else max(radii))


def table_rows(result: dict, query_set: str = "val") -> tuple[list[str], list[list[Any]]]:
    """Columns and rows (maps, then mean) of the console summary: Recall@1 at every radius,
    Recall@1 %."""
    m = result["metrics"]
    pk = PERCENT_KEYS[result.get("percent_of", "classes")]
    radii = [M.radius_key(r) for r in m["radii"]]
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
    for name, mm in [*s["maps"].items(), ("mean (MAR)", s["mean"])]:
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


def _fmt(v: Any) -> str:
    return "–" if v is None else f"{v:.3f}" if isinstance(v, float) else f"{v:,}"


def _row(a: str, b: str, values: list[Any]) -> str:
    return f"| {a} | {b} | " + " | ".join(_fmt(v) for v in values) + " |"


def _set_lines(qset: str, s: dict, m: dict, pk: str) -> list[str]:
    """The two tables of one query set."""
    maps = list(s["maps"])
    header = ["| | | " + " | ".join(maps) + " | mean |", "|---|---|" + "---|" * (len(maps) + 1)]
    mean = s["mean"].get("radii", {})
    cell = lambda rk, key: (
        [s["maps"][n]["radii"][rk].get(key) for n in maps] + [mean.get(rk, {}).get(key)]
    )  # noqa: E731
    per_map = lambda f: [f(s["maps"][n]) for n in maps] + [None]  # noqa: E731
    hk = headline_radius(m["radii"])
    lines = [
        f"## {qset} queries",
        "",
        f"Paper layout, radius {hk} m, 1 % = {PERCENT_LABELS[pk]}:",
        "",
        *header,
        _row("Recall@1", "", cell(hk, RECALL_1)),
        _row("Recall@1 %", "", cell(hk, recall_key(pk))),
        "",
        "All radii:",
        "",
        *header,
        _row("queries N′", "", per_map(lambda x: x["n_queries"])),
        _row("unmatched", "", per_map(lambda x: x["n_unmatched"])),
        _row("database", "", per_map(lambda x: x["db_size"])),
    ]
    for key, label in [("1%cls", "classes"), ("1%db", "database"), ("1%q", "queries")]:
        lines.append(_row(f"K of 1 % {label}", "", per_map(lambda x, key=key: x["k"][key])))
    keys = [
        (RECALL_1, "Recall@1"),
        (CHANCE_1, CHANCE_1),
        *((recall_key(k), f"Recall@{k}") for k in m["ks"] if k != 1),
        (recall_key("1%cls"), "Recall@1 % classes"),
        (recall_key("1%db"), "Recall@1 % database"),
        (recall_key("1%q"), "Recall@1 % queries"),
        (F1MAX, "F1max"),
    ]
    for r in m["radii"]:
        rk = M.radius_key(r)
        lines += [
            _row(f"**{rk} m**" if i == 0 else "", label, cell(rk, key))
            for i, (key, label) in enumerate(keys)
        ]
    return lines + [""]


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
