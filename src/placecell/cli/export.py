"""``placecell export``: the embedding model without its decoder, as ONNX or TorchScript."""

from __future__ import annotations

from pathlib import Path

import typer

from placecell.cli.app import app


@app.command(
    epilog="Examples:  placecell export --checkpoint runs/latest --out model.onnx  |  "
    "placecell export --checkpoint runs/latest/checkpoints/best.pt --out model.ts "
    "--format torchscript"
)
def export(
    checkpoint: Path = typer.Option(
        ..., "--checkpoint", help="A checkpoint, or a run folder (its best.pt)."
    ),
    out: Path = typer.Option(..., "--out", help="The exported model file (and OUT.json beside)."),
    fmt: str = typer.Option(
        "onnx", "--format", help="onnx (runs in onnxruntime) or torchscript (torch.jit)."
    ),
) -> None:
    """Export the embedding model: input the decimated point set (or range image), output the
    L2-normalised embedding; the decoder is dropped."""
    from placecell.console import info
    from placecell.serve.export import FORMATS, export_model, load_exported

    if fmt not in FORMATS:
        raise typer.BadParameter(f"choose one of {', '.join(FORMATS)}", param_hint="--format")
    path = export_model(checkpoint, out, fmt)  # type: ignore[arg-type]
    meta = load_exported(path).meta
    info(
        f"[green]{path}[/green]: {fmt}, input {meta['input']} {meta['input_shape']} "
        f"(decimation {meta['decimation']}), embedding {meta['embedding_dim']}-d; "
        f"sidecar {path.name}.json"
    )
