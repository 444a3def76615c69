"""Bit-exact integer model of the accumulation-buffer blender (``hdl/accum.py``).

The accumulation buffer holds, per output pixel, three unsigned channel sums of
``channel_bits`` bits (``unsigned channel_bits.0``, packed R | G << C | B << 2C in one
memory word). Operations, each over a whole frame, in the order the hardware runs them:

- ``clear()``: every sum := 0.
- ``load(frame, weight, scale)``: sum := weight * box_sum(frame); the first pass of a
  sequence, which saves the read of an ``accumulate``.
- ``accumulate(frame, weight, scale)``: sum += weight * box_sum(frame).
  ``frame`` is RGB888 (``uint8``) of ``scale*H x scale*W``; ``box_sum`` adds each
  ``scale x scale`` block into one output pixel (ordered-grid supersampling's
  downsample; ``scale = 1`` for jittered passes; ``scale = 1.5``: GeForce2's 1.5 x 1.5,
  each 3x3 block into 2x2 outputs with area weights x4, 9 per output).
  ``weight`` is an integer 1..255 (1 for 1.5 x 1.5).
- ``resolve(divisor, fmt, dither)``: ``q = round(sum / divisor)`` per channel, round to
  nearest with ties up, computed as the RTL does: ``t = sum + divisor // 2``, then
  ``q = t >> k`` when ``divisor = 2**k``, else ``q = (t * M) >> S`` with the reciprocal
  ``(M, S)`` of :func:`reciprocal` (the smallest ``S`` that is exact for every
  ``t <= 255*divisor + divisor//2``, checked residue by residue, and exhaustively in the
  tests); saturated to 255. Output RGB888, or RGB565 through the Voodoo dither formula.

The total weight ``sum of weight * scale**2`` (9 per 1.5 x 1.5 pass) since the last
clear/load may not exceed ``max_weight`` (the channel width follows from it); more is a
:class:`ConfigError`, as is a frame that does not fit the memory's address space or
channels that do not fit a word.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cache

import numpy as np

from .errors import ConfigError
from .fixed import bits_needed

#: op codes of the blender's command stream (hdl/accum.py uses the same numbers)
OP_CLEAR, OP_LOAD, OP_ACCUMULATE, OP_RESOLVE = 0, 1, 2, 3
#: largest max_weight an instance may be built for (ROM size, multiplier width)
MAX_WEIGHT_LIMIT = 4096
MAX_SCALE_LIMIT = 4
#: per-pass weights are 8-bit integers
MAX_PASS_WEIGHT = 255
FORMATS = ("rgb888", "rgb565")

#: Voodoo ordered-dither matrix (pipeline.md, from MAME), indexed [y & 3][x & 3]
DITHER_MATRIX = np.array(
    [[0, 8, 2, 10], [12, 4, 14, 6], [3, 11, 1, 9], [15, 7, 13, 5]], dtype=np.int64
)
#: the dither term used when dither is off: the matrix's centre (mean 7.5, rounded up),
#: so undithered RGB565 rounds to nearest instead of truncating (no darkening bias)
NO_DITHER_TERM = 8


class AccumConfigError(ConfigError):
    """An accumulation-buffer parameter or operation outside what the hardware holds."""


@dataclass(frozen=True)
class AccumConfig:
    """Elaboration parameters of one blender instance (the RTL takes the same ones).

    ``width x height``: the accumulation buffer (= resolved frame) size;
    ``max_weight``: largest total weight (passes x weight x scale**2), 1..4096;
    ``max_scale``: largest downsample factor k (input frames up to k*W x k*H), 1..4;
    ``data_width``/``addr_width``: the memory port's word and address widths;
    ``base_addr``: word address of pixel (0, 0); pixels are stored in raster order;
    ``ogss15``: the instance also takes 1.5 x 1.5 passes (``scale=1.5``, GeForce2-style
    ordered grid; needs an even width and height, and a line buffer in the RTL).
    """

    width: int
    height: int
    max_weight: int = 256
    max_scale: int = 2
    data_width: int = 64
    addr_width: int = 20
    base_addr: int = 0
    ogss15: bool = False

    def __post_init__(self):
        for name in ("width", "height"):
            v = getattr(self, name)
            if not isinstance(v, int | np.integer) or not 1 <= v <= 4096:
                raise AccumConfigError(f"accumulation buffer {name} {v!r}: allowed 1..4096")
        if not 1 <= self.max_weight <= MAX_WEIGHT_LIMIT:
            raise AccumConfigError(
                f"max_weight {self.max_weight}: allowed 1..{MAX_WEIGHT_LIMIT} (the divisor ROM "
                "and the reciprocal multiplier are sized for it)"
            )
        if self.ogss15 and (self.width % 2 or self.height % 2):
            raise AccumConfigError(
                f"1.5x1.5 downsample needs an even buffer size, not {self.width}x{self.height} "
                "(each 3x3 block of the big frame makes 2x2 output pixels)"
            )
        if not 1 <= self.max_scale <= MAX_SCALE_LIMIT:
            raise AccumConfigError(f"max_scale {self.max_scale}: allowed 1..{MAX_SCALE_LIMIT}")
        if 3 * self.channel_bits > self.data_width:
            raise AccumConfigError(
                f"max_weight {self.max_weight} needs {self.channel_bits}-bit channels; three "
                f"do not fit the {self.data_width}-bit memory word (largest max_weight for it: "
                f"{((1 << (self.data_width // 3)) - 1) // 255})"
            )
        if self.base_addr < 0 or self.base_addr + self.words > (1 << self.addr_width):
            raise AccumConfigError(
                f"a {self.width}x{self.height} accumulation buffer needs {self.words} words "
                f"from base address {self.base_addr}; the {self.addr_width}-bit address "
                f"reaches {1 << self.addr_width} words"
            )

    @property
    def words(self) -> int:
        return self.width * self.height

    @property
    def channel_bits(self) -> int:
        """Bits per channel sum: enough for 255 * max_weight."""
        return bits_needed(255 * self.max_weight)

    @property
    def divisor_bits(self) -> int:
        return bits_needed(self.max_weight)

    @property
    def mult_bits(self) -> int:
        """Width of the largest reciprocal multiplier M over all divisors."""
        return bits_needed(int(division_table(self.max_weight)[0].max()))

    @property
    def shift_bits(self) -> int:
        return bits_needed(int(division_table(self.max_weight)[1].max()))


def _reciprocal_exact(divisor: int, mult: int, shift: int, t_max: int) -> bool:
    """Whether floor(t*mult / 2**shift) == floor(t / divisor) for every 0 <= t <= t_max.

    With t = q*D + r the identity holds iff t*e < 2**shift * (D - r), e = mult*D - 2**shift
    (>= 0); for each residue r the largest such t <= t_max is the worst case.
    """
    d = divisor
    e = mult * d - (1 << shift)
    if e < 0:
        return False
    if shift > 40:  # keep the products below 2**63 (max_weight <= 4096 needs shift <= 32)
        raise AssertionError(f"reciprocal shift {shift} out of the checked range")
    r = np.arange(d, dtype=np.int64)
    t_r = ((t_max - r) // d) * d + r  # largest t <= t_max with residue r
    ok = (t_r < 0) | (t_r * e < (1 << shift) * (d - r))
    return bool(np.all(ok))


@cache
def reciprocal(divisor: int) -> tuple[int, int]:
    """``(M, S)`` with ``(t*M) >> S == t // divisor`` for all ``t <= 255*divisor + divisor//2``.

    Powers of two give ``(1, k)``: the hardware shifts instead of multiplying.
    """
    d = int(divisor)
    if d < 1:
        raise AccumConfigError(f"resolve divisor {divisor}: must be >= 1")
    if d & (d - 1) == 0:
        return 1, d.bit_length() - 1
    t_max = 255 * d + d // 2
    # e = M*D - 2**S >= 1 for a non-power of two, and t = 255*D - 1 needs t*e < 2**S,
    # so no shift below log2(255*D - 1) can work: start there
    for s in range((255 * d - 1).bit_length() - 1, 41):
        m = -(-(1 << s) // d)
        if _reciprocal_exact(d, m, s, t_max):
            return m, s
    raise AssertionError(f"no reciprocal for {d}")  # unreachable: s = 2*log2(t_max*d) works


@cache
def division_table(max_weight: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(M, S, is_pow2)`` arrays indexed by divisor 0..max_weight (entry 0 unused: 1, 0)."""
    mult = np.ones(max_weight + 1, dtype=np.int64)
    shift = np.zeros(max_weight + 1, dtype=np.int64)
    pow2 = np.zeros(max_weight + 1, dtype=bool)
    for d in range(1, max_weight + 1):
        mult[d], shift[d] = reciprocal(d)
        pow2[d] = d & (d - 1) == 0
    return mult, shift, pow2


