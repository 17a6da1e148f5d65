"""Cells, φ / φ⁻¹ and neighbour tables (placecell.places.labels)."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest

from placecell.data.base import ScanRecord
from placecell.places.labels import ClassSpace


def rec(x: float, y: float, map_name: str = "a", token: str | None = None) -> ScanRecord:
    token = token or f"{map_name}-{x}-{y}"
    return ScanRecord(token, map_name, "s", 0, x, y, 0.0, Path(f"{token}.bin"))


def random_records(
    rng: np.random.Generator, n: int, maps=("a", "b", "c"), span: float = 12.0
) -> list[ScanRecord]:
    xy = rng.uniform(-span, span, size=(n, 2))
    names = rng.choice(list(maps), size=n)
    return [
        rec(float(x), float(y), str(m), token=f"t{i}")
        for i, ((x, y), m) in enumerate(zip(xy, names))
    ]


def test_phi_is_lexicographic_rank_of_kx_ky_m():
    recs = [
        rec(3.2, 0.1, "b"),
        rec(-0.5, 7.9, "a"),
        rec(3.7, 0.9, "a"),
        rec(3.2, 0.1, "a"),
        rec(-0.1, 7.0, "b"),
    ]
    space = ClassSpace.from_records(recs)
    assert space.map_names == ["a", "b"]
    expected = sorted(
        {(int(np.floor(r.x)), int(np.floor(r.y)), ["a", "b"].index(r.map_name)) for r in recs}
    )
    assert [tuple(c) for c in space.cells.tolist()] == expected
    assert space.num_classes == len(expected) == 4
    ids = space.class_ids(recs)
    for r, i in zip(recs, ids):
        assert tuple(space.cell([i])[0]) == (
            int(np.floor(r.x)),
            int(np.floor(r.y)),
            ["a", "b"].index(r.map_name),
        )
    # (3, 0) on map a and on map b are different classes, adjacent in φ order
    assert ids[2] == ids[3] and ids[0] == ids[3] + 1


def test_phi_inverse_round_trip_on_random_cells():
    rng = np.random.default_rng(0)
    space = ClassSpace.from_records(random_records(rng, 500), cell_size=1.0)
    ids = np.arange(space.num_classes)
    assert np.array_equal(space.ids_of_cells(space.cell(ids)), ids)
    assert np.array_equal(np.lexsort(space.cells.T[::-1]), ids)  # rows already in (kx, ky, m) order


def test_cell_boundaries_negative_coordinates_and_cell_size():
    h = 2.5
    xs = [-5.0, -4.999, -2.5, -0.001, 0.0, 2.4999, 2.5, 7.6]
    recs = [rec(x, -x, token=f"r{i}") for i, x in enumerate(xs)]
    space = ClassSpace.from_records(recs, cell_size=h)
    cells = space.cells_of(recs)
    assert cells[:, 0].tolist() == [-2, -2, -1, -1, 0, 0, 1, 3]
    assert cells[:, 1].tolist() == [2, 1, 1, 0, 0, -1, -1, -4]
    centres = space.centre(space.class_ids(recs))
    assert np.allclose(centres, (cells[:, :2] + 0.5) * h)
    # every record lies inside its cell's square
    pos = np.array([[r.x, r.y] for r in recs])
    assert np.all(np.abs(pos - centres) <= h / 2)


def test_unknown_cells_and_maps_get_minus_one():
    space = ClassSpace.from_records(
        [rec(0.5, 0.5, "a"), rec(5.5, 5.5, "b")], map_names=["a", "b", "c"]
    )
    assert space.map_names == ["a", "b", "c"]
    queries = [
        rec(0.5, 0.5, "b"),
        rec(5.5, 5.5, "b"),
        rec(100.0, 0.5, "a"),
        rec(0.5, 0.5, "zz"),
        rec(0.2, 0.9, "c"),
    ]
    assert space.class_ids(queries).tolist() == [-1, 1, -1, -1, -1]
    with pytest.raises(IndexError):
        space.cell([2])
    with pytest.raises(ValueError, match="not in map_names"):
        ClassSpace.from_records([rec(0, 0, "q")], map_names=["a"])


def brute_neighbours(space: ClassSpace, r: int) -> list[list[int]]:
    index = {tuple(c): i for i, c in enumerate(space.cells.tolist())}
    rows = []
    for kx, ky, m in space.cells.tolist():
        found = [
            index[(kx + dx, ky + dy, m)]
            for dx, dy in itertools.product(range(-r, r + 1), repeat=2)
            if (dx, dy) != (0, 0) and (kx + dx, ky + dy, m) in index
        ]
        rows.append(sorted(found))
    return rows


@pytest.mark.parametrize("r", [0, 1, 2])
def test_neighbour_table_matches_brute_force(r):
    rng = np.random.default_rng(1)
    space = ClassSpace.from_records(random_records(rng, 400, span=6.0))  # dense: many neighbours
    table = space.neighbour_table(r)
    assert table.shape == (space.num_classes, (2 * r + 1) ** 2 - 1) and table.dtype == np.int64
    expected = brute_neighbours(space, r)
    got = [[int(v) for v in row if v >= 0] for row in table]
    assert got == expected
    for row in table:  # padding only at the end
        valid = row >= 0
        assert not np.any(valid[1:] & ~valid[:-1])
    if r == 1:
        assert max(len(row) for row in expected) == 8  # the dense grid reaches the full 8


def test_neighbour_table_same_map_only_and_excludes_self():
    recs = [rec(0.5, 0.5, "a"), rec(1.5, 0.5, "b"), rec(1.5, 1.5, "a"), rec(3.5, 0.5, "a")]
    space = ClassSpace.from_records(recs)
    table = space.neighbour_table(1)
    ids = space.class_ids(recs)
    assert (
        table[ids[0]].tolist() == [ids[2]] + [-1] * 7
    )  # (1,0,b) is on the other map; (3,0) too far
    assert table[ids[1]].tolist() == [-1] * 8
    assert table[ids[3]].tolist() == [-1] * 8
    assert space.neighbour_table(0).shape == (4, 0)
    with pytest.raises(ValueError):
        space.neighbour_table(-1)


def test_neighbour_table_does_not_wrap_across_columns():
    # (0, 5) and (1, 0) are far apart, but their packed keys are adjacent when ky spans 0..5
    space = ClassSpace(1.0, ["a"], np.array([[0, 5, 0], [1, 0, 0], [1, 5, 0]]))
    table = space.neighbour_table(1)
    assert table.tolist() == [[2] + [-1] * 7, [-1] * 8, [0] + [-1] * 7]


def test_dict_round_trip_json_and_checksum():
    rng = np.random.default_rng(2)
    space = ClassSpace.from_records(random_records(rng, 200), cell_size=0.5)
    d = json.loads(json.dumps(space.to_dict()))
    back = ClassSpace.from_dict(d)
    assert back == space and back.checksum() == space.checksum()
    listed = ClassSpace.from_dict(
        {"cell_size": 0.5, "map_names": space.map_names, "cells": space.cells.tolist()}
    )
    assert listed == space
    other = ClassSpace.from_records(random_records(rng, 200), cell_size=0.5)
    assert other.checksum() != space.checksum()
    coarser = ClassSpace(1.0, space.map_names, space.cells)
    assert coarser.checksum() != space.checksum()
    d["checksum"] = "0" * 64
    with pytest.raises(ValueError, match="checksum"):
        ClassSpace.from_dict(d)


def test_constructor_refuses_unsorted_or_duplicate_cells():
    with pytest.raises(ValueError, match="sorted"):
        ClassSpace(1.0, ["a"], np.array([[1, 0, 0], [0, 0, 0]]))
    with pytest.raises(ValueError, match="sorted"):
        ClassSpace(1.0, ["a"], np.array([[0, 0, 0], [0, 0, 0]]))
    with pytest.raises(ValueError, match="map ids"):
        ClassSpace(1.0, ["a"], np.array([[0, 0, 1]]))


def test_empty_space():
    space = ClassSpace.from_records([], map_names=["a"])
    assert space.num_classes == 0
    assert space.class_ids([rec(0, 0)]).tolist() == [-1]
    assert space.neighbour_table(1).shape == (0, 8)
