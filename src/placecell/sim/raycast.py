"""Ray casting against a static world mesh plus a per-sweep dynamic mesh, with Embree (embreex).

Why tiles: Embree works in float32, and map coordinates are kilometres from the map origin, where
float32 steps are ~0.5 mm and intersection arithmetic loses more. So the static mesh is cut into
square tiles of ``tile_size`` metres; each tile's Embree scene holds every triangle whose bounding
box reaches within ``apron`` metres of the tile, stored relative to the tile centre. A sensor
inside a tile casts in that tile's frame: every coordinate Embree sees is at most
``tile_size/sqrt(2) + apron`` metres from its origin, so ranges are exact to ~1e-5 m anywhere on
the map (a few 1e-4 m at grazing incidence), and a ray of length <= ``apron`` cannot leave the
triangles the tile holds. (This assumes triangles much smaller than kilometres: a huge triangle's
far vertices would be far from every tile origin.) Tiles are built lazily and kept in a small LRU
cache (a drive stays in a handful of tiles).
The dynamic mesh (other cars, pedestrians for one sweep) is small and moves every sweep, so it
gets its own scene per call, built exactly sensor-centred, cast only with the rays that can reach
it (:meth:`Dynamic.candidates`); the nearer hit wins.

Example::

    >>> import numpy as np
    >>> from placecell.sim.meshes import heightfield, ASPHALT
    >>> ground = heightfield(4990.0, -10.0, 10.0, np.zeros((3, 3)), ASPHALT)
    >>> rc = Raycaster(ground)
    >>> hits = rc.cast(np.array([5000.0, 0.0, 2.0]), np.array([[0.0, 0.6, -0.8]]), 70.0)
    >>> round(float(hits.range[0]), 6)
    2.5
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
from embreex import rtcore as rtc
from embreex import rtcore_scene as rtcs
from embreex.mesh_construction import TriangleMesh

from placecell.sim.meshes import Mesh

__all__ = ["RayHits", "Raycaster", "Dynamic", "NO_MATERIAL"]

NO_MATERIAL = 255  # material id reported for rays that hit nothing
MAX_PAD = 5.0  # rays starting further than this from the sweep origin skip the angular culling


@dataclass
class RayHits:
    """Per-ray result: ``range`` (R,) float32 metres, ``np.inf`` where nothing was hit within the
    maximum range; ``normal`` (R,3) float32 unit face normal facing the ray (zeros on a miss);
    ``material`` (R,) uint8 material id of the hit face (:data:`NO_MATERIAL` on a miss)."""

    range: np.ndarray
    normal: np.ndarray
    material: np.ndarray

    @property
    def hit(self) -> np.ndarray:
        return np.isfinite(self.range)


class _Scene:
    """One committed Embree scene over a subset of faces, in a local frame at ``origin``."""

    def __init__(
        self, device: rtc.EmbreeDevice, mesh: Mesh, face_ids: np.ndarray | None, origin: np.ndarray
    ) -> None:
        faces = mesh.faces if face_ids is None else mesh.faces[face_ids]
        used, inverse = np.unique(faces.ravel(), return_inverse=True)
        local = (mesh.vertices[used] - origin).astype(np.float32)
        self.origin = origin
        # Material per face, plus NO_MATERIAL last so that primID -1 (a miss) looks it up.
        mats = mesh.material if face_ids is None else mesh.material[face_ids]
        self.material = np.append(mats, np.uint8(NO_MATERIAL))
        self.n_faces = len(faces)
        self.scene = rtcs.EmbreeScene(device) if self.n_faces else None
        if self.scene is not None:
            TriangleMesh(self.scene, local, inverse.reshape(-1, 3).astype(np.int32))

    def cast(
        self, origin: np.ndarray, dirs: np.ndarray, tfar: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rays from ``origin`` ((3,) or one per ray, map frame, float64) along float32 ``dirs``,
        up to ``tfar``:
        (distance, face index or -1, unnormalised Ng). Misses keep their ``tfar``."""
        if self.scene is None or not len(dirs):
            n = len(dirs)
            return tfar.copy(), np.full(n, -1, np.int32), np.zeros((n, 3), np.float32)
        org = np.empty_like(dirs)
        org[:] = (np.asarray(origin, dtype=np.float64) - self.origin).astype(np.float32)
        out = self.scene.run(org, dirs, dists=tfar.copy(), output=1)
        return out["tfar"], out["primID"], out["Ng"]


