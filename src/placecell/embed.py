"""Embed scans with a trained model: load, fixed seeded eval decimation, batch, ``model.embed``.

The decimation of a scan (:func:`placecell.augment.eval_view`) is seeded by ``(seed, token)``,
not by its position in the list or its worker, so the same scan always gives the same embedding:
an index built today matches queries embedded tomorrow, with any batch size or worker count. Scans that cannot be loaded
(:class:`~placecell.data.record.ScanError`) are left out of the result and named in the
returned :class:`~placecell.data.record.ProblemLog`; :func:`surviving` gives the records that
the rows belong to.

Example::

    emb, problems = embed_records(model, dataset, records, decimation=20, seed=0,
                                  batch_size=64, device="cpu", num_points=None)
    kept = surviving(records, problems)      # emb[i] is the embedding of kept[i]
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from placecell.augment import AugmentConfig, eval_view
from placecell.data.record import ProblemLog, ScanError, ScanRecord
from placecell.report import make_progress


class _ScanSet(torch.utils.data.Dataset):
    """Loads and prepares one scan per item; a ScanError becomes ``(i, None, problem)`` (picklable)."""

    def __init__(self, dataset: Any, records: Sequence[ScanRecord], cfg: AugmentConfig, seed: int) -> None:
        self.dataset, self.records, self.cfg, self.seed = dataset, list(records), cfg, seed

    def __len__(self) -> int:
        return len(self.records)

    def __getitem__(self, i: int) -> tuple[int, np.ndarray | None, str | None]:
        rec = self.records[i]
        try:
            return i, eval_view(self.dataset.load(rec), self.cfg, rec.token, self.seed), None
        except ScanError as exc:
            return i, None, exc.problem


def embed_records(
    model: Any,
    dataset: Any,
    records: Sequence[ScanRecord],
    *,
    decimation: int,
    seed: int,
    batch_size: int,
    device: str | torch.device | None = None,
    num_points: int | None = None,
    workers: int = 0,
    description: str = "embedding",
) -> tuple[np.ndarray, ProblemLog]:
    """Embeddings (M, D) float32 of the loadable scans among ``records`` (in order), and the problems.

    ``workers > 0`` loads and decimates scans in DataLoader worker processes. The model runs in
    eval mode under ``torch.inference_mode`` and is put back in the mode it was in.
    ``num_points`` None means ``nominal_points // decimation`` (:class:`AugmentConfig`).
    """
    records = list(records)
    problems = ProblemLog()
    if device is None:
        device = next(model.parameters()).device
    scans = _ScanSet(dataset, records, AugmentConfig(decimation=decimation, num_points=num_points), seed)
    loader = torch.utils.data.DataLoader(scans, batch_size=batch_size, shuffle=False, num_workers=workers,
                                         collate_fn=list)
    out: np.ndarray | None = None
    ok = np.zeros(len(records), dtype=bool)
    was_training = model.training
    model.eval()
    try:
        with torch.inference_mode(), make_progress("scans") as progress:
            task = progress.add_task(description, total=len(records), postfix="")
            for batch in loader:
                good = [(i, pts) for i, pts, _ in batch if pts is not None]
                for i, _, problem in batch:
                    if problem is not None:
                        problems.add(records[i], ScanError(records[i].path, problem))
                if good:
                    x = torch.from_numpy(np.stack([p for _, p in good])).to(device)
                    emb = model.embed(x).float().cpu().numpy()
                    if out is None:
                        out = np.zeros((len(records), emb.shape[1]), dtype=np.float32)
                    rows = np.array([i for i, _ in good])
                    out[rows] = emb
                    ok[rows] = True
                progress.update(task, advance=len(batch), postfix=f"{len(problems)} bad" if len(problems) else "")
    finally:
        model.train(was_training)
    if out is None:
        out = np.zeros((0, int(getattr(model, "embedding_dim", 0))), dtype=np.float32)
        return out, problems
    return out[ok], problems


def surviving(records: Sequence[ScanRecord], problems: ProblemLog) -> list[ScanRecord]:
    """The records that :func:`embed_records` embedded (those not named in ``problems``), in order."""
    bad = {p.token for p in problems.problems}
    return [r for r in records if r.token not in bad]


def embed_scan(model: Any, points: np.ndarray, token: str, *, decimation: int, seed: int,
               num_points: int | None = None, device: str | torch.device | None = None) -> np.ndarray:
    """The embedding (1, D) float32 of one loaded scan, with the same eval view as :func:`embed_records`."""
    if device is None:
        device = next(model.parameters()).device
    view = eval_view(points, AugmentConfig(decimation=decimation, num_points=num_points), token, seed)
    was_training = model.training
    model.eval()
    try:
        with torch.inference_mode():
            return model.embed(torch.from_numpy(view)[None].to(device)).float().cpu().numpy()
    finally:
        model.train(was_training)
