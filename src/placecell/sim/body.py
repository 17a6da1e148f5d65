"""The ego car's attitude: heading on the terrain, and the body's pitch and roll on top of it.

A pose's rotation puts x along the heading and z along the terrain normal; with the
``pitch_roll`` effect the body then pitches with the longitudinal acceleration (nose down when
braking), rolls with the lateral one (outwards in a curve) and leans towards the kerb on the
carriageway's crossfall. Gradients from Gillespie, *Fundamentals of Vehicle Dynamics* (1992);
crossfall from the AASHTO Green Book.

>>> q = matrix_to_quat(np.eye(3)[None])
>>> q.round(6).tolist()
[[1.0, 0.0, 0.0, 0.0]]
"""

from __future__ import annotations

import numpy as np

__all__ = ["body_tilt", "rotation", "matrix_to_quat", "ROLL_PER_G", "PITCH_PER_G", "CROSSFALL"]

ROLL_PER_G, PITCH_PER_G = np.deg2rad(5.0), np.deg2rad(2.0)  # body roll and pitch gradients
CROSSFALL = 0.02  # the carriageway falls 2 % towards the kerb
G = 9.81


def body_tilt(world, speed: np.ndarray, yaw: np.ndarray, rate_hz: float) -> np.ndarray:
    """(T,3,3) body rotations in the ego frame: pitch from the longitudinal acceleration (nose
    down when braking), roll from the lateral one (outwards in a curve) and from the crossfall
    of the carriageway (down towards the kerb), smoothed over 0.25 s as a suspension would."""
    dt = 1.0 / rate_hz
    kernel = np.ones(5) / 5.0
    a_long = np.convolve(np.gradient(speed, dt), kernel, mode="same")
    a_lat = np.convolve(speed * np.gradient(np.unwrap(yaw), dt), kernel, mode="same")
    pitch = -PITCH_PER_G * a_long / G
    roll = ROLL_PER_G * a_lat / G + world.network.drive_side * np.arctan(CROSSFALL)
    cp, sp, cr, sr = np.cos(pitch), np.sin(pitch), np.cos(roll), np.sin(roll)
    ry = np.zeros((len(speed), 3, 3))
    ry[:, 0, 0], ry[:, 0, 2], ry[:, 1, 1], ry[:, 2, 0], ry[:, 2, 2] = cp, sp, 1.0, -sp, cp
    rx = np.zeros((len(speed), 3, 3))
    rx[:, 0, 0], rx[:, 1, 1], rx[:, 1, 2], rx[:, 2, 1], rx[:, 2, 2] = 1.0, cr, -sr, sr, cr
    return ry @ rx


def rotation(
    world, xy: np.ndarray, forward: np.ndarray, tilt: np.ndarray | None = None
) -> np.ndarray:
    """(T,4) quaternions w, x, y, z: x along the heading, z along the terrain normal, then the
    body ``tilt`` (T,3,3) in the ego frame if given."""
    grad = world.terrain.gradient(xy)
    up = np.column_stack([-grad, np.ones(len(xy))])
    up /= np.linalg.norm(up, axis=1, keepdims=True)
    f = np.column_stack([forward, np.einsum("ij,ij->i", grad, forward)])
    f -= up * np.einsum("ij,ij->i", f, up)[:, None]
    f /= np.linalg.norm(f, axis=1, keepdims=True)
    left = np.cross(up, f)
    frame = np.stack([f, left, up], axis=2)
    return matrix_to_quat(frame if tilt is None else frame @ tilt)


def matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """(T,3,3) proper rotations to (T,4) quaternions w, x, y, z with w >= 0.

    Shepperd's method: each row is computed from the largest of 4w², 4x², 4y², 4z², so a
    heading of 180° (w near 0) is as exact as any other.
    """
    m = np.asarray(m, dtype=np.float64).reshape(-1, 3, 3)
    d0, d1, d2 = m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]
    cand = np.stack([1 + d0 + d1 + d2, 1 + d0 - d1 - d2, 1 - d0 + d1 - d2, 1 - d0 - d1 + d2], 1)
    k = np.argmax(cand, axis=1)
    r = np.sqrt(cand[np.arange(len(m)), k]) / 2  # the largest component, >= 1/2
    wx, wy, wz = m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1]
    xy, xz, yz = m[:, 0, 1] + m[:, 1, 0], m[:, 0, 2] + m[:, 2, 0], m[:, 1, 2] + m[:, 2, 1]
    f = 4 * r
    rows = np.stack(
        [
            np.stack([r, wx / f, wy / f, wz / f], 1),
            np.stack([wx / f, r, xy / f, xz / f], 1),
            np.stack([wy / f, xy / f, r, yz / f], 1),
            np.stack([wz / f, xz / f, yz / f, r], 1),
        ]
    )
    q = rows[k, np.arange(len(m))]
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    return q / np.linalg.norm(q, axis=1, keepdims=True)
