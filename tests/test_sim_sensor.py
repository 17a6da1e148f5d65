"""The simulated HDL-32E against analytic geometry, with real Embree ray casting (no mocks)."""

from __future__ import annotations

import numpy as np
import pytest

from placecell.sim.meshes import (
    ASPHALT,
    BRICK,
    CAR_PAINT,
    CONCRETE,
    FOLIAGE,
    GLASS,
    GRASS,
    METAL,
    SIGN,
    Mesh,
    box,
    cylinder,
    ellipsoid,
    heightfield,
    polygon_area,
    prism,
    triangulate_polygon,
)
from placecell.sim.raycast import NO_MATERIAL, Raycaster
from placecell.sim.sensor import (
    HDL32E,
    LIDAR_TOP_ROTATION,
    LIDAR_TOP_TRANSLATION,
    pose_matrix,
    quat_to_matrix,
    quat_to_yaw,
    sensor_to_map,
    yaw_to_quat,
)

H = 1.84023  # sensor height above flat ground with the LIDAR_TOP calibration


def ground(x0: float = 0.0, y0: float = 0.0, half: float = 200.0, z: float = 0.0) -> Mesh:
    return heightfield(x0 - half, y0 - half, 20.0, np.full((21, 21), z), ASPHALT)


def street(seed: int = 0) -> Mesh:
    """A straight street along x: asphalt, two rows of brick blocks 9-11 m from the centre line."""
    rng = np.random.default_rng(seed)
    parts = [ground()]
    for side in (-1, 1):
        x = -150.0
        while x < 150.0:
            length, height, setback = rng.uniform(12, 30), rng.uniform(10, 25), rng.uniform(9, 11)
            centre = (x + length / 2, side * (setback + 6))
            parts.append(box(centre, 0.0, (length, 12, height), 0.0, BRICK))
            x += length + rng.uniform(0.5, 3.0)
    return Mesh.merge(parts)


def level_pose(x: float = 0.0, y: float = 0.0, z: float = H) -> np.ndarray:
    """Sensor pose with the sensor axes along the map axes (no tilt)."""
    m = np.eye(4)
    m[:3, 3] = (x, y, z)
    return m


def elevation_deg(points: np.ndarray) -> np.ndarray:
    p = points.astype(np.float64)
    return np.rad2deg(np.arctan2(p[:, 2], np.hypot(p[:, 0], p[:, 1])))


# --- mesh primitives ---------------------------------------------------------------------------

L_SHAPE = [(0, 0), (10, 0), (10, 4), (4, 4), (4, 8), (0, 8)]
U_SHAPE = [(0, 0), (12, 0), (12, 9), (8, 9), (8, 3), (4, 3), (4, 9), (0, 9)]


@pytest.mark.parametrize(
    "poly",
    [
        L_SHAPE,
        L_SHAPE[::-1],
        U_SHAPE,
        U_SHAPE[::-1],
        [(0, 0), (5, 0), (10, 0), (10, 5), (5, 5), (0, 5)],
    ],
)
def test_roof_triangulation_covers_polygon(poly):
    p = np.asarray(poly, dtype=np.float64)
    ccw = p if polygon_area(p) > 0 else p[::-1]
    tris = triangulate_polygon(ccw)
    e1, e2 = ccw[tris[:, 1]] - ccw[tris[:, 0]], ccw[tris[:, 2]] - ccw[tris[:, 0]]
    areas = 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    assert min(areas) > 0  # all counter-clockwise, none degenerate
    assert sum(areas) == pytest.approx(abs(polygon_area(p)), rel=1e-12)
    m = prism(poly, 2.0, 5.0, BRICK, CONCRETE)
    roof = m.face_normals()[:, 2] > 0.5
    assert m.face_areas()[roof].sum() == pytest.approx(abs(polygon_area(p)))
    assert set(m.material[roof]) == {CONCRETE}


def test_degenerate_footprints_are_rejected():
    bow_tie = [(0, 0), (1, 1), (1, 0), (0, 1)]
    for bad in ([(0, 0), (0, 0), (0, 0)], [(0, 0), (1, 0), (2, 0)], bow_tie):
        with pytest.raises(ValueError, match="footprint"):
            prism(bad, 0, 1, BRICK)


def volume(mesh: Mesh) -> float:
    """Enclosed volume by the divergence theorem (positive when normals point out)."""
    v = mesh.vertices[mesh.faces]
    return float(np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6)


