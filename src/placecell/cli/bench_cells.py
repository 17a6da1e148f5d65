"""``placecell bench cells``: the cell-size study (grid cell size h × neighbour-mask radius r)."""

from __future__ import annotations

from pathlib import Path

import typer

from placecell.cli.bench import (
    CONFIG,
    DATAROOT,
    OVERRIDES,
    PUBLISH,
    QUERY_SET,
    _stamp,
    bench_app,
    published,
)


@bench_app.command(
    "cells",
    epilog="Examples:  placecell bench cells --dataroot worlds/small train.epochs=1  |  "
    "placecell bench cells --dataroot worlds/bench --grid full --out runs/cells-bench  "
    "(run again with the same --out to resume)",
)
def cells(
    overrides: list[str] | None = OVERRIDES,
    config: str = CONFIG,
    dataroot: Path = DATAROOT,
    cell_sizes: str = typer.Option(
        "0.5,1,2,5,10", "--cell-sizes", help="Grid cell sizes h in metres, comma-separated."
    ),
    radii: str = typer.Option(
        "0,1,2", "--radii", help="Neighbour-mask radii r of the loss, in cells (1: 8 cells)."
    ),
    grid: str = typer.Option(
        "cross",
        "--grid",
        help="cross: every h at the config's r plus every r at its h "
        "(7 runs by default); full: every (h, r) pair (15 runs).",
    ),
    out: Path | None = typer.Option(
        None,
        "--out",
        help="Study folder (default runs/cells-<timestamp>); "
        "an existing one is resumed: finished configurations are skipped.",
    ),
    publish: Path | None = PUBLISH,
    query_set: str = QUERY_SET,
) -> None:
    """Train and evaluate the classification objective at several cell sizes h and mask radii r.

    Each (h, r) is a run folder inside --out, scored on its last.pt. The table — classes, training
    scans per class, matched queries, Recall@1 at 2 m and 18 m and Recall@1 % per map and mean,
    training time — is scored by exact pose on queries that do not depend on h (the paper's
    cell-centre numbers beside it) and goes to <out>/cells.md, cells.json and cells.png.
    """
    from placecell.config import home, load_config
    from placecell.console import info, print_table
    from placecell.studies import provenance
    from placecell.studies.cells import parse_floats, plan, run_cells
    from placecell.studies.cells_report import CAPTION, table
    from placecell.studies.sweep import parse_ints

    base = load_config(
        config, overrides or []
    )  # the cross grid's centre: its data.cell_size, loss.neighbour_radius
    points = plan(
        parse_floats(cell_sizes, "--cell-sizes"),
        parse_ints(radii, "--radii", minimum=0, example="0,1,2"),
        grid,
        centre=(base.data.cell_size, base.loss.neighbour_radius),
    )
    out = out or home() / "runs" / f"cells-{_stamp()}"
    info(f"cell-size study of {len(points)} configurations in [bold]{out}[/bold]")
    result = run_cells(
        config,
        dataroot,
        points,
        out,
        overrides or [],
        query_set=query_set,
        grid=grid,
        command=provenance.command_line(),
    )
    columns, rows = table(result)
    print_table(
        f"cells {out}: {query_set} queries",
        columns,
        rows,
        caption=f"{CAPTION.format(qset=query_set)} {provenance.describe(result['machine'])}",
    )
    info(f"wrote {out / 'cells.md'}, {out / 'cells.json'} and {out / 'cells.png'}")
    published(out, ["cells.md", "cells.png"], publish)
    failed = [e["name"] for e in result["entries"] if e["status"] != "done"]
    if failed:
        info(
            f"[red]{len(failed)} configurations not done:[/red] "
            f"{', '.join(failed)} (run again to retry)"
        )
        raise typer.Exit(1)
