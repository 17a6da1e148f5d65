"""Scan Context: descriptor bins, yaw invariance, the vectorised shift distance, database search."""

from __future__ import annotations

import numpy as np
import pytest

from placecell.baselines import ScanContext, ScanContextDatabase, shift_distances

SENSOR_Z = 1.8  # ground lies 1.8 m below the sensor


def synthetic_place(seed: int, n_boxes: int = 14, n: int = 20000) -> np.ndarray:
    """Points of a made-up street: a ground disc plus the walls of random box buildings."""
    rng = np.random.default_rng(seed)
    n_ground = n // 3
    r = 70 * np.sqrt(rng.uniform(0, 1, n_ground))
    a = rng.uniform(0, 2 * np.pi, n_ground)
    ground = np.c_[r * np.cos(a), r * np.sin(a), -SENSOR_Z + rng.normal(0, 0.02, n_ground)]
    ca = rng.uniform(0, 2 * np.pi, n_boxes)
    cr = rng.uniform(8, 65, n_boxes)
    centres = np.c_[cr * np.cos(ca), cr * np.sin(ca)]
    half = rng.uniform(1, 6, (n_boxes, 2))
    height = rng.uniform(2, 20, n_boxes)
    which = rng.integers(0, n_boxes, n - n_ground)
    t = rng.uniform(-1, 1, len(which))
    side = rng.integers(0, 4, len(which))
    # a point on one of the four walls of its box
    u = np.where(side < 2, t, np.where(side == 2, 1.0, -1.0))
    v = np.where(side < 2, np.where(side == 0, 1.0, -1.0), t)
    xy = centres[which] + half[which] * np.c_[u, v]
    z = rng.uniform(0, 1, len(which)) * height[which] - SENSOR_Z
    return np.vstack([ground, np.c_[xy, z]])


def rotate(
    points: np.ndarray, angle: float, shift_xy: tuple[float, float] = (0.0, 0.0)
) -> np.ndarray:
    """Rotate the scene about z by ``angle`` (radians) after translating it; float32 out."""
    c, s = np.cos(angle), np.sin(angle)
    xy = points[:, :2] + np.asarray(shift_xy)
    out = np.c_[c * xy[:, 0] - s * xy[:, 1], s * xy[:, 0] + c * xy[:, 1], points[:, 2]]
    return out.astype(np.float32)


def naive_shift_distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The paper's loop definition, written independently of the vectorised code."""
    out = np.ones(a.shape[1])
    for k in range(a.shape[1]):
        rolled = np.roll(b, k, axis=1)
        sims = []
        for j in range(a.shape[1]):
            x, y = a[:, j], rolled[:, j]
            if np.any(x) and np.any(y):
                sims.append(x @ y / (np.linalg.norm(x) * np.linalg.norm(y)))
        out[k] = 1 - np.mean(sims) if sims else 1.0
    return out


@pytest.fixture(scope="module")
def sc() -> ScanContext:
    return ScanContext()


@pytest.fixture(scope="module")
def place0() -> np.ndarray:
    return synthetic_place(0)


def test_descriptor_shape_bins_and_empty_handling(sc: ScanContext) -> None:
    pts = np.array(
        [
            [10.0, 0.0, 1.0, 7, 3],  # r 10 → ring 2, azimuth 0 → sector 0, height 1 + 2 = 3
            [10.5, 0.01, -0.5, 0, 0],  # same bin, lower: the max stays 3
            [0.0, 45.0, 0.0, 0, 0],  # r 45 → ring 11, azimuth 90° → sector 15, height 2
            [
                30.0,
                -0.001,
                5.0,
                0,
                0,
            ],  # r 30 → ring 7, azimuth just under 360° → sector 59, height 7
            [100.0, 0.0, 3.0, 0, 0],  # beyond max_range: ignored
            [0.0, -10.0, -5.0, 0, 0],  # 3 m below the floor offset: clipped to 0, like an empty bin
        ],
        dtype=np.float32,
    )
    d = sc.describe(pts)
    assert d.shape == (20, 60) and d.dtype == np.float32
    assert d[2, 0] == pytest.approx(3.0)
    assert d[11, 15] == pytest.approx(2.0)
    assert d[7, 59] == pytest.approx(7.0)
    assert np.count_nonzero(d) == 3  # everything else (empty bins, clipped point) is 0
    assert (d >= 0).all()

    lowest = ScanContext(lidar_height=None).describe(
        pts
    )  # heights above the lowest in-range point (−5)
    assert lowest[2, 0] == pytest.approx(6.0)
    assert lowest[11, 15] == pytest.approx(5.0)
    assert lowest[7, 59] == pytest.approx(10.0)
    assert lowest[2, 45] == 0.0  # the lowest point itself sits at height 0

    empty = sc.describe(np.zeros((0, 5), dtype=np.float32))
    assert empty.shape == (20, 60) and not empty.any()