def divide_round(sums, divisor: int) -> np.ndarray:
    """``min(255, round(sums / divisor))`` exactly as the RTL computes it (see module doc)."""
    sums = np.asarray(sums, dtype=np.int64)
    mult, shift = reciprocal(divisor)
    t = sums + divisor // 2
    q = t >> shift if mult == 1 else (t * mult) >> shift
    return np.minimum(q, 255)


def rgb565_from_rgb888(rgb, dither: bool, x0: int = 0, y0: int = 0) -> np.ndarray:
    """RGB888 (H, W, 3) -> RGB565 channels (R 0..31, G 0..63, B 0..31) as (H, W, 3) uint8.

    Voodoo formulas (pipeline.md): R, B ``((v<<1) - (v>>4) + (v>>7) + d) >> 4``;
    G ``((v<<2) - (v>>4) + (v>>6) + d) >> 4``; ``d`` the dither matrix entry at
    ``(y & 3, x & 3)``, or :data:`NO_DITHER_TERM` when ``dither`` is off.
    """
    v = np.asarray(rgb, dtype=np.int64)
    h, w = v.shape[:2]
    if dither:
        yy = (np.arange(h) + y0) & 3
        xx = (np.arange(w) + x0) & 3
        d = DITHER_MATRIX[yy[:, None], xx[None, :]]
    else:
        d = np.full((h, w), NO_DITHER_TERM, dtype=np.int64)
    r, g, b = v[..., 0], v[..., 1], v[..., 2]
    r5 = ((r << 1) - (r >> 4) + (r >> 7) + d) >> 4
    g6 = ((g << 2) - (g >> 4) + (g >> 6) + d) >> 4
    b5 = ((b << 1) - (b >> 4) + (b >> 7) + d) >> 4
    return np.stack([r5, g6, b5], axis=-1).astype(np.uint8)


