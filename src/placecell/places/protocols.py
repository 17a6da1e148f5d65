"""Protocols: which scans train, which form the database, which are queries.

* ``paper`` — per map, trainval keyframes in time order: the first ⌊0.9·N⌋ train (the paper's
  Table 1 counts); ``split_unit="scene"`` keeps whole scenes (the leakage-free variant). Test
  keyframes are extra queries. Database = training scans. A query is *matched* when its cell has
  a training scan on its own map (N′ in Table 1).
* ``lcpr`` — LCPR / AutoPlace: per map, a greedy database of frames more than 1 m apart, all other
  frames are queries, matched when a database frame lies within 9 m.
* ``autoplace`` — AutoPlace's time split (``preprocess/split.py``): per map, the scans of the
  earlier ⌊0.7·D⌋ of its D dates train, and a greedy 1 m subset of them is the database; the
  keyframes of the later dates are the queries (trainval as val, v1.0-test as test), matched when
  a database frame lies within 9 m. Score it by exact pose (``eval.distance=pose``) at 9 m.
* ``holdout`` — train on the other maps; the held-out map's trainval keyframes, split by time with
  the same 90/10 rule, give its database (earlier) and queries (later): out-of-domain retrieval.

A query of map m searches only map m's database. Unmatched queries are kept (precision, F1).

Example::

    >>> from pathlib import Path
    >>> from placecell.data.base import ScanRecord
    >>> recs = [ScanRecord(f"t{i}", "town", "s0", i, float(i % 5), 0.0, 0.0, Path(f"{i}.bin"))
    ...         for i in range(20)]
    >>> split = make_split(recs)
    >>> len(split.train_records()), len(split.queries("town")), split.classes.num_classes
    (18, 2, 5)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from placecell.data.base import ScanRecord
from placecell.errors import DataError
from placecell.places.labels import ClassSpace

PROTOCOLS = ("paper", "lcpr", "autoplace", "holdout")
SPLIT_UNITS = ("keyframe", "scene")
TRAIN_FRACTION_NUM, TRAIN_FRACTION_DEN = 9, 10  # 90 %, in integers so that ⌊0.9·N⌋ is exact
LCPR_DB_SPACING = 1.0  # metres: a frame joins the database if no database frame is within this
LCPR_QUERY_RADIUS = 9.0  # metres: a query is kept if a database frame is closer than this
AUTOPLACE_DATES_NUM, AUTOPLACE_DATES_DEN = 7, 10  # the earlier ⌊0.7·D⌋ dates form the database
DAY_US = 86_400 * 1_000_000  # a date is a UTC calendar day of the microsecond timestamps


@dataclass
class MapSplit:
    """One map's share of a split; every list is in time order."""

    map_name: str
    train: list[ScanRecord] = field(default_factory=list)
    val: list[ScanRecord] = field(default_factory=list)
    test: list[ScanRecord] = field(default_factory=list)
    val_matched: list[ScanRecord] = field(default_factory=list)
    val_unmatched: list[ScanRecord] = field(default_factory=list)
    test_matched: list[ScanRecord] = field(default_factory=list)
    test_unmatched: list[ScanRecord] = field(default_factory=list)
    database: list[ScanRecord] = field(default_factory=list)


@dataclass
class Split:
    """The result of a protocol: per-map database and queries plus the class space of training."""

    protocol: str
    cell_size: float
    split_unit: str
    description: str
    maps: dict[str, MapSplit]
    classes: ClassSpace
    holdout_map: str | None = None

    def train_records(self) -> list[ScanRecord]:
        """All training scans, map by map (sorted names), each map in time order."""
        return [r for name in sorted(self.maps) for r in self.maps[name].train]

    def database(self, map_name: str) -> list[ScanRecord]:
        """The scans map ``map_name``'s queries are searched against."""
        return self._map(map_name).database

    def queries(
        self, map_name: str, which: str = "val", matched: bool | None = True
    ) -> list[ScanRecord]:
        """Queries of one map: ``which`` is "val" or "test"; ``matched`` True (kept, N′),
        False (no database scan in reach) or None (all, N)."""
        if which not in ("val", "test"):
            raise ValueError(f"which must be 'val' or 'test', got {which!r}")
        ms = self._map(map_name)
        if matched is None:
            return getattr(ms, which)
        return getattr(ms, f"{which}_matched" if matched else f"{which}_unmatched")

    def eval_maps(self) -> list[str]:
        """Maps whose queries the protocol evaluates: the held-out map alone for ``holdout``."""
        return [self.holdout_map] if self.holdout_map is not None else sorted(self.maps)

    def _map(self, map_name: str) -> MapSplit:
        if map_name not in self.maps:
            raise KeyError(f"no map {map_name!r} in this split; maps are {sorted(self.maps)}")
        return self.maps[map_name]


