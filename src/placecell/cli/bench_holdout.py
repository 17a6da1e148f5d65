"""``placecell bench holdout``: hold one map out per model, the held-out models as ensembles,
and the all-maps model."""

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
    "holdout",
    short_help="Hold one map out: out-of-domain vs in-domain Recall per map, and ensembles.",
    epilog="Examples:  placecell bench holdout --dataroot worlds/small train.epochs=2  |  "
    "placecell bench holdout --dataroot worlds/bench --maps boston-seaport,singapore-onenorth "
    "--out runs/holdout-bench  "
    "(run again with the same --out to resume: finished runs and evaluations are skipped)",
)
def holdout(
    overrides: list[str] | None = OVERRIDES,
    config: str = CONFIG,
    dataroot: Path = DATAROOT,
    out: Path | None = typer.Option(
        None,
        "--out",
        help="Study folder (default runs/holdout-<timestamp>); an existing one is resumed.",
    ),
    publish: Path | None = PUBLISH,
    maps: str | None = typer.Option(
        None, "--maps", help="Maps to hold out, comma-separated (default: every map)."
    ),
    query_set: str = QUERY_SET,
) -> None:
    """Out-of-domain Recall per map: a model per held-out map trained on the others,
    next to the all-maps model.

    Trains ``all-maps`` (paper protocol) and ``holdout-<map>`` for each held-out map, evaluates the
    held-out models' ensembles (mean and concat of L2-normalised embeddings) on the paper split and
    on each holdout split, and writes <out>/holdout.md, holdout.json and holdout.png.
    """
    from placecell.config import home
    from placecell.console import info, print_table
    from placecell.studies import provenance
    from placecell.studies.holdout import parse_maps, run_holdout
    from placecell.studies.holdout_report import captions, ood_table, paper_table

    out = out or home() / "runs" / f"holdout-{_stamp()}"
    info(f"hold-one-map-out study in [bold]{out}[/bold]")
    result = run_holdout(
        config,
        dataroot,
        out,
        maps=parse_maps(maps),
        overrides=overrides or [],
        query_set=query_set,
        command=provenance.command_line(),
    )
    cap = captions(result)
    print_table(
        f"out-of-domain: {query_set} queries of each held-out map",
        *ood_table(result),
        caption=cap["ood"],
    )
    print_table(
        f"in-domain: the paper split, {query_set} queries of every map",
        *paper_table(result),
        caption=cap["paper"],
    )
    info(f"wrote {out / 'holdout.md'}, holdout.json and holdout.png")
    published(out, ["holdout.md", "holdout.png"], publish)
