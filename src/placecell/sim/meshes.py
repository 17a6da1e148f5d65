"""Triangle meshes with per-face materials, and the primitives the simulated worlds are built from.

A world is one big :class:`Mesh` (map frame, metres, float64) that the ray caster turns into an
Embree scene. Every primitive is closed and wound counter-clockwise seen from outside, so face
normals point out; the caster flips normals to face the ray anyway.

Example::

    >>> from placecell.sim.meshes import Mesh, box, prism, BRICK, CONCRETE
    >>> house = prism([(0, 0), (10, 0), (10, 4), (4, 4), (4, 8), (0, 8)], 0.0, 9.0, BRICK, CONCRETE)
    >>> kiosk = box((20.0, 3.0), 0.0, (2.0, 1.5, 2.5), 0.3, CONCRETE)
    >>> Mesh.merge([house, kiosk]).n_faces
    32
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "Material",
    "MATERIALS",
    "Mesh",
    "box",
    "prism",
    "cylinder",
    "ellipsoid",
    "heightfield",
    "triangulate_polygon",
    "polygon_area",
    "ASPHALT",
    "ROAD_MARKING",
    "SIDEWALK",
    "CURB",
    "GRASS",
    "SOIL",
    "CONCRETE",
    "BRICK",
    "PLASTER",
    "GLASS",
    "METAL",
    "WOOD",
    "FOLIAGE",
    "BARK",
    "CAR_PAINT",
    "PERSON",
    "SIGN",
    "FENCE",
    "LEAVES",
    "PLASTIC",
    "NETTING",
]


@dataclass(frozen=True, slots=True)
class Material:
    """How a surface answers a laser: diffuse ``reflectivity`` (0..1), ``specular`` share (0..1:
    mirror-like surfaces return little except near normal incidence) and retro-reflection
    (road signs: bright from almost any angle). ``transmission`` is the share of rays that pass
    through one surface of a porous crown (used only when the sensor models porosity)."""

    name: str
    reflectivity: float
    specular: float = 0.0
    retroreflective: bool = False
    transmission: float = 0.0


(
    ASPHALT,
    ROAD_MARKING,
    SIDEWALK,
    CURB,
    GRASS,
    SOIL,
    CONCRETE,
    BRICK,
    PLASTER,
    GLASS,
    METAL,
    WOOD,
    FOLIAGE,
    BARK,
    CAR_PAINT,
    PERSON,
    SIGN,
    FENCE,
) = range(18)
# Porous foliage: a crown lets a share T of the rays through (two surfaces, each sqrt(T)).
LEAVES: dict[float, int] = {t: 18 + k for k, t in enumerate((0.15, 0.25, 0.45, 0.6, 0.75))}
PLASTIC = 23
# Scaffold debris netting: a sheet that lets NETTING_PASS of the rays through (two faces, each
# passing the square root, as the crowns).
NETTING = 24
NETTING_PASS = 0.5

# Reflectivities at 905 nm, roughly as published for automotive LiDAR targets.
MATERIALS: dict[int, Material] = {
    ASPHALT: Material("asphalt", 0.08),
    ROAD_MARKING: Material("road_marking", 0.55),
    SIDEWALK: Material("sidewalk", 0.22),
    CURB: Material("curb", 0.28),
    GRASS: Material("grass", 0.30),
    SOIL: Material("soil", 0.15),
    CONCRETE: Material("concrete", 0.32),
    BRICK: Material("brick", 0.22),
    PLASTER: Material("plaster", 0.45),
    GLASS: Material("glass", 0.06, specular=0.9),
    METAL: Material("metal", 0.35, specular=0.4),
    WOOD: Material("wood", 0.25),
    FOLIAGE: Material("foliage", 0.35),
    BARK: Material("bark", 0.15),
    CAR_PAINT: Material("car_paint", 0.30, specular=0.3),
    PERSON: Material("person", 0.20),
    SIGN: Material("sign", 0.90, retroreflective=True),
    FENCE: Material("fence", 0.30, specular=0.2),
    **{
        mid: Material(f"foliage_t{round(100 * t)}", 0.35, transmission=float(np.sqrt(t)))
        for t, mid in LEAVES.items()
    },
    PLASTIC: Material("plastic", 0.40),
    NETTING: Material("netting", 0.30, transmission=float(np.sqrt(NETTING_PASS))),
}


@dataclass
class Mesh:
    """Triangles in the map frame: ``vertices`` (V,3) float64, ``faces`` (F,3) int32 indices,
    ``material`` (F,) uint8 ids of :data:`MATERIALS`."""

    vertices: np.ndarray
    faces: np.ndarray
    material: np.ndarray

    def __post_init__(self) -> None:
        self.vertices = np.asarray(self.vertices, dtype=np.float64).reshape(-1, 3)
        self.faces = np.asarray(self.faces, dtype=np.int32).reshape(-1, 3)
        self.material = np.asarray(self.material, dtype=np.uint8).reshape(-1)
        if self.material.shape[0] != self.faces.shape[0]:
            raise ValueError(
                f"Mesh has {self.faces.shape[0]} faces but {self.material.shape[0]} material ids; "
                "give one material id per face"
            )
        if self.faces.size and (self.faces.min() < 0 or self.faces.max() >= len(self.vertices)):
            raise ValueError(
                f"Mesh faces index vertices outside 0..{len(self.vertices) - 1}; "
                "check the offsets used to build the face array"
            )

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    @staticmethod
    def empty() -> Mesh:
        return Mesh(np.zeros((0, 3)), np.zeros((0, 3), np.int32), np.zeros(0, np.uint8))

    @staticmethod
    def merge(meshes: Sequence[Mesh]) -> Mesh:
        """One mesh from many (face indices re-based); the cheap way to assemble a world."""
        meshes = [m for m in meshes if m.n_faces]
        if not meshes:
            return Mesh.empty()
        offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
        faces = np.concatenate([m.faces + np.int32(o) for m, o in zip(meshes, offsets)])
        return Mesh(
            np.concatenate([m.vertices for m in meshes]),
            faces,
            np.concatenate([m.material for m in meshes]),
        )

    def translated(self, dx: float, dy: float, dz: float = 0.0) -> Mesh:
        return Mesh(self.vertices + np.array([dx, dy, dz]), self.faces.copy(), self.material.copy())

    def face_normals(self) -> np.ndarray:
        """(F,3) unit normals from the winding (right-hand rule)."""
        v = self.vertices[self.faces]
        n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)

    def face_areas(self) -> np.ndarray:
        v = self.vertices[self.faces]
        return 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)


def _materials(material: int | np.ndarray, n: int) -> np.ndarray:
    return np.broadcast_to(np.asarray(material, dtype=np.uint8), (n,)).copy()


def polygon_area(polygon: np.ndarray) -> float:
    """Signed area (shoelace): positive for counter-clockwise polygons."""
    p = np.asarray(polygon, dtype=np.float64)
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def _clean_polygon(footprint: np.ndarray) -> np.ndarray:
    """Counter-clockwise (K,2) polygon without a repeated closing vertex or duplicate points."""
    p = np.asarray(footprint, dtype=np.float64).reshape(-1, 2)
    if len(p) > 1 and np.allclose(p[0], p[-1]):
        p = p[:-1]
    keep = np.linalg.norm(p - np.roll(p, 1, axis=0), axis=1) > 1e-9
    p = p[keep]
    if len(p) < 3 or abs(polygon_area(p)) < 1e-12:
        raise ValueError(
            f"footprint needs >= 3 distinct points enclosing an area, got {p.tolist()}"
        )
    return p if polygon_area(p) > 0 else p[::-1].copy()


def _cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))


def triangulate_polygon(polygon: np.ndarray) -> np.ndarray:
    """Ear clipping of a simple counter-clockwise polygon: (K-2, 3) vertex indices, CCW triangles.

    Our own O(K^3) version: footprints have tens of vertices, and robustness (collinear points,
    L/U shapes) matters more than speed.
    """
    p = np.asarray(polygon, dtype=np.float64)
    scale = max(float(np.ptp(p, axis=0).max()), 1e-9)
    eps = 1e-12 * scale * scale
    idx = list(range(len(p)))
    triangles: list[tuple[int, int, int]] = []
    while len(idx) > 3:
        n = len(idx)
        ear = None
        for k in range(n):
            i0, i1, i2 = idx[k - 1], idx[k], idx[(k + 1) % n]
            a, b, c = p[i0], p[i1], p[i2]
            if _cross(a, b, c) <= eps:  # reflex or collinear corner
                continue
            inside = False
            for j in idx:
                if j in (i0, i1, i2):
                    continue
                q = p[j]
                if _cross(a, b, q) >= -eps and _cross(b, c, q) >= -eps and _cross(c, a, q) >= -eps:
                    inside = True
                    break
            if not inside:
                ear = k
                break
        if ear is None:
            # Only collinear corners left that are not ears: drop a zero-area corner and go on.
            flat = [
                k
                for k in range(n)
                if abs(_cross(p[idx[k - 1]], p[idx[k]], p[idx[(k + 1) % n]])) <= eps
            ]
            if not flat:
                raise ValueError(
                    f"footprint is not a simple polygon (self-intersecting?): {p.tolist()}"
                )
            idx.pop(flat[0])
            continue
        triangles.append((idx[ear - 1], idx[ear], idx[(ear + 1) % n]))
        idx.pop(ear)
    if abs(_cross(p[idx[0]], p[idx[1]], p[idx[2]])) > eps:
        triangles.append((idx[0], idx[1], idx[2]))
    return np.array(triangles, dtype=np.int32).reshape(-1, 3)


def prism(
    footprint: np.ndarray | Sequence[Sequence[float]],
    z0: float,
    height: float,
    material: int,
    roof_material: int | None = None,
    closed: bool = True,
) -> Mesh:
    """Extrude a simple polygon (K,2), any winding, from ``z0`` up by ``height``: walls, an
    ear-clipped roof and (``closed``) a floor."""
    if height <= 0:
        raise ValueError(f"prism height must be > 0, got {height}")
    p = _clean_polygon(np.asarray(footprint))
    k = len(p)
    bottom = np.column_stack([p, np.full(k, z0)])
    top = np.column_stack([p, np.full(k, z0 + height)])
    vertices = np.vstack([bottom, top])
    i = np.arange(k, dtype=np.int32)
    j = (i + 1) % k
    walls = np.concatenate([np.stack([i, j, j + k], 1), np.stack([i, j + k, i + k], 1)])
    roof = triangulate_polygon(p) + k
    parts = [walls, roof]
    if closed:
        parts.append(roof[:, ::-1] - k)
    faces = np.concatenate(parts)
    mats = np.concatenate(
        [
            _materials(material, len(walls)),
            _materials(
                material if roof_material is None else roof_material, len(faces) - len(walls)
            ),
        ]
    )
    return Mesh(vertices, faces, mats)


def box(
    center_xy: Sequence[float], z0: float, size: Sequence[float], yaw: float, material: int
) -> Mesh:
    """Closed box: ``size`` = (length along yaw, width, height), bottom at ``z0``."""
    length, width, height = (float(s) for s in size)
    if min(length, width, height) <= 0:
        raise ValueError(f"box size must be positive, got {tuple(size)}")
    c, s = np.cos(yaw), np.sin(yaw)
    local = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * [length / 2, width / 2]
    xy = local @ np.array([[c, s], [-s, c]]) + np.asarray(center_xy, dtype=np.float64)
    return prism(xy, z0, height, material)


def cylinder(
    center_xy: Sequence[float],
    z0: float,
    radius: float,
    height: float,
    material: int,
    segments: int = 10,
) -> Mesh:
    """Closed vertical cylinder (poles, trunks): ``segments`` sides, capped."""
    if segments < 3:
        raise ValueError(f"cylinder needs >= 3 segments, got {segments}")
    a = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    ring = np.column_stack([np.cos(a), np.sin(a)]) * radius + np.asarray(center_xy, np.float64)
    return prism(ring, z0, height, material)


def ellipsoid(
    center: Sequence[float],
    radii: Sequence[float],
    material: int,
    rings: int = 6,
    segments: int = 10,
) -> Mesh:
    """Closed UV ellipsoid (tree crowns, bushes): ``rings`` latitude bands, ``segments`` around."""
    if rings < 2 or segments < 3:
        raise ValueError(f"ellipsoid needs rings >= 2 and segments >= 3, got {rings}, {segments}")
    theta = np.linspace(0.0, np.pi, rings + 1)[1:-1]  # polar angle of the inner latitude rings
    phi = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    st, ct = np.sin(theta)[:, None], np.cos(theta)[:, None]
    cz = np.broadcast_to(ct, (len(theta), segments))
    unit = np.stack([st * np.cos(phi), st * np.sin(phi), cz], -1)
    unit = np.vstack([[0.0, 0.0, 1.0], unit.reshape(-1, 3), [0.0, 0.0, -1.0]])
    vertices = unit * np.asarray(radii, np.float64) + np.asarray(center, np.float64)
    m = rings - 1  # number of inner rings
    s = np.arange(segments, dtype=np.int32)
    s1 = (s + 1) % segments
    south = 1 + m * segments
    faces = [np.stack([np.zeros_like(s), 1 + s, 1 + s1], 1)]
    for r in range(m - 1):
        a, b = 1 + r * segments, 1 + (r + 1) * segments
        faces += [np.stack([a + s, b + s, b + s1], 1), np.stack([a + s, b + s1, a + s1], 1)]
    last = 1 + (m - 1) * segments
    faces.append(np.stack([last + s, np.full_like(s, south), last + s1], 1))
    f = np.concatenate(faces)
    return Mesh(vertices, f, _materials(material, len(f)))


def heightfield(
    x0: float, y0: float, step: float, z: np.ndarray, material: int | np.ndarray
) -> Mesh:
    """Terrain from a grid: ``z[i, j]`` is the height at (x0 + j*step, y0 + i*step); two upward
    triangles per cell; ``material`` a scalar or one id per cell (ny-1, nx-1)."""
    z = np.asarray(z, dtype=np.float64)
    if z.ndim != 2 or min(z.shape) < 2:
        raise ValueError(f"heightfield z must be a (ny, nx) grid with ny, nx >= 2, got {z.shape}")
    ny, nx = z.shape
    xs = x0 + step * np.arange(nx)
    ys = y0 + step * np.arange(ny)
    gx, gy = np.meshgrid(xs, ys)
    vertices = np.column_stack([gx.ravel(), gy.ravel(), z.ravel()])
    i, j = np.meshgrid(np.arange(ny - 1), np.arange(nx - 1), indexing="ij")
    v00 = (i * nx + j).ravel()
    v01, v10, v11 = v00 + 1, v00 + nx, v00 + nx + 1
    faces = np.stack([np.stack([v00, v01, v11], 1), np.stack([v00, v11, v10], 1)], 1).reshape(-1, 3)
    mat = np.asarray(material, dtype=np.uint8)
    if mat.ndim == 0:
        mats = _materials(mat, len(faces))
    elif mat.shape == (ny - 1, nx - 1):
        mats = np.repeat(mat.ravel(), 2)
    else:
        raise ValueError(
            f"heightfield material must be a scalar or shape {(ny - 1, nx - 1)}, got {mat.shape}"
        )
    return Mesh(vertices, faces.astype(np.int32), mats)
