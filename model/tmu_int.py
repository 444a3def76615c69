"""Bit-exact integer model of the texture unit (:class:`hdl.tmu.TextureUnit`).

Texture memory layout (the pipeline contract): level ``k`` of a ``2**lw x 2**lh`` texture
is ``max(1, W>>k) x max(1, H>>k)`` texels and starts at word ``base + offset_k``
(:func:`level_offsets`). ``fmt`` 0 DXT1: blocks in raster order, 2 words per block (low
word first); ``fmt`` 1 RGBA8888: one word per texel, ``r | g<<8 | b<<16 | a<<24``.

A request is ``u``, ``v`` (normalized, ``signed 8.24``: 1.0 = one texture width), a
mip ``level`` (u4) and ``frac`` (u8, lod = level + frac/256). Per axis, at level size
``2**lk`` texels:

- nearest: ``x0 = x1 = (u << lk) >> 24`` (floor of ``u * w``), weight 0;
- bilinear: ``s = (u << lk) - 2**23`` (``u*w - 1/2``), ``x0 = s >> 24``, ``x1 = x0 + 1``,
  weight ``fu = bits 13..23 of s`` (the fraction truncated to :data:`WEIGHT_BITS` = 11 bits);
- wrap: ``x & (w - 1)``; clamp: ``x`` clamped to ``0..w-1``.

Filter arithmetic (per channel, raw integers; exactly what the RTL computes):

- ``h0 = ((t00 << 11) + (t10 - t00)*fu + 4) >> 3`` (row y0, unsigned 8.8), ``h1`` likewise;
- ``A = ((h0 << 11) + (h1 - h0)*fv + 1024) >> 11`` (the bilinear value, unsigned 8.8);
- levels: ``mip`` 0 uses level 0; 1 level ``min(level + (frac >= 128), max_level)``; 2
  (trilinear) ``P = A`` at ``min(level, max_level)``, ``Q = A`` at
  ``min(level + 1, max_level)``; otherwise ``P = Q = A``;
- ``out = ((P << 8) + (Q - P)*frac + 2**15) >> 16``.

Error bound against the float golden sampler (:func:`model.texture.sample` /
:func:`model.texture.sample_mipmapped` on the same decoded 8-bit texels, scaled by 255):
weight truncation costs at most ``2 * 255 * 2**-11 < 0.25`` LSB, the two 8.8 roundings
``2 * 2**-9`` and the final rounding 0.5, so ``|out - 255*golden| < 0.754`` LSB for
nearest, bilinear and trilinear (the trilinear lerp is a convex combination of two
values with that bound, at the same exact ``frac``).

The texture cache (for the hit/miss counters, :func:`cache_stats`): a line is up to 4
consecutive words of one texel row (RGBA8888: texels ``x & ~3 .. x | 3``; DXT1: the two
blocks ``bx & ~1, bx | 1`` of a block row), starting at the row's first word plus 4 words
per line; rows narrower than 4 words make lines of the row's words. Lines are placed in
direct-mapped sets by :func:`cache_set` (line column and row bits interleaved, level
XORed in above bit 1), so the distinct lines of one bilinear footprint never share a set.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from . import dxt1
from .errors import ConfigError

#: bits of the bilinear weights (the fraction of ``u*w - 1/2`` is truncated to these)
WEIGHT_BITS = 11
#: fraction bits of ``u``, ``v`` (``signed 8.24``)
COORD_FRAC = 24
COORD_BITS = 32
MAX_LOG2 = 10
FMT_DXT1, FMT_RGBA8888 = 0, 1


class TmuConfigError(ConfigError):
    """A texture-unit configuration field or request is outside its documented range."""


@dataclass(frozen=True)
class TmuConfig:
    """The per-draw registers of the texture unit (see the module docstring).

    ``base`` word address; ``lw``, ``lh`` log2 of the level-0 size (0..10); ``fmt`` 0 DXT1,
    1 RGBA8888; ``filter`` 0 nearest, 1 bilinear; ``mip`` 0 off, 1 nearest level, 2
    trilinear; ``wrap_u``, ``wrap_v`` 0 repeat, 1 clamp to edge; ``max_level`` the last
    stored level (0..max(lw, lh)).
    """

    base: int = 0
    lw: int = 0
    lh: int = 0
    fmt: int = FMT_RGBA8888
    filter: int = 1
    mip: int = 0
    wrap_u: int = 0
    wrap_v: int = 0
    max_level: int = 0

    def check(self, addr_bits: int = 24) -> TmuConfig:
        ranges = {
            "lw": (0, MAX_LOG2),
            "lh": (0, MAX_LOG2),
            "fmt": (0, 1),
            "filter": (0, 1),
            "mip": (0, 2),
            "wrap_u": (0, 1),
            "wrap_v": (0, 1),
            "base": (0, (1 << addr_bits) - 1),
        }
        for name, (lo, hi) in ranges.items():
            v = getattr(self, name)
            if not isinstance(v, int | np.integer) or isinstance(v, bool) or not lo <= v <= hi:
                raise TmuConfigError(f"texture unit cfg.{name} = {v!r}: allowed {lo}..{hi}")
        top = max(self.lw, self.lh)
        if not isinstance(self.max_level, int | np.integer) or not 0 <= self.max_level <= top:
            raise TmuConfigError(
                f"texture unit cfg.max_level = {self.max_level!r}: allowed 0..{top} "
                f"(max(lw, lh) for a {1 << self.lw}x{1 << self.lh} texture)"
            )
        end = self.base + int(level_offsets(self.lw, self.lh, self.fmt)[self.max_level + 1])
        if end > (1 << addr_bits):
            raise TmuConfigError(
                f"texture unit cfg.base = {self.base}: levels 0..{self.max_level} end at word "
                f"{end}, beyond the {addr_bits}-bit address space ({1 << addr_bits} words)"
            )
        return self

    def fields(self) -> dict:
        return {k: int(v) for k, v in asdict(self).items()}


def level_size(lw: int, lh: int, k) -> tuple[np.ndarray, np.ndarray]:
    """log2 of level ``k``'s width and height (``max(0, lw - k)``, ``max(0, lh - k)``)."""
    k = np.asarray(k, dtype=np.int64)
    return np.maximum(lw - k, 0), np.maximum(lh - k, 0)


