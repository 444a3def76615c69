"""DXT1 (S3TC / BC1): bit-exact integer decoders for six hardware variants, the float
golden decoder, and a vectorized encoder.

Block format (``/work/shared/reference/dxt1.md``): one little-endian 64-bit word per 4x4
texels; ``c0 = w[0:16]``, ``c1 = w[16:32]`` (RGB565), texel ``(x, y)`` has the 2-bit code
``w[32 + 2*(4y+x) :][:2]``. ``c0 > c1`` (unsigned): four opaque colours; otherwise three
colours and code 3 = transparent black (alpha 0), or opaque black with ``alpha=False``.

A texture is an array of blocks ``(ceil(H/4), ceil(W/4))`` of ``uint64`` in raster order,
which is also the byte order of a DDS file's data (``blocks.astype('<u8').tobytes()``).

Decoder modes (``DXT1_MODES``) differ only in how the palette colours 0..3 are computed
from the raw 5/6-bit endpoint channels; every formula below is integer arithmetic without
a divider except ``ideal``/``round4``'s ``/3`` (which the RTL does as ``*683 >> 11``):

- ``ideal``: ``E`` bit replication, ``(2ea+eb)/3``, ``(ea+eb)/2`` (D3D10 docs, Pillow)
- ``round4``: ``(2ea+eb+1)/3``, ``(ea+eb)/2`` (D3D9 docs, Compressonator)
- ``exact``: nearest integer to the real value (Khronos), in divider-free form
- ``nvidia``: R/B from the raw 5-bit values, G from 8-bit values (NVIDIA hardware)
- ``amd``: ``(43ea+21eb+32)>>6``, ``(ea+eb+1)>>1`` (AMD RX 580)
- ``intel``: ``(171ea+85eb+128)>>8``, ``(128ea+128eb+128)>>8``
"""

from __future__ import annotations

import numpy as np

from .errors import AkcelError

DXT1_MODES = ("ideal", "round4", "exact", "nvidia", "amd", "intel")

#: channel (name, bit offset in RGB565, bits)
CHANNELS = (("r", 11, 5), ("g", 5, 6), ("b", 0, 5))


class DXT1Error(AkcelError):
    """Bad input to the DXT1 encoder or decoder (mode, array shape, dtype, range)."""


def check_mode(mode: str) -> str:
    if mode not in DXT1_MODES:
        raise DXT1Error(f"DXT1 mode {mode!r} is unknown; valid modes: {', '.join(DXT1_MODES)}")
    return mode


# --------------------------------------------------------------------------------------
# Channel arithmetic (shared by the decoder, the encoder and the RTL tests)


def expand(v, bits: int) -> np.ndarray:
    """Bit replication to 8 bits: ``E5(v) = v<<3 | v>>2``, ``E6(v) = v<<2 | v>>4``."""
    v = np.asarray(v, dtype=np.int64)
    return (v << (8 - bits)) | (v >> (2 * bits - 8))


def exact_endpoint(v, bits: int) -> np.ndarray:
    """Nearest integer to ``255*v/M`` (M = 31 or 63), divider-free."""
    v = np.asarray(v, dtype=np.int64)
    if bits == 5:
        return (v * 527 + 23) >> 6
    return (v * 259 + 33) >> 6