def make_split(
    records: Sequence[ScanRecord],
    protocol: str = "paper",
    cell_size: float = 1.0,
    split_unit: str = "keyframe",
    holdout_map: str | None = None,
) -> Split:
    """Split scan records by ``protocol`` (see the module docstring). Deterministic.

    Records whose ``split`` is "test" are test queries; any other split ("trainval", or "all" for
    sources without splits) counts as trainval. Ties in time are broken by token.
    """
    if protocol not in PROTOCOLS:
        raise ValueError(f"unknown protocol {protocol!r}; choose one of {', '.join(PROTOCOLS)}")
    if split_unit not in SPLIT_UNITS:
        raise ValueError(
            f"unknown split unit {split_unit!r}; choose one of {', '.join(SPLIT_UNITS)}"
        )
    if holdout_map is not None and protocol != "holdout":
        raise ValueError(
            f"holdout_map={holdout_map!r} only applies to protocol 'holdout', not {protocol!r}"
        )
    if not records:
        raise ValueError("no scan records to split: the dataset is empty")
    _check_unique(records)
    by_map = _group_by_map(_time_order(records))
    map_names = sorted(by_map)
    if protocol == "lcpr":
        maps = {name: lcpr_map_split(name, recs) for name, recs in by_map.items()}
        classes = ClassSpace.from_records(
            [r for m in maps.values() for r in m.train], cell_size, map_names
        )
        return Split(protocol, cell_size, split_unit, _LCPR_TEXT, maps, classes)
    if protocol == "autoplace":
        maps = {name: autoplace_map_split(name, recs) for name, recs in by_map.items()}
        classes = ClassSpace.from_records(
            [r for m in maps.values() for r in m.train], cell_size, map_names
        )
        return Split(protocol, cell_size, split_unit, _AUTOPLACE_TEXT, maps, classes)
    if protocol == "holdout":
        if holdout_map not in by_map:
            raise ValueError(f"holdout needs holdout_map, one of {map_names}; got {holdout_map!r}")
        if len(map_names) < 2:
            raise ValueError("holdout needs at least two maps: one to hold out, one to train on")
    maps = {}
    for name, recs in by_map.items():
        trainval = [r for r in recs if r.split != "test"]
        test = [r for r in recs if r.split == "test"]
        early, late = time_split(trainval, split_unit)
        if name == holdout_map:
            maps[name] = MapSplit(name, train=[], val=late, test=test, database=early)
        else:
            maps[name] = MapSplit(name, train=early, val=late, test=test, database=early)
    classes = ClassSpace.from_records(
        [r for m in maps.values() for r in m.train], cell_size, map_names
    )
    for ms in maps.values():
        _match_by_cell(ms, cell_size)
    text = _PAPER_TEXT[split_unit]
    if protocol == "holdout":
        text = _HOLDOUT_TEXT.format(map=holdout_map) + " " + text
    return Split(protocol, cell_size, split_unit, text, maps, classes, holdout_map)


def time_split(records: Sequence[ScanRecord], split_unit: str = "keyframe") -> tuple[list, list]:
    """Split time-ordered records 90/10: the first ⌊0.9·N⌋ keyframes, or whole scenes.

    With ``"scene"`` the scenes are ordered by start time and the cut is the scene boundary
    nearest to ⌊0.9·N⌋ keyframes (ties: the earlier), keeping at least one scene on each side
    when there are two or more.
    """
    n = len(records)
    target = n * TRAIN_FRACTION_NUM // TRAIN_FRACTION_DEN
    if split_unit == "keyframe" or n == 0:
        return list(records[:target]), list(records[target:])
    names, inverse = np.unique(np.array([r.scene for r in records], dtype=str), return_inverse=True)
    starts = np.full(len(names), np.iinfo(np.int64).max, dtype=np.int64)
    np.minimum.at(starts, inverse, np.fromiter((r.timestamp for r in records), np.int64, count=n))
    scene_order = np.lexsort((names, starts))  # by start time, then name
    rank = np.empty_like(scene_order)
    rank[scene_order] = np.arange(len(scene_order))
    bounds = np.concatenate(
        [[0], np.cumsum(np.bincount(inverse, minlength=len(names))[scene_order])]
    )
    k = int(np.argmin(np.abs(bounds - target)))  # number of training scenes
    if len(names) >= 2:
        k = min(max(k, 1), len(names) - 1)
    is_train = rank[inverse] < k
    return [r for r, t in zip(records, is_train) if t], [
        r for r, t in zip(records, is_train) if not t
    ]


