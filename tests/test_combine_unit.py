"""Colour-combine unit: integer model against exact arithmetic, RTL against the model."""

import gc
import warnings

import numpy as np
import pytest
from amaranth.hdl import UnusedElaboratable

from hdl.combine import ColourCombine, CombineModeLayout, Rgb8, Rgba8
from model.combine_int import SHADING_MODES, CombineMode, combine, div255
from model.errors import AkcelError, ConfigError
from model.fixed import FixedRangeError
from sim.streams import pack, run_streams, unpack

ALL_MODES = [
    CombineMode(shading, texture, tex_fn, specular)
    for shading in range(4)
    for texture in (False, True)
    for tex_fn in (0, 1)
    for specular in (False, True)
]


def round_div255(x):
    """round(x / 255) by exact integer arithmetic: floor((2x + 255) / 510)."""
    return (2 * np.asarray(x, dtype=np.int64) + 255) // 510


def reference(mode: CombineMode, shade, texel, diffuse, specular):
    """The combine written straight from its definition, independent of the model's path."""
    base = diffuse if SHADING_MODES[mode.shading] in ("phong", "perpixel") else shade[:, :3]
    if not mode.texture:
        rgb, a = base.copy(), shade[:, 3].copy()
    elif mode.tex_fn == 0:
        rgb, a = round_div255(texel[:, :3] * base), round_div255(texel[:, 3] * shade[:, 3])
    else:
        rgb, a = texel[:, :3].copy(), texel[:, 3].copy()
    if mode.specular:
        rgb = np.minimum(rgb + specular, 255)
    return rgb, a


def random_inputs(rng, n):
    return (
        rng.integers(0, 256, (n, 4)),
        rng.integers(0, 256, (n, 4)),
        rng.integers(0, 256, (n, 3)),
        rng.integers(0, 256, (n, 3)),
    )


# ---- integer model -------------------------------------------------------------------


def test_div255_is_exact_rounding_over_every_product():
    x = np.arange(255 * 255 + 1)
    assert np.array_equal(div255(x), round_div255(x))
    v = np.arange(256)
    assert np.array_equal(div255(255 * v), v)  # multiplying by 255 is an exact bypass


def test_div255_differs_from_shift_by_256():
    # the naive >>8 is what the exact form replaces: it is wrong for many products
    x = np.arange(255 * 255 + 1)
    assert np.count_nonzero((x >> 8) != round_div255(x)) > 1000
    assert div255(255 * 255) == 255 and (255 * 255) >> 8 == 254


@pytest.mark.parametrize("mode", ALL_MODES, ids=str)
def test_model_matches_definition(mode):
    rng = np.random.default_rng(mode.shading * 8 + mode.texture * 4 + mode.tex_fn * 2 + 1)
    ins = random_inputs(rng, 3000)
    rgb, a = combine(mode, *ins)
    ref_rgb, ref_a = reference(mode, *ins)
    assert rgb.dtype == np.uint8 and a.dtype == np.uint8
    assert np.array_equal(rgb, ref_rgb) and np.array_equal(a, ref_a)


def test_modulate_by_white_and_black():
    rng = np.random.default_rng(5)
    shade, texel, diffuse, spec = random_inputs(rng, 500)
    mode = CombineMode.named("gouraud", texture=True)
    rgb, a = combine(mode, np.full_like(shade, 255), texel, diffuse, spec)
    assert np.array_equal(rgb, texel[:, :3]) and np.array_equal(a, texel[:, 3])
    rgb, _ = combine(mode, np.zeros_like(shade), texel, diffuse, spec)
    assert not rgb.any()


def test_specular_saturates_instead_of_wrapping():
    mode = CombineMode.named("phong", specular=True)
    rgb, _ = combine(
        mode,
        np.zeros((1, 4), int),
        np.zeros((1, 4), int),
        np.array([[200, 10, 255]]),
        np.array([[100, 10, 1]]),
    )
    assert rgb.tolist() == [[255, 20, 255]]


def test_model_rejects_bad_input():
    ok = np.zeros((2, 4), int), np.zeros((2, 4), int), np.zeros((2, 3), int), np.zeros((2, 3), int)
    with pytest.raises(FixedRangeError, match="texel: value 256"):
        combine(CombineMode(), ok[0], np.full((2, 4), 256), ok[2], ok[3])
    with pytest.raises(ConfigError, match=r"diffuse: shape \(2, 4\)"):
        combine(CombineMode(), ok[0], ok[1], np.zeros((2, 4), int), ok[3])
    with pytest.raises(ConfigError, match="shading 'toon'"):
        CombineMode.named("toon")
    with pytest.raises(AkcelError, match="shading 7"):
        combine(CombineMode(shading=7), *ok)


