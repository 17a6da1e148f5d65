"""The place-recognition model: encoder → embedding (optionally L2-normalised) → decoder.

Training uses ``forward`` (embedding and logits for the masked cross-entropy); retrieval uses
``embed`` only, so the decoder, the bulk of the parameters (D × C), never leaves training.
"""

from __future__ import annotations

import torch.nn.functional as F
from torch import Tensor, nn


class PlaceModel(nn.Module):
    """``embed(points) -> (B, D)`` and ``forward(points) -> (emb, logits)``."""

    def __init__(self, encoder: nn.Module, head: nn.Module, normalize: bool = True) -> None:
        super().__init__()
        self.encoder = encoder
        self.head = head
        self.normalize = normalize

    @property
    def embedding_dim(self) -> int:
        return int(self.encoder.out_dim)

    def embed(self, points: Tensor) -> Tensor:
        """Embeddings (B, D) of scans (B, N, C); unit length when ``normalize``."""
        emb = self.encoder(points)
        return F.normalize(emb, dim=-1) if self.normalize else emb

    def forward(self, points: Tensor) -> tuple[Tensor, Tensor]:
        emb = self.embed(points)
        return emb, self.head(emb)
