"""``placecell index``: embed a dataset's database scans with a checkpoint and save a
place index folder."""

from __future__ import annotations

from pathlib import Path

import typer

from placecell.cli.app import app
from placecell.cli.evaluate import IndexKind


@app.command(
    short_help="Build the per-map FAISS index of a checkpoint's database scans (for localize).",
    epilog="Examples:  placecell index --checkpoint runs/latest/checkpoints/best.pt "
    "--dataroot worlds/small/nuscenes --out indexes/small  |  "
    "placecell index --checkpoint runs/latest --dataroot data/nuscenes --out indexes/ns "
    "--kind hnsw",
)
def index(
    checkpoint: Path = typer.Option(..., "--checkpoint", help="Checkpoint file or run folder."),
    dataroot: Path | None = typer.Option(
        None, "--dataroot", help="Dataset root; default: the run's."
    ),
    out: Path = typer.Option(..., "--out", help="Index folder to write (replaced atomically)."),
    kind: IndexKind = typer.Option(
        IndexKind.exact, "--kind", help="exact, hnsw or ivfpq (large maps)."
    ),
    device: str = typer.Option("cpu", help="Torch device for embedding (cpu, cuda)."),
    workers: int = typer.Option(0, min=0, help="DataLoader workers that load and decimate scans."),
) -> None:
    """Build one FAISS index per map from the database scans of the run's protocol
    (for localize)."""
    from placecell.console import info, print_table
    from placecell.evaluation.evaluate import index_checkpoint

    built, problems = index_checkpoint(
        checkpoint, dataroot, out, kind=kind.value, device=device, workers=workers
    )
    s = built.schema
    caption = (
        f"{s['dimension']}-d, {s['metric']}, cell {s['cell_size']:g} m, model "
        f"{s['model_checksum'][:12]}"
    )
    print_table(
        f"index {out}",
        ["map", "scans", "kind"],
        [[m["name"], m["rows"], m["kind"]] for m in s["maps"]],
        caption=caption,
    )
    if len(problems):
        info(
            f"{len(problems)} database scans could not be loaded and are not indexed: "
            f"{problems.counts()}"
        )
