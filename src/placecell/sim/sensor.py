"""A Velodyne HDL-32E on the roof of a nuScenes car: beam pattern, noise, dropouts, intensity.

One sweep is one Embree call (and one more, on the rays that can reach it, for the dynamic mesh):
all 32 x ``n_azimuth`` rays leave the sensor origin at once, or, given the pose one period
earlier, each firing from its own pose (motion skew, not de-skewed); porous foliage sends the
rays that pass through it on in a few more calls.
The physics is deliberately simple but has the effects that make real sweeps hard to match:
the firing start angle jitters from sweep to sweep, ranges carry Gaussian noise, weak returns
(dark, far, grazing surfaces) are lost with a probability that grows as the returned power falls,
mirror-like surfaces (glass, paint) return only near normal incidence, retroreflective signs
saturate the intensity, and the sky returns nothing. Points come back in the sensor frame of the
real nuScenes LIDAR_TOP (x right, y forward, z up), without the points on the ego body, or
with the body's own near-field returns (``ego_body``), as real scans have them.

Example::

    >>> import numpy as np
    >>> from placecell.sim.meshes import heightfield, ASPHALT
    >>> from placecell.sim.raycast import Raycaster
    >>> rc = Raycaster(heightfield(-100.0, -100.0, 50.0, np.zeros((5, 5)), ASPHALT))
    >>> pts = HDL32E().sweep(rc, sensor_to_map(np.eye(4)), np.random.default_rng(0))
    >>> pts.shape[1], pts.dtype
    (5, dtype('float32'))
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from placecell.sim.meshes import (
    ASPHALT,
    CAR_PAINT,
    CURB,
    GLASS,
    MATERIALS,
    ROAD_MARKING,
    SIDEWALK,
    Mesh,
)
from placecell.sim.raycast import NO_MATERIAL, Dynamic, Raycaster

__all__ = [
    "HDL32E",
    "LIDAR_TOP_TRANSLATION",
    "LIDAR_TOP_ROTATION",
    "EGO_BOX",
    "sensor_to_map",
    "pose_matrix",
    "yaw_to_quat",
    "quat_to_yaw",
    "quat_to_matrix",
]

# calibrated_sensor of LIDAR_TOP in the real nuScenes logs (ego -> sensor): sensor x points to
# the right of the car, y forward, z up, i.e. about -90 deg of yaw with a small tilt.
LIDAR_TOP_TRANSLATION = (0.943713, 0.0, 1.84023)
LIDAR_TOP_ROTATION = (
    0.7077955119163518,
    -0.006492242056004365,
    0.010646214713995808,
    -0.7063073142877817,
)
# Ego body (Renault Zoe, ego origin at the rear axle on the ground): x from, x to, y from, y to,
# z from, z to, metres in the ego frame. Returns inside it are removed.
EGO_BOX = (-1.0, 3.1, -0.9, 0.9, -1.0, 2.0)


def quat_to_matrix(q: Sequence[float]) -> np.ndarray:
    """(3,3) rotation matrix of a quaternion (w, x, y, z); normalised first."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def yaw_to_quat(yaw: float) -> tuple[float, float, float, float]:
    """Quaternion (w, x, y, z) of a rotation by ``yaw`` radians about +z."""
    return (float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2)))


def quat_to_yaw(q: Sequence[float]) -> float:
    """Heading (radians) of the x axis of a rotation (w, x, y, z), projected on the xy plane."""
    w, x, y, z = q
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def pose_matrix(translation: Sequence[float], rotation_wxyz: Sequence[float]) -> np.ndarray:
    """(4,4) homogeneous transform from a nuScenes translation and rotation."""
    m = np.eye(4)
    m[:3, :3] = quat_to_matrix(rotation_wxyz)
    m[:3, 3] = np.asarray(translation, dtype=np.float64)
    return m


_SENSOR_TO_EGO = pose_matrix(LIDAR_TOP_TRANSLATION, LIDAR_TOP_ROTATION)


def sensor_to_map(ego_to_map: np.ndarray) -> np.ndarray:
    """Sensor pose in the map frame: the ego pose composed with the LIDAR_TOP calibration."""
    return np.asarray(ego_to_map, dtype=np.float64) @ _SENSOR_TO_EGO


def _material_table(field: str) -> np.ndarray:
    """Per-material-id lookup table (256,) of a Material field (0 for unknown ids and misses)."""
    table = np.zeros(256, dtype=np.float64)
    for mid, mat in MATERIALS.items():
        table[mid] = float(getattr(mat, field))
    table[NO_MATERIAL] = 0.0
    return table


