"""Bit-exact integer model of the pixel engine (:mod:`hdl.pixel`).

Per fragment (``x``, ``y``, ``z`` unsigned 0.z_bits, ``r``, ``g``, ``b``, ``a`` unsigned 8-bit),
in stream order:

1. depth test ``z FUNC z_old`` (``z_old`` read from the depth buffer) with ``FUNC`` one of
   :data:`DEPTH_FUNCS` (OpenGL order; ``never``/``always`` read nothing);
2. when it passes: depth write (``depth_write``) of ``z``, and colour write
   (``color_write``) of the source colour, or, with ``blend``, of
   ``div255(src * a + dst * (255 - a))`` per channel with ``dst`` read back from the colour
   buffer (exact ``round((src*a + dst*(255-a)) / 255)``).

Buffer formats (one external memory of 32-bit words, little-endian, word addresses;
the memory is a NumPy ``uint32`` array here):

- depth, ``z_bits`` 24: one pixel per word, Z in bits 0..23 (bits 24..31 untouched,
  byte mask ``0b0111``); ``z_bits`` 16: two pixels per word, pixel ``i`` in the half
  ``i & 1`` (bits ``16*(i&1)..``) of word ``depth_base + (i >> 1)``.
- colour ``rgb888``: one pixel per word, ``0x00RRGGBB`` (byte 3 untouched);
  ``rgb565``: two pixels per word like Z16, ``RRRRRGGGGGGBBBBB``. Written with ``dither``
  (Voodoo, as MAME documents it: 4x4 matrix ``0 8 2 10 / 12 4 14 6 / 3 11 1 9 / 15 7 13 5``
  indexed ``[y & 3][x & 3]``; R, B ``((v << 1) - (v >> 4) + (v >> 7) + d) >> 4``,
  G ``((v << 2) - (v >> 4) + (v >> 6) + d) >> 4``) or rounded to nearest
  (``div255(v * 31)``, ``div255(v * 63)``). Read back (for blending) expanded by bit
  replication ``(r5 << 3) | (r5 >> 2)``, ``(g6 << 2) | (g6 >> 4)``.
- ``interleave`` (Z16 with RGB565 only): depth and colour of a pixel share one word,
  ``depth_base + i``: colour in bits 0..15, Z in bits 16..31 (``color_base`` unused), so
  one read fetches both and one write (byte mask ``0b0011`` colour, ``0b1100`` Z) stores
  both: half the memory transactions of separate buffers.
- pixel index ``i = y * stride + x``.

Fragments are processed in order; the only sequential dependency is between fragments of
the same pixel, so the model processes *generations*: the k-th fragment of every pixel
together (vectorized), k = 0, 1, 2, ... . That is exactly the in-order result.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .combine_int import div255
from .errors import ConfigError

DEPTH_FUNCS = ("never", "less", "equal", "lequal", "greater", "notequal", "gequal", "always")
COLOR_FORMATS = ("rgb565", "rgb888")
DITHER_4X4 = np.array([[0, 8, 2, 10], [12, 4, 14, 6], [3, 11, 1, 9], [15, 7, 13, 5]], np.int64)


class PixelError(ConfigError):
    """A pixel-engine register value or fragment is outside its documented range."""


@dataclass(frozen=True)
class PixelConfig:
    """The pixel engine's per-draw registers (widths as in :data:`hdl.pixel.PixelConfigLayout`)."""

    depth_func: int = 1  #: index into DEPTH_FUNCS (3 bits)
    depth_write: bool = True
    color_write: bool = True
    color_format: int = 1  #: index into COLOR_FORMATS (1 bit)
    dither: bool = False  #: rgb565 only
    blend: bool = False
    depth_base: int = 0  #: word address of the depth buffer
    color_base: int = 0  #: word address of the colour buffer
    stride: int = 64  #: pixels per row (1..4095)
    interleave: bool = False  #: Z16 + RGB565 in one word per pixel at depth_base

    @classmethod
    def named(cls, depth_func="less", color_format="rgb888", **kw):
        if depth_func not in DEPTH_FUNCS:
            raise PixelError(f"pixel config: depth_func {depth_func!r} is not one of {DEPTH_FUNCS}")
        if color_format not in COLOR_FORMATS:
            raise PixelError(
                f"pixel config: color_format {color_format!r} is not one of {COLOR_FORMATS}"
            )
        return cls(
            DEPTH_FUNCS.index(depth_func), color_format=COLOR_FORMATS.index(color_format), **kw
        ).check()

    def check(self, addr_bits: int = 24) -> PixelConfig:
        limits = {
            "depth_func": (0, 7),
            "color_format": (0, 1),
            "stride": (1, 4095),
            "depth_base": (0, (1 << addr_bits) - 1),
            "color_base": (0, (1 << addr_bits) - 1),
        }
        for name, (lo, hi) in limits.items():
            v = int(getattr(self, name))
            if not lo <= v <= hi:
                raise PixelError(f"pixel config: {name}={v} outside {lo}..{hi}")
        if self.interleave and self.color_format != 0:
            raise PixelError(
                f"pixel config: interleave needs color_format 0 (rgb565), not {self.color_format}"
            )
        return self

    def fields(self) -> dict[str, int]:
        self.check()
        return {
            "depth_func": int(self.depth_func),
            "depth_write": int(bool(self.depth_write)),
            "color_write": int(bool(self.color_write)),
            "color_format": int(self.color_format),
            "dither": int(bool(self.dither)),
            "blend": int(bool(self.blend)),
            "interleave": int(bool(self.interleave)),
            "depth_base": int(self.depth_base),
            "color_base": int(self.color_base),
            "stride": int(self.stride),
        }


