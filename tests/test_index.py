"""PlaceIndex: real FAISS, per-map isolation, exact = brute force,
folder round trip and validation."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from placecell.data.base import ScanRecord
from placecell.errors import DataError
from placecell.evaluation.index import PlaceIndex, model_checksum
from placecell.places.labels import ClassSpace


def records(n: int, maps=("alpha", "beta"), seed: int = 0) -> list[ScanRecord]:
    rng = np.random.default_rng(seed)
    return [
        ScanRecord(
            f"tok{i}",
            maps[i % len(maps)],
            "s0",
            i,
            float(rng.uniform(-50, 50)),
            float(rng.uniform(-50, 50)),
            float(rng.uniform(-3, 3)),
            Path(f"{i}.bin"),
        )
        for i in range(n)
    ]


def unit(rng: np.random.Generator, n: int, d: int) -> np.ndarray:
    v = rng.normal(size=(n, d)).astype(np.float32)
    return v / np.linalg.norm(v, axis=1, keepdims=True)


@pytest.fixture()
def built():
    recs = records(60)
    vecs = unit(np.random.default_rng(0), 60, 16)
    classes = ClassSpace.from_records(recs, 1.0)
    return (
        recs,
        vecs,
        classes,
        PlaceIndex.build(vecs, recs, classes, model_checksum="m1", protocol="paper"),
    )


def test_exact_search_equals_brute_force_and_stays_in_its_map(built):
    recs, vecs, _, index = built
    assert index.schema["metric"] == "ip" and index.maps == ["alpha", "beta"]
    queries = unit(np.random.default_rng(1), 7, 16)
    for name in index.maps:
        rows = np.array([i for i, r in enumerate(recs) if r.map_name == name])
        scores, got = index.search(name, queries, k=5)
        sims = queries @ vecs[rows].T
        want = rows[np.argsort(-sims, axis=1)[:, :5]]
        np.testing.assert_array_equal(got, want)
        np.testing.assert_allclose(
            scores, np.sort(sims, axis=1)[:, ::-1][:, :5], rtol=1e-5, atol=1e-6
        )
        assert all(recs[i].map_name == name for i in got.ravel())


def test_search_over_every_map_equals_brute_force_and_survives_a_round_trip(built, tmp_path):
    recs, vecs, _, index = built
    queries = unit(np.random.default_rng(3), 9, 16)
    sims = queries @ vecs.T
    for idx in (index, PlaceIndex.load(index.save(tmp_path / "ix"))):
        scores, got = idx.search_all(queries, k=6)
        np.testing.assert_array_equal(got, np.argsort(-sims, axis=1)[:, :6])
        np.testing.assert_allclose(scores, -np.sort(-sims, axis=1)[:, :6], rtol=1e-5, atol=1e-6)
    scores, got = index.search_all(queries, k=70)  # more than the 60 scans: pads at the end
    assert (got[:, 60:] == -1).all() and np.isnan(scores[:, 60:]).all()
    assert sorted(got[0, :60]) == list(range(60))


def test_l2_metric_for_unnormalised_vectors_scores_are_negative_distances():
    recs = records(20, maps=("alpha",))
    vecs = np.random.default_rng(2).normal(size=(20, 8)).astype(np.float32) * 3
    index = PlaceIndex.build(vecs, recs, ClassSpace.from_records(recs), model_checksum="m")
    assert index.schema["metric"] == "l2"
    q = vecs[[4]] + 0.01
    scores, rows = index.search("alpha", q, k=3)
    dist = np.linalg.norm(vecs - q, axis=1)
    np.testing.assert_array_equal(rows[0], np.argsort(dist)[:3])
    np.testing.assert_allclose(-scores[0], np.sort(dist)[:3], rtol=1e-4)


def test_fewer_database_scans_than_k_pads():
    recs = records(3, maps=("alpha",))
    vecs = unit(np.random.default_rng(0), 3, 4)
    index = PlaceIndex.build(vecs, recs, ClassSpace.from_records(recs), model_checksum="m")
    scores, rows = index.search("alpha", unit(np.random.default_rng(1), 2, 4), k=5)
    assert rows.shape == (2, 5) and (rows[:, 3:] == -1).all() and np.isnan(scores[:, 3:]).all()
    assert (
        index.meta.cell_xy(rows)[:, 3:].shape == (2, 2, 2)
        and np.isnan(index.meta.cell_xy(rows)[:, 3:]).all()
    )
    with pytest.raises(KeyError, match="gamma"):
        index.search("gamma", np.zeros((1, 4), np.float32), 1)


def test_meta_holds_cells_class_ids_and_phi_inverse_centres(built):
    recs, _, classes, index = built
    np.testing.assert_array_equal(index.meta.class_id, classes.class_ids(recs))
    rows = np.arange(len(recs))
    np.testing.assert_allclose(index.meta.cell_xy(rows), classes.centre(index.meta.class_id))
    np.testing.assert_allclose(index.meta.pose_xy(rows), [[r.x, r.y] for r in recs])


def test_save_load_round_trip(built, tmp_path: Path):
    recs, vecs, classes, index = built
    folder = index.save(tmp_path / "idx")
    assert {p.name for p in folder.iterdir()} == {"vectors.npy", "meta.csv", "schema.json"}
    schema = json.loads((folder / "schema.json").read_text())
    assert schema["dimension"] == 16 and schema["counts"] == {"alpha": 30, "beta": 30}
    assert schema["cell_size"] == 1.0 and schema["class_checksum"] == classes.checksum()
    loaded = PlaceIndex.load(folder, expect_model_checksum="m1", expect_cell_size=1.0)
    q = unit(np.random.default_rng(3), 4, 16)
    for name in index.maps:
        np.testing.assert_array_equal(loaded.search(name, q, 5)[1], index.search(name, q, 5)[1])
    assert loaded.meta.token == index.meta.token
    np.testing.assert_array_equal(loaded.meta.x, index.meta.x)  # exact float round trip
    # saving again over an index replaces it atomically and leaves no temporary folders behind
    index.save(folder)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["idx"]


def test_load_refuses_another_model_or_cell_size(built, tmp_path: Path):
    *_, index = built
    folder = index.save(tmp_path / "idx")
    with pytest.raises(DataError, match="built with model") as exc:
        PlaceIndex.load(folder, expect_model_checksum="other")
    assert str(folder) in str(exc.value) and "placecell index" in str(exc.value)
    with pytest.raises(DataError, match="cell size 1.0 m, not 2.0 m"):
        PlaceIndex.load(folder, expect_cell_size=2.0)


def test_load_rejects_damaged_or_foreign_folders(built, tmp_path: Path):
    *_, index = built
    with pytest.raises(DataError, match="not a place index"):
        PlaceIndex.load(tmp_path)
    folder = index.save(tmp_path / "idx")
    np.save(folder / "vectors.npy", np.zeros((3, 16), np.float32))
    with pytest.raises(DataError, match="vectors.npy"):
        PlaceIndex.load(folder)
    (folder / "schema.json").write_text("{not json")
    with pytest.raises(DataError, match="not valid JSON"):
        PlaceIndex.load(folder)
    other = tmp_path / "notes"
    other.mkdir()
    (other / "keep.txt").write_text("mine")
    with pytest.raises(DataError, match="not a place index"):
        index.save(other)
    assert (other / "keep.txt").read_text() == "mine"


def test_hnsw_recall_close_to_exact_and_persists(tmp_path: Path):
    rng = np.random.default_rng(4)
    recs = records(2000, maps=("alpha",))
    vecs = unit(rng, 2000, 32)
    classes = ClassSpace.from_records(recs)
    exact = PlaceIndex.build(vecs, recs, classes, model_checksum="m")
    hnsw = PlaceIndex.build(
        vecs, recs, classes, model_checksum="m", kind="hnsw", hnsw_m=16, ef_search=64
    )
    q = unit(rng, 200, 32)
    _, want = exact.search("alpha", q, 10)
    _, got = hnsw.search("alpha", q, 10)
    overlap = np.mean([len(set(a) & set(b)) / 10 for a, b in zip(want, got)])
    assert overlap > 0.9
    folder = hnsw.save(tmp_path / "h")
    assert (folder / "faiss" / "map_0.index").is_file()
    again = PlaceIndex.load(folder)
    np.testing.assert_array_equal(again.search("alpha", q, 10)[1], got)


def test_ivfpq_falls_back_to_exact_for_small_maps():
    recs = records(50, maps=("alpha",))
    index = PlaceIndex.build(
        unit(np.random.default_rng(0), 50, 16),
        recs,
        ClassSpace.from_records(recs),
        model_checksum="m",
        kind="ivfpq",
    )
    assert index.schema["maps"][0]["kind"] == "exact"


def test_model_checksum_tracks_weights():
    a = torch.nn.Sequential(torch.nn.Linear(3, 2), torch.nn.BatchNorm1d(2))
    b = torch.nn.Sequential(torch.nn.Linear(3, 2), torch.nn.BatchNorm1d(2))
    b.load_state_dict(a.state_dict())
    assert model_checksum(a) == model_checksum(b)
    with torch.no_grad():
        b[0].weight[0, 0] += 1e-6
    assert model_checksum(a) != model_checksum(b)


@pytest.mark.slow
def test_ivfpq_on_a_large_map_is_close_to_exact():
    rng = np.random.default_rng(5)
    recs = records(12000, maps=("alpha",))
    vecs = unit(rng, 12000, 32)
    classes = ClassSpace.from_records(recs)
    ivf = PlaceIndex.build(vecs, recs, classes, model_checksum="m", kind="ivfpq", nprobe=32)
    assert ivf.schema["maps"][0]["kind"] == "ivfpq"
    q = vecs[:100] + 0.01 * rng.normal(size=(100, 32)).astype(np.float32)
    _, rows = ivf.search("alpha", q, 10)
    assert np.mean(rows[:, 0] == np.arange(100)) > 0.8
