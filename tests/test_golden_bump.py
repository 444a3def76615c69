"""Bump golden model: height maps to normals, DOT3 expansion, tangent frames."""

import numpy as np
import pytest

from model.bump import (
    BumpError,
    encode_normal_u8,
    expand_normal_u8,
    height_to_normals,
    tangent_to_world,
    world_to_tangent,
)


@pytest.mark.parametrize("wrap", [True, False])
def test_flat_height_field_leaves_normal_unchanged(wrap):
    n = height_to_normals(np.full((9, 7), 0.37), strength=5.0, wrap=wrap)
    assert n.shape == (9, 7, 3)
    np.testing.assert_array_equal(n, np.broadcast_to([0.0, 0.0, 1.0], n.shape))


def test_slope_gives_analytic_normal():
    a = 0.25  # height rises by a per texel along x
    s = 2.0
    h = a * np.arange(8)[None, :].repeat(6, 0)
    n = height_to_normals(h, strength=s, wrap=False)
    expected = np.array([-s * a, 0.0, 1.0]) / np.hypot(s * a, 1.0)
    np.testing.assert_allclose(n[:, 1:-1], np.broadcast_to(expected, n[:, 1:-1].shape))
    # a slope down the rows tilts the normal along -y
    n2 = height_to_normals(h.T.copy(), strength=s, wrap=False)
    np.testing.assert_allclose(n2[1:-1, :, 1], -s * a / np.hypot(s * a, 1.0))
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0)


def test_wrap_uses_opposite_edge():
    h = np.zeros((4, 4))
    h[:, 3] = 1.0  # texel x=0's left neighbour (wrapped) is x=3
    n = height_to_normals(h, 1.0, wrap=True)
    assert n[0, 0, 0] > 0  # dh/dx = (h[1] - h[3]) / 2 = -0.5 -> nx = +0.5 before normalizing
    n2 = height_to_normals(h, 1.0, wrap=False)
    assert n2[0, 0, 0] == 0


def test_expand_normal_u8_has_no_exact_zero():
    e = expand_normal_u8(np.array([0, 127, 128, 255], dtype=np.uint8))
    np.testing.assert_allclose(e, [-1.0, -1 / 255, 1 / 255, 1.0])
    assert np.all(e != 0)
    n = np.array([[0.0, 0.0, 1.0], [0.6, -0.8, 0.0]])
    back = expand_normal_u8(encode_normal_u8(n))
    assert np.max(np.abs(back - n)) <= 1 / 255 + 1e-12


def test_tangent_frame_round_trip():
    rng = np.random.default_rng(1)
    N = rng.normal(size=(50, 3))
    T = rng.normal(size=(50, 3))
    B = np.cross(N, T)
    v = rng.normal(size=(50, 3))
    back = tangent_to_world(world_to_tangent(v, T, B, N), T, B, N)
    np.testing.assert_allclose(back, v, atol=1e-12)
    # tangent-space (0, 0, 1) is the (unit) surface normal
    up = tangent_to_world(np.tile([0, 0, 1.0], (50, 1)), T, B, N)
    np.testing.assert_allclose(up, N / np.linalg.norm(N, axis=1, keepdims=True), atol=1e-12)


def test_bad_height_map():
    with pytest.raises(BumpError, match="2-D"):
        height_to_normals(np.zeros(5), 1.0)
    with pytest.raises(BumpError, match="NaN"):
        height_to_normals(np.full((2, 2), np.nan), 1.0)
