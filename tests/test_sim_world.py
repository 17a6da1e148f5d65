"""The simulated worlds and drives: layouts, change over dates, pose continuity, stops, both
directions, revisits, traffic and the LiDAR point count (all in-process, no dataroot)."""

from __future__ import annotations

import numpy as np
import pytest

from placecell.sim.drives import plan_drives
from placecell.sim.layouts import LOCATIONS
from placecell.sim.meshes import CAR_PAINT, FOLIAGE, LEAVES
from placecell.sim.profiles import PROFILES, get_profile
from placecell.sim.raycast import Raycaster
from placecell.sim.roads import arclength
from placecell.sim.sensor import HDL32E, pose_matrix, sensor_to_map
from placecell.sim.traffic import SceneTraffic
from placecell.sim.world import World

TINY = get_profile("tiny")


@pytest.fixture(scope="module")
def worlds() -> dict[str, World]:
    return {loc: World(loc, TINY.maps[loc], 0) for loc in LOCATIONS}


@pytest.fixture(scope="module")
def plans(worlds) -> dict:
    return {loc: plan_drives(w) for loc, w in worlds.items()}


def _keyframes(logs) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    return [(s.xyz[s.key], s.yaw[s.key], s.t_us[s.key]) for log in logs for s in log.scenes]


def test_profiles_are_nuscenes_like():
    full = get_profile("full")
    kf = {loc: m.logs * 0.5 * sum(m.scenes_per_log) * 40 for loc, m in full.maps.items()}
    total = sum(kf.values())
    assert 36_000 < full.expected_keyframes() < 48_000
    assert kf["boston-seaport"] / total == pytest.approx(0.55, abs=0.06)
    assert kf["singapore-onenorth"] / total == pytest.approx(0.21, abs=0.05)
    assert kf["singapore-queenstown"] / total == pytest.approx(0.135, abs=0.04)
    assert kf["singapore-hollandvillage"] / total == pytest.approx(0.10, abs=0.04)
    for prof in PROFILES.values():
        assert prof.maps["singapore-hollandvillage"].test_logs == 0
        assert all(
            m.test_logs > 0 for loc, m in prof.maps.items() if loc != "singapore-hollandvillage"
        )
    assert 100 <= get_profile("tiny").expected_keyframes() <= 250
    with pytest.raises(ValueError, match="unknown simulator profile"):
        get_profile("huge")


def test_layouts_are_distinct(worlds):
    """Boston: straight grid on flat ground; One North: curving roads over hills."""

    def bend(w):  # path length over chord length, averaged over roads
        return np.mean(
            [
                arclength(r.line)[-1] / np.linalg.norm(r.line[-1] - r.line[0])
                for r in w.network.roads
            ]
        )

    def relief(w):
        g = np.stack(
            np.meshgrid(np.linspace(0, w.extent[0], 40), np.linspace(0, w.extent[1], 40)), -1
        )
        return np.ptp(w.terrain.height(g.reshape(-1, 2)))

    bos, one = worlds["boston-seaport"], worlds["singapore-onenorth"]
    assert bend(bos) == pytest.approx(1.0, abs=1e-3)
    assert bend(one) > 1.01
    assert relief(one) > 3 * relief(bos)
    assert bos.network.drive_side == 1 and one.network.drive_side == -1
    assert any(r.lanes >= 2 for r in bos.network.roads)
    # repeated styles: several buildings share one design
    designs = [b.design for b in bos.buildings.placed]
    assert len(set(designs)) < len(designs)


