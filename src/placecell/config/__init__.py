"""The typed run configuration: every section, and the loader that reads presets,
files and overrides.

This package imports nothing else from placecell, so every stage can depend on it.
"""

from placecell.config.loader import config_from_dict, dump, load_config
from placecell.config.model import ModelConfig, RangeImageConfig, SetAbstractionConfig
from placecell.config.presets import home, preset_names, resolve_config
from placecell.config.sections import (
    AugmentConfig,
    Config,
    ContrastiveConfig,
    DataConfig,
    EvalConfig,
    LevelConfig,
    LossConfig,
    RunConfig,
    TrainConfig,
)

__all__ = [
    "AugmentConfig",
    "Config",
    "ContrastiveConfig",
    "DataConfig",
    "EvalConfig",
    "LevelConfig",
    "LossConfig",
    "ModelConfig",
    "RangeImageConfig",
    "RunConfig",
    "SetAbstractionConfig",
    "TrainConfig",
    "config_from_dict",
    "dump",
    "home",
    "load_config",
    "preset_names",
    "resolve_config",
]
