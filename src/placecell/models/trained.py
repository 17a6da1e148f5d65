"""A trained model from its checkpoint file: what evaluation, indexing and localization load.

Training writes the checkpoint (:mod:`placecell.training.checkpoint` holds the resume side: the
optimiser, the schedule and the RNG states); every later step reads it through here, so that
nothing downstream of a checkpoint depends on the training code::

    trained = load_trained("runs/latest/checkpoints/best.pt")
    emb = trained.model.embed(points)          # trained.classes is the φ table of the run
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from placecell.config import Config, config_from_dict
from placecell.errors import CheckpointError
from placecell.models import build_model
from placecell.places.labels import ClassSpace
from placecell.runs import resolve_checkpoint

FORMAT = "placecell-checkpoint-v1"


def load_checkpoint(path: Path | str) -> tuple[Path, dict[str, Any]]:
    """The checkpoint file that ``path`` names
    (a run folder means its ``last.pt``) and its content."""
    path = resolve_checkpoint(path)
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torn, truncated or foreign files all end here
        raise CheckpointError(
            path,
            f"cannot read the checkpoint ({type(exc).__name__}: {exc})",
            "pass a .pt file written by `placecell train`",
        ) from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise CheckpointError(
            path,
            "not a placecell checkpoint (format "
            f"{ckpt.get('format') if isinstance(ckpt, dict) else type(ckpt).__name__!r})",
            "pass a .pt file written by `placecell train`",
        )
    return path, ckpt


def load_state(module: torch.nn.Module, state: dict[str, torch.Tensor], path: Path) -> None:
    """``load_state_dict`` (strict) whose shape or key errors name the checkpoint."""
    try:
        module.load_state_dict(state)
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()
        detail = "; ".join(line.strip() for line in first[1:4]) or first[0]
        raise CheckpointError(
            path,
            f"the weights do not fit this model: {detail}",
            "the model settings or the class count differ; start a new run",
        ) from None


@dataclass
class Trained:
    """A trained model ready to embed, with the config and class space it was trained with."""

    model: torch.nn.Module
    config: Config
    classes: ClassSpace
    path: Path
    epoch: int


def load_trained(path: Path | str, device: str | torch.device = "cpu") -> Trained:
    """The model of a checkpoint (or of a run folder's ``last.pt``), in eval mode on ``device``."""
    path, ckpt = load_checkpoint(path)
    cfg = config_from_dict(ckpt["config"], f"{path} (stored config)")
    classes = ClassSpace.from_dict(ckpt["classes"])
    model = build_model(cfg.model, classes.num_classes if cfg.train.has_decoder else None)
    load_state(model, ckpt["model"], path)
    model.to(device).eval()
    return Trained(model, cfg, classes, path, int(ckpt["epoch"]))
