"""Command line: thin wrappers, one module per command; each parses options and calls one function.

Heavy imports (torch, faiss, embree) happen inside the commands so that ``--help`` is instant.
"""

from __future__ import annotations

import importlib
import sys

from placecell.cli.app import app
from placecell.errors import PlacecellError

COMMAND_MODULES = [
    "simulate",
    "stats",
    "train",
    "dump_config",
    "configs",
    "evaluate",
    "index",
    "localize",
    "export",
    "serve",
    "view",
    "bench",
    "bench_compare",
    "bench_holdout",
    "bench_cells",
    "bench_realism",
    "bench_learn",
    "bench_oxford",
    "demo",
]

for _name in COMMAND_MODULES:
    importlib.import_module(f"placecell.cli.{_name}")


def main() -> None:
    """Entry point of the ``placecell`` console script:
    placecell errors become one clear line, exit 2."""
    try:
        app()
    except PlacecellError as exc:
        from placecell.console import err_console

        err_console.print(f"[red]error:[/red] {exc}")
        sys.exit(2)
