"""The lighting unit's integer model against exact arithmetic and the float golden model
(model.lighting / model.bump): expansion, renormalization, power, per-term and final
colour error bounds, the cost of not renormalizing, and parameter errors."""

from fractions import Fraction

import numpy as np
import pytest

from model import lighting_int as li
from model.bump import height_to_normals
from model.lighting import Material, normalize, phong_terms, shade

LSB17 = 2.0**-17


def rand_vectors(rng, shape, lo=0.3, hi=1.99):
    """Random directions with random lengths, as signed 2.16 raw (components < 2)."""
    v = rng.normal(size=(*shape, 3))
    v /= np.abs(v).max(axis=-1, keepdims=True)
    v *= rng.uniform(lo, hi, size=(*shape, 1))
    return li.VEC_IN.to_raw(v)


def random_config(rng, n_lights, shininess=None, full_range=False):
    if full_range:
        return li.LightingConfig(
            ambient=rng.integers(0, 1 << 14, 3),
            light_rgb=rng.integers(0, 1 << 14, (n_lights, 3)),
            mat_ambient=rng.integers(0, 1 << 13, 3),
            mat_diffuse=rng.integers(0, 1 << 13, 3),
            mat_specular=rng.integers(0, 1 << 13, 3),
            shininess=int(rng.integers(1, 256)) if shininess is None else shininess,
            strength=int(rng.integers(0, 1 << 16)),
        )
    # "ordinary" settings: reflectances and light colours in [0, 1]
    return li.LightingConfig.from_float(
        ambient=rng.uniform(0, 0.3, 3),
        light_rgb=rng.uniform(0, 1, (n_lights, 3)),
        mat_ambient=rng.uniform(0, 1, 3),
        mat_diffuse=rng.uniform(0, 1, 3),
        mat_specular=rng.uniform(0, 1, 3),
        shininess=int(rng.integers(1, 129)) if shininess is None else shininess,
    )


def float_colour(cfg, N, L, V, specular):
    """The golden model on the real values the unit's inputs and registers hold."""
    f = cfg.to_float()
    mat = Material(
        ambient=f["mat_ambient"],
        diffuse=f["mat_diffuse"],
        specular=f["mat_specular"],
        shininess=min(f["shininess"], 128.0),
    )
    ndotl, spec = phong_terms(N, L, V, specular, mat.shininess)
    col = shade(N, L, V, f["light_rgb"], f["ambient"], mat, specular)
    return ndotl, spec, col


# --------------------------------------------------------------------------- expansion


def test_texel_expansion_exhaustive_is_correctly_rounded():
    x = np.arange(256)
    got = li.expand_texel(x)
    for xi, g in zip(x, got):
        exact = Fraction(2 * int(xi) - 255, 255) * 65536
        assert abs(Fraction(int(g)) - exact) < Fraction(1, 2), xi  # nearest, no ties exist
    assert got[0] == -65536 and got[255] == 65536
    assert got[127] == -257 and got[128] == 257  # no zero: 2x - 255 is odd
    assert np.all(np.diff(got) > 0)
    with pytest.raises(li.FixedRangeError):
        li.expand_texel([256])


# --------------------------------------------------------------------------- renormalization


@pytest.mark.parametrize("scale", [1.0, 0.3, 1e-2, 1e-3])
def test_renormalize_error_bound(scale):
    rng = np.random.default_rng(3)
    v = rng.normal(size=(50000, 3))
    v *= rng.uniform(0.2, 1.15, (50000, 1)) * scale  # components up to ~1.99
    raw = li.VEC_IN.to_raw(np.clip(v, -1.99, 1.99))
    raw = raw[np.any(raw != 0, axis=1)]
    u = li.renormalize(raw) * LSB17
    ref = normalize(raw.astype(np.float64))
    err = np.abs(u - ref).max() / LSB17
    assert err <= 1.5, err  # measured 0.96-1.0 LSB of signed 1.17 (Newton step: 1.8)
    assert np.abs(np.linalg.norm(u, axis=1) - 1).max() <= 1.5 * LSB17  # measured 1.19


