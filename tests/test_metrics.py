"""Retrieval metrics on hand-made retrievals: every number checked against its definition."""

from __future__ import annotations

import math

import numpy as np
import pytest

from placecell.evaluation import metrics as M
from placecell.evaluation.pr import f1_max, pr_curve
from placecell.evaluation.retrievals_csv import read_csv, write_csv


def make_retrievals(
    true_xy,
    cell_xy,
    pose_xy=None,
    score=None,
    maps=None,
    matched=None,
    db_size=None,
    positives=None,
    radii=(2.0, 5.0),
) -> M.Retrievals:
    true_xy = np.asarray(true_xy, dtype=np.float64)
    cell_xy = np.asarray(cell_xy, dtype=np.float64)
    q, k = cell_xy.shape[:2]
    pose_xy = cell_xy if pose_xy is None else np.asarray(pose_xy, dtype=np.float64)
    score = (
        np.tile(-np.arange(k, dtype=np.float64), (q, 1))
        if score is None
        else np.asarray(score, dtype=np.float64)
    )
    positives = (
        np.ones((q, len(radii)), dtype=np.int64) if positives is None else np.asarray(positives)
    )
    return M.Retrievals(
        [f"q{i}" for i in range(q)],
        list(maps or ["a"] * q),
        ["val"] * q,
        np.ones(q, bool) if matched is None else np.asarray(matched, bool),
        true_xy,
        np.full(q, 100 if db_size is None else db_size, dtype=np.int64),
        positives,
        positives,
        [[f"d{i}_{j}" for j in range(k)] for i in range(q)],
        cell_xy,
        pose_xy,
        score,
        tuple(radii),
    )


def test_recall_at_k_and_radius_exactly_as_defined():
    # three queries at the origin; retrieved positions at given distances, rank order left to right
    d = np.array([[1.0, 10.0, 10.0], [10.0, 4.0, 1.0], [10.0, 10.0, 10.0]])
    assert M.recall(d, 1, 2.0) == pytest.approx(1 / 3)
    assert M.recall(d, 2, 2.0) == pytest.approx(1 / 3)
    assert M.recall(d, 3, 2.0) == pytest.approx(2 / 3)
    assert M.recall(d, 2, 5.0) == pytest.approx(2 / 3)
    assert M.recall(d, 3, 10.0) == pytest.approx(1.0)
    assert M.recall(d, 1, 0.5) == 0.0
    assert M.recall_curve(d, np.array([1, 2, 3]), 2.0).tolist() == pytest.approx(
        [1 / 3, 1 / 3, 2 / 3]
    )
    # the boundary counts (≤ R), NaN padding never does, K beyond the list is fine
    assert M.hits(np.array([[2.0]]), 1, 2.0).tolist() == [True]
    assert M.hits(np.array([[np.nan, 1.0]]), 1, 2.0).tolist() == [False]
    assert M.hits(np.array([[np.nan, 1.0]]), 50, 2.0).tolist() == [True]


def test_cell_centre_versus_exact_pose_distance():
    # the retrieved scan stands 2.5 m away, but its cell centre is 1.5 m from the query
    ret = make_retrievals(true_xy=[[0.0, 0.0]], cell_xy=[[[1.5, 0.0]]], pose_xy=[[[2.5, 0.0]]])
    assert ret.dist("cell")[0, 0] == pytest.approx(1.5)
    assert ret.dist("pose")[0, 0] == pytest.approx(2.5)
    by_cell = M.summarize(ret, num_classes=100, distance="cell")
    by_pose = M.summarize(ret, num_classes=100, distance="pose")
    assert by_cell["sets"]["val"]["maps"]["a"]["radii"]["2"]["recall@1"] == 1.0
    assert by_pose["sets"]["val"]["maps"]["a"]["radii"]["2"]["recall@1"] == 0.0
    with pytest.raises(ValueError, match="distance"):
        ret.dist("bogus")


