"""``placecell localize``: where was this scan taken? Embed it and search a place index."""

from __future__ import annotations

from pathlib import Path

import typer

from placecell.cli.app import app


@app.command(
    epilog="Examples:  placecell localize --index indexes/small --checkpoint runs/latest "
    "worlds/small/nuscenes/samples/LIDAR_TOP/x.pcd.bin  |  "
    "placecell localize --index indexes/small --checkpoint runs/latest scan.bin --map "
    "boston-seaport --k 10 --json"
)
def localize(
    scan_file: Path = typer.Argument(..., help="A scan (.pcd.bin, .bin, .npy, .pcd or .ply)."),
    index_dir: Path = typer.Option(
        ..., "--index", help="Index folder written by `placecell index`."
    ),
    checkpoint: Path = typer.Option(
        ..., "--checkpoint", help="The checkpoint the index was built with."
    ),
    map_name: str | None = typer.Option(
        None, "--map", help="Search this map only; default: every map."
    ),
    k: int = typer.Option(5, "--k", min=1, help="How many places to return."),
    device: str = typer.Option("cpu", help="Torch device (cpu, cuda)."),
    json_out: bool = typer.Option(False, "--json", help="Print a JSON object instead of a table."),
) -> None:
    """Print the top-K database places (pose, cell centre, score) for one scan."""
    import json
    import time

    from placecell.console import print_table
    from placecell.data.points import format_for_path, load_points
    from placecell.serve.localizer import Localizer, torch_embedder

    localizer = Localizer(torch_embedder(checkpoint, device), index_dir)
    if map_name is not None and map_name not in localizer.maps:
        raise typer.BadParameter(
            f"map {map_name!r} is not in {index_dir}; it has {', '.join(localizer.maps)}"
        )
    points = load_points(scan_file, format_for_path(scan_file))
    t0 = time.perf_counter()
    emb = localizer.embedder.embed(localizer.embedder.prepare(points, scan_file.name)[None])
    t1 = time.perf_counter()
    answer = localizer.search(emb, k, map_name)[0]
    t2 = time.perf_counter()
    hits = answer["results"]
    timing = {"embed_ms": (t1 - t0) * 1e3, "search_ms": (t2 - t1) * 1e3}
    if json_out:
        typer.echo(
            json.dumps({"scan": str(scan_file), "index": str(index_dir), **answer, **timing})
        )
        return
    columns = ["rank", "map", "x", "y", "yaw", "cell_x", "cell_y", "score", "token"]
    print_table(
        f"{scan_file.name}: top {len(hits)} places",
        columns,
        [[h[c] for c in columns] for h in hits],
        caption=f"score: {localizer.index.schema['score']}; matched: {answer['matched']}; "
        f"embed {timing['embed_ms']:.1f} ms, "
        f"search {timing['search_ms']:.2f} ms",
    )
