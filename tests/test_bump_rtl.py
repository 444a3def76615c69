"""hdl.lighting.LightingUnit against model.lighting_int, bit for bit, in pysim, under
random valid gaps and random ready backpressure."""

import zlib

import numpy as np
import pytest
from test_bump_model import rand_vectors, random_config

from hdl.lighting import LightingUnit
from hdl.registry import get_block
from model import lighting_int as li
from sim.rtl_bump import config_setup, pack_fragments, unpack_outputs
from sim.streams import run_streams

_UNITS = {}


def unit_for(n_lights=2, specular="phong", source="map", tag_width=0, dsp_budget=None):
    key = (n_lights, specular, source, tag_width, dsp_budget)
    if key not in _UNITS:
        _UNITS[key] = LightingUnit(n_lights, specular, source, tag_width, dsp_budget)
    return _UNITS[key]


def run_and_check(
    unit,
    cfg,
    L,
    V,
    *,
    texel=None,
    heights=None,
    seed=0,
    valid_prob=0.7,
    ready_prob=0.6,
    tag=None,
    settle=3,
):
    ref = li.light_fragments(cfg, L, V, texel=texel, heights=heights, specular=unit.specular)
    words = pack_fragments(unit, L, V, texel=texel, heights=heights, tag=tag)
    run = run_streams(
        unit,
        {"i": words},
        {"o": len(V)},
        setup=config_setup(unit, cfg, settle),
        seed=seed,
        valid_prob=valid_prob,
        ready_prob=ready_prob,
    )
    out = unpack_outputs(unit, run.outputs["o"])
    for key in ("color", "diffuse", "specular"):
        bad = np.nonzero(np.any(out[key] != getattr(ref, key), axis=1))[0]
        assert bad.size == 0, (key, bad[:5], out[key][bad[:5]], getattr(ref, key)[bad[:5]])
    return run, out, ref


def test_expansion_exhaustive_all_256_values_per_channel():
    """Every 8-bit value in every channel of the normal-map texel, through the RTL."""
    rng = np.random.default_rng(10)
    tex = np.stack([rng.permutation(256) for _ in range(3)], axis=1)
    n = len(tex)
    # one light along each axis in turn, so that each channel of N drives a dot product
    L = np.zeros((n, 2, 3), np.int64)
    L[:, 0] = rng.permutation(np.tile(np.eye(3, dtype=np.int64) * 65536, (86, 1))[:n])
    L[:, 1] = rand_vectors(rng, (n,))
    V = rand_vectors(rng, (n,))
    cfg = li.LightingConfig.from_float(
        ambient=0,
        light_rgb=[[0.5, 0.9, 0.3], [0.4, 0.1, 0.6]],
        mat_ambient=0,
        mat_diffuse=1.0,
        mat_specular=0.5,
        shininess=5,
    )
    _, out, ref = run_and_check(unit_for(), cfg, L, V, texel=tex, seed=1)
    assert len(np.unique(out["diffuse"][:, 1])) > 100  # the normal really reached the output


@pytest.mark.parametrize("specular", li.SPECULAR_MODELS)
@pytest.mark.parametrize("source", li.NORMAL_SOURCES)
def test_random_vectors_and_full_range_settings(specular, source):
    rng = np.random.default_rng(zlib.crc32(f"{specular}-{source}".encode()))
    n = 90
    unit = unit_for(2, specular, source)
    cfg = random_config(rng, 2, full_range=True)
    L = rand_vectors(rng, (n, 2), lo=0.01)
    V = rand_vectors(rng, (n,), lo=0.01)
    kw = (
        {"texel": rng.integers(0, 256, (n, 3))}
        if source == "map"
        else {"heights": rng.integers(0, 256, (n, 4))}
    )
    run_and_check(unit, cfg, L, V, seed=int(rng.integers(1 << 30)), **kw)


