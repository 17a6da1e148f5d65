"""``placecell bench``: studies made of training runs —
the hyperparameter sweep and the quality table."""

from __future__ import annotations

from datetime import datetime
from pathlib import Path

import typer

from placecell.cli.app import app

bench_app = typer.Typer(
    help="Studies that train and evaluate: the paper's hyperparameter sweep, the quality table.",
    no_args_is_help=True,
    rich_markup_mode="rich",
)
app.add_typer(bench_app, name="bench")

OVERRIDES = typer.Argument(
    None,
    metavar="[KEY.SUB=VALUE]...",
    help="Config overrides for every run, values as YAML: train.epochs=2.",
)
CONFIG = typer.Option(
    "lite", "--config", "-c", help="Base config of every run: a preset name or a YAML file."
)
DATAROOT = typer.Option(
    ..., "--dataroot", help="Dataset root (nuScenes dataroot, KITTI or a scan folder)."
)


QUERY_SET = typer.Option(
    "val", "--query-set", help="Queries the study scores: val (the paper's) or test."
)
PUBLISH = typer.Option(
    None,
    "--publish",
    help="Also copy the study's table and plots here, e.g. docs/results/compare-bench "
    "(where its docs page includes them).",
)


def published(out: Path, names: list[str], dest: Path | None) -> None:
    """Copy the study's ``names`` to ``dest`` (``--publish``), when given, and say so."""
    if dest is None:
        return
    from placecell.console import info
    from placecell.studies.publish import publish

    written = publish(out, names, dest)
    info(f"published {', '.join(p.name for p in written)} to [bold]{dest}[/bold]")


def study_root(dataroot: Path | None, world: str | None) -> Path:
    """The dataset of a study given by ``--dataroot PATH`` or ``--world NAME`` (worlds/NAME)."""
    from placecell.config import home
    from placecell.errors import ConfigError

    if (dataroot is None) == (world is None):
        raise ConfigError(
            "--dataroot/--world",
            "give exactly one of --dataroot PATH or --world NAME",
            "e.g. --world small (worlds/small) or --dataroot /data/nuscenes",
        )
    return dataroot if dataroot is not None else home() / "worlds" / str(world)


def unfinished(result: dict) -> None:
    """Exit 1, saying what is missing, when a study has errors or runs that are not done."""
    from placecell.console import info

    if result["errors"] or any(m["status"] != "done" for m in result["methods"]):
        info(
            "[red]not everything is done:[/red] "
            f"{', '.join(result['errors']) or 'see the status column'} (run again to retry)"
        )
        raise typer.Exit(1)


def _stamp() -> str:
    return datetime.now().strftime("%Y%m%d-%H%M%S")


