"""hdl.accum_unit.AccumUnit == model.accum_int (unit_run) on the whole memory image, under a
memory with random latency, bandwidth limits and stalls, and command valid gaps (pysim,
sim.memory.MemoryModel through sim.streams.run_streams)."""

import numpy as np
import pytest

from hdl.accum_unit import AccumUnit
from model.accum_int import (
    OP_ACCUMULATE,
    OP_CLEAR,
    OP_LOAD,
    OP_RESOLVE,
    AccumCommand,
    AccumConfigError,
    AccumRegs,
    effective_params,
    unit_read_sums,
    unit_run,
)
from sim.memory import MemoryConfig
from sim.rtl_accum import run_unit

pytestmark = pytest.mark.timeout(300)

#: random latency 1..11, one request per clock for reads and writes together, 15 % stalls
HOSTILE = MemoryConfig(latency=(1, 11), words_per_clock=1.0, stall_prob=0.15, seed=7)


def clear():
    return AccumCommand(OP_CLEAR)


def load(w=1):
    return AccumCommand(OP_LOAD, w)


def acc(w=1):
    return AccumCommand(OP_ACCUMULATE, w)


def resolve(d, rgb565=False, dither=False):
    return AccumCommand(OP_RESOLVE, divisor=d, rgb565=rgb565, dither=dither)


def _image(rng, words):
    return rng.integers(0, 1 << 32, words, dtype=np.uint64).astype(np.uint32)


def _check(dut, regs, cmds, image, memory=HOSTILE, seed=0, valid_prob=0.6, **kw):
    """Run the RTL, compare the whole final memory image with the model's, return the run."""
    want = unit_run(image.copy(), dut.params, regs, cmds)
    run = run_unit(dut, regs, cmds, image, memory=memory, seed=seed, valid_prob=valid_prob, **kw)
    bad = np.flatnonzero(run.memory != want)
    assert not len(bad), f"{len(bad)} words differ, first at {bad[:8]}"
    assert not np.array_equal(want, image)  # the commands did change the image
    return run


def _expected_requests(dut, regs, cmds):
    """Reads and writes the commands must make (from the documented access pattern)."""
    px = regs.width * regs.height
    k2 = regs.scale**2
    wpp = effective_params(dut.params, regs).words_per_pixel
    reads = writes = 0
    for c in cmds:
        if c.op == OP_CLEAR:
            writes += wpp * px
        elif c.op == OP_LOAD:
            reads, writes = reads + k2 * px, writes + wpp * px
        elif c.op == OP_ACCUMULATE:
            reads, writes = reads + (k2 + wpp) * px, writes + wpp * px
        else:
            reads, writes = reads + wpp * px, writes + px
    return reads, writes


def test_one_word_sums_four_passes_scale_1():
    """max_weight 4: 10-bit channels, one word a pixel; CLEAR over garbage, passes of
    different weights, RESOLVE to RGB888 and to RGB565 with dither, counters."""
    rng = np.random.default_rng(1)
    w, h = 12, 8
    dut = AccumUnit(11, max_weight=4, outstanding=8)
    assert dut.params.words_per_pixel == 1
    regs = AccumRegs(w, h, src_base=5, src_stride=w + 3, accum_base=400, dst_base=600)
    cmds = [clear(), acc(1), load(2), acc(1), acc(1), resolve(4), resolve(3, True, True)]
    run = _check(dut, regs, cmds, _image(rng, 2048), seed=1)
    c = run.counters
    assert (c["reads"], c["writes"]) == _expected_requests(dut, regs, cmds)
    assert (c["reads"], c["writes"]) == (
        run.memory_counters["reads"],
        run.memory_counters["writes"],
    )
    assert c["busy_cycles"] + c["idle_cycles"] == run.cycles  # every clock is one or the other
    assert 0 < c["stall_cycles"] < c["busy_cycles"]
    assert c["idle_cycles"] >= 1