@pytest.mark.parametrize(
    "mesh",
    [
        box((3, 4), 1.0, (4, 2, 3), 0.7, BRICK),
        prism(U_SHAPE, 0, 6, BRICK),
        cylinder((1, 1), 0, 0.2, 5, METAL),
        ellipsoid((0, 0, 6), (2, 2.5, 3), FOLIAGE),
    ],
    ids=["box", "prism", "cylinder", "ellipsoid"],
)
def test_primitives_are_closed_and_outward(mesh):
    edges = np.concatenate([mesh.faces[:, [0, 1]], mesh.faces[:, [1, 2]], mesh.faces[:, [2, 0]]])
    directed = set(map(tuple, edges.tolist()))
    assert len(directed) == len(edges)  # no edge used twice in the same direction
    assert all((b, a) in directed for a, b in directed)  # every edge has its twin: watertight
    assert volume(mesh) > 0  # normals point out


def test_box_volume_and_heightfield_materials():
    assert volume(box((7, -2), 1, (4, 2, 3), 0.3, BRICK)) == pytest.approx(24.0)
    assert volume(prism(L_SHAPE, 0, 2, BRICK)) == pytest.approx(112.0)
    mats = np.array([[GRASS, ASPHALT, GRASS]], dtype=np.uint8)
    hf = heightfield(0, 0, 1.0, np.zeros((2, 4)), mats)
    assert hf.n_faces == 6 and list(hf.material) == [GRASS, GRASS, ASPHALT, ASPHALT, GRASS, GRASS]
    assert (hf.face_normals()[:, 2] > 0.99).all()
    with pytest.raises(ValueError, match="material"):
        heightfield(0, 0, 1.0, np.zeros((2, 4)), np.zeros((2, 2), np.uint8))


def test_merge_and_translate():
    a, b = box((0, 0), 0, (1, 1, 1), 0, BRICK), cylinder((5, 0), 0, 0.3, 2, METAL, segments=6)
    m = Mesh.merge([a, Mesh.empty(), b]).translated(10, 0, 1)
    assert m.n_faces == a.n_faces + b.n_faces
    assert len(m.vertices) == len(a.vertices) + len(b.vertices)
    assert np.allclose(m.vertices[m.faces[a.n_faces :]] - [10, 0, 1], b.vertices[b.faces])
    assert Mesh.merge([]).n_faces == 0
    with pytest.raises(ValueError, match="material"):
        Mesh(a.vertices, a.faces, a.material[:-1])


# --- ray casting -------------------------------------------------------------------------------


def test_cast_ground_and_wall_analytic():
    wall = box((15.0, 0.0), 0.0, (2.0, 40.0, 10.0), 0.0, CONCRETE)  # near face at x = 14
    rc = Raycaster(Mesh.merge([ground(), wall]))
    el = np.deg2rad(np.array([-20.0, -5.0, 0.0, 10.0, 30.0]))
    az = np.deg2rad(np.array([180.0, 90.0, 10.0, -20.0, 0.0]))
    d = np.column_stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    hits = rc.cast(np.array([0.0, 0.0, 2.0]), d, 70.0)
    expected = [
        2.0 / np.sin(np.deg2rad(20)),
        2.0 / np.sin(np.deg2rad(5)),
        14.0 / np.cos(az[2]),
        14.0 / (np.cos(el[3]) * np.cos(az[3])),
        np.inf,
    ]
    assert np.allclose(hits.range[:4], expected[:4], atol=1e-4)
    assert hits.range[4] == np.inf and hits.material[4] == NO_MATERIAL  # sky
    assert list(hits.material[:4]) == [ASPHALT, ASPHALT, CONCRETE, CONCRETE]
    assert np.allclose(hits.normal[:2], [0, 0, 1], atol=1e-6)
    assert np.allclose(hits.normal[2:4], [-1, 0, 0], atol=1e-6)  # unit, facing the ray


def test_max_range_and_apron():
    rc = Raycaster(box((50.0, 0.0), 0.0, (2.0, 40.0, 10.0), 0.0, CONCRETE), apron=80.0)
    d = np.array([[1.0, 0.0, 0.0]])
    assert rc.cast(np.array([0.0, 0.0, 2.0]), d, 48.0).range[0] == np.inf
    assert rc.cast(np.array([0.0, 0.0, 2.0]), d, 50.0).range[0] == pytest.approx(49.0, abs=1e-4)
    with pytest.raises(ValueError, match="apron"):
        rc.cast(np.zeros(3), d, 90.0)