def rgb888_from_rgb565(rgb565) -> np.ndarray:
    """Expand RGB565 channels to 8 bits by bit replication (what a DAC/scan-out does)."""
    v = np.asarray(rgb565, dtype=np.int64)
    r, g, b = v[..., 0], v[..., 1], v[..., 2]
    return np.stack([(r << 3) | (r >> 2), (g << 2) | (g >> 4), (b << 3) | (b >> 2)], -1).astype(
        np.uint8
    )


#: 1.5 x 1.5 box filter, x4: output pixel 2j of a 3-pixel group covers big pixels 3j
#: (whole) and 3j+1 (half), output 2j+1 covers 3j+1 (half) and 3j+2 (whole)
BOX15_TAPS = np.array([[2, 1, 0], [0, 1, 2]], dtype=np.int64)
SCALE_15 = 1.5


def scale_weight(scale) -> int:
    """The weight one pass of ``scale`` puts into each output word (per unit pass weight):
    ``k*k`` for an integer k, 9 for 1.5 (the 1.5 x 1.5 box with taps x4, 2.25 x 4)."""
    return 9 if scale == SCALE_15 else int(scale) * int(scale)


def pass_shape(cfg: AccumConfig, scale) -> tuple[int, int, int]:
    """(rows, columns, 3) of a pass frame at ``scale``."""
    if scale == SCALE_15:
        return cfg.height * 3 // 2, cfg.width * 3 // 2, 3
    return cfg.height * int(scale), cfg.width * int(scale), 3


def box_sum(frame, scale) -> np.ndarray:
    """Sum each ``scale x scale`` block of an (sH, sW, 3) frame: (H, W, 3) int64.

    ``scale = 1.5``: each 3x3 block makes 2x2 outputs with the taps :data:`BOX15_TAPS` in
    x and y (weights 4, 2, 1: the area of each big pixel inside the output pixel, x4).
    """
    f = np.asarray(frame, dtype=np.int64)
    if scale == SCALE_15:
        h3, w3 = f.shape[0] // 3, f.shape[1] // 3
        blocks = f.reshape(h3, 3, w3, 3, 3)
        out = np.einsum("au,bv,iujvc->iajbc", BOX15_TAPS, BOX15_TAPS, blocks)
        return out.reshape(2 * h3, 2 * w3, 3)
    scale = int(scale)
    h, w = f.shape[0] // scale, f.shape[1] // scale
    return f.reshape(h, scale, w, scale, 3).sum(axis=(1, 3))


