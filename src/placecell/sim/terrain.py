"""Smooth terrain: a sum of a few long plane waves, so slopes stay drivable (a few per cent).

Roads, sidewalks, buildings and the ego pose all read their height from the same analytic
function, so the road follows the hills exactly and the pose pitch matches the slope.

>>> import numpy as np
>>> t = Terrain.random(5.0, (300.0, 800.0), np.random.default_rng(0))
>>> t.height(np.zeros((1, 2))).shape
(1,)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from placecell.sim.meshes import CONCRETE, GRASS, SOIL, Mesh, heightfield

__all__ = ["Terrain"]

GROUND_DROP = 0.06  # the bare ground lies this far below the road surface


@dataclass(frozen=True)
class Terrain:
    """z(x, y) = sum_i amp_i * sin(k_i . (x, y) + phase_i); ``k`` (n,2) wave vectors (rad/m)."""

    amp: np.ndarray
    k: np.ndarray
    phase: np.ndarray

    @staticmethod
    def random(
        amplitude: float, wavelength: tuple[float, float], rng: np.random.Generator, waves: int = 4
    ) -> Terrain:
        lam = rng.uniform(*wavelength, waves)
        ang = rng.uniform(0.0, np.pi, waves)
        k = (2 * np.pi / lam)[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)
        amp = amplitude * rng.uniform(0.5, 1.0, waves) / np.sqrt(waves)
        return Terrain(amp, k, rng.uniform(0.0, 2 * np.pi, waves))

    def height(self, xy: np.ndarray) -> np.ndarray:
        """Surface height (m) at (...,2) points."""
        arg = np.asarray(xy, dtype=np.float64) @ self.k.T + self.phase
        return np.sin(arg) @ self.amp

    def gradient(self, xy: np.ndarray) -> np.ndarray:
        """(...,2) height gradient dz/dx, dz/dy."""
        arg = np.asarray(xy, dtype=np.float64) @ self.k.T + self.phase
        return (np.cos(arg) * self.amp) @ self.k

    def mesh(
        self,
        extent: tuple[float, float],
        ground: str,
        rng: np.random.Generator,
        pad: float = 80.0,
        step: float = 6.0,
    ) -> Mesh:
        """The bare ground around and under everything, ``pad`` metres beyond the map extent."""
        x0, y0 = -pad, -pad
        nx = int(np.ceil((extent[0] + 2 * pad) / step)) + 1
        ny = int(np.ceil((extent[1] + 2 * pad) / step)) + 1
        gx, gy = np.meshgrid(x0 + step * np.arange(nx), y0 + step * np.arange(ny))
        z = self.height(np.stack([gx, gy], axis=-1)) - GROUND_DROP
        base = CONCRETE if ground == "paved" else GRASS
        mat = np.where(rng.random((ny - 1, nx - 1)) < 0.15, SOIL, base).astype(np.uint8)
        return heightfield(x0, y0, step, z, mat)
