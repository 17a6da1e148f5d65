"""Training on the 20 Hz sweeps between keyframes (``data.train_sweeps``), without leakage.

nuScenes links a sweep to the sample of the keyframe that follows it, so the sweeps of a
keyframe lie between it and the scene's keyframe before it. Drawing sweeps only from *training*
keyframes therefore keeps every protocol's rule: a training keyframe lies before its map's time
cut (paper, holdout) or on a database date (autoplace), and so do the sweeps recorded on the way
to it; a query keyframe's sweeps are never drawn. Databases and queries stay keyframes.

Each sweep is labelled by its own pose through the keyframes' class space φ. A sweep whose cell
holds no training keyframe has no class; it is counted and left out, never silently.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from placecell.data.base import ScanRecord


def spread(items: Sequence[ScanRecord], n: int) -> list[ScanRecord]:
    """``n`` of ``items`` evenly spread over them (all of them when there are no more than n)."""
    if n >= len(items):
        return list(items)
    return [items[int((i + 0.5) * len(items) / n)] for i in range(n)]


def training_sweeps(
    sweeps: Mapping[str, Sequence[ScanRecord]],
    train: Sequence[ScanRecord],
    per_keyframe: int,
) -> list[ScanRecord]:
    """Up to ``per_keyframe`` sweeps of each training keyframe, in the keyframes' order."""
    if per_keyframe <= 0:
        return []
    return [s for key in train for s in spread(sweeps.get(key.token, ()), per_keyframe)]