_REFLECTIVITY = _material_table("reflectivity")
_SPECULAR = _material_table("specular")
_RETRO = _material_table("retroreflective").astype(bool)
_TRANSMISSION = _material_table("transmission")
# A rain-wet road turns mirror-like: a specular share and half the diffuse reflectivity.
_WET = np.zeros(256, dtype=bool)
_WET[[ASPHALT, ROAD_MARKING, SIDEWALK, CURB]] = True
WET_SPECULAR = 0.6
# Ego body boxes in the ego frame (Renault Zoe, 4.08 x 1.73 x 1.56 m, origin at the rear axle):
# (x0, x1, y0, y1, z0, z1, material). The lower body, the glasshouse and the roof.
EGO_BODY = (
    (-0.80, 3.28, -0.86, 0.86, 0.20, 1.00, CAR_PAINT),
    (0.05, 2.30, -0.74, 0.74, 1.00, 1.48, GLASS),
    (0.15, 2.15, -0.70, 0.70, 1.48, 1.56, CAR_PAINT),
)
EGO_MIN_RANGE = 0.4  # body returns are reported inside the HDL-32E's unreliable first metre


@dataclass
class HDL32E:
    """The HDL-32E as nuScenes mounted it. Rays are ordered azimuth-major (one firing of all 32
    lasers, then the next azimuth); ray ``k`` belongs to ring ``k % 32`` (ring 0 = lowest beam).

    ``dropout`` is the share of returns lost at random; ``detect_power`` the returned power
    (reflectivity x cos(incidence) / (range/50 m)^2) at which a return is detected with
    probability 1 - 1/e (weaker ones are lost more often). ``porous`` lets rays pass through
    foliage with its material's ``transmission``; ``ego_body`` reports the returns of the car's
    own body (:data:`EGO_BODY`) instead of removing everything inside ``ego_box``.
    """

    n_azimuth: int = 1080
    max_range: float = 70.0
    min_range: float = 1.0
    range_sigma: float = 0.02
    dropout: float = 0.01
    frequency_hz: float = 20.0
    detect_power: float = 0.004
    intensity_sigma: float = 0.08
    ego_box: tuple[float, float, float, float, float, float] = EGO_BOX
    porous: bool = False
    ego_body: bool = False

    n_rings = 32
    max_passes = 3  # foliage surfaces a ray may pass through before it is given up

    @property
    def period_s(self) -> float:
        """Seconds per revolution (time between sweeps)."""
        return 1.0 / self.frequency_hz

    @property
    def elevations_deg(self) -> np.ndarray:
        """(32,) beam elevations, -30.67 to +10.67 degrees in 1.33 degree steps, ring 0 lowest."""
        return np.linspace(-30.67, 10.67, self.n_rings)

    def ring_ids(self) -> np.ndarray:
        """(32*n_azimuth,) ring index of each ray of :meth:`directions`."""
        return np.tile(np.arange(self.n_rings, dtype=np.int64), self.n_azimuth)

    def directions(self, azimuth_offset: float = 0.0) -> np.ndarray:
        """(32*n_azimuth, 3) unit ray directions in the sensor frame; the head spins clockwise
        seen from above, starting ``azimuth_offset`` radians from the sensor x axis."""
        el = np.deg2rad(self.elevations_deg)
        az = azimuth_offset - 2 * np.pi * np.arange(self.n_azimuth) / self.n_azimuth
        ce = np.cos(el)[None, :]
        d = np.stack(
            [
                ce * np.cos(az)[:, None],
                ce * np.sin(az)[:, None],
                np.broadcast_to(np.sin(el)[None, :], (self.n_azimuth, self.n_rings)),
            ],
            axis=-1,
        )
        return d.reshape(-1, 3)

    def sweep(
        self,
        raycaster: Raycaster,
        sensor_to_map: np.ndarray,
        rng: np.random.Generator,
        dynamic: Mesh | None = None,
        ego_to_map: np.ndarray | None = None,
        start_pose: np.ndarray | None = None,
        wet: bool = False,
    ) -> np.ndarray:
        """One revolution from pose ``sensor_to_map`` (4,4): (N,5) float32 points in the SENSOR
        frame (x, y, z, intensity 0..255, ring 0..31). ``ego_to_map`` locates the ego body for its
        removal when the sensor is not mounted at the LIDAR_TOP calibration.

        With ``start_pose`` (the sensor pose one period earlier) each firing is cast from the
        pose at its own time and reported in its own frame, not de-skewed: the sweep ends at
        ``sensor_to_map``, as a nuScenes sweep's timestamp is the end of the rotation. ``wet``
        makes the road surfaces mirror-like (a rain-wet date)."""
        pose = np.asarray(sensor_to_map, dtype=np.float64)
        if pose.shape != (4, 4) or not np.isfinite(pose).all():
            raise ValueError(
                f"sensor_to_map must be a finite (4,4) pose matrix, got shape {pose.shape}"
            )
        rot, origin = pose[:3, :3], pose[:3, 3]
        n = self.n_rings * self.n_azimuth
        # Every random draw has a fixed size, so a seed gives the same sweep whatever is hit.
        offset = rng.uniform(0.0, 2 * np.pi / self.n_azimuth)
        u_drop, u_detect = rng.random((2, n), dtype=np.float32)
        range_noise, *intensity_noise = rng.standard_normal((3, n), dtype=np.float32)
        u_pass = rng.random((self.max_passes, n), dtype=np.float32) if self.porous else None

        dirs = self.directions(offset)
        starts = None
        if start_pose is None:
            dirs_map = np.dot(dirs, rot.T)  # BLAS: 3x faster than matmul for (N,3)x(3,3)
        else:
            rots, starts = _firing_poses(np.asarray(start_pose, dtype=np.float64), pose, self)
            # one rotation per firing, as a batched matmul (an einsum here took 9 ms a sweep)
            dirs_map = np.matmul(dirs.reshape(self.n_azimuth, -1, 3), rots.transpose(0, 2, 1))
            dirs_map = dirs_map.reshape(-1, 3)
            starts = np.repeat(starts, self.n_rings, axis=0)
        if dynamic is not None and dynamic.n_faces:
            dynamic = raycaster.prepare(dynamic, origin, self.max_range)  # once for every pass
        else:
            dynamic = None
        dirs32 = dirs_map.astype(np.float32)  # what Embree takes, converted once
        hits = raycaster.cast(origin, dirs32, self.max_range, dynamic, starts)
        rng_hit, normal, material = hits.range.astype(np.float64), hits.normal, hits.material
        if self.porous:
            self._through_foliage(
                raycaster,
                origin,
                starts,
                dirs_map,
                dirs32,
                dynamic,
                u_pass,
                rng_hit,
                normal,
                material,
            )
        body = np.full(n, np.inf)
        if self.ego_body:
            body, body_mat = _ego_body_range(dirs, self._sensor_to_ego(pose, ego_to_map))
            nearer = np.flatnonzero(body < rng_hit)
            rng_hit[nearer], material[nearer] = body[nearer], body_mat[nearer]
            normal[nearer] = -dirs32[nearer]  # the body boxes are hit face-on enough
        cos_all = -np.einsum("ij,ij->i", normal, dirs32)
        hit = np.flatnonzero(np.isfinite(rng_hit))
        r = rng_hit[hit]
        cos_inc = np.clip(cos_all[hit], 0.0, 1.0)
        mat = material[hit]
        refl, spec, retro = _REFLECTIVITY[mat], _SPECULAR[mat], _RETRO[mat]
        if wet:
            soaked = _WET[mat]
            refl = np.where(soaked, 0.5 * refl, refl)
            spec = np.where(soaked, np.maximum(spec, WET_SPECULAR), spec)
        # Diffuse (Lambertian) share plus a mirror glint that only shows near normal incidence;
        # off the glint, a mirror-like surface sends the beam away (or through glass): lost.
        glint = np.zeros_like(cos_inc)  # only mirror-like surfaces glint (spec > 0)
        shiny = spec > 0
        glint[shiny] = cos_inc[shiny] ** 100
        albedo = refl * (1 - spec) * cos_inc + spec * glint
        power = np.where(retro, 1.0, albedo) / np.maximum(r / 50.0, 0.05) ** 2
        p_detect = 1.0 - np.exp(-power / self.detect_power)
        p_lost = 1.0 - (1.0 - self.dropout) * (1.0 - spec * (1.0 - glint))
        r = r + self.range_sigma * range_noise[hit]
        on_body = np.isfinite(body[hit])
        near = np.where(on_body, EGO_MIN_RANGE, self.min_range)
        keep = (u_drop[hit] >= p_lost) & (u_detect[hit] < p_detect) & (r >= near)
        if not self.ego_body:
            pts = dirs[hit] * r[:, None]
            keep &= ~self._in_ego_box(pts, self._sensor_to_ego(pose, ego_to_map))

        falloff = 1.0 / (1.0 + (r / 80.0) ** 2)
        inten = 255.0 * (refl * (0.3 + 0.7 * cos_inc) * (1 - spec) + spec * glint) * falloff
        gain_noise, offset_noise = intensity_noise[0][hit], intensity_noise[1][hit]
        inten = inten * (1.0 + self.intensity_sigma * gain_noise) + offset_noise
        inten = np.where(retro & (cos_inc > 0.1), 255.0, inten)  # retroreflectors saturate

        out = np.empty((int(keep.sum()), 5), dtype=np.float32)
        out[:, :3] = dirs[hit[keep]] * r[keep, None]  # the kept points only
        out[:, 3] = np.clip(np.rint(inten[keep]), 0.0, 255.0)
        out[:, 4] = hit[keep] % self.n_rings
        return out

    def _through_foliage(
        self,
        raycaster: Raycaster,
        origin: np.ndarray,
        starts: np.ndarray | None,
        dirs_map: np.ndarray,
        dirs32: np.ndarray,
        dynamic: Dynamic | None,
        u_pass: np.ndarray,
        rng_hit: np.ndarray,
        normal: np.ndarray,
        material: np.ndarray,
    ) -> None:
        """Rays that hit a porous crown go on with its transmission, up to ``max_passes``
        surfaces; the arrays are updated in place with the surface each ray finally returns.
        ``dirs_map`` (float64) places the new starts; ``dirs32`` is the same, cast."""
        base = np.broadcast_to(origin, dirs_map.shape) if starts is None else starts
        through = np.arange(len(rng_hit))  # pass k tests only the rays that passed pass k - 1
        for k in range(self.max_passes):
            open_ = np.isfinite(rng_hit[through]) & (
                u_pass[k, through] < _TRANSMISSION[material[through]]
            )
            through = through[open_]
            if not len(through):
                return
            step = rng_hit[through] + 0.02
            new_start = base[through] + dirs_map[through] * step[:, None]
            left = self.max_range - step
            hits = raycaster.cast(origin, dirs32[through], self.max_range, dynamic, new_start, left)
            rng_hit[through] = step + hits.range
            normal[through] = hits.normal
            material[through] = hits.material

    def _in_ego_box(self, pts: np.ndarray, sensor_to_ego: np.ndarray) -> np.ndarray:
        ego = np.dot(pts, sensor_to_ego[:3, :3].T) + sensor_to_ego[:3, 3]
        x0, x1, y0, y1, z0, z1 = self.ego_box
        return (
            (ego[:, 0] >= x0)
            & (ego[:, 0] <= x1)
            & (ego[:, 1] >= y0)
            & (ego[:, 1] <= y1)
            & (ego[:, 2] >= z0)
            & (ego[:, 2] <= z1)
        )

    @staticmethod
    def _sensor_to_ego(sensor_to_map: np.ndarray, ego_to_map: np.ndarray | None) -> np.ndarray:
        if ego_to_map is None:
            return _SENSOR_TO_EGO
        return np.linalg.solve(np.asarray(ego_to_map, dtype=np.float64), sensor_to_map)


