"""Models: PointNet++ or range-image encoder, decoders and the place model built from a
:class:`~placecell.config.ModelConfig`.

Example::

    >>> import torch
    >>> from placecell.config import ModelConfig
    >>> model = build_model(ModelConfig(preset="lite"), num_classes=10, seed=0)
    >>> emb, logits = model(torch.randn(2, 600, 5) * 10)
    >>> emb.shape, logits.shape
    (torch.Size([2, 256]), torch.Size([2, 10]))
    >>> # metric learning: no decoder
    >>> build_model(ModelConfig(preset="lite"), num_classes=None).head is None
    True
"""

from __future__ import annotations

import torch

from placecell.config.model import ModelConfig
from placecell.models.decoders import LinearHead, NormalizedHead
from placecell.models.place_model import PlaceModel
from placecell.models.pointnet2 import PointNet2Encoder
from placecell.models.range_image import RangeImageEncoder

__all__ = [
    "LinearHead",
    "NormalizedHead",
    "PlaceModel",
    "PointNet2Encoder",
    "RangeImageEncoder",
    "build_encoder",
    "build_model",
    "count_parameters",
]


def build_model(cfg: ModelConfig, num_classes: int | None, seed: int | None = None) -> PlaceModel:
    """The model for ``num_classes`` classes (``None``: no decoder, for metric-learning objectives).

    With ``seed`` the weights are reproducible and the global torch RNG is left untouched.
    """
    if num_classes is not None and num_classes < 1:
        raise ValueError(
            f"num_classes must be >= 1, got {num_classes}; the training split has no classes"
        )
    cfg = cfg.resolved()
    with torch.random.fork_rng(devices=[]):
        if seed is not None:
            torch.manual_seed(seed)
        encoder = build_encoder(cfg)
        head = None
        if num_classes is not None:
            head_type = LinearHead if cfg.head == "linear" else NormalizedHead
            head = head_type(encoder.out_dim, num_classes)
        neck = None
        if cfg.neck == "batchnorm":
            neck = torch.nn.BatchNorm1d(encoder.out_dim, affine=False)
    return PlaceModel(encoder, head, normalize=cfg.normalize, spec=cfg, neck=neck)


def build_encoder(cfg: ModelConfig) -> torch.nn.Module:
    """The backbone ``cfg.encoder`` names, returning un-normalised embeddings
    (PlaceModel normalises)."""
    cfg = cfg.resolved()
    if cfg.encoder == "pointnet2":
        return PointNet2Encoder(cfg)
    ri = cfg.range_image
    return RangeImageEncoder(
        embedding_dim=int(cfg.embedding_dim or 0),
        normalize=False,
        height=ri.rows,
        channels=ri.channels,
        feature_dim=ri.feature_dim,
        transformer_layers=ri.transformer_layers,
        heads=ri.heads,
        pooling=ri.pooling,
        clusters=ri.clusters,
        range_scale=ri.range_scale,
    )


def count_parameters(module: torch.nn.Module) -> int:
    """Trainable parameters, the number the paper's appendix table reports."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)
