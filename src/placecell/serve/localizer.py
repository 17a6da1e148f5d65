"""Where was this scan taken: embed prepared scans with a model (torch or exported) and search
the place index, one batch at a time.

The service and ``placecell localize`` answer with the same object per scan: the top-K database
places (map, pose, cell centre, class id, token, score), plus ``matched`` — whether the top-1
score reaches the map's F1max threshold fitted on the validation queries (stored with an
index written by ``placecell evaluate``; ``null`` when the index has none).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from placecell.evaluation.index import PlaceIndex


@dataclass
class Embedder:
    """Prepared inputs (B, ...) → embeddings (B, D), and the pre-step that prepares one scan."""

    prepare: Callable[[np.ndarray, str], np.ndarray]
    embed: Callable[[np.ndarray], np.ndarray]
    model_checksum: str
    cell_size: float | None = None


def torch_embedder(checkpoint: Path | str, device: str = "cpu") -> Embedder:
    """The checkpoint's model in torch, with the evaluation view of its run."""
    import torch

    from placecell.config import AugmentConfig
    from placecell.evaluation.index import model_checksum
    from placecell.evaluation.retrieval import EmbedSettings
    from placecell.models.sampling import farthest_point_chain
    from placecell.models.trained import load_trained
    from placecell.models.views import model_view
    from placecell.serve.export import centroid_counts

    trained = load_trained(checkpoint, device)
    model = trained.model.eval()
    e = EmbedSettings.from_config(trained.config)
    view = model_view(model, AugmentConfig(decimation=e.decimation, num_points=e.num_points))
    # on CPU, FPS of a few scans is several times faster in numpy (same indices)
    counts = centroid_counts(model) if torch.device(device).type == "cpu" else []

    def embed(x: np.ndarray) -> np.ndarray:
        fps = farthest_point_chain(x[..., :3], counts) if counts else []
        with torch.inference_mode():
            centroids = [torch.from_numpy(c).to(device) for c in fps]
            return model.embed(torch.from_numpy(x).to(device), centroids).float().cpu().numpy()

    return Embedder(
        lambda points, token: view.eval(points, token, e.seed),
        embed,
        model_checksum(model),
        trained.config.data.cell_size,
    )


def exported_embedder(path: Path | str, threads: int | None = None) -> Embedder:
    """An exported model (``placecell export``), run by onnxruntime or torch.jit."""
    from placecell.serve.export import load_exported

    m = load_exported(path, threads=threads)
    return Embedder(m.prepare, m.embed, m.model_checksum)


class Localizer:
    """An embedder and the index it was built for (checked at start by the model checksum)."""

    def __init__(self, embedder: Embedder, index_dir: Path | str) -> None:
        self.embedder = embedder
        self.index_dir = Path(index_dir)
        self.index = PlaceIndex.load(
            self.index_dir,
            expect_model_checksum=embedder.model_checksum,
            expect_cell_size=embedder.cell_size,
        )
        self.thresholds: dict[str, float | None] = dict(
            (self.index.schema.get("match_threshold") or {}).get("maps", {})
        )

    @property
    def maps(self) -> list[str]:
        return list(self.index.maps)

    def localize(
        self, prepared: np.ndarray, k: int, map_name: str | None = None
    ) -> list[dict[str, Any]]:
        """The answer for each prepared scan of the batch (B, ...)."""
        return self.search(self.embedder.embed(prepared), k, map_name)

    def search(self, emb: np.ndarray, k: int, map_name: str | None = None) -> list[dict[str, Any]]:
        """The answer for each embedding (B, D): top ``k`` on ``map_name`` (None: every map)."""
        if map_name is not None:
            scores, rows = self.index.search(map_name, emb, k)
        else:
            scores, rows = self.index.search_all(emb, k)
        return [self._answer(s, r) for s, r in zip(scores, rows)]

    def _answer(self, scores: np.ndarray, rows: np.ndarray) -> dict[str, Any]:
        keep = rows >= 0
        rows, scores = rows[keep], scores[keep]
        meta = self.index.meta
        hits = [
            {
                "rank": i + 1,
                "token": meta.token[r],
                "map": meta.map[r],
                "x": float(meta.x[r]),
                "y": float(meta.y[r]),
                "yaw": float(meta.yaw[r]),
                "cell_x": float(c[0]),
                "cell_y": float(c[1]),
                "class_id": int(meta.class_id[r]),
                "score": float(s),
            }
            for i, (r, s, c) in enumerate(zip(rows, scores, meta.cell_xy(rows)))
        ]
        matched = None
        if hits:
            threshold = self.thresholds.get(hits[0]["map"])
            if threshold is not None:
                matched = bool(hits[0]["score"] >= threshold)
        return {"results": hits, "matched": matched}


def answers(
    localizer: Localizer,
    scans: Sequence[tuple[np.ndarray, str]],
    k: int,
    map_name: str | None = None,
) -> list[dict[str, Any]]:
    """Prepare and localize loaded scans ``(points, token)`` in one batch."""
    batch = np.stack([localizer.embedder.prepare(p, t) for p, t in scans])
    return localizer.localize(batch, k, map_name)
