"""``placecell bench compare``: classification vs contrastive on each encoder, and Scan Context,
in one table."""

from __future__ import annotations

from pathlib import Path

import typer

from placecell.cli.bench import (
    CONFIG,
    OVERRIDES,
    PUBLISH,
    _stamp,
    bench_app,
    published,
    study_root,
    unfinished,
)


@bench_app.command(
    "compare",
    short_help="Classification vs contrastive per encoder, and Scan Context: one table, plots.",
    epilog="Examples:  placecell bench compare --world small --seeds 1 --encoders "
    "pointnet2 train.epochs=2  |  "
    "placecell bench compare --world bench --seeds 3 --budget-minutes 30 --out runs/compare-bench  "
    "(run again with the same --out to resume)",
)
def compare(
    overrides: list[str] | None = OVERRIDES,
    config: str = CONFIG,
    contrastive_config: str = typer.Option(
        "lite-contrastive",
        "--contrastive-config",
        help="Preset or YAML whose contrastive section every run gets.",
    ),
    dataroot: Path | None = typer.Option(
        None, "--dataroot", help="Dataset root (nuScenes dataroot, KITTI or a scan folder)."
    ),
    world: str | None = typer.Option(
        None, "--world", help="A simulated world: worlds/NAME (instead of --dataroot)."
    ),
    seeds: int = typer.Option(
        3, "--seeds", min=1, help="Seeds per method: the config's train.seed, +1, …"
    ),
    budget_minutes: float | None = typer.Option(
        None,
        "--budget-minutes",
        min=0.01,
        help="Training-loop minutes per run (train.max_minutes); "
        "default: the config's whole schedule.",
    ),
    encoders: str = typer.Option(
        "pointnet2,range_image", "--encoders", help="Encoders, comma-separated."
    ),
    objectives: str = typer.Option(
        "classification,contrastive", "--objectives", help="Objectives, comma-separated."
    ),
    scan_context: bool = typer.Option(
        True, "--scan-context/--no-scan-context", help="Also evaluate Scan Context."
    ),
    snapshots: int = typer.Option(
        4, "--snapshots", min=1, help="About this many snapshots per run (the time curve)."
    ),
    snapshot_evals: bool = typer.Option(
        True,
        "--snapshot-evals/--no-snapshot-evals",
        help="Score every snapshot (the time curve, time to 95 %); off: only the "
        "final models, scored snapshots are still read.",
    ),
    latency_queries: int = typer.Option(
        200, "--latency-queries", min=1, help="Queries timed for the latency."
    ),
    out: Path | None = typer.Option(
        None,
        "--out",
        help="Study folder (default runs/compare-<timestamp>); "
        "an existing one is resumed: finished work is skipped.",
    ),
    publish: Path | None = PUBLISH,
) -> None:
    """Train every encoder × objective × seed,
    evaluate them and Scan Context on the same queries, one table.

    Writes <out>/compare.md and compare.json (Recall@1 and Recall@1 % at 2, 9, 18 m per map and
    mean, time to 95 % of the final Recall@1, spread over seeds, parameters, query latency, the
    winner at each radius, precision / recall / F1max over all queries, unmatched ones included),
    recall_vs_time.png, recall_vs_radius.png and precision_recall.png.
    """
    from placecell.config import home, load_config
    from placecell.console import info, print_table
    from placecell.studies import provenance
    from placecell.studies.compare import ENCODERS, OBJECTIVES, parse_names, plan, run_compare
    from placecell.studies.compare_report import main_table, radius_table, verdict_lines

    root = study_root(dataroot, world)
    base_seed = load_config(config, overrides or []).train.seed
    points = plan(
        parse_names(encoders, ENCODERS, "--encoders"),
        parse_names(objectives, OBJECTIVES, "--objectives"),
        [base_seed + i for i in range(seeds)],
    )
    out = out or home() / "runs" / f"compare-{_stamp()}"
    info(
        f"compare of {len(points)} runs{' and Scan Context' if scan_context else ''} in "
        f"[bold]{out}[/bold]"
    )
    result = run_compare(
        config,
        root,
        points,
        out,
        overrides or [],
        contrastive_config=contrastive_config,
        budget_minutes=budget_minutes,
        snapshots=snapshots,
        scan_context=scan_context,
        latency_queries=latency_queries,
        command=provenance.command_line(),
        snapshot_evals=snapshot_evals,
    )
    print_table(
        f"compare {out}: val queries, mean over maps",
        *main_table(result),
        caption=provenance.describe(result["machine"]),
    )
    print_table(
        "Recall@1 by match radius", *radius_table(result), caption="\n".join(verdict_lines(result))
    )
    info(
        f"wrote {out / 'compare.md'}, compare.json, recall_vs_time.png, "
        "recall_vs_radius.png and precision_recall.png"
    )
    published(
        out,
        ["compare.md", "recall_vs_time.png", "recall_vs_radius.png", "precision_recall.png"],
        publish,
    )
    unfinished(result)