def level_words(lw: int, lh: int, fmt: int) -> np.ndarray:
    """Words of each level 0..max(lw, lh)."""
    k = np.arange(max(lw, lh) + 1)
    lwk, lhk = level_size(lw, lh, k)
    if fmt == FMT_RGBA8888:
        return (1 << (lwk + lhk)).astype(np.int64)
    return (2 << (np.maximum(lwk - 2, 0) + np.maximum(lhk - 2, 0))).astype(np.int64)


def level_offsets(lw: int, lh: int, fmt: int) -> np.ndarray:
    """Word offset of each level 0..max(lw, lh) from ``base``, plus the total size as a
    last entry (``len == max(lw, lh) + 2``): ``offset_0 = 0``, ``offset_{k+1} = offset_k +
    words(level k)``."""
    for name, v, hi in (("lw", lw, MAX_LOG2), ("lh", lh, MAX_LOG2), ("fmt", fmt, 1)):
        if not isinstance(v, int | np.integer) or not 0 <= v <= hi:
            raise TmuConfigError(f"level_offsets: {name} = {v!r}: allowed 0..{hi}")
    return np.concatenate([[0], np.cumsum(level_words(lw, lh, fmt))]).astype(np.int64)


def texture_words(levels, fmt: int) -> np.ndarray:
    """The memory image of a texture (to place at ``base``): ``np.uint32`` words.

    ``levels``: level 0 first, any number of levels down the chain (the last one given is
    ``max_level``). RGBA8888: uint8 ``(h, w, 4)`` arrays; DXT1: uint64 block arrays
    ``(max(1, ceil(h/4)), max(1, ceil(w/4)))``. Level sizes must halve down from a
    power-of-two level 0 (1 at least).
    """
    if fmt not in (FMT_DXT1, FMT_RGBA8888):
        raise TmuConfigError(f"texture_words: fmt = {fmt!r}: allowed 0 (DXT1) or 1 (RGBA8888)")
    if not levels:
        raise TmuConfigError("texture_words: no levels given")
    if len(levels) > MAX_LOG2 + 1:
        raise TmuConfigError(f"texture_words: {len(levels)} levels, at most {MAX_LOG2 + 1}")
    out = []
    for k, lv in enumerate(levels):
        a = np.asarray(lv)
        if fmt == FMT_RGBA8888:
            if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 4:
                raise TmuConfigError(
                    f"texture_words: level {k} must be uint8 (h, w, 4), not {a.dtype} {a.shape}"
                )
        elif a.dtype != np.uint64 or a.ndim != 2:
            raise TmuConfigError(
                f"texture_words: DXT1 level {k} must be uint64 (bh, bw) blocks, "
                f"not {a.dtype} {a.shape}"
            )
        h, w = a.shape[:2]
        if k == 0:
            h0, w0 = h, w
            if w & (w - 1) or h & (h - 1) or max(w, h) > 1 << MAX_LOG2:
                raise TmuConfigError(
                    f"texture_words: level 0 is {w}x{h} {'texels' if fmt else 'blocks'}; "
                    f"sizes must be powers of two up to {1 << MAX_LOG2}"
                )
        # DXT1 block counts halve like texel counts (max(1, ceil((W >> k) / 4)))
        want = (max(1, h0 >> k), max(1, w0 >> k))
        if (h, w) != want:
            raise TmuConfigError(
                f"texture_words: level {k} has shape {(h, w)}, expected {want} "
                f"({'texels' if fmt else 'blocks'})"
            )
        if fmt == FMT_RGBA8888:
            out.append(np.ascontiguousarray(a).reshape(-1, 4).view("<u4").reshape(-1))
        else:
            b = a.reshape(-1)
            pair = np.stack([b & np.uint64(0xFFFFFFFF), b >> np.uint64(32)], -1)
            out.append(pair.reshape(-1).astype(np.uint32))
    return np.concatenate(out).astype(np.uint32)


