"""The street effects of the simulator: each one does what it says and can be switched off on
its own; ``clean`` is the world without them."""

from __future__ import annotations

from datetime import date

import numpy as np
import pytest

from placecell.sim.drives import plan_drives
from placecell.sim.meshes import ASPHALT, FOLIAGE, LEAVES, MATERIALS, Mesh, box, ellipsoid
from placecell.sim.profiles import get_profile
from placecell.sim.raycast import Raycaster
from placecell.sim.realism import EFFECTS, SOURCES, Realism
from placecell.sim.sensor import HDL32E, pose_matrix, sensor_to_map, yaw_to_quat
from placecell.sim.traffic import SceneTraffic
from placecell.sim.vegetation import leaf_share
from placecell.sim.world import World

TINY = get_profile("tiny")
BOS = "boston-seaport"
STREET, CLEAN = Realism.preset("street"), Realism.preset("clean")


def world(realism: Realism, location: str = BOS) -> World:
    return World(location, TINY.maps[location], 0, realism)


def only(effect: str) -> Realism:
    return Realism.preset("clean", on=[effect])


def test_presets_names_and_sources():
    assert STREET.enabled() == list(EFFECTS) and STREET.name == "street"
    assert CLEAN.enabled() == [] and CLEAN.name == "clean"
    assert Realism.preset("street", off=["vegetation"]).name == "street-without-vegetation"
    assert only("traffic").name == "clean-with-traffic"
    assert set(SOURCES) == set(EFFECTS)
    for what, params in SOURCES.values():  # every effect says what it does, with figures
        assert what and params and all(len(p) == 3 and all(p) for p in params)
    with pytest.raises(ValueError, match="unknown effect 'rain'.*vegetation"):
        Realism.preset("street", off=["rain"])
    with pytest.raises(ValueError, match="unknown realism 'dirty'"):
        Realism.preset("dirty")


def _lane_offsets(w: World) -> np.ndarray:
    """Distance of every keyframe from the nearest road centre line."""
    tree = w._centre_index[0]
    xy = np.vstack([s.xyz[s.key, :2] for log in plan_drives(w) for s in log.scenes])
    return tree.query(xy)[0]


def test_revisits_use_arterials_and_their_outer_lanes():
    """Drives plan without ray casting, so the small Boston map is cheap: with the effect the
    car spends much of its time on the multi-lane roads, in either lane."""
    small = get_profile("small").maps[BOS]
    shares = []
    for realism in (CLEAN, only("revisits")):
        w = World(BOS, small, 0, realism)
        d = _lane_offsets(w)
        shares.append(float(np.mean(d > w.network.lane_width)))  # keyframes in an outer lane
    assert shares[0] < 0.02 and shares[1] > 0.05, shares


def _roll_pitch(quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    w, x, y, z = quat.T
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1, 1))
    return roll, pitch


def test_pitch_and_roll_from_crossfall_and_braking():
    """Same drives with and without the effect: the body rolls 2 % towards the kerb (Boston
    drives on the right, so to the right) and pitches nose down when braking."""
    small = get_profile("small").maps[BOS]
    base = [s for log in plan_drives(World(BOS, small, 0, CLEAN)) for s in log.scenes]
    tilted = [
        s for log in plan_drives(World(BOS, small, 0, only("pitch_roll"))) for s in log.scenes
    ]
    roll = np.concatenate(
        [_roll_pitch(b.quat)[0] - _roll_pitch(a.quat)[0] for a, b in zip(base, tilted)]
    )
    assert np.median(roll) == pytest.approx(np.arctan(0.02), abs=0.004)
    for a, b in zip(base, tilted):
        accel = np.gradient(a.speed) * 20
        k = int(np.argmin(accel))
        if accel[k] < -1.0:
            pitch = _roll_pitch(b.quat[k : k + 1])[1][0] - _roll_pitch(a.quat[k : k + 1])[1][0]
            assert pitch > 0.2 * np.deg2rad(2.0) * (-accel[k] / 9.81)
            return
    pytest.fail("no scene brakes harder than 1 m/s^2")


