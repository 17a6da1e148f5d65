"""The typer application object that every command module registers on."""

import typer

app = typer.Typer(
    name="placecell",
    help="LiDAR place recognition as classification over 1 m grid cells.\n\n"
    "Quick start: [bold]placecell demo[/bold] simulates a small world, trains, evaluates and "
    "prints the Recall table.",
    rich_markup_mode="rich",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)


@app.callback()
def _root() -> None:
    """LiDAR place recognition as classification over 1 m grid cells."""