def check_requests(u, v, level, frac):
    """Arrays (int64) of the request fields, range-checked."""
    arrs = [np.asarray(x, dtype=np.int64).reshape(-1) for x in (u, v, level, frac)]
    n = len(arrs[0])
    lim = {
        "u": (-(1 << 31), (1 << 31) - 1),
        "v": (-(1 << 31), (1 << 31) - 1),
        "level": (0, 15),
        "frac": (0, 255),
    }
    for (name, (lo, hi)), a in zip(lim.items(), arrs):
        if len(a) != n:
            raise TmuConfigError(f"texture unit request: {name} has {len(a)} items, u has {n}")
        if n and (a.min() < lo or a.max() > hi):
            bad = int(a.min()) if a.min() < lo else int(a.max())
            raise TmuConfigError(f"texture unit request: {name} = {bad} outside {lo}..{hi}")
    return arrs


def pass_levels(cfg: TmuConfig, level, frac) -> tuple[np.ndarray, np.ndarray]:
    """The levels of the two lookups (equal unless trilinear)."""
    level = np.asarray(level, dtype=np.int64)
    frac = np.asarray(frac, dtype=np.int64)
    ml = cfg.max_level
    if cfg.mip == 0:
        z = np.zeros_like(level)
        return z, z
    if cfg.mip == 1:
        lv = np.minimum(level + (frac >= 128), ml)
        return lv, lv
    return np.minimum(level, ml), np.minimum(level + 1, ml)


def _axis(c, lk, bilinear: bool, clamp: bool):
    """Texel indices (x0, x1) and the weight of one axis at level size ``2**lk``."""
    s = c << lk
    if bilinear:
        s = s - (1 << (COORD_FRAC - 1))
    x0 = s >> COORD_FRAC
    if bilinear:
        f = (s >> (COORD_FRAC - WEIGHT_BITS)) & ((1 << WEIGHT_BITS) - 1)
        x1 = x0 + 1
    else:
        f = np.zeros_like(s)
        x1 = x0
    size = 1 << lk
    if clamp:
        x0, x1 = np.clip(x0, 0, size - 1), np.clip(x1, 0, size - 1)
    else:
        x0, x1 = x0 & (size - 1), x1 & (size - 1)
    return x0, x1, f