def edge_case_inputs(rng, n_lights=2):
    """Lights behind the surface (N.L < 0), zero and tiny vectors, the largest raw
    components, exactly opposite L and V (H = 0 for blinn), extreme texels."""
    L, V, T = [], [], []
    big = (1 << 17) - 1
    cases = [
        ([0, 0, -65536], [0, 0, 65536], [128, 128, 255]),  # light behind: N.L = -1
        ([0, 0, 65536], [0, 0, 65536], [128, 128, 255]),  # head-on: X = 1
        ([0, 0, 0], [0, 0, 65536], [128, 128, 255]),  # zero light vector
        ([0, 0, 65536], [0, 0, 0], [0, 255, 0]),  # zero view vector
        ([1, 0, 0], [0, 1, 1], [255, 255, 255]),  # one-LSB vectors
        ([big, big, big], [-big - 1, -big - 1, -big - 1], [0, 0, 0]),  # extremes, L = -V
        ([big, 0, 0], [-big - 1, 0, 0], [255, 128, 128]),
        ([3, -5, 7], [-131072, 131071, 0], [127, 128, 127]),
    ]
    for lv, vv, tv in cases:
        L.append([lv] * n_lights)
        V.append(vv)
        T.append(tv)
    return np.array(L), np.array(V), np.array(T)


@pytest.mark.parametrize("specular", li.SPECULAR_MODELS)
def test_edge_cases_h1_hmax_and_saturation(specular):
    rng = np.random.default_rng(7)
    L, V, T = edge_case_inputs(rng)
    reps = 3
    L, V, T = np.tile(L, (reps, 1, 1)), np.tile(V, (reps, 1)), np.tile(T, (reps, 1))
    unit = unit_for(2, specular, "map")
    saturating = li.LightingConfig(
        ambient=[(1 << 14) - 1] * 3,
        light_rgb=np.full((2, 3), (1 << 14) - 1),
        mat_ambient=[(1 << 13) - 1] * 3,
        mat_diffuse=[(1 << 13) - 1] * 3,
        mat_specular=[(1 << 13) - 1] * 3,
        shininess=255,
    )
    for k, cfg in enumerate(
        [random_config(rng, 2, shininess=1), random_config(rng, 2, shininess=255), saturating]
    ):
        _, out, ref = run_and_check(unit, cfg, L, V, texel=T, seed=k)
        if cfg is saturating:
            assert np.all(out["color"] == 255)
    assert np.any(ref.ndotl == 0)  # the N.L < 0 case really was clamped


def test_full_throughput_and_latency():
    rng = np.random.default_rng(8)
    n = 120
    unit = unit_for()
    cfg = random_config(rng, 2)
    L, V = rand_vectors(rng, (n, 2)), rand_vectors(rng, (n,))
    run, _, _ = run_and_check(
        unit, cfg, L, V, texel=rng.integers(0, 256, (n, 3)), valid_prob=1.0, ready_prob=1.0
    )
    oc, ic = run.out_cycles["o"], run.in_cycles["i"]
    assert oc[-1] - oc[0] == n - 1  # one fragment per clock
    assert oc[0] - ic[0] == unit.latency


def test_tag_passes_through_and_one_light():
    rng = np.random.default_rng(11)
    n = 60
    unit = unit_for(1, "seed", "map", tag_width=12)
    cfg = random_config(rng, 1)
    tag = rng.integers(0, 1 << 12, n)
    _, out, _ = run_and_check(
        unit,
        cfg,
        rand_vectors(rng, (n, 1)),
        rand_vectors(rng, (n,)),
        texel=rng.integers(0, 256, (n, 3)),
        tag=tag,
        seed=3,
    )
    assert np.array_equal(out["tag"], tag)


def test_registers_need_no_settling_time():
    """The per-draw products share one multiplier (a product every clock, in turn): they
    must be fresh before the first fragment reaches them, with the registers written on
    the very clock the first fragment is offered."""
    rng = np.random.default_rng(12)
    n = 40
    unit = unit_for()
    assert unit.coefficient_refresh < unit.latency - 10
    cfg = li.LightingConfig.from_float(
        ambient=[0.3, 0.2, 0.25],
        light_rgb=[[0.9, 0.8, 0.7], [0.3, 0.6, 0.9]],
        mat_ambient=0.9,
        mat_diffuse=0.8,
        mat_specular=0.7,
        shininess=12,
    )
    L, V = rand_vectors(rng, (n, 2)), rand_vectors(rng, (n,))
    tex = rng.integers(0, 256, (n, 3))
    _, out, _ = run_and_check(unit, cfg, L, V, texel=tex, valid_prob=1.0, ready_prob=1.0, settle=0)
    assert np.all(out["diffuse"] > 0)  # the ambient term (first product) is in