def test_bad_input_is_refused(sc: ScanContext) -> None:
    with pytest.raises(ValueError, match=r"\(N, >=3\)"):
        sc.describe(np.zeros((10, 2), dtype=np.float32))
    with pytest.raises(ValueError, match="NaN"):
        sc.describe(np.array([[1.0, np.nan, 0.0]], dtype=np.float32))
    with pytest.raises(ValueError, match=r"\(\.\.\., 20, 60\)"):
        sc.distance(np.zeros((20, 60)), np.zeros((10, 60)))
    with pytest.raises(ValueError, match="ring key"):
        ScanContext(key="median")  # type: ignore[arg-type]


@pytest.mark.parametrize("k", [0, 1, 7, 30, 45, 59])
def test_rotated_scan_matches_itself_with_the_right_shift(
    sc: ScanContext, place0: np.ndarray, k: int
) -> None:
    base = sc.describe(place0.astype(np.float32))
    turned = sc.describe(rotate(place0, np.deg2rad(6.0 * k)))
    dist, shift = sc.distance(turned, base)
    assert dist < 1e-3
    assert shift == k
    assert sc.yaw(shift) == pytest.approx(np.pi - np.mod(np.pi - np.deg2rad(6.0 * k), 2 * np.pi))
    np.testing.assert_allclose(sc.ring_key(turned), sc.ring_key(base), atol=1e-3)


def test_other_place_is_farther_than_a_rotated_and_moved_rescan(
    sc: ScanContext, place0: np.ndarray
) -> None:
    base = sc.describe(place0.astype(np.float32))
    rescan = sc.describe(rotate(place0, np.deg2rad(100.0), shift_xy=(0.7, -0.4)))
    d_same, shift = sc.distance(rescan, base)
    d_other = min(
        sc.distance(sc.describe(synthetic_place(s).astype(np.float32)), base)[0] for s in (1, 2, 3)
    )
    assert d_same < d_other - 0.05
    assert abs(shift * 6.0 - 100.0) <= 6.0  # yaw recovered to a sector


def test_ring_key_is_invariant_to_column_shifts() -> None:
    rng = np.random.default_rng(3)
    d = rng.uniform(0, 10, (20, 60)).astype(np.float32) * (rng.uniform(size=(20, 60)) < 0.5)
    for key in ("mean", "occupancy"):
        sc = ScanContext(key=key)  # type: ignore[arg-type]
        k = sc.ring_key(d)
        assert k.shape == (20,)
        np.testing.assert_allclose(sc.ring_key(np.roll(d, 17, axis=1)), k, rtol=1e-6)
    np.testing.assert_allclose(
        ScanContext(key="occupancy").ring_key(d), (d > 0).mean(axis=1), rtol=1e-6
    )


def test_vectorised_distance_equals_the_loop_definition() -> None:
    rng = np.random.default_rng(4)
    a = rng.uniform(0, 5, (6, 12)) * (rng.uniform(size=(6, 12)) < 0.6)
    b = rng.uniform(0, 5, (3, 6, 12)) * (rng.uniform(size=(3, 6, 12)) < 0.6)
    a[:, 2] = 0  # whole empty columns on both sides
    b[0, :, 5] = 0
    got = shift_distances(a[None], b[None])[0]
    for c in range(3):
        np.testing.assert_allclose(got[c], naive_shift_distances(a, b[c]), atol=1e-5)
    # no shared non-empty column: distance 1
    assert shift_distances(np.zeros((1, 6, 12)), b[None])[0].min() == pytest.approx(1.0)


def test_database_search_ranks_rescans_first(sc: ScanContext) -> None:
    places = [synthetic_place(s, n=8000) for s in range(12)]
    db = ScanContextDatabase(np.stack([sc.describe(p.astype(np.float32)) for p in places]), sc)
    assert len(db) == 12
    truth = [2, 5, 9]
    yaws = [30.0, 186.0, 300.0]
    queries = np.stack(
        [sc.describe(rotate(places[i], np.deg2rad(y), (0.3, 0.2))) for i, y in zip(truth, yaws)]
    )
    res = db.search_many(queries, k=5)
    assert res.rows.shape == res.distances.shape == res.shifts.shape == (3, 5)
    np.testing.assert_array_equal(res.rows[:, 0], truth)
    np.testing.assert_array_equal(res.shifts[:, 0], np.round(np.array(yaws) / 6.0).astype(int) % 60)
    assert (np.diff(res.scores, axis=1) <= 0).all()  # ranked: scores fall, higher = more similar
    np.testing.assert_allclose(res.scores, 1 - res.distances)
    one = db.search(queries[1], k=3)
    np.testing.assert_array_equal(one.rows, res.rows[1, :3])
    np.testing.assert_allclose(one.distances, res.distances[1, :3])
    big = db.search(queries[0], k=50)  # k above the database size is capped, every row ranked once
    assert sorted(big.rows.tolist()) == list(range(12))