@bench_app.command(
    epilog="Examples:  placecell bench sweep --dataroot worlds/small train.epochs=2  |  "
    "placecell bench sweep --config paper --dataroot data/nuscenes --embedding "
    "16,512,1024,2048,4096 --decimation 20 --normalize off --out runs/sweep-paper  "
    "(run again with the same --out to resume)",
)
def sweep(
    overrides: list[str] | None = OVERRIDES,
    config: str = CONFIG,
    dataroot: Path = DATAROOT,
    embedding: str = typer.Option(
        "16,512,1024", "--embedding", help="Embedding sizes, comma-separated."
    ),
    decimation: str = typer.Option(
        "20,10", "--decimation", help="Point decimation factors k (keep 1/k)."
    ),
    normalize: str = typer.Option(
        "on,off", "--normalize", help="Embedding L2 normalisation: on, off or on,off."
    ),
    seeds: int = typer.Option(
        1, "--seeds", min=1, help="Seeds per configuration: the config's train.seed, +1, …"
    ),
    out: Path | None = typer.Option(
        None,
        "--out",
        help="Sweep folder (default runs/sweep-<timestamp>); "
        "an existing one is resumed: finished configurations are skipped.",
    ),
    publish: Path | None = PUBLISH,
    query_set: str = QUERY_SET,
    radius: float = typer.Option(
        18.0, "--radius", help="Radius of the table's Recall (the paper's 18 m)."
    ),
) -> None:
    """The paper's appendix sweep: train and evaluate embedding × decimation × normalisation.

    Each configuration is a run folder inside --out, scored on its last.pt; the table (Recall@1 and
    Recall@1 % per map, epoch time, train time, parameters) goes to <out>/sweep.md and sweep.json.
    """
    from placecell.config import home, load_config
    from placecell.console import info, print_table
    from placecell.evaluation.schema import PERCENT_KEYS, PERCENT_LABELS
    from placecell.studies import provenance
    from placecell.studies.sweep import parse_ints, parse_switches, plan, run_sweep
    from placecell.studies.sweep_report import table

    base_seed = load_config(config, overrides or []).train.seed
    points = plan(
        parse_ints(embedding, "--embedding"),
        parse_ints(decimation, "--decimation"),
        parse_switches(normalize, "--normalize"),
        [base_seed + i for i in range(seeds)],
    )
    out = out or home() / "runs" / f"sweep-{_stamp()}"
    info(f"sweep of {len(points)} configurations in [bold]{out}[/bold]")
    result = run_sweep(
        config,
        dataroot,
        points,
        out,
        overrides or [],
        query_set=query_set,
        radius=radius,
        command=provenance.command_line(),
    )
    columns, rows = table(result)
    print_table(
        f"sweep {out}: {query_set} queries, Recall within {radius:g} m",
        columns,
        rows,
        caption=f"Recall@1 % = {PERCENT_LABELS[PERCENT_KEYS[result['percent_of'] or 'classes']]}; "
        f"{provenance.describe(result['machine'])}",
    )
    info(f"wrote {out / 'sweep.md'} and {out / 'sweep.json'}")
    published(out, ["sweep.md"], publish)
    failed = [e["name"] for e in result["entries"] if e["status"] != "done"]
    if failed:
        info(
            f"[red]{len(failed)} configurations not done:[/red] "
            f"{', '.join(failed)} (run again to retry)"
        )
        raise typer.Exit(1)


@bench_app.command(
    epilog="Examples:  placecell bench quality --dataroot worlds/small train.epochs=3  |  "
    "placecell bench quality --config paper --dataroot worlds/bench --out runs/quality-bench",
)
def quality(
    overrides: list[str] | None = OVERRIDES,
    config: str = CONFIG,
    dataroot: Path = DATAROOT,
    out: Path | None = typer.Option(
        None,
        "--out",
        help="Output folder (default runs/quality-<timestamp>); an existing one is resumed.",
    ),
    publish: Path | None = PUBLISH,
) -> None:
    """One training run and its per-map Recall table at every radius (2–25 m), for the docs.

    Writes <out>/quality.md and quality.json with the machine, the software and the command line.
    """
    from placecell.config import home, load_config
    from placecell.console import info, print_table
    from placecell.studies import provenance
    from placecell.studies.quality import run_quality, table_rows

    cfg = load_config(config, [f"data.dataroot={Path(dataroot).resolve()}", *(overrides or [])])
    out = out or home() / "runs" / f"quality-{_stamp()}"
    result = run_quality(cfg, out, command=provenance.command_line())
    for qset in result["tables"]:
        columns, rows = table_rows(result, qset)
        print_table(
            f"{qset} queries: Recall per map and radius",
            columns,
            rows,
            caption=f"{result['num_classes']:,} classes; {provenance.describe(result['machine'])}",
        )
    info(f"wrote {out / 'quality.md'} and {out / 'quality.json'} (run {result['run']})")
    published(out, ["quality.md"], publish)


@bench_app.command(
    "head-recall",
    context_settings={"allow_extra_args": True, "ignore_unknown_options": True},
    add_help_option=False,
    short_help="Recall@1 of the sampled head against the full head, over seeds.",
)
def head_recall(ctx: typer.Context) -> None:
    """Recall@1 of the sampled head against the full head over seeds; --help lists the options.

    Example: placecell bench head-recall --dataroot worlds/small --seeds 2 train.epochs=1
    """
    from placecell.studies import provenance
    from placecell.studies.head_recall import main

    main(list(ctx.args), command=provenance.command_line())
