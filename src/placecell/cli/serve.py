"""``placecell serve``: the localization service over HTTP (FastAPI, uvicorn)."""

from __future__ import annotations

import os
from pathlib import Path

import typer

from placecell.cli.app import app


@app.command(
    epilog="Examples:  placecell serve --index runs/latest/eval-best/index --checkpoint "
    "runs/latest  |  placecell serve --index I --model model.onnx --port 8000 --api-key s3cret  "
    "|  curl --data-binary @scan.pcd.bin 'http://127.0.0.1:8000/localize?k=5'"
)
def serve(
    index_dir: Path = typer.Option(..., "--index", help="Index folder (placecell evaluate/index)."),
    checkpoint: Path | None = typer.Option(
        None, "--checkpoint", help="The checkpoint the index was built with (torch)."
    ),
    model: Path | None = typer.Option(
        None, "--model", help="Or its exported model (placecell export): ONNX or TorchScript."
    ),
    host: str = typer.Option("127.0.0.1", "--host", help="Interface to listen on."),
    port: int = typer.Option(8000, "--port", min=0, max=65535),
    api_key: str | None = typer.Option(
        None, "--api-key", help="Require this key (X-API-Key); default: $PLACECELL_API_KEY."
    ),
    max_body_mb: float = typer.Option(16.0, "--max-body-mb", min=0.001, help="Body limit (413)."),
    max_batch: int = typer.Option(16, "--max-batch", min=1, help="Scans per forward pass."),
    max_wait_ms: float = typer.Option(
        5.0,
        "--max-wait-ms",
        min=0,
        help="Longest a batch waits for requests still being read (a lone one never waits).",
    ),
    threads: int | None = typer.Option(None, "--threads", min=1, help="Model threads."),
) -> None:
    """Answer POST /localize with the top-K places of a scan; micro-batches concurrent requests.

    At start the model's checksum must match the index's, or the service refuses to start.
    OpenAPI docs at /docs; Prometheus metrics at /metrics.
    """
    import uvicorn

    from placecell.console import info
    from placecell.serve.app import create_app
    from placecell.serve.localizer import Localizer, exported_embedder, torch_embedder

    if (checkpoint is None) == (model is None):
        raise typer.BadParameter("give exactly one of --checkpoint or --model")
    if threads:
        import torch

        torch.set_num_threads(threads)
    embedder = torch_embedder(checkpoint) if checkpoint else exported_embedder(model, threads)
    localizer = Localizer(embedder, index_dir)
    key = api_key or os.environ.get("PLACECELL_API_KEY") or None
    service = create_app(
        localizer,
        api_key=key,
        max_body=int(max_body_mb * 1024 * 1024),
        max_batch=max_batch,
        max_wait_ms=max_wait_ms,
    )
    info(
        f"serving {len(localizer.index.meta):,} places on {', '.join(localizer.maps)} at "
        f"http://{host}:{port} (docs /docs){'; API key required' if key else ''}"
    )
    uvicorn.run(service, host=host, port=port, log_level="warning")
