"""Our nuScenes reader against the official nuscenes-devkit, record by record.

The devkit pins numpy < 2, so it runs in its own venv named by
``PLACECELL_DEVKIT_PYTHON`` (``make test`` sets it to
``.venv-devkit/bin/python``). Unset: the tests skip. Set but broken: they fail.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
from pathlib import Path

import pytest

from nuscenes_fixture import write_nuscenes_fixture
from placecell.data import open_dataset
from placecell.data.nuscenes import version_folders

pytestmark = pytest.mark.devkit
DUMP = Path(__file__).with_name("devkit_dump.py")


def devkit_records(dataroot: Path, versions: list[str], tmp_path: Path) -> dict[str, list[dict]]:
    python = os.environ.get("PLACECELL_DEVKIT_PYTHON", "")
    if not python:
        pytest.skip(
            "PLACECELL_DEVKIT_PYTHON is not set: point it at a python with nuscenes-devkit "
            "(`make devkit` builds .venv-devkit/, `make test` sets it)"
        )
    assert Path(python).exists(), (
        f"PLACECELL_DEVKIT_PYTHON={python} does not exist: run `make devkit`"
    )
    out = tmp_path / "devkit.json"
    proc = subprocess.run(
        [python, str(DUMP), str(dataroot), ",".join(versions), str(out)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, f"devkit dump failed with {python}:\n{proc.stderr[-3000:]}"
    return json.loads(out.read_text())


def assert_same(dataroot: Path, tmp_path: Path) -> int:
    """Every version: same tokens, poses (1e-9), files, locations, scenes, times and count."""
    versions = version_folders(dataroot)
    assert versions, f"{dataroot} has no version folders"
    theirs = devkit_records(dataroot, versions, tmp_path)
    total = 0
    for v in versions:
        ours = {r.token: r for r in open_dataset(dataroot, versions=[v]).records}
        dk = theirs[v]
        assert len(ours) == len(dk) == len({d["token"] for d in dk}) > 0
        for d in dk:
            r = ours[d["token"]]
            assert (r.map_name, r.scene, r.timestamp, r.log) == (
                d["location"],
                d["scene"],
                d["timestamp"],
                d["logfile"] or d["log"],
            )
            assert os.path.normpath(r.path) == os.path.normpath(d["path"])
            assert r.translation == pytest.approx(d["translation"], abs=1e-9)
            assert r.rotation == pytest.approx(d["rotation"], abs=1e-9)
            assert (r.x, r.y) == pytest.approx(d["translation"][:2], abs=1e-9)
            assert math.remainder(r.yaw - d["yaw"], 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
            assert r.split == ("test" if "test" in v else "trainval")
        total += len(dk)
    assert len(open_dataset(dataroot).records) == total
    return total


def test_devkit_agrees_on_fixture_with_real_data_quirks(tmp_path: Path) -> None:
    root = write_nuscenes_fixture(tmp_path / "nus", scenes=4, samples=5, sweeps=2)
    n_sample_data = len(json.loads((root / "v1.0-trainval" / "sample_data.json").read_text()))
    total = assert_same(root, tmp_path)
    assert total == 2 * 4 * 5
    assert (
        n_sample_data > 12 * total // 2
    )  # the reader had to pick 20 keyframes out of every sensor and sweep


def test_devkit_agrees_on_simulated_street_world(street_world: Path, tmp_path: Path) -> None:
    assert assert_same(street_world, tmp_path) > 0