@dataclass
class Footprint:
    """The texel indices of one lookup per request: ``xs`` (n, 2), ``ys`` (n, 2), weights,
    level and its log2 size."""

    xs: np.ndarray
    ys: np.ndarray
    fu: np.ndarray
    fv: np.ndarray
    level: np.ndarray
    lwk: np.ndarray
    lhk: np.ndarray


def footprint(cfg: TmuConfig, u, v, lvl) -> Footprint:
    lwk, lhk = level_size(cfg.lw, cfg.lh, lvl)
    x0, x1, fu = _axis(u, lwk, cfg.filter == 1, cfg.wrap_u == 1)
    y0, y1, fv = _axis(v, lhk, cfg.filter == 1, cfg.wrap_v == 1)
    return Footprint(np.stack([x0, x1], -1), np.stack([y0, y1], -1), fu, fv, lvl, lwk, lhk)


def _fetch(mem, cfg: TmuConfig, fp: Footprint, mode: str, alpha: bool) -> np.ndarray:
    """Texels ``(n, 4 taps, 4 channels)`` int64, taps 00, 10, 01, 11."""
    off = level_offsets(cfg.lw, cfg.lh, cfg.fmt)[fp.level] + cfg.base
    taps = []
    for b in (0, 1):
        for a in (0, 1):
            x, y = fp.xs[:, a], fp.ys[:, b]
            if cfg.fmt == FMT_RGBA8888:
                w = mem[off + (y << fp.lwk) + x].astype(np.uint32)
                t = ((w[:, None] >> (8 * np.arange(4, dtype=np.uint32))) & 0xFF).astype(np.int64)
            else:
                bw = np.maximum(fp.lwk - 2, 0)
                addr = off + 2 * (((y >> 2) << bw) + (x >> 2))
                hi = mem[addr + 1].astype(np.uint64) << np.uint64(32)
                blk = mem[addr].astype(np.uint64) | hi
                c0, c1, codes = dxt1.block_fields(blk)
                pal = dxt1.palette(c0, c1, mode, alpha)  # (n, 4, 4)
                code = codes[np.arange(len(x)), 4 * (y & 3) + (x & 3)]
                t = pal[np.arange(len(x)), code].astype(np.int64)
            taps.append(t)
    return np.stack(taps, 1)


def bilinear_88(t: np.ndarray, fu, fv) -> np.ndarray:
    """The bilinear value ``A`` (unsigned 8.8) of taps ``t`` (n, 4, C)."""
    fb = WEIGHT_BITS
    fu = np.asarray(fu, dtype=np.int64)[:, None]
    fv = np.asarray(fv, dtype=np.int64)[:, None]
    t00, t10, t01, t11 = (t[:, k] for k in range(4))
    h0 = ((t00 << fb) + (t10 - t00) * fu + (1 << (fb - 9))) >> (fb - 8)
    h1 = ((t01 << fb) + (t11 - t01) * fu + (1 << (fb - 9))) >> (fb - 8)
    return ((h0 << fb) + (h1 - h0) * fv + (1 << (fb - 1))) >> fb


def sample(
    mem_words,
    cfg: TmuConfig,
    u,
    v,
    level,
    frac,
    *,
    mode: str = "ideal",
    alpha: bool = True,
    addr_bits: int = 24,
) -> np.ndarray:
    """Filtered texels ``(n, 4)`` uint8 (RGBA) exactly as the RTL returns them.

    ``mem_words``: the memory (any integer array; word ``base + offset`` holds the texture).
    """
    cfg.check(addr_bits)
    dxt1.check_mode(mode)
    u, v, level, frac = check_requests(u, v, level, frac)
    mem = np.asarray(mem_words)
    need = cfg.base + int(level_offsets(cfg.lw, cfg.lh, cfg.fmt)[cfg.max_level + 1])
    if len(mem) < need:
        raise TmuConfigError(
            f"texture unit: memory of {len(mem)} words; the texture needs words up to {need}"
        )
    mem = mem.astype(np.uint64)
    l0, l1 = pass_levels(cfg, level, frac)
    p = bilinear_88(_fetch(mem, cfg, footprint(cfg, u, v, l0), mode, alpha), *_w(cfg, u, v, l0))
    if cfg.mip == 2:
        q = bilinear_88(_fetch(mem, cfg, footprint(cfg, u, v, l1), mode, alpha), *_w(cfg, u, v, l1))
    else:
        q = p
    f = frac[:, None] if cfg.mip == 2 else 0
    out = ((p << 8) + (q - p) * f + (1 << 15)) >> 16
    return out.astype(np.uint8)