def test_one_percent_k_both_conventions():
    assert M.k_one_percent_classes(17061) == 170  # the paper's number (truncation)
    assert M.k_one_percent_classes(50) == 1
    assert M.k_one_percent_database(16906) == 169
    assert M.k_one_percent_database(250) == 2  # Python rounds half to even, as PointNetVLAD does
    assert M.k_one_percent_database(351) == 4
    assert M.k_one_percent_database(20) == 1
    assert M.k_needed(17061, [16906, 3084], [1229], ks=(1, 5, 10)) == 170
    assert M.k_needed(300, [50], [10], ks=(1, 5, 10)) == 10


def test_one_percent_recalls_use_their_own_k():
    # 4 queries; the first hit sits at rank 3 (0-based 2) for
    # every query: db 250 → K=2 (miss), classes 300 → K=3
    cell = np.full((4, 5, 2), 100.0)
    cell[:, 2] = 0.0
    ret = make_retrievals(np.zeros((4, 2)), cell, db_size=250)
    row = M.summarize(ret, num_classes=300)["sets"]["val"]["maps"]["a"]
    assert row["k"]["1%cls"] == 3 and row["k"]["1%db"] == 2 and row["k"]["1%q"] == 1
    assert row["radii"]["2"]["recall@1%cls"] == 1.0
    assert row["radii"]["2"]["recall@1%db"] == 0.0
    assert row["radii"]["2"]["recall@5"] == 1.0


def test_mean_across_maps_is_unweighted_and_skips_maps_without_queries():
    # map a: 1 of 2 queries hit; map b: its one query hits; map c: only an unmatched query
    cell = np.array([[[0.0, 0.0]], [[50.0, 0.0]], [[0.0, 0.0]], [[0.0, 0.0]]])
    ret = make_retrievals(np.zeros((4, 2)), cell, maps=["a", "a", "b", "c"], matched=[1, 1, 1, 0])
    out = M.summarize(ret, num_classes=100)["sets"]["val"]
    assert out["maps"]["a"]["radii"]["2"]["recall@1"] == 0.5
    assert out["maps"]["b"]["radii"]["2"]["recall@1"] == 1.0
    assert out["maps"]["c"]["n_queries"] == 0 and out["maps"]["c"]["n_unmatched"] == 1
    assert math.isnan(out["maps"]["c"]["radii"]["2"]["recall@1"])
    assert out["mean"]["n_maps"] == 2
    assert out["mean"]["radii"]["2"]["recall@1"] == pytest.approx(0.75)  # not the pooled 2/3


def test_chance_level_matches_monte_carlo():
    rng = np.random.default_rng(0)
    n = np.array([40, 40, 100, 7, 30])
    p = np.array([3, 0, 10, 7, 29])
    for k in (1, 5, 10):
        exact = M.chance_recall(n, p, k)
        trials = 4000
        est = np.zeros(len(n))
        for i in range(len(n)):
            draws = np.argsort(rng.random((trials, n[i])), axis=1)[:, : min(k, n[i])]
            est[i] = np.mean(np.any(draws < p[i], axis=1))  # scans 0..p-1 are the positives
        assert exact == pytest.approx(est, abs=0.03)
    assert M.chance_recall(np.array([10]), np.array([2]), 1)[0] == pytest.approx(0.2)
    assert M.chance_recall(np.array([10]), np.array([2]), 2)[0] == pytest.approx(
        1 - (8 * 7) / (10 * 9)
    )
    assert M.chance_recall(np.array([10]), np.array([0]), 5)[0] == 0.0
    assert M.chance_recall(np.array([10]), np.array([9]), 2)[0] == 1.0


def test_chance_is_reported_beside_recall():
    ret = make_retrievals(
        np.zeros((2, 2)), np.zeros((2, 1, 2)), db_size=10, positives=[[2, 4], [2, 4]]
    )
    row = M.summarize(ret, num_classes=100)["sets"]["val"]["maps"]["a"]["radii"]
    assert row["2"]["chance@1"] == pytest.approx(0.2)
    assert row["5"]["chance@1"] == pytest.approx(0.4)


