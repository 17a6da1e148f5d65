"""Models: PointNet++ encoder, decoders and the place model built from a :class:`ModelConfig`.

Example::

    >>> import torch
    >>> model = build_model(ModelConfig(preset="lite"), num_classes=10, seed=0)
    >>> emb, logits = model(torch.randn(2, 600, 5) * 10)
    >>> emb.shape, logits.shape
    (torch.Size([2, 256]), torch.Size([2, 10]))
"""

from __future__ import annotations

import torch

from placecell.models.config import PRESETS, ModelConfig, SetAbstractionConfig
from placecell.models.heads import LinearHead, NormalizedHead
from placecell.models.place_model import PlaceModel
from placecell.models.pointnet2 import PointNet2Encoder

__all__ = [
    "PRESETS",
    "LinearHead",
    "ModelConfig",
    "NormalizedHead",
    "PlaceModel",
    "PointNet2Encoder",
    "SetAbstractionConfig",
    "build_model",
    "count_parameters",
]


def build_model(cfg: ModelConfig, num_classes: int, seed: int | None = None) -> PlaceModel:
    """The model for ``num_classes`` classes; with ``seed`` the weights are reproducible and the
    global torch RNG is left untouched."""
    if num_classes < 1:
        raise ValueError(f"num_classes must be >= 1, got {num_classes}; the training split has no classes")
    cfg = cfg.resolved()
    with torch.random.fork_rng(devices=[]):
        if seed is not None:
            torch.manual_seed(seed)
        encoder = PointNet2Encoder(cfg)
        head_type = LinearHead if cfg.head == "linear" else NormalizedHead
        head = head_type(encoder.out_dim, num_classes)
    return PlaceModel(encoder, head, normalize=cfg.normalize)


def count_parameters(module: torch.nn.Module) -> int:
    """Trainable parameters, the number the paper's appendix table reports."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)
