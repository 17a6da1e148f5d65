"""``placecell bench realism``: what each street effect of the simulator costs the methods."""

from __future__ import annotations

from pathlib import Path

import typer

from placecell.cli.bench import PUBLISH, QUERY_SET, _stamp, bench_app, published


@bench_app.command(
    "realism",
    short_help="Simulator ablation: Scan Context (and lite models) on worlds with effects off.",
    epilog="Examples:  placecell bench realism --out runs/realism-small  |  "
    "placecell bench realism --profile bench --variants street,clean --delete-worlds "
    "--out runs/realism-bench  |  placecell bench realism --variants street,clean "
    "--models street,clean --model-override train.epochs=10  "
    "(run again with the same --out to resume)",
)
def realism(
    out: Path | None = typer.Option(
        None, "--out", help="Study folder (default runs/realism-<timestamp>); resumed if it exists."
    ),
    profile: str = typer.Option("small", "--profile", "-p", help="World profile to simulate."),
    seed: int = typer.Option(0, "--seed", "-s", help="World seed."),
    variants: str | None = typer.Option(
        None,
        "--variants",
        help="Comma-separated: street, clean, no-<effect> (default: street, clean and every "
        "no-<effect>).",
    ),
    models: str = typer.Option(
        "",
        "--models",
        help="Variants on which the lite model is also trained, both objectives, both "
        "protocols (e.g. street,clean).",
    ),
    model_override: list[str] = typer.Option(
        ["train.epochs=3"], "--model-override", help="Config override of the model runs (repeat)."
    ),
    delete_worlds: bool = typer.Option(
        False, "--delete-worlds", help="Delete each world once scored (for 10 GB bench worlds)."
    ),
    pictures: bool = typer.Option(
        True, "--pictures/--no-pictures", help="Draw one place on two dates, clean and street."
    ),
    query_set: str = QUERY_SET,
    publish: Path | None = PUBLISH,
) -> None:
    """Simulate the world with every effect, without any, and without each in turn; score Scan
    Context (and optionally the lite models) under the paper and autoplace protocols at 2, 9
    and 18 m. Writes <out>/realism.md, realism.json and the pictures."""
    from placecell.config import home
    from placecell.console import info, print_table
    from placecell.studies import provenance
    from placecell.studies.realism import VARIANTS, run_realism
    from placecell.studies.realism_report import place_pictures, realism_table, write_realism

    out = out or home() / "runs" / f"realism-{_stamp()}"
    names = [v for v in (variants or ",".join(VARIANTS)).split(",") if v]
    chosen = [m for m in models.split(",") if m]
    info(f"realism study in [bold]{out}[/bold]: {', '.join(names)}")
    try:
        result = run_realism(
            out,
            profile,
            seed,
            names,
            chosen,
            model_override,
            keep_worlds=not delete_worlds,
            query_set=query_set,
            command=provenance.command_line(),
        )
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--variants/--models") from None
    print_table(f"Recall@1 ({query_set} queries, mean over maps)", *realism_table(result))
    written = [write_realism(result, out)]
    if pictures:
        written += place_pictures(out, profile, seed)
    info(f"wrote {', '.join(str(p) for p in written)}")
    published(out, [p.name for p in written], publish)
