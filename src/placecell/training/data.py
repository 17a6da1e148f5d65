"""Training samples: load a scan, make its training view in a DataLoader worker, label it.

A sample is the view (points or a range image, :mod:`placecell.models.views`), the class id of
the scan's cell and its position ``(x, y, map id)`` (what metric-learning objectives mine
positives and negatives from). Reproducibility does not depend on the number of workers or on
where a run was resumed:

* the batches of an epoch are the batch sampler's for ``(seed, epoch)``
  (:mod:`placecell.training.samplers`; ``torchrun`` ranks get disjoint shares);
* the augmentation of sample ``i`` in epoch ``e`` draws from ``augment.sample_rng(seed, e, i)``;
* :func:`worker_init` seeds each worker's global ``random`` / numpy / torch state from the
  loader's per-epoch generator, for any library code that uses them.

A scan that fails to load (:class:`~placecell.data.base.ScanError`) is replaced by the next
loadable one in the list, and the failure travels with the batch (``Batch.failures``) back to
the main process, which counts and logs it: never fatal, never silent, even inside workers.
"""

from __future__ import annotations

import random
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch.utils.data import DataLoader

from placecell.augment import collate, sample_rng
from placecell.data.base import Dataset, ScanRecord
from placecell.errors import DataError, ScanError
from placecell.models.views import ScanView
from placecell.training.samplers import EpochBatches

Failure = tuple[str, str, str]  # (token, path, problem)


class TrainScans(torch.utils.data.Dataset):
    """Item ``i``: a training view of scan ``records[i]``, its class id, its position,
    and any load failures."""

    def __init__(
        self,
        dataset: Dataset,
        records: Sequence[ScanRecord],
        labels: np.ndarray,
        view: ScanView,
        seed: int,
    ) -> None:
        if len(records) != len(labels):
            raise ValueError(f"{len(records)} records but {len(labels)} labels")
        if len(labels) and int(np.min(labels)) < 0:
            raise ValueError(
                "every training scan needs a class id (the class space is built from them)"
            )
        self.dataset = dataset
        self.records = list(records)
        self.labels = np.asarray(labels, dtype=np.int64)
        self.positions = positions(self.records)
        self.view = view
        self.seed = seed
        self.epoch = 0  # set by the training loop before each epoch; workers get a copy

    def __len__(self) -> int:
        return len(self.records)

    def __getitem__(self, i: int) -> tuple[np.ndarray, int, np.ndarray, list[Failure]]:
        failures: list[Failure] = []
        for j in range(len(self.records)):  # i, then the scans after it, wrapping around
            k = (i + j) % len(self.records)
            rec = self.records[k]
            try:
                points = self.dataset.load(rec)
            except ScanError as exc:
                failures.append((rec.token, str(rec.path), exc.problem))
                continue
            view = self.view.train(points, sample_rng(self.seed, self.epoch, i))
            return view, int(self.labels[k]), self.positions[k], failures
        raise DataError(
            self.records[i].path.parent,
            f"none of the {len(self.records)} training scans could be loaded (first: "
            f"{failures[0][2]})",
            "check the scan files; `placecell stats` lists the problems",
        )


def positions(records: Sequence[ScanRecord]) -> np.ndarray:
    """(N, 3) float64 ``x, y, map id`` of records,
    map ids being the rank of the map name (0-based)."""
    names = {m: i for i, m in enumerate(sorted({r.map_name for r in records}))}
    return np.array([[r.x, r.y, names[r.map_name]] for r in records], dtype=np.float64).reshape(
        -1, 3
    )


@dataclass
class Batch:
    """A collated batch (inputs, class ids, positions ``x, y, map id``) plus the scans that
    failed to load."""

    points: torch.Tensor
    labels: torch.Tensor
    positions: torch.Tensor
    failures: list[Failure]

    def pin_memory(self) -> Batch:
        return Batch(
            self.points.pin_memory(),
            self.labels.pin_memory(),
            self.positions.pin_memory(),
            self.failures,
        )

    def to(self, device: torch.device) -> Batch:
        return Batch(
            self.points.to(device, non_blocking=True),
            self.labels.to(device, non_blocking=True),
            self.positions.to(device, non_blocking=True),
            self.failures,
        )

    def __len__(self) -> int:
        return len(self.labels)


def collate_batch(items: list[tuple[np.ndarray, int, np.ndarray, list[Failure]]]) -> Batch:
    """:func:`placecell.augment.collate` of the samples, positions stacked,
    failures concatenated."""
    points, labels = collate([(p, y) for p, y, _, _ in items])
    where = torch.from_numpy(np.stack([xy for _, _, xy, _ in items]))
    return Batch(points, labels, where, [f for *_, fs in items for f in fs])


def worker_init(worker_id: int) -> None:
    """Seed a worker's global RNGs from the torch seed the loader's generator gave it."""
    seed = torch.initial_seed() % 2**32
    random.seed(seed)
    np.random.seed(seed)


def make_loader(
    scans: TrainScans, batches: EpochBatches, workers: int, pin_memory: bool
) -> DataLoader:
    """The training loader over ``batches``; call :func:`start_epoch` before
    iterating it each epoch."""
    return DataLoader(
        scans,
        batch_sampler=batches,
        num_workers=workers,
        collate_fn=collate_batch,
        worker_init_fn=worker_init,
        generator=torch.Generator(),
        pin_memory=pin_memory,
        persistent_workers=False,  # fresh workers per epoch carry the epoch number in their copy
    )


def start_epoch(loader: DataLoader, epoch: int, skip_batches: int = 0) -> None:
    """Point the batch sampler, the dataset and the worker seeds at ``epoch``
    (and skip resumed batches)."""
    batches: EpochBatches = loader.batch_sampler  # type: ignore[assignment]
    batches.set_epoch(epoch, skip_batches)
    loader.dataset.epoch = epoch  # type: ignore[attr-defined]
    loader.generator.manual_seed(batches.seed * 1_000_003 + epoch)  # type: ignore[union-attr]
