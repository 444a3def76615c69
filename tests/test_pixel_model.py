"""Pixel engine integer model: against a plain per-fragment reference, formats, errors."""

import itertools
from dataclasses import replace

import numpy as np
import pytest

from model.pixel_int import (
    DEPTH_FUNCS,
    PixelConfig,
    PixelError,
    clear_buffers,
    pack565,
    process_fragments,
    read_color,
    read_depth,
    unpack565,
)

W, H = 12, 6


def random_fragments(rng, n, w=W, h=H, z_bits=24, z_levels=None):
    zmax = (1 << z_bits) - 1
    z = rng.integers(0, zmax + 1, n) if z_levels is None else rng.choice(z_levels, n)
    return {
        "x": rng.integers(0, w, n),
        "y": rng.integers(0, h, n),
        "z": z,
        **{c: rng.integers(0, 256, n) for c in "rgba"},
    }


def reference(frags, cfg: PixelConfig, zbuf, cbuf, z_bits):
    """One fragment at a time, written from the specification with Python ints.

    ``zbuf``: dict pixel -> Z; ``cbuf``: dict pixel -> (r, g, b) as stored (565 values
    already quantized). Returns (passed, written)."""
    ops = {
        "never": lambda a, b: False,
        "less": lambda a, b: a < b,
        "equal": lambda a, b: a == b,
        "lequal": lambda a, b: a <= b,
        "greater": lambda a, b: a > b,
        "notequal": lambda a, b: a != b,
        "gequal": lambda a, b: a >= b,
        "always": lambda a, b: True,
    }
    test = ops[DEPTH_FUNCS[cfg.depth_func]]
    dither = [[0, 8, 2, 10], [12, 4, 14, 6], [3, 11, 1, 9], [15, 7, 13, 5]]
    passed = written = 0
    for k in range(len(frags["x"])):
        x, y, z = int(frags["x"][k]), int(frags["y"][k]), int(frags["z"][k])
        src = [int(frags[c][k]) for c in "rgb"]
        a = int(frags["a"][k])
        p = y * cfg.stride + x
        if not test(z, zbuf[p]):
            continue
        passed += 1
        if cfg.depth_write:
            zbuf[p] = z
        if not cfg.color_write:
            continue
        written += 1
        if cfg.blend:
            dst = cbuf[p]
            src = [int(np.floor((s * a + d * (255 - a)) / 255 + 0.5)) for s, d in zip(src, dst)]
        if cfg.color_format == 0:
            if cfg.dither:
                d = dither[y & 3][x & 3]
                q = [((v << 1) - (v >> 4) + (v >> 7) + d) >> 4 for v in src]
                q[1] = ((src[1] << 2) - (src[1] >> 4) + (src[1] >> 6) + d) >> 4
            else:
                q = [round(src[0] * 31 / 255), round(src[1] * 63 / 255), round(src[2] * 31 / 255)]
            # what reading the 565 value back gives
            src = [(q[0] << 3) | (q[0] >> 2), (q[1] << 2) | (q[1] >> 4), (q[2] << 3) | (q[2] >> 2)]
        cbuf[p] = src
    return passed, written


CONFIGS = [
    dict(depth_func=f, color_format=fmt, blend=blend, dither=dither, depth_write=dw)
    for f, fmt, blend, dither, dw in itertools.product(
        range(8), (0, 1), (False, True), (False, True), (True, False)
    )
    if not (dither and fmt == 1)
]


@pytest.mark.parametrize("z_bits", [16, 24])
@pytest.mark.parametrize(
    "kw", CONFIGS, ids=lambda kw: "-".join(f"{k}{int(v)}" for k, v in kw.items())
)
def test_model_matches_per_fragment_reference(kw, z_bits):
    rng = np.random.default_rng(hash(tuple(kw.values())) % 1000 + z_bits)
    cfg = PixelConfig(depth_base=0, color_base=(W + 3) * H, stride=W + 3, **kw)  # stride > W
    n = 250
    # few Z levels so that equal / notequal tests see both outcomes
    frags = random_fragments(rng, n, z_bits=z_bits, z_levels=[0, 5, 7, 9, (1 << z_bits) - 1])
    mem = np.zeros(2 * (W + 3) * H + 4, np.uint32)
    z_clear = 7
    clear_buffers(mem, cfg, W + 3, H, z_bits=z_bits, depth=z_clear, color=(40, 80, 120))
    start_color = read_color(mem, cfg, W + 3, H)
    counters = process_fragments(frags, cfg, mem, z_bits=z_bits)

    zbuf = {p: z_clear for p in range(H * cfg.stride)}
    cbuf = {
        y * cfg.stride + x: [int(v) for v in start_color[y, x]]
        for y in range(H)
        for x in range(W + 3)
    }
    passed, written = reference(frags, cfg, zbuf, cbuf, z_bits)
    assert (counters.fragments_in, counters.depth_passed, counters.written) == (n, passed, written)
    got_z = read_depth(mem, cfg, W + 3, H, z_bits)
    got_c = read_color(mem, cfg, W + 3, H)
    for y in range(H):
        for x in range(W + 3):
            p = y * cfg.stride + x
            assert got_z[y, x] == zbuf[p]
            assert list(got_c[y, x]) == cbuf[p], (x, y)