def test_f1max_on_a_hand_case():
    # top-1 scores and whether the top-1 lies within R; 4 queries have a positive within R
    score = np.array([0.9, 0.8, 0.7, 0.6, 0.5])
    correct = np.array([True, False, True, True, False])
    curve = pr_curve(score, correct, num_positives=4)
    assert curve["thresholds"].tolist() == pytest.approx([0.9, 0.8, 0.7, 0.6, 0.5])
    assert curve["precision"].tolist() == pytest.approx([1.0, 0.5, 2 / 3, 0.75, 0.6])
    assert curve["recall"].tolist() == pytest.approx([0.25, 0.25, 0.5, 0.75, 0.75])
    best = f1_max(score, correct, num_positives=4)
    assert best["f1max"] == pytest.approx(0.75)  # at τ = 0.6: P = R = 0.75
    assert best["threshold"] == pytest.approx(0.6)
    # ties at one score are accepted together; NaN scores are never accepted
    tied = pr_curve(np.array([0.5, 0.5, np.nan]), np.array([True, False, True]), num_positives=2)
    assert tied["precision"].tolist() == [0.5] and tied["recall"].tolist() == [0.5]


def test_f1max_counts_unmatched_queries_as_false_positives():
    # two matched queries found (score 0.9, 0.8); an unmatched one with nothing near scores 0.85
    cell = np.array([[[0.0, 0.0]], [[0.0, 0.0]], [[100.0, 0.0]]])
    ret = make_retrievals(
        np.zeros((3, 2)),
        cell,
        score=[[0.9], [0.8], [0.85]],
        matched=[1, 1, 0],
        positives=[[1, 1], [1, 1], [0, 0]],
    )
    row = M.summarize(ret, num_classes=100)["sets"]["val"]["maps"]["a"]["radii"]["2"]
    assert row["recall@1"] == 1.0  # recall ignores the unmatched query
    # τ = 0.9: P 1, R 1/2 → F1 2/3; τ = 0.8: P 2/3, R 1 → F1 0.8
    assert row["pr_f1max"] == pytest.approx(0.8)
    assert row["pr_precision"] == pytest.approx(2 / 3)


def test_count_within():
    q = np.array([[0.0, 0.0], [10.0, 0.0]])
    db = np.array([[1.0, 0.0], [0.0, 4.0], [10.0, 1.5], [30.0, 0.0]])
    assert M.count_within(q, db, (2.0, 5.0)).tolist() == [[1, 2], [1, 1]]
    assert M.count_within(q, np.zeros((0, 2)), (2.0,)).tolist() == [[0], [0]]


def test_csv_round_trip_reproduces_every_metric():
    rng = np.random.default_rng(1)
    q, k = 30, 12
    ret = make_retrievals(
        rng.normal(0, 10, (q, 2)),
        rng.normal(0, 10, (q, k, 2)),
        pose_xy=rng.normal(0, 10, (q, k, 2)),
        score=np.sort(rng.random((q, k)), axis=1)[:, ::-1],
        maps=["a", "b", "c"] * 10,
        matched=rng.random(q) > 0.2,
        db_size=900,
        positives=rng.integers(0, 30, (q, 2)),
    )
    ret.score[0, -2:] = np.nan  # padding survives
    ret.cell_xy[0, -2:] = np.nan
    ret.db_token[0][-2:] = ["", ""]
    text = write_csv(ret, {"num_classes": 1234, "ks": [1, 5, 10]})
    back, meta = read_csv(text)
    assert meta["num_classes"] == 1234 and back.radii == ret.radii
    assert back.db_token == ret.db_token
    np.testing.assert_array_equal(back.cell_xy, ret.cell_xy)
    np.testing.assert_array_equal(back.score, ret.score)
    a = M.summarize(ret, num_classes=1234)
    b = M.summarize(back, num_classes=1234)
    assert repr(a) == repr(b)  # bit-identical numbers, NaNs included
    with pytest.raises(ValueError, match="retrievals.csv"):
        read_csv("a,b\n1,2\n")


