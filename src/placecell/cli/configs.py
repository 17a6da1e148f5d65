"""``placecell configs``: the presets shipped in the package, by name, with what each is for."""

from __future__ import annotations

import typer

from placecell.cli.app import app


@app.command(
    epilog="Examples:  placecell configs  |  placecell dump-config --config lite  |  "
    "placecell train --config lite data.dataroot=worlds/small",
)
def configs(
    paths: bool = typer.Option(False, "--paths", help="Also print each preset's file."),
) -> None:
    """List the config presets that --config accepts by name (a YAML path works too)."""
    from placecell.config.presets import preset_dir, preset_names, preset_summary
    from placecell.console import print_table

    columns = ["preset", "what it is", *(["file"] if paths else [])]
    rows = [
        [name, preset_summary(name), *([str(preset_dir() / f"{name}.yaml")] if paths else [])]
        for name in preset_names()
    ]
    print_table("config presets", columns, rows, caption="use: --config NAME or --config FILE.yaml")