def test_renormalize_extremes():
    raw = np.array(
        [
            [0, 0, 0],
            [1, 0, 0],
            [0, -1, 0],
            [131071, 131071, 131071],
            [-131072, -131072, -131072],
            [131071, 0, 0],
            [0, 0, -131072],
        ]
    )
    u = li.renormalize(raw)
    assert np.array_equal(u[0], [0, 0, 0])  # zero stays zero, no garbage
    assert np.array_equal(u[1], [li.UNIT_MAX, 0, 0])
    assert np.array_equal(u[2], [0, -li.UNIT_MAX, 0])
    d = 1 / np.sqrt(3) / LSB17
    assert np.all(np.abs(np.abs(u[3:5]) - d) <= 2)
    assert np.array_equal(u[5], [li.UNIT_MAX, 0, 0]) and np.array_equal(u[6], [0, 0, -li.UNIT_MAX])


def test_rsqrt_interpolation_over_every_mantissa_bin():
    """``g - 1/2`` (0.18) from table + interpolation against the exact value for mantissas
    across all 768 used bins, and the table fits the RTL's 36-bit block RAM word."""
    base, step = li.rsqrt_table()
    assert base.max() < 1 << li.RSQRT_FRAC and step.max() < 1 << 14
    assert np.all(base[:256] == 0) and np.all(step[:256] == 0)  # zero vector -> zero
    sn = np.arange(1 << 34, 1 << 36, 4099, dtype=np.int64)
    rb, ib = li.RSQRT_INTERP_BITS, li.RSQRT_INDEX_BITS
    idx, r = sn >> (36 - ib), (sn >> (36 - ib - rb)) & ((1 << rb) - 1)
    gq = base[idx] - ((step[idx] * r + (1 << (rb - 1))) >> rb)
    gm = (gq + 8) >> 4
    exact = (0.5 / np.sqrt(sn / 2.0**36) - 0.5) * 2**18
    assert np.abs(gm - exact).max() <= 0.8  # measured 0.75 LSB of 0.18


# --------------------------------------------------------------------------- height map


def test_height_normals_match_golden_on_a_real_texture():
    from skimage.data import brick

    h8 = brick()[:64, :64].astype(np.int64)
    strength = 6.0
    golden = height_to_normals(h8 / 255.0, strength, wrap=True)
    hl, hr = np.roll(h8, 1, axis=1), np.roll(h8, -1, axis=1)
    hu, hd = np.roll(h8, 1, axis=0), np.roll(h8, -1, axis=0)
    s_raw = int(li.STRENGTH.to_raw(strength))
    n = li.renormalize(li.height_normal(hl.ravel(), hr.ravel(), hu.ravel(), hd.ravel(), s_raw))
    err = np.abs(n * LSB17 - golden.reshape(-1, 3)).max() / LSB17
    assert err <= 3.0, err
    # a flat field is exactly (0, 0, 1), whatever the strength
    flat = li.renormalize(li.height_normal([9], [9], [200], [200], (1 << 16) - 1))
    assert np.array_equal(flat[0], [0, 0, li.UNIT_MAX])


def test_height_normal_block_shift_keeps_16_bits():
    rng = np.random.default_rng(4)
    h = rng.integers(0, 256, (4, 20000))
    s = rng.integers(0, 1 << 16, 20000)
    raw = np.concatenate(
        [li.height_normal(*h[:, i : i + 1], int(s[i])) for i in range(0, 20000, 97)]
    )
    peak = np.abs(raw).max(axis=1)
    assert np.all((peak >= 1 << 15) & (peak <= 1 << 16))


# --------------------------------------------------------------------------- power