def channel_palette(a, b, bits: int, mode: str):
    """Palette of one channel from the raw endpoint values ``a`` (of c0), ``b`` (of c1).

    Returns ``(p0, p1, p2_4, p3_4, p2_3)`` int64 arrays: the two endpoints, the 4-colour
    mode's colours 2 and 3, and the 3-colour mode's colour 2 (code 3 there is black).
    """
    a = np.asarray(a, dtype=np.int64)
    b = np.asarray(b, dtype=np.int64)
    ea, eb = expand(a, bits), expand(b, bits)
    if mode == "ideal":
        return ea, eb, (2 * ea + eb) // 3, (ea + 2 * eb) // 3, (ea + eb) >> 1
    if mode == "round4":
        return ea, eb, (2 * ea + eb + 1) // 3, (ea + 2 * eb + 1) // 3, (ea + eb) >> 1
    if mode == "exact":
        p0, p1 = exact_endpoint(a, bits), exact_endpoint(b, bits)
        if bits == 5:
            c2 = ((2 * a + b) * 351 + 61) >> 7
            c3 = ((a + 2 * b) * 351 + 61) >> 7
            h = ((a + b) * 1053 + 125) >> 8
        else:
            c2 = ((2 * a + b) * 2763 + 1039) >> 11
            c3 = ((a + 2 * b) * 2763 + 1039) >> 11
            h = ((a + b) * 4145 + 1019) >> 11
        return p0, p1, c2, c3, h
    if mode == "nvidia":
        if bits == 5:
            # R/B from the raw 5-bit values: expansion and /3 folded into one multiply
            return ea, eb, ((2 * a + b) * 22) >> 3, ((a + 2 * b) * 22) >> 3, ((a + b) * 33) >> 3
        d = eb - ea
        # d/4 truncates toward zero in NVIDIA's C description; numerators are never negative
        c2 = (256 * ea + _div4_trunc(d) + 128 + 80 * d) >> 8
        c3 = (256 * eb + _div4_trunc(-d) + 128 - 80 * d) >> 8
        h = (256 * ea + _div4_trunc(d) + 128 + 128 * d) >> 8
        return ea, eb, c2, c3, h
    if mode == "amd":
        return (
            ea,
            eb,
            (43 * ea + 21 * eb + 32) >> 6,
            (21 * ea + 43 * eb + 32) >> 6,
            (ea + eb + 1) >> 1,
        )
    if mode == "intel":
        return (
            ea,
            eb,
            (171 * ea + 85 * eb + 128) >> 8,
            (85 * ea + 171 * eb + 128) >> 8,
            (128 * ea + 128 * eb + 128) >> 8,
        )
    check_mode(mode)
    raise AssertionError(mode)


def _div4_trunc(d):
    return np.where(d < 0, -((-d) >> 2), d >> 2)


def split565(c) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    c = np.asarray(c, dtype=np.int64)
    return (c >> 11) & 31, (c >> 5) & 63, c & 31


def palette(c0, c1, mode: str = "ideal", alpha: bool = True) -> np.ndarray:
    """RGBA palette ``(..., 4, 4)`` uint8 of blocks with raw endpoints ``c0``, ``c1``."""
    check_mode(mode)
    c0 = np.asarray(c0, dtype=np.int64)
    c1 = np.asarray(c1, dtype=np.int64)
    four = c0 > c1
    ch0, ch1 = split565(c0), split565(c1)
    out = np.empty(c0.shape + (4, 4), dtype=np.uint8)
    for k, (_, _, bits) in enumerate(CHANNELS):
        p0, p1, p2, p3, h = channel_palette(ch0[k], ch1[k], bits, mode)
        out[..., 0, k] = p0
        out[..., 1, k] = p1
        out[..., 2, k] = np.where(four, p2, h)
        out[..., 3, k] = np.where(four, p3, 0)
    out[..., :3, 3] = 255
    out[..., 3, 3] = np.where(four | (not alpha), 255, 0)
    return out


_RGB_TABLES: dict[str, list[np.ndarray]] = {}


