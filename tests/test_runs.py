"""Run folders, the ``latest`` link and atomic writes."""

from __future__ import annotations

import json
import os
from datetime import datetime
from pathlib import Path

import pytest

from placecell.errors import DataError
from placecell.runs import (
    RunLog,
    atomic_torch_save,
    atomic_write_bytes,
    atomic_write_json,
    atomic_write_text,
    create_run,
    find_run,
    resolve_checkpoint,
)

NOW = datetime(2025, 3, 4, 5, 6, 7)


def test_create_run_layout_and_latest(tmp_path: Path) -> None:
    run = create_run(tmp_path / "runs", "demo", "train:\n  epochs: 1\n", now=NOW)
    assert run.root == tmp_path / "runs" / "demo-20250304-050607"
    assert run.config.read_text() == "train:\n  epochs: 1\n"
    assert run.checkpoints.is_dir() and run.plots.is_dir()
    latest = tmp_path / "runs" / "latest"
    assert latest.is_symlink() and os.readlink(latest) == run.name  # relative: the folder can move
    assert latest.resolve() == run.root.resolve()


def test_same_second_runs_get_distinct_folders_and_latest_moves(tmp_path: Path) -> None:
    a = create_run(tmp_path, "x", "{}\n", now=NOW)
    b = create_run(tmp_path, "x", "{}\n", now=NOW)
    assert a.root != b.root and b.name == "x-20250304-050607-2"
    assert (tmp_path / "latest").resolve() == b.root.resolve()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".latest")]  # no temp links left


def test_atomic_writes_replace_whole_files_and_leave_no_temp(tmp_path: Path) -> None:
    p = tmp_path / "sub" / "f.bin"
    atomic_write_bytes(p, b"old")
    atomic_write_bytes(p, b"new")
    assert p.read_bytes() == b"new"
    atomic_write_text(tmp_path / "t.txt", "héllo")
    assert (tmp_path / "t.txt").read_text(encoding="utf-8") == "héllo"
    atomic_write_json(tmp_path / "m.json", {"a": [1, 2.5]})
    assert json.loads((tmp_path / "m.json").read_text()) == {"a": [1, 2.5]}
    assert sorted(q.name for q in tmp_path.rglob("*") if q.name.startswith(".")) == []


def test_failed_write_keeps_the_old_file(tmp_path: Path) -> None:
    p = tmp_path / "m.json"
    atomic_write_json(p, {"v": 1})
    with pytest.raises(TypeError):
        atomic_write_json(p, {"v": object()})  # not JSON: fails before anything replaces the file
    assert json.loads(p.read_text()) == {"v": 1}
    assert [q.name for q in tmp_path.iterdir()] == ["m.json"]


def test_atomic_torch_save_round_trip(tmp_path: Path) -> None:
    import torch

    atomic_torch_save({"w": torch.arange(3)}, tmp_path / "c.pt")
    assert torch.equal(torch.load(tmp_path / "c.pt", weights_only=True)["w"], torch.arange(3))


def test_find_run_and_resolve_checkpoint(tmp_path: Path) -> None:
    run = create_run(tmp_path, "r", "{}\n", now=NOW)
    with pytest.raises(DataError, match="no checkpoint yet"):
        resolve_checkpoint(run.root)
    run.last.write_bytes(b"x")
    assert resolve_checkpoint(run.root) == run.last
    assert resolve_checkpoint(tmp_path / "latest") == run.last.resolve()
    assert resolve_checkpoint(run.last) == run.last
    assert find_run(run.last).root == run.root.resolve()
    with pytest.raises(DataError, match="not inside a run folder"):
        find_run(tmp_path.parent)
    with pytest.raises(DataError, match="no such run"):
        find_run(tmp_path / "nope")


def test_run_log_appends_timestamped_lines(tmp_path: Path) -> None:
    log = RunLog(tmp_path / "train.log")
    log.write("first")
    log.write("two\nlines")
    log.close()
    lines = (tmp_path / "train.log").read_text().splitlines()
    assert [ln.split(" ", 2)[2] for ln in lines] == ["first", "two", "lines"]
