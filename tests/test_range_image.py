"""Range-image projection and the yaw-invariant range-image encoder."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from placecell.models.range_image import HDL32E_COLS, HDL32E_ROWS, RangeImageEncoder, range_image

BEAM_STEP = (10.67 + 30.67) / 31  # degrees between HDL-32E beams


def beam_point(ring: int, azimuth_deg: float, rng: float, with_ring: bool = True) -> list[float]:
    """A return of beam ``ring`` at an azimuth (degrees, counter-clockwise from +x) and range."""
    elev = np.deg2rad(-30.67 + ring * BEAM_STEP)
    az = np.deg2rad(azimuth_deg)
    xyz = rng * np.array([np.cos(elev) * np.cos(az), np.cos(elev) * np.sin(az), np.sin(elev)])
    return [*xyz, 50.0, float(ring) if with_ring else -1.0]


def test_projection_places_points_at_their_row_and_column() -> None:
    pts = np.array(
        [
            beam_point(31, 0.0, 10.0),  # highest beam, forward → row 0, column 528
            beam_point(0, 90.0, 20.0),  # lowest beam, left → row 31, column 264
            beam_point(12, -90.0, 30.0),  # right → row 19, column 792
            beam_point(
                20, 179.9, 40.0, with_ring=False
            ),  # no ring: elevation bins it → row 11, column 0
            beam_point(
                20, 179.9, 45.0, with_ring=False
            ),  # same pixel, farther: the nearest return wins
        ],
        dtype=np.float32,
    )
    img = range_image(pts)
    assert img.shape == (HDL32E_ROWS, HDL32E_COLS) and img.dtype == np.float32
    assert img[0, 528] == pytest.approx(10.0, rel=1e-5)
    assert img[31, 264] == pytest.approx(20.0, rel=1e-5)
    assert img[19, 792] == pytest.approx(30.0, rel=1e-5)
    assert img[11, 0] == pytest.approx(40.0, rel=1e-5)
    assert (img == -1.0).sum() == img.size - 4  # every other pixel is empty


def test_ring_column_decides_the_row_over_elevation() -> None:
    p = np.array([beam_point(5, 45.0, 12.0)], dtype=np.float32)
    p[0, 4] = 9  # the ring field says beam 9, although the geometry says beam 5
    assert range_image(p)[31 - 9, 396] == pytest.approx(12.0, rel=1e-5)
    assert range_image(p[:, :3])[31 - 5, 396] == pytest.approx(
        12.0, rel=1e-5
    )  # xyz only: elevation


def test_scene_rotation_is_a_column_shift() -> None:
    rng = np.random.default_rng(0)
    n = 3000
    rings = rng.integers(0, 32, n)
    az = (
        rng.integers(0, HDL32E_COLS, n) * 360.0 / HDL32E_COLS + 0.1
    )  # inside a column, off its edges
    pts = np.array(
        [beam_point(int(r), a, d) for r, a, d in zip(rings, az, rng.uniform(2, 60, n))],
        dtype=np.float32,
    )
    shifted = pts.copy()
    step = 13
    rot = np.deg2rad(step * 360.0 / HDL32E_COLS)
    c, s = np.cos(rot), np.sin(rot)
    shifted[:, 0], shifted[:, 1] = c * pts[:, 0] - s * pts[:, 1], s * pts[:, 0] + c * pts[:, 1]
    np.testing.assert_allclose(
        range_image(shifted), np.roll(range_image(pts), -step, axis=1), rtol=1e-5
    )


def test_bad_points_are_refused() -> None:
    with pytest.raises(ValueError, match=r"\(N, >=3\)"):
        range_image(np.zeros((4, 2), dtype=np.float32))
    with pytest.raises(ValueError, match=r"\(B, 1, 32, W\)"):
        RangeImageEncoder()(torch.zeros(1, 1, 16, 64))
    with pytest.raises(ValueError, match="pooling"):
        RangeImageEncoder(pooling="max")  # type: ignore[arg-type]


@pytest.mark.parametrize("pooling", ["gem", "netvlad"])
def test_encoder_shape_norm_and_yaw_invariance(pooling: str) -> None:
    torch.manual_seed(0)
    enc = RangeImageEncoder(
        embedding_dim=32, feature_dim=64, channels=(8, 16, 32, 32, 64), pooling=pooling
    ).eval()  # type: ignore[arg-type]
    images = torch.rand(2, 1, HDL32E_ROWS, 128) * 60
    images[:, :, :4] = -1.0  # empty rows, as the sky gives
    with torch.no_grad():
        out = enc(images)
        rolled = enc(torch.roll(images, shifts=37, dims=3))
        other = enc(torch.rand(1, 1, HDL32E_ROWS, 128) * 60)
    assert out.shape == (2, 32)
    torch.testing.assert_close(out.norm(dim=1), torch.ones(2))
    torch.testing.assert_close(rolled, out, atol=1e-5, rtol=1e-4)
    assert (out[0] - other[0]).abs().max() > 1e-3  # invariance is not a constant output


def test_full_size_encoder_parameter_count_and_unnormalised_output() -> None:
    torch.manual_seed(0)
    enc = RangeImageEncoder(normalize=False).eval()
    n_params = sum(p.numel() for p in enc.parameters())
    print(f"RangeImageEncoder() parameters: {n_params:,}")
    assert 500_000 < n_params < 2_000_000  # a small model: defaults give ~1.2 M
    img = torch.from_numpy(
        range_image(np.random.default_rng(1).normal(0, 20, (4000, 3)).astype(np.float32))
    )
    with torch.no_grad():
        out = enc(img[None, None])
    assert out.shape == (1, 256)
    assert not torch.allclose(out.norm(dim=1), torch.ones(1))


def test_encoder_is_deterministic_under_a_seed() -> None:
    outs = []
    for _ in range(2):
        torch.manual_seed(7)
        enc = RangeImageEncoder(embedding_dim=16, feature_dim=32, channels=(8, 8, 8, 8, 8)).eval()
        with torch.no_grad():
            outs.append(enc(torch.full((1, 1, 32, 64), 5.0)))
    torch.testing.assert_close(outs[0], outs[1], rtol=0, atol=0)