@dataclass
class PixelCounters:
    fragments_in: int = 0
    depth_passed: int = 0
    written: int = 0  #: colour writes

    def __iadd__(self, other):
        self.fragments_in += other.fragments_in
        self.depth_passed += other.depth_passed
        self.written += other.written
        return self


def depth_compare(func: int, z, z_old):
    """The depth test of :data:`DEPTH_FUNCS` ``[func]``: ``z FUNC z_old``."""
    z = np.asarray(z, np.int64)
    z_old = np.asarray(z_old, np.int64)
    return {
        0: lambda: np.zeros(z.shape, bool),
        1: lambda: z < z_old,
        2: lambda: z == z_old,
        3: lambda: z <= z_old,
        4: lambda: z > z_old,
        5: lambda: z != z_old,
        6: lambda: z >= z_old,
        7: lambda: np.ones(z.shape, bool),
    }[int(func)]()


def pack565(rgb, x, y, dither: bool):
    """(n, 3) RGB8 -> (n,) RGB565, dithered (Voodoo) or rounded to nearest."""
    rgb = np.asarray(rgb, np.int64)
    r, g, b = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    if dither:
        d = DITHER_4X4[np.asarray(y) & 3, np.asarray(x) & 3]
        r5 = ((r << 1) - (r >> 4) + (r >> 7) + d) >> 4
        g6 = ((g << 2) - (g >> 4) + (g >> 6) + d) >> 4
        b5 = ((b << 1) - (b >> 4) + (b >> 7) + d) >> 4
    else:
        r5, g6, b5 = div255(r * 31), div255(g * 63), div255(b * 31)
    return (r5 << 11) | (g6 << 5) | b5


def unpack565(word):
    """(n,) RGB565 -> (n, 3) RGB8 by bit replication."""
    w = np.asarray(word, np.int64)
    r5, g6, b5 = (w >> 11) & 31, (w >> 5) & 63, w & 31
    return np.stack([(r5 << 3) | (r5 >> 2), (g6 << 2) | (g6 >> 4), (b5 << 3) | (b5 >> 2)], axis=1)


def pack888(rgb):
    rgb = np.asarray(rgb, np.int64)
    return (rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]


def unpack888(word):
    w = np.asarray(word, np.int64)
    return np.stack([(w >> 16) & 255, (w >> 8) & 255, w & 255], axis=1)


def _check_memory(memory) -> np.ndarray:
    if not isinstance(memory, np.ndarray) or memory.dtype != np.uint32 or memory.ndim != 1:
        raise PixelError("pixel engine memory must be a 1-D numpy uint32 array of words")
    return memory


def _views(memory: np.ndarray, cfg: PixelConfig, z_bits: int):
    """Per-pixel element views of the buffers and the element index of pixel 0."""
    half = memory.view(np.uint16)  # little-endian: half 0 of a word is its low 16 bits
    if cfg.interleave:
        if z_bits != 16:
            raise PixelError(f"pixel config: interleave needs z_bits 16, not {z_bits}")
        return half[1::2], cfg.depth_base, half[0::2], cfg.depth_base
    if z_bits == 16:
        zview, zbase = half, 2 * cfg.depth_base
    else:
        zview, zbase = memory, cfg.depth_base
    if cfg.color_format == 0:
        cview, cbase = half, 2 * cfg.color_base
    else:
        cview, cbase = memory, cfg.color_base
    return zview, zbase, cview, cbase