def test_model_leaves_unmasked_bytes_alone():
    cfg = PixelConfig.named("always", "rgb888", depth_base=0, color_base=16, stride=4)
    mem = np.full(32, 0xAB000000, np.uint32)
    rng = np.random.default_rng(0)
    process_fragments(random_fragments(rng, 50, 4, 4), cfg, mem)
    assert np.all((mem >> 24) == 0xAB)  # byte 3 (stencil / X) never written


def test_depth_orderings_near_wins_in_any_draw_order():
    cfg = PixelConfig.named("less", "rgb888", depth_base=0, color_base=64, stride=8)
    xs, ys = np.meshgrid(np.arange(8), np.arange(8))
    x, y = xs.reshape(-1), ys.reshape(-1)

    def quad(z, rgb):
        n = len(x)
        return {
            "x": x,
            "y": y,
            "z": np.full(n, z),
            "r": np.full(n, rgb[0]),
            "g": np.full(n, rgb[1]),
            "b": np.full(n, rgb[2]),
            "a": np.full(n, 255),
        }

    near, far = quad(1000, (255, 0, 0)), quad(9000, (0, 0, 255))
    for order in ((near, far), (far, near)):
        mem = np.zeros(128, np.uint32)
        clear_buffers(mem, cfg, 8, 8, depth=(1 << 24) - 1, color=(0, 0, 0))
        both = {k: np.concatenate([order[0][k], order[1][k]]) for k in near}
        process_fragments(both, cfg, mem)
        assert np.all(read_color(mem, cfg, 8, 8) == (255, 0, 0))
        assert np.all(read_depth(mem, cfg, 8, 8) == 1000)
    greater = PixelConfig.named("greater", "rgb888", depth_base=0, color_base=64, stride=8)
    mem = np.zeros(128, np.uint32)
    process_fragments({k: np.concatenate([near[k], far[k]]) for k in near}, greater, mem)
    assert np.all(read_color(mem, greater, 8, 8) == (0, 0, 255))


def test_rgb565_round_trip_is_exact():
    v = np.arange(1 << 16)
    rgb = unpack565(v)
    assert np.array_equal(pack565(rgb, 0 * v, 0 * v, dither=False), v)


def test_rgb565_rounding_error_bound():
    v = np.arange(256)
    rgb = np.stack([v, v, v], axis=1)
    back = unpack565(pack565(rgb, 0 * v, 0 * v, dither=False))
    err = np.abs(back - rgb)
    assert err[:, 0].max() <= 4 and err[:, 1].max() <= 2  # half a 5-bit / 6-bit step


def test_dither_averages_to_the_true_value():
    v = np.repeat(np.arange(256), 16)
    x, y = np.tile(np.arange(4), 1024), np.tile(np.repeat(np.arange(4), 4), 256)
    q = pack565(np.stack([v, v, v], axis=1), x, y, dither=True)
    r5 = ((q >> 11) & 31).reshape(256, 16).mean(axis=1)
    g6 = ((q >> 5) & 63).reshape(256, 16).mean(axis=1)
    assert np.abs(r5 - np.arange(256) * 31 / 255).max() < 0.55
    assert np.abs(g6 - np.arange(256) * 63 / 255).max() < 0.55
    assert (q.reshape(256, 16).min(axis=1) != q.reshape(256, 16).max(axis=1)).sum() > 200


