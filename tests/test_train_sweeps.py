"""Training on the 20 Hz sweeps: the reader lists them, training draws only those of training
keyframes (no leakage under any protocol), and each is labelled by its own pose."""

from __future__ import annotations

import json

import numpy as np
import pytest

from placecell.config import load_config
from placecell.data import open_dataset
from placecell.errors import ConfigError
from placecell.places.protocols import DAY_US, date_cut, make_split
from placecell.places.sweeps import spread, training_sweeps
from placecell.training.loop import train
from placecell.training.setup import prepare_data


def test_reader_lists_each_keyframes_sweeps(sweep_world):
    assert open_dataset(sweep_world).sweeps == {}  # only when asked for
    ds = open_dataset(sweep_world, sweeps=True)
    keys = {r.token: r for r in ds.records}
    assert set(ds.sweeps) <= set(keys)
    by_scene: dict[str, list] = {}
    for r in sorted(ds.records, key=lambda r: r.timestamp):
        by_scene.setdefault(r.scene, []).append(r)
    for scene in by_scene.values():
        assert scene[0].token not in ds.sweeps  # nothing is recorded before a scene's start
        for before, key in zip(scene, scene[1:]):
            group = ds.sweeps[key.token]
            assert len(group) == 2
            for s in group:  # between the keyframe before and this one, with its own pose
                assert before.timestamp < s.timestamp < key.timestamp
                assert (s.scene, s.map_name, s.split) == (key.scene, key.map_name, key.split)
                assert s.path.is_file() and "sweeps/LIDAR_TOP" in str(s.path)
            assert len({(s.x, s.y) for s in group} | {(key.x, key.y)}) == 3
    assert len(ds.sweep_problems) == 0


def test_spread_takes_evenly():
    items = list(range(9))
    assert spread(items, 3) == [1, 4, 7] and spread(items, 12) == items and spread(items, 0) == []


@pytest.mark.parametrize(
    "protocol,unit,holdout",
    [
        ("paper", "keyframe", None),
        ("paper", "scene", None),
        ("lcpr", "keyframe", None),
        ("autoplace", "keyframe", None),
        ("holdout", "keyframe", "boston-seaport"),
    ],
)
def test_no_sweep_leaks_into_evaluation(sweep_world, protocol, unit, holdout):
    """Every drawn sweep precedes a training keyframe, lies before its map's cut, and belongs to
    no validation or test query."""
    ds = open_dataset(sweep_world, sweeps=True)
    split = make_split(ds.records, protocol, 1.0, unit, holdout)
    train_keys = split.train_records()
    drawn = training_sweeps(ds.sweeps, train_keys, 9)
    assert drawn  # the check is not vacuous
    train_tokens = {r.token for r in train_keys}
    owner = {s.token: k for k, group in ds.sweeps.items() for s in group}
    query_sweeps, query_scenes = set(), set()
    for name in split.eval_maps():
        for which in ("val", "test"):
            for q in split.queries(name, which, matched=None):
                query_sweeps |= {s.token for s in ds.sweeps.get(q.token, ())}
                query_scenes.add(q.scene)
    # Scenes may hold training and query keyframes only where the protocol cuts inside one: the
    # paper's per-keyframe cut (checked by time below) and LCPR's spatial split.
    shared = protocol == "lcpr" or (protocol in ("paper", "holdout") and unit == "keyframe")
    for s in drawn:
        assert owner[s.token] in train_tokens and s.token not in query_sweeps
        assert shared or s.scene not in query_scenes
    for name, ms in split.maps.items():
        mine = [s for s in drawn if s.map_name == name]
        if protocol in ("paper", "holdout") and ms.val:
            first_query = min(q.timestamp for q in ms.val)
            assert all(s.timestamp < first_query for s in mine)
        if protocol == "autoplace":
            cut = date_cut([r for r in ds.records if r.map_name == name])
            assert all(s.timestamp // DAY_US < cut for s in mine)
        if name == holdout:
            assert not mine
    if protocol == "lcpr":  # no time cut: each sweep lies just before its own database keyframe
        keys = {r.token: r for r in ds.records}
        assert all(s.timestamp < keys[owner[s.token]].timestamp for s in drawn)


def test_training_draws_sweeps_with_their_own_labels(sweep_world, tmp_path):
    cfg = load_config(
        "demo",
        [
            f"data.dataroot={sweep_world}",
            "data.train_sweeps=2",
            f"run.runs_dir={tmp_path}",
            "train.epochs=1",
            "train.workers=0",
            "train.batch_size=8",
            "train.val_every=0",
            "augment.decimation=40",
        ],
    )
    _, split, records, labels, listing = prepare_data(cfg)
    n_keys = len(split.train_records())
    sw = listing["sweeps"]
    assert sw["drawn"] > 0 and len(records) == n_keys + sw["drawn"] == len(labels)
    assert np.array_equal(labels[n_keys:], split.classes.class_ids(records[n_keys:]))
    assert labels.min() >= 0
    run = train(cfg.model_copy(update={"train": cfg.train.model_copy(update={"max_steps": 2})}))
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["train_scans"] == len(records)
    assert metrics["listing_problems"]["sweeps"]["drawn"] == sw["drawn"]


def test_sweeps_asked_for_but_absent(tiny_world, tmp_path):
    cfg = load_config("demo", [f"data.dataroot={tiny_world}", "data.train_sweeps=3"])
    with pytest.raises(ConfigError, match="lists no sweeps"):
        prepare_data(cfg)