@pytest.mark.parametrize("specular", ["phong", "blinn"])
def test_multiplier_budget_two_lights(specular):
    """Issue 8's budget: the top's lighting unit (2 lights) in at most 80 MULT18X18D (the
    Yosys count equals this one: every multiply is one DSP)."""
    unit = unit_for(2, specular)  # shared with the simulation tests
    assert unit.multipliers <= 80, unit.multipliers  # phong 66, blinn 75


def test_dsp_budget_25f_form_bit_exact_at_full_throughput():
    """The registry's LFE5U-25F form (1 light, 28 DSPs: every one the 25F has): the 14
    smallest products in LUT adder trees, bit-exact under random gaps and backpressure,
    and one fragment per clock at its reported latency."""
    rng = np.random.default_rng(14)
    n = 70
    params = get_block("bump").params
    assert params == {"n_lights": 1, "dsp_budget": 28}
    unit = unit_for(1, "phong", "map", dsp_budget=params["dsp_budget"])
    assert unit.multipliers == 28 and len(unit.fabric_multipliers) == 42 - 28
    assert unit.latency > unit_for(1, "phong", "map").latency  # the trees are deeper
    cfg = random_config(rng, 1, full_range=True)
    L, V = rand_vectors(rng, (n, 1), lo=0.01), rand_vectors(rng, (n,), lo=0.01)
    tex = rng.integers(0, 256, (n, 3))
    run_and_check(unit, cfg, L, V, texel=tex, seed=4)
    run, _, _ = run_and_check(unit, cfg, L, V, texel=tex, valid_prob=1.0, ready_prob=1.0)
    oc, ic = run.out_cycles["o"], run.in_cycles["i"]
    assert oc[-1] - oc[0] == n - 1 and oc[0] - ic[0] == unit.latency


def test_output_queue_fills_and_loses_nothing_under_long_stalls():
    """The pipeline never stalls: fragments go on into the output queue while ``o`` is
    held, and the credit count stops ``i`` before the queue could overflow. With a
    consumer that is ready one clock in seven the unit must fill to its capacity (and
    no further), and every colour must still match the model, in order."""
    rng = np.random.default_rng(15)
    unit = unit_for(1, "seed", "map")
    n = unit.capacity + 90
    cfg = random_config(rng, 1)
    L, V = rand_vectors(rng, (n, 1)), rand_vectors(rng, (n,))
    tex = rng.integers(0, 256, (n, 3))
    run, _, _ = run_and_check(unit, cfg, L, V, texel=tex, valid_prob=1.0, ready_prob=0.15, seed=5)
    ic, oc = np.asarray(run.in_cycles["i"]), np.asarray(run.out_cycles["o"])
    cycles = np.arange(oc[-1] + 1)
    held = np.searchsorted(ic, cycles, side="right") - np.searchsorted(oc, cycles, side="right")
    assert held.max() <= unit.capacity
    assert held.max() >= unit.capacity - 1  # it did fill: the stall reached the input
    assert unit.capacity > unit.latency  # room for every fragment in flight at full rate


@pytest.mark.parametrize(
    ("specular", "source"),
    [("seed", "height"), pytest.param("blinn", "map", marks=pytest.mark.slow)],
)
def test_every_product_in_luts_bit_exact(specular, source):
    """dsp_budget=0: every product (signed and unsigned operands, squares, the height
    source's strength products, the per-draw coefficient sequencer) as an adder tree."""
    rng = np.random.default_rng(zlib.crc32(f"lut-{specular}-{source}".encode()))
    n = 50
    unit = unit_for(1, specular, source, dsp_budget=0)
    assert unit.multipliers == 0 and "coef_p" in unit.fabric_multipliers
    cfg = random_config(rng, 1, full_range=True)
    L, V = rand_vectors(rng, (n, 1), lo=0.01), rand_vectors(rng, (n,), lo=0.01)
    kw = (
        {"texel": rng.integers(0, 256, (n, 3))}
        if source == "map"
        else {"heights": rng.integers(0, 256, (n, 4))}
    )
    run_and_check(unit, cfg, L, V, seed=5, settle=0, **kw)