def _firing_poses(
    start: np.ndarray, end: np.ndarray, sensor: HDL32E
) -> tuple[np.ndarray, np.ndarray]:
    """(n_azimuth,3,3) rotations and (n_azimuth,3) origins of each firing: the pose moves
    from ``start`` to ``end`` at a constant rate over the rotation, the last firing at ``end``."""
    f = (np.arange(sensor.n_azimuth) + 1.0) / sensor.n_azimuth
    rel = Rotation.from_matrix(start[:3, :3].T @ end[:3, :3]).as_rotvec()
    rots = start[:3, :3] @ Rotation.from_rotvec(f[:, None] * rel).as_matrix()
    origins = start[:3, 3] + f[:, None] * (end[:3, 3] - start[:3, 3])
    return rots, origins


def _ego_body_range(dirs: np.ndarray, sensor_to_ego: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Range along each sensor-frame ray to the ego body's boxes (inf where none) and the
    material hit: a slab test per box in the ego frame, where the body does not move. Only
    rays pointing below the sensor (the body's top is 0.28 m under it) are tested, one
    coordinate column at a time (float32)."""
    d_all = np.dot(dirs, sensor_to_ego[:3, :3].T).astype(np.float32)
    o = sensor_to_ego[:3, 3].astype(np.float32)
    down = np.flatnonzero(d_all[:, 2] < -0.1)
    inv = []
    for axis in range(3):
        d = d_all[down, axis]
        inv.append(1.0 / np.where(np.abs(d) < 1e-9, np.float32(1e-9), d))
    best = np.full(len(down), np.inf, dtype=np.float32)
    mat = np.full(len(down), NO_MATERIAL, dtype=np.uint8)
    for x0, x1, y0, y1, z0, z1, m in EGO_BODY:
        lo = np.array([x0, y0, z0], np.float32) - o
        hi = np.array([x1, y1, z1], np.float32) - o
        near, far = None, None
        for axis in range(3):
            t0, t1 = lo[axis] * inv[axis], hi[axis] * inv[axis]
            enter, leave = np.minimum(t0, t1), np.maximum(t0, t1)
            near = enter if near is None else np.maximum(near, enter)
            far = leave if far is None else np.minimum(far, leave)
        hit = (far >= near) & (near > 0) & (near < best)
        best[hit], mat[hit] = near[hit], m
    out = np.full(len(dirs), np.inf)
    out_mat = np.full(len(dirs), NO_MATERIAL, dtype=np.uint8)
    out[down], out_mat[down] = best, mat
    return out, out_mat
