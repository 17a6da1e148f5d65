"""Shared fixtures. Test data is made in temporary folders, never committed."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("PLACECELL_QUIET", "1")


@pytest.fixture(scope="session")
def tiny_world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A nuScenes-format dataroot written by the simulator's
    ``tiny`` profile (seed 0), shared by the session.

    Tests must not modify it; copy it first
    (``shutil.copytree``) when a test needs to corrupt files.
    """
    from placecell.sim.simulate import simulate

    out = tmp_path_factory.mktemp("tiny_world")
    return simulate("tiny", seed=0, out=out / "nuscenes")
