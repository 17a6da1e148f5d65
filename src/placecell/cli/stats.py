"""``placecell stats``: the paper's Table 1 for any dataset, plus its scan problems."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import typer

from placecell.cli.app import app
from placecell.cli.options import Protocol, SplitUnit

if TYPE_CHECKING:
    from placecell.places.protocols import Split


@app.command(
    epilog="Examples:  placecell stats --dataroot data/nuscenes  |  "
    "placecell stats --dataroot data/nuscenes --split-unit scene --json  |  "
    "placecell stats --dataroot worlds/tiny --protocol lcpr --check-scans"
)
def stats(
    dataroot: Path = typer.Option(
        ..., "--dataroot", help="Dataset root (nuScenes dataroot, KITTI odometry or a scan folder)."
    ),
    protocol: Protocol = typer.Option(
        Protocol.paper,
        help="Split protocol: which scans train, form the database or are queries.",
    ),
    split_unit: SplitUnit = typer.Option(
        SplitUnit.keyframe, help="keyframe: the paper's counts; scene: whole scenes (leakage-free)."
    ),
    cell_size: float = typer.Option(
        1.0, "--cell-size", min=1e-6, help="Grid cell size h in metres."
    ),
    holdout_map: str | None = typer.Option(None, help="Map to hold out (protocol holdout only)."),
    kind: str = typer.Option("auto", help="Dataset kind: auto, nuscenes, kitti or folder."),
    json_out: bool = typer.Option(
        False, "--json", help="Print one JSON object on stdout instead of tables."
    ),
    check_scans: bool = typer.Option(
        False, "--check-scans", help="Load every scan to find NaN, empty or truncated ones."
    ),
) -> None:
    """Print the paper's Table 1 (N Train, N Val, N′ Val, N Test, N′ Test, C_DB, C_q) per map."""
    import json

    from placecell.data import open_dataset
    from placecell.places import table1 as core
    from placecell.places.protocols import make_split

    dataset = open_dataset(dataroot, kind=kind)
    try:
        split = make_split(
            dataset.records, protocol.value, cell_size, split_unit.value, holdout_map
        )
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None
    scan_problems = core.check_scans(dataset) if check_scans else None
    result = core.compute_stats(dataset, split, scan_problems)
    if json_out:
        typer.echo(json.dumps(result))
        return
    show_stats(result, dataset.name, split, checked_scans=check_scans)


def show_stats(result: dict, name: str, split: Split, checked_scans: bool = False) -> None:
    """Print Table 1, the ratios and the scan problems of a
    :func:`placecell.places.table1.compute_stats` result."""
    from placecell.console import info, print_table
    from placecell.places import table1 as core

    title = (
        f"{name}: protocol {split.protocol}, split unit {split.split_unit}, "
        f"cell {split.cell_size:g} m"
    )
    columns, rows = core.table1_rows(result)
    print_table(title, columns, rows, caption=f"C = {result['classes_total']:,} classes in all")
    info(split.description)
    columns, rows = core.ratio_rows(result)
    print_table("Ratios", columns, rows)
    kinds, files = core.problem_rows(result)
    checked = (
        "listing and loading" if checked_scans else "listing only; --check-scans loads every scan"
    )
    if kinds:
        print_table(f"Scan problems ({checked})", ["problem", "scans"], kinds)
        print_table("First problem files", ["problem", "file"], files)
    else:
        info(f"no scan problems found ({checked})")
