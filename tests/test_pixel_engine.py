"""Pixel engine RTL against its integer model, through sim.memory under random latency,
stalls, bandwidth limits, input gaps; same-pixel bursts; full rate; draw-boundary configs."""

import gc
import itertools
import warnings
from dataclasses import dataclass

import numpy as np
import pytest
from amaranth.hdl import UnusedElaboratable

from hdl.combine import Rgba8
from hdl.pixel import PixelEngine, PixelStatsLayout
from model.errors import ConfigError
from model.pixel_int import PixelConfig, clear_buffers, process_fragments, read_color
from sim.memory import MemoryConfig, MemoryModel
from sim.streams import StreamTimeout, pack, run_streams, unpack

W, H = 16, 8


@dataclass
class PixelRun:
    depth_store: np.ndarray
    color_store: np.ndarray
    stats: dict
    cycles: int
    in_cycles: list
    first_write_delay: int  # clocks from the first fragment's acceptance to its depth write
    depth_counters: dict
    color_counters: dict


def run_pixel_rtl(
    draws,
    mem_init,
    *,
    z_bits=24,
    depth_mem=None,
    color_mem=None,
    valid_prob=1.0,
    seed=0,
    queue_depth=16,
    engine_kw=None,
):
    """Feed ``draws`` (list of (fragments dict, PixelConfig)) back to back, switching the
    configuration registers right after each draw's last fragment is accepted."""
    dut = PixelEngine(z_bits=z_bits, queue_depth=queue_depth, **(engine_kw or {}))
    words = len(mem_init)
    dm = MemoryModel(dut.depth_mem, words, depth_mem or MemoryConfig(seed=seed), init=mem_init)
    cm = MemoryModel(dut.color_mem, words, color_mem or MemoryConfig(seed=seed + 1), init=mem_init)
    items, bounds, cfgs = [], [], []
    for frags, cfg in draws:
        items += pack(
            dut.frag_layout,
            {
                "x": frags["x"],
                "y": frags["y"],
                "z": frags["z"],
                "color": pack(Rgba8, {c: frags[c] for c in "rgba"}),
            },
        )
        bounds.append(len(items))
        cfgs.append(dut.cfg_layout.const(cfg.fields()).as_value().value)
    total = len(items)
    out = {}

    async def setup(ctx):
        ctx.set(dut.cfg.as_value(), cfgs[0])

    async def finish(ctx):
        accepted = idle_for = tick = 0
        first_in = first_write = None
        draw = 0
        while tick < 40 * total + 2000:
            *_, iv, ir, zv, zr, idle = await ctx.tick().sample(
                dut.i.valid,
                dut.i.ready,
                dut.depth_mem.write_req.valid,
                dut.depth_mem.write_req.ready,
                dut.idle,
            )
            tick += 1
            if iv and ir:
                accepted += 1
                first_in = tick if first_in is None else first_in
                if accepted == bounds[draw] and draw + 1 < len(cfgs):
                    draw += 1
                    ctx.set(dut.cfg.as_value(), cfgs[draw])
            if zv and zr and first_write is None:
                first_write = tick
            idle_for = idle_for + 1 if (accepted == total and idle) else 0
            if idle_for > 8:
                break
        else:  # a deadlocked engine would leave the feeder waiting forever: abort the run
            raise StreamTimeout(
                f"pixel engine: {accepted} of {total} fragments accepted, idle={idle}, "
                f"after {tick} cycles"
            )
        out["stats"] = {
            k: int(v[0])
            for k, v in unpack(PixelStatsLayout, [ctx.get(dut.stats.as_value())]).items()
        }
        out["delay"] = -1 if first_write is None else first_write - first_in
        out["done"] = accepted == total and idle_for > 8

    run = run_streams(
        dut,
        {"i": items},
        {},
        setup=setup,
        seed=seed,
        valid_prob=valid_prob,
        extra_processes=[dm.process, cm.process],
        finish=finish,
        scramble_gaps=True,  # the engine must not look at the payload of an invalid item
    )
    assert out["done"], "pixel engine did not drain"
    return PixelRun(
        dm.store.astype(np.uint32),
        cm.store.astype(np.uint32),
        out["stats"],
        run.cycles,
        run.in_cycles["i"],
        out["delay"],
        dm.counters,
        cm.counters,
    )