class AccumBuffer:
    """The accumulation buffer's contents and operations (vectorized, bit-exact to the RTL).

    ``sums``: (H, W, 3) int64 channel sums; ``weight``: total weight since the last
    clear/load (what ``resolve()`` divides by by default).
    """

    def __init__(self, config: AccumConfig):
        self.config = config
        self.sums = np.zeros((config.height, config.width, 3), dtype=np.int64)
        self.weight = 0

    # -- operations -------------------------------------------------------------------
    def clear(self) -> None:
        self.sums[:] = 0
        self.weight = 0

    def load(self, frame, weight: int = 1, scale: int = 1) -> None:
        contrib = self._contribution(frame, weight, scale, 0)
        self.sums = contrib
        self.weight = weight * scale_weight(scale)

    def accumulate(self, frame, weight: int = 1, scale: int = 1) -> None:
        contrib = self._contribution(frame, weight, scale, self.weight)
        self.sums = self.sums + contrib
        self.weight += weight * scale_weight(scale)

    def resolve(self, divisor: int | None = None, fmt: str = "rgb888", dither: bool = False):
        """(H, W, 3) uint8: RGB888, or RGB565 channels (see :func:`rgb565_from_rgb888`)."""
        cfg = self.config
        d = self.weight if divisor is None else int(divisor)
        check_resolve(cfg, d, fmt)
        q = divide_round(self.sums, d).astype(np.uint8)
        if fmt == "rgb565":
            return rgb565_from_rgb888(q, dither)
        return q

    # -- memory image -----------------------------------------------------------------
    def words(self) -> np.ndarray:
        """The memory words of the buffer, raster order: R | G << C | B << 2C (uint64)."""
        c = self.config.channel_bits
        s = self.sums.reshape(-1, 3).astype(np.uint64)
        return s[:, 0] | (s[:, 1] << np.uint64(c)) | (s[:, 2] << np.uint64(2 * c))

    def set_words(self, words, weight: int) -> None:
        """Load the buffer from memory words (e.g. to resolve arbitrary sums)."""
        cfg = self.config
        c = cfg.channel_bits
        w = np.asarray(words, dtype=np.uint64).reshape(cfg.height, cfg.width)
        mask = np.uint64((1 << c) - 1)
        self.sums = np.stack([(w >> np.uint64(k * c)) & mask for k in range(3)], axis=-1).astype(
            np.int64
        )
        self.weight = int(weight)

    # -- checks -----------------------------------------------------------------------
    def _contribution(self, frame, weight, scale, weight_so_far):
        cfg = self.config
        check_pass(cfg, weight, scale)
        frame = np.asarray(frame)
        want = pass_shape(cfg, scale)
        if frame.shape != want or frame.dtype != np.uint8:
            raise AccumConfigError(
                f"pass frame {frame.shape} {frame.dtype}: expected uint8 RGB of shape {want} "
                f"({cfg.width}x{cfg.height} at scale {scale})"
            )
        total = weight_so_far + weight * scale_weight(scale)
        if total > cfg.max_weight:
            raise AccumConfigError(
                f"this pass brings the total weight to {total}, more than the accumulator's "
                f"max_weight {cfg.max_weight} ({cfg.channel_bits}-bit channels would overflow)"
            )
        return box_sum(frame, scale) * weight


def check_pass(cfg: AccumConfig, weight: int, scale) -> None:
    if not 1 <= int(weight) <= MAX_PASS_WEIGHT:
        raise AccumConfigError(f"pass weight {weight}: allowed 1..{MAX_PASS_WEIGHT}")
    if scale == SCALE_15:
        if not cfg.ogss15:
            raise AccumConfigError(
                "downsample scale 1.5: this accumulator was built without ogss15"
            )
        if weight != 1:
            raise AccumConfigError(f"pass weight {weight}: 1.5x1.5 passes take weight 1 only")
        return
    if scale != int(scale) or not 1 <= int(scale) <= cfg.max_scale:
        raise AccumConfigError(
            f"downsample scale {scale}: this accumulator takes 1..{cfg.max_scale}"
        )


def check_resolve(cfg: AccumConfig, divisor: int, fmt: str) -> None:
    if not 1 <= int(divisor) <= cfg.max_weight:
        raise AccumConfigError(
            f"resolve divisor {divisor}: allowed 1..{cfg.max_weight} (max_weight); "
            "accumulate at least one pass first"
        )
    if fmt not in FORMATS:
        raise AccumConfigError(f"resolve format {fmt!r}: allowed {', '.join(FORMATS)}")


def check_sequence(cfg: AccumConfig, passes: int, weight: int = 1, scale: int = 1) -> None:
    """Refuse ``passes`` passes of ``weight`` at ``scale`` that would overflow the channels."""
    check_pass(cfg, weight, scale)
    total = passes * weight * scale_weight(scale)
    if passes < 1 or total > cfg.max_weight:
        raise AccumConfigError(
            f"{passes} passes of weight {weight} at scale {scale} need total weight {total}; "
            f"the accumulator holds 1..{cfg.max_weight} ({cfg.channel_bits}-bit channels)"
        )


# ======================================================================================
# The accumulation unit of the accelerator top (hdl/accum_unit.py): passes through memory
# ======================================================================================
#
# The unit reads each pass from the colour buffer the pixel engine wrote (RGB888, one word
# per pixel, 0x00RRGGBB at src_base + y*src_stride + x), adds it into the accumulation
# buffer (dense, raster order, at accum_base), and resolves into a colour buffer at
# dst_base (RGB888 words 0x00RRGGBB written with byte mask 0b0111, or RGB565 two pixels
# per word, pixel i = y*dst_stride + x in half i & 1 of word dst_base + (i >> 1)), all in
# one memory of 32-bit words. The functions below perform each command on a memory image
# (a 1-D np.uint32 array) exactly as the RTL does: the same final image, bit for bit.

