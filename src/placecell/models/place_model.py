"""The place-recognition model: encoder → embedding → [neck] → L2 normalisation → decoder.

The optional neck (``model.neck=batchnorm``) standardises every embedding channel over the
data, a BatchNorm without γ and β, as the "BNNeck" of classification-trained re-identification
models. An untrained PointNet++ shows why it helps: its raw embeddings are one vector to within
1e-4 (mean cosine to their mean 0.99997), the place lies in that tiny rest, and a linear decoder
on top sees inputs that hardly differ between classes. Standardised, the same rest has unit
variance in every channel: the decoder gets a signal from its first step, and retrieval on the
standardised embeddings is about as good as on the raw ones (``bench/bench_untrained.py``
measures both). In eval mode the neck is a fixed affine map per channel (its running
statistics), so an exported model carries it along.

Training uses ``forward`` (embedding and, with a decoder, logits for the masked cross-entropy);
retrieval uses ``embed`` only, so the decoder, the bulk of the parameters (D × C), never leaves
training. A model trained by a metric-learning objective (triplet loss) has no decoder at all
(``head=None``): its ``forward`` returns ``(emb, None)``.

``spec`` is the resolved :class:`~placecell.config.model.ModelConfig` the model was built from
(``None`` for hand-assembled models); the data pipeline reads it to give the encoder its input
(points or range images, :mod:`placecell.models.views`).
"""

from __future__ import annotations

from typing import Any

import torch.nn.functional as F
from torch import Tensor, nn


class PlaceModel(nn.Module):
    """``embed(inputs) -> (B, D)`` and ``forward(inputs) -> (emb, logits | None)``."""

    def __init__(
        self,
        encoder: nn.Module,
        head: nn.Module | None,
        normalize: bool = True,
        spec: Any = None,
        neck: nn.Module | None = None,
    ) -> None:
        super().__init__()
        self.encoder = encoder
        self.neck = neck
        self.head = head
        self.normalize = normalize
        self.spec = spec

    @property
    def embedding_dim(self) -> int:
        return int(self.encoder.out_dim)

    def embed(self, inputs: Tensor, centroids: list[Tensor] | None = None) -> Tensor:
        """Embeddings (B, D) of scans (points (B, N, C) or range images (B, 1, H, W));
        unit length when ``normalize``. ``centroids``: PointNet++'s FPS indices per level,
        computed outside (a single scan's FPS is faster in numpy than in torch)."""
        emb = self.encoder(inputs, centroids) if centroids else self.encoder(inputs)
        if self.neck is not None:
            emb = self.neck(emb)
        return F.normalize(emb, dim=-1) if self.normalize else emb

    def forward(self, inputs: Tensor) -> tuple[Tensor, Tensor | None]:
        emb = self.embed(inputs)
        return emb, (self.head(emb) if self.head is not None else None)