def random_fragments(rng, n, w=W, h=H, z_bits=24, z_levels=None):
    zmax = (1 << z_bits) - 1
    z = rng.integers(0, zmax + 1, n) if z_levels is None else rng.choice(z_levels, n)
    return {
        "x": rng.integers(0, w, n),
        "y": rng.integers(0, h, n),
        "z": z,
        **{c: rng.integers(0, 256, n) for c in "rgba"},
    }


def layout(z_bits, color_format):
    """Depth buffer at word 0, colour buffer after it; returns (depth_words, total words)."""
    zw = W * H if z_bits == 24 else W * H // 2
    cw = W * H if color_format == 1 else W * H // 2
    return zw, zw + cw


def check_against_model(draws, *, z_bits=24, clear_z=None, **kw):
    cfg0 = draws[0][1]
    zw, words = layout(z_bits, cfg0.color_format)
    mem = np.zeros(words, np.uint32)
    clear_buffers(
        mem,
        cfg0,
        W,
        H,
        z_bits=z_bits,
        depth=(1 << z_bits) - 1 if clear_z is None else clear_z,
        color=(30, 60, 90),
    )
    init = mem.copy()
    expect = []
    for frags, cfg in draws:
        expect.append(process_fragments(frags, cfg, mem, z_bits=z_bits))
    got = run_pixel_rtl(draws, init, z_bits=z_bits, **kw)
    assert np.array_equal(got.depth_store[:zw], mem[:zw]), "depth buffer differs"
    assert np.array_equal(got.color_store[zw:], mem[zw:]), "colour buffer differs"
    assert np.array_equal(got.depth_store[zw:], init[zw:]), "depth port wrote outside depth"
    assert np.array_equal(got.color_store[:zw], init[:zw]), "colour port wrote outside colour"
    assert got.stats["fragments_in"] == sum(e.fragments_in for e in expect)
    assert got.stats["depth_passed"] == sum(e.depth_passed for e in expect)
    assert got.stats["written"] == sum(e.written for e in expect)
    return got, mem


def config(z_bits, fmt, **kw):
    zw, _ = layout(z_bits, fmt)
    return PixelConfig(depth_base=0, color_base=zw, stride=W, color_format=fmt, **kw)


SLOW_MEMORY = dict(
    depth_mem=MemoryConfig(latency=(1, 9), words_per_clock=1.5, stall_prob=0.1, seed=3),
    color_mem=MemoryConfig(latency=(2, 12), words_per_clock=2.0, stall_prob=0.15, seed=4),
)

QUICK_CASES = [
    # (depth_func, color_format, z_bits, blend, dither, depth_write)
    (1, 1, 24, False, False, True),
    (3, 0, 16, True, True, True),
    (2, 1, 24, True, False, False),
    (4, 0, 24, False, False, True),
    (5, 1, 16, False, False, True),
    (6, 0, 16, True, False, True),
    (7, 1, 24, True, False, True),
    (0, 0, 24, False, True, True),
]


@pytest.mark.parametrize("case", QUICK_CASES, ids=str)
def test_rtl_matches_model_random_memory(case):
    func, fmt, z_bits, blend, dither, dw = case
    rng = np.random.default_rng(func * 7 + fmt)
    cfg = config(z_bits, fmt, depth_func=func, blend=blend, dither=dither, depth_write=dw)
    levels = [0, 100, 200, 300, (1 << z_bits) - 1]
    frags = random_fragments(rng, 250, z_bits=z_bits, z_levels=levels)
    got, _ = check_against_model(
        [(frags, cfg)], z_bits=z_bits, clear_z=200, valid_prob=0.7, seed=func, **SLOW_MEMORY
    )
    assert 0 < got.stats["depth_passed"] < 250 or func in (0, 7)