#: largest max_weight of an AccumUnit: 21-bit channels, two 32-bit words a pixel
UNIT_MAX_WEIGHT = ((1 << 21) - 1) // 255  # 8224
#: the unit's runtime limits (register widths in hdl.accum_unit.unit_config_layout)
UNIT_MAX_SIZE = 2048
UNIT_SRC_STRIDE_BITS = 14
UNIT_DST_STRIDE_BITS = 12
UNIT_SCALE_BITS = 3
UNIT_WORD_BITS = 32


@dataclass(frozen=True)
class AccumUnitParams:
    """Elaboration parameters of an :class:`hdl.accum_unit.AccumUnit`.

    ``addr_bits``: word address width of the memory port (32-bit words);
    ``max_weight``: largest total weight (sum of ``weight * scale**2`` since the last
    CLEAR/LOAD), 1..8224; the channel sums are ``C = bits(255*max_weight)`` bits, one 32-bit
    word per pixel when ``3*C <= 32`` (max_weight <= 4), else two (low word first);
    ``max_scale``: largest downsample factor k, 1..4; ``outstanding``: reads in flight, a
    power of two 2..64.
    """

    addr_bits: int = 24
    max_weight: int = 16
    max_scale: int = 2
    outstanding: int = 16

    def __post_init__(self):
        if not isinstance(self.addr_bits, int | np.integer) or not 4 <= self.addr_bits <= 32:
            raise AccumConfigError(f"accum unit addr_bits {self.addr_bits!r}: allowed 4..32")
        if not isinstance(self.max_weight, int | np.integer) or not (
            1 <= self.max_weight <= UNIT_MAX_WEIGHT
        ):
            raise AccumConfigError(
                f"accum unit max_weight {self.max_weight!r}: allowed 1..{UNIT_MAX_WEIGHT} "
                "(21-bit channel sums in two 32-bit words)"
            )
        if not isinstance(self.max_scale, int | np.integer) or not (
            1 <= self.max_scale <= MAX_SCALE_LIMIT
        ):
            raise AccumConfigError(
                f"accum unit max_scale {self.max_scale!r}: allowed 1..{MAX_SCALE_LIMIT}"
            )
        if self.outstanding not in (2, 4, 8, 16, 32, 64):
            raise AccumConfigError(
                f"accum unit outstanding {self.outstanding!r}: allowed 2, 4, 8, 16, 32 or 64"
            )

    @property
    def channel_bits(self) -> int:
        return bits_needed(255 * self.max_weight)

    @property
    def words_per_pixel(self) -> int:
        """1 when the three channel sums fit one 32-bit word, else 2."""
        return 1 if 3 * self.channel_bits <= UNIT_WORD_BITS else 2

    @property
    def divisor_bits(self) -> int:
        return bits_needed(self.max_weight)

    @property
    def max_pass_weight(self) -> int:
        return min(MAX_PASS_WEIGHT, self.max_weight)

    @property
    def weight_bits(self) -> int:
        return bits_needed(self.max_pass_weight)

    @property
    def box_bits(self) -> int:
        """Bits of one channel's k x k box sum."""
        return bits_needed(255 * self.max_scale * self.max_scale)

    @property
    def mult_bits(self) -> int:
        return bits_needed(int(division_table(self.max_weight)[0].max()))

    @property
    def shift_bits(self) -> int:
        return bits_needed(int(division_table(self.max_weight)[1].max()))


@dataclass(frozen=True)
class AccumRegs:
    """The unit's runtime registers (its ``cfg`` port), sampled when a command is accepted.

    ``src_base``/``src_stride``: the pass's colour buffer (RGB888 words; ``scale*width`` x
    ``scale*height`` pixels, ``src_stride`` pixels a row); ``scale``: k x k box downsample,
    1..max_scale; ``accum_base``: the accumulation buffer (``words_per_pixel * width *
    height`` words, raster order); ``dst_base``/``dst_stride``: the resolved colour buffer;
    ``width`` x ``height``: output pixels, 1..2048 each; ``packed``: 1 makes a two-word
    build (max_weight > 4) keep one word a pixel with 10-bit channels (``R | G << 10 | B <<
    20``, the one-word build's format) for a total weight up to 4: a third fewer memory
    accesses per ACCUMULATE (:func:`effective_params`); one-word builds ignore it.
    """

    width: int
    height: int
    src_base: int = 0
    src_stride: int = 0  #: 0: scale * width
    scale: int = 1
    accum_base: int = 0
    dst_base: int = 0
    dst_stride: int = 0  #: 0: width
    packed: int = 0  #: 1: one word a pixel (10-bit channels) in a two-word build

    def __post_init__(self):
        if not self.src_stride:
            object.__setattr__(self, "src_stride", int(self.scale) * int(self.width))
        if not self.dst_stride:
            object.__setattr__(self, "dst_stride", int(self.width))

    def fields(self) -> dict[str, int]:
        return {
            "src_base": int(self.src_base),
            "src_stride": int(self.src_stride),
            "scale": int(self.scale),
            "accum_base": int(self.accum_base),
            "dst_base": int(self.dst_base),
            "dst_stride": int(self.dst_stride),
            "width": int(self.width),
            "height": int(self.height),
            "packed": int(bool(self.packed)),
        }

    # address ranges [lo, hi) of the three buffers
    def src_range(self) -> tuple[int, int]:
        k = int(self.scale)
        last_row = (k * self.height - 1) * self.src_stride
        return self.src_base, self.src_base + last_row + k * self.width

    def accum_range(self, params: AccumUnitParams) -> tuple[int, int]:
        wpp = effective_params(params, self).words_per_pixel
        return self.accum_base, self.accum_base + wpp * self.width * self.height

    def dst_range(self, rgb565: bool) -> tuple[int, int]:
        last = (self.height - 1) * self.dst_stride + self.width  # pixels up to the last + 1
        if rgb565:
            return self.dst_base, self.dst_base + (last + 1) // 2
        return self.dst_base, self.dst_base + last