def rgb_palette_fast(c0, c1, mode: str) -> np.ndarray:
    """The RGB part of :func:`palette` as float32 ``(..., 4, 3)``, by table lookup.

    The tables (per channel: raw a, raw b, block mode -> the four colours) are built from
    :func:`channel_palette` once per mode; the encoder calls this in its inner loop.
    """
    if mode not in _RGB_TABLES:
        tables = []
        for _, _, bits in CHANNELS:
            n = 1 << bits
            a, b = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
            p0, p1, p2, p3, h = channel_palette(a, b, bits, mode)
            t = np.empty((n, n, 2, 4), np.float32)
            t[:, :, 1] = np.stack([p0, p1, p2, p3], -1)  # 4-colour
            t[:, :, 0] = np.stack([p0, p1, h, np.zeros_like(h)], -1)  # 3-colour
            tables.append(t)
        _RGB_TABLES[mode] = tables
    c0 = np.asarray(c0, dtype=np.int64)
    c1 = np.asarray(c1, dtype=np.int64)
    four = (c0 > c1).astype(np.int64)
    ch0, ch1 = split565(c0), split565(c1)
    return np.stack([t[ch0[k], ch1[k], four] for k, t in enumerate(_RGB_TABLES[mode])], -1)


# --------------------------------------------------------------------------------------
# Block words <-> fields, blocks <-> textures


