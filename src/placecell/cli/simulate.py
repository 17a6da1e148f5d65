"""``placecell simulate``: write a simulated nuScenes-format LiDAR world."""

from __future__ import annotations

from pathlib import Path

import typer

from placecell.cli.app import app

EPILOG = (
    "Example: [bold]placecell simulate --profile small --seed 0 --out worlds/small[/bold]\n\n"
    "Profiles: tiny (seconds, for tests), small (the demo, about 2,000 keyframes), bench (the "
    "benchmark world, about 17,000 keyframes), full (nuScenes-like, about 40,000 keyframes). "
    "The result loads with the official devkit: NuScenes('v1.0-trainval', dataroot=OUT)."
)


@app.command(
    epilog=EPILOG,
    short_help="Write a simulated nuScenes dataroot: four maps, months of drives, an HDL-32E.",
)
def simulate(
    profile: str = typer.Option("small", "--profile", "-p", help="tiny | small | bench | full"),
    seed: int = typer.Option(0, "--seed", "-s", help="same seed, same bytes"),
    out: Path = typer.Option(
        ...,
        "--out",
        "-o",
        help="dataroot to write (empty, new, or a world written before with the same settings)",
    ),
    sweeps: bool = typer.Option(
        False,
        "--sweeps",
        help="also write the 20 Hz sweeps between keyframes (10x the ray casting and disk)",
    ),
    workers: int = typer.Option(
        0, "--workers", "-j", help="processes rendering logs (0: one per CPU, one for tiny jobs)"
    ),
) -> None:
    """Simulate four nuScenes maps (Boston Seaport, One North, Queenstown, Holland Village) with
    drives over months, an HDL-32E LiDAR and the v1.0-trainval / v1.0-test tables."""
    from placecell.console import info
    from placecell.sim.profiles import PROFILES
    from placecell.sim.simulate import read_marker
    from placecell.sim.simulate import simulate as run

    if profile not in PROFILES:
        raise typer.BadParameter(
            f"unknown profile {profile!r}; choose one of {', '.join(PROFILES)}",
            param_hint="--profile",
        )
    root = run(profile, seed, out, sweeps=sweeps, workers=workers or None)
    marker = read_marker(root) or {}
    kf = marker.get("keyframes", {})
    total = {s: sum(c[s] for c in kf.values()) for s in ("trainval", "test")} if kf else {}
    info(
        f"[green]{root}[/green]: {total.get('trainval', '?')} trainval and "
        f"{total.get('test', '?')} test keyframes, "
        f"{marker.get('bytes', 0) / 1e6:,.0f} MB of LiDAR files"
    )