# ---- RTL against the model -----------------------------------------------------------


def mode_setup(dut, mode: CombineMode):
    value = CombineModeLayout.const(mode.fields()).as_value().value

    async def setup(ctx):
        ctx.set(dut.mode.as_value(), value)

    return setup


def run_rtl(
    mode, shade, texel, diffuse, specular, *, seed=0, valid_prob=1.0, ready_prob=1.0, xyz=None
):
    dut = ColourCombine()
    n = shade.shape[0]
    rng = np.random.default_rng(seed)
    if xyz is None:
        xyz = (rng.integers(0, 2048, n), rng.integers(0, 2048, n), rng.integers(0, 1 << 24, n))

    def rgb_words(layout, arr):
        return pack(layout, {ch: arr[:, k] for k, ch in enumerate("rgba"[: arr.shape[1]])})

    words = pack(
        dut.in_layout,
        {
            "x": xyz[0],
            "y": xyz[1],
            "z": xyz[2],
            "shade": rgb_words(Rgba8, shade),
            "texel": rgb_words(Rgba8, texel),
            "diffuse": rgb_words(Rgb8, diffuse),
            "specular": rgb_words(Rgb8, specular),
        },
    )
    run = run_streams(
        dut,
        {"i": words},
        {"o": n},
        setup=mode_setup(dut, mode),
        seed=seed,
        valid_prob=valid_prob,
        ready_prob=ready_prob,
    )
    out = unpack(dut.out_layout, run.outputs["o"])
    col = unpack(Rgba8, out["color"])
    rgb = np.stack([col[c] for c in "rgb"], axis=1)
    for k, name in enumerate("xyz"):
        assert np.array_equal(out[name], xyz[k]), f"{name} not carried through in order"
    return rgb, col["a"], run


def test_rtl_exhaustive_modulate_all_65536_pairs():
    # each fragment multiplies four channel pairs: 16384 fragments cover every (t, c)
    t, c = np.meshgrid(np.arange(256), np.arange(256), indexing="ij")
    t, c = t.reshape(-1, 4), c.reshape(-1, 4)
    n = t.shape[0]
    zeros3 = np.zeros((n, 3), int)
    mode = CombineMode.named("gouraud", texture=True)
    rgb, a, _ = run_rtl(mode, c, t, zeros3, zeros3, seed=11, valid_prob=0.9, ready_prob=0.8)
    got = np.concatenate([rgb, a[:, None]], axis=1)
    assert np.array_equal(got, round_div255(t * c))  # against exact arithmetic
    ref_rgb, ref_a = combine(mode, c, t, zeros3, zeros3)
    assert np.array_equal(rgb, ref_rgb) and np.array_equal(a, ref_a)


@pytest.mark.parametrize("mode", ALL_MODES, ids=str)
def test_rtl_equals_model_every_mode_under_gaps_and_backpressure(mode):
    seed = mode.shading * 8 + mode.texture * 4 + mode.tex_fn * 2 + mode.specular
    rng = np.random.default_rng(100 + seed)
    ins = random_inputs(rng, 150)
    rgb, a, _ = run_rtl(mode, *ins, seed=seed, valid_prob=0.6, ready_prob=0.6)
    ref_rgb, ref_a = combine(mode, *ins)
    assert np.array_equal(rgb, ref_rgb) and np.array_equal(a, ref_a)


def test_rtl_one_fragment_per_clock_latency_4():
    rng = np.random.default_rng(7)
    ins = random_inputs(rng, 300)
    _, _, run = run_rtl(CombineMode.named("perpixel", texture=True, specular=True), *ins)
    oc, ic = run.out_cycles["o"], run.in_cycles["i"]
    assert oc[-1] - oc[0] == 299 and ic[-1] - ic[0] == 299
    assert oc[0] - ic[0] == ColourCombine.LATENCY


def test_rtl_rejects_bad_layout_parameters():
    with warnings.catch_warnings():  # the half-built component warns when collected
        warnings.simplefilter("ignore", UnusedElaboratable)
        with pytest.raises(ConfigError, match="z_bits=20"):
            ColourCombine(z_bits=20)
        gc.collect()


# ---- slow: the compiled engine, every mode, every product -------------------------------