def test_same_pixel_burst_keeps_order_and_blends_every_fragment():
    rng = np.random.default_rng(1)
    n = 60
    # one pixel hammered back to back, z decreasing (each passes), alpha blended onto the last
    burst = {
        "x": np.full(n, 5),
        "y": np.full(n, 3),
        "z": np.arange(n)[::-1] * 1000,
        **{c: rng.integers(0, 256, n) for c in "rgba"},
    }
    cfg = config(24, 1, depth_func=1, blend=True)
    got, mem = check_against_model(
        [(burst, cfg)],
        depth_mem=MemoryConfig(latency=6, seed=1),
        color_mem=MemoryConfig(latency=6, seed=2),
    )
    assert got.stats["depth_passed"] == n
    assert got.stats["hazard_stall_cycles"] > 0
    # alternating pixels: hazards every other fragment
    alt = {**burst, "x": np.tile([5, 6], n // 2), "z": np.repeat(np.arange(n // 2)[::-1], 2)}
    check_against_model(
        [(alt, config(24, 0, depth_func=3, blend=True, dither=True))],
        depth_mem=MemoryConfig(latency=(1, 7), seed=5),
        color_mem=MemoryConfig(latency=(1, 7), seed=6),
    )


def test_without_a_read_no_hazard_stall():
    rng = np.random.default_rng(2)
    n = 80
    frags = {
        "x": np.full(n, 1),
        "y": np.full(n, 1),
        "z": rng.integers(0, 1 << 24, n),
        **{c: rng.integers(0, 256, n) for c in "rgba"},
    }
    got, _ = check_against_model([(frags, config(24, 1, depth_func=7))])
    assert got.stats["hazard_stall_cycles"] == 0
    assert got.depth_counters["reads"] == 0 and got.color_counters["reads"] == 0


@pytest.mark.parametrize("latency", [4, 12])
def test_one_fragment_per_clock_when_memory_keeps_up(latency):
    rng = np.random.default_rng(3)
    n = W * H
    order = rng.permutation(n)  # every pixel once: no hazards
    frags = {
        "x": order % W,
        "y": order // W,
        "z": rng.integers(0, 1 << 24, n),
        **{c: rng.integers(0, 256, n) for c in "rgba"},
    }
    cfg = config(24, 1, depth_func=3, blend=True)  # depth read+write, colour read+write
    mem = dict(
        depth_mem=MemoryConfig(latency=latency, words_per_clock=2.0, seed=1),
        color_mem=MemoryConfig(latency=latency, words_per_clock=2.0, seed=2),
    )
    got, _ = check_against_model([(frags, cfg)], **mem)
    assert got.in_cycles[-1] - got.in_cycles[0] == n - 1
    assert got.first_write_delay == latency + 12  # documented: L + 12
    assert got.stats["hazard_stall_cycles"] == 0


def test_half_bandwidth_halves_the_rate():
    rng = np.random.default_rng(4)
    n = W * H
    order = rng.permutation(n)
    frags = {
        "x": order % W,
        "y": order // W,
        "z": rng.integers(0, 1 << 24, n),
        **{c: rng.integers(0, 256, n) for c in "rgba"},
    }
    cfg = config(24, 1, depth_func=1)
    slow = dict(
        depth_mem=MemoryConfig(latency=4, words_per_clock=1.0, seed=1),
        color_mem=MemoryConfig(latency=4, words_per_clock=2.0, seed=2),
    )
    got, _ = check_against_model([(frags, cfg)], **slow)
    span = got.in_cycles[-1] - got.in_cycles[0]
    assert 1.8 * n < span < 2.2 * n  # one depth read + one write per fragment, one word/clock


def test_config_switch_between_draws_applies_per_fragment():
    rng = np.random.default_rng(5)
    a = random_fragments(rng, 120)
    b = random_fragments(rng, 120)
    c = random_fragments(rng, 60)
    draws = [
        (a, config(24, 1, depth_func=1)),
        (b, config(24, 1, depth_func=4, blend=True, depth_write=False)),
        (c, config(24, 1, depth_func=7, color_write=False)),
    ]
    check_against_model(
        draws,
        clear_z=1 << 23,
        valid_prob=0.8,
        depth_mem=MemoryConfig(latency=(1, 5), seed=7),
        color_mem=MemoryConfig(latency=(1, 5), seed=8),
    )


def test_overlapping_rectangles_depth_ordering():
    """Rectangles at several depths in random draw order: the nearest one shows."""
    rng = np.random.default_rng(6)
    rects = [
        (0, 0, 10, 6, 5000, (255, 0, 0)),
        (4, 2, 16, 8, 3000, (0, 255, 0)),
        (2, 1, 9, 7, 1000, (0, 0, 255)),
        (0, 0, 16, 8, 9000, (200, 200, 200)),
    ]
    parts = []
    for k in rng.permutation(len(rects)):
        x0, y0, x1, y1, z, rgb = rects[k]
        ys, xs = np.mgrid[y0:y1, x0:x1]
        m = xs.size
        parts.append(
            {
                "x": xs.reshape(-1),
                "y": ys.reshape(-1),
                "z": np.full(m, z),
                "r": np.full(m, rgb[0]),
                "g": np.full(m, rgb[1]),
                "b": np.full(m, rgb[2]),
                "a": np.full(m, 255),
            }
        )
    frags = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    cfg = config(16, 0, depth_func=1)
    _, mem = check_against_model([(frags, cfg)], z_bits=16, valid_prob=0.9)
    img = read_color(mem, cfg, W, H)
    assert tuple(img[3, 5]) == (0, 0, 255) and tuple(img[7, 12]) == (0, 255, 0)
    assert tuple(img[0, 0]) == (255, 0, 0)


@pytest.mark.parametrize("hazard_bits", [6, 7])
def test_hazard_compare_on_low_bits_is_conservative(hazard_bits):
    """The hazard slots compare the low ``hazard_bits`` of x and y: pixels 64 apart alias
    with 6 bits (a stall, never a wrong result) and are told apart with 7."""
    w, h = 130, 2
    n = 60
    rng = np.random.default_rng(13)
    frags = {
        # 0, 64, 1, 65, ...: every pixel once, neighbours 64 apart (the same low 6 bits)
        "x": (np.arange(n) // 2) + 64 * (np.arange(n) % 2),
        "y": np.zeros(n, int),
        "z": rng.integers(0, 1 << 24, n),
        **{c: rng.integers(0, 256, n) for c in "rgba"},
    }
    cfg = PixelConfig(depth_base=0, color_base=w * h, stride=w, color_format=1, blend=True)
    mem = np.zeros(2 * w * h, np.uint32)
    clear_buffers(mem, cfg, w, h, depth=(1 << 24) - 1, color=(10, 20, 30))
    init = mem.copy()
    process_fragments(frags, cfg, mem)
    memory = dict(
        depth_mem=MemoryConfig(latency=5, words_per_clock=2.0, seed=1),
        color_mem=MemoryConfig(latency=5, words_per_clock=2.0, seed=2),
    )
    got = run_pixel_rtl([(frags, cfg)], init, engine_kw={"hazard_bits": hazard_bits}, **memory)
    assert np.array_equal(got.depth_store[: w * h], mem[: w * h])
    assert np.array_equal(got.color_store[w * h :], mem[w * h :])
    if hazard_bits == 6:
        assert got.stats["hazard_stall_cycles"] > 5 * n  # every fragment waits
    else:
        assert got.stats["hazard_stall_cycles"] == 0
        assert got.in_cycles[-1] - got.in_cycles[0] == n - 1


INTERLEAVED_CASES = [
    # (depth_func, blend, dither, depth_write, color_write)
    (1, False, False, True, True),
    (3, True, True, True, True),
    (7, True, False, False, True),
    (5, False, True, True, False),
]


@pytest.mark.parametrize("case", INTERLEAVED_CASES, ids=str)
def test_interleaved_depth_and_colour_one_word(case):
    """Z16 + RGB565 in one word per pixel: bit-exact with the model, every transaction on
    the depth port, one read and one write per fragment that needs them."""
    func, blend, dither, dw, cw = case
    rng = np.random.default_rng(20 + func)
    base = 3
    cfg = PixelConfig(
        depth_func=func,
        blend=blend,
        dither=dither,
        depth_write=dw,
        color_write=cw,
        color_format=0,
        interleave=True,
        depth_base=base,
        color_base=0,
        stride=W,
    )
    frags = random_fragments(rng, 200, z_bits=16, z_levels=[0, 100, 200, 300, 65535])
    mem = np.zeros(base + W * H + 2, np.uint32)
    clear_buffers(mem, cfg, W, H, z_bits=16, depth=200, color=(30, 60, 90))
    init = mem.copy()
    counters = process_fragments(frags, cfg, mem, z_bits=16)
    got = run_pixel_rtl([(frags, cfg)], init, z_bits=16, valid_prob=0.8, seed=func, **SLOW_MEMORY)
    assert np.array_equal(got.depth_store, mem)
    assert np.array_equal(got.color_store, init)
    assert got.color_counters["reads"] == got.color_counters["writes"] == 0
    reads = 200 if func not in (0, 7) or (blend and cw and func != 0) else 0
    assert got.depth_counters["reads"] == reads
    assert got.depth_counters["writes"] == (counters.depth_passed if dw or cw else 0)
    assert got.stats["written"] == counters.written
    assert got.stats["depth_passed"] == counters.depth_passed


def test_interleaved_one_fragment_per_clock_on_one_port():
    """Depth test, depth write and colour write through one port at one read and one
    write per clock: one fragment per clock (separate buffers need two writes)."""
    rng = np.random.default_rng(21)
    n = W * H
    order = rng.permutation(n)
    frags = {
        "x": order % W,
        "y": order // W,
        "z": rng.integers(0, 1 << 16, n),
        **{c: rng.integers(0, 256, n) for c in "rgba"},
    }
    cfg = PixelConfig(depth_func=3, color_format=0, interleave=True, depth_base=0, stride=W)
    mem = np.zeros(W * H, np.uint32)
    clear_buffers(mem, cfg, W, H, z_bits=16, depth=65535, color=(0, 0, 0))
    init = mem.copy()
    process_fragments(frags, cfg, mem, z_bits=16)
    got = run_pixel_rtl(
        [(frags, cfg)],
        init,
        z_bits=16,
        depth_mem=MemoryConfig(latency=6, words_per_clock=2.0, seed=1),
        color_mem=MemoryConfig(latency=6, words_per_clock=2.0, seed=2),
    )
    assert np.array_equal(got.depth_store, mem)
    assert got.depth_counters["writes"] == n and got.color_counters["writes"] == 0
    assert got.in_cycles[-1] - got.in_cycles[0] == n - 1


def test_engine_rejects_bad_parameters():
    with warnings.catch_warnings():  # the half-built component warns when collected
        warnings.simplefilter("ignore", UnusedElaboratable)
        for kw, msg in (
            ({"queue_depth": 12}, "queue_depth=12"),
            ({"addr_bits": 40}, "addr_bits=40"),
            ({"z_bits": 20}, "z_bits=20"),
            ({"hazard_bits": 0}, "hazard_bits=0"),
        ):
            with pytest.raises(ConfigError, match=msg):
                PixelEngine(**kw)
        gc.collect()


# ---- slow: every depth function x format x depth width x blend --------------------------

SLOW_CASES = list(itertools.product(range(8), (0, 1), (16, 24), (False, True)))


@pytest.mark.slow
@pytest.mark.parametrize("case", SLOW_CASES, ids=str)
def test_rtl_matches_model_every_configuration(case):
    func, fmt, z_bits, blend = case
    rng = np.random.default_rng(1000 + func * 8 + fmt * 4 + (z_bits == 16) * 2 + blend)
    cfg = config(z_bits, fmt, depth_func=func, blend=blend, dither=fmt == 0 and func % 2 == 1)
    frags = random_fragments(rng, 400, z_bits=z_bits, z_levels=[0, 50, 100, 150, (1 << z_bits) - 1])
    check_against_model(
        [(frags, cfg)],
        z_bits=z_bits,
        clear_z=100,
        valid_prob=0.8,
        seed=func + 10 * fmt,
        **SLOW_MEMORY,
    )


@pytest.mark.slow
def test_rtl_long_overdraw_stream():
    rng = np.random.default_rng(9)
    frags = random_fragments(rng, 4000)
    frags["x"] = np.clip(rng.normal(8, 3, 4000).astype(int), 0, W - 1)  # hot spot: many hazards
    check_against_model(
        [(frags, config(24, 0, depth_func=3, blend=True, dither=True))],
        valid_prob=0.9,
        queue_depth=8,
        **SLOW_MEMORY,
    )


def test_small_queue_fills_and_still_matches():
    """queue_depth 2 (8 hazard slots) against latency up to 12: queue and ring run full."""
    rng = np.random.default_rng(12)
    frags = random_fragments(rng, 150, z_levels=[10, 20, 30])
    got, _ = check_against_model(
        [(frags, config(24, 1, depth_func=3, blend=True))],
        clear_z=25,
        queue_depth=2,
        depth_mem=MemoryConfig(latency=(6, 12), seed=9),
        color_mem=MemoryConfig(latency=(6, 12), seed=10),
    )
    # at most 2 reads in flight: well under one fragment per clock
    assert got.in_cycles[-1] - got.in_cycles[0] > 3 * 150
