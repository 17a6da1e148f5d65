"""``placecell bench oxford``: the PointNetVLAD Oxford evaluation
(AR@1, AR@1 %) of a checkpoint or Scan Context."""

from __future__ import annotations

from datetime import datetime
from pathlib import Path

import typer

from placecell.cli.bench import bench_app


@bench_app.command(
    "oxford",
    epilog="Examples:  placecell bench oxford --dataroot benchmark_datasets "
    "--checkpoint runs/oxford/latest  |  "
    "placecell bench oxford --dataroot benchmark_datasets --scan-context --out runs/oxford-sc  |  "
    "placecell bench oxford --dataroot my_submaps --checkpoint best.pt "
    "--all-runs --all-scans-are-queries",
)
def oxford(
    dataroot: Path = typer.Option(
        ..., "--dataroot", help="benchmark_datasets/ (or its oxford/ folder)."
    ),
    checkpoint: Path | None = typer.Option(
        None, "--checkpoint", help="A checkpoint or run folder to evaluate."
    ),
    scan_context: bool = typer.Option(
        False, "--scan-context", help="Evaluate Scan Context instead of a model."
    ),
    all_runs: bool = typer.Option(
        False, "--all-runs", help="Every run, not PointNetVLAD's 23 evaluation runs."
    ),
    all_scans_are_queries: bool = typer.Option(
        False,
        "--all-scans-are-queries",
        help="Ignore the four Oxford test regions (other data in this format).",
    ),
    workers: int = typer.Option(0, "--workers", min=0, help="Loader processes for embedding."),
    out: Path | None = typer.Option(
        None, "--out", help="Output folder (default runs/oxford-<timestamp>)."
    ),
) -> None:
    """Every run is a database for the scans of every other run; AR@1 and AR@1 % within 25 m.

    Writes oxford.json, oxford.md and rankings.csv (recomputable) to --out.
    """
    from placecell.config import home
    from placecell.console import info, print_table
    from placecell.data import open_dataset
    from placecell.evaluation.oxford import ModelEncoder, ScanContextEncoder, evaluate_oxford
    from placecell.evaluation.oxford_protocol import evaluation_runs

    if (checkpoint is None) == (not scan_context):
        raise typer.BadParameter("give --checkpoint or --scan-context (one of them)")
    ds = open_dataset(dataroot, kind="oxford")
    runs = None if all_runs else evaluation_runs(ds.root)
    method = (
        ScanContextEncoder.for_submaps()
        if scan_context
        else ModelEncoder(checkpoint, workers=workers)
    )
    out = out or home() / "runs" / f"oxford-{datetime.now():%Y%m%d-%H%M%S}"
    result = evaluate_oxford(
        method, ds, out, runs=runs, all_scans_are_queries=all_scans_are_queries
    )
    print_table(
        f"Oxford: {result['method']}",
        ["AR@1 (%)", "AR@1 % (%)", "pairs", "queries", "bad scans"],
        [
            [
                f"{result['AR@1']:.2f}",
                f"{result['AR@1%']:.2f}",
                str(result["pairs"]),
                f"{result['queries_evaluated']:,}",
                str(result["problems"]["count"]),
            ]
        ],
        caption=result["one_percent_of"],
    )
    info(f"wrote {out / 'oxford.json'}, {out / 'oxford.md'} and {out / 'rankings.csv'}")
