"""Embed scans with a trained model: load, the model's fixed evaluation view, batch,
``model.embed``.

The evaluation view of a scan (:mod:`placecell.models.views`: seeded decimation for PointNet++
points, the seeded decimation projected for range images) is seeded by ``(seed, token)``, not by
its position in the list or its worker, so the same scan always gives the same embedding: an
index built today matches queries embedded tomorrow, with any batch size or worker count. Scans
that cannot be loaded (:class:`~placecell.data.base.ScanError`) are left out of the result and
named in the returned :class:`~placecell.data.base.ProblemLog`; :func:`surviving` gives the
records that the rows belong to. :func:`map_scans` is the loading loop itself, for any per-scan
description (Scan Context uses it too).

Example::

    emb, problems = embed_records(model, dataset, records, decimation=20, seed=0,
                                  batch_size=64, device="cpu", num_points=None)
    kept = surviving(records, problems)      # emb[i] is the embedding of kept[i]
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from functools import partial

import numpy as np
import torch

from placecell.config import AugmentConfig
from placecell.console import make_progress
from placecell.data.base import Dataset, ProblemLog, ScanRecord
from placecell.errors import ScanError
from placecell.models.place_model import PlaceModel
from placecell.models.views import model_view

Prepare = Callable[[np.ndarray, str], np.ndarray]  # (loaded points, token) -> one input; picklable


class _ScanSet(torch.utils.data.Dataset):
    """Loads and prepares one scan per item; a ScanError becomes ``(i, None, problem)``
    (picklable)."""

    def __init__(self, dataset: Dataset, records: Sequence[ScanRecord], prepare: Prepare) -> None:
        self.dataset, self.records, self.prepare = dataset, list(records), prepare

    def __len__(self) -> int:
        return len(self.records)

    def __getitem__(self, i: int) -> tuple[int, np.ndarray | None, str | None]:
        rec = self.records[i]
        try:
            return i, self.prepare(self.dataset.load(rec), rec.token), None
        except ScanError as exc:
            return i, None, exc.problem


def map_scans(
    dataset: Dataset,
    records: Sequence[ScanRecord],
    prepare: Prepare,
    transform: Callable[[np.ndarray], np.ndarray],
    *,
    batch_size: int,
    workers: int = 0,
    description: str = "scans",
) -> tuple[np.ndarray | None, ProblemLog]:
    """``transform`` of the stacked ``prepare``d loadable scans, row i of the result ↔
    ``surviving(records)[i]``.

    ``prepare`` runs in ``workers`` DataLoader worker processes (0: here); ``transform`` on each
    batch in this process. Returns None (no rows) when no scan could be loaded, and the problems.
    """
    records = list(records)
    problems = ProblemLog()
    loader = torch.utils.data.DataLoader(
        _ScanSet(dataset, records, prepare),
        batch_size=batch_size,
        shuffle=False,
        num_workers=workers,
        collate_fn=list,
    )
    out: np.ndarray | None = None
    ok = np.zeros(len(records), dtype=bool)
    with make_progress("scans") as progress:
        task = progress.add_task(description, total=len(records), postfix="")
        for batch in loader:
            good = [(i, x) for i, x, _ in batch if x is not None]
            for i, _, problem in batch:
                if problem is not None:
                    problems.add(records[i], ScanError(records[i].path, problem))
            if good:
                values = transform(np.stack([x for _, x in good]))
                if out is None:
                    out = np.zeros((len(records), *values.shape[1:]), dtype=values.dtype)
                rows = np.array([i for i, _ in good])
                out[rows] = values
                ok[rows] = True
            progress.update(
                task, advance=len(batch), postfix=f"{len(problems)} bad" if len(problems) else ""
            )
    return (out[ok] if out is not None else None), problems


def embed_records(
    model: PlaceModel,
    dataset: Dataset,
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
    """Embeddings (M, D) float32 of the loadable scans among ``records`` (in order), and the
    problems.

    ``workers > 0`` loads and prepares scans in DataLoader worker processes. The model runs in
    eval mode under ``torch.inference_mode`` and is put back in the mode it was in.
    ``num_points`` None means ``nominal_points // decimation`` (:class:`AugmentConfig`).
    """
    if device is None:
        device = next(model.parameters()).device
    view = model_view(model, AugmentConfig(decimation=decimation, num_points=num_points))

    def embed(x: np.ndarray) -> np.ndarray:
        return model.embed(torch.from_numpy(x).to(device)).float().cpu().numpy()

    was_training = model.training
    model.eval()
    try:
        with torch.inference_mode():
            out, problems = map_scans(
                dataset,
                records,
                partial(view.eval, seed=seed),
                embed,
                batch_size=batch_size,
                workers=workers,
                description=description,
            )
    finally:
        model.train(was_training)
    if out is None:
        out = np.zeros((0, int(getattr(model, "embedding_dim", 0))), dtype=np.float32)
    return out, problems


def surviving(records: Sequence[ScanRecord], problems: ProblemLog) -> list[ScanRecord]:
    """The records that :func:`embed_records` embedded (those not named in ``problems``), in
    order."""
    bad = {p.token for p in problems.problems}
    return [r for r in records if r.token not in bad]


def embed_scan(
    model: PlaceModel,
    points: np.ndarray,
    token: str,
    *,
    decimation: int,
    seed: int,
    num_points: int | None = None,
    device: str | torch.device | None = None,
) -> np.ndarray:
    """The embedding (1, D) float32 of one loaded scan, with the same eval view as
    :func:`embed_records`."""
    if device is None:
        device = next(model.parameters()).device
    view = model_view(model, AugmentConfig(decimation=decimation, num_points=num_points))
    x = view.eval(points, token, seed)
    was_training = model.training
    model.eval()
    try:
        with torch.inference_mode():
            return model.embed(torch.from_numpy(x)[None].to(device)).float().cpu().numpy()
    finally:
        model.train(was_training)
