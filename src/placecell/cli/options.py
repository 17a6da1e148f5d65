"""Option types shared by several commands."""

from enum import Enum


class SplitUnit(str, Enum):
    """How the paper protocol cuts train from validation:
    per keyframe (the paper's counts) or per scene."""

    keyframe = "keyframe"
    scene = "scene"


class Protocol(str, Enum):
    """Which scans train, form the database or are queries (see Protocols and metrics)."""

    paper = "paper"
    lcpr = "lcpr"
    autoplace = "autoplace"
    holdout = "holdout"