def test_static_scene_changes_between_dates(worlds):
    """Parked cars move, crowns grow; a cast from one pose sees a different scene."""
    w = worlds["boston-seaport"]
    first, last = w.static_mesh(0), w.static_mesh(len(w.dates) - 1)
    cars0 = first.vertices[first.faces[first.material == CAR_PAINT][:, 0]]
    cars1 = last.vertices[last.faces[last.material == CAR_PAINT][:, 0]]
    assert len(cars0) and len(cars1)
    assert len(cars0) != len(cars1) or not np.allclose(cars0, cars1)

    def crown_extent(m):
        leafy = np.isin(m.material, [FOLIAGE, *LEAVES.values()])
        v = m.vertices[np.unique(m.faces[leafy])]
        return np.ptp(v[:, 2])

    assert crown_extent(last) >= crown_extent(first)
    t = w.street.trees
    assert np.all(t["crown"] * (1 + t["growth"]) > t["crown"])
    # the same sensor pose, the two dates: some ranges differ
    slot = w.street.slots["xy"][0]
    origin = np.array([slot[0], slot[1], w.terrain.height(slot[None])[0] + 1.8])
    dirs = HDL32E(n_azimuth=360).directions()
    r0 = Raycaster(first).cast(origin, dirs, 70.0).range
    r1 = Raycaster(last).cast(origin, dirs, 70.0).range
    assert np.mean(np.abs(np.nan_to_num(r0 - r1, posinf=70, neginf=70)) > 0.05) > 0.005


def test_buildings_come_and_go():
    w = World("boston-seaport", get_profile("small").maps["boston-seaport"], 0)
    b = w.buildings
    born = [p for p in b.placed if p.born > 0]
    gone = [p for p in b.placed if p.gone <= 1]
    assert born or gone
    assert not np.array_equal(b.standing(0.0), b.standing(1.0))


def test_pose_continuity(plans):
    for loc, logs in plans.items():
        for xyz, yaw, t in _keyframes(logs):
            step = np.linalg.norm(np.diff(xyz[:, :2], axis=0), axis=1)
            assert np.all(step <= 10.0), loc
            dyaw = np.abs((np.diff(yaw) + np.pi) % (2 * np.pi) - np.pi)
            assert np.all(dyaw < 0.9), loc  # a tight lane-to-lane corner turns 0.84 rad
            dt = np.diff(t)
            assert np.all((dt > 480_000) & (dt < 520_000)), loc


def test_pose_follows_terrain(worlds, plans):
    w = worlds["singapore-onenorth"]
    s = plans["singapore-onenorth"][0].scenes[0]
    assert np.allclose(s.xyz[:, 2], w.terrain.height(s.xyz[:, :2]))
    assert np.allclose(np.linalg.norm(s.quat, axis=1), 1.0)
    # the rotation's x axis is the heading
    r = np.array([pose_matrix(p, q)[:3, 0] for p, q in zip(s.xyz, s.quat)])
    # (body roll and pitch on a slope move the projected heading by well under 0.1 degree)
    assert np.allclose(np.arctan2(r[:, 1], r[:, 0]), s.yaw, atol=1e-3)


def test_stops_both_directions_and_revisits():
    """Over a small world's drives: several keyframes in one cell, streets driven both ways,
    and later logs in cells of earlier ones."""
    w = World("boston-seaport", get_profile("small").maps["boston-seaport"], 0)
    logs = plan_drives(w)
    stops = 0
    for xyz, _, _ in _keyframes(logs):
        cells = np.floor(xyz[:, :2]).astype(int)
        stops += int(np.sum(np.all(cells[1:] == cells[:-1], axis=1)))
    assert stops >= 5
    xyz = np.concatenate([k[0] for k in _keyframes(logs)])[:, :2]
    yaw = np.concatenate([k[1] for k in _keyframes(logs)])
    near = np.linalg.norm(xyz[:, None] - xyz[None, :], axis=2) < 8.0
    opposite = np.abs((yaw[:, None] - yaw[None, :]) % (2 * np.pi) - np.pi) < 0.3
    assert np.any(near & opposite)
    seen = {tuple(c) for c in np.floor(_keyframes(logs[:1])[0][0][:, :2]).astype(int)}
    for log in logs[1:]:
        later = {tuple(c) for x, _, _ in _keyframes([log]) for c in np.floor(x[:, :2]).astype(int)}
        if later & seen:
            break
        seen |= later
    else:
        pytest.fail("no later log revisits a cell of an earlier one")


def test_test_logs_overlap_trainval_in_time(plans):
    for loc, logs in plans.items():
        tv = [l.scenes[0].t_us[0] for l in logs if l.split == "trainval"]
        te = [l.scenes[0].t_us[0] for l in logs if l.split == "test"]
        if loc == "singapore-hollandvillage":
            assert not te
        else:
            assert te and min(tv) < min(te) and max(te) < max(tv)