def block_fields(blocks) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``c0``, ``c1`` (int64) and the 16 codes ``(..., 16)`` (texel ``4y+x``) of block words."""
    w = np.asarray(blocks, dtype=np.uint64)
    c0 = (w & np.uint64(0xFFFF)).astype(np.int64)
    c1 = ((w >> np.uint64(16)) & np.uint64(0xFFFF)).astype(np.int64)
    bits = (w >> np.uint64(32)).astype(np.int64)
    codes = (bits[..., None] >> (2 * np.arange(16))) & 3
    return c0, c1, codes


def make_blocks(c0, c1, codes) -> np.ndarray:
    """Pack endpoints and ``(..., 16)`` codes into uint64 block words."""
    codes = np.asarray(codes, dtype=np.uint64)
    bits = np.bitwise_or.reduce(codes << (2 * np.arange(16, dtype=np.uint64)), axis=-1)
    return (
        np.asarray(c0, dtype=np.uint64)
        | (np.asarray(c1, dtype=np.uint64) << np.uint64(16))
        | (bits << np.uint64(32))
    )


def blocks_shape(width: int, height: int) -> tuple[int, int]:
    return (-(-int(height) // 4), -(-int(width) // 4))


def _check_blocks(blocks, width: int, height: int) -> np.ndarray:
    if not (isinstance(width, int | np.integer) and isinstance(height, int | np.integer)):
        raise DXT1Error(f"texture size must be integers, not {width!r} x {height!r}")
    if width < 1 or height < 1:
        raise DXT1Error(f"texture size {width}x{height}: width and height must be >= 1")
    b = np.asarray(blocks)
    if b.dtype != np.uint64:
        raise DXT1Error(f"DXT1 blocks must be uint64 block words, not {b.dtype}")
    want = blocks_shape(width, height)
    if b.shape != want:
        raise DXT1Error(
            f"DXT1 blocks have shape {b.shape}; a {width}x{height} texture needs {want} "
            "(ceil(H/4), ceil(W/4))"
        )
    return b


def _blocks_to_texels(per_block: np.ndarray, width: int, height: int) -> np.ndarray:
    """``(bh, bw, 16, C)`` texels of each block -> ``(H, W, C)`` texture (cropped)."""
    bh, bw = per_block.shape[:2]
    c = per_block.shape[-1]
    t = per_block.reshape(bh, bw, 4, 4, c).transpose(0, 2, 1, 3, 4).reshape(bh * 4, bw * 4, c)
    return t[:height, :width]


def decode(blocks, width: int, height: int, mode: str = "ideal", alpha: bool = True) -> np.ndarray:
    """Decode a texture of DXT1 blocks to ``(H, W, 4)`` uint8 RGBA, bit-exact for ``mode``.

    ``alpha=False``: the 3-colour mode's code 3 is opaque black (a texture without alpha).
    """
    check_mode(mode)
    b = _check_blocks(blocks, width, height)
    c0, c1, codes = block_fields(b)
    pal = palette(c0, c1, mode, alpha)  # (bh, bw, 4, 4)
    texels = np.take_along_axis(pal, codes[..., None], axis=-2)  # (bh, bw, 16, 4)
    return _blocks_to_texels(texels, width, height)


def float_palette(c0, c1, alpha: bool = True) -> np.ndarray:
    """Real-arithmetic RGBA palette ``(..., 4, 4)`` float64 in [0, 1] (the golden)."""
    c0 = np.asarray(c0, dtype=np.int64)
    c1 = np.asarray(c1, dtype=np.int64)
    four = (c0 > c1)[..., None]
    m = np.array([31.0, 63.0, 31.0])
    e0 = np.stack(split565(c0), axis=-1) / m
    e1 = np.stack(split565(c1), axis=-1) / m
    out = np.empty(c0.shape + (4, 4), dtype=np.float64)
    out[..., 0, :3] = e0
    out[..., 1, :3] = e1
    out[..., 2, :3] = np.where(four, (2 * e0 + e1) / 3, (e0 + e1) / 2)
    out[..., 3, :3] = np.where(four, (e0 + 2 * e1) / 3, 0.0)
    out[..., :3, 3] = 1.0
    out[..., 3, 3] = np.where(four[..., 0] | (not alpha), 1.0, 0.0)
    return out


def decode_float(blocks, width: int, height: int, alpha: bool = True) -> np.ndarray:
    """Decode with the real-arithmetic palette: ``(H, W, 4)`` float64 in [0, 1]."""
    b = _check_blocks(blocks, width, height)
    c0, c1, codes = block_fields(b)
    pal = float_palette(c0, c1, alpha)
    texels = np.take_along_axis(pal, codes[..., None], axis=-2)
    return _blocks_to_texels(texels, width, height)


def sweep_blocks() -> np.ndarray:
    """Every (c0, c1) channel pair with every code, in both block modes: 8256 block words.

    The exhaustive test set of the decoders (model formulas, conformance, RTL).

    G sweeps all 64x64 pairs, with R forcing the block mode (R0 > R1: 4-colour, R0 < R1:
    3-colour) and B sweeping all 32x32 pairs; R sweeps its pairs with the mode forced by G
    when the R endpoints are equal.
    """
    i = np.arange(8192)
    ga, gb = (i % 4096) // 64, i % 64
    three = i >= 4096
    ba, bb = (i % 1024) // 32, i % 32
    r_gt = [(x, y) for x in range(32) for y in range(32) if x > y]
    rsel = np.array(r_gt)[i % len(r_gt)]
    ra = np.where(three, rsel[:, 1], rsel[:, 0])
    rb = np.where(three, rsel[:, 0], rsel[:, 1])
    # R equal: the mode follows G
    j = np.arange(64)
    ra = np.concatenate([ra, j % 32])
    rb = np.concatenate([rb, j % 32])
    ga = np.concatenate([ga, np.where(j < 32, 1, 0)])
    gb = np.concatenate([gb, np.where(j < 32, 0, 1)])
    ba = np.concatenate([ba, j % 32])
    bb = np.concatenate([bb, (j * 7) % 32])
    c0 = (ra << 11) | (ga << 5) | ba
    c1 = (rb << 11) | (gb << 5) | bb
    k = np.arange(len(c0))
    codes = (np.arange(16)[None, :] + k[:, None]) % 4  # every code, at rotating positions
    return make_blocks(c0, c1, codes)


# --------------------------------------------------------------------------------------
# Encoder

_W4 = np.array([[1.0, 0.0], [0.0, 1.0], [2 / 3, 1 / 3], [1 / 3, 2 / 3]])  # code -> (w0, w1)
_W3 = np.array([[1.0, 0.0], [0.0, 1.0], [0.5, 0.5], [0.0, 0.0]])
_MAXQ = np.array([31, 63, 31])


def _to_blocks(img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Image ``(H, W, C)`` -> ``(N, 16, C)`` texels (edge-padded) and ``(N, 16)`` in-image mask."""
    h, w, c = img.shape
    bh, bw = blocks_shape(w, h)
    pad = np.pad(img, ((0, bh * 4 - h), (0, bw * 4 - w), (0, 0)), mode="edge")
    texels = pad.reshape(bh, 4, bw, 4, c).transpose(0, 2, 1, 3, 4).reshape(bh * bw, 16, c)
    mask = np.zeros((bh * 4, bw * 4), dtype=bool)
    mask[:h, :w] = True
    mask = mask.reshape(bh, 4, bw, 4).transpose(0, 2, 1, 3).reshape(bh * bw, 16)
    return texels, mask


