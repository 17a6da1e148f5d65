"""Which scans go into each training batch:
shuffled (classification) or places with positives (triplets).

Both are batch samplers of one rank's share of an epoch, fixed by ``(seed, epoch)`` alone, that
resume mid-epoch by skipping the batches already done (``set_epoch(epoch, skip)``):

* :class:`ShuffledBatches` — the ``(seed, epoch)`` permutation of a
  :class:`~torch.utils.data.DistributedSampler` (``torchrun`` ranks get disjoint shares), cut into
  full batches.
* :class:`PlaceBatches` — ``P = batch_size / K`` groups of ``K`` scans: an anchor and ``K − 1``
  of its positives (same map, within ``radius`` metres), the anchors drawn in a shuffled order
  without repeating a scan inside a batch. So every sample of a batch has a positive to mine
  (PointNetVLAD / MinkLoc3D batches); negatives are whatever else is in the batch. Scans
  with fewer than ``K − 1`` positives are never anchors (they still join as positives).

>>> import numpy as np
>>> xy = np.array([[0, 0], [3, 0], [100, 0], [104, 0], [200, 0], [202, 0]], dtype=float)
>>> batches = PlaceBatches(xy, np.zeros(6, dtype=int), batch_size=4, per_place=2, radius=10, seed=0)
>>> batches.set_epoch(0)
>>> [len(b) for b in batches], len(batches)
([4], 1)
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import torch
from scipy.spatial import cKDTree
from torch.utils.data import DistributedSampler


class EpochBatches(torch.utils.data.Sampler):
    """Base: this rank's batches (lists of dataset indices) of epoch ``epoch``,
    after ``skip`` done ones."""

    def __init__(self, seed: int) -> None:
        self.seed, self.epoch, self.skip = seed, 0, 0

    @property
    def steps(self) -> int:
        """Batches per epoch on this rank (before any skip)."""
        raise NotImplementedError

    def batches(self, epoch: int) -> list[list[int]]:
        raise NotImplementedError

    def set_epoch(self, epoch: int, skip: int = 0) -> None:
        self.epoch, self.skip = epoch, skip

    def __iter__(self) -> Iterator[list[int]]:
        return iter(self.batches(self.epoch)[self.skip :])

    def __len__(self) -> int:
        return self.steps - self.skip


class ShuffledBatches(EpochBatches):
    """Full batches of this rank's share of the ``(seed, epoch)`` permutation of ``n`` samples."""

    def __init__(
        self, n: int, batch_size: int, world_size: int = 1, rank: int = 0, seed: int = 0
    ) -> None:
        super().__init__(seed)
        self.batch_size = batch_size
        self.order = DistributedSampler(
            range(n), num_replicas=world_size, rank=rank, shuffle=True, seed=seed, drop_last=True
        )

    @property
    def steps(self) -> int:
        return self.order.num_samples // self.batch_size

    def batches(self, epoch: int) -> list[list[int]]:
        self.order.set_epoch(epoch)
        idx = list(self.order)
        return [idx[i * self.batch_size : (i + 1) * self.batch_size] for i in range(self.steps)]


class PlaceBatches(EpochBatches):
    """Batches of ``batch_size / per_place`` anchors,
    each with ``per_place − 1`` positives within ``radius``.

    ``xy`` (N, 2) are the scans' positions in their map's frame and ``maps`` (N,) their map ids;
    scans of different maps are never positives. An epoch holds about one batch per
    ``batch_size`` anchor scans (at least one per rank while any batch can be formed).
    """

    def __init__(
        self,
        xy: np.ndarray,
        maps: np.ndarray,
        batch_size: int,
        per_place: int,
        radius: float,
        world_size: int = 1,
        rank: int = 0,
        seed: int = 0,
    ) -> None:
        super().__init__(seed)
        if per_place < 2 or batch_size % per_place:
            raise ValueError(
                f"batch_size ({batch_size}) must be a multiple of scans "
                f"per place ({per_place} >= 2)"
            )
        xy, maps = np.asarray(xy, dtype=np.float64), np.asarray(maps)
        self.batch_size, self.per_place, self.world_size, self.rank = (
            batch_size,
            per_place,
            world_size,
            rank,
        )
        self.positives = _neighbours(xy, maps, radius)
        self.anchors = np.flatnonzero([len(p) >= per_place - 1 for p in self.positives])
        self._steps = len(self.anchors) // (batch_size * world_size)
        if len(self.anchors) >= batch_size // per_place and self._steps == 0:
            self._steps = 1  # few anchors: still one batch per rank and epoch
        if self._steps:
            self.batches(0)  # raises now, not mid-training, when the places cannot fill a batch

    @property
    def steps(self) -> int:
        return self._steps

    def batches(self, epoch: int) -> list[list[int]]:
        rng = np.random.default_rng([self.seed, epoch])
        order: list[int] = []
        out: list[list[int]] = []
        for _ in range(self._steps * self.world_size):
            batch: list[int] = []
            members: set[int] = set()
            tried = 0  # anchors looked at since the last one that fitted
            while len(batch) < self.batch_size:
                if not order:
                    order = rng.permutation(self.anchors).tolist()[
                        ::-1
                    ]  # pop() from the end = permutation order
                if tried > len(self.anchors):
                    raise ValueError(
                        f"cannot fill a batch with {self.batch_size // self.per_place} disjoint "
                        f"groups of {self.per_place} scans within the positive radius"
                    )
                a = order.pop()
                tried += 1
                free = (
                    [j for j in self.positives[a] if j not in members] if a not in members else []
                )
                if len(free) < self.per_place - 1:
                    continue
                group = [a, *rng.choice(free, self.per_place - 1, replace=False).tolist()]
                batch += group
                members.update(group)
                tried = 0
            out.append(batch)
        return out[self.rank :: self.world_size]


def _neighbours(xy: np.ndarray, maps: np.ndarray, radius: float) -> list[np.ndarray]:
    """For every scan, the other scans of its map within ``radius`` (sorted indices)."""
    out: list[np.ndarray] = [np.zeros(0, dtype=np.int64)] * len(xy)
    for m in np.unique(maps):
        rows = np.flatnonzero(maps == m)
        near = cKDTree(xy[rows]).query_ball_point(xy[rows], r=radius)
        for i, hits in zip(rows, near):
            js = rows[np.asarray(hits, dtype=np.int64)]
            out[i] = np.sort(js[js != i])
    return out