def test_parked_cars_redrawn_and_annotated():
    w = world(only("parked_cars"))
    days = [w.static_boxes(d) for d in range(2)]
    assert all(b and all(x.attribute == "vehicle.parked" for x in b) for b in days)
    assert {x.category for x in days[0]} <= {"vehicle.car", "vehicle.truck"}
    slots = len(w.street.slots["xy"])
    for boxes in days:
        assert 0.5 * slots <= len(boxes) <= 0.95 * slots
    assert {b.agent for b in days[0]} != {b.agent for b in days[1]}
    assert world(CLEAN).static_boxes(0) == []


def test_works_and_furniture_come_and_go():
    w = world(Realism.preset("clean", on=["construction", "furniture"]))
    cats = [{b.category for b in w.static_boxes(d)} for d in range(len(w.dates))]
    assert any("movable_object.pushable_pullable" in c for c in cats)
    spans = [(start, end) for *_, start, end in w.works.zones]
    assert spans and any(end < w.span_days for _, end in spans)  # some zones close again
    bins = [{b.agent for b in w.static_boxes(d)} for d in range(2)]
    assert bins[0] != bins[1]
    cones = world(only("construction"))
    day = next(d for d in range(len(cones.dates)) if cones.static_boxes(d))
    assert {b.category for b in cones.static_boxes(day)} <= {
        "movable_object.trafficcone",
        "movable_object.barrier",
    }


def test_leaf_season_and_porous_crowns():
    assert leaf_share(BOS, date(2018, 1, 15)) < 0.05
    assert leaf_share(BOS, date(2018, 7, 1)) == 1.0
    assert leaf_share("singapore-onenorth", date(2018, 1, 15)) == 1.0
    w = world(only("vegetation"))
    mats = np.unique(w.static_mesh(0).material)
    assert set(LEAVES.values()) & set(mats.tolist()) and FOLIAGE not in mats
    assert FOLIAGE in np.unique(world(CLEAN).static_mesh(0).material)


def _crown_before_wall() -> Raycaster:
    crown = ellipsoid((8.0, 0.0, 2.0), (2.0, 2.0, 2.0), LEAVES[0.25], rings=8, segments=16)
    wall = box((20.0, 0.0), 0.0, (0.5, 30.0, 8.0), 0.0, ASPHALT)
    return Raycaster(Mesh.merge([crown, wall]))


def _level(x: float = 0.0, yaw: float = 0.0) -> np.ndarray:
    return sensor_to_map(pose_matrix((x, 0.0, 0.2), yaw_to_quat(yaw)))


def test_porous_crowns_let_some_rays_through():
    rc = _crown_before_wall()
    ranges = []
    for porous in (False, True):
        pts = HDL32E(porous=porous).sweep(rc, _level(), np.random.default_rng(0))
        r = np.linalg.norm(pts[:, :3], axis=1)
        ranges.append(r)
    behind = [int(np.sum(r > 18.0)) for r in ranges]
    assert behind[1] > behind[0]  # how many: test_a_crown_passes_its_transmission
    assert 0.2 < MATERIALS[LEAVES[0.25]].transmission ** 2 < 0.3


def test_motion_distortion_skews_a_moving_sweep():
    """Half a metre driven along +x during the sweep, walls ahead and behind: the head spins
    clockwise from the car's right, so the rays behind fire a quarter into the sweep (the wall
    looks 0.375 m nearer than from the final pose) and those ahead three quarters in (0.125 m
    further); points are not de-skewed."""
    walls = Mesh.merge([box((x, 0.0), -1.0, (0.5, 60.0, 8.0), 0.0, ASPHALT) for x in (-30.0, 30.0)])
    rc = Raycaster(walls)
    end, start = _level(0.0), _level(-0.5)
    still = HDL32E().sweep(rc, end, np.random.default_rng(1))
    moving = HDL32E().sweep(rc, end, np.random.default_rng(1), start_pose=start)
    for sign, shift in ((1.0, 0.125), (-1.0, -0.375)):
        seen = [_wall_distance(p, sign) for p in (still, moving)]
        assert np.mean(seen[1]) - np.mean(seen[0]) == pytest.approx(shift, abs=0.04)


