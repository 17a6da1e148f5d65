"""What the sensitivity sweeps (``bench_revisits.py``, ``bench_change.py``) share: simulate a
world with some of the simulator's module constants patched, score it with Scan Context under
the paper and the autoplace protocol, delete it; keep the scores in a resumable JSON; print the
table and write it as markdown with its command and machine.

The world is simulated with one worker: the patches live in this process, and spawned workers
would render without them.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import shutil
import sys
from collections.abc import Callable, Iterable
from pathlib import Path

from placecell.console import print_table
from placecell.runs import atomic_write_text
from placecell.sim.simulate import simulate
from placecell.studies import provenance
from placecell.studies.realism import score_world
from placecell.tables import markdown_table

Patch = Callable[[], contextlib.AbstractContextManager]  # sets the constants while it is entered


def arguments(doc: str, grid: str, out: str) -> argparse.Namespace:
    """The sweeps' common command line: --profile, --seeds, --grid, --out, --markdown."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--profile", default="small")
    ap.add_argument("--seeds", default="0", type=lambda t: [int(s) for s in t.split(",")])
    ap.add_argument("--grid", default=grid)
    ap.add_argument("--out", type=Path, default=Path(out))
    ap.add_argument("--markdown", type=Path)
    return ap.parse_args()


def fmt(values: list[float | None], digits: list[int]) -> list[str]:
    """Each value with its digits; "–" where a world had no query to score."""
    return ["–" if v is None else f"{v:.{d}f}" for v, d in zip(values, digits)]


def mean(rows: list[list[float | None]]) -> list[float | None]:
    """Column means over the seeds that have a value."""
    cols = [[v for v in col if v is not None] for col in zip(*rows)]
    return [sum(c) / len(c) if c else None for c in cols]


def sweep(
    out: Path, study: str, profile: str, jobs: Iterable[tuple[str, str, Patch, dict]]
) -> dict:
    """Run each job ``(key, world name, patch, fields)`` not yet in ``out/<study>.json``:
    simulate ``profile`` at ``fields["seed"]`` under ``patch()``, score the world (evaluations
    in ``out/<name>``), delete it and save its scores beside ``fields``; returns every score."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{study}.json"
    done = json.loads(path.read_text()) if path.is_file() else {}
    for key, name, patch, fields in jobs:
        if key in done:
            continue
        root = out / "worlds" / name
        with patch():
            simulate(profile, int(fields["seed"]), root, workers=1)
        done[key] = {**fields, **score_world(root, out / name)}
        shutil.rmtree(root)
        atomic_write_text(path, json.dumps(done, indent=2, sort_keys=True) + "\n")
    return done


def publish(
    title: str, columns: list[str], rows: list[list[str]], args: argparse.Namespace
) -> None:
    """The table on screen and, with ``--markdown``, in a file headed by the command that made
    it (this script, its profile, seeds and grid) and the machine."""
    print_table(title, columns, rows)
    if args.markdown:
        script = Path(sys.argv[0]).name
        seeds = ",".join(map(str, args.seeds))
        command = (
            f"python bench/{script} --profile {args.profile} --seeds {seeds} --grid {args.grid}"
        )
        machine = provenance.describe(provenance.machine())
        lines = [f"Command: `{command}`; machine: {machine}.", "", *markdown_table(columns, rows)]
        atomic_write_text(args.markdown, "\n".join([*lines, ""]))
