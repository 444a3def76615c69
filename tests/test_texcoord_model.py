"""model.texcoord_int against exact quotients and the float LOD formula (vectorized)."""

import numpy as np
import pytest

from model import texcoord_int as ti
from model.errors import AkcelError, ConfigError

DERIVS = ("nux", "nvx", "nuy", "nvy")


def test_reciprocal_error_below_2_pow_minus_31():
    rng = np.random.default_rng(1)
    mf = np.concatenate(
        [
            rng.integers(0, 1 << 38, 1_000_000),
            np.arange(1 << 16),  # m just above 1, where r is largest
            (1 << 38) - 1 - np.arange(1 << 16),  # m just below 2
            np.arange(512) << 29,  # every segment's first point
            ((np.arange(1, 513) << 29) - 1),  # and its last
        ]
    )
    r = ti.reciprocal(mf)
    exact = 1.0 / (1.0 + mf / 2.0**38)
    err = np.abs(r / 2.0**ti.R_FRAC - exact)
    assert err.max() < 2.0**-31
    assert r.max() < 1 << ti.R_FRAC  # r < 1: the 0.34 format holds it


def _quotient(uq, q):
    return (uq / 2.0**32) / (q / 2.0**38)


def test_divide_error_bound_in_the_contract_range():
    rng = np.random.default_rng(2)
    n = 1_000_000
    q = np.round(np.exp2(rng.uniform(-12, 0, n)) * 2**38).astype(np.int64)
    q[:4] = [1 << 26, 1 << 38, (1 << 26) + 1, (1 << 38) - 1]
    uq = np.round(rng.uniform(-64, 64, n) * q / 2**6).astype(np.int64)
    out = ti.texcoord(q, uq, -uq, *(np.zeros(n, np.int64),) * 4, [ti.TmuLodConfig()])
    for key, num in (("u", uq), ("v", -uq)):
        err = np.abs(out[key] / 2.0**24 - _quotient(num, q))
        assert err.max() < 2.0**-22, f"{key}: {np.log2(err.max())}"


def test_divide_any_positive_q_saturates_out_of_range():
    rng = np.random.default_rng(3)
    n = 400_000
    q = (rng.integers(1, 1 << 39, n) >> rng.integers(0, 39, n)).clip(1)
    uq = rng.integers(-(1 << 39), 1 << 39, n) >> rng.integers(0, 40, n)
    out = ti.texcoord(q, uq, uq, *(np.zeros(n, np.int64),) * 4, [ti.TmuLodConfig()])
    u = out["u"]
    exact = _quotient(uq, q)
    sat = (u == ti.UV_FMT.max_int) | (u == ti.UV_FMT.min_int)
    inside = ~sat
    assert inside.sum() > n // 4 and sat.sum() > n // 10
    assert np.abs(u[inside] / 2.0**24 - exact[inside]).max() < 2.0**-22
    # saturated results have the quotient's sign and a quotient at the format's edge
    assert np.all(np.sign(u[sat]) == np.sign(exact[sat]))
    assert np.all(np.abs(exact[sat]) > 128 - 2.0**-22)
    assert np.all(np.abs(exact[inside]) <= 128)  # -128 exactly may round to -128 + 2**-24


def test_nonpositive_q_gives_zero():
    q = np.array([0, -1, -(1 << 39), -(1 << 20)])
    big = np.full(4, 1 << 40)
    out = ti.texcoord(q, q * 0 + 5, q * 0 - 5, big, big, big, big, [ti.TmuLodConfig(8, 8, 8)])
    assert np.all(out["u"] == 0) and np.all(out["v"] == 0)
    assert np.all(out["level"] == 0) and np.all(out["frac"] == 0)


def random_lod_inputs(rng, n, cfg):
    q = np.round(np.exp2(rng.uniform(-12, 0, n)) * 2**38).astype(np.int64)
    size = np.array([2.0**cfg.lw, 2.0**cfg.lh] * 2)
    # footprints 2**-4 .. 2**(max_level + 2) texels, some derivatives zero
    texels = np.exp2(rng.uniform(-4, cfg.max_level + 2, (n, 4))) * rng.choice([-1, 1], (n, 4))
    texels[rng.random((n, 4)) < 0.15] = 0
    d = texels / size * (q[:, None] / 2.0**38) ** 2
    d = np.round(np.clip(d, -7.99, 7.99) * 2**44).astype(np.int64)
    return q, [d[:, k] for k in range(4)]


@pytest.mark.parametrize(
    "cfg",
    [
        ti.TmuLodConfig(8, 8, 8),
        ti.TmuLodConfig(10, 0, 10),
        ti.TmuLodConfig(0, 10, 10),
        ti.TmuLodConfig(10, 10, 4),
        ti.TmuLodConfig(3, 5, 5),
    ],
)
def test_lod_error_below_1_128_of_a_level(cfg):
    rng = np.random.default_rng(cfg.lw * 16 + cfg.lh)
    n = 200_000
    q, d = random_lod_inputs(rng, n, cfg)
    out = ti.texcoord(q, q * 0, q * 0, *d, [cfg])
    lod_int = out["level"][:, 0] + out["frac"][:, 0] / 256
    lod_f = ti.lod_float(q, *d, cfg)
    err = np.abs(lod_int - lod_f)
    assert err.max() < 1 / 128, err.max() * 256
    interior = (lod_f > 0) & (lod_f < cfg.max_level)
    assert interior.mean() > 0.3  # most samples test the formula, not the clamps