def greedy_database(xy: np.ndarray, spacing: float = LCPR_DB_SPACING) -> np.ndarray:
    """LCPR's database rule: in order, a frame joins unless a database frame is within ``spacing``.

    Returns a bool mask. A hash grid of ``spacing``-sized buckets makes each test look at 3×3
    buckets, so the pass is O(N) (LCPR refits a KNN per frame: O(N²)).
    """
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    keep = np.zeros(len(xy), dtype=bool)
    buckets: dict[tuple[int, int], list[tuple[float, float]]] = {}
    keys = np.floor(xy / spacing).astype(np.int64).tolist()
    s2 = spacing * spacing
    for i, ((x, y), (kx, ky)) in enumerate(zip(xy.tolist(), keys)):
        near = False
        for bx in (kx - 1, kx, kx + 1):
            for by in (ky - 1, ky, ky + 1):
                for px, py in buckets.get((bx, by), ()):
                    if (px - x) ** 2 + (py - y) ** 2 <= s2:
                        near = True
                        break
                if near:
                    break
            if near:
                break
        if not near:
            keep[i] = True
            buckets.setdefault((kx, ky), []).append((x, y))
    return keep


def lcpr_map_split(
    name: str,
    recs: Sequence[ScanRecord],
    spacing: float = LCPR_DB_SPACING,
    radius: float = LCPR_QUERY_RADIUS,
) -> MapSplit:
    """One map under LCPR's rule; ``recs`` in time order.

    With the database drawn from all frames every query lies within ``spacing`` of a database
    frame, so at LCPR's 1 m / 9 m the radius filter never drops one; it matters for
    ``spacing > radius``.
    """
    xy = _xy(recs)
    in_db = greedy_database(xy, spacing)
    db = [r for r, k in zip(recs, in_db) if k]
    queries = [r for r, k in zip(recs, in_db) if not k]
    matched = np.zeros(len(queries), dtype=bool)
    if db and queries:
        dist, _ = cKDTree(xy[in_db]).query(xy[~in_db], k=1)
        matched = dist < radius
    return MapSplit(
        name,
        train=db,
        val=queries,
        val_matched=[q for q, m in zip(queries, matched) if m],
        val_unmatched=[q for q, m in zip(queries, matched) if not m],
        database=db,
    )


