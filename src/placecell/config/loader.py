"""Loading a run configuration: a preset or YAML file, then dotted command-line overrides.

The config is checked before any work starts, and every error names its source (the file or
the override) and the key:

>>> cfg = load_config(None, ["train.epochs=3", "model.embedding_dim=256"])
>>> cfg.train.epochs, cfg.model.embedding_dim, cfg.train.batch_size
(3, 256, 64)
>>> load_config(None, ["train.epoch=3"])  # doctest: +ELLIPSIS
Traceback (most recent call last):
...
placecell.errors.ConfigError: override 'train.epoch=3': train.epoch: unknown key...
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from placecell.config.presets import HOME_ENV, resolve_config, under_home
from placecell.config.sections import Config
from placecell.errors import ConfigError


def load_config(path: Path | str | None = None, overrides: Sequence[str] = ()) -> Config:
    """Config from a preset or YAML file (or the defaults) plus ``key.sub=value`` overrides.

    ``path`` is a file or a preset name (:func:`~placecell.config.presets.resolve_config`);
    override values are YAML scalars. With ``$PLACECELL_HOME`` set, the relative
    ``data.dataroot`` and ``run.runs_dir`` are taken under it.

    Raises :class:`ConfigError` naming the file or the override and the offending key.
    """
    raw: dict[str, Any] = {}
    source = "defaults"
    if path is not None:
        path = resolve_config(path)
        source = str(path)
        raw = _read_yaml(path)
        _validate(raw, source)
    for item in overrides:
        key, value = _parse_override(item)
        _set_dotted(raw, key, value, item)
    if overrides:
        cfg = _validate(raw, f"{source} with overrides", list(overrides))
    else:
        cfg = _validate(raw, source)
    return _home_paths(cfg)


def config_from_dict(raw: dict[str, Any], source: str = "config") -> Config:
    """Validate a plain dict (e.g. the config stored in a checkpoint)."""
    return _validate(raw, source)


def dump(cfg: Config) -> str:
    """The config as YAML that :func:`load_config` reads back to an equal config."""
    return yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False, allow_unicode=True)


def _home_paths(cfg: Config) -> Config:
    if not os.environ.get(HOME_ENV, "").strip():
        return cfg  # relative to the current folder, as written
    cfg.data.dataroot = under_home(cfg.data.dataroot)
    cfg.run.runs_dir = under_home(cfg.run.runs_dir)
    return cfg


def _read_yaml(path: Path) -> dict[str, Any]:
    try:
        raw = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(
            path, f"cannot read the config file ({exc.strerror})", "check the path"
        ) from None
    except yaml.YAMLError as exc:
        raise ConfigError(
            path, f"not valid YAML: {exc}".replace("\n", " "), "fix the syntax"
        ) from None
    if raw is None:
        return {}
    if not isinstance(raw, dict):
        raise ConfigError(
            path, f"the top level must be a mapping of sections, got {type(raw).__name__}"
        )
    return raw


def _parse_override(item: str) -> tuple[str, Any]:
    key, sep, text = item.partition("=")
    key = key.strip()
    if not sep or not key or any(not part for part in key.split(".")):
        raise ConfigError(
            f"override {item!r}",
            "expected KEY.SUB=VALUE",
            "e.g. train.epochs=3 model.embedding_dim=256",
        )
    try:
        value = yaml.safe_load(text) if text.strip() else None
    except yaml.YAMLError:
        value = text  # not a YAML scalar: keep the text, the schema decides whether it fits
    return key, value


def _set_dotted(raw: dict[str, Any], key: str, value: Any, item: str) -> None:
    node = raw
    parts = key.split(".")
    for i, part in enumerate(parts[:-1]):
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            where = ".".join(parts[: i + 1])
            raise ConfigError(f"override {item!r}", f"{where} is a value, not a section")
        node = child
    node[parts[-1]] = value


def _validate(raw: dict[str, Any], source: str, overrides: list[str] | None = None) -> Config:
    try:
        return Config.model_validate(raw)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = ".".join(str(p) for p in err["loc"])
        if overrides:  # name the override that set the bad key, when one did
            source = next(
                (f"override {o!r}" for o in overrides if _same_branch(o.partition("=")[0], loc)),
                source,
            )
        if err["type"] == "extra_forbidden":
            problem = f"{loc}: unknown key"
        elif not loc:  # a rule across sections: its message names the keys
            problem = str(err["msg"]).removeprefix("Value error, ")
        else:
            problem = f"{loc}: {err['msg']} (got {err.get('input')!r})"
        more = len(exc.errors()) - 1
        if more:
            problem += f" (and {more} more problem{'s' if more > 1 else ''})"
        raise ConfigError(
            source, problem, "`placecell dump-config` lists every key with its default"
        ) from None


def _same_branch(key: str, loc: str) -> bool:
    return key == loc or key.startswith(loc + ".") or loc.startswith(key + ".")