@pytest.mark.slow
def test_compiled_engine_every_mode_exhaustive_and_same_cycles_as_pysim():
    from sim.compiled import compile_component

    dut = ColourCombine()
    model = compile_component(dut, "akcel_combine")
    t, c = np.meshgrid(np.arange(256), np.arange(256), indexing="ij")
    t, c = t.reshape(-1, 4), c.reshape(-1, 4)
    n = t.shape[0]
    rng = np.random.default_rng(21)
    diffuse = rng.integers(0, 256, (n, 3))
    specular = rng.integers(0, 256, (n, 3))
    xyz = (rng.integers(0, 2048, n), rng.integers(0, 2048, n), rng.integers(0, 1 << 24, n))

    def words(shade, texel):
        def rgb_words(layout, arr):
            return pack(layout, {ch: arr[:, k] for k, ch in enumerate("rgba"[: arr.shape[1]])})

        return pack(
            dut.in_layout,
            {
                "x": xyz[0],
                "y": xyz[1],
                "z": xyz[2],
                "shade": rgb_words(Rgba8, shade),
                "texel": rgb_words(Rgba8, texel),
                "diffuse": rgb_words(Rgb8, diffuse),
                "specular": rgb_words(Rgb8, specular),
            },
        )

    items = words(c, t)
    for mode in ALL_MODES:
        value = CombineModeLayout.const(mode.fields()).as_value().value
        run = model.run(
            {"i": items}, {"o": n}, seed=3, valid_prob=0.8, ready_prob=0.7, config={"mode": value}
        )
        out = unpack(dut.out_layout, run.outputs["o"])
        col = unpack(Rgba8, out["color"])
        ref_rgb, ref_a = reference(mode, c, t, diffuse, specular)
        assert np.array_equal(np.stack([col[ch] for ch in "rgb"], axis=1), ref_rgb), mode
        assert np.array_equal(col["a"], ref_a), mode
        assert np.array_equal(out["z"], xyz[2])
    # identical stimulus on both engines: identical outputs and transfer cycles
    mode = CombineMode.named("phong", texture=True, specular=True)
    value = CombineModeLayout.const(mode.fields()).as_value().value
    small = items[:500]
    fast = model.run(
        {"i": small}, {"o": 500}, seed=5, valid_prob=0.7, ready_prob=0.6, config={"mode": value}
    )
    sim_dut = ColourCombine()
    slow = run_streams(
        sim_dut,
        {"i": small},
        {"o": 500},
        seed=5,
        valid_prob=0.7,
        ready_prob=0.6,
        setup=mode_setup(sim_dut, mode),
    )
    assert fast.outputs["o"] == slow.outputs["o"]
    assert fast.out_cycles["o"] == slow.out_cycles["o"]


def test_rtl_mode_is_sampled_with_each_fragment():
    """The mode register changes right after each draw's last fragment is accepted, while
    earlier fragments are still in the pipeline: each fragment uses its own draw's mode."""
    rng = np.random.default_rng(8)
    modes = [
        CombineMode.named("gouraud", texture=True),
        CombineMode.named("phong", specular=True),
        CombineMode.named("flat"),
        CombineMode.named("perpixel", True, "decal", True),
    ]
    sizes = [37, 1, 50, 40]
    bounds = np.cumsum(sizes)
    ins = random_inputs(rng, int(bounds[-1]))
    dut = ColourCombine()
    values = [CombineModeLayout.const(m.fields()).as_value().value for m in modes]

    async def switcher(ctx):
        accepted, draw = 0, 0
        while True:
            *_, v, r = await ctx.tick().sample(dut.i.valid, dut.i.ready)
            if v and r:
                accepted += 1
                if draw + 1 < len(values) and accepted == bounds[draw]:
                    draw += 1
                    ctx.set(dut.mode.as_value(), values[draw])

    async def setup(ctx):
        ctx.set(dut.mode.as_value(), values[0])

    n = int(bounds[-1])
    shade, texel, diffuse, specular = ins
    words = pack(
        dut.in_layout,
        {
            "x": np.arange(n) % 2048,
            "y": np.zeros(n, int),
            "z": np.zeros(n, int),
            "shade": pack(Rgba8, {ch: shade[:, k] for k, ch in enumerate("rgba")}),
            "texel": pack(Rgba8, {ch: texel[:, k] for k, ch in enumerate("rgba")}),
            "diffuse": pack(Rgb8, {ch: diffuse[:, k] for k, ch in enumerate("rgb")}),
            "specular": pack(Rgb8, {ch: specular[:, k] for k, ch in enumerate("rgb")}),
        },
    )
    run = run_streams(
        dut,
        {"i": words},
        {"o": n},
        setup=setup,
        extra_processes=[switcher],
        valid_prob=0.8,
        ready_prob=0.5,
        seed=4,
    )
    col = unpack(Rgba8, unpack(dut.out_layout, run.outputs["o"])["color"])
    got = np.stack([col[ch] for ch in "rgba"], axis=1)
    start = 0
    for mode, stop in zip(modes, bounds):
        part = [a[start:stop] for a in ins]
        rgb, a = combine(mode, *part)
        assert np.array_equal(got[start:stop, :3], rgb), mode
        assert np.array_equal(got[start:stop, 3], a), mode
        start = stop
