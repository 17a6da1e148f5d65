"""Sensor speed on a synthetic city: full-resolution HDL-32E sweeps per second on one core.

Builds a ~500k-triangle city with the :mod:`placecell.sim.meshes` primitives (hilly terrain,
blocks of L/U/rectangular buildings with balconies, trees, poles, parked cars), drives the sensor
down a street (crossing tiles) and times whole sweeps, raw ray casts and tile builds, in wall
time and in CPU time (the second is steadier on a shared machine). Prints a table, then one JSON
line on stdout.

    OMP_NUM_THREADS=1 .venv/bin/python bench/bench_sensor.py --sweeps 200
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from placecell.console import print_table, track
from placecell.sim.meshes import (
    ASPHALT,
    BARK,
    BRICK,
    CAR_PAINT,
    CONCRETE,
    FOLIAGE,
    GLASS,
    GRASS,
    LEAVES,
    METAL,
    PLASTER,
    SIDEWALK,
    SIGN,
    Mesh,
    box,
    cylinder,
    ellipsoid,
    heightfield,
    prism,
)
from placecell.sim.raycast import Raycaster
from placecell.sim.sensor import HDL32E, pose_matrix, sensor_to_map, yaw_to_quat

BLOCK, STREET, N_BLOCKS, STEP = 80.0, 20.0, 12, 4.0
PITCH = BLOCK + STREET


def terrain_z(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return 3.0 * np.sin(x / 170.0) + 2.0 * np.cos(y / 230.0)


def footprint(rng: np.random.Generator, cx: float, cy: float, w: float, d: float) -> np.ndarray:
    """A rectangle, an L or a U of about w x d metres centred at (cx, cy)."""
    kind = rng.integers(3)
    if kind == 0:
        p = [(0, 0), (1, 0), (1, 1), (0, 1)]
    elif kind == 1:
        p = [(0, 0), (1, 0), (1, 0.45), (0.5, 0.45), (0.5, 1), (0, 1)]
    else:
        p = [(0, 0), (1, 0), (1, 1), (0.7, 1), (0.7, 0.4), (0.3, 0.4), (0.3, 1), (0, 1)]
    return (np.asarray(p) - 0.5) * [w, d] + [cx, cy]


def city(seed: int) -> Mesh:
    rng = np.random.default_rng(seed)
    size = N_BLOCKS * PITCH
    n = int(size / STEP) + 1
    xs = np.arange(n) * STEP
    gx, gy = np.meshgrid(xs, xs)
    in_block = ((gx[:-1, :-1] % PITCH) > STREET) & ((gy[:-1, :-1] % PITCH) > STREET)
    mats = np.where(in_block, GRASS, ASPHALT).astype(np.uint8)
    parts = [heightfield(0.0, 0.0, STEP, terrain_z(gx, gy), mats)]
    for bi in range(N_BLOCKS):
        for bj in range(N_BLOCKS):
            x0, y0 = bi * PITCH + STREET, bj * PITCH + STREET
            for k in range(8):  # buildings round the block edge, with balconies
                u, v = (k % 4 + 0.5) / 4, (0.15 if k < 4 else 0.85)
                cx, cy = x0 + u * BLOCK, y0 + v * BLOCK
                w, d, h = rng.uniform(12, 18), rng.uniform(14, 22), rng.uniform(8, 35)
                z0 = float(terrain_z(cx, cy)) - 0.5
                mat = [BRICK, PLASTER, CONCRETE, GLASS][rng.integers(4)]
                parts.append(prism(footprint(rng, cx, cy, w, d), z0, h, mat, CONCRETE))
                side = -1 if k < 4 else 1
                for f in range(int(h // 3.2)):
                    parts.append(
                        box(
                            (cx, cy + side * (d / 2 + 0.6)),
                            z0 + 3 + 3.2 * f,
                            (w * 0.5, 1.2, 0.2),
                            0.0,
                            CONCRETE,
                        )
                    )
            for _ in range(4):  # trees in the courtyard
                tx, ty = x0 + rng.uniform(10, 70), y0 + rng.uniform(30, 50)
                tz = float(terrain_z(tx, ty))
                parts += [
                    cylinder((tx, ty), tz, 0.2, 3.0, BARK),
                    ellipsoid((tx, ty, tz + 4.5), (2.5, 2.5, 2.2), FOLIAGE),
                ]
            for s in range(8):  # street trees, poles, signs and parked cars on the block's street
                px, py = x0 + 5 + s * 10, y0 - 1.5
                pz = float(terrain_z(px, py))
                parts.append(cylinder((px, py), pz, 0.12, 7.0, METAL, segments=8))
                parts.append(
                    ellipsoid((px + 5, py, pz + 5.5), (2.0, 2.0, 2.0), FOLIAGE, rings=5, segments=8)
                )
                parts.append(box((px, py - 0.3), pz + 2.2, (0.05, 0.6, 0.6), 0.0, SIGN))
                parts.append(box((px + 2, y0 - 3.5), pz, (4.3, 1.8, 1.4), 0.0, CAR_PAINT))
                parts.append(box((px + 1.8, y0 - 3.5), pz + 1.4, (2.2, 1.6, 0.6), 0.0, GLASS))
            parts.append(
                box(
                    (x0 + BLOCK / 2, y0 - 0.5),
                    float(terrain_z(x0, y0)),
                    (BLOCK, 1.0, 0.15),
                    0.0,
                    SIDEWALK,
                )
            )
    return Mesh.merge(parts)


def traffic(rng: np.random.Generator, x: float, y: float, n: int = 40) -> Mesh:
    """Moving cars (body and cabin) and pedestrians within sensor range: ~2k triangles."""
    parts = []
    for _ in range(n):
        cx, cy, yaw = x + rng.uniform(-70, 70), y + rng.uniform(-8, 8), rng.uniform(-0.1, 0.1)
        z = float(terrain_z(cx, cy))
        parts += [
            box((cx, cy), z + 0.3, (4.4, 1.8, 0.9), yaw, CAR_PAINT),
            box((cx - 0.2, cy), z + 1.2, (2.4, 1.6, 0.5), yaw, GLASS),
        ]
        px, py = x + rng.uniform(-70, 70), y + rng.choice([-1, 1]) * rng.uniform(11, 14)
        parts.append(cylinder((px, py), float(terrain_z(px, py)), 0.25, 1.75, CONCRETE, segments=8))
    return Mesh.merge(parts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sweeps", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--street",
        action="store_true",
        help="the street sensor: porous crowns, ego body returns, motion distortion",
    )
    args = ap.parse_args()

    t0 = time.perf_counter()
    mesh = city(args.seed)
    if args.street:  # the crowns become porous foliage, as in a street world
        mesh.material[mesh.material == FOLIAGE] = LEAVES[0.25]
    t_mesh = time.perf_counter() - t0
    t0 = time.perf_counter()
    rc = Raycaster(mesh)
    t_init = time.perf_counter() - t0
    lidar = HDL32E(porous=args.street, ego_body=args.street)
    rng = np.random.default_rng(args.seed)
    y = 5 * PITCH + STREET / 2 - 2.0  # right lane of an east-west street
    xs = 230.0 + 0.5 * np.arange(args.sweeps)  # 10 m/s at 20 Hz
    poses = [pose_matrix((x, y, float(terrain_z(x, y))), yaw_to_quat(0.0)) for x in xs]

    t0 = time.perf_counter()
    rc.cast(sensor_to_map(poses[0])[:3, 3], lidar.directions(), lidar.max_range)  # first tile
    t_tile = time.perf_counter() - t0

    counts, tiles_before = [], rc.tiles_built
    t0, c0 = time.perf_counter(), time.process_time()
    for k, ego in enumerate(track(poses, "static sweeps", unit="sweeps")):
        start = sensor_to_map(poses[k - 1]) if args.street and k else None
        counts.append(
            len(lidar.sweep(rc, sensor_to_map(ego), rng, ego_to_map=ego, start_pose=start))
        )
    t_static, c_static = time.perf_counter() - t0, time.process_time() - c0

    cast_dirs = lidar.directions() @ sensor_to_map(poses[0])[:3, :3].T
    origin = sensor_to_map(poses[0])[:3, 3]
    n_cast = max(20, args.sweeps // 4)
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(n_cast):
        rc.cast(origin, cast_dirs, lidar.max_range)
    t_cast, c_cast = (time.perf_counter() - t0) / n_cast, (time.process_time() - c0) / n_cast

    dyn = traffic(np.random.default_rng(args.seed + 1), 230.0 + 0.25 * args.sweeps, y)
    n_dyn = max(20, args.sweeps // 4)
    t0, c0 = time.perf_counter(), time.process_time()
    for ego in track(poses[:n_dyn], "sweeps with traffic", unit="sweeps"):
        lidar.sweep(rc, sensor_to_map(ego), rng, dynamic=dyn, ego_to_map=ego)
    t_dyn, c_dyn = (time.perf_counter() - t0) / n_dyn, (time.process_time() - c0) / n_dyn

    rays = 32 * lidar.n_azimuth
    result = {
        "sweeps_per_s": round(args.sweeps / t_static, 2),
        "mrays_per_s": round(rays / t_cast / 1e6, 3),
        "triangles": mesh.n_faces,
        "points_per_sweep": round(float(np.mean(counts)), 1),
        "sweeps_per_cpu_s": round(args.sweeps / c_static, 2),
        "mrays_per_cpu_s": round(rays / c_cast / 1e6, 3),
        "sweeps_per_s_with_traffic": round(1.0 / t_dyn, 2),
        "sweeps_per_cpu_s_with_traffic": round(1.0 / c_dyn, 2),
        "traffic_triangles": dyn.n_faces,
        "tile_build_s": round(t_tile, 3),
        "tiles_built_during_drive": rc.tiles_built - tiles_before,
    }
    print_table(
        "HDL-32E sensor benchmark (one core; CPU-time rows are steadier on a shared machine)",
        ["what", "value"],
        [
            ["city triangles", mesh.n_faces],
            ["mesh build (s)", round(t_mesh, 2)],
            ["raycaster init (s)", round(t_init, 3)],
            ["first tile build + cast (s)", round(t_tile, 3)],
            ["sweeps timed", args.sweeps],
            ["tiles built during the drive", rc.tiles_built - tiles_before],
            ["full sweeps / s (static)", round(args.sweeps / t_static, 2)],
            ["ms per sweep (static)", round(1000 * t_static / args.sweeps, 2)],
            ["full sweeps / CPU s (static)", round(args.sweeps / c_static, 2)],
            ["raw cast ms per sweep", round(1000 * t_cast, 2)],
            ["million rays / s (raw cast)", round(rays / t_cast / 1e6, 3)],
            ["million rays / CPU s (raw cast)", round(rays / c_cast / 1e6, 3)],
            [f"full sweeps / s with {dyn.n_faces} dynamic triangles", round(1.0 / t_dyn, 2)],
            [f"full sweeps / CPU s with {dyn.n_faces} dynamic triangles", round(1.0 / c_dyn, 2)],
            ["points per sweep (mean)", round(float(np.mean(counts)), 1)],
            ["points per sweep (min..max)", f"{min(counts)}..{max(counts)}"],
        ],
    )
    print(json.dumps(result))


if __name__ == "__main__":
    main()
