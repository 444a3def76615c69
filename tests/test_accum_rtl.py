"""hdl.accum.AccumBlender == model.accum_int bit for bit, under random memory latency,
stalls, valid gaps and ready backpressure (pysim, sim.memory.MemoryModel)."""

import numpy as np
import pytest

from hdl.accum import AccumBlender
from model.accum_int import AccumBuffer, AccumConfigError
from sim.memory import MemoryConfig
from sim.rtl_accum import accumulate, clear, load, model_run, resolve, run_blender

#: a block that stops accepting would hang the pysim feeders: fail instead
pytestmark = pytest.mark.timeout(300)

#: a hostile memory: random latency, one word per clock shared by reads and writes, stalls
HOSTILE = MemoryConfig(latency=(1, 11), words_per_clock=1.0, stall_prob=0.15, seed=7)
BUSY = dict(valid_prob=0.7, ready_prob=0.6)


def _frames(rng, n, h, w, scale=1):
    return [rng.integers(0, 256, (h * scale, w * scale, 3), dtype=np.uint8) for _ in range(n)]


def _check(dut, commands, frames, memory, seed=0, init=None, init_weight=0, **kw):
    run = run_blender(dut, commands, frames, memory=memory, seed=seed, init_words=init, **kw)
    want, words = model_run(dut.config, commands, frames, init, init_weight)
    assert np.array_equal(run.memory, words), "accumulation buffer differs from the model"
    assert len(run.resolved) == len(want)
    for got, exp in zip(run.resolved, want):
        assert np.array_equal(got, exp), "resolved frame differs from the model"
    return run


@pytest.mark.parametrize("n", [1, 2, 3, 4, 8, 16])
def test_n_passes_accumulate_and_resolve(n):
    rng = np.random.default_rng(n)
    h, w = 3, 5
    dut = AccumBlender(w, h, max_weight=16, outstanding=8)
    frames = _frames(rng, n, h, w)
    cmds = [load()] + [accumulate() for _ in range(n - 1)] + [resolve(n)]
    run = _check(dut, cmds, frames, HOSTILE, seed=n, **BUSY)
    # each pixel read-modify-written exactly once per ACCUMULATE, written once per LOAD
    c = run.memory_counters
    assert c["writes"] == n * h * w
    assert c["reads"] == (n - 1) * h * w + h * w  # accumulate reads + the resolve reads


def test_the_maximum_of_an_instance():
    """max_weight 24: 24 passes fill the 13-bit channels to 255 * 24 = 6120 exactly."""
    rng = np.random.default_rng(24)
    dut = AccumBlender(3, 2, max_weight=24, outstanding=4)
    frames = _frames(rng, 23, 2, 3) + [np.full((2, 3, 3), 255, np.uint8)]
    frames[0][:] = 255  # one pixel sees 255 in every pass: the largest sum
    frames = [f.copy() for f in frames]
    for f in frames:
        f[0, 0] = 255
    cmds = [load()] + [accumulate() for _ in range(23)] + [resolve(24), resolve(7)]
    run = _check(dut, cmds, frames, HOSTILE, seed=3, **BUSY)
    assert run.resolved[0][0, 0].tolist() == [255, 255, 255]
    assert dut.config.channel_bits == 13