class Raycaster:
    """Embree BVH of a static mesh (through embreex), queried in a sensor-centred float32 frame.

    ``tile_size`` and ``apron`` (metres) set the local frames described in the module docstring;
    ``apron`` bounds the ``max_range`` a cast may ask for. ``max_tiles`` tiles stay cached.
    """

    def __init__(
        self, static: Mesh, tile_size: float = 256.0, apron: float = 100.0, max_tiles: int = 16
    ) -> None:
        if tile_size <= 0 or apron <= 0:
            raise ValueError(f"tile_size and apron must be > 0, got {tile_size}, {apron}")
        self.static = static
        self.tile_size = float(tile_size)
        self.apron = float(apron)
        self.max_tiles = max(1, int(max_tiles))
        self._device = rtc.EmbreeDevice()
        # (F,2) face bounding boxes in xy, float32 and padded by a metre: only to pick tiles.
        xy = [static.vertices[:, k][static.faces] for k in range(2)]
        self._lo = np.stack([c.min(axis=1, initial=np.inf) - 1.0 for c in xy], 1).astype(np.float32)
        self._hi = np.stack([c.max(axis=1, initial=-np.inf) + 1.0 for c in xy], 1).astype(
            np.float32
        )
        self._z = float(np.median(static.vertices[:, 2])) if len(static.vertices) else 0.0
        self._tiles: OrderedDict[tuple[int, int], _Scene] = OrderedDict()
        self.tiles_built = 0

    def tile_key(self, origin: np.ndarray) -> tuple[int, int]:
        """Grid index of the tile whose square contains ``origin`` (map frame)."""
        return int(np.floor(origin[0] / self.tile_size)), int(np.floor(origin[1] / self.tile_size))

    def _tile(self, key: tuple[int, int]) -> _Scene:
        scene = self._tiles.get(key)
        if scene is not None:
            self._tiles.move_to_end(key)
            return scene
        lo = np.array(key, dtype=np.float64) * self.tile_size - self.apron
        hi = lo + self.tile_size + 2 * self.apron
        inside = np.all((self._hi >= lo) & (self._lo <= hi), axis=1)
        centre = np.array([*((np.array(key) + 0.5) * self.tile_size), self._z])
        scene = _Scene(self._device, self.static, np.flatnonzero(inside), centre)
        self._tiles[key] = scene
        self.tiles_built += 1
        while len(self._tiles) > self.max_tiles:
            self._tiles.popitem(last=False)
        return scene

    def prepare(self, mesh: Mesh, origin: np.ndarray, max_range: float) -> Dynamic:
        """The Embree scene of a dynamic ``mesh`` around ``origin``, for one or more casts."""
        return Dynamic(self._device, mesh, np.asarray(origin, dtype=np.float64), max_range)

    def cast(
        self,
        origin: np.ndarray,
        directions: np.ndarray,
        max_range: float,
        dynamic: Mesh | Dynamic | None = None,
        ray_origins: np.ndarray | None = None,
        ray_range: np.ndarray | None = None,
    ) -> RayHits:
        """Cast rays from one ``origin`` (3,) along unit ``directions`` (R,3), both in the map
        frame; the first hit within ``max_range`` of the static or the dynamic mesh wins.

        ``ray_origins`` (R,3) lets each ray start elsewhere (a spinning sensor on a moving car,
        a ray that passed through foliage); ``origin`` then picks the tile and must lie within
        ``apron - max_range`` of every ray origin. ``ray_range`` (R,) caps each ray below
        ``max_range``. ``dynamic`` may be :meth:`prepare`-d once for several casts."""
        origin = np.asarray(origin, dtype=np.float64).reshape(3)
        if not 0 < max_range <= self.apron:
            raise ValueError(
                f"max_range {max_range} m is outside (0, apron={self.apron} m]; build the "
                "Raycaster with a larger apron to cast further"
            )
        dirs = np.ascontiguousarray(directions, dtype=np.float32).reshape(-1, 3)
        starts = origin if ray_origins is None else np.asarray(ray_origins, dtype=np.float64)
        pad = 0.0
        if ray_origins is not None:  # max |start - origin|, without an abs pass over (R, 3)
            off = starts - origin
            pad = float(max(off.max(initial=0.0), -off.min(initial=0.0)))
        limit = np.full(len(dirs), max_range, np.float32)
        if ray_range is not None:
            limit = np.minimum(limit, np.asarray(ray_range, dtype=np.float32))
        static = self._tile(self.tile_key(origin))
        tfar, prim, ng = static.cast(starts, dirs, limit)
        material = static.material[prim]
        if isinstance(dynamic, Mesh):
            dynamic = self.prepare(dynamic, origin, max_range)
        if dynamic is not None and dynamic.scene is not None:
            rays = dynamic.candidates(dirs, pad * 1.75)
            if len(rays):
                scene = dynamic.scene
                ray_starts = starts if ray_origins is None else starts[rays]
                dtfar, dprim, dng = scene.cast(ray_starts, dirs[rays], tfar[rays])  # nearer only
                won = dprim >= 0
                rays, dprim = rays[won], dprim[won]
                tfar[rays], ng[rays], prim[rays] = dtfar[won], dng[won], dprim
                material[rays] = scene.material[dprim]
        hit = prim >= 0
        rng = np.where(hit, tfar, np.float32(np.inf))
        # Embree's Ng is unnormalised and follows the winding: make it unit and face the ray.
        length = np.sqrt(np.einsum("ij,ij->i", ng, ng))
        sign = np.where(np.einsum("ij,ij->i", ng, dirs) > 0, np.float32(-1), np.float32(1))
        scale = np.where(hit, sign / np.maximum(length, np.float32(1e-30)), np.float32(0))
        return RayHits(rng, ng * scale[:, None], material)