def test_quaternions_exact_at_every_heading():
    """Headings around 180 degrees (w near 0) come out as exactly as any other."""
    from placecell.sim.body import matrix_to_quat
    from placecell.sim.sensor import quat_to_matrix

    yaw = np.array([0.0, 1.0, np.pi - 1e-9, np.pi, -np.pi + 1e-7, -2.0])
    pitch, roll = 0.05, -0.02
    rz = np.stack([[[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]] for a in yaw])
    ry = np.array(
        [[np.cos(pitch), 0, np.sin(pitch)], [0, 1, 0], [-np.sin(pitch), 0, np.cos(pitch)]]
    )
    rx = np.array([[1, 0, 0], [0, np.cos(roll), -np.sin(roll)], [0, np.sin(roll), np.cos(roll)]])
    m = rz @ ry @ rx
    q = matrix_to_quat(m)
    assert np.all(q[:, 0] >= 0)
    assert np.allclose([quat_to_matrix(x) for x in q], m, atol=1e-12)


def test_same_seed_same_plan_other_seed_other_world():
    a = plan_drives(World("singapore-queenstown", TINY.maps["singapore-queenstown"], 3))
    b = plan_drives(World("singapore-queenstown", TINY.maps["singapore-queenstown"], 3))
    c = World("singapore-queenstown", TINY.maps["singapore-queenstown"], 4)
    assert all(
        np.array_equal(x.xyz, y.xyz) and x.description == y.description
        for la, lb in zip(a, b)
        for x, y in zip(la.scenes, lb.scenes)
    )
    assert not np.array_equal(
        c.network.nodes,
        World("singapore-queenstown", TINY.maps["singapore-queenstown"], 3).network.nodes,
    )


def test_traffic_moves_and_keeps_clear(worlds, plans):
    w = worlds["boston-seaport"]
    scene = plans["boston-seaport"][0].scenes[0]
    traffic = SceneTraffic(w, scene)
    assert traffic.agents
    m0, boxes0 = traffic.at(0)
    m1, _ = traffic.at(len(scene.key) - 1)
    assert m0.n_faces > 0
    assert m0.n_faces != m1.n_faces or not np.allclose(m0.vertices, m1.vertices)
    for k in range(0, len(scene.key), 5):
        _, boxes = traffic.at(k)
        for b in boxes:
            d = b.center[:2] - scene.xyz[k, :2]
            assert np.linalg.norm(d) > 1.0


def test_points_per_sweep_in_a_downtown_street():
    """Full resolution HDL-32E in Boston's grid: about 30-35k points, as in nuScenes."""
    w = World("boston-seaport", get_profile("small").maps["boston-seaport"], 0)
    scene = plan_drives(w)[2].scenes[1]
    caster = Raycaster(w.static_mesh(2))
    traffic = SceneTraffic(w, scene)
    counts = []
    for k in (0, 100, 200):
        ego = pose_matrix(scene.xyz[k], scene.quat[k])
        dyn, _ = traffic.at(k)
        pts = HDL32E().sweep(caster, sensor_to_map(ego), w.rng("test", k), dyn, ego)
        counts.append(len(pts))
        assert pts.dtype == np.float32 and pts.shape[1] == 5
        assert set(np.unique(pts[:, 4]).astype(int)) <= set(range(32))
    assert 27_000 <= np.mean(counts) <= 35_500, counts


@pytest.mark.slow
def test_sensor_never_boxed_in():
    """No keyframe of the small world puts the sensor inside or against an object (a trunk,
    a parked car, a pole on a crossing road): 64 horizontal rays all reach past 0.6 m."""
    ring = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    dirs = np.column_stack([np.cos(ring), np.sin(ring), np.zeros(64)])
    for loc, mp in get_profile("small").maps.items():
        w = World(loc, mp, 0)
        for log in plan_drives(w):
            caster = Raycaster(w.static_mesh(log.date_index))
            for s in log.scenes:
                for k in np.flatnonzero(s.key):
                    origin = sensor_to_map(pose_matrix(s.xyz[k], s.quat[k]))[:3, 3]
                    assert caster.cast(origin, dirs, 70.0).range.min() > 0.6, (loc, log.logfile, k)
