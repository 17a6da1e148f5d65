"""The quality benchmark: one training run and its evaluation, as a docs-ready Recall
table.

Per query set, a row per (map, metric) — Recall@1, @5, @10, @1 % and the chance level of
Recall@1 (what a uniformly random database scan scores) — and a column per radius
(2, 5, 9, 18, 25 m), plus the mean over maps (MAR); with it the machine, the software, the
training cost and the exact command line, in ``quality.md`` and ``quality.json`` (atomic). The
run lives in ``<out>/quality-<timestamp>/`` and is resumable like a sweep's
(:func:`placecell.studies.runner.ensure_run`); every number is read from its metrics files.

Example::

    cfg = load_config("lite", ["data.dataroot=worlds/small", "train.epochs=3"])
    result = run_quality(cfg, Path("runs/quality"))
    print(render_markdown(result))
"""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from placecell import __version__
from placecell.config import Config, dump, load_config
from placecell.evaluation.schema import (
    CHANCE_1,
    PERCENT_KEYS,
    PERCENT_LABELS,
    RECALL_1,
    radius_key,
    read_evaluation,
    recall_key,
)
from placecell.runs import RunDir, atomic_write_json, atomic_write_text
from placecell.studies import provenance
from placecell.studies.runner import REDO_HINT, ensure_run, training_numbers
from placecell.tables import duration, fmt, map_order, markdown_table, millions

METRICS = ((RECALL_1, "Recall@1"), (recall_key(5), "Recall@5"), (recall_key(10), "Recall@10"))
CHANCE = (CHANCE_1, "chance@1 (random scan)")


def run_quality(
    cfg: Config, out: Path, *, name: str = "quality", command: str | None = None
) -> dict[str, Any]:
    """Train (or finish) and evaluate ``cfg`` in ``out``; returns (and writes) quality.json's
    content."""
    out = Path(out)
    cfg = cfg.model_copy(deep=True)
    cfg.data.dataroot = Path(cfg.data.dataroot).resolve()
    out.mkdir(parents=True, exist_ok=True)
    done = ensure_run(cfg, out, name)
    ev = read_evaluation(done.eval_json, REDO_HINT)
    ran = load_config(RunDir(done.run_dir).config)  # what the run stored: its runs_dir and name too
    result = {
        "format": "placecell-quality",
        "version": 1,
        "placecell_version": __version__,
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "command": command or provenance.command_line(),
        "machine": provenance.machine(),
        "run": str(done.run_dir),
        "eval_file": str(done.eval_json),
        "action": done.action,
        "config": ran.model_dump(mode="json"),
        "config_yaml": dump(ran),
        "model": {
            "preset": ran.model.preset,
            "embedding_dim": ran.model.resolved().embedding_dim,
            "normalize": ran.model.normalize,
            "decimation": ran.augment.decimation,
        },
        "dataset": ev["dataset"],
        "protocol": ev["protocol"],
        "description": ev["description"],
        "num_classes": ev["num_classes"],
        "percent_of": ev.get("percent_of", "classes"),
        "distance": ev["metrics"]["distance"],
        "training": training_numbers(done.run_dir),
        "tables": {
            qset: recall_table(s, ev["metrics"]["radii"], ev.get("percent_of", "classes"))
            for qset, s in ev["metrics"]["sets"].items()
        },
    }
    atomic_write_text(out / "quality.md", render_markdown(result))
    atomic_write_json(out / "quality.json", result)
    return result


def recall_table(qset: dict[str, Any], radii: list[float], percent_of: str) -> dict[str, Any]:
    """``{map or "mean": {"n_queries", "k_1%", radius key: {metric: value}}}`` of one query set."""
    pk = PERCENT_KEYS[percent_of]
    keys = [k for k, _ in METRICS] + [recall_key(pk), CHANCE[0]]
    rows = {
        **{m: qset["maps"][m] for m in sorted(qset["maps"], key=map_order)},
        "mean": qset["mean"],
    }
    table: dict[str, Any] = {}
    for name, mm in rows.items():
        entry: dict[str, Any] = {"n_queries": mm.get("n_queries"), "k_1%": mm.get("k", {}).get(pk)}
        for r in radii:
            rk = radius_key(r)
            got = mm.get("radii", {}).get(rk, {})
            entry[rk] = {("recall@1%" if k == recall_key(pk) else k): got.get(k) for k in keys}
        table[name] = entry
    return table


def table_rows(result: dict[str, Any], qset: str) -> tuple[list[str], list[list[Any]]]:
    """Columns and rows of one query set's table: (map, queries, metric, one value per radius)."""
    radii = [radius_key(r) for r in result["config"]["eval"]["radii"]]
    columns = ["map", "queries", "metric", *(f"{r} m" for r in radii)]
    rows: list[list[Any]] = []
    for name, entry in result["tables"][qset].items():
        labels = [
            *METRICS,
            ("recall@1%", f"Recall@1 % (K={entry['k_1%']})" if entry["k_1%"] else "Recall@1 %"),
            CHANCE,
        ]
        for j, (key, label) in enumerate(labels):
            rows.append(
                [
                    name if j == 0 else None,
                    entry["n_queries"] if j == 0 else None,
                    label,
                    *(entry[r][key] for r in radii),
                ]
            )
    return columns, rows


def render_markdown(result: dict[str, Any]) -> str:
    """quality.md: what ran and where, then a table per query set (maps × metrics, radii as
    columns)."""
    tr, cfg, model = result["training"], result["config"], result["model"]
    pk = PERCENT_KEYS[result["percent_of"]]
    distance = (
        "retrieved cell centre (φ⁻¹, the paper)"
        if result["distance"] == "cell"
        else "retrieved exact pose"
    )
    lines = [
        "# placecell quality benchmark",
        "",
        f"- command: `{result['command']}`",
        f"- machine: {provenance.describe(result['machine'])}",
        f"- dataset: `{result['dataset']['root']}`; {result['description']}",
        f"- model: {model['preset']} preset, embedding {model['embedding_dim']}, "
        f"normalisation {'on' if model['normalize'] else 'off'}, decimation {model['decimation']}, "
        f"{millions(tr['parameters'])} parameters, {result['num_classes']:,} classes",
        f"- training: {tr['epochs']} epochs of {tr['train_scans']} scans, batch "
        f"{cfg['train']['batch_size']}, seed {cfg['train']['seed']}; {tr['epoch_s'] or 0:.1f} s "
        f"per epoch, {duration(tr['train_s'])} in all, {tr['samples_per_s'] or 0:.1f} samples/s",
        f"- scored: `{result['eval_file']}` (last.pt); distance: {distance}; Recall@1 % = "
        f"{PERCENT_LABELS[pk]}",
        "",
    ]
    for qset in result["tables"]:
        columns, rows = table_rows(result, qset)
        lines += [
            f"## {qset} queries",
            "",
            *markdown_table(
                columns, rows, align="lrl" + "r" * (len(columns) - 3), cell=_cell, escape=False
            ),
            "",
        ]
    return "\n".join(lines)


def _cell(v: Any) -> str:
    return fmt(v, missing="")