def test_tiles_see_across_their_border():
    wall = box((60.0, 0.0), 0.0, (2.0, 40.0, 10.0), 0.0, CONCRETE)  # face at x = 59, next tile
    rc = Raycaster(wall, tile_size=50.0, apron=80.0)
    d = np.array([[1.0, 0.0, 0.0]])
    for x in (1.0, 25.0, 49.9, 50.1):
        hit = rc.cast(np.array([x, 0.0, 2.0]), d, 70.0)
        assert hit.range[0] == pytest.approx(59.0 - x, abs=1e-4)
    assert rc.tiles_built == 2


@pytest.mark.parametrize("offset", [(5000.0, 0.0), (-3000.0, 4000.0)])
def test_float32_precision_far_from_origin(offset):
    scene = street(1)
    d = HDL32E(n_azimuth=360).directions(0.123)
    origin = np.array([40.3, 1.2, H])
    near = Raycaster(scene).cast(origin, d, 70.0)
    shift = np.array([*offset, 0.0])
    far = Raycaster(scene.translated(*shift)).cast(origin + shift, d, 70.0)
    assert near.hit.sum() > 0.8 * len(d)
    assert np.array_equal(near.hit, far.hit)
    assert np.abs(near.range[near.hit] - far.range[far.hit]).max() < 1e-3
    # Full sweeps with the same seed agree to well under a millimetre too.
    ego = np.eye(4)
    ego[:3, 3] = (40.3, 1.2, 0.0)
    s = HDL32E(n_azimuth=360)
    a = s.sweep(Raycaster(scene), sensor_to_map(ego), np.random.default_rng(5))
    ego[:3, 3] += shift
    b = s.sweep(Raycaster(scene.translated(*shift)), sensor_to_map(ego), np.random.default_rng(5))
    assert a.shape == b.shape and np.abs(a[:, :3] - b[:, :3]).max() < 1e-3


def test_dynamic_mesh_occludes_static():
    static = box((20.0, 0.0), 0.0, (2.0, 40.0, 10.0), 0.0, CONCRETE)  # face at x = 19
    car = box((10.0, 0.0), 0.0, (2.0, 2.0, 1.5), 0.0, CAR_PAINT)  # face at x = 9
    behind = box((30.0, 0.0), 0.0, (2.0, 2.0, 1.5), 0.0, CAR_PAINT)  # hidden by the wall
    rc = Raycaster(static)
    d = np.array([[1.0, 0.0, 0.0], [1.0, 0.3, 0.0], [0.0, 1.0, 0.0]])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = np.array([0.0, 0.0, 1.0])
    h = rc.cast(o, d, 70.0, dynamic=car)
    assert h.range[0] == pytest.approx(9.0, abs=1e-4) and h.material[0] == CAR_PAINT
    assert h.range[1] == pytest.approx(19.0 / d[1, 0], abs=1e-4) and h.material[1] == CONCRETE
    assert h.range[2] == np.inf
    h = rc.cast(o, d, 70.0, dynamic=behind)
    assert h.range[0] == pytest.approx(19.0, abs=1e-4) and h.material[0] == CONCRETE
    assert rc.cast(o, d, 70.0, dynamic=Mesh.empty()).range[0] == pytest.approx(19.0, abs=1e-4)


def test_dynamic_culling_misses_no_hit():
    """Casting only the rays the angular cull keeps equals casting into one merged scene."""
    rng = np.random.default_rng(3)
    parts = []
    for _ in range(60):
        x, y = rng.uniform(-60, 60), rng.uniform(-12, 12)
        parts.append(box((x, y), 0.3, (4.4, 1.8, 1.2), rng.uniform(-np.pi, np.pi), CAR_PAINT))
        parts.append(cylinder((rng.uniform(-30, 30), rng.uniform(-3, 3)), 0.0, 0.25, 1.8, GRASS, 8))
    parts.append(box((0.5, 0.0), 3.5, (12.0, 2.5, 0.5), 0.0, METAL))  # a bridge right above
    parts.append(box((-2.0, 1.5), 0.0, (0.6, 0.6, 5.0), 0.0, METAL))  # a post 2 m away
    dynamic = Mesh.merge(parts)
    static = street(2)
    d = HDL32E(n_azimuth=720).directions(0.01)
    o = np.array([0.3, -0.2, H])
    got = Raycaster(static).cast(o, d, 70.0, dynamic=dynamic)
    want = Raycaster(Mesh.merge([static, dynamic])).cast(o, d, 70.0)
    assert np.array_equal(got.hit, want.hit)
    err = np.abs(got.range[got.hit] - want.range[want.hit])  # float32 rounding only
    assert err.max() < 1e-3 and np.median(err) < 1e-5
    assert (got.material[got.hit] == CAR_PAINT).sum() > 1000
    g, w = got.material[got.hit], want.material[want.hit]
    assert (g == w).mean() > 0.999  # the rest: ties where two faces meet


