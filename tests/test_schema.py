"""The metrics.json layouts: one place builds the keys, and reading a wrong file says so."""

from __future__ import annotations

import doctest
import json
from pathlib import Path

import pytest

import placecell.evaluation.schema as schema
from placecell.errors import DataError
from placecell.training.logbook import read_training_metrics


def test_keys_are_built_in_one_place() -> None:
    assert doctest.testmod(schema).failed == 0
    assert schema.percent_key("database") == "recall@1%db" and schema.radius_key("2.5") == "2.5"
    with pytest.raises(KeyError, match="not a precision-recall field"):
        schema.pr_key("f2")


def test_summarize_writes_the_layout_the_schema_names() -> None:
    import numpy as np

    from placecell.evaluation import metrics as M

    near, far = [[0.5, 0.0]], [[30.0, 0.0]]
    ret = M.Retrievals(
        query_token=["q0", "q1"],
        map_name=["a", "a"],
        query_set=["val", "val"],
        matched=np.array([True, False]),
        true_xy=np.zeros((2, 2)),
        db_size=np.array([3, 3]),
        positives_cell=np.array([[1], [0]]),
        positives_pose=np.array([[1], [0]]),
        db_token=[["d0"], ["d1"]],
        cell_xy=np.array([near, far]),
        pose_xy=np.array([near, far]),
        score=np.array([[0.9], [0.2]]),
        radii=(2.0,),
    )
    m = M.summarize(ret, num_classes=3, ks=(1,))
    assert set(m) == set(schema.Metrics.__annotations__)
    group = m["sets"]["val"]["maps"]["a"]
    assert set(group) == set(schema.MapMetrics.__annotations__)
    assert schema.value(group, 2.0, schema.RECALL_1) == 1.0
    assert schema.value(m["sets"]["val"]["mean"], 2.0, schema.F1MAX) is not None
    assert schema.value(group, 9.0, schema.RECALL_1) is None
    assert set(schema.groups(m["sets"]["val"])) == {"a", schema.MEAN}


def test_a_wrong_file_is_refused_with_what_to_do(tmp_path: Path) -> None:
    (tmp_path / "metrics.json").write_text(json.dumps({"kind": "train", "history": []}))
    with pytest.raises(DataError, match="not an evaluation's metrics.json"):
        schema.read_evaluation(tmp_path)
    assert read_training_metrics(tmp_path)["kind"] == "train"
    (tmp_path / "metrics.json").write_text("[1, 2]")
    with pytest.raises(DataError, match="not a metrics object"):
        read_training_metrics(tmp_path)
    (tmp_path / "metrics.json").write_text("{torn")
    with pytest.raises(DataError, match="cannot read the metrics file"):
        schema.read_evaluation(tmp_path / "metrics.json")
    with pytest.raises(DataError, match="cannot read the metrics file.*train the run again"):
        read_training_metrics(tmp_path)