@pytest.mark.parametrize("scale", [1, 2])
def test_two_word_sums(scale):
    """max_weight 16: 12-bit channels, two words a pixel (low word first)."""
    rng = np.random.default_rng(10 + scale)
    w, h = 12, 8
    dut = AccumUnit(12, max_weight=16, max_scale=2, outstanding=8)
    assert dut.params.words_per_pixel == 2
    regs = AccumRegs(
        w,
        h,
        src_base=9,
        src_stride=scale * w + 1,
        scale=scale,
        accum_base=1200,
        dst_base=1500,
        dst_stride=w + 1,
    )
    k2 = scale * scale
    weights = [3, 1] if scale == 1 else [1, 2]
    cmds = [load(weights[0]), acc(weights[1]), resolve(sum(weights) * k2)]
    cmds += [resolve(sum(weights) * k2 - 1, True, False), resolve(7, True, True)]
    run = _check(dut, regs, cmds, _image(rng, 4096), seed=scale)
    assert (run.counters["reads"], run.counters["writes"]) == _expected_requests(dut, regs, cmds)


def test_packed_sums_in_a_two_word_build():
    """max_weight 16 with the ``packed`` register: one word a pixel (10-bit channels, as a
    max_weight 4 build), CLEAR over garbage, four passes, RESOLVE; the next command without
    ``packed`` goes back to two words. Two memory accesses a pixel per ACCUMULATE."""
    rng = np.random.default_rng(21)
    w, h = 12, 8
    dut = AccumUnit(12, max_weight=16, outstanding=8)
    assert dut.params.words_per_pixel == 2
    regs = AccumRegs(w, h, src_base=5, src_stride=w + 3, accum_base=400, dst_base=600, packed=1)
    assert effective_params(dut.params, regs).words_per_pixel == 1
    cmds = [clear(), load(1), acc(2), acc(1), resolve(4), resolve(3, True, True)]
    image = _image(rng, 4096)
    run = _check(dut, regs, cmds, image, seed=3)
    assert (run.counters["reads"], run.counters["writes"]) == _expected_requests(dut, regs, cmds)
    # one word a pixel: the words after the buffer's w*h keep the garbage
    assert np.array_equal(run.memory[400 + w * h : 600], image[400 + w * h : 600])
    sums = unit_read_sums(run.memory, dut.params, regs)
    assert sums.max() <= 4 * 255 and (run.memory[400 : 400 + w * h] >> 30).max() == 0
    # the same build, same registers but unpacked: two words a pixel again
    two = AccumRegs(w, h, src_base=5, src_stride=w + 3, accum_base=400, dst_base=600)
    run2 = _check(dut, two, [load(3), acc(5), resolve(8)], image, seed=4)
    assert run2.counters["writes"] == 2 * 2 * w * h + w * h


def test_packed_full_rate():
    """Packed ACCUMULATE of a two-word build at 2 clocks a pixel with a fast memory (the
    read channel carries the pass pixel and the sum word)."""
    w, h = 32, 8
    dut = AccumUnit(12, max_weight=16, outstanding=16)
    regs = AccumRegs(w, h, src_base=0, accum_base=1024, dst_base=2048, packed=1)
    image = np.zeros(4096, np.uint32)
    image[: w * h] = np.arange(w * h, dtype=np.uint32) * 0x010101
    fast = MemoryConfig(latency=2, words_per_clock=2.0)
    run = run_unit(dut, regs, [load(1), acc(1)], image, memory=fast, valid_prob=1.0)
    want = unit_run(image.copy(), dut.params, regs, [load(1), acc(1)])
    assert np.array_equal(run.memory, want)
    assert run.cycles <= w * h * 3 + 40  # LOAD 1 + ACCUMULATE 2 clocks a pixel (+ latency)