# --- the sensor --------------------------------------------------------------------------------


def test_beam_pattern():
    s = HDL32E()
    el = s.elevations_deg
    assert el.shape == (32,) and el[0] == pytest.approx(-30.67) and el[-1] == pytest.approx(10.67)
    assert np.allclose(np.diff(el), 1.3335, atol=1e-3)
    d = s.directions()
    assert d.shape == (32 * 1080, 3) and np.allclose(np.linalg.norm(d, axis=1), 1.0)
    assert np.allclose(np.rad2deg(np.arcsin(d[:, 2])), el[s.ring_ids()])


def test_elevations_of_returned_points_match_their_ring():
    ego = np.eye(4)
    ego[:3, 3] = (50.0, 0.0, 0.0)
    pts = HDL32E().sweep(Raycaster(street()), sensor_to_map(ego), np.random.default_rng(0))
    ring = pts[:, 4].astype(int)
    assert np.array_equal(pts[:, 4], ring) and set(ring) == set(range(32))
    assert np.abs(elevation_deg(pts) - HDL32E().elevations_deg[ring]).max() < 1e-3


def test_flat_ground_ring_ranges_and_empty_sky():
    s = HDL32E()
    pts = s.sweep(Raycaster(ground()), level_pose(), np.random.default_rng(1))
    ring = pts[:, 4].astype(int)
    el = s.elevations_deg
    horizontal = np.hypot(pts[:, 0], pts[:, 1])
    expected = H / np.tan(np.deg2rad(-el[ring]))
    # The noise acts along the ray: its horizontal share is sigma * cos(elevation).
    err = (horizontal - expected) / np.cos(np.deg2rad(el[ring]))
    assert np.abs(err).max() < 6 * s.range_sigma
    assert abs(err.mean()) < 0.003 and err.std() == pytest.approx(s.range_sigma, rel=0.1)
    assert np.abs(pts[:, 2] + H).max() < 6 * s.range_sigma
    reach = H / np.sin(np.deg2rad(-el[el < 0])) <= s.max_range
    assert set(ring) == set(np.flatnonzero(el < 0)[reach])  # nothing from the sky or beyond 70 m
    near = np.bincount(ring, minlength=32)[:10]
    assert near.min() > 0.95 * s.n_azimuth  # near ground returns almost always
    nothing = HDL32E().sweep(Raycaster(Mesh.empty()), level_pose(), np.random.default_rng(1))
    assert nothing.shape == (0, 5)


def test_street_sweep_size_dtype_and_intensity():
    ego = np.eye(4)
    ego[:3, 3] = (50.0, 0.0, 0.0)
    pts = HDL32E().sweep(Raycaster(street()), sensor_to_map(ego), np.random.default_rng(2))
    assert pts.dtype == np.float32 and pts.ndim == 2 and pts.shape[1] == 5
    assert 30_000 <= len(pts) <= 35_000
    assert pts[:, 3].min() >= 0 and pts[:, 3].max() <= 255
    assert np.array_equal(pts[:, 3], np.rint(pts[:, 3]))
    assert pts[:, 4].min() == 0 and pts[:, 4].max() == 31
    r = np.linalg.norm(pts[:, :3], axis=1)
    assert r.min() >= 1.0 and r.max() <= 70.0 + 0.2


