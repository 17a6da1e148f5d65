"""Option types shared by several commands."""

from enum import Enum


class SplitUnit(str, Enum):
    """How the paper protocol cuts train from validation:
    per keyframe (the paper's counts) or per scene."""

    keyframe = "keyframe"
    scene = "scene"