#: the max_weight whose channels a packed (one-word) pixel has: 3 x 10 bits
PACKED_MAX_WEIGHT = 4


def effective_params(params: AccumUnitParams, regs: AccumRegs) -> AccumUnitParams:
    """The parameters a command runs with: a two-word build with ``regs.packed`` set
    stores pixels as a ``max_weight`` 4 build does (one word, 10-bit channels), so its
    total weight is limited to 4; otherwise ``params``."""
    if regs.packed and params.words_per_pixel == 2:
        return replace(params, max_weight=PACKED_MAX_WEIGHT)
    return params


def check_unit_regs(params: AccumUnitParams, regs: AccumRegs, memory_words: int | None = None):
    """Refuse registers the unit cannot run with, naming the field, value and allowed range.

    Checks every field's range, that each buffer lies inside the address space (and
    ``memory_words`` when given), and that the accumulation buffer overlaps neither the
    source nor the destination buffer (the unit would read its own writes). The
    destination buffer may overlap the source (resolving into a pass's colour buffer).
    """
    limit = 1 << params.addr_bits
    addr_max = limit - 1
    ranges = {
        "width": (1, UNIT_MAX_SIZE),
        "height": (1, UNIT_MAX_SIZE),
        "scale": (1, params.max_scale),
        "src_base": (0, addr_max),
        "accum_base": (0, addr_max),
        "dst_base": (0, addr_max),
        "src_stride": (int(regs.scale) * int(regs.width), (1 << UNIT_SRC_STRIDE_BITS) - 1),
        "dst_stride": (int(regs.width), (1 << UNIT_DST_STRIDE_BITS) - 1),
        "packed": (0, 1),
    }
    for name, (lo, hi) in ranges.items():
        v = getattr(regs, name)
        if not isinstance(v, int | np.integer) or not lo <= v <= hi:
            extra = ""
            if name in ("src_stride", "dst_stride"):
                extra = " (at least the row's pixels, scale*width for the source)"
            raise AccumConfigError(f"accum unit register {name}={v!r}: allowed {lo}..{hi}{extra}")
    end = min(limit, memory_words) if memory_words is not None else limit
    bufs = {
        "source": regs.src_range(),
        "accumulation": regs.accum_range(params),
        "destination (RGB888)": regs.dst_range(False),
    }
    for what, (lo, hi) in bufs.items():
        if hi > end:
            raise AccumConfigError(
                f"accum unit: the {what} buffer spans words {lo}..{hi - 1}; the memory holds "
                f"words 0..{end - 1}"
            )
    a_lo, a_hi = bufs["accumulation"]
    for what in ("source", "destination (RGB888)"):
        lo, hi = bufs[what]
        if lo < a_hi and a_lo < hi:
            raise AccumConfigError(
                f"accum unit: the accumulation buffer (words {a_lo}..{a_hi - 1}) overlaps the "
                f"{what} buffer (words {lo}..{hi - 1})"
            )
    return regs


@dataclass(frozen=True)
class AccumCommand:
    """One command of the unit's ``cmd`` stream (:func:`hdl.accum_unit.unit_command_layout`)."""

    op: int
    weight: int = 1  #: LOAD/ACCUMULATE: 1..min(255, max_weight)
    divisor: int = 1  #: RESOLVE: 1..max_weight
    rgb565: bool = False  #: RESOLVE: RGB565 output (else RGB888)
    dither: bool = False  #: RESOLVE, RGB565: Voodoo 4x4 ordered dither

    def fields(self) -> dict[str, int]:
        return {
            "op": int(self.op),
            "weight": int(self.weight),
            "divisor": int(self.divisor),
            "rgb565": int(bool(self.rgb565)),
            "dither": int(bool(self.dither)),
        }