def test_intensity_follows_material():
    scene = Mesh.merge(
        [
            ground(),
            box((8.0, 0.0), 0.0, (0.2, 3.0, 4.0), 0.0, SIGN),
            box((9.0, 8.0), 0.0, (6.0, 0.2, 4.0), 0.0, BRICK),  # seen obliquely
            box((9.0, -8.0), 0.0, (6.0, 0.2, 4.0), 0.0, GLASS),
        ]
    )
    s = HDL32E()
    pts = s.sweep(Raycaster(scene), level_pose(), np.random.default_rng(3))
    x, y, z = pts[:, 0], pts[:, 1], pts[:, 2]
    sign = pts[(np.abs(x - 7.9) < 0.1) & (np.abs(y) < 1.4) & (z > 0.2 - H) & (z < 3.8 - H)]  # front
    brick = pts[(np.abs(y - 7.9) < 0.1) & (np.abs(x - 9.0) < 2.9)]
    asphalt = pts[np.abs(pts[:, 2] + H) < 0.1]
    assert len(sign) > 50 and (sign[:, 3] == 255).all()  # retroreflective: saturated
    assert np.median(asphalt[:, 3]) < np.median(brick[:, 3]) < 255
    # Glass returns far fewer points than brick at the same place and angle.
    glass = pts[(np.abs(y + 7.9) < 0.1) & (np.abs(x - 9.0) < 2.9)]
    assert len(glass) < 0.5 * len(brick)


def test_ego_body_removed():
    s = HDL32E(min_range=0.1)
    body = box((1.05, 0.0), 0.0, (4.0, 1.7, 1.5), 0.0, CAR_PAINT)  # the ego car itself
    rc = Raycaster(ground())
    ego = np.eye(4)

    def inside(pts: np.ndarray) -> int:
        rot = quat_to_matrix(LIDAR_TOP_ROTATION)
        e = pts[:, :3].astype(np.float64) @ rot.T + LIDAR_TOP_TRANSLATION
        x0, x1, y0, y1, z0, z1 = s.ego_box
        return int(
            (
                (e[:, 0] >= x0)
                & (e[:, 0] <= x1)
                & (e[:, 1] >= y0)
                & (e[:, 1] <= y1)
                & (e[:, 2] >= z0)
                & (e[:, 2] <= z1)
            ).sum()
        )

    kept = HDL32E(min_range=0.1, ego_box=(0, 0, 0, 0, 0, 0)).sweep(
        rc, sensor_to_map(ego), np.random.default_rng(4), dynamic=body
    )
    assert inside(kept) > 1000  # the body is really hit ...
    pts = s.sweep(rc, sensor_to_map(ego), np.random.default_rng(4), dynamic=body, ego_to_map=ego)
    assert inside(pts) == 0 and len(pts) > 10_000  # ... and removed


def test_deterministic_and_jittered():
    rc, pose = Raycaster(street()), sensor_to_map(pose_matrix((50, 0, 0), yaw_to_quat(0.2)))
    s = HDL32E(n_azimuth=540)
    a = s.sweep(rc, pose, np.random.default_rng(7))
    b = s.sweep(rc, pose, np.random.default_rng(7))
    c = s.sweep(rc, pose, np.random.default_rng(8))
    assert np.array_equal(a, b)
    az_a = np.arctan2(a[a[:, 4] == 5, 1], a[a[:, 4] == 5, 0])
    az_c = np.arctan2(c[c[:, 4] == 5, 1], c[c[:, 4] == 5, 0])
    assert not np.isin(np.round(az_a, 5), np.round(az_c, 5)).any()  # firing start angle differs


def test_calibration_and_quaternions():
    r = quat_to_matrix(LIDAR_TOP_ROTATION)
    assert np.dot(r @ [0, 1, 0], [1, 0, 0]) > 0.999  # sensor y looks forward
    assert np.dot(r @ [1, 0, 0], [0, -1, 0]) > 0.999  # sensor x looks right
    assert np.allclose(r @ r.T, np.eye(3))
    yaw = 2.5
    assert np.allclose(
        quat_to_matrix(yaw_to_quat(yaw))[:2, :2],
        [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]],
    )
    assert quat_to_yaw(yaw_to_quat(yaw)) == pytest.approx(yaw)
    ego = pose_matrix((100.0, 200.0, 0.0), yaw_to_quat(np.pi / 2))
    s2m = sensor_to_map(ego)
    tx, _, tz = LIDAR_TOP_TRANSLATION
    assert np.allclose(s2m[:3, 3], [100.0, 200.0 + tx, tz])  # the car faces +y
