"""``placecell demo``: simulate the small world, train the lite model, evaluate, print the Recall table."""

from __future__ import annotations

from pathlib import Path

import typer

from placecell.cli.app import app

EPILOG = (
    "Example: [bold]placecell demo[/bold] (what `make demo` runs; about 15 minutes on 2 CPU cores)  |  "
    "[bold]placecell demo train.epochs=1[/bold] (a quicker, weaker run)"
)


@app.command(epilog=EPILOG)
def demo(
    overrides: list[str] = typer.Argument(None, help="Config overrides KEY=VALUE, e.g. train.epochs=2"),
    config: Path = typer.Option(Path("configs/demo.yaml"), "--config", help="Demo training config."),
    world: Path = typer.Option(Path("worlds/small"), "--world", help="Where the simulated world lives "
                               "(written on the first run, reused after)."),
    profile: str = typer.Option("small", "--profile", help="Simulator profile of the demo world."),
    seed: int = typer.Option(0, "--seed", help="Simulator seed (training uses the config's seed)."),
) -> None:
    """Simulate a world, show its Table 1, train the classifier, evaluate and print Recall per map."""
    from placecell.cli.stats import show_stats
    from placecell.data.record import DataError
    from placecell.pipeline import run_demo
    from placecell.report import info, print_table
    from placecell.summary import table_rows

    if not config.is_file():
        raise DataError(config, "demo config not found",
                        "run from the placecell repository root (configs/demo.yaml) or pass --config FILE")
    result = run_demo(config, world, profile, seed, overrides or [])
    show_stats(result.stats, result.dataroot.name, result.split)
    ev = result.evaluation
    for qset in ev["metrics"]["sets"]:
        columns, rows = table_rows(ev, qset)
        print_table(f"{qset} queries: Recall@1 per map ({ev['metrics']['distance']} distance)", columns, rows,
                    caption=f"{ev['num_classes']:,} classes; chance@1 = a random database scan")
    info(f"run folder: [bold]{result.run_dir}[/bold] (config, log, checkpoints, metrics)")
    info(f"evaluation: {ev['out_dir']} (metrics.md, retrievals.csv, plots/*.png)")
