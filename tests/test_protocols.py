"""Protocols paper / lcpr / holdout (placecell.places.protocols), on small synthetic record sets."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from placecell.data.base import ScanRecord
from placecell.errors import DataError
from placecell.places.protocols import greedy_database, lcpr_map_split, make_split, time_split

MAPS = {"boston": 4, "queens": 3, "village": 2}  # map -> number of scenes


def rec(token, map_name, x, y, t, scene="s", split="trainval") -> ScanRecord:
    return ScanRecord(token, map_name, scene, t, x, y, 0.0, Path(f"/data/{token}.bin"), split=split)


def world(seed: int = 0, keyframes: int = 17, test_scenes: int = 1) -> list[ScanRecord]:
    """Scenes of ``keyframes`` scans driving along a street (2 Hz, ~1.3 m apart), revisiting it."""
    rng = np.random.default_rng(seed)
    out = []
    for m, (name, n_scenes) in enumerate(MAPS.items()):
        for s in range(n_scenes + test_scenes):
            split = "test" if s >= n_scenes else "trainval"
            t0 = 10**9 * (m + 1) + s * 10**8 + int(rng.integers(0, 10**6))
            x0 = rng.uniform(-5, 5)
            for k in range(keyframes):
                out.append(
                    rec(
                        f"{name}-{s}-{k}",
                        name,
                        x0 + 1.3 * k + rng.normal(0, 0.3),
                        rng.normal(0, 1.0),
                        t0 + 500_000 * k,
                        scene=f"{name}-scene-{s}",
                        split=split,
                    )
                )
    return out


def test_paper_split_is_floor_90_percent_per_map_in_time_order():
    recs = world()
    shuffled = [recs[i] for i in np.random.default_rng(5).permutation(len(recs))]
    split = make_split(shuffled)
    assert split.protocol == "paper" and sorted(split.maps) == sorted(MAPS)
    for name, ms in split.maps.items():
        trainval = sorted(
            (r for r in recs if r.map_name == name and r.split == "trainval"),
            key=lambda r: r.timestamp,
        )
        n = len(trainval)
        assert len(ms.train) == n * 9 // 10 == int(np.floor(0.9 * n))
        assert [r.token for r in ms.train + ms.val] == [r.token for r in trainval]
        assert ms.database == ms.train
        assert split.database(name) == ms.train
    assert make_split(recs).train_records() == split.train_records()  # input order does not matter
    assert split.classes.num_classes == len(
        {tuple(c) for c in split.classes.cells_of(split.train_records()).tolist()}
    )


def test_table1_counts_floor_rule():
    for n, expected in [
        (18785, 16906),
        (7308, 6577),
        (3427, 3084),
        (4629, 4166),
    ]:  # paper's Table 1
        early, late = time_split(list(range(n)))
        assert len(early) == expected and len(late) == n - expected


def test_test_scans_are_extra_queries_only():
    recs = world()
    split = make_split(recs)
    for name, ms in split.maps.items():
        test_tokens = {r.token for r in recs if r.map_name == name and r.split == "test"}
        assert {r.token for r in ms.test} == test_tokens
        assert not test_tokens & {r.token for r in ms.train + ms.val + ms.database}
        assert set(ms.test_matched) | set(ms.test_unmatched) == set(ms.test)
        assert split.queries(name, "test", matched=None) == ms.test
        assert split.queries(name, "test") == ms.test_matched


def test_matched_means_cell_has_training_scan_on_the_same_map():
    recs = [rec(f"a{i}", "a", 0.5 + i, 0.5, i) for i in range(9)]  # train cells (0..8, 0) on map a
    recs.append(rec("b-only", "b", 20.5, 0.5, 0))  # map b: one training scan in cell (20, 0)
    recs += [rec(f"b{i}", "b", 50.0 + i, 0.5, i + 1) for i in range(8)]
    recs.append(rec("qa-hit", "a", 3.2, 0.9, 100))  # cell (3, 0) trained on map a
    recs.append(rec("qa-other", "a", 20.2, 0.1, 101))  # cell (20, 0) trained only on map b
    recs.append(rec("qb-other", "b", 0.7, 0.7, 100))  # cell (0, 0) trained only on map a
    recs.append(rec("ta-hit", "a", 7.5, 0.5, 200, split="test"))
    split = make_split(recs)
    a, b = split.maps["a"], split.maps["b"]
    assert [r.token for r in a.val] == ["qa-hit", "qa-other"]
    assert [r.token for r in a.val_matched] == ["qa-hit"]
    assert [r.token for r in a.val_unmatched] == ["qa-other"]
    assert [r.token for r in b.val_unmatched] == ["qb-other"] and b.val_matched == []
    assert [r.token for r in a.test_matched] == ["ta-hit"]
    assert split.queries("a", matched=False) == a.val_unmatched
    hit = split.classes.class_ids(a.val_matched)
    assert np.all(hit >= 0) and np.all(
        split.classes.class_ids(a.val_unmatched + b.val_unmatched) == -1
    )


def test_scene_split_keeps_scenes_whole_and_in_time_order():
    recs = world(keyframes=10)
    split = make_split(recs, split_unit="scene")
    assert "leakage-free" in split.description and split.split_unit == "scene"
    for name, ms in split.maps.items():
        train_scenes = {r.scene for r in ms.train}
        val_scenes = {r.scene for r in ms.val}
        assert train_scenes and val_scenes and not train_scenes & val_scenes
        assert max(r.timestamp for r in ms.train) < min(r.timestamp for r in ms.val)
        n = len(ms.train) + len(ms.val)
        assert len(ms.train) == {4: 30, 3: 20, 2: 10}[MAPS[name]] and n == 10 * MAPS[name]


def test_scene_split_cut_is_nearest_scene_boundary():
    sizes = [50, 30, 10, 10]  # N = 100, ⌊0.9N⌋ = 90: boundaries 0, 50, 80, 90, 100 -> 3 scenes
    recs, t = [], 0
    for s, n in enumerate(sizes):
        for k in range(n):
            recs.append(rec(f"{s}-{k}", "a", k, 0, t, scene=f"sc{s}"))
            t += 1
    early, late = time_split(recs, "scene")
    assert len(early) == 90 and {r.scene for r in late} == {"sc3"}
    early, late = time_split(
        recs[:80], "scene"
    )  # 50, 30: 80 is nearest to 72, but one scene stays in validation
    assert len(early) == 50


def brute_greedy(xy: np.ndarray, spacing: float) -> np.ndarray:
    keep = []
    for i in range(len(xy)):
        if all(np.hypot(*(xy[i] - xy[j])) > spacing for j in keep):
            keep.append(i)
    mask = np.zeros(len(xy), dtype=bool)
    mask[keep] = True
    return mask


def test_greedy_database_matches_brute_force():
    rng = np.random.default_rng(3)
    xy = np.concatenate(
        [rng.uniform(-6, 6, size=(300, 2)), np.repeat(rng.uniform(-3, 3, size=(20, 2)), 5, axis=0)]
    )
    xy = xy[rng.permutation(len(xy))]
    xy[7] = xy[3] + [1.0, 0.0]  # exactly 1 m: LCPR (dis > 1) does not add it
    mask = greedy_database(xy, 1.0)
    assert np.array_equal(mask, brute_greedy(xy, 1.0))
    db = xy[mask]
    d = np.hypot(*(db[:, None] - db[None]).transpose(2, 0, 1))
    assert np.all(d[~np.eye(len(db), dtype=bool)] > 1.0)


def test_lcpr_protocol_database_queries_and_9m_filter():
    recs = world(seed=1)
    recs.append(rec("far", "boston", 500.0, 500.0, 5 * 10**9))
    split = make_split(recs, protocol="lcpr")
    assert split.protocol == "lcpr"
    for name, ms in split.maps.items():
        ordered = sorted(
            (r for r in recs if r.map_name == name), key=lambda r: (r.timestamp, r.token)
        )
        xy = np.array([(r.x, r.y) for r in ordered])
        mask = brute_greedy(xy, 1.0)
        assert [r.token for r in ms.database] == [r.token for r, k in zip(ordered, mask) if k]
        assert ms.train == ms.database and ms.test == []
        assert [r.token for r in ms.val] == [r.token for r, k in zip(ordered, mask) if not k]
        db = xy[mask]
        for q in ms.val:
            near = np.hypot(db[:, 0] - q.x, db[:, 1] - q.y).min() < 9.0
            assert (q in ms.val_matched) == near and (q in ms.val_unmatched) != near
    far = next(
        r for r in split.maps["boston"].database if r.token == "far"
    )  # alone: joins the database
    assert far in split.train_records()


def test_lcpr_radius_filter_against_brute_force():
    # At LCPR's 1 m spacing every query is within 1 m of the database; a 12 m spacing lets the
    # 9 m filter bite, so its rule (strictly closer than 9 m, as LCPR's `dis < 9`) is checked.
    rng = np.random.default_rng(4)
    recs = [
        rec(f"r{i}", "a", float(x), float(y), i)
        for i, (x, y) in enumerate(rng.uniform(-40, 40, size=(200, 2)))
    ]
    recs.append(rec("edge-db", "a", 500.0, 0.0, 1000))
    recs.append(rec("edge-q", "a", 509.0, 0.0, 1001))  # exactly 9 m: dropped
    ms = lcpr_map_split("a", recs, spacing=12.0, radius=9.0)
    xy = np.array([(r.x, r.y) for r in recs])
    mask = brute_greedy(xy, 12.0)
    db = xy[mask]
    expect = [np.hypot(db[:, 0] - q.x, db[:, 1] - q.y).min() < 9.0 for q in ms.val]
    assert [r.token for r in ms.database] == [r.token for r, k in zip(recs, mask) if k]
    assert ms.val_matched == [q for q, e in zip(ms.val, expect) if e]
    assert ms.val_unmatched == [q for q, e in zip(ms.val, expect) if not e]
    assert ms.val_unmatched and ms.val_matched
    assert recs[-1] in ms.val_unmatched


def test_holdout_trains_on_other_maps_only():
    recs = world()
    split = make_split(recs, protocol="holdout", holdout_map="queens")
    assert split.holdout_map == "queens" and split.eval_maps() == ["queens"]
    held = split.maps["queens"]
    assert held.train == [] and all(r.map_name != "queens" for r in split.train_records())
    assert split.classes.map_names == sorted(MAPS)  # map ids unchanged by holding one out
    queens_id = split.classes.map_names.index("queens")
    assert not np.any(split.classes.cells[:, 2] == queens_id)
    trainval = sorted(
        (r for r in recs if r.map_name == "queens" and r.split == "trainval"),
        key=lambda r: r.timestamp,
    )
    n = len(trainval)
    assert held.database == trainval[: n * 9 // 10] and held.val == trainval[n * 9 // 10 :]
    db_cells = {(int(np.floor(r.x)), int(np.floor(r.y))) for r in held.database}
    for q in held.val + held.test:
        assert (q in held.val_matched + held.test_matched) == (
            (int(np.floor(q.x)), int(np.floor(q.y))) in db_cells
        )
    paper = make_split(recs)
    for other in ("boston", "village"):
        assert split.maps[other].train == paper.maps[other].train
    assert "queens" in split.description


def test_errors_are_clear():
    recs = world()
    with pytest.raises(ValueError, match="unknown protocol"):
        make_split(recs, protocol="nope")
    with pytest.raises(ValueError, match="split unit"):
        make_split(recs, split_unit="day")
    with pytest.raises(ValueError, match="holdout_map"):
        make_split(recs, protocol="holdout")
    with pytest.raises(ValueError, match="only applies"):
        make_split(recs, holdout_map="queens")
    with pytest.raises(ValueError, match="empty"):
        make_split([])
    with pytest.raises(DataError, match="appears 2 times") as exc:
        make_split(recs + [recs[4]])
    assert str(recs[4].path) in str(exc.value)
    with pytest.raises(KeyError, match="no map"):
        make_split(recs).database("mars")
