"""PointNet++ sampling and grouping in plain PyTorch: farthest points, ball query, gathers.

All three work on a batch at once, on whatever device the points live on; none loops over
points. Index computations run without autograd and in float32 even under autocast (squared
distances of 70 m coordinates need the mantissa).

Example::

    >>> import torch
    >>> xyz = torch.rand(2, 100, 3) * 10
    >>> centres = index_points(xyz, farthest_point_sample(xyz, 16))   # (2, 16, 3)
    >>> ball_query(xyz, centres, radius=3.0, k=8).shape
    torch.Size([2, 16, 8])
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import torch
from torch import Tensor

#: Largest (batch × centroids × points) distance block ball query materialises at once.
MAX_BLOCK = 1 << 24


@contextmanager
def _serial_on_cpu(device: torch.device) -> Iterator[None]:
    """One CPU thread for a loop of small ops: on a busy machine each parallel op otherwise waits
    for its slowest thread, which made FPS 5-15x slower in measurements with 2 threads."""
    threads = torch.get_num_threads()
    if device.type != "cpu" or threads == 1:
        yield
        return
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def index_points(points: Tensor, idx: Tensor) -> Tensor:
    """Rows of ``points`` (B, N, C) picked by ``idx`` (B, ...) → (B, ..., C)."""
    b, n, c = points.shape
    flat = idx.reshape(b, -1) + torch.arange(b, device=idx.device).view(b, 1) * n
    return points.reshape(b * n, c).index_select(0, flat.reshape(-1)).view(*idx.shape, c)


@torch.no_grad()
def farthest_point_sample(xyz: Tensor, count: int) -> Tensor:
    """Indices (B, count) of iterative farthest points, starting from point 0.

    Steps, for every batch element at once (one iteration per centroid, never per point):

    1. ``d_j = min(d_j, |x_j - c|²)`` — distance of each point to the chosen set, where
       ``|x_j - c|² = [x_j, |x_j|², 1] · [-2c, 1, |c|²]`` is one batched matmul with the row of
       the last chosen point from a table built once;
    2. ``c = x_argmax d`` — the point farthest from the set joins it.

    Four small ops per centroid, run on one CPU thread. Points arrive in random order
    (decimation shuffles them), so starting at 0 is a random but deterministic start. With
    ``count > N`` the extra indices repeat chosen points.
    """
    b, n, _ = xyz.shape
    with torch.autocast(xyz.device.type, enabled=False), _serial_on_cpu(xyz.device):
        x = xyz if xyz.dtype == torch.float64 else xyz.float()
        sq = x.square().sum(-1, keepdim=True)
        one = torch.ones_like(sq)
        points = torch.cat([x, sq, one], -1).transpose(1, 2).contiguous()  # (B, 5, N)
        probes = torch.cat([-2 * x, one, sq], -1).transpose(1, 2).contiguous()  # (B, 5, N)
        dist = torch.full((b, 1, n), float("inf"), dtype=x.dtype, device=x.device)
        far = torch.zeros(b, 1, 1, dtype=torch.long, device=x.device)
        chosen = [far]
        for _ in range(1, count):
            probe = torch.gather(probes, 2, far.expand(b, 5, 1)).transpose(1, 2)  # (B, 1, 5)
            if torch.jit.is_tracing():  # exporters take no out= arguments
                dist = torch.minimum(dist, torch.bmm(probe, points))
            else:
                torch.minimum(dist, torch.bmm(probe, points), out=dist)
            far = dist.argmax(dim=2, keepdim=True)
            chosen.append(far)
    return torch.cat(chosen, dim=1).view(b, count)


def farthest_point_chain(xyz: np.ndarray, counts: list[int]) -> list[np.ndarray]:
    """FPS indices (B, S_l) of every sampling level of a PointNet++ encoder, in numpy.

    Level ``l`` samples the centres of level ``l - 1`` (the first samples the points), so the
    whole chain depends on ``xyz`` (B, N, 3) alone. The steps and the float32 arithmetic are
    :func:`farthest_point_sample`'s (the same 5-term products, minimum and first argmax), for
    one scan at a time: on a single scan the tensor version spends its time dispatching four
    small ops per centroid, which numpy does several times faster. This is the pre-step of an
    exported graph, whose FPS would otherwise be unrolled into thousands of nodes.

    The two BLAS libraries may round a product differently, so a near-tie could in principle
    pick another point; on 600 decimated small-world scans both picked the same indices at
    every level.
    """
    out: list[list[np.ndarray]] = [[] for _ in counts]
    for scan in np.asarray(xyz):
        x = scan if scan.dtype == np.float64 else scan.astype(np.float32)
        for level, count in enumerate(counts):
            idx = _farthest_points(x, count)
            out[level].append(idx)
            x = x[idx]
    return [np.stack(rows) for rows in out]


def _farthest_points(x: np.ndarray, count: int) -> np.ndarray:
    sq = np.square(x).sum(-1, keepdims=True)
    one = np.ones_like(sq)
    points = np.concatenate([x, sq, one], -1).T.copy()  # (5, N)
    probes = np.concatenate([-2 * x, one, sq], -1)  # (N, 5)
    dist = np.full(len(x), np.inf, dtype=x.dtype)
    step = np.empty_like(dist)
    chosen = np.zeros(count, dtype=np.int64)
    far = 0
    for i in range(1, count):  # no allocation in the loop: a third of its time was allocation
        np.dot(probes[far], points, out=step)
        np.minimum(dist, step, out=dist)
        far = dist.argmax()
        chosen[i] = far
    return chosen


@torch.no_grad()
def ball_query(xyz: Tensor, centres: Tensor, radius: float, k: int) -> Tensor:
    """Indices (B, S, k) of the first ``k`` points (in index order) within ``radius`` of each
    centre.

    Steps, in blocks of centres so memory stays under :data:`MAX_BLOCK` distances:

    1. ``D_sj = |c_s|² + |x_j|² - 2 c_s·x_j``  (one batched matmul);
    2. key ``j`` where ``D_sj <= r²``, else ``N + j`` (arithmetic, not a select: exported
       graphs run it several times faster);
    3. the ``k`` smallest keys are the first ``k`` points inside the ball; slots left at
       ``N`` or more (fewer than ``k`` inside) repeat the first one, as in the original CUDA
       kernel.

    Every centre must be one of the points (FPS centres are), so each ball holds at least itself;
    only radii below float32 resolution (about 1 mm at 70 m) could miss it, and then the last
    point stands in rather than an index out of range.
    """
    b, n, _ = xyz.shape
    s = centres.shape[1]
    with torch.autocast(xyz.device.type, enabled=False):
        x = xyz.float()
        c = centres.float()
        xt = x.transpose(1, 2)
        x2 = x.square().sum(-1).unsqueeze(1)  # (B, 1, N)
        order = torch.arange(n, device=x.device, dtype=torch.int32)
        out = torch.empty(b, s, k, dtype=torch.long, device=x.device)
        step = max(1, MAX_BLOCK // max(1, b * n))
        kk = min(k, n)
        for s0 in range(0, s, step):
            cb = c[:, s0 : s0 + step]
            d2 = torch.baddbmm(x2, cb, xt, alpha=-2.0).add_(cb.square().sum(-1, keepdim=True))
            key = order + (d2 > radius * radius).to(torch.int32) * n  # outside: N or more
            first = key.topk(kk, dim=-1, largest=False, sorted=True).values
            first = torch.where(first >= n, first[..., :1], first).clamp_(max=n - 1)
            if kk < k:  # fewer points than neighbours asked for: repeat the first
                first = torch.cat([first, first[..., :1].expand(-1, -1, k - kk)], dim=-1)
            out[:, s0 : s0 + step] = first
    return out
