"""Shared fixtures. Test data is made in temporary folders, never committed."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("PLACECELL_QUIET", "1")


@pytest.fixture(scope="session")
def tiny_world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A nuScenes-format dataroot written by the simulator's ``tiny`` profile (seed 0) without
    the street effects, shared by the session: the training and evaluation tests need its paper
    split's matched validation queries, which the street tiny world (two short scenes a map,
    revisits in other lanes) does not keep.

    Tests must not modify it; copy it first
    (``shutil.copytree``) when a test needs to corrupt files.
    """
    from placecell.sim.realism import Realism
    from placecell.sim.simulate import simulate

    out = tmp_path_factory.mktemp("tiny_world")
    return simulate("tiny", seed=0, out=out / "nuscenes", realism=Realism.preset("clean"))


@pytest.fixture(scope="session")
def street_world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The ``tiny`` world as ``placecell simulate`` writes it by default: every street effect
    on. The simulator's own tests (tables, bytes, the devkit) run on it."""
    from placecell.sim.simulate import simulate

    out = tmp_path_factory.mktemp("street_world")
    return simulate("tiny", seed=0, out=out / "nuscenes")


@pytest.fixture(scope="session")
def sweep_world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The clean ``tiny`` world with two 20 Hz sweeps before each keyframe (but a scene's
    first): the sweep reader, leakage and learning-study tests run on it."""
    from placecell.sim.realism import Realism
    from placecell.sim.simulate import simulate

    out = tmp_path_factory.mktemp("sweep_world") / "nuscenes"
    return simulate("tiny", seed=0, out=out, sweeps=2, realism=Realism.preset("clean"))