def _quantize(e: np.ndarray) -> np.ndarray:
    """Float endpoints ``(N, 3)`` in 0..255 -> raw 5/6/5 values ``(N, 3)`` int64."""
    return np.clip(np.floor(e * _MAXQ / 255.0 + 0.5), 0, _MAXQ).astype(np.int64)


def _join565(q: np.ndarray) -> np.ndarray:
    return (q[..., 0] << 11) | (q[..., 1] << 5) | q[..., 2]


class _Fit:
    """Best encoding found so far for each block of one block mode (4- or 3-colour)."""

    def __init__(self, x, w, opaque, four: bool, mode: str):
        self.x, self.w, self.opaque, self.four, self.mode = x, w, opaque, four, mode
        self.x32 = x.astype(np.float32)
        self.xx = (self.x32 * self.x32).sum(-1)
        n = x.shape[0]
        self.err = np.full(n, np.inf)
        self.q0 = np.zeros((n, 3), np.int64)
        self.q1 = np.zeros((n, 3), np.int64)
        self.codes = np.zeros((n, 16), np.int64)

    def evaluate(self, q0, q1, idx=None):
        """Error and codes of raw endpoints ``q0``, ``q1`` (order fixed up for the mode), for
        all blocks or the blocks ``idx``."""
        sel = slice(None) if idx is None else idx
        c0, c1 = _join565(q0), _join565(q1)
        swap = (c0 < c1) if self.four else (c0 > c1)
        c0s, c1s = np.where(swap, c1, c0), np.where(swap, c0, c1)
        pal = rgb_palette_fast(c0s, c1s, self.mode)  # (N, 4, 3) float32
        # |x - p|^2 = |x|^2 - 2 x.p + |p|^2 as a batched matmul; every term is an integer
        # below 2**24, so float32 is exact
        d = self.xx[sel][:, :, None] - 2 * (self.x32[sel] @ pal.transpose(0, 2, 1))
        d += (pal * pal).sum(-1)[:, None, :]  # (N, 16, 4)
        # 4-colour blocks whose endpoints collapsed (c0 == c1) are really 3-colour blocks:
        # only codes 0..2 are usable there, as in the 3-colour fit
        limit3 = ~(c0s > c1s)
        d[..., 3] = np.where(limit3[:, None], np.inf, d[..., 3])
        codes = np.argmin(d, axis=-1)
        best = np.take_along_axis(d, codes[..., None], axis=-1)[..., 0]
        err = (best.astype(np.float64) * self.w[sel]).sum(-1)
        if not self.four:
            # transparent texels take code 3 (they must; their colour does not count)
            codes = np.where(self.opaque[sel], codes, 3)
        return err, codes, c0s, c1s

    def offer(self, q0, q1, idx=None):
        """Keep ``q0``, ``q1`` where they beat the best so far; return where they did."""
        err, codes, _, _ = self.evaluate(q0, q1, idx)
        if idx is None:
            idx = np.arange(len(self.err))
        better = err < self.err[idx]
        win = idx[better]
        self.err[win] = err[better]
        self.q0[win] = q0[better]
        self.q1[win] = q1[better]
        self.codes[win] = codes[better]
        return better

    def refine_ls(self):
        """Least-squares endpoints for the current codes (real-valued palette weights)."""
        wt = (_W4 if self.four else _W3)[self.codes]  # (N, 16, 2)
        wt = wt * self.w[..., None]
        a = wt[..., 0]
        b = wt[..., 1]
        aa = (a * a).sum(-1)
        ab = (a * b).sum(-1)
        bb = (b * b).sum(-1)
        ax = (a[..., None] * self.x).sum(1)
        bx = (b[..., None] * self.x).sum(1)
        det = aa * bb - ab * ab
        ok = np.abs(det) > 1e-9
        sdet = np.where(ok, det, 1.0)
        e0 = (bb[:, None] * ax - ab[:, None] * bx) / sdet[:, None]
        e1 = (aa[:, None] * bx - ab[:, None] * ax) / sdet[:, None]
        q0 = np.where(ok[:, None], _quantize(np.clip(e0, 0, 255)), self.q0)
        q1 = np.where(ok[:, None], _quantize(np.clip(e1, 0, 255)), self.q1)
        return q0, q1

    def local_search(self, rounds: int):
        """Try +-1 on each of the six raw endpoint channels; keep what lowers the error.

        After the first round only the blocks that improved are searched again."""
        active = np.arange(len(self.err))
        for _ in range(rounds):
            improved = np.zeros(len(active), dtype=bool)
            for which in (0, 1):
                for ch in range(3):
                    for step in (-1, 1):
                        q0, q1 = self.q0[active], self.q1[active]
                        q = q0 if which == 0 else q1
                        q[:, ch] = np.clip(q[:, ch] + step, 0, _MAXQ[ch])
                        improved |= self.offer(q0, q1, active)
            active = active[improved]
            if not len(active):
                break