def test_power_against_float():
    x = np.arange(0, 1 << 17, 37)
    for h in (1, 2, 3, 7, 16, 100, 128, 129, 200, 255):
        got = li.power(x, h) * LSB17
        ref = (x * LSB17) ** h
        err = np.abs(got - ref).max()
        # log2 / exp2 tables with interpolation: 4.02 LSB at h = 255 (every x, every h
        # 1..255 checked when the bound was set; the worst ratio to it is 0.98, at h = 40)
        assert err <= (0.6 + h / 60) * LSB17, (h, err / LSB17)
    assert np.array_equal(li.power(x, 1), x)
    # the tables fit the RTL's block RAM words (base 22 bits beside a 13-bit step)
    lb, ls = li.log2_table()
    eb, es = li.exp2_table()
    assert lb.max() < 1 << li.LOG_FRAC and ls.max() < 1 << 13
    assert ((1 << li.EXP_FRAC) - eb).max() < 1 << 22 and es.max() < 1 << 13
    # every x near 1 (where h * dL matters most) at h = 255
    xs = np.arange((1 << 17) - 4096, 1 << 17)
    err = np.abs(li.power(xs, 255) - (xs * LSB17) ** 255 / LSB17).max()
    assert err <= 0.6 + 255 / 60, err
    assert li.power([0], 255)[0] == 0 and li.power([li.UNIT_MAX], 0)[0] == li.ONE


# --------------------------------------------------------------------------- error bounds


@pytest.mark.parametrize("specular", li.SPECULAR_MODELS)
def test_error_bounds_against_float_model(specular):
    """Per term and final colour, random inputs, h in 1..128, ordinary materials."""
    rng = np.random.default_rng({"phong": 1, "blinn": 2, "seed": 3}[specular])
    n = 20000
    worst = {"ndotl": 0.0, "spec": 0.0, "colour": 0}
    for trial in range(6):
        cfg = random_config(rng, 2, shininess=[1, 8, 32, 64, 100, 128][trial])
        L = rand_vectors(rng, (n, 2))
        V = rand_vectors(rng, (n,))
        tex = rng.integers(0, 256, (n, 3))
        r = li.light_fragments(cfg, L, V, texel=tex, specular=specular)
        N = li.expand_texel(tex) / 65536.0
        ndotl, spec, col = float_colour(cfg, N, L / 65536.0, V / 65536.0, specular)
        worst["ndotl"] = max(worst["ndotl"], np.abs(r.ndotl * LSB17 - ndotl).max() / LSB17)
        worst["spec"] = max(worst["spec"], np.abs(r.spec * LSB17 - spec).max() * 255)
        gold = np.clip(np.floor(col * 255 + 0.5), 0, 255)
        worst["colour"] = max(worst["colour"], int(np.abs(r.color - gold).max()))
    assert worst["ndotl"] <= 3.0, worst  # LSB of 0.17: measured 2.3
    assert worst["spec"] <= {"phong": 1.5, "blinn": 1.5, "seed": 1.0}[specular], worst  # 8-bit LSB
    assert worst["colour"] <= 2, worst


def test_final_colour_error_height_source():
    rng = np.random.default_rng(9)
    n = 20000
    cfg = li.LightingConfig.from_float(
        ambient=0.1,
        light_rgb=[[1, 0.8, 0.6], [0.2, 0.4, 1]],
        mat_ambient=0.8,
        mat_diffuse=0.9,
        mat_specular=0.7,
        shininess=40,
        strength=7.5,
    )
    hts = rng.integers(0, 256, (n, 4))
    L = rand_vectors(rng, (n, 2))
    V = rand_vectors(rng, (n,))
    r = li.light_fragments(cfg, L, V, heights=hts, specular="blinn")
    s = cfg.to_float()["strength"]
    N = np.stack(
        [-s * (hts[:, 1] - hts[:, 0]) / 510, -s * (hts[:, 3] - hts[:, 2]) / 510, np.ones(n)], axis=1
    )
    _, _, col = float_colour(cfg, N, L / 65536.0, V / 65536.0, "blinn")
    assert np.abs(r.color - np.floor(col * 255 + 0.5)).max() <= 2


def unit_texels(rng, n):
    """A realistic normal map: unit normals within ~60 degrees of +z, as 8-bit texels."""
    from model.bump import encode_normal_u8

    v = rng.normal(size=(n, 3))
    v[:, 2] = np.abs(v[:, 2]) + 1.2
    return encode_normal_u8(v / np.linalg.norm(v, axis=1, keepdims=True))