def _w(cfg, u, v, lvl):
    fp = footprint(cfg, u, v, lvl)
    return fp.fu, fp.fv


# ---------------------------------------------------------------------------- the cache


def cache_set(xl, yr, level, set_bits: int):
    """Direct-mapped set of a line: line column ``xl`` and row ``yr`` bits interleaved
    (``xl0, yr0, xl1, yr1, ...``, low first), ``level << 2`` XORed in."""
    xl = np.asarray(xl, dtype=np.int64)
    yr = np.asarray(yr, dtype=np.int64)
    s = np.zeros_like(xl)
    for b in range(set_bits):
        src = xl if b % 2 == 0 else yr
        s |= ((src >> (b // 2)) & 1) << b
    return (s ^ (np.asarray(level, dtype=np.int64) << 2)) & ((1 << set_bits) - 1)


def tap_lines(cfg: TmuConfig, fp: Footprint):
    """Per tap (00, 10, 01, 11): line start address, line column, row: each ``(n, 4)``."""
    off = level_offsets(cfg.lw, cfg.lh, cfg.fmt)[fp.level] + cfg.base
    if cfg.fmt == FMT_RGBA8888:
        xl, yr, lrw = fp.xs >> 2, fp.ys, fp.lwk
    else:
        xl, yr, lrw = fp.xs >> 3, fp.ys >> 2, 1 + np.maximum(fp.lwk - 2, 0)
    addr, cols, rows = [], [], []
    for b in (0, 1):
        for a in (0, 1):
            addr.append(off + (yr[:, b] << lrw) + 4 * xl[:, a])
            cols.append(xl[:, a])
            rows.append(yr[:, b])
    return np.stack(addr, 1), np.stack(cols, 1), np.stack(rows, 1)


def lookups(cfg: TmuConfig, u, v, level, frac) -> list[Footprint]:
    """The lookups in the order the texture unit makes them (two per request when
    trilinear: level ``l0`` then ``l1``), as footprints over the interleaved sequence."""
    u, v, level, frac = check_requests(u, v, level, frac)
    l0, l1 = pass_levels(cfg, level, frac)
    if cfg.mip == 2:
        uu, vv = np.repeat(u, 2), np.repeat(v, 2)
        ll = np.stack([l0, l1], -1).reshape(-1)
    else:
        uu, vv, ll = u, v, l0
    return footprint(cfg, uu, vv, ll)


def cache_stats(cfg: TmuConfig, u, v, level, frac, cache_lines: int, state=None) -> dict:
    """Hits and misses of the direct-mapped cache of ``cache_lines`` lines over the
    requests (an independent sequential model of the RTL's counters): per lookup, each
    distinct line of the footprint is a hit if present, else a miss (one line fill).
    ``state``: the tag array carried over from an earlier call (updated in place)."""
    fp = lookups(cfg, u, v, level, frac)
    addr, cols, rows = tap_lines(cfg, fp)
    sb = cache_lines.bit_length() - 1
    sets = cache_set(cols, rows, fp.level[:, None], sb)
    tags = state if state is not None else {}
    hits = misses = 0
    for a_row, s_row in zip(addr.tolist(), sets.tolist()):
        seen = set()
        for a, s in zip(a_row, s_row):
            if a in seen:
                continue
            seen.add(a)
            if tags.get(s) == a:
                hits += 1
            else:
                misses += 1
                tags[s] = a
    return {"cache_hits": hits, "cache_misses": misses, "lookups": len(addr)}


def line_words(cfg: TmuConfig, level) -> np.ndarray:
    """Words fetched per line fill at ``level`` (min(4, words of a texel/block row))."""
    lwk, _ = level_size(cfg.lw, cfg.lh, level)
    lrw = lwk if cfg.fmt == FMT_RGBA8888 else 1 + np.maximum(lwk - 2, 0)
    return np.minimum(4, 1 << lrw)
