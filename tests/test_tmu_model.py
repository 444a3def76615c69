"""Texture unit integer model: memory layout, configuration checks, and its error bound
against the float golden sampler (model/texture.py) on the same decoded texels."""

import numpy as np
import pytest

from model import dxt1, texture, tmu_int
from model.tmu_int import TmuConfig, TmuConfigError

#: |integer model - 255 * float golden| stays below this (module docstring of tmu_int)
BOUND = 0.754


def chain(rng, fmt, lw, lh):
    """Random levels (what the memory holds) and their decoded float texels (golden)."""
    levels, floats = [], []
    for k in range(max(lw, lh) + 1):
        w, h = max(1, (1 << lw) >> k), max(1, (1 << lh) >> k)
        if fmt == 1:
            t = rng.integers(0, 256, (h, w, 4), dtype=np.uint8)
            levels.append(t)
            floats.append(t / 255.0)
        else:
            bw, bh = max(1, w // 4), max(1, h // 4)
            b = rng.integers(0, 1 << 64, (bh, bw), dtype=np.uint64)
            levels.append(b)
            floats.append(dxt1.decode(b, max(4, w), max(4, h))[:h, :w] / 255.0)
    return levels, floats


def golden(floats, cfg, u, v, level, frac):
    uv = np.stack([u, v], -1) / float(1 << 24)
    flt = ("nearest", "bilinear")[cfg.filter]
    wrap = ("wrap", "clamp")[cfg.wrap_u]
    mips = floats[: cfg.max_level + 1]
    if cfg.mip == 0:
        return texture.sample(mips[0], uv, flt, wrap)
    if cfg.mip == 1:
        lod = np.minimum(level + (frac >= 128), cfg.max_level)
    else:
        lod = level + frac / 256.0
    return texture.sample_mipmapped(mips, uv, lod, flt, wrap)


@pytest.mark.parametrize("fmt", [0, 1])
@pytest.mark.parametrize("filt", [0, 1])
@pytest.mark.parametrize("mip", [0, 1, 2])
@pytest.mark.parametrize("wrap", [0, 1])
def test_model_within_bound_of_float_golden(fmt, filt, mip, wrap):
    rng = np.random.default_rng(fmt * 12 + filt * 6 + mip * 2 + wrap)
    lw, lh = 5, 3
    levels, floats = chain(rng, fmt, lw, lh)
    words = tmu_int.texture_words(levels, fmt)
    cfg = TmuConfig(
        base=3, lw=lw, lh=lh, fmt=fmt, filter=filt, mip=mip, wrap_u=wrap, wrap_v=wrap, max_level=4
    )
    mem = np.concatenate([np.zeros(3, np.uint32), words])
    n = 20000
    u = rng.integers(-3 << 24, 3 << 24, n)
    v = rng.integers(-3 << 24, 3 << 24, n)
    level = rng.integers(0, 7, n)
    frac = rng.integers(0, 256, n)
    # make lod = level + frac/256 a value the golden also clamps the same way
    frac = np.where(level >= cfg.max_level, 0, frac) if mip == 2 else frac
    got = tmu_int.sample(mem, cfg, u, v, level, frac).astype(np.float64)
    err = np.abs(got - 255.0 * golden(floats, cfg, u, v, level, frac))
    assert err.max() < BOUND
    if filt == 0 and mip != 2:
        assert err.max() < 1e-9  # nearest returns a texel exactly


def test_level_offsets_are_sums_of_level_sizes():
    off = tmu_int.level_offsets(4, 1, 1)  # 16x2, 8x1, 4x1, 2x1, 1x1
    assert off.tolist() == [0, 32, 40, 44, 46, 47]
    off = tmu_int.level_offsets(4, 1, 0)  # blocks 4x1, 2x1, 1x1, 1x1, 1x1
    assert off.tolist() == [0, 8, 12, 14, 16, 18]
    assert tmu_int.level_offsets(0, 0, 0).tolist() == [0, 2]


def test_texture_words_layout():
    rng = np.random.default_rng(3)
    levels, _ = chain(rng, 1, 3, 2)
    words = tmu_int.texture_words(levels, 1)
    off = tmu_int.level_offsets(3, 2, 1)
    assert len(words) == off[-1]
    for k, t in enumerate(levels):
        h, w = t.shape[:2]
        y, x = rng.integers(0, h), rng.integers(0, w)
        wd = int(words[off[k] + y * w + x])
        assert [(wd >> (8 * c)) & 255 for c in range(4)] == t[y, x].tolist()
    blocks, _ = chain(rng, 0, 4, 3)
    words = tmu_int.texture_words(blocks, 0)
    off = tmu_int.level_offsets(4, 3, 0)
    assert len(words) == off[-1]
    for k, b in enumerate(blocks):
        bh, bw = b.shape
        by, bx = rng.integers(0, bh), rng.integers(0, bw)
        a = off[k] + 2 * (by * bw + bx)
        assert int(words[a]) | int(words[a + 1]) << 32 == int(b[by, bx])


def test_config_errors_name_the_field():
    with pytest.raises(TmuConfigError, match="cfg.lw"):
        TmuConfig(lw=11).check()
    with pytest.raises(TmuConfigError, match="cfg.mip"):
        TmuConfig(mip=3).check()
    with pytest.raises(TmuConfigError, match="cfg.max_level"):
        TmuConfig(lw=2, lh=1, max_level=3).check()
    with pytest.raises(TmuConfigError, match="cfg.base"):
        TmuConfig(lw=10, lh=10, base=(1 << 24) - 10).check(24)
    with pytest.raises(TmuConfigError, match="level 1 has shape"):
        tmu_int.texture_words([np.zeros((4, 4, 4), np.uint8), np.zeros((1, 2, 4), np.uint8)], 1)
    with pytest.raises(TmuConfigError, match="frac"):
        tmu_int.sample(np.zeros(4, np.uint32), TmuConfig(), [0], [0], [0], [256])
    with pytest.raises(TmuConfigError, match="memory of 1 words"):
        tmu_int.sample(np.zeros(1, np.uint32), TmuConfig(lw=1), [0], [0], [0], [0])


def test_footprint_lines_never_share_a_set():
    """The placement rule the RTL relies on (else one footprint could evict itself)."""
    rng = np.random.default_rng(4)
    for fmt in (0, 1):
        for lw in range(11):
            for lh in range(0, 11, 3):
                cfg = TmuConfig(lw=lw, lh=lh, fmt=fmt, filter=1, wrap_u=lw % 2, wrap_v=lh % 2)
                n = 300
                u = rng.integers(-(1 << 26), 1 << 26, n)
                v = rng.integers(-(1 << 26), 1 << 26, n)
                fp = tmu_int.footprint(cfg, u, v, rng.integers(0, max(lw, lh) + 1, n))
                addr, cols, rows = tmu_int.tap_lines(cfg, fp)
                for sb in (2, 6):
                    sets = tmu_int.cache_set(cols, rows, fp.level[:, None], sb)
                    for a in range(4):
                        for b in range(a + 1, 4):
                            diff = addr[:, a] != addr[:, b]
                            assert not np.any(diff & (sets[:, a] == sets[:, b]))