@pytest.mark.parametrize("divisor", [1, 2, 3, 4, 8, 16, 255, 256])
def test_resolve_of_any_sum(divisor):
    """Preloaded sums: 0, the maximum 255*D, both sides of every rounding boundary."""
    rng = np.random.default_rng(divisor)
    h, w = 4, 6
    dut = AccumBlender(w, h, max_weight=256, outstanding=8)
    n = h * w * 3
    q = rng.integers(0, 256, n)
    edge = np.concatenate([[0, 255 * divisor], q[: n // 2] * divisor + (divisor - 1) // 2])
    edge = np.concatenate([edge, q[: n // 4] * divisor + divisor // 2])
    s = np.clip(np.concatenate([edge, rng.integers(0, 255 * divisor + 1, n)])[:n], 0, 255 * divisor)
    s = s.reshape(h, w, 3)
    buf = AccumBuffer(dut.config)
    buf.sums = s
    run = _check(
        dut, [resolve(divisor)], [], HOSTILE, init=buf.words(), init_weight=divisor, **BUSY
    )
    # and the model itself rounds to nearest, ties up (independent reference)
    assert np.array_equal(run.resolved[0], (2 * s + divisor) // (2 * divisor))


@pytest.mark.parametrize("dither", [False, True])
def test_rgb565_resolve_with_dither(dither):
    rng = np.random.default_rng(11)
    h, w = 6, 7  # width not a multiple of 4: the dither x counter wraps mid-row
    dut = AccumBlender(w, h, max_weight=8, outstanding=8)
    frames = _frames(rng, 3, h, w)
    cmds = [load(), accumulate(), accumulate(2), resolve(4, rgb565=True, dither=dither)]
    run = _check(dut, cmds, frames, HOSTILE, **BUSY)
    assert run.resolved[0][..., 0].max() <= 31 and run.resolved[0][..., 1].max() <= 63


@pytest.mark.parametrize("scale,w", [(2, 2), (3, 2), (2, 1)])
def test_downsample_with_back_to_back_words(scale, w):
    """scale x scale box filter: consecutive pixels hit one word (taken from the previous
    result) and the next rows hit it again within the in-flight window (w < outstanding);
    w = 1: the next row's first read follows the word's last pixel directly."""
    rng = np.random.default_rng(scale)
    h = 3
    dut = AccumBlender(w, h, max_weight=64, max_scale=4, outstanding=16)
    frames = _frames(rng, 3, h, w, scale)
    k2 = scale * scale
    cmds = [load(1, scale), accumulate(1, scale), accumulate(2, scale), resolve(4 * k2)]
    run = _check(dut, cmds, frames, HOSTILE, **BUSY)
    assert run.memory_counters["writes"] == 3 * h * w * k2


@pytest.mark.parametrize("w", [1, 2, 7])
def test_two_in_flight_and_narrow_frames(w):
    """outstanding 2 (the in-flight queue is full most of the time) and frames 1 and 2 wide
    (the dither x counter has fewer than 2 bits)."""
    rng = np.random.default_rng(20 + w)
    h = 5
    dut = AccumBlender(w, h, max_weight=64, max_scale=2, outstanding=2)
    frames = _frames(rng, 2, h, w) + _frames(rng, 1, h, w, 2)
    cmds = [load(9), accumulate(), accumulate(3, 2), resolve(22, rgb565=True, dither=True)]
    _check(dut, cmds, frames, HOSTILE, seed=w, **BUSY)


def test_clear_then_accumulate_over_garbage():
    rng = np.random.default_rng(12)
    h, w = 3, 4
    dut = AccumBlender(w, h, max_weight=16, outstanding=4, base_addr=5)
    garbage = rng.integers(0, 1 << 48, h * w).astype(np.uint64)
    frames = _frames(rng, 2, h, w)
    cmds = [clear(), accumulate(), accumulate(3), resolve(4), clear(), resolve(1)]
    run = _check(dut, cmds, frames, HOSTILE, init=garbage, **BUSY)
    assert not run.resolved[1].any()


def test_one_pixel_per_clock_when_memory_keeps_up():
    rng = np.random.default_rng(13)
    h, w = 8, 16
    dut = AccumBlender(w, h, max_weight=16, outstanding=16)
    frames = _frames(rng, 3, h, w)
    cmds = [load(), accumulate(), accumulate(), resolve(3)]
    run = _check(dut, cmds, frames, MemoryConfig(latency=8, words_per_clock=2.0))
    per_cmd = np.diff(run.cmd_cycles + [run.cycles])
    # pixels + pipeline and memory latency (a drain per command), no per-pixel stalls
    assert np.all(per_cmd[1:3] <= h * w + 8 + 6), per_cmd
    assert run.memory_counters["read_wait_cycles"] == 0


def test_refused_at_elaboration():
    with pytest.raises(AccumConfigError, match="do not fit the 32-bit memory word"):
        AccumBlender(4, 4, max_weight=256, data_width=32)
    with pytest.raises(AccumConfigError, match="reaches 1024 words"):
        AccumBlender(40, 30, addr_width=10)
    with pytest.raises(AccumConfigError, match="outstanding 3"):
        AccumBlender(4, 4, outstanding=3)


def test_the_memory_must_hold_the_frame():
    dut = AccumBlender(8, 8, addr_width=12, base_addr=10)
    with pytest.raises(AccumConfigError, match="needs 74 words; the memory holds 64"):
        run_blender(dut, [resolve(1)], [], memory_words=64)


@pytest.mark.slow
@pytest.mark.parametrize("n", [1, 2, 3, 4, 8, 16])
def test_n_passes_bigger_frame(n):
    rng = np.random.default_rng(100 + n)
    h, w = 9, 13
    dut = AccumBlender(w, h, max_weight=256, outstanding=16)
    frames = _frames(rng, n, h, w)
    cmds = [load()] + [accumulate() for _ in range(n - 1)]
    cmds += [resolve(n), resolve(n, rgb565=True, dither=True)]
    _check(
        dut,
        cmds,
        frames,
        MemoryConfig(latency=(2, 20), words_per_clock=1.5, stall_prob=0.1, seed=n),
        seed=n,
        **BUSY,
    )


@pytest.mark.slow
def test_256_passes_the_maximum():
    rng = np.random.default_rng(256)
    h, w = 2, 3
    dut = AccumBlender(w, h, max_weight=256, outstanding=8)
    frames = _frames(rng, 256, h, w)
    for f in frames:
        f[1, 2] = 255  # the largest sum: 255 * 256 = 65280 in 16-bit channels
    cmds = [load()] + [accumulate() for _ in range(255)]
    cmds += [resolve(256), resolve(255), resolve(256, rgb565=True, dither=True)]
    _check(
        dut,
        cmds,
        frames,
        MemoryConfig(latency=(1, 6), stall_prob=0.05, seed=2),
        valid_prob=0.8,
        ready_prob=0.7,
    )


@pytest.mark.slow
@pytest.mark.parametrize("scale", [2, 4])
def test_downsample_bigger(scale):
    rng = np.random.default_rng(200 + scale)
    h, w = 5, 9
    dut = AccumBlender(w, h, max_weight=64, max_scale=4, outstanding=16)
    frames = _frames(rng, 2, h, w, scale)
    k2 = scale * scale
    cmds = [
        load(1, scale),
        accumulate(3, scale),
        resolve(4 * k2),
        resolve(4 * k2, rgb565=True, dither=True),
    ]
    _check(dut, cmds, frames, HOSTILE, **BUSY)


@pytest.mark.slow
def test_resolve_rtl_exhaustive_every_divisor_every_sum():
    """The RTL divider on every sum 0..255*256 (every sum N <= 256 passes can make), for
    every divisor 1..256, on the compiled engine: 256 RESOLVEs of one memory image."""
    from sim.compiled import ToolMissing

    smax = 255 * 256
    side = 148  # 148 * 148 * 3 = 65712 channel slots >= 65281 sums
    sums = np.arange(side * side * 3) % (smax + 1)
    dut = AccumBlender(side, side, max_weight=256, outstanding=16)
    buf = AccumBuffer(dut.config)
    buf.sums = sums.reshape(side, side, 3)
    cmds = [resolve(d) for d in range(1, 257)]
    try:
        run = run_blender(
            dut,
            cmds,
            [],
            init_words=buf.words(),
            engine="compiled",
            ready_prob=0.9,
            memory=MemoryConfig(latency=(1, 5), seed=9),
        )
    except ToolMissing as exc:
        pytest.skip(f"compiled engine unavailable: {exc}")
    for d, got in zip(range(1, 257), run.resolved):
        s = buf.sums
        exact = np.minimum((2 * s + d) // (2 * d), 255)  # independent: round half up, clamp
        assert np.array_equal(got, exact), d


@pytest.mark.slow
@pytest.mark.parametrize("case", range(24))
def test_random_configurations(case):
    """Random sizes, scales, weights, in-flight depths and memory timing, bit for bit."""
    rng = np.random.default_rng(1000 + case)
    w, h = int(rng.integers(1, 10)), int(rng.integers(1, 6))
    scale = int(rng.integers(1, 5))
    outstanding = int(rng.choice([2, 4, 8, 16]))
    dut = AccumBlender(
        w,
        h,
        max_weight=1024,
        max_scale=4,
        outstanding=outstanding,
        base_addr=int(rng.integers(0, 50)),
    )
    n = int(rng.integers(1, 5))
    weights = [int(v) for v in rng.integers(1, 256, n)]
    while sum(weights) * scale * scale > 1024:
        weights = [max(1, v // 2) for v in weights]
    frames = _frames(rng, n, h, w, scale)
    cmds = [load(weights[0], scale)] + [accumulate(v, scale) for v in weights[1:]]
    total = sum(weights) * scale * scale
    cmds.append(resolve(total, rgb565=bool(rng.integers(0, 2)), dither=bool(rng.integers(0, 2))))
    cmds.append(resolve(int(rng.integers(1, total + 1))))
    lo = int(rng.integers(1, 8))
    mem = MemoryConfig(
        latency=(lo, lo + int(rng.integers(0, 12))),
        words_per_clock=float(rng.choice([0.5, 1.0, 1.5, 2.0])),
        stall_prob=float(rng.uniform(0, 0.3)),
        seed=case,
    )
    _check(
        dut,
        cmds,
        frames,
        mem,
        seed=case,
        valid_prob=float(rng.uniform(0.4, 1.0)),
        ready_prob=float(rng.uniform(0.3, 1.0)),
    )


@pytest.mark.parametrize("w,h,outstanding", [(4, 2, 8), (2, 4, 2)])
def test_ogss15_one_and_a_half_downsample(w, h, outstanding):
    """GeForce2-style 1.5 x 1.5: 3x3 input blocks into 2x2 words (line buffer, two items
    per three pixels), mixed with an integer-scale pass, under the hostile memory."""
    rng = np.random.default_rng(30 + w)
    dut = AccumBlender(w, h, max_weight=64, max_scale=2, outstanding=outstanding, ogss15=True)
    big = [rng.integers(0, 256, (h * 3 // 2, w * 3 // 2, 3), dtype=np.uint8) for _ in range(2)]
    frames = big + _frames(rng, 1, h, w, 2)
    cmds = [load(1, 1.5), accumulate(1, 1.5), accumulate(1, 2), resolve(22)]
    cmds.append(resolve(22, rgb565=True, dither=True))
    run = _check(dut, cmds, frames, HOSTILE, seed=w, **BUSY)
    # a 1.5 pass makes one item (one read-modify-write) per big row and output column:
    # 3H/2 rows x W columns; the scale-2 pass one per input pixel
    assert run.memory_counters["writes"] == 2 * (3 * h // 2) * w + 4 * h * w


def test_ogss15_refusals():
    with pytest.raises(AccumConfigError, match="even buffer size"):
        AccumBlender(5, 4, ogss15=True)
    dut = AccumBlender(4, 4)
    with pytest.raises(AccumConfigError, match="built with ogss15"):
        run_blender(dut, [load(1, 1.5), resolve(9)], [np.zeros((6, 6, 3), np.uint8)])


@pytest.mark.slow
@pytest.mark.parametrize("case", range(8))
def test_random_ogss15_configurations(case):
    rng = np.random.default_rng(2000 + case)
    w, h = 2 * int(rng.integers(1, 6)), 2 * int(rng.integers(1, 4))
    outstanding = int(rng.choice([2, 4, 8, 16]))
    dut = AccumBlender(
        w,
        h,
        max_weight=128,
        outstanding=outstanding,
        ogss15=True,
        base_addr=int(rng.integers(0, 30)),
    )
    n = int(rng.integers(1, 5))
    frames = [rng.integers(0, 256, (3 * h // 2, 3 * w // 2, 3), dtype=np.uint8) for _ in range(n)]
    cmds = [load(1, 1.5)] + [accumulate(1, 1.5) for _ in range(n - 1)]
    cmds += [resolve(9 * n), resolve(9 * n, rgb565=True, dither=True)]
    lo = int(rng.integers(1, 8))
    mem = MemoryConfig(
        latency=(lo, lo + int(rng.integers(0, 12))),
        words_per_clock=float(rng.choice([0.5, 1.0, 2.0])),
        stall_prob=float(rng.uniform(0, 0.3)),
        seed=case,
    )
    _check(
        dut,
        cmds,
        frames,
        mem,
        seed=case,
        valid_prob=float(rng.uniform(0.4, 1.0)),
        ready_prob=float(rng.uniform(0.3, 1.0)),
    )