def test_model_rejects_bad_input():
    mem = np.zeros(64, np.uint32)
    frag = {"x": [5], "y": [0], "z": [0], "r": [0], "g": [0], "b": [0], "a": [0]}
    with pytest.raises(PixelError, match="x: value 5 outside 0..3"):
        process_fragments(frag, PixelConfig(stride=4, color_base=32), mem)
    with pytest.raises(PixelError, match="depth_func 'lesser'"):
        PixelConfig.named("lesser")
    with pytest.raises(PixelError, match="stride=0"):
        PixelConfig(stride=0).check()
    with pytest.raises(PixelError, match="beyond the 64-word memory"):
        process_fragments({**frag, "x": [1], "y": [40]}, PixelConfig(stride=4, color_base=32), mem)
    with pytest.raises(PixelError, match="z: value 70000 outside 0..65535"):
        process_fragments(
            {**frag, "x": [1], "z": [70000]}, PixelConfig(stride=4, color_base=32), mem, z_bits=16
        )
    with pytest.raises(PixelError, match="uint32"):
        process_fragments(frag, PixelConfig(stride=8), np.zeros(64, np.int64))


INTERLEAVED = [
    dict(depth_func=f, blend=blend, dither=dither, depth_write=dw, color_write=cw)
    for f, blend, dither, dw, cw in itertools.product(
        range(8), (False, True), (False, True), (True, False), (True, False)
    )
    if f in (0, 1, 3, 5, 7) or (blend and cw)
]


@pytest.mark.parametrize(
    "kw", INTERLEAVED, ids=lambda kw: "-".join(f"{k}{int(v)}" for k, v in kw.items())
)
def test_interleaved_buffers_match_per_fragment_reference(kw):
    """Z16 + RGB565 in one word per pixel: the same results as the specification."""
    rng = np.random.default_rng(hash(tuple(kw.values())) % 1000)
    stride = W + 3
    cfg = PixelConfig(
        depth_base=5, color_base=0, stride=stride, color_format=0, interleave=True, **kw
    )
    frags = random_fragments(rng, 250, z_bits=16, z_levels=[0, 5, 7, 9, 65535])
    mem = np.zeros(5 + stride * H + 3, np.uint32)
    clear_buffers(mem, cfg, stride, H, z_bits=16, depth=7, color=(40, 80, 120))
    start_color = read_color(mem, cfg, stride, H)
    counters = process_fragments(frags, cfg, mem, z_bits=16)
    zbuf = {p: 7 for p in range(H * stride)}
    cbuf = {
        y * stride + x: [int(v) for v in start_color[y, x]] for y in range(H) for x in range(stride)
    }
    passed, written = reference(frags, cfg, zbuf, cbuf, 16)
    assert (counters.depth_passed, counters.written) == (passed, written)
    got_z = read_depth(mem, cfg, stride, H, 16)
    got_c = read_color(mem, cfg, stride, H)
    for y in range(H):
        for x in range(stride):
            p = y * stride + x
            assert got_z[y, x] == zbuf[p] and list(got_c[y, x]) == cbuf[p], (x, y)
    assert mem[:5].sum() == 0 and mem[5 + stride * H :].sum() == 0  # nothing outside


def test_interleaved_word_layout():
    """Pixel i's word is ``depth_base + i``: RGB565 in bits 0..15, Z in bits 16..31."""
    cfg = PixelConfig.named("always", "rgb565", depth_base=3, stride=4, interleave=True)
    mem = np.zeros(3 + 8, np.uint32)
    frag = {"x": [2], "y": [1], "z": [0xBEEF], "r": [255], "g": [0], "b": [255], "a": [255]}
    process_fragments(frag, cfg, mem, z_bits=16)
    assert mem[3 + 1 * 4 + 2] == (0xBEEF << 16) | 0b11111_000000_11111
    assert np.count_nonzero(mem) == 1
    # colour write off: the Z half changes, the colour half stays
    mem[:] = 0x0000_1234
    process_fragments(frag, replace(cfg, color_write=False), mem, z_bits=16)
    assert mem[3 + 6] == (0xBEEF << 16) | 0x1234 and mem[3] == 0x1234


def test_interleave_needs_z16_and_rgb565():
    mem = np.zeros(64, np.uint32)
    frag = {"x": [1], "y": [0], "z": [0], "r": [0], "g": [0], "b": [0], "a": [0]}
    with pytest.raises(PixelError, match="interleave needs color_format 0"):
        PixelConfig(stride=4, color_format=1, interleave=True).check()
    with pytest.raises(PixelError, match="interleave needs z_bits 16, not 24"):
        process_fragments(frag, PixelConfig(stride=4, color_format=0, interleave=True), mem)