@pytest.mark.parametrize("theta,min_max_err,min_mean_err", [(0, 3, 0.05), (60, 20, 3.0)])
def test_skipping_renormalization_costs_measurably(theta, min_max_err, min_mean_err):
    """The iterator interpolates unit vertex vectors: halfway between two vectors theta
    apart the length is cos(theta/2). Without renormalization (the model's what-if) the
    colour moves by tens of LSB at 60 degrees, and even at 0 degrees the 8-bit normal
    texel's length error shows in the highlight; with it, the error stays <= 2 LSB."""
    rng = np.random.default_rng(5)
    n = 20000
    cfg = li.LightingConfig.from_float(
        ambient=0.0,
        light_rgb=[[1, 1, 1]],
        mat_ambient=0,
        mat_diffuse=1.0,
        mat_specular=0.5,
        shininess=16,
    )
    t = np.radians(theta)

    def halfway(a):
        p = np.cross(a, rng.normal(size=a.shape))
        p /= np.linalg.norm(p, axis=1, keepdims=True)
        return (a + a * np.cos(t) + p * np.sin(t)) / 2

    a = rng.normal(size=(n, 3))
    L = li.VEC_IN.to_raw(halfway(a / np.linalg.norm(a, axis=1, keepdims=True))[:, None, :])
    V = li.VEC_IN.to_raw(halfway(np.tile([0.0, 0.0, 1.0], (n, 1))))
    tex = unit_texels(rng, n)
    good = li.light_fragments(cfg, L, V, texel=tex, specular="blinn")
    bad = li.light_fragments(cfg, L, V, texel=tex, specular="blinn", renormalize_inputs=False)
    err = np.abs(good.color.astype(int) - bad.color)
    assert err.max() >= min_max_err and err.mean() >= min_mean_err, (err.max(), err.mean())
    _, _, col = float_colour(cfg, li.expand_texel(tex) / 65536.0, L / 65536.0, V / 65536.0, "blinn")
    assert np.abs(good.color - np.floor(col * 255 + 0.5)).max() <= 2


# --------------------------------------------------------------------------- parameters


def test_config_errors_name_the_field():
    ok = dict(
        ambient=0.1,
        light_rgb=[[1, 1, 1]],
        mat_ambient=0.5,
        mat_diffuse=0.5,
        mat_specular=0.5,
        shininess=10,
    )
    li.LightingConfig.from_float(**ok)
    with pytest.raises(li.LightingConfigError, match="mat_diffuse.*range"):
        li.LightingConfig.from_float(**{**ok, "mat_diffuse": 2.5})
    with pytest.raises(li.LightingConfigError, match="light_rgb"):
        li.LightingConfig.from_float(**{**ok, "light_rgb": [[5, 0, 0]]})
    with pytest.raises(li.LightingConfigError, match="shininess 0"):
        li.LightingConfig.from_float(**{**ok, "shininess": 0})
    with pytest.raises(li.LightingConfigError, match="shininess 256"):
        li.LightingConfig.from_float(**{**ok, "shininess": 256})
    with pytest.raises(li.LightingConfigError, match="integer exponent"):
        li.LightingConfig.from_float(**{**ok, "shininess": 2.5})
    with pytest.raises(li.LightingConfigError, match="n_lights=5"):
        li.LightingConfig.from_float(**{**ok, "light_rgb": np.ones((5, 3)) * 0.5})
    with pytest.raises(li.LightingConfigError, match="strength"):
        li.LightingConfig.from_float(**{**ok, "strength": -1})
    with pytest.raises(li.LightingConfigError, match="specular model 'gouraud'"):
        li.check_params(1, "gouraud", "map")
    cfg = li.LightingConfig.from_float(**ok)
    with pytest.raises(li.FixedRangeError, match="light vector"):
        li.light_fragments(cfg, np.full((1, 1, 3), 1 << 17), np.ones((1, 3)), texel=[[1, 2, 3]])
