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

from dataclasses import dataclass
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