def _counted(**kw):
    """A unit built only to read its counts (not elaborated: no unused-netlist warning)."""
    unit = LightingUnit(1, "phong", "map", **kw)
    unit._MustUse__used = True
    return unit


def test_dsp_budget_moves_the_smallest_products():
    full = unit_for(1, "phong", "map")
    for budget in (30, 12):
        unit = _counted(dsp_budget=budget)
        assert unit.multipliers == budget
        assert len(unit.fabric_multipliers) == full.multipliers - budget
    small = _counted(dsp_budget=34)
    # the per-light power's four and the renormalizers' interpolation products come first
    assert {"pow0_lstep", "pow0_yl", "nrm_n_gs", "coef_p"} <= set(small.fabric_multipliers)
    assert not any(name.startswith(("ps", "pd")) for name in small.fabric_multipliers)
    assert _counted(dsp_budget=999).multipliers == full.multipliers


def test_bad_parameters_raise():
    with pytest.raises(li.LightingConfigError, match="dsp_budget=-1"):
        LightingUnit(1, dsp_budget=-1)
    with pytest.raises(li.LightingConfigError, match="n_lights=0"):
        LightingUnit(0)
    with pytest.raises(li.LightingConfigError, match="normal_source 'cube'"):
        LightingUnit(1, "phong", "cube")
    with pytest.raises(li.LightingConfigError, match="tag_width"):
        LightingUnit(1, tag_width=-1)


# --------------------------------------------------------------------------- slow sweeps


@pytest.mark.slow
@pytest.mark.parametrize("specular", li.SPECULAR_MODELS)
@pytest.mark.parametrize("source", li.NORMAL_SOURCES)
def test_slow_random_sweep(specular, source):
    rng = np.random.default_rng(100 + zlib.crc32(f"{specular}-{source}".encode()))
    n = 600
    unit = unit_for(2, specular, source)
    for trial in range(2):
        cfg = random_config(rng, 2, full_range=bool(trial))
        L = rand_vectors(rng, (n, 2), lo=1e-3)
        V = rand_vectors(rng, (n,), lo=1e-3)
        kw = (
            {"texel": rng.integers(0, 256, (n, 3))}
            if source == "map"
            else {"heights": rng.integers(0, 256, (n, 4))}
        )
        run_and_check(unit, cfg, L, V, seed=trial, valid_prob=0.8, ready_prob=0.5, **kw)


@pytest.mark.slow
def test_slow_shininess_values_and_four_lights():
    rng = np.random.default_rng(12)
    n = 80
    unit = unit_for(4, "phong", "map")
    for h in (1, 2, 3, 64, 127, 128, 129, 254, 255):
        cfg = random_config(rng, 4, shininess=h, full_range=True)
        L = rand_vectors(rng, (n, 4))
        V = rand_vectors(rng, (n,))
        # steer half the fragments near the highlight, where h matters
        L[: n // 2] = np.repeat(V[: n // 2, None, :], 4, axis=1)
        run_and_check(unit, cfg, L, V, texel=np.tile([128, 128, 255], (n, 1)), seed=h)


@pytest.mark.slow
def test_slow_height_texels_exhaustive_differences():
    """Every height difference -255..255 on both axes, at several strengths."""
    rng = np.random.default_rng(13)
    d = np.arange(-255, 256)
    e = rng.permutation(d)
    left = np.clip(-d, 0, 255)
    up = np.clip(-e, 0, 255)
    heights = np.stack([left, left + d, up, up + e], axis=1)  # right - left = d, down - up = e
    n = len(d)
    unit = unit_for(1, "blinn", "height")
    for s in (0, 1, 1000, (1 << 16) - 1):
        cfg = random_config(rng, 1)
        cfg.strength = s
        run_and_check(
            unit,
            cfg,
            rand_vectors(rng, (n, 1)),
            rand_vectors(rng, (n,)),
            heights=heights,
            seed=s % 97,
        )