@pytest.mark.parametrize("divisor", [1, 3, 4, 16])
def test_resolve_of_any_sum(divisor):
    """Preloaded accumulation words: random sums, 0, the maximum, both sides of rounding
    boundaries, and garbage in the word bits above 3C (ignored)."""
    rng = np.random.default_rng(divisor)
    w, h = 5, 4
    dut = AccumUnit(10, max_weight=16, outstanding=4)
    regs = AccumRegs(w, h, src_base=900, accum_base=0, dst_base=100, dst_stride=7)
    image = _image(rng, 1024)
    c = dut.params.channel_bits
    q = rng.integers(0, 256, (h, w, 3))
    sums = np.clip(q * divisor + rng.integers(-1, 2, (h, w, 3)) * ((divisor - 1) // 2), 0, None)
    sums[0, 0] = 0
    sums[0, 1] = 255 * divisor
    sums[1, 0] = (1 << c) - 1  # beyond any real sum: saturates
    v = sums[..., 0] | (sums[..., 1] << c) | (sums[..., 2] << 2 * c)
    v = v | (rng.integers(0, 1 << (64 - 3 * c), (h, w)) << 3 * c)
    image[0 : 2 * w * h : 2] = (v & 0xFFFFFFFF).reshape(-1)
    image[1 : 2 * w * h : 2] = (v >> 32).reshape(-1)
    run = _check(dut, regs, [resolve(divisor)], image, seed=divisor)
    got = run.memory[100 + np.arange(h)[:, None] * 7 + np.arange(w)[None, :]].astype(np.int64)
    rgb = np.stack([(got >> 16) & 255, (got >> 8) & 255, got & 255], -1)
    # independent of the model: round half up, clamp
    assert np.array_equal(rgb, np.minimum((2 * sums + divisor) // (2 * divisor), 255))


@pytest.mark.parametrize("w,h", [(1, 1), (1, 5), (6, 1), (3, 3)])
def test_narrow_frames_scale_2(w, h):
    """Frames one pixel wide or high (the row counters wrap at once), RGB565 into an odd
    stride (the halves alternate between rows)."""
    rng = np.random.default_rng(20 + w + h)
    dut = AccumUnit(10, max_weight=4, max_scale=2, outstanding=2)
    regs = AccumRegs(w, h, src_base=1, scale=2, accum_base=300, dst_base=500, dst_stride=w + 2)
    cmds = [load(1), resolve(4, True, True), resolve(3)]
    _check(dut, regs, cmds, _image(rng, 1024), seed=w)


def test_registers_sampled_on_acceptance_pass_buffers_per_command():
    """Each pass in its own colour buffer, the registers changed on the clock after each
    command is accepted (while it runs): the unit must use the values it accepted with."""
    rng = np.random.default_rng(8)
    w, h = 8, 4
    dut = AccumUnit(11, max_weight=4, outstanding=4)
    per = [AccumRegs(w, h, src_base=40 * n, accum_base=500, dst_base=700) for n in range(3)]
    per.append(AccumRegs(w, h, src_base=0, accum_base=500, dst_base=900, dst_stride=w + 1))
    cmds = [load(2), acc(1), acc(1), resolve(4, True, True)]
    image = _image(rng, 2048)
    want = image.copy()
    for c, r in zip(cmds, per):
        unit_run(want, dut.params, r, [c])
    run = run_unit(dut, per, cmds, image, memory=HOSTILE, seed=2, valid_prob=0.5)
    assert np.array_equal(run.memory, want)
    assert not np.array_equal(want[900:920], image[900:920])


def test_full_rate_when_the_memory_keeps_up():
    """Reads are the limit: with a read and a write per clock, a command costs its reads
    per pixel x pixels plus a drain of about the read latency."""
    rng = np.random.default_rng(7)
    w, h, lat = 16, 8, 6
    px = w * h
    dut = AccumUnit(12, max_weight=4, outstanding=16)
    regs = AccumRegs(w, h, src_base=0, accum_base=1000, dst_base=2000)
    cmds = [clear(), load(), acc(), resolve(2)]
    run = _check(dut, regs, cmds, _image(rng, 4096), MemoryConfig(latency=lat), valid_prob=1.0)
    per = np.diff(run.cmd_cycles + [run.cycles])
    reads_per_px = [1, 1, 2, 1]  # CLEAR: one write a pixel
    for n, (cycles, rpp) in enumerate(zip(per, reads_per_px)):
        assert rpp * px <= cycles <= rpp * px + lat + 12, (n, per)
    assert run.memory_counters["read_wait_cycles"] == 0


def test_refused():
    with pytest.raises(AccumConfigError, match="max_weight 0"):
        AccumUnit(max_weight=0)
    with pytest.raises(AccumConfigError, match="outstanding 3"):
        AccumUnit(outstanding=3)
    dut = AccumUnit(10, max_weight=4)
    regs = AccumRegs(8, 8, accum_base=10)
    with pytest.raises(AccumConfigError, match="overlaps the source"):
        run_unit(dut, regs, [load()], np.zeros(1024, np.uint32))
    dut = AccumUnit(10, max_weight=4)
    regs = AccumRegs(8, 8, accum_base=100)
    with pytest.raises(AccumConfigError, match="total weight reaches 5"):
        run_unit(dut, regs, [load(1), acc(2), acc(2)], np.zeros(1024, np.uint32))


@pytest.mark.slow
@pytest.mark.parametrize("max_weight,scale,w,h", [(4, 1, 40, 24), (4, 2, 40, 24), (256, 2, 24, 16)])
def test_bigger_frames(max_weight, scale, w, h):
    rng = np.random.default_rng(100 + max_weight + scale)
    dut = AccumUnit(16, max_weight=max_weight, max_scale=2, outstanding=16)
    regs = AccumRegs(
        w,
        h,
        src_base=17,
        src_stride=scale * w + 5,
        scale=scale,
        accum_base=20000,
        dst_base=30000,
        dst_stride=w + 3,
    )
    k2 = scale * scale
    n = max_weight // k2
    weights = [1] * n if max_weight == 4 else [60, 1, 2][: max(1, n)]
    cmds = [clear()] + [acc(v) for v in weights] + [resolve(sum(weights) * k2)]
    cmds += [resolve(sum(weights) * k2, True, True)]
    mem = MemoryConfig(latency=(2, 20), words_per_clock=1.5, stall_prob=0.1, seed=scale)
    _check(dut, regs, cmds, _image(rng, 1 << 16), mem, seed=scale, valid_prob=0.5)


@pytest.mark.slow
@pytest.mark.parametrize("case", range(12))
def test_random_configurations(case):
    """Random sizes, bases, strides, scales, max_weight (one- and two-word), in-flight
    depths, command sequences and memory timing, bit for bit on the whole image."""
    rng = np.random.default_rng(1000 + case)
    max_weight = int(rng.choice([1, 4, 5, 16, 256, 4096]))
    max_scale = int(rng.integers(1, 5))
    dut = AccumUnit(
        13, max_weight=max_weight, max_scale=max_scale, outstanding=int(rng.choice([2, 4, 8, 16]))
    )
    scale = int(rng.integers(1, max_scale + 1))
    w, h = int(rng.integers(1, 14)), int(rng.integers(1, 8))
    src_stride = scale * w + int(rng.integers(0, 4))
    src_words = (scale * h - 1) * src_stride + scale * w
    src_base = int(rng.integers(0, 100))
    accum_base = src_base + src_words + int(rng.integers(0, 50))
    dst_base = accum_base + 2 * w * h + int(rng.integers(0, 50))
    regs = AccumRegs(
        w,
        h,
        src_base=src_base,
        src_stride=src_stride,
        scale=scale,
        accum_base=accum_base,
        dst_base=dst_base,
        dst_stride=w + int(rng.integers(0, 5)),
    )
    k2 = scale * scale
    cmds = []
    total = 0
    for _ in range(int(rng.integers(1, 5))):
        room = max_weight // k2 - total
        if room < 1:
            break
        wt = int(rng.integers(1, min(room, 255) + 1))
        op = OP_LOAD if not cmds or rng.random() < 0.2 else OP_ACCUMULATE
        total = (0 if op == OP_LOAD else total) + wt * k2
        cmds.append(AccumCommand(op, wt))
    if not cmds:  # max_weight below scale**2: resolve garbage only
        total = 1
    cmds.append(resolve(max(1, total), bool(rng.integers(0, 2)), bool(rng.integers(0, 2))))
    cmds.append(resolve(int(rng.integers(1, max_weight + 1)), True, bool(rng.integers(0, 2))))
    lo = int(rng.integers(1, 8))
    mem = MemoryConfig(
        latency=(lo, lo + int(rng.integers(0, 12))),
        words_per_clock=float(rng.choice([0.5, 1.0, 1.5, 2.0])),
        stall_prob=float(rng.uniform(0, 0.3)),
        seed=case,
    )
    _check(dut, regs, cmds, _image(rng, 1 << 13), mem, seed=case, valid_prob=rng.uniform(0.3, 1))


@pytest.mark.slow
def test_compiled_engine_matches_pysim():
    """The compiled engine (Verilator, same memory model in C++) gives the same image and
    the same command timing as pysim."""
    from sim.compiled import ToolMissing

    rng = np.random.default_rng(5)
    w, h = 12, 8
    regs = AccumRegs(w, h, src_base=3, scale=2, accum_base=1000, dst_base=1500)
    cmds = [clear(), acc(1), acc(2), resolve(12), resolve(12, True, True)]
    image = _image(rng, 2048)
    runs = []
    for engine in ("pysim", "compiled"):
        dut = AccumUnit(11, max_weight=16, max_scale=2, outstanding=8)
        try:
            runs.append(_check(dut, regs, cmds, image, seed=3, engine=engine))
        except ToolMissing as exc:
            pytest.skip(f"compiled engine unavailable: {exc}")
    assert runs[0].cmd_cycles == runs[1].cmd_cycles
    assert runs[0].memory_counters["reads"] == runs[1].memory_counters["reads"]


@pytest.mark.slow
def test_resolve_exhaustive_every_divisor_every_sum_compiled():
    """max_weight 16: every divisor 1..16 on every sum 0..255*16 a channel can hold, through
    the unit's gather and divider, on the compiled engine; equal to round half up, clamped
    (independent of the model) and to the model's image."""
    from sim.compiled import ToolMissing

    w, h = 40, 35  # 4200 channel slots >= 4081 sums
    smax = 255 * 16
    sums = (np.arange(w * h * 3) % (smax + 1)).reshape(h, w, 3)
    regs = AccumRegs(w, h, src_base=6000, accum_base=0, dst_base=3000)
    params = AccumUnit(13, max_weight=16, outstanding=16)
    c = params.params.channel_bits
    v = sums[..., 0] | (sums[..., 1] << c) | (sums[..., 2] << 2 * c)
    image = np.zeros(1 << 13, np.uint32)
    image[0 : 2 * w * h : 2] = (v & 0xFFFFFFFF).reshape(-1)
    image[1 : 2 * w * h : 2] = (v >> 32).reshape(-1)
    params._MustUse__silence = True
    for d in range(1, 17):
        dut = AccumUnit(13, max_weight=16, outstanding=16)
        mem = MemoryConfig(latency=(1, 5), seed=d)
        try:
            run = _check(dut, regs, [resolve(d)], image, mem, seed=d, engine="compiled")
        except ToolMissing as exc:
            pytest.skip(f"compiled engine unavailable: {exc}")
        got = run.memory[3000 : 3000 + w * h].astype(np.int64).reshape(h, w)
        rgb = np.stack([(got >> 16) & 255, (got >> 8) & 255, got & 255], -1)
        assert np.array_equal(rgb, np.minimum((2 * sums + d) // (2 * d), 255)), d
