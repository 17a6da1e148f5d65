"""``placecell bench learn``: the recipes against samples seen, classification and contrastive,
and Scan Context as a line."""

from __future__ import annotations

from pathlib import Path

import typer

from placecell.cli.bench import (
    CONFIG,
    OVERRIDES,
    PUBLISH,
    _stamp,
    bench_app,
    published,
    study_root,
    unfinished,
)


@bench_app.command(
    "learn",
    short_help="Recall@1 against samples seen for each training recipe: a compute-matched study.",
    epilog="Examples:  placecell bench learn --world small --seeds 1 --encoders pointnet2 "
    "--samples 15000 --every 3000  |  placecell bench learn --world bench --samples 300000 "
    "--every 30000 --out runs/learn-bench  (run again with the same --out to resume)",
)
def learn(
    overrides: list[str] | None = OVERRIDES,
    config: str = CONFIG,
    dataroot: Path | None = typer.Option(
        None, "--dataroot", help="Dataset root (a nuScenes dataroot with sweeps for 'sweeps')."
    ),
    world: str | None = typer.Option(
        None, "--world", help="A simulated world: worlds/NAME (instead of --dataroot)."
    ),
    recipes: str = typer.Option(
        "paper,sweeps,levels,soft,head,best",
        "--recipes",
        help="Recipes, comma-separated: paper, sweeps, levels, coarse, mask4, soft, head, head3, "
        "noyaw, neck, head-levels, best, head-noyaw, defaults (lite's and paper's), light (the "
        "demo's), or changes joined by '+' (head+levels+noyaw).",
    ),
    encoders: str = typer.Option(
        "pointnet2,range_image", "--encoders", help="Encoders, comma-separated."
    ),
    contrastive: bool = typer.Option(
        True,
        "--contrastive/--no-contrastive",
        help="Also train contrastive on the same encoders, with the data and augmentation of "
        "each recipe (its changes to the data and augmentation alone).",
    ),
    seeds: int = typer.Option(3, "--seeds", min=1, help="Seeds per recipe."),
    samples: int = typer.Option(
        60_000, "--samples", min=1, help="Training samples per run (its schedule spans them)."
    ),
    every: int = typer.Option(
        6_000, "--every", min=1, help="Snapshot (and score) every this many samples."
    ),
    out: Path | None = typer.Option(
        None, "--out", help="Study folder (default runs/learn-<timestamp>); resumed if it exists."
    ),
    publish: Path | None = PUBLISH,
) -> None:
    """Train every encoder × recipe × seed for the same number of samples, scoring a snapshot
    every --every samples on the validation queries.

    Writes <out>/learn.md (Recall@1 at 9 / 18 m at every budget), learn_curves.png (against
    samples seen and training seconds, Scan Context as a line) and the compare study's files for
    the final models.
    """
    from placecell.config import home, load_config
    from placecell.console import info
    from placecell.studies import provenance
    from placecell.studies.compare import ENCODERS, parse_names, plan, run_compare
    from placecell.studies.learn_report import write_learn
    from placecell.studies.recipes import parse_recipes

    root = study_root(dataroot, world)
    base_seed = load_config(config, overrides or []).train.seed
    objectives = ["classification", *(["contrastive"] if contrastive else [])]
    points = plan(
        parse_names(encoders, ENCODERS, "--encoders"),
        objectives,
        [base_seed + i for i in range(seeds)],
        parse_recipes(recipes),
    )
    out = out or home() / "runs" / f"learn-{_stamp()}"
    info(f"learning study of {len(points)} runs and Scan Context in [bold]{out}[/bold]")
    result = run_compare(
        config,
        root,
        points,
        out,
        overrides or [],
        command=provenance.command_line(),
        samples=samples,
        snapshot_samples=every,
        latency_queries=50,
    )
    write_learn(result, out)
    info(f"wrote {out / 'learn.md'} and learn_curves.png")
    published(out, ["learn.md", "learn_curves.png"], publish)
    unfinished(result)