class Dynamic:
    """A dynamic mesh built sensor-centred for one sweep: the faces within reach, their Embree
    scene, and their bounding spheres for picking the rays that may hit them.

    Casting every ray against even a tiny scene costs as much as the static cast (embreex's
    per-ray overhead), so each face's bounding sphere is turned into the azimuth/elevation box
    of the cone it subtends, the boxes are painted into a coarse angular grid (difference array)
    and only rays falling in painted cells are cast. Conservative: no hit is ever missed.
    """

    def __init__(
        self, device: rtc.EmbreeDevice, mesh: Mesh, origin: np.ndarray, max_range: float
    ) -> None:
        tri = mesh.vertices[mesh.faces] - origin  # (F,3,3), sensor-centred
        centre = tri.mean(axis=1)
        radius = np.linalg.norm(tri - centre[:, None], axis=2).max(axis=1) + 1e-3
        dist = np.linalg.norm(centre, axis=1)
        faces = np.flatnonzero(dist - radius <= max_range)
        self.centre, self.radius, self.dist = centre[faces], radius[faces], dist[faces]
        self.scene = _Scene(device, mesh, faces, origin) if len(faces) else None

    def candidates(
        self, dirs: np.ndarray, pad: float = 0.0, az_bins: int = 360, el_bins: int = 180
    ) -> np.ndarray:
        """Indices of the rays ``dirs`` (from the origin, or from up to ``pad`` m away from it)
        that may hit a face."""
        if pad > MAX_PAD:  # rays from far away (through foliage): cast them all
            return np.arange(len(dirs))
        centre, radius, dist = self.centre, self.radius + pad, self.dist
        alpha = np.arcsin(np.clip(radius / np.maximum(dist, 1e-9), 0.0, 1.0)) + 1e-3
        el_c = np.arcsin(np.clip(centre[:, 2] / np.maximum(dist, 1e-9), -1.0, 1.0))
        az_c = np.arctan2(centre[:, 1], centre[:, 0])
        inside = radius >= dist
        el_lo = np.where(inside, -np.pi / 2, el_c - alpha)
        el_hi = np.where(inside, np.pi / 2, el_c + alpha)
        ratio = np.sin(alpha) / np.maximum(np.cos(el_c), 1e-12)
        full = inside | (ratio >= 1.0)  # the cone reaches a pole: every azimuth
        half = np.where(full, np.pi, np.arcsin(np.clip(ratio, 0.0, 1.0)))
        az_lo, az_hi = az_c - half, az_c + half
        # Boxes that cross +-pi are split in two.
        lo = np.concatenate(
            [
                np.maximum(az_lo, -np.pi),
                (az_lo + 2 * np.pi)[az_lo < -np.pi],
                np.full(int((az_hi > np.pi).sum()), -np.pi),
            ]
        )
        hi = np.concatenate(
            [
                np.minimum(az_hi, np.pi),
                np.full(int((az_lo < -np.pi).sum()), np.pi),
                (az_hi - 2 * np.pi)[az_hi > np.pi],
            ]
        )
        e_lo = np.concatenate([el_lo, el_lo[az_lo < -np.pi], el_lo[az_hi > np.pi]])
        e_hi = np.concatenate([el_hi, el_hi[az_lo < -np.pi], el_hi[az_hi > np.pi]])
        j0, j1 = _bin(lo, -np.pi, 2 * np.pi, az_bins), _bin(hi, -np.pi, 2 * np.pi, az_bins) + 1
        i0, i1 = _bin(e_lo, -np.pi / 2, np.pi, el_bins), _bin(e_hi, -np.pi / 2, np.pi, el_bins) + 1
        w = az_bins + 1
        corners = np.concatenate([i0 * w + j0, i0 * w + j1, i1 * w + j0, i1 * w + j1])
        signs = np.repeat(np.array([1.0, -1.0, -1.0, 1.0]), len(i0))
        paint = np.bincount(corners, signs, minlength=(el_bins + 1) * w).reshape(el_bins + 1, w)
        covered = paint.cumsum(axis=0).cumsum(axis=1) > 0.5
        ray_az = _bin(np.arctan2(dirs[:, 1], dirs[:, 0]), -np.pi, 2 * np.pi, az_bins)
        ray_el = _bin(np.arcsin(np.clip(dirs[:, 2], -1.0, 1.0)), -np.pi / 2, np.pi, el_bins)
        return np.flatnonzero(covered[ray_el, ray_az])


def _bin(angle: np.ndarray, start: float, span: float, bins: int) -> np.ndarray:
    return np.clip(((angle - start) / span * bins).astype(np.int64), 0, bins - 1)
