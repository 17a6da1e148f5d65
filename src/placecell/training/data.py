"""Training samples: load a scan, augment it in a DataLoader worker, label it with its class id.

Reproducibility does not depend on the number of workers or on where a run was resumed:

* the order of an epoch is :class:`EpochSampler`'s permutation of ``(seed, epoch)`` (a
  :class:`~torch.utils.data.DistributedSampler`, so ``torchrun`` ranks get disjoint shares);
* the augmentation of sample ``i`` in epoch ``e`` draws from ``augment.sample_rng(seed, e, i)``;
* :func:`worker_init` seeds each worker's global ``random`` / numpy / torch state from the
  loader's per-epoch generator, for any library code that uses them.

A scan that fails to load (:class:`~placecell.data.record.ScanError`) is replaced by the next
loadable one in the list, and the failure travels with the batch (``Batch.failures``) back to
the main process, which counts and logs it: never fatal, never silent, even inside workers.
"""

from __future__ import annotations

import random
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, DistributedSampler

from placecell.augment import AugmentConfig, collate, sample_rng, train_view
from placecell.data.record import DataError, ScanError, ScanRecord

Failure = tuple[str, str, str]  # (token, path, problem)


class TrainScans(torch.utils.data.Dataset):
    """Item ``i``: a training view of scan ``records[i]``, its class id, and any load failures."""

    def __init__(
        self,
        dataset: Any,
        records: Sequence[ScanRecord],
        labels: np.ndarray,
        augment: AugmentConfig,
        seed: int,
    ) -> None:
        if len(records) != len(labels):
            raise ValueError(f"{len(records)} records but {len(labels)} labels")
        if len(labels) and int(np.min(labels)) < 0:
            raise ValueError("every training scan needs a class id (the class space is built from them)")
        self.dataset = dataset
        self.records = list(records)
        self.labels = np.asarray(labels, dtype=np.int64)
        self.augment = augment
        self.seed = seed
        self.epoch = 0  # set by the training loop before each epoch; workers get a copy

    def __len__(self) -> int:
        return len(self.records)

    def __getitem__(self, i: int) -> tuple[np.ndarray, int, list[Failure]]:
        failures: list[Failure] = []
        for j in range(len(self.records)):  # i, then the scans after it, wrapping around
            k = (i + j) % len(self.records)
            rec = self.records[k]
            try:
                points = self.dataset.load(rec)
            except ScanError as exc:
                failures.append((rec.token, str(rec.path), exc.problem))
                continue
            view = train_view(points, self.augment, sample_rng(self.seed, self.epoch, i))
            return view, int(self.labels[k]), failures
        raise DataError(
            self.records[i].path.parent,
            f"none of the {len(self.records)} training scans could be loaded (first: {failures[0][2]})",
            "check the scan files; `placecell stats` lists the problems",
        )


@dataclass
class Batch:
    """A collated batch plus the scans that failed to load while it was drawn."""

    points: torch.Tensor
    labels: torch.Tensor
    failures: list[Failure]

    def pin_memory(self) -> Batch:
        return Batch(self.points.pin_memory(), self.labels.pin_memory(), self.failures)


def collate_batch(items: list[tuple[np.ndarray, int, list[Failure]]]) -> Batch:
    """:func:`placecell.augment.collate` of the samples, failures concatenated."""
    points, labels = collate([(p, y) for p, y, _ in items])
    return Batch(points, labels, [f for _, _, fs in items for f in fs])


class EpochSampler(DistributedSampler):
    """This rank's share of the ``(seed, epoch)`` permutation, optionally skipping its first items.

    ``skip`` (a multiple of the batch size) resumes a run mid-epoch on exactly the batches it had
    not yet seen.
    """

    def __init__(self, n: int, world_size: int, rank: int, seed: int) -> None:
        super().__init__(range(n), num_replicas=world_size, rank=rank, shuffle=True, seed=seed, drop_last=True)
        self.skip = 0

    def __iter__(self):
        return iter(list(super().__iter__())[self.skip :])

    def __len__(self) -> int:
        return super().__len__() - self.skip


def worker_init(worker_id: int) -> None:
    """Seed a worker's global RNGs from the torch seed the loader's generator gave it."""
    seed = torch.initial_seed() % 2**32
    random.seed(seed)
    np.random.seed(seed)


def make_loader(
    scans: TrainScans, sampler: EpochSampler, batch_size: int, workers: int, pin_memory: bool
) -> DataLoader:
    """The training loader; call :func:`start_epoch` before iterating it each epoch."""
    return DataLoader(
        scans,
        batch_size=batch_size,
        sampler=sampler,
        num_workers=workers,
        collate_fn=collate_batch,
        worker_init_fn=worker_init,
        generator=torch.Generator(),
        drop_last=True,
        pin_memory=pin_memory,
        persistent_workers=False,  # fresh workers per epoch carry the epoch number in their copy
    )


def start_epoch(loader: DataLoader, epoch: int, skip_batches: int = 0) -> None:
    """Point the sampler, the dataset and the worker seeds at ``epoch`` (and skip resumed batches)."""
    sampler: EpochSampler = loader.sampler  # type: ignore[assignment]
    sampler.set_epoch(epoch)
    sampler.skip = skip_batches * int(loader.batch_size or 1)
    loader.dataset.epoch = epoch  # type: ignore[attr-defined]
    loader.generator.manual_seed(sampler.seed * 1_000_003 + epoch)  # type: ignore[union-attr]

