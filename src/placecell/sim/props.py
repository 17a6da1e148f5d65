"""Reusable object templates (cars, pedestrians, tree parts) and vectorised instancing.

A template is a :class:`Mesh` in its own frame (x forward, origin on the ground at its centre);
:func:`instances` places many copies at once (translation, yaw, per-axis scale), which is how
thousands of trees or parked cars become one mesh without a Python loop per object.

>>> import numpy as np
>>> cars = instances(CARS["sedan"].mesh, np.zeros((3, 3)), np.zeros(3))
>>> cars.n_faces == 3 * CARS["sedan"].mesh.n_faces
True
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from placecell.sim.meshes import (
    ASPHALT,
    BARK,
    CAR_PAINT,
    CONCRETE,
    FENCE,
    FOLIAGE,
    GLASS,
    METAL,
    PERSON,
    PLASTIC,
    SIGN,
    WOOD,
    Mesh,
    box,
    cylinder,
    ellipsoid,
)

__all__ = [
    "instances",
    "AgentBox",
    "boxes",
    "CarModel",
    "CARS",
    "PARKED_CARS",
    "PEDESTRIAN",
    "PEDESTRIAN_SIZE",
    "CROWN",
    "TRUNK",
    "POLE",
    "CYCLIST",
    "CONE",
    "BARRIER",
    "BIN",
    "BOARD",
    "STREET_LIGHT",
    "SIGNAL",
    "SIGN_POST",
    "FENCE_PANEL",
    "HEDGE",
]


@dataclass
class AgentBox:
    """One annotation: agent index in the scene, category, centre, size (w, l, h), yaw, whether
    it moves; ``attribute`` overrides the one derived from category and motion."""

    agent: int
    category: str
    center: np.ndarray
    size: tuple[float, float, float]
    yaw: float
    moving: bool
    attribute: str = ""


def instances(
    template: Mesh,
    xyz: np.ndarray,
    yaw: np.ndarray,
    scale: np.ndarray | None = None,
    material: np.ndarray | None = None,
) -> Mesh:
    """``len(xyz)`` copies of ``template``, each scaled (per axis, before rotation), turned by
    ``yaw`` about +z and moved to ``xyz``; ``material`` (n,) gives each copy one material."""
    xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    n = len(xyz)
    if n == 0 or template.n_faces == 0:
        return Mesh.empty()
    v = template.vertices[None, :, :]
    if scale is not None:
        v = v * np.asarray(scale, dtype=np.float64).reshape(-1, 1, 3)
    v = np.broadcast_to(v, (n,) + template.vertices.shape)
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    out = np.empty((n, len(template.vertices), 3))
    out[..., 0] = c * v[..., 0] - s * v[..., 1] + xyz[:, None, 0]
    out[..., 1] = s * v[..., 0] + c * v[..., 1] + xyz[:, None, 1]
    out[..., 2] = v[..., 2] + xyz[:, None, 2]
    offsets = (np.arange(n, dtype=np.int32) * len(template.vertices))[:, None, None]
    faces = template.faces[None] + offsets
    mats = (
        np.tile(template.material, n)
        if material is None
        else np.repeat(np.asarray(material, dtype=np.uint8), template.n_faces)
    )
    return Mesh(out.reshape(-1, 3), faces.reshape(-1, 3), mats)


UNIT_BOX = box((0.0, 0.0), 0.0, (1.0, 1.0, 1.0), 0.0, 0)


def boxes(parts: np.ndarray) -> Mesh:
    """Axis-aligned boxes from rows (x0, x1, y0, y1, z0, z1, material), all at once."""
    p = np.asarray(parts, dtype=np.float64).reshape(-1, 7)
    size = np.column_stack([p[:, 1] - p[:, 0], p[:, 3] - p[:, 2], p[:, 5] - p[:, 4]])
    p, size = p[np.all(size > 0, axis=1)], size[np.all(size > 0, axis=1)]
    centre = np.column_stack([(p[:, 0] + p[:, 1]) / 2, (p[:, 2] + p[:, 3]) / 2, p[:, 4]])
    return instances(UNIT_BOX, centre, np.zeros(len(p)), size, p[:, 6].astype(np.uint8))


@dataclass(frozen=True)
class CarModel:
    """A vehicle template with its nuScenes category and box size (length, width, height)."""

    mesh: Mesh
    size: tuple[float, float, float]
    category: str


def _wheels(length: float, width: float, radius: float) -> list[Mesh]:
    ax = 0.5 * length - 0.9
    return [
        box((x, y), 0.0, (2 * radius, 0.24, 2 * radius), 0.0, ASPHALT)
        for x in (-ax, ax)
        for y in (-0.5 * width + 0.12, 0.5 * width - 0.12)
    ]


def _car(length: float, width: float, height: float, cabin: float, clearance: float) -> Mesh:
    body_h = (height - clearance) * (1.0 - cabin)
    parts = [
        box((0.0, 0.0), clearance, (length, width, body_h), 0.0, CAR_PAINT),
        box(
            (-0.1 * length, 0.0),
            clearance + body_h,
            (0.55 * length, 0.9 * width, height - clearance - body_h),
            0.0,
            GLASS,
        ),
    ]
    return Mesh.merge(parts + _wheels(length, width, 0.33))


def _truck(length: float, width: float, height: float) -> Mesh:
    cab = 2.2
    return Mesh.merge(
        [
            box((0.5 * length - 0.5 * cab, 0.0), 0.45, (cab, width, 0.75 * height), 0.0, CAR_PAINT),
            box(
                (0.5 * length - 0.5 * cab + 0.3, 0.0),
                0.45 + 0.5 * height,
                (cab - 0.8, width * 0.96, 0.2 * height),
                0.0,
                GLASS,
            ),
            box((-0.5 * cab, 0.0), 0.5, (length - cab - 0.2, width, height - 0.5), 0.0, METAL),
        ]
        + _wheels(length, width, 0.45)
    )


CARS: dict[str, CarModel] = {
    "sedan": CarModel(_car(4.5, 1.8, 1.45, 0.4, 0.3), (4.5, 1.8, 1.45), "vehicle.car"),
    "hatchback": CarModel(_car(4.0, 1.75, 1.5, 0.45, 0.3), (4.0, 1.75, 1.5), "vehicle.car"),
    "suv": CarModel(_car(4.8, 1.95, 1.8, 0.4, 0.35), (4.8, 1.95, 1.8), "vehicle.car"),
    "van": CarModel(_car(5.2, 2.0, 2.2, 0.25, 0.35), (5.2, 2.0, 2.2), "vehicle.car"),
    "truck": CarModel(_truck(7.5, 2.4, 3.3), (7.5, 2.4, 3.3), "vehicle.truck"),
    "bus": CarModel(_car(11.5, 2.55, 3.2, 0.35, 0.4), (11.5, 2.55, 3.2), "vehicle.bus.rigid"),
}
PARKED_CARS = ("sedan", "sedan", "hatchback", "suv", "suv", "van")
# With the parked-cars effect: a van one in six and a truck one in twelve, as nuScenes' box counts.
STREET_PARKED = ("sedan",) * 3 + ("hatchback",) * 2 + ("suv",) * 3 + ("van",) * 2 + ("truck",)

PEDESTRIAN_SIZE = (0.6, 0.7, 1.75)  # nuScenes size order: width, length, height
PEDESTRIAN = Mesh.merge(
    [
        box((0.0, -0.1), 0.0, (0.16, 0.14, 0.85), 0.0, PERSON),
        box((0.0, 0.1), 0.0, (0.16, 0.14, 0.85), 0.0, PERSON),
        box((0.0, 0.0), 0.85, (0.26, 0.44, 0.62), 0.0, PERSON),
        ellipsoid((0.0, 0.0, 1.62), (0.1, 0.09, 0.12), PERSON, rings=4, segments=6),
    ]
)

CROWN = ellipsoid((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), FOLIAGE, rings=5, segments=8)
TRUNK = cylinder((0.0, 0.0), 0.0, 1.0, 1.0, BARK, segments=6)
POLE = cylinder((0.0, 0.0), 0.0, 1.0, 1.0, METAL, segments=6)

CYCLIST = Mesh.merge(
    [
        box((0.0, 0.0), 0.0, (1.7, 0.08, 0.7), 0.0, METAL),  # frame and wheels, edge-on
        box((-0.1, 0.0), 0.75, (0.3, 0.4, 0.65), 0.0, PERSON),  # rider's torso
        box((0.1, 0.0), 0.3, (0.2, 0.3, 0.45), 0.0, PERSON),  # legs
        ellipsoid((-0.05, 0.0, 1.55), (0.1, 0.09, 0.12), PERSON, rings=4, segments=6),
    ]
)
CARS["cyclist"] = CarModel(CYCLIST, (1.7, 0.6, 1.7), "vehicle.bicycle")
CONE = Mesh.merge(
    [
        box((0.0, 0.0), 0.0, (0.38, 0.38, 0.04), 0.0, PLASTIC),
        cylinder((0.0, 0.0), 0.04, 0.1, 0.66, PLASTIC, segments=6),
        cylinder((0.0, 0.0), 0.35, 0.105, 0.15, SIGN, segments=6),  # retroreflective collar
    ]
)
CONE_SIZE = (0.38, 0.38, 0.7)  # w, l, h
BARRIER = box((0.0, 0.0), 0.0, (2.0, 0.5, 0.8), 0.0, CONCRETE)  # a jersey barrier segment
BARRIER_SIZE = (0.5, 2.0, 0.8)
BIN = box((0.0, 0.0), 0.0, (0.7, 0.6, 1.1), 0.0, PLASTIC)
BIN_SIZE = (0.6, 0.7, 1.1)
BOARD = box((0.0, 0.0), 0.0, (0.6, 0.45, 0.9), 0.0, WOOD)  # a sandwich board


# street furniture: the pole at the origin, arms and heads along +x
def _template(parts: list[tuple]) -> Mesh:
    """Boxes given as (centre xy, base z, size, material), merged into one template."""
    return Mesh.merge([box(c, z0, size, 0.0, m) for c, z0, size, m in parts])


STREET_LIGHT = Mesh.merge(
    [
        instances(POLE, np.zeros((1, 3)), np.zeros(1), np.array([[0.11, 0.11, 8.0]])),
        _template(
            [((1.0, 0.0), 7.8, (2.0, 0.12, 0.12), METAL), ((1.9, 0.0), 7.6, (0.6, 0.3, 0.2), METAL)]
        ),
    ]
)
SIGNAL = Mesh.merge(
    [
        instances(POLE, np.zeros((1, 3)), np.zeros(1), np.array([[0.13, 0.13, 5.0]])),
        _template(
            [
                ((2.0, 0.0), 4.8, (4.0, 0.15, 0.15), METAL),
                ((3.6, 0.0), 3.9, (0.35, 0.35, 0.95), METAL),
            ]
        ),
    ]
)
SIGN_POST = Mesh.merge(
    [
        instances(POLE, np.zeros((1, 3)), np.zeros(1), np.array([[0.04, 0.04, 2.6]])),
        _template([((0.0, 0.0), 1.9, (0.05, 0.75, 0.75), SIGN)]),
    ]
)
FENCE_PANEL = _template([((0.0, 0.0), 0.0, (2.5, 0.05, 1.6), FENCE)])
HEDGE = _template([((0.0, 0.0), 0.0, (2.5, 0.8, 1.0), FOLIAGE)])