def _wall_distance(pts: np.ndarray, sign: float) -> np.ndarray:
    """Distance along the car's axis (sensor y) of the points on the wall ahead (+1) or
    behind (-1), near the axis."""
    fwd = sign * pts[:, 1]
    return fwd[(fwd > 25.0) & (np.abs(pts[:, 0]) < 3.0)]


def test_ego_body_returns_in_the_near_field():
    ground = Raycaster(box((0.0, 0.0), -1.0, (200.0, 200.0, 1.0), 0.0, ASPHALT))
    ego = pose_matrix((0.0, 0.0, 0.0), yaw_to_quat(0.3))
    near = []
    for body in (False, True):
        pts = HDL32E(ego_body=body).sweep(
            ground, sensor_to_map(ego), np.random.default_rng(2), ego_to_map=ego
        )
        near.append(int(np.sum(np.linalg.norm(pts[:, :3], axis=1) < 1.0)))
    assert near[0] == 0 and near[1] > 100


def test_wet_road_loses_far_grazing_returns():
    ground = Raycaster(box((0.0, 0.0), -1.0, (200.0, 200.0, 1.0), 0.0, ASPHALT))
    pose = _level()
    dry = HDL32E().sweep(ground, pose, np.random.default_rng(3))
    wet = HDL32E().sweep(ground, pose, np.random.default_rng(3), wet=True)
    assert len(wet) < 0.9 * len(dry)


def test_aliasing_repeats_designs():
    assert len(world(only("aliasing")).buildings.designs) < len(world(CLEAN).buildings.designs)


def test_traffic_at_nuscenes_density_with_cyclists_and_escorts():
    counts = {}
    for name, realism in (("clean", CLEAN), ("traffic", only("traffic"))):
        w = world(realism)
        scenes = [s for log in plan_drives(w) for s in log.scenes]
        boxes = [
            b
            for s in scenes
            for k in np.flatnonzero(s.key)[:2]
            for b in SceneTraffic(w, s).at(k)[1]
        ]
        counts[name] = (len(boxes) / (2 * len(scenes)), {b.category for b in boxes})
    assert counts["traffic"][0] > 2 * counts["clean"][0]
    w = world(only("traffic"))
    kinds = {a.kind for s in plan_drives(w)[0].scenes for a in SceneTraffic(w, s).agents}
    assert "cyclist" in kinds and kinds & {"bus", "truck"}


def test_simulate_command_lists_and_checks_effects(tmp_path):
    from typer.testing import CliRunner

    from placecell.cli import app
    from placecell.sim.simulate import read_marker

    listed = CliRunner().invoke(app, ["simulate", "--list-effects"])
    assert (
        listed.exit_code == 0
        and "Heisler" in listed.output
        and "motion_distortion" in listed.output
    )
    bad = CliRunner().invoke(
        app, ["simulate", "-p", "tiny", "-o", str(tmp_path / "w"), "--without", "rain"]
    )
    assert bad.exit_code != 0 and "unknown effect 'rain'" in bad.output
    assert not (tmp_path / "w").exists()  # nothing written for a bad request
    micro = [
        "simulate",
        "-p",
        "tiny",
        "-o",
        str(tmp_path / "c"),
        "--realism",
        "clean",
        "--with",
        "traffic",
    ]
    assert CliRunner().invoke(app, micro).exit_code == 0
    marker = read_marker(tmp_path / "c")
    assert marker["effects"] == ["traffic"] and marker["realism"] == "clean-with-traffic"
    again = CliRunner().invoke(app, ["simulate", "-p", "tiny", "-o", str(tmp_path / "c")])
    assert again.exit_code != 0 and "clean-with-traffic" in str(again.exception)  # not ours


