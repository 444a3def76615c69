"""TexCoordUnit RTL == model.texcoord_int bit for bit, under random valid gaps and ready
backpressure (pysim, quick) and on the compiled engine (slow)."""

import numpy as np
import pytest

from hdl.texcoord import TexCoordUnit, input_layout, output_layout
from model import texcoord_int as ti
from sim.streams import pack, run_streams, unpack

DERIVS = ("nux", "nvx", "nuy", "nvy")


def fragments(rng, n: int) -> dict[str, np.ndarray]:
    """Seeded fragments: a realistic majority (q in [2**-12, 1], |u| < 64, derivatives
    of a screen footprint of 2**-4..2**12 texels) plus the extremes of every field."""
    q = np.round(np.exp2(rng.uniform(-12, 0, n)) * 2**38).astype(np.int64)
    u = rng.uniform(-64, 64, (2, n))
    uq = np.round(u * q / 2**6).astype(np.int64)  # u*q in 8.32: u * q_raw * 2**(32-38)
    d = {}
    for name in DERIVS:
        mag = np.exp2(rng.uniform(-4, 12, n) - 10) * (q / 2**38) ** 2
        d[name] = np.round(np.clip(mag, 0, 7.9) * 2**44).astype(np.int64)
        d[name] *= rng.choice([-1, 1], n)
    f = {"q": q, "uq": uq[0], "vq": uq[1], **d}
    # extremes: a few rows each of the format limits, zero and -1, powers of two
    qx = [1 << 26, 1 << 38, (1 << 39) - 1, 1 << 30, (1 << 26) + 1, 1, 0, -1, -(1 << 39), 3 << 36]
    ux = [0, -1, 1, (1 << 39) - 1, -(1 << 39), 1 << 32, -(1 << 38), 12345678901]
    dx = [0, -1, 1, (1 << 47) - 1, -(1 << 47), 1 << 44, -(1 << 20), 1 << 30]
    m = 3 * len(qx) * len(ux)
    ext = {
        "q": np.repeat(qx, m // len(qx)),
        "uq": np.tile(np.repeat(ux, 3), len(qx)),
        "vq": rng.choice(ux, m),
    }
    for name in DERIVS:
        ext[name] = rng.choice(dx, m)
    ext["nux"][::7] = 0  # some rows with all derivatives zero
    for name in DERIVS[1:]:
        ext[name][::7] = 0
    return {k: np.concatenate([f[k], np.asarray(ext[k], dtype=np.int64)]) for k in f}


def run_dut(dut, frags, cfgs, seed, valid_prob, ready_prob, tags=None):
    layout = input_layout(dut.tag_width)
    fields = dict(frags)
    if dut.tag_width:
        fields["tag"] = tags
    word = ti.pack_cfg(cfgs, dut.n_tmus)

    async def setup(ctx):
        ctx.set(dut.cfg.as_value(), word)

    n = len(frags["q"])
    run = run_streams(
        dut,
        {"i": pack(layout, fields)},
        {"o": n},
        seed=seed,
        valid_prob=valid_prob,
        ready_prob=ready_prob,
        setup=setup,
    )
    return run, unpack_output(dut, run.outputs["o"])


def unpack_output(dut, words):
    got = unpack(output_layout(dut.n_tmus, dut.tag_width), words)
    lod = np.asarray(got["lod"], dtype=object)
    got["level"] = np.stack([(lod >> (12 * k)) & 15 for k in range(dut.n_tmus)], 1).astype(int)
    got["frac"] = np.stack([(lod >> (12 * k + 4)) & 255 for k in range(dut.n_tmus)], 1)
    got["frac"] = got["frac"].astype(int)
    return got


def assert_same(got, exp):
    for key in ("u", "v", "level", "frac"):
        bad = np.nonzero(np.asarray(got[key]) != exp[key])[0]
        assert bad.size == 0, f"{key}: {bad.size} mismatches, first rows {bad[:5]}"


def test_bit_exact_two_tmus_with_tags_gaps_and_backpressure():
    rng = np.random.default_rng(7)
    frags = fragments(rng, 160)
    cfgs = [ti.TmuLodConfig(8, 6, 8, 1), ti.TmuLodConfig(10, 0, 10, 1)]
    exp = ti.texcoord(cfgs=cfgs, **frags)
    n = len(frags["q"])
    tags = rng.integers(0, 1 << 20, n)
    dut = TexCoordUnit(n_tmus=2, tag_width=20)
    run, got = run_dut(dut, frags, cfgs, seed=3, valid_prob=0.7, ready_prob=0.6, tags=tags)
    assert_same(got, exp)
    assert np.array_equal(got["tag"], tags)
    # the checks exercised saturation, q <= 0, clamping and the interior
    assert np.any(np.abs(exp["u"]) == ti.UV_FMT.max_int)
    assert np.any(exp["level"][:, 0] == 8) and np.any((exp["level"] > 0) & (exp["level"] < 8))
    assert np.any(exp["frac"] > 0)


def test_bit_exact_one_tmu_small_texture_and_mip_off():
    rng = np.random.default_rng(8)
    frags = fragments(rng, 120)
    for cfgs in ([ti.TmuLodConfig(2, 3, 3, 1)], [ti.TmuLodConfig(5, 5, 5, 0)]):
        exp = ti.texcoord(cfgs=cfgs, **frags)
        run, got = run_dut(TexCoordUnit(1), frags, cfgs, seed=5, valid_prob=0.9, ready_prob=0.4)
        assert_same(got, exp)
    assert np.all(exp["level"] == 0) and np.all(exp["frac"] == 0)  # mip off


def test_full_throughput_and_latency():
    rng = np.random.default_rng(9)
    frags = fragments(rng, 100)
    cfgs = [ti.TmuLodConfig(4, 4, 4, 1)] * 2
    run, got = run_dut(TexCoordUnit(2), frags, cfgs, seed=1, valid_prob=1.0, ready_prob=1.0)
    oc, ic = run.out_cycles["o"], run.in_cycles["i"]
    assert oc[-1] - oc[0] == len(oc) - 1  # one fragment per clock
    assert oc[0] - ic[0] == TexCoordUnit.LATENCY
    assert_same(got, ti.texcoord(cfgs=cfgs, **frags))


def test_counters_partition_the_clock():
    from amaranth.sim import Simulator

    dut = TexCoordUnit(1)
    seen = {}

    async def bench(ctx):
        ctx.set(dut.cfg.as_value(), ti.pack_cfg([ti.TmuLodConfig()], 1))
        ctx.set(dut.i.payload.q, 1 << 38)
        for _ in range(5):
            await ctx.tick()
        ctx.set(dut.i.valid, 1)
        for _ in range(20):  # 20 fragments, output blocked
            await ctx.tick()
        ctx.set(dut.i.valid, 0)
        ctx.set(dut.o.ready, 1)
        for _ in range(30):
            await ctx.tick()
        for name in ("busy_cycles", "stall_cycles", "idle_cycles"):
            seen[name] = ctx.get(getattr(dut, name))

    sim = Simulator(dut)
    sim.add_clock(1e-8)
    sim.add_testbench(bench)
    sim.run()
    assert sum(seen.values()) == 55
    assert seen["stall_cycles"] == 20 - TexCoordUnit.LATENCY  # blocked once the output is full
    assert seen["idle_cycles"] >= 5 and seen["busy_cycles"] >= TexCoordUnit.LATENCY


def test_bad_parameters_raise():
    with pytest.raises(ti.TexCoordConfigError, match="n_tmus=0"):
        TexCoordUnit(n_tmus=0)
    with pytest.raises(ti.TexCoordConfigError, match="tag_width"):
        TexCoordUnit(tag_width=-1)


@pytest.mark.slow
def test_compiled_engine_bit_exact_many_fragments():
    from sim.compiled import compile_component

    rng = np.random.default_rng(11)
    frags = fragments(rng, 60000)
    cfgs = [ti.TmuLodConfig(10, 9, 10, 1), ti.TmuLodConfig(0, 7, 6, 1)]
    exp = ti.texcoord(cfgs=cfgs, **frags)
    dut = TexCoordUnit(n_tmus=2, tag_width=16)
    model = compile_component(dut, "akcel_texcoord")
    n = len(frags["q"])
    tags = rng.integers(0, 1 << 16, n)
    words = pack(input_layout(16), {**frags, "tag": tags})
    run = model.run(
        {"i": words},
        {"o": n},
        seed=4,
        valid_prob=0.8,
        ready_prob=0.7,
        config={"cfg": ti.pack_cfg(cfgs, 2)},
    )
    got = unpack_output(dut, run.outputs["o"])
    assert_same(got, exp)
    assert np.array_equal(got["tag"], tags)


@pytest.mark.slow
def test_pysim_bit_exact_more_fragments():
    rng = np.random.default_rng(12)
    frags = fragments(rng, 1500)
    cfgs = [ti.TmuLodConfig(7, 10, 9, 1), ti.TmuLodConfig(3, 3, 2, 1)]
    exp = ti.texcoord(cfgs=cfgs, **frags)
    run, got = run_dut(TexCoordUnit(2), frags, cfgs, seed=9, valid_prob=0.6, ready_prob=0.8)
    assert_same(got, exp)


@pytest.mark.parametrize("width", [1, 2, 3, 5, 8, 13, 39, 47])
def test_leading_zero_counter(width):
    from amaranth.hdl import Module, Signal
    from amaranth.sim import Simulator

    from hdl.texcoord import _leading_zeros

    m = Module()
    value, count = Signal(width), Signal(8)
    m.d.comb += count.eq(_leading_zeros(m, value, "lz")[1])
    rng = np.random.default_rng(width)
    vals = list(range(min(1 << width, 256))) + [(1 << width) - 1, 1 << (width - 1)]
    vals += [
        int(v) >> int(s)
        for v, s in zip(rng.integers(0, 1 << width, 64), rng.integers(0, width, 64))
    ]
    got = []

    async def bench(ctx):
        for v in vals:
            ctx.set(value, v)
            got.append(ctx.get(count))

    sim = Simulator(m)
    sim.add_testbench(bench)
    sim.run()
    assert got == [width - v.bit_length() for v in vals]
