"""The sweep's table, sweep.md: one row per configuration, every number read from its run's
files."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from placecell.evaluation.schema import (
    PERCENT_KEYS,
    PERCENT_LABELS,
    RECALL_1,
)
from placecell.runs import atomic_write_json, atomic_write_text
from placecell.studies import provenance
from placecell.tables import duration, markdown_table, millions, plain


def table(result: dict[str, Any]) -> tuple[list[str], list[list[Any]]]:
    """The paper's appendix layout: per configuration a Recall@1 row and a Recall@1 % row."""
    maps = result["maps"]
    many_seeds = len(result["seeds"]) > 1
    columns = [
        "emb size",
        "point decim",
        "emb norm",
        *(["seed"] if many_seeds else []),
        "metric",
        *maps,
        "mean",
        "epoch time (s)",
        "train time",
        "params",
        "status",
    ]
    rows: list[list[Any]] = []
    for e in result["entries"]:
        tr = e.get("training") or {}
        head = [
            e["embedding"],
            e["decimation"],
            "on" if e["normalize"] else "off",
            *([e["seed"]] if many_seeds else []),
        ]
        blank = [""] * len(head)  # the second row of a group leaves the configuration cells empty
        status = e["status"] if e["status"] != "failed" else f"failed: {e.get('error', '')}"[:80]
        for j, (key, label) in enumerate(((RECALL_1, "Recall@1"), ("recall@1%", "Recall@1 %"))):
            values = [e.get(key, {}).get(m) for m in [*maps, "mean"]]
            tail = (
                [
                    _round(tr.get("epoch_s")),
                    duration(tr.get("train_s")),
                    millions(tr.get("parameters")),
                    status,
                ]
                if j == 0
                else ["", "", "", ""]
            )
            rows.append([*(head if j == 0 else blank), label, *values, *tail])
    return columns, rows


def _round(v: float | None) -> int | None:
    """Whole seconds, as the paper's table."""
    return None if v is None else int(round(float(v)))


def render_markdown(result: dict[str, Any]) -> str:
    """sweep.md: provenance lines, then the table (pipes in cells escaped)."""
    columns, rows = table(result)
    pk = PERCENT_KEYS.get(result.get("percent_of") or "classes", "1%cls")
    k = result.get("k_one_percent") or {}
    ks = sorted(set(k.values()))
    done = sum(e["status"] == "done" for e in result["entries"])
    tr = next((e["training"] for e in result["entries"] if e.get("training")), {})
    lines = [
        "# placecell hyperparameter sweep (the paper's appendix table)",
        "",
        f"- command: `{result['command']}`",
        f"- dataset: `{result['dataroot']}`; base config `{result['config']}`; overrides: "
        f"{', '.join(f'`{o}`' for o in result['overrides']) or 'none'}",
        f"- {result['query_set']} queries, radius {result['radius']:g} m; Recall@1 % = "
        f"{PERCENT_LABELS[pk]} (K = {', '.join(map(str, ks)) or '–'})",
        f"- {done} of {len(result['entries'])} configurations done; {tr.get('train_scans', '?')} "
        f"training scans, {tr.get('num_classes', '?')} classes; each model scored on its last.pt",
        "- epoch time: mean training-loop time per epoch; train time: their sum (no validation, "
        "no checkpoints)",
        f"- machine: {provenance.describe(result['machine'])}",
        "- numbers read from each run's `metrics.json` and `eval-last/metrics.json`; updated "
        f"{result['updated']}",
        "",
        *markdown_table(columns, rows, align=_align, cell=plain),
    ]
    return "\n".join(lines) + "\n"


def _align(column: str) -> str:
    return "l" if column in ("emb norm", "metric", "status") else "r"


def write_sweep(result: dict[str, Any], out: Path) -> None:
    """sweep.json and sweep.md, each atomically."""
    atomic_write_text(out / "sweep.md", render_markdown(result))
    atomic_write_json(out / "sweep.json", result)
