"""``placecell evaluate``: Recall@K tables, retrievals.csv, metrics and plots for a trained run."""

from __future__ import annotations

from enum import Enum
from pathlib import Path

import typer

from placecell.cli.app import app


class IndexKind(str, Enum):
    exact = "exact"
    hnsw = "hnsw"
    ivfpq = "ivfpq"


@app.command(
    epilog="Examples:  placecell evaluate --run runs/latest  |  "
    "placecell evaluate --checkpoint runs/latest/checkpoints/best.pt --out results/best  |  "
    "placecell evaluate --run runs/latest --dataroot worlds/small/nuscenes --json"
)
def evaluate(
    run: Path | None = typer.Option(None, "--run", help="Run folder (its checkpoints/best.pt, else last.pt)."),
    checkpoint: Path | None = typer.Option(None, "--checkpoint", help="A checkpoint file (.pt)."),
    dataroot: Path | None = typer.Option(None, "--dataroot", help="Dataset root; default: the run's data.dataroot."),
    out: Path | None = typer.Option(None, "--out", help="Output folder; default: <run>/eval-<checkpoint>/."),
    kind: IndexKind = typer.Option(IndexKind.exact, "--kind", help="FAISS index: exact, hnsw or ivfpq."),
    device: str = typer.Option("cpu", help="Torch device for embedding (cpu, cuda)."),
    workers: int = typer.Option(0, min=0, help="DataLoader workers that load and decimate scans."),
    allow_other_data: bool = typer.Option(False, "--allow-other-data",
                                          help="Evaluate on data whose class set differs (out of domain)."),
    json_out: bool = typer.Option(False, "--json", help="Print metrics.json on stdout instead of tables."),
) -> None:
    """Recall@1/5/10/1 % at 2-25 m per map and mean, chance level and F1max of a trained run.

    Embeds the database and the val / test queries, searches each query in its own map's index
    and writes metrics.json, metrics.md, retrievals.csv and plots/.
    """
    import json

    from placecell.evaluate import evaluate_checkpoint
    from placecell.report import info, print_table
    from placecell.summary import table_rows

    if (run is None) == (checkpoint is None):
        raise typer.BadParameter("pass exactly one of --run RUN or --checkpoint CKPT")
    if checkpoint is None:
        best = run / "checkpoints" / "best.pt"
        checkpoint = best if best.is_file() else run
    result = evaluate_checkpoint(checkpoint, dataroot=dataroot, out_dir=out, device=device, workers=workers,
                                 index_kind=kind.value, allow_other_data=allow_other_data)
    if json_out:
        typer.echo(json.dumps(result))
        return
    for qset in result["metrics"]["sets"]:
        columns, rows = table_rows(result, qset)
        print_table(f"{qset} queries: Recall@1 ({result['metrics']['distance']} distance)", columns, rows,
                    caption=f"{result['num_classes']:,} classes; 1 % = {result['percent_of']}")
    if result["problems"]["count"]:
        info(f"{result['problems']['count']} scans could not be loaded: {result['problems']['by_kind']} "
             "(listed in metrics.json)")
    info(f"wrote {result['files']['metrics_md']}, metrics.json, retrievals.csv and plots/ in {result['out_dir']}")