def test_lod_zero_derivatives_mip_off_and_clamps():
    n = 64
    q = np.full(n, 1 << 34)  # q = 1/16: footprint scales by 256
    zero = np.zeros(n, np.int64)
    cfg = ti.TmuLodConfig(8, 8, 8)
    out = ti.texcoord(q, zero, zero, zero, zero, zero, zero, [cfg])
    assert np.all(out["level"] == 0) and np.all(out["frac"] == 0)
    huge = np.full(n, (1 << 47) - 1)
    out = ti.texcoord(q, zero, zero, huge, -huge, huge, zero, [cfg, ti.TmuLodConfig(8, 8, 8, 0)])
    assert np.all(out["level"][:, 0] == 8) and np.all(out["frac"][:, 0] == 0)
    assert np.all(out["level"][:, 1] == 0) and np.all(out["frac"][:, 1] == 0)
    # exactly one texel per pixel at q = 1: lod 0; two texels: lod 1
    one = np.full(n, 1 << 36)  # 2**-8 in 4.44 = one texel of 256
    out = ti.texcoord(np.full(n, 1 << 38), zero, zero, one, zero, zero, one * 2, [cfg])
    assert np.all(out["level"] == 1) and np.all(out["frac"] == 0)


def test_bad_config_and_inputs_raise_clear_errors():
    with pytest.raises(ConfigError, match=r"tmu 0: lw=11 outside 0\.\.10"):
        ti.check_cfg([ti.TmuLodConfig(lw=11)], 1)
    with pytest.raises(ConfigError, match=r"tmu 1: max_level=9 outside 0\.\.8"):
        ti.check_cfg([ti.TmuLodConfig(), ti.TmuLodConfig(8, 3, 9)], 2)
    with pytest.raises(ConfigError, match="mip=2"):
        ti.pack_cfg([ti.TmuLodConfig(mip=2)], 1)
    with pytest.raises(ConfigError, match="2 TMU entries, expected 1"):
        ti.pack_cfg([ti.TmuLodConfig()] * 2, 1)
    with pytest.raises(ConfigError, match="unknown fields"):
        ti.check_cfg([{"lw": 1, "size": 3}], 1)
    with pytest.raises(AkcelError, match=r"input q .* does not fit signed 2\.38"):
        z = np.zeros(1, np.int64)
        ti.texcoord(np.array([1 << 40]), z, z, z, z, z, z, [ti.TmuLodConfig()])


def test_pack_cfg_layout():
    word = ti.pack_cfg([ti.TmuLodConfig(3, 10, 7, 1), ti.TmuLodConfig(9, 2, 0, 0)], 2)
    assert word & 0x1FFF == 3 | 10 << 4 | 7 << 8 | 1 << 12
    assert word >> 13 == 9 | 2 << 4


@pytest.mark.slow
@pytest.mark.parametrize("scene,min_mipmapped", [("demo", 1000), ("bump_sphere", 0)])
def test_real_frame_ranges(scene, min_mipmapped):
    """The fragments the scene driver really produces (q, uq, ... per draw): the same
    error bounds hold as on random inputs (bump_sphere draws without mipmaps: u, v only)."""
    from model.raster_int import rasterize_commands
    from model.scenes import load_scene
    from sim.scene_driver import _reg_block, plan_scene

    plan = plan_scene(load_scene(scene, size=(160, 120)))
    regs, frags, lod_checked = {}, 0, 0
    for it in plan.items:
        if it.kind == "regs":
            regs.update(it.regs)
        if it.kind != "draw" or it.cmds is None:
            continue
        fr = rasterize_commands(it.cmds)
        if len(fr) == 0:
            continue
        v = {k: np.asarray(fr.values[k]) for k in ("q", "uq", "vq", *DERIVS)}
        cfgs = [ti.TmuLodConfig(**_reg_block(regs, f"texcoord.{k}")) for k in range(2)]
        out = ti.texcoord(*v.values(), cfgs)
        for key in ("u", "v"):
            err = np.abs(out[key] / 2.0**24 - _quotient(v[f"{key}q"], v["q"]))
            assert err.max() < 2.0**-22
        for k, cfg in enumerate(cfgs):
            lod_f = ti.lod_float(v["q"], *(v[n] for n in DERIVS), cfg)
            lod_int = out["level"][:, k] + out["frac"][:, k] / 256
            assert np.abs(lod_int - lod_f).max() < 1 / 128
            lod_checked += int(np.count_nonzero(lod_f > 0))
        frags += len(fr)
    assert frags > 10_000 and lod_checked >= min_mipmapped