def test_precision_recall_counts_at_f1max_are_the_definition():
    # 5 queries, all with a positive within R; top-1 correct for the 1st, 2nd and 4th by score
    best = f1_max(
        np.array([0.9, 0.8, 0.7, 0.6, 0.5]),
        np.array([True, True, False, True, False]),
        num_positives=5,
    )
    assert (best["positives"], best["accepted"], best["true_positives"]) == (5, 4, 3)  # τ = 0.6
    assert best["precision"] == pytest.approx(3 / 4) and best["recall"] == pytest.approx(3 / 5)
    assert best["f1max"] == pytest.approx(2 * 0.75 * 0.6 / 1.35) and best["threshold"] == 0.6
    none = f1_max(np.array([0.9]), np.array([False]), num_positives=0)
    assert math.isnan(none["f1max"]) and none["positives"] == 0 and none["accepted"] == 0


def test_a_high_scoring_unmatched_query_lowers_precision_not_recall():
    # map a: two matched queries found at 0.9 / 0.8, one missed at 0.3 (its top-1 is 50 m off)
    cell = [[[0.0, 0.0]], [[0.0, 0.0]], [[50.0, 0.0]]]
    alone = make_retrievals(np.zeros((3, 2)), cell, score=[[0.9], [0.8], [0.3]])
    base = M.summarize(alone, num_classes=100)["sets"]["val"]["maps"]["a"]["radii"]["2"]
    assert (base["pr_precision"], base["pr_recall"], base["pr_threshold"]) == (
        1.0,
        pytest.approx(2 / 3),
        0.8,
    )
    assert base["pr_unmatched_accepted"] == 0
    # the same plus an unmatched query (no database scan within R) whose wrong top-1 scores 0.95
    both = make_retrievals(
        np.zeros((4, 2)),
        [*cell, [[80.0, 0.0]]],
        score=[[0.9], [0.8], [0.3], [0.95]],
        matched=[1, 1, 1, 0],
        positives=[[1, 1], [1, 1], [1, 1], [0, 0]],
    )
    row = M.summarize(both, num_classes=100)["sets"]["val"]["maps"]["a"]["radii"]["2"]
    assert (
        row["recall@1"] == base["recall@1"] == pytest.approx(2 / 3)
    )  # Recall@1 ignores unmatched queries
    assert row["pr_threshold"] == 0.8 and row["pr_accepted"] == 3 and row["pr_true_positives"] == 2
    assert (
        row["pr_precision"] == pytest.approx(2 / 3) and row["pr_precision"] < base["pr_precision"]
    )
    assert row["pr_recall"] == base["pr_recall"] and row["pr_positives"] == 3  # same denominator
    assert row["pr_f1max"] < base["pr_f1max"] and row["pr_unmatched_accepted"] == 1


def test_an_unmatched_query_found_within_r_is_a_true_positive():
    # unmatched (its cell holds no database scan) but a
    # neighbouring cell's scan lies 1.5 m away and is found
    ret = make_retrievals(
        np.zeros((2, 2)),
        [[[0.5, 0.0]], [[1.5, 0.0]]],
        score=[[0.9], [0.8]],
        matched=[1, 0],
        positives=[[1, 1], [1, 1]],
    )
    row = M.summarize(ret, num_classes=100)["sets"]["val"]["maps"]["a"]["radii"]["2"]
    assert (
        row["pr_positives"] == 2 and row["pr_true_positives"] == 2
    )  # counted in the recall denominator
    assert (
        row["pr_precision"] == 1.0 and row["pr_recall"] == 1.0 and row["pr_unmatched_accepted"] == 1
    )
