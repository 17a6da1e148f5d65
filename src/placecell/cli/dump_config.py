"""``placecell dump-config``: print the resolved config (file + overrides) as YAML."""

from __future__ import annotations

import typer

from placecell.cli.app import app


@app.command(
    name="dump-config",
    epilog="Examples:  placecell dump-config  (every key with the paper's defaults)  |  "
    "placecell dump-config --config lite train.epochs=3 > my.yaml",
)
def dump_config(
    overrides: list[str] | None = typer.Argument(
        None, metavar="[KEY.SUB=VALUE]...", help="Config overrides, values as YAML: train.epochs=3."
    ),
    config: str | None = typer.Option(
        None, "--config", "-c", help="Preset name or YAML file to start from; default: the paper's."
    ),
) -> None:
    """Check a config and print it resolved: every key, defaults filled in, overrides applied."""
    from placecell.config import dump, load_config

    typer.echo(dump(load_config(config, overrides or [])), nl=False)
