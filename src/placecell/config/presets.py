"""Presets: the YAML configs shipped inside the package, found by name from any folder.

``--config`` takes a preset name (``lite``, ``paper``, ``demo``, ``oxford``, ...) or a path to a
YAML file; :func:`resolve_config` decides which. An existing file wins, so a local ``lite.yaml``
is never shadowed by the preset of the same stem. Relative paths inside a config
(``data.dataroot``, ``run.runs_dir``) are read under :func:`home`.

>>> "lite" in preset_names()
True
>>> resolve_config("lite").name
'lite.yaml'
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

from placecell.errors import ConfigError

SUFFIX = ".yaml"
HOME_ENV = "PLACECELL_HOME"


def preset_dir() -> Path:
    """The folder of the shipped presets (inside the installed package)."""
    return Path(str(resources.files("placecell") / "presets"))


def preset_names() -> list[str]:
    """Every preset's name, sorted."""
    return sorted(p.name.removesuffix(SUFFIX) for p in preset_dir().glob(f"*{SUFFIX}"))


def preset_summary(name: str) -> str:
    """The first sentence of a preset's leading comment: what it is for."""
    lines = []
    for line in (preset_dir() / f"{name}{SUFFIX}").read_text(encoding="utf-8").splitlines():
        if not line.startswith("#"):
            break
        lines.append(line.lstrip("#").strip())
    text = " ".join(lines)
    end = text.find(". ")
    return text if end < 0 else text[: end + 1]


def resolve_config(spec: Path | str) -> Path:
    """The YAML file that ``spec`` names: an existing file, else the preset of that name."""
    path = Path(spec).expanduser()
    if path.is_file():
        return path
    name = str(spec).removesuffix(SUFFIX)
    if name in preset_names():
        return preset_dir() / f"{name}{SUFFIX}"
    raise ConfigError(
        spec,
        "config file not found, and no preset has that name",
        f"pass a YAML file or one of the presets: {', '.join(preset_names())} "
        "(`placecell configs` lists them)",
    )


def home() -> Path:
    """Where worlds and runs go: ``$PLACECELL_HOME`` when it is set, else the current folder."""
    value = os.environ.get(HOME_ENV, "").strip()
    return Path(value).expanduser().resolve() if value else Path(".")


def under_home(path: Path) -> Path:
    """``path`` itself when absolute, else the same path under :func:`home`."""
    return path if path.is_absolute() else home() / path