def process_fragments(
    frags: dict, cfg: PixelConfig, memory: np.ndarray, z_bits: int = 24
) -> PixelCounters:
    """Run fragments (dict of (n,) int arrays ``x, y, z, r, g, b, a``) through the pixel
    engine with registers ``cfg``, updating ``memory`` (uint32 words) in place."""
    if z_bits not in (16, 24):
        raise PixelError(f"pixel engine: z_bits={z_bits} must be 16 or 24")
    cfg.check()
    memory = _check_memory(memory)
    x = np.asarray(frags["x"], np.int64)
    y = np.asarray(frags["y"], np.int64)
    z = np.asarray(frags["z"], np.int64)
    rgb = np.stack([np.asarray(frags[c], np.int64) for c in "rgb"], axis=1)
    a = np.asarray(frags["a"], np.int64)
    n = len(x)
    for name, v, hi in (
        ("x", x, cfg.stride - 1),
        ("z", z, (1 << z_bits) - 1),
        ("a", a, 255),
        ("rgb", rgb, 255),
        ("y", y, (1 << 16) - 1),
    ):
        if n and (int(v.min()) < 0 or int(v.max()) > hi):
            bad = int(v.min()) if int(v.min()) < 0 else int(v.max())
            raise PixelError(f"pixel fragment {name}: value {bad} outside 0..{hi}")
    counters = PixelCounters(fragments_in=n)
    if n == 0:
        return counters
    zview, zbase, cview, cbase = _views(memory, cfg, z_bits)
    idx = y * cfg.stride + x
    for what, view, base in (("depth", zview, zbase), ("colour", cview, cbase)):
        if base + int(idx.max()) >= len(view):
            raise PixelError(
                f"pixel engine: {what} buffer pixel {int(idx.max())} lies beyond "
                f"the {len(memory)}-word memory"
            )
    zmask = (1 << z_bits) - 1

    # generation of each fragment: how many earlier fragments hit the same pixel
    order = np.argsort(idx, kind="stable")
    sidx = idx[order]
    starts = np.flatnonzero(np.r_[True, sidx[1:] != sidx[:-1]])
    group_start = np.repeat(starts, np.diff(np.r_[starts, n]))
    gen = np.empty(n, np.int64)
    gen[order] = np.arange(n) - group_start
    by_gen = np.argsort(gen, kind="stable")
    bounds = np.r_[0, np.cumsum(np.bincount(gen))]

    for g in range(len(bounds) - 1):
        sel = by_gen[bounds[g] : bounds[g + 1]]
        zi = zbase + idx[sel]
        if cfg.depth_func in (0, 7):
            passed = depth_compare(cfg.depth_func, z[sel], z[sel])
        else:
            z_old = zview[zi].astype(np.int64) & zmask
            passed = depth_compare(cfg.depth_func, z[sel], z_old)
        counters.depth_passed += int(passed.sum())
        sel, zi = sel[passed], zi[passed]
        if cfg.depth_write:
            if z_bits == 16:
                zview[zi] = z[sel]
            else:
                zview[zi] = (zview[zi] & np.uint32(0xFF000000)) | z[sel].astype(np.uint32)
        if not cfg.color_write:
            continue
        counters.written += len(sel)
        ci = cbase + idx[sel]
        src = rgb[sel]
        if cfg.blend:
            old = cview[ci]
            dst = unpack565(old) if cfg.color_format == 0 else unpack888(old)
            alpha = a[sel][:, None]
            src = div255(src * alpha + dst * (255 - alpha))
        if cfg.color_format == 0:
            cview[ci] = pack565(src, x[sel], y[sel], cfg.dither)
        else:
            cview[ci] = (cview[ci] & np.uint32(0xFF000000)) | pack888(src).astype(np.uint32)
    return counters


def read_color(memory: np.ndarray, cfg: PixelConfig, width: int, height: int) -> np.ndarray:
    """The colour buffer as (height, width, 3) uint8 (565 expanded by bit replication)."""
    _, _, cview, cbase = _views(_check_memory(memory), cfg, 16 if cfg.interleave else 24)
    idx = (np.arange(height)[:, None] * cfg.stride + np.arange(width)[None, :]).reshape(-1)
    words = cview[cbase + idx]
    rgb = unpack565(words) if cfg.color_format == 0 else unpack888(words)
    return rgb.reshape(height, width, 3).astype(np.uint8)


def read_depth(
    memory: np.ndarray, cfg: PixelConfig, width: int, height: int, z_bits: int = 24
) -> np.ndarray:
    """The depth buffer as (height, width) int64."""
    zview, zbase, _, _ = _views(_check_memory(memory), cfg, z_bits)
    idx = (np.arange(height)[:, None] * cfg.stride + np.arange(width)[None, :]).reshape(-1)
    return (zview[zbase + idx].astype(np.int64) & ((1 << z_bits) - 1)).reshape(height, width)


def clear_buffers(
    memory: np.ndarray,
    cfg: PixelConfig,
    width: int,
    height: int,
    *,
    z_bits: int = 24,
    depth=None,
    color=None,
):
    """Fill the depth buffer with ``depth`` (raw Z) and/or the colour buffer with ``color``
    (RGB8 triple), as the host's fast clear would."""
    zview, zbase, cview, cbase = _views(_check_memory(memory), cfg, z_bits)
    idx = (np.arange(height)[:, None] * cfg.stride + np.arange(width)[None, :]).reshape(-1)
    if depth is not None:
        if z_bits == 16:
            zview[zbase + idx] = int(depth)
        else:
            zview[zbase + idx] = (zview[zbase + idx] & np.uint32(0xFF000000)) | np.uint32(depth)
    if color is not None:
        c = np.asarray(color, np.int64).reshape(1, 3)
        if cfg.color_format == 0:
            cview[cbase + idx] = pack565(c, np.zeros(1, int), np.zeros(1, int), False)[0]
        else:
            cview[cbase + idx] = (cview[cbase + idx] & np.uint32(0xFF000000)) | np.uint32(
                pack888(c)[0]
            )