def test_the_revisit_parameters_reach_the_drive_plans():
    """``bench/bench_revisits.py`` sweeps these two module constants; a sweep that did not
    reach the plans would measure the calibrated world over and over."""
    from unittest import mock

    from placecell.sim import drives

    def lanes_and_headings(logs) -> np.ndarray:
        return np.concatenate([np.r_[s.xyz[:, :2].ravel(), s.yaw] for g in logs for s in g.scenes])

    small = get_profile("small")  # the tiny world has too few dates to revisit anything

    def plans():
        return lanes_and_headings(plan_drives(World(BOS, small.maps[BOS], 0, STREET)))

    base = plans()
    with (
        mock.patch.object(drives, "REVISIT_SAME_LANE", 0.0),
        mock.patch.object(drives, "REVISIT_REVERSE", 2.0),
    ):
        moved = plans()
    assert base.shape != moved.shape or not np.allclose(base, moved)
    assert np.array_equal(base, plans())  # the patch is undone


def _share_through(obj: Mesh) -> float:
    """The share of the rays stopped by ``obj`` without porosity that pass it with porosity,
    measured against a wall 20 m out (returns nearer than 14 m are ``obj``'s)."""
    wall = box((20.0, 0.0), 0.0, (0.5, 30.0, 8.0), 0.0, ASPHALT)
    rc = Raycaster(Mesh.merge([obj, wall]))
    near = []
    for porous in (False, True):
        pts = HDL32E(porous=porous).sweep(rc, _level(), np.random.default_rng(0))
        near.append(int(np.sum(np.linalg.norm(pts[:, :3], axis=1) < 14.0)))
    assert near[0] > 1000, near
    return 1 - near[1] / near[0]


def test_a_crown_passes_its_transmission():
    """A crown of transmission T stops 1 - T of the rays that reach it: each of its two faces
    passes sqrt(T), and a ray stopped on one face stays stopped (it is not drawn again)."""
    for t, mid in LEAVES.items():
        crown = ellipsoid((8.0, 0.0, 2.0), (2.0, 2.0, 2.0), mid, rings=8, segments=16)
        assert abs(_share_through(crown) - t) < 0.05, t


def test_scaffold_netting_lets_half_the_rays_through():
    """A netting sheet before a wall: with porosity about NETTING_PASS of the rays that hit it
    without porosity go on to the wall."""
    from placecell.sim.meshes import NETTING, NETTING_PASS

    net = box((8.0, 0.0), 0.0, (0.03, 30.0, 8.0), 0.0, NETTING)
    assert abs(_share_through(net) - NETTING_PASS) < 0.1


def test_scaffolds_come_and_go_with_the_works():
    """A scaffold is up on its own dates over a standing building, with the works effect only;
    the episodes cover about SCAFFOLD_SHARE of the buildings on a date."""
    from unittest import mock

    from placecell.sim import works as works_module
    from placecell.sim.meshes import NETTING

    small = get_profile("small").maps[BOS]
    with mock.patch.object(works_module, "SCAFFOLD_SHARE", 0.5):
        w = World(BOS, small, 0, STREET)
        frac = np.linspace(0.0, 1.0, 5)
        days = frac * (w.span_days - 1.0)
        standing = [w.buildings.standing(f) for f in frac]
        up = [
            sum(1 for i, s, e in w.works.scaffolds if s <= d < e and standing[k][i])
            for k, d in enumerate(days)
        ]
        assert 0.3 < np.mean(up) / len(w.buildings.placed) < 0.7, up
        k = int(np.argmax(up))
        mesh, _ = w.works.on(float(days[k]), w.rng("furniture", 0), furniture=False)
        assert NETTING in np.unique(mesh.material)
        off, _ = w.works.on(float(days[k]), w.rng("furniture", 0), False, False)
        assert off.n_faces == 0
