"""model.accum_int's accumulation-unit functions (memory image in, memory image out) against
independent references, and the checks the driver calls before it emits commands."""

import numpy as np
import pytest

from model.accum_int import (
    OP_ACCUMULATE,
    OP_CLEAR,
    OP_LOAD,
    OP_RESOLVE,
    AccumBuffer,
    AccumCommand,
    AccumConfig,
    AccumConfigError,
    AccumRegs,
    AccumUnitParams,
    check_unit_commands,
    check_unit_passes,
    check_unit_regs,
    unit_read_sums,
    unit_run,
)


def _image(rng, words):
    return rng.integers(0, 1 << 32, words, dtype=np.uint64).astype(np.uint32)


def _put_pass(mem, regs, frame):
    """Write an RGB888 pass into the source buffer as the pixel engine does (0x00RRGGBB,
    byte 3 kept), by a loop (independent of the model's vectorized read)."""
    h, w, _ = frame.shape
    for y in range(h):
        for x in range(w):
            a = regs.src_base + y * regs.src_stride + x
            r, g, b = (int(v) for v in frame[y, x])
            mem[a] = (int(mem[a]) & 0xFF000000) | (r << 16) | (g << 8) | b


def _box_loop(frame, k):
    h, w = frame.shape[0] // k, frame.shape[1] // k
    out = np.zeros((h, w, 3), np.int64)
    for y in range(h):
        for x in range(w):
            out[y, x] = frame[k * y : k * y + k, k * x : k * x + k].reshape(-1, 3).sum(0)
    return out


@pytest.mark.parametrize("max_weight,wpp", [(1, 1), (4, 1), (5, 2), (16, 2), (8224, 2)])
def test_words_per_pixel_follow_the_channel_width(max_weight, wpp):
    p = AccumUnitParams(max_weight=max_weight)
    assert p.words_per_pixel == wpp
    assert 255 * max_weight < (1 << p.channel_bits) and 3 * p.channel_bits <= 32 * wpp


@pytest.mark.parametrize(
    "max_weight,scale,weights", [(4, 1, [1, 1, 2]), (16, 2, [1, 2, 1]), (256, 2, [30, 1, 33])]
)
def test_passes_accumulate_into_the_memory_image(max_weight, scale, weights):
    rng = np.random.default_rng(max_weight + scale)
    params = AccumUnitParams(addr_bits=12, max_weight=max_weight, max_scale=2)
    w, h = 5, 3
    regs = AccumRegs(
        w, h, src_base=7, src_stride=scale * w + 3, scale=scale, accum_base=600, dst_base=900
    )
    check_unit_regs(params, regs, 4096)
    mem = _image(rng, 4096)
    before = mem.copy()
    total = 0
    want = np.zeros((h, w, 3), np.int64)
    for i, wt in enumerate(weights):
        frame = rng.integers(0, 256, (scale * h, scale * w, 3), dtype=np.uint8)
        _put_pass(mem, regs, frame)
        op = OP_LOAD if i == 0 else OP_ACCUMULATE
        unit_run(mem, params, regs, [AccumCommand(op, wt)])
        want = (want if i else 0) + wt * _box_loop(frame, scale)
        total += wt * scale * scale
        assert np.array_equal(unit_read_sums(mem, params, regs), want)
    cmds = [AccumCommand(OP_LOAD, weights[0])] + [
        AccumCommand(OP_ACCUMULATE, v) for v in weights[1:]
    ]
    assert check_unit_commands(params, regs, cmds) == total
    # the rest of the image is untouched: only the source (bytes 0..2) and accum words moved
    lo, hi = regs.accum_range(params)
    outside = np.ones(4096, bool)
    outside[lo:hi] = False
    s_lo, s_hi = regs.src_range()
    outside[s_lo:s_hi] = False
    assert np.array_equal(mem[outside], before[outside])
    assert np.array_equal(mem[s_lo:s_hi] >> 24, before[s_lo:s_hi] >> 24)
    assert total <= max_weight