def check_unit_commands(
    params: AccumUnitParams, regs: AccumRegs, commands, weight_so_far: int = 0
) -> int:
    """Walk ``commands`` as the driver will emit them and refuse any the unit cannot run:
    a weight outside 1..min(255, max_weight), a pass that brings the total weight since the
    last CLEAR/LOAD above max_weight (the channels would overflow), a divisor outside
    1..max_weight, an unknown op. Returns the total weight after the last command."""
    params = effective_params(params, regs)
    total = int(weight_so_far)
    k2 = int(regs.scale) ** 2
    for n, c in enumerate(commands):
        where = f"command {n} ({OP_NAMES.get(c.op, c.op)})"
        if c.op == OP_CLEAR:
            total = 0
        elif c.op in (OP_LOAD, OP_ACCUMULATE):
            if not isinstance(c.weight, int | np.integer) or not (
                1 <= c.weight <= params.max_pass_weight
            ):
                raise AccumConfigError(
                    f"accum unit {where}: weight {c.weight!r}: allowed 1..{params.max_pass_weight}"
                )
            total = (0 if c.op == OP_LOAD else total) + int(c.weight) * k2
            if total > params.max_weight:
                raise AccumConfigError(
                    f"accum unit {where}: the total weight reaches {total} (weight {c.weight} x "
                    f"scale {regs.scale}^2 per pass); allowed 1..{params.max_weight} "
                    f"(max_weight: {params.channel_bits}-bit channel sums)"
                )
        elif c.op == OP_RESOLVE:
            if not isinstance(c.divisor, int | np.integer) or not (
                1 <= c.divisor <= params.max_weight
            ):
                raise AccumConfigError(
                    f"accum unit {where}: divisor {c.divisor!r}: allowed 1..{params.max_weight}"
                )
        else:
            raise AccumConfigError(f"accum unit {where}: op {c.op!r}: allowed 0..3")
    return total


def check_unit_passes(params: AccumUnitParams, passes: int, weight: int = 1, scale: int = 1):
    """Refuse ``passes`` passes of ``weight`` at ``scale`` before any command is emitted:
    the pass count (and weight) must keep the total ``passes * weight * scale**2`` within
    1..max_weight; names the values and the allowed range."""
    if not 1 <= int(scale) <= params.max_scale:
        raise AccumConfigError(f"accum unit scale {scale}: allowed 1..{params.max_scale}")
    if not 1 <= int(weight) <= params.max_pass_weight:
        raise AccumConfigError(f"accum unit weight {weight}: allowed 1..{params.max_pass_weight}")
    per = int(weight) * int(scale) ** 2
    most = params.max_weight // per
    if not 1 <= int(passes) <= most:
        raise AccumConfigError(
            f"accum unit: {passes} passes of weight {weight} at scale {scale}: allowed 1..{most} "
            f"(max_weight {params.max_weight}; {params.channel_bits}-bit channel sums)"
        )


OP_NAMES = {OP_CLEAR: "CLEAR", OP_LOAD: "LOAD", OP_ACCUMULATE: "ACCUMULATE", OP_RESOLVE: "RESOLVE"}


def _unit_memory(memory) -> np.ndarray:
    if not isinstance(memory, np.ndarray) or memory.dtype != np.uint32 or memory.ndim != 1:
        raise AccumConfigError("accum unit memory image must be a 1-D numpy uint32 array")
    return memory


def _accum_index(params: AccumUnitParams, regs: AccumRegs) -> np.ndarray:
    """Word index of each pixel's (first) accumulation word, (H, W)."""
    params = effective_params(params, regs)
    n = regs.width * regs.height
    return (regs.accum_base + params.words_per_pixel * np.arange(n)).reshape(
        regs.height, regs.width
    )


def unit_read_sums(memory, params: AccumUnitParams, regs: AccumRegs) -> np.ndarray:
    """The accumulation buffer's channel sums, (H, W, 3) int64 (unused high bits ignored)."""
    mem = _unit_memory(memory)
    params = effective_params(params, regs)
    c = params.channel_bits
    idx = _accum_index(params, regs)
    v = mem[idx].astype(np.uint64)
    if params.words_per_pixel == 2:
        v = v | (mem[idx + 1].astype(np.uint64) << np.uint64(32))
    mask = np.uint64((1 << c) - 1)
    return np.stack([(v >> np.uint64(k * c)) & mask for k in range(3)], axis=-1).astype(np.int64)


