"""Decoders from embeddings to class logits; dropped at inference, where only the embedding counts.

* :class:`LinearHead` — the paper's single fully connected layer, ``z = W e + b``.
* :class:`NormalizedHead` — cosine logits for CosFace / ArcFace margins:

  1. ``ê = e / |e|`` and ``ŵ_c = w_c / |w_c|``;
  2. ``z_c = ŵ_c · ê = cos θ_c ∈ [-1, 1]`` (no bias; the loss adds margin and scale).

Example::

    >>> import torch
    >>> NormalizedHead(8, 5)(torch.randn(3, 8)).abs().max() <= 1
    tensor(True)
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class LinearHead(nn.Linear):
    """``z = W e + b``: the paper's decoder, (B, D) → (B, C)."""

    cosine = False

    def __init__(self, dim: int, num_classes: int) -> None:
        if num_classes < 1:
            raise ValueError(f"num_classes must be >= 1, got {num_classes}")
        super().__init__(dim, num_classes)


class NormalizedHead(nn.Module):
    """``z_c = cos(e, w_c)``: class centres on the unit sphere, (B, D) → (B, C) in [-1, 1]."""

    cosine = True

    def __init__(self, dim: int, num_classes: int) -> None:
        super().__init__()
        if num_classes < 1:
            raise ValueError(f"num_classes must be >= 1, got {num_classes}")
        self.weight = nn.Parameter(torch.empty(num_classes, dim))
        nn.init.normal_(self.weight, std=0.01)

    def forward(self, emb: Tensor) -> Tensor:
        return F.linear(F.normalize(emb, dim=-1), F.normalize(self.weight, dim=-1))

    def extra_repr(self) -> str:
        return f"dim={self.weight.shape[1]}, num_classes={self.weight.shape[0]}"