@pytest.mark.parametrize("rgb565,dither", [(False, False), (True, False), (True, True)])
def test_resolve_writes_the_pixel_engine_format(rgb565, dither):
    rng = np.random.default_rng(3 + rgb565 + dither)
    params = AccumUnitParams(addr_bits=12, max_weight=16)
    w, h, d = 7, 5, 6
    regs = AccumRegs(w, h, accum_base=0, dst_base=300, dst_stride=9)  # odd stride: halves swap
    mem = _image(rng, 1024)
    sums = rng.integers(0, 255 * d + 1, (h, w, 3))
    buf = AccumBuffer(AccumConfig(w, h, max_weight=16))
    buf.sums = sums
    c = params.channel_bits
    v = sums[..., 0] | (sums[..., 1] << c) | (sums[..., 2] << 2 * c)
    mem[0 : 2 * w * h : 2] = (v & 0xFFFFFFFF).reshape(-1)
    mem[1 : 2 * w * h : 2] = (v >> 32).reshape(-1)
    before = mem.copy()
    unit_run(mem, params, regs, [AccumCommand(OP_RESOLVE, divisor=d, rgb565=rgb565, dither=dither)])
    want = buf.resolve(d, "rgb565" if rgb565 else "rgb888", dither).astype(np.int64)
    if not rgb565:  # independent: round half up, in 0x00RRGGBB words, byte 3 kept
        assert np.array_equal(want, np.minimum((2 * sums + d) // (2 * d), 255))
    exp = [int(v) for v in before]  # the expected image, built word by word
    for y in range(h):
        for x in range(w):
            i = y * regs.dst_stride + x
            r, g, b = (int(t) for t in want[y, x])
            if rgb565:
                word, sh = regs.dst_base + i // 2, 16 * (i % 2)
                v565 = (r << 11) | (g << 5) | b
                exp[word] = (exp[word] & ~(0xFFFF << sh)) | (v565 << sh)
            else:
                a = regs.dst_base + i
                exp[a] = (exp[a] & 0xFF000000) | (r << 16) | (g << 8) | b
    assert [int(v) for v in mem] == exp


def test_clear_zeroes_exactly_the_accumulation_buffer():
    rng = np.random.default_rng(5)
    params = AccumUnitParams(addr_bits=10, max_weight=4)
    regs = AccumRegs(6, 4, accum_base=100)
    mem = _image(rng, 1024)
    before = mem.copy()
    unit_run(mem, params, regs, [AccumCommand(OP_CLEAR)])
    assert not mem[100:124].any()
    assert np.array_equal(mem[:100], before[:100]) and np.array_equal(mem[124:], before[124:])


def test_maximum_weight_fills_the_channels_without_wrapping():
    params = AccumUnitParams(addr_bits=10, max_weight=4)
    regs = AccumRegs(2, 2, src_base=0, accum_base=100, dst_base=200)
    mem = np.zeros(1024, np.uint32)
    mem[0:4] = 0x00FFFFFF
    cmds = [AccumCommand(OP_LOAD, 1)] + [AccumCommand(OP_ACCUMULATE, 1)] * 3
    assert check_unit_commands(params, regs, cmds) == 4
    unit_run(mem, params, regs, cmds + [AccumCommand(OP_RESOLVE, divisor=4)])
    assert np.all(unit_read_sums(mem, params, regs) == 1020)
    assert np.all(mem[200:204] == 0x00FFFFFF)


def test_refusals_name_the_value_and_the_range():
    p = AccumUnitParams(max_weight=4)
    regs = AccumRegs(8, 8)
    with pytest.raises(AccumConfigError, match=r"5 passes of weight 1 at scale 1: allowed 1\.\.4"):
        check_unit_passes(p, 5)
    with pytest.raises(AccumConfigError, match=r"2 passes .* scale 2: allowed 1\.\.1"):
        check_unit_passes(AccumUnitParams(max_weight=4, max_scale=2), 2, 1, 2)
    with pytest.raises(AccumConfigError, match=r"scale 3: allowed 1\.\.2"):
        check_unit_passes(p, 1, 1, 3)
    cmds = [AccumCommand(OP_LOAD, 2), AccumCommand(OP_ACCUMULATE, 3)]
    with pytest.raises(AccumConfigError, match=r"command 1 \(ACCUMULATE\).*total weight reaches 5"):
        check_unit_commands(p, regs, cmds)
    with pytest.raises(AccumConfigError, match=r"weight 0: allowed 1\.\.4"):
        check_unit_commands(p, regs, [AccumCommand(OP_LOAD, 0)])
    with pytest.raises(AccumConfigError, match=r"divisor 5: allowed 1\.\.4"):
        check_unit_commands(p, regs, [AccumCommand(OP_RESOLVE, divisor=5)])
    # a CLEAR starts the count again; a LOAD replaces it
    ok = [AccumCommand(OP_LOAD, 4), AccumCommand(OP_CLEAR), AccumCommand(OP_ACCUMULATE, 4)]
    assert check_unit_commands(p, regs, ok) == 4
    with pytest.raises(AccumConfigError, match="max_weight 9000: allowed 1..8224"):
        AccumUnitParams(max_weight=9000)
    with pytest.raises(AccumConfigError, match="max_scale 5"):
        AccumUnitParams(max_scale=5)


@pytest.mark.parametrize(
    "regs,match",
    [
        (AccumRegs(2049, 4), r"width=2049: allowed 1\.\.2048"),
        (AccumRegs(4, 4, scale=3), r"scale=3: allowed 1\.\.2"),
        (AccumRegs(8, 4, src_stride=7), r"src_stride=7: allowed 8\.\.16383"),
        (AccumRegs(8, 4, dst_stride=7, accum_base=100), r"dst_stride=7: allowed 8\.\.4095"),
        (
            AccumRegs(8, 4, accum_base=20),
            r"accumulation buffer \(words 20\.\.83\) overlaps the source",
        ),
        (
            AccumRegs(8, 4, src_base=200, accum_base=0, dst_base=60),
            r"overlaps the destination",
        ),
        (AccumRegs(8, 4, src_base=900, accum_base=200), r"source buffer spans words 900\.\.931"),
    ],
)
def test_register_refusals(regs, match):
    with pytest.raises(AccumConfigError, match=match):
        check_unit_regs(AccumUnitParams(addr_bits=10, max_weight=16, max_scale=2), regs, 920)
