"""Lighting golden model: N.L, the three specular variants on known vectors, colours, clamping."""

import numpy as np
import pytest

from model.lighting import LightingError, Material, phong_terms, shade

S = np.sqrt(0.5)


def one(v):
    return np.asarray([v], dtype=float)


def test_ndotl_is_cosine_of_angle_and_clamped_at_zero():
    N = np.array([[0, 0, 1.0]] * 3)
    L = np.array([[[0, 0, 5.0]], [[1.0, 0, 1.0]], [[0, 0, -1.0]]])  # 0, 45, 180 degrees
    V = N.copy()
    ndotl, _ = phong_terms(N, L, V, "phong", 1)
    np.testing.assert_allclose(ndotl[:, 0], [1.0, S, 0.0], atol=1e-12)


def test_three_specular_variants_on_known_vectors():
    # N = z, L at 45 degrees in the xz plane, V at 30 degrees on the other side.
    N = one([0, 0, 1])
    L = np.array([[[1.0, 0, 1.0]]])
    a = np.radians(30)
    V = one([-np.sin(a), 0, np.cos(a)])
    h = 4.0
    # Phong: R = 2(N.L)N - L = (-S, 0, S); R.V = S sin30 + S cos30
    rv = S * np.sin(a) + S * np.cos(a)
    # Blinn: H = normalize(L + V); N.H = cos of the half angle between them, (45 - 30)/2 off z
    nh = np.cos(np.radians((45 - 30) / 2))
    # seed: V.L = cos(45 + 30)
    vl = np.cos(np.radians(75))
    for model, x in (("phong", rv), ("blinn", nh), ("seed", vl)):
        _, spec = phong_terms(N, L, V, model, h)
        assert spec[0, 0] == pytest.approx(x**h, rel=1e-12), model


def test_specular_not_gated_by_ndotl_and_negative_x_clamps_to_zero():
    N = one([0, 0, 1])
    L = np.array([[[0, 0, -1.0]]])  # light behind the surface
    V = one([0, 0, -1])  # eye behind too: V.L = 1
    ndotl, spec = phong_terms(N, L, V, "seed", 8)
    assert ndotl[0, 0] == 0.0 and spec[0, 0] == pytest.approx(1.0)
    V2 = one([0, 0, 1])  # V.L = -1 -> max(0, X) = 0
    _, spec2 = phong_terms(N, L, V2, "seed", 8)
    assert spec2[0, 0] == 0.0


def test_zero_vectors_contribute_nothing_and_make_no_nan():
    N = np.array([[0, 0, 1.0], [0, 0, 0]])
    L = np.array([[[0, 0, 0.0]], [[0, 0, 1.0]]])
    V = np.array([[0, 0, 1.0], [0, 0, 1.0]])
    for model in ("phong", "blinn", "seed"):
        ndotl, spec = phong_terms(N, L, V, model, 2)
        assert np.all(np.isfinite(ndotl)) and np.all(np.isfinite(spec))
        assert ndotl[0, 0] == 0 and ndotl[1, 0] == 0
        assert spec[0, 0] == 0
    _, spec = phong_terms(N, np.array([[[0, 0, -1.0]], [[0, 0, -1.0]]]), -V, "blinn", 2)
    assert np.all(np.isfinite(spec))  # L + V = 0 -> H = 0


def test_red_surface_under_blue_light_is_black():
    mat = Material(ambient=[1, 0, 0], diffuse=[1, 0, 0], specular=[1, 0, 0], shininess=1)
    N = one([0, 0, 1])
    out = shade(N, np.array([[[0, 0, 1.0]]]), N, [[0, 0, 1.0]], [0, 0, 1.0], mat, "blinn")
    np.testing.assert_array_equal(out, [[0, 0, 0]])
    # the same surface under white light is red
    out = shade(N, np.array([[[0, 0, 1.0]]]), N, [[1, 1, 1.0]], [0, 0, 0], mat, "blinn")
    assert out[0, 0] == 1.0 and out[0, 1] == 0 and out[0, 2] == 0


def test_lights_add_per_channel_and_ambient_is_separate():
    mat = Material(ambient=[0.5, 0.5, 0.5], diffuse=[0.5, 0.5, 0.5], specular=[0, 0, 0])
    N = one([0, 0, 1])
    L = np.array([[[0, 0, 1.0], [1.0, 0, 1.0]]])  # N.L = 1 and S
    lights = [[0.2, 0, 0], [0, 0.4, 0]]
    out = shade(N, L, N, lights, [0.1, 0.2, 0.3], mat)
    expected = 0.5 * np.array([0.1, 0.2, 0.3]) + 0.5 * (
        np.array([0.2, 0, 0]) * 1 + np.array([0, 0.4, 0]) * S
    )
    np.testing.assert_allclose(out[0], expected, atol=1e-12)


def test_result_clamped_to_unit_range():
    mat = Material(ambient=[1, 1, 1], diffuse=[1, 1, 1], specular=[1, 1, 1], shininess=1)
    N = one([0, 0, 1])
    L = np.array([[[0, 0, 1.0]] * 3])
    out = shade(N, L, N, [[1, 1, 1]] * 3, [1, 1, 1], mat)
    np.testing.assert_array_equal(out, [[1, 1, 1]])


def test_bad_inputs_raise_named_errors():
    with pytest.raises(LightingError, match="shininess"):
        Material(shininess=0.5)
    with pytest.raises(LightingError, match="diffuse"):
        Material(diffuse=[1, 2])
    with pytest.raises(LightingError, match="specular model"):
        phong_terms(one([0, 0, 1]), np.zeros((1, 1, 3)), one([0, 0, 1]), "cook")
