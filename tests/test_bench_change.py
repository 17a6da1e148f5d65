"""``bench/bench_change.py``: its knobs reach the simulated world and are undone afterwards; a
sweep whose knobs did not reach the world would score the calibrated world over and over."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

from placecell.sim import traffic, works
from placecell.sim.drives import plan_drives
from placecell.sim.profiles import get_profile
from placecell.sim.realism import Realism
from placecell.sim.traffic import SceneTraffic
from placecell.sim.world import World

_BENCH = Path(__file__).resolve().parents[1] / "bench"
sys.path.insert(0, str(_BENCH))  # as `python bench/bench_change.py` has it: its helpers beside it
_PATH = _BENCH / "bench_change.py"
_SPEC = importlib.util.spec_from_file_location("bench_change", _PATH)
assert _SPEC and _SPEC.loader
bench_change = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(bench_change)


def test_grid_points_parse_and_bad_ones_name_the_knobs():
    assert bench_change.parse_point("street") == {}
    assert bench_change.parse_point("traffic=2+parked=0.95") == {"traffic": 2.0, "parked": 0.95}
    with pytest.raises(SystemExit, match="'rain=1'.*traffic, parked, works, escort"):
        bench_change.parse_point("traffic=2+rain=1")


def test_the_knobs_reach_the_traffic_and_are_undone():
    w = World("boston-seaport", get_profile("tiny").maps["boston-seaport"], 0, Realism())
    scene = plan_drives(w)[0].scenes[0]

    def agents() -> int:
        return len(SceneTraffic(w, scene).agents)

    base, zones, density = agents(), works.ZONES_PER_KM, dict(traffic.STREET_DENSITY)
    with bench_change.patched({"traffic": 3.0, "works": 5.0}):
        assert works.ZONES_PER_KM == 5.0
        assert traffic.STREET_DENSITY["paved"] == tuple(3 * n for n in density["paved"])
        assert agents() > 2 * base
    assert (agents(), works.ZONES_PER_KM, traffic.STREET_DENSITY) == (base, zones, density)


@pytest.mark.slow
def test_the_sweep_scores_resumes_and_writes_its_table(tmp_path):
    """End to end on the tiny world: one point scored, the world deleted, the table written
    with its command; a second run finds the point done and simulates nothing."""
    import subprocess

    out, md = tmp_path / "chg", tmp_path / "change.md"
    cmd = [sys.executable, str(_PATH), "--profile", "tiny", "--grid", "traffic=2"]
    cmd += ["--out", str(out), "--markdown", str(md)]
    subprocess.run(cmd, check=True, capture_output=True, cwd=tmp_path)
    text = md.read_text()
    assert "--profile tiny --seeds 0 --grid traffic=2" in text and "| 0 | traffic=2 |" in text
    assert not any((out / "worlds").iterdir())  # each world deleted once scored
    stamp = (out / "change.json").stat().st_mtime_ns
    subprocess.run(cmd, check=True, capture_output=True, cwd=tmp_path)
    assert (out / "change.json").stat().st_mtime_ns == stamp  # found done: nothing rerun
    assert md.read_text().split("\n", 1)[1] == text.split("\n", 1)[1]
