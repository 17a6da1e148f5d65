"""Where a study's numbers came from: the machine, the software and the exact command line.

Benchmark tables are only comparable when they say what ran them, so every study JSON carries
:func:`machine` and :func:`command_line`.

>>> m = machine()
>>> m["cores"] >= 1 and isinstance(m["cpu"], str) and m["torch"].count(".") >= 1
True
>>> command_line(["/usr/bin/placecell", "bench", "sweep", "--out", "runs/a b"])
"placecell bench sweep --out 'runs/a b'"
"""

from __future__ import annotations

import os
import platform
import shlex
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from placecell import __version__


def cpu_model(cpuinfo: Path = Path("/proc/cpuinfo")) -> str:
    """The CPU's model name from /proc/cpuinfo (the platform's processor string elsewhere)."""
    try:
        for line in cpuinfo.read_text(encoding="utf-8", errors="replace").splitlines():
            key, _, value = line.partition(":")
            if key.strip() in ("model name", "Model", "Hardware"):
                return value.strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(
            ["git", *args],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip()


def machine() -> dict[str, Any]:
    """CPU model, cores, torch / python versions, GPU (if any) and the source commit."""
    import torch

    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    commit = _git("rev-parse", "HEAD")
    dirty = _git("status", "--porcelain", "--untracked-files=no")
    return {
        "cpu": cpu_model(),
        "cores": os.cpu_count() or 1,
        "usable_cores": usable,
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "placecell": __version__,
        "git_commit": commit,
        "git_dirty": bool(dirty) if dirty is not None else None,
    }


def describe(m: dict[str, Any]) -> str:
    """One line for a markdown header: ``CPU (2 cores), torch 2.x, python 3.x``."""
    gpu = f", GPU {m['cuda']}" if m.get("cuda") else ""
    commit = (
        f", commit {m['git_commit'][:10]}{' (modified)' if m.get('git_dirty') else ''}"
        if m.get("git_commit")
        else ""
    )
    return (
        f"{m['cpu']} ({m['usable_cores']} of {m['cores']} cores usable){gpu}, torch {m['torch']}, "
        f"python {m['python']}, placecell {m['placecell']}{commit}"
    )


def command_line(argv: Sequence[str] | None = None, cwd: Path | str | None = None) -> str:
    """The command as a user would type it again: ``placecell`` plus the arguments, shell-quoted,
    with absolute paths inside the working folder written relative to it (also as the value of
    a ``key=value`` override), so a published command names no folder of this machine."""
    argv = list(sys.argv if argv is None else argv)
    here = str(Path(cwd or os.getcwd()).resolve()) + os.sep

    def rel(arg: str) -> str:
        key, sep, value = arg.partition("=")
        if not sep or "/" in key:  # not a key=value override: the whole argument
            key, sep, value = "", "", arg
        return key + sep + value[len(here) :] if value.startswith(here) else arg

    return shlex.join(["placecell", *(rel(a) for a in argv[1:])])