def _single_colour_tables(mode: str):
    """Per channel, per 8-bit target value: the raw (a, b) whose 4-colour colour 2 is nearest.

    Lets a flat block be hit exactly (or nearly) through the interpolated colour, as
    stb_dxt's single-colour tables do, but for the chosen decoder ``mode``.
    """
    tables = []
    for _, _, bits in CHANNELS:
        m = (1 << bits) - 1
        a, b = np.meshgrid(np.arange(m + 1), np.arange(m + 1), indexing="ij")
        c2 = channel_palette(a, b, bits, mode)[2]
        # cost: distance to target, then prefer close endpoints (robust to neighbours)
        t = np.arange(256)[:, None]
        cost = np.abs(c2.reshape(1, -1) - t) * 1000 + np.abs(a - b).reshape(1, -1)
        k = np.argmin(cost, axis=1)
        tables.append((a.reshape(-1)[k], b.reshape(-1)[k]))
    return tables


_SC_CACHE: dict[str, list] = {}


def encode(img, mode: str = "ideal", *, refine: int = 3, search: int = 3) -> np.ndarray:
    """Encode ``(H, W, 3)`` RGB / ``(H, W, 4)`` RGBA uint8 to blocks ``(ceil(H/4), ceil(W/4))``.

    Per block (all blocks at once): endpoints from the principal axis of the block's
    colours, then ``refine`` rounds of code assignment + least-squares endpoints, a
    single-colour candidate, and ``search`` rounds of +-1 local search on the raw
    endpoints, each candidate scored with the palette that decoder ``mode`` produces.
    Both block modes are tried and the lower squared error wins; a block with a
    transparent texel (alpha < 128) is always 3-colour with those texels on code 3.
    """
    check_mode(mode)
    arr = np.asarray(img)
    if arr.ndim != 3 or arr.shape[2] not in (3, 4):
        raise DXT1Error(f"encode: image must be (H, W, 3) RGB or (H, W, 4) RGBA, not {arr.shape}")
    if arr.shape[0] < 1 or arr.shape[1] < 1:
        raise DXT1Error(f"encode: image size {arr.shape[1]}x{arr.shape[0]} is empty")
    if arr.dtype != np.uint8:
        if not np.issubdtype(arr.dtype, np.integer) or arr.min() < 0 or arr.max() > 255:
            raise DXT1Error(f"encode: texels must be uint8 (0..255), got {arr.dtype}")
        arr = arr.astype(np.uint8)
    texels, inside = _to_blocks(arr)
    x = texels[..., :3].astype(np.float64)
    opaque = texels[..., 3] >= 128 if arr.shape[2] == 4 else np.ones(inside.shape, bool)
    w = (inside & opaque).astype(np.float64)
    has_transparent = (inside & ~opaque).any(-1)
    n = x.shape[0]

    # principal axis of each block (weighted), by power iteration on the 3x3 covariance
    wsum = np.maximum(w.sum(-1), 1e-9)
    mean = (w[..., None] * x).sum(1) / wsum[:, None]
    xc = (x - mean[:, None, :]) * w[..., None]
    cov = np.einsum("nki,nkj->nij", xc, x - mean[:, None, :])
    axis = np.ones((n, 3)) / np.sqrt(3)
    for _ in range(8):
        axis = np.einsum("nij,nj->ni", cov, axis)
        axis /= np.maximum(np.linalg.norm(axis, axis=-1, keepdims=True), 1e-12)
    proj = ((x - mean[:, None, :]) * axis[:, None, :]).sum(-1)
    big = np.where(w > 0, proj, -np.inf).max(-1)
    small = np.where(w > 0, proj, np.inf).min(-1)
    big = np.where(np.isfinite(big), big, 0.0)
    small = np.where(np.isfinite(small), small, 0.0)
    e_hi = np.clip(mean + big[:, None] * axis, 0, 255)
    e_lo = np.clip(mean + small[:, None] * axis, 0, 255)

    if mode not in _SC_CACHE:
        _SC_CACHE[mode] = _single_colour_tables(mode)
    sc = _SC_CACHE[mode]
    mean_u8 = np.clip(np.floor(mean + 0.5), 0, 255).astype(np.int64)
    sc0 = np.stack([sc[k][0][mean_u8[:, k]] for k in range(3)], axis=-1)
    sc1 = np.stack([sc[k][1][mean_u8[:, k]] for k in range(3)], axis=-1)

    fits = []
    for four in (True, False):
        fit = _Fit(x, w, opaque, four, mode)
        fit.offer(_quantize(e_hi), _quantize(e_lo))
        # pull the endpoints in a little: the extremes are often outliers
        fit.offer(_quantize(e_hi * 0.9 + mean * 0.1), _quantize(e_lo * 0.9 + mean * 0.1))
        if four:
            fit.offer(sc0, sc1)
        else:
            q = _quantize(mean)
            fit.offer(q, q)
        for _ in range(refine):
            fit.offer(*fit.refine_ls())
        fit.local_search(search)
        fits.append(fit)
    f4, f3 = fits
    use3 = has_transparent | (f3.err < f4.err)

    # codes from evaluate() already index the palette of the reordered endpoints
    _, codes4, c04, c14 = f4.evaluate(f4.q0, f4.q1)
    _, codes3, c03, c13 = f3.evaluate(f3.q0, f3.q1)
    c0 = np.where(use3, c03, c04)
    c1 = np.where(use3, c13, c14)
    codes = np.where(use3[:, None], codes3, codes4)
    bh, bw = blocks_shape(arr.shape[1], arr.shape[0])
    return make_blocks(c0, c1, codes).reshape(bh, bw)


def psnr(a, b) -> float:
    """PSNR in dB of two uint8 images' RGB channels."""
    a = np.asarray(a, dtype=np.float64)[..., :3]
    b = np.asarray(b, dtype=np.float64)[..., :3]
    mse = float(np.mean((a - b) ** 2))
    return float("inf") if mse == 0 else 10 * np.log10(255.0**2 / mse)