def unit_write_sums(memory, params: AccumUnitParams, regs: AccumRegs, sums) -> None:
    """Write (H, W, 3) channel sums (wrapped to C bits, as the RTL's registers) in place."""
    mem = _unit_memory(memory)
    params = effective_params(params, regs)
    c = params.channel_bits
    s = np.asarray(sums, dtype=np.int64) & ((1 << c) - 1)
    s = s.astype(np.uint64)
    v = s[..., 0] | (s[..., 1] << np.uint64(c)) | (s[..., 2] << np.uint64(2 * c))
    idx = _accum_index(params, regs)
    mem[idx] = (v & np.uint64(0xFFFFFFFF)).astype(np.uint32)
    if params.words_per_pixel == 2:
        mem[idx + 1] = (v >> np.uint64(32)).astype(np.uint32)


def unit_read_source(memory, regs: AccumRegs) -> np.ndarray:
    """The pass's colour buffer as (k*H, k*W, 3) uint8 RGB (words 0x00RRGGBB)."""
    mem = _unit_memory(memory)
    k = int(regs.scale)
    idx = regs.src_base + (
        np.arange(k * regs.height)[:, None] * regs.src_stride + np.arange(k * regs.width)[None, :]
    )
    w = mem[idx].astype(np.int64)
    return np.stack([(w >> 16) & 255, (w >> 8) & 255, w & 255], axis=-1).astype(np.uint8)


def unit_clear(memory, params: AccumUnitParams, regs: AccumRegs) -> None:
    """CLEAR: every accumulation word := 0."""
    mem = _unit_memory(memory)
    lo, hi = regs.accum_range(params)
    mem[lo:hi] = 0


def unit_load(memory, params: AccumUnitParams, regs: AccumRegs, weight: int) -> None:
    """LOAD: sums := weight * box_sum(source) (no read of the old sums)."""
    box = box_sum(unit_read_source(memory, regs), int(regs.scale))
    unit_write_sums(memory, params, regs, box * int(weight))


def unit_accumulate(memory, params: AccumUnitParams, regs: AccumRegs, weight: int) -> None:
    """ACCUMULATE: sums += weight * box_sum(source), wrapping at C bits like the RTL (the
    driver's :func:`check_unit_commands` keeps real sequences from getting there)."""
    box = box_sum(unit_read_source(memory, regs), int(regs.scale))
    old = unit_read_sums(memory, params, regs)
    unit_write_sums(memory, params, regs, old + box * int(weight))


def unit_resolve_pixels(
    memory, params: AccumUnitParams, regs: AccumRegs, divisor: int, rgb565: bool, dither: bool
) -> np.ndarray:
    """The resolved pixels, (H, W, 3) uint8: RGB888, or RGB565 channels (R, B 0..31, G
    0..63), the AccumBlender arithmetic (:func:`divide_round`, :func:`rgb565_from_rgb888`)."""
    q = divide_round(unit_read_sums(memory, params, regs), int(divisor)).astype(np.uint8)
    return rgb565_from_rgb888(q, dither) if rgb565 else q


def unit_resolve(
    memory,
    params: AccumUnitParams,
    regs: AccumRegs,
    divisor: int,
    rgb565: bool = False,
    dither: bool = False,
) -> None:
    """RESOLVE into the destination colour buffer: RGB888 words ``0x00RRGGBB`` written with
    byte mask 0b0111 (byte 3 kept), or RGB565 ``R<<11 | G<<5 | B`` in half ``i & 1`` of
    word ``dst_base + (i >> 1)``, ``i = y*dst_stride + x`` (the other half kept)."""
    mem = _unit_memory(memory)
    px = unit_resolve_pixels(mem, params, regs, divisor, rgb565, dither).astype(np.uint32)
    i = np.arange(regs.height)[:, None] * regs.dst_stride + np.arange(regs.width)[None, :]
    if rgb565:
        v = (px[..., 0] << 11) | (px[..., 1] << 5) | px[..., 2]
        half = mem.view(np.uint16)  # little-endian: half 0 is a word's low 16 bits
        half[2 * regs.dst_base + i] = v.astype(np.uint16)
    else:
        v = (px[..., 0] << 16) | (px[..., 1] << 8) | px[..., 2]
        idx = regs.dst_base + i
        mem[idx] = (mem[idx] & np.uint32(0xFF000000)) | v


def unit_run(memory, params: AccumUnitParams, regs: AccumRegs, commands) -> np.ndarray:
    """Perform ``commands`` (:class:`AccumCommand`) in order on ``memory`` in place; returns it."""
    mem = _unit_memory(memory)
    for c in commands:
        if c.op == OP_CLEAR:
            unit_clear(mem, params, regs)
        elif c.op == OP_LOAD:
            unit_load(mem, params, regs, c.weight)
        elif c.op == OP_ACCUMULATE:
            unit_accumulate(mem, params, regs, c.weight)
        elif c.op == OP_RESOLVE:
            unit_resolve(mem, params, regs, c.divisor, c.rgb565, c.dither)
        else:
            raise AccumConfigError(f"accum unit: op {c.op!r}: allowed 0..3")
    return mem