def date_cut(records: Sequence[ScanRecord]) -> int:
    """The first query date (a day number) of AutoPlace's split: the earlier ⌊0.7·D⌋ of the D
    dates (at least one, and at least one left for the queries) form the database."""
    days = np.unique(np.fromiter((r.timestamp // DAY_US for r in records), np.int64, len(records)))
    if len(days) < 2:
        where = records[0].map_name if records else "the dataset"
        raise ValueError(
            f"autoplace splits by date, but map {where!r} has scans on {len(days)} date(s); "
            "use protocol lcpr (a spatial split) or paper (a 90/10 time split)"
        )
    n_db = min(max(len(days) * AUTOPLACE_DATES_NUM // AUTOPLACE_DATES_DEN, 1), len(days) - 1)
    return int(days[n_db])


def autoplace_map_split(
    name: str,
    recs: Sequence[ScanRecord],
    spacing: float = LCPR_DB_SPACING,
    radius: float = LCPR_QUERY_RADIUS,
) -> MapSplit:
    """One map under AutoPlace's time split; ``recs`` in time order, every version.

    The earlier dates' scans train (AutoPlace's database + training queries); the database is
    their greedy ``spacing`` subset (:func:`greedy_database`). The later dates' keyframes are the
    queries, kept when a database frame is closer than ``radius``. AutoPlace also drops the
    frames at scene edges, which its sequence models need; single scans do not.
    """
    cut = date_cut(recs)
    early = [r for r in recs if r.timestamp // DAY_US < cut]
    late = [r for r in recs if r.timestamp // DAY_US >= cut]
    in_db = greedy_database(_xy(early), spacing)
    ms = MapSplit(
        name,
        train=early,
        val=[r for r in late if r.split != "test"],
        test=[r for r in late if r.split == "test"],
        database=[r for r, k in zip(early, in_db) if k],
    )
    tree = cKDTree(_xy(ms.database))
    for which in ("val", "test"):
        queries = getattr(ms, which)
        dist = tree.query(_xy(queries), k=1)[0] if queries else np.zeros(0)
        setattr(ms, f"{which}_matched", [q for q, d in zip(queries, dist) if d < radius])
        setattr(ms, f"{which}_unmatched", [q for q, d in zip(queries, dist) if not d < radius])
    return ms


def _match_by_cell(ms: MapSplit, cell_size: float) -> None:
    """Fill the matched/unmatched lists: a query is matched if its cell holds a database scan."""
    db_cells = ClassSpace.from_records(ms.database, cell_size, [ms.map_name])
    for which in ("val", "test"):
        queries = getattr(ms, which)
        hit = db_cells.class_ids(queries) >= 0
        setattr(ms, f"{which}_matched", [q for q, h in zip(queries, hit) if h])
        setattr(ms, f"{which}_unmatched", [q for q, h in zip(queries, hit) if not h])


def _time_order(records: Sequence[ScanRecord]) -> list[ScanRecord]:
    ts = np.fromiter((r.timestamp for r in records), dtype=np.int64, count=len(records))
    tokens = np.array([r.token for r in records], dtype=str)
    return [records[i] for i in np.lexsort((tokens, ts))]


def _group_by_map(records: list[ScanRecord]) -> dict[str, list[ScanRecord]]:
    out: dict[str, list[ScanRecord]] = {}
    for r in records:
        out.setdefault(r.map_name, []).append(r)
    return {name: out[name] for name in sorted(out)}


def _check_unique(records: Sequence[ScanRecord]) -> None:
    tokens = np.array([r.token for r in records], dtype=str)
    tokens, first, counts = np.unique(tokens, return_index=True, return_counts=True)
    if np.any(counts > 1):
        i = int(np.flatnonzero(counts > 1)[0])
        raise DataError(
            records[int(first[i])].path,
            f"scan token {tokens[i]!r} appears {counts[i]} times",
            "Each scan must be listed once; check the dataset tables for "
            "duplicated sample_data rows",
        )


def _xy(records: Sequence[ScanRecord]) -> np.ndarray:
    return np.array([(r.x, r.y) for r in records], dtype=np.float64).reshape(-1, 2)


_PAPER_TEXT = {
    "keyframe": (
        "paper protocol: per map, trainval keyframes in time order; the first ⌊0.9·N⌋ train and "
        "form the database, the rest are validation queries (per keyframe, as the paper's Table 1 "
        "counts: at most one scene per map straddles the cut). Test keyframes are extra queries. A "
        "query is kept if its cell has a training scan on its own map."
    ),
    "scene": (
        "paper protocol, scene split (leakage-free variant, not the paper's Table 1 counts): per "
        "map, whole scenes in order of start time train until about 90 % of the trainval "
        "keyframes; the later scenes are validation queries. Test keyframes are extra queries. A "
        "query is kept if its cell has a training scan on its own map."
    ),
}
_LCPR_TEXT = (
    "lcpr protocol (LCPR / AutoPlace): per map, all frames of every version in time order; a frame "
    "joins the database unless a database frame is within 1 m; the other frames are queries, kept "
    "if a database frame is closer than 9 m (with a database drawn from every frame, each query is "
    "within 1 m of one, so the filter keeps all). Training scans = database. "
    "The split unit is not used."
)
_AUTOPLACE_TEXT = (
    "autoplace protocol (AutoPlace's time split): per map, the scans of the earlier 70 % of its "
    "dates train, and a frame of theirs joins the database unless a database frame is within "
    "1 m; the keyframes of the later dates are the queries (trainval: val, v1.0-test: test), kept "
    "if a database frame is closer than 9 m. The split unit is not used."
)
_HOLDOUT_TEXT = (
    "holdout protocol: map {map} is held out (out-of-domain, no training scans); its trainval "
    "keyframes, split by time with the 90/10 rule below, give its database (earlier) and queries "
    "(later), matched if a database scan shares the cell. The other maps train as in the"
)
