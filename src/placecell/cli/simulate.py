"""``placecell simulate``: write a simulated nuScenes-format LiDAR world."""

from __future__ import annotations

from pathlib import Path

import typer

from placecell.cli.app import app

EPILOG = (
    "Example: [bold]placecell simulate --profile small --seed 0 --out worlds/small[/bold]\n\n"
    "Profiles: tiny (seconds, for tests), small (the demo, about 2,000 keyframes), bench (the "
    "benchmark world, about 17,000 keyframes), full (nuScenes-like, about 40,000 keyframes). "
    "The result loads with the official devkit: NuScenes('v1.0-trainval', dataroot=OUT).\n\n"
    "Ablation: [bold]placecell simulate -p small -o worlds/small-no-trees --without vegetation"
    "[/bold]; [bold]placecell simulate --list-effects[/bold] lists the effects and their sources."
)


@app.command(
    epilog=EPILOG,
    short_help="Write a simulated nuScenes dataroot: four maps, months of drives, an HDL-32E.",
)
def simulate(
    profile: str = typer.Option("small", "--profile", "-p", help="tiny | small | bench | full"),
    seed: int = typer.Option(0, "--seed", "-s", help="same seed, same bytes"),
    out: Path = typer.Option(
        None,
        "--out",
        "-o",
        help="dataroot to write (empty, new, or a world written before with the same settings)",
    ),
    sweeps: int = typer.Option(
        0,
        "--sweeps",
        min=0,
        max=9,
        help="also write this many of the nine 20 Hz sweeps before each keyframe, evenly spread "
        "(each costs one keyframe's ray casting and disk; training reads them with "
        "data.train_sweeps)",
    ),
    workers: int = typer.Option(
        0, "--workers", "-j", help="processes rendering logs (0: one per CPU, one for tiny jobs)"
    ),
    realism: str = typer.Option(
        "street",
        "--realism",
        help="street: every street effect (parked cars, traffic, foliage, sensor effects...); "
        "clean: none of them",
    ),
    without: list[str] = typer.Option(
        [], "--without", help="switch one effect off (repeatable), e.g. --without vegetation"
    ),
    with_: list[str] = typer.Option(
        [], "--with", help="switch one effect on (repeatable), e.g. --realism clean --with traffic"
    ),
    list_effects: bool = typer.Option(
        False, "--list-effects", help="list the effects with their sourced figures and exit"
    ),
) -> None:
    """Simulate four nuScenes maps (Boston Seaport, One North, Queenstown, Holland Village) with
    drives over months, an HDL-32E LiDAR and the v1.0-trainval / v1.0-test tables."""
    from placecell.console import info
    from placecell.sim.profiles import PROFILES
    from placecell.sim.realism import Realism
    from placecell.sim.simulate import read_marker
    from placecell.sim.simulate import simulate as run

    if list_effects:
        _print_effects()
        return
    if out is None:
        raise typer.BadParameter("give the dataroot to write", param_hint="--out")
    try:
        effects = Realism.preset(realism, off=without, on=with_)
    except ValueError as err:
        raise typer.BadParameter(str(err), param_hint="--realism/--with/--without") from None
    if profile not in PROFILES:
        raise typer.BadParameter(
            f"unknown profile {profile!r}; choose one of {', '.join(PROFILES)}",
            param_hint="--profile",
        )
    root = run(profile, seed, out, sweeps=sweeps, workers=workers or None, realism=effects)
    marker = read_marker(root) or {}
    kf = marker.get("keyframes", {})
    total = {s: sum(c[s] for c in kf.values()) for s in ("trainval", "test")} if kf else {}
    info(
        f"[green]{root}[/green]: {total.get('trainval', '?')} trainval and "
        f"{total.get('test', '?')} test keyframes, "
        f"{marker.get('bytes', 0) / 1e6:,.0f} MB of LiDAR files"
    )


def _print_effects() -> None:
    """The effects, what each changes, and each parameter with its source, as rich tables."""
    from rich.table import Table

    from placecell.console import console
    from placecell.sim.realism import SOURCES

    table = Table(title="street effects (placecell simulate --without NAME)", show_lines=True)
    for column in ("effect", "parameter", "value", "source"):
        table.add_column(column, overflow="fold")
    for effect, (what, params) in SOURCES.items():
        for k, (name, value, source) in enumerate(params):
            table.add_row(f"[bold]{effect}[/bold]\n{what}" if k == 0 else "", name, value, source)
    console.print(table)
