"""Bit-exact integer model of the bump/lighting unit (:class:`hdl.lighting.LightingUnit`).

Per fragment: a tangent-space normal (a DOT3 normal-map texel, or four height-map texels
and a bump strength), K interpolated light vectors ``L_k`` and the view vector ``V``, all
in the tangent frame; out comes, per RGB channel,
``rA*Iamb + sum_k [rd*IL_k*max(0, N.L_k) + rs*IL_k*max(0, X_k)^h]`` saturated to 8 bits,
with ``X`` = R.V (``phong``), N.H (``blinn``) or V.L (``seed``), exactly as
:func:`model.lighting.phong_terms` defines them (specular not gated by N.L; a zero L or V
contributes no specular).

Every function here is vectorized NumPy on int64 raw values and is what the RTL computes,
stage by stage, bit for bit. Formats (``signed I.F``: I integer bits with the sign, F
fraction bits; raw integer ``v`` means ``v / 2**F``):

=====================  ====================  ==============================================
quantity               format                notes
=====================  ====================  ==============================================
normal-map texel       unsigned 8 (x3)       expanded ``(2x - 255)/255`` correctly rounded
expanded texel         signed 2.16           ``((2x-255)*65793 + 128) >> 8``, +-65536 at 0/255
height texels          unsigned 8 (x4)       height ``h8/255``; left, right, up, down
bump strength          unsigned 8.8          ``s`` of ``normalize(-s*dh/dx, -s*dh/dy, 1)``
interpolated L_k, V    signed 2.16           any length in (0, 2) per component; 0 = none
unit vectors           signed 1.17           clamped to +-(2**17 - 1)
dot products, X        signed 1.17           clamped to +-(2**17 - 1)
max(0, N.L), X^h       unsigned 0.17 / 1.17  ``X^h`` is 1.0 (2**17) only for h = 0
rA, rd, rs             unsigned 1.12         [0, 2)
IL_k, Iamb             unsigned 2.12         [0, 4)
rA*Iamb, rd*IL, rs*IL  unsigned 3.15         rounded products (computed once per draw)
terms, sums            unsigned .24          products rounded to 24 fraction bits
colour                 unsigned 8            ``min(255, (acc*255 + 2**23) >> 24)``
shininess h            unsigned 8            1..255 (0 allowed: X^0 = 1)
=====================  ====================  ==============================================

Renormalization (:func:`renormalize`): squared length (36 bits), an even normalizing
shift ``2k`` (k = 0..17) so the mantissa ``t`` is in [1/4, 1), ``rsqrt(t)/2`` by a
1024-entry table (top 10 bits) and linear interpolation (the next 14 bits), then
``u = v * g * 2**(k-1)``. Every multiply has operands of at most 18 bits (signed
with signed, unsigned with unsigned; an unsigned operand against a signed one has at
most 17 bits), so each maps onto one ECP5 MULT18X18D.

The power ``X^h`` is ``2**-(h * -log2 X)`` (:func:`power`): log2 and exp2 by 1024-entry
tables with linear interpolation, the product ``h * -log2 X`` exact; 4 multipliers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import ConfigError
from .fixed import FixedFormat, FixedRangeError

SPECULAR_MODELS = ("phong", "blinn", "seed")
NORMAL_SOURCES = ("map", "height")
MAX_LIGHTS = 4

#: interpolated vectors as the iterator delivers them
VEC_IN = FixedFormat(2, 16, signed=True)
#: unit vectors and dot products
UNIT = FixedFormat(1, 17, signed=True)
UNIT_FRAC = 17
UNIT_MAX = (1 << UNIT_FRAC) - 1
ONE = 1 << UNIT_FRAC
#: material reflectances rA, rd, rs
MATERIAL = FixedFormat(1, 12)
#: light colours IL_k and the ambient intensity Iamb
LIGHT = FixedFormat(2, 12)
#: per-draw coefficient products
COEF = FixedFormat(3, 15)
#: bump strength
STRENGTH = FixedFormat(8, 8)
TERM_FRAC = 24
SHININESS_RANGE = (1, 255)

RSQRT_INDEX_BITS = 10
#: bits of t below the index that interpolate, and fraction bits of the rsqrt table
RSQRT_INTERP_BITS = 14
RSQRT_FRAC = 22
#: the power's log2 / exp2 tables: index bits, fraction bits of log2 and of 2**-f
POW_INDEX_BITS = 10
LOG_FRAC = 22
EXP_FRAC = 23
#: z of the unnormalized height-map normal: 2 * 255 (central difference over 2 texels of
#: heights in 1/255 units) times the strength scale 2**8
HEIGHT_NZ = 2 * 255 * (1 << STRENGTH.frac_bits)


class LightingConfigError(ConfigError):
    """A lighting unit parameter or register value is outside its documented range."""


def check_params(n_lights: int, specular: str, normal_source: str) -> None:
    """Validate the elaboration parameters shared by the model and the RTL."""
    if not isinstance(n_lights, int) or not 1 <= n_lights <= MAX_LIGHTS:
        raise LightingConfigError(f"n_lights={n_lights!r} outside 1..{MAX_LIGHTS}")
    if specular not in SPECULAR_MODELS:
        raise LightingConfigError(
            f"specular model {specular!r} unknown; allowed: {', '.join(SPECULAR_MODELS)}"
        )
    if normal_source not in NORMAL_SOURCES:
        raise LightingConfigError(
            f"normal_source {normal_source!r} unknown; allowed: {', '.join(NORMAL_SOURCES)}"
        )


# ---------------------------------------------------------------------------------------
# configuration registers


@dataclass
class LightingConfig:
    """The unit's configuration registers, as raw integers.

    ``ambient`` (3,) and ``light_rgb`` (K, 3) unsigned 2.12; ``mat_ambient``,
    ``mat_diffuse``, ``mat_specular`` (3,) unsigned 1.12; ``shininess`` 1..255;
    ``strength`` unsigned 8.8 (height-map normals only).
    """

    ambient: np.ndarray
    light_rgb: np.ndarray
    mat_ambient: np.ndarray
    mat_diffuse: np.ndarray
    mat_specular: np.ndarray
    shininess: int
    strength: int = 0

    def __post_init__(self):
        self.ambient = _check_raw(self.ambient, LIGHT, "ambient", (3,))
        self.light_rgb = _check_raw(self.light_rgb, LIGHT, "light_rgb", None)
        if self.light_rgb.ndim != 2 or self.light_rgb.shape[1] != 3:
            raise LightingConfigError(f"light_rgb must be (K, 3), got {self.light_rgb.shape}")
        check_params(int(self.light_rgb.shape[0]), "phong", "map")
        for name in ("mat_ambient", "mat_diffuse", "mat_specular"):
            setattr(self, name, _check_raw(getattr(self, name), MATERIAL, name, (3,)))
        lo, hi = SHININESS_RANGE
        if int(self.shininess) != self.shininess or not lo <= self.shininess <= hi:
            raise LightingConfigError(f"shininess {self.shininess!r} outside {lo}..{hi}")
        self.shininess = int(self.shininess)
        self.strength = int(_check_raw(self.strength, STRENGTH, "strength", ()))

    @property
    def n_lights(self) -> int:
        return int(self.light_rgb.shape[0])

    @classmethod
    def from_float(
        cls, *, ambient, light_rgb, mat_ambient, mat_diffuse, mat_specular, shininess, strength=0.0
    ) -> LightingConfig:
        """Quantize real values (round to nearest); out-of-range values raise."""

        def q(value, fmt, what):
            arr = np.asarray(value, dtype=np.float64)
            try:
                return fmt.to_raw(arr, what)
            except FixedRangeError as exc:
                raise LightingConfigError(str(exc)) from None

        h = float(shininess)
        if h != round(h):
            raise LightingConfigError(
                f"shininess {shininess!r}: the unit takes an integer exponent 1..255"
            )
        return cls(
            ambient=q(np.broadcast_to(ambient, (3,)), LIGHT, "ambient"),
            light_rgb=q(np.asarray(light_rgb, dtype=np.float64).reshape(-1, 3), LIGHT, "light_rgb"),
            mat_ambient=q(np.broadcast_to(mat_ambient, (3,)), MATERIAL, "mat_ambient"),
            mat_diffuse=q(np.broadcast_to(mat_diffuse, (3,)), MATERIAL, "mat_diffuse"),
            mat_specular=q(np.broadcast_to(mat_specular, (3,)), MATERIAL, "mat_specular"),
            shininess=int(round(h)),
            strength=int(q(strength, STRENGTH, "strength")),
        )

    def to_float(self) -> dict:
        """The real values the registers hold (what a float reference should use)."""
        return {
            "ambient": LIGHT.to_real(self.ambient),
            "light_rgb": LIGHT.to_real(self.light_rgb),
            "mat_ambient": MATERIAL.to_real(self.mat_ambient),
            "mat_diffuse": MATERIAL.to_real(self.mat_diffuse),
            "mat_specular": MATERIAL.to_real(self.mat_specular),
            "shininess": float(self.shininess),
            "strength": float(STRENGTH.to_real(self.strength)),
        }


def _check_raw(value, fmt: FixedFormat, what: str, shape):
    arr = np.asarray(value)
    if not np.issubdtype(arr.dtype, np.integer):
        if not np.all(np.isfinite(arr)) or np.any(arr != np.round(arr)):
            raise LightingConfigError(f"{what}: raw register values must be integers")
    arr = arr.astype(np.int64)
    if shape is not None and arr.shape != shape:
        raise LightingConfigError(f"{what}: shape {arr.shape}, expected {shape}")
    try:
        fmt.check(arr, what)
    except FixedRangeError as exc:
        raise LightingConfigError(str(exc)) from None
    return arr


def coefficients(cfg: LightingConfig) -> dict:
    """The per-draw products rA*Iamb (3,), rd*IL_k and rs*IL_k (K, 3), unsigned 3.15."""
    shift = MATERIAL.frac_bits + LIGHT.frac_bits - COEF.frac_bits  # 9

    def rnd(p):
        return (p + (1 << (shift - 1))) >> shift

    return {
        "ka": rnd(cfg.mat_ambient * cfg.ambient),
        "kd": rnd(cfg.mat_diffuse[None, :] * cfg.light_rgb),
        "ks": rnd(cfg.mat_specular[None, :] * cfg.light_rgb),
    }


# ---------------------------------------------------------------------------------------
# normals


def expand_texel(texel) -> np.ndarray:
    """DOT3 expansion of unsigned 8-bit channels to signed 2.16: ``(2x - 255)/255``
    correctly rounded (the constant multiply by 65793/256 = 2**16/255 + 1.5e-5 gives the
    nearest raw value for every x; there are no ties). 127 -> -257, 128 -> +257: the
    expansion has no zero, as on the hardware."""
    x = np.asarray(texel, dtype=np.int64)
    if np.any((x < 0) | (x > 255)):
        raise FixedRangeError("normal-map texel: values must be unsigned 8-bit (0..255)")
    d = 2 * x - 255
    return (d * 65793 + 128) >> 8


def bit_length(x) -> np.ndarray:
    """Bits needed for each non-negative integer (0 for 0), exact below 2**53."""
    x = np.asarray(x, dtype=np.int64)
    _, e = np.frexp(x.astype(np.float64))
    return np.where(x > 0, e, 0).astype(np.int64)


def height_normal(h_left, h_right, h_up, h_down, strength: int) -> np.ndarray:
    """The unnormalized tangent-space normal (n, 3) signed 2.16 of four height texels.

    ``(-S*(hr - hl), -S*(hd - hu), 2*255*256)`` with S the raw unsigned 8.8 strength is
    ``(-s*dh/dx, -s*dh/dy, 1)`` scaled by 2*255*256 (heights h8/255, central
    differences). Block floating point: all three are shifted right by the same
    ``m = bit_length(max |c|) - 16`` (1..8) with rounding, so the largest lands in
    [2**15, 2**16]; the direction keeps 16 significant bits.
    """
    hl, hr, hu, hd = (np.asarray(v, dtype=np.int64) for v in (h_left, h_right, h_up, h_down))
    for name, v in (("h_left", hl), ("h_right", hr), ("h_up", hu), ("h_down", hd)):
        if np.any((v < 0) | (v > 255)):
            raise FixedRangeError(f"height texel {name}: values must be unsigned 8-bit")
    s = int(strength)
    nx = -(hr - hl) * s
    ny = -(hd - hu) * s
    nz = np.full_like(nx, HEIGHT_NZ)
    mag = np.abs(nx) | np.abs(ny) | nz
    m = np.maximum(bit_length(mag) - 16, 0)  # >= 1: nz alone has 17 bits
    m1 = m - 1

    def rshift(c):
        return ((c >> m1) + 1) >> 1  # round(c / 2**m), ties up

    return np.stack([rshift(nx), rshift(ny), rshift(nz)], axis=-1)


def rsqrt_table() -> tuple[np.ndarray, np.ndarray]:
    """``g(t) - 1/2`` with ``g = rsqrt(t)/2``, t in [1/4, 1), at the 1024 bins of t's top
    10 bits, unsigned 0.22: (``base``, ``step``) of the linear interpolation
    ``base - step * r / 2**14`` (``step`` = the drop to the next bin's start). g is
    convex, so the chord lies above it; ``base`` is lowered by half the chord's largest
    excess (at the bin centre). Entries below 256 (t < 1/4) are never used by a non-zero
    vector and are 0, which makes a zero vector come out as zero."""
    n = 1 << RSQRT_INDEX_BITS
    i = np.arange(n // 4, n + 1, dtype=np.float64)
    g = 0.5 / np.sqrt(i / n) - 0.5
    excess = (g[:-1] + g[1:]) / 2 - (0.5 / np.sqrt((i[:-1] + 0.5) / n) - 0.5)
    base = np.zeros(n, np.int64)
    step = np.zeros(n, np.int64)
    base[n // 4 :] = np.floor((g[:-1] - excess / 2) * (1 << RSQRT_FRAC) + 0.5)
    step[n // 4 :] = np.floor((g[:-1] - g[1:]) * (1 << RSQRT_FRAC) + 0.5)
    return base, step


_RSQRT = rsqrt_table()


def renorm_shift(s) -> np.ndarray:
    """The normalizing half-shift k (0..17): ``s << 2k`` in [2**34, 2**36)."""
    return np.minimum(17, (36 - bit_length(s)) // 2)


def renormalize(v, detail: bool = False):
    """Unit vectors signed 1.17 from vectors signed 2.16 (..., 3); zero stays zero.

    ``s = |v|^2`` (36 bits), ``t = s * 4**k / 2**36`` in [1/4, 1); ``g - 1/2`` with
    ``g = rsqrt(t)/2`` by table (top 10 bits of t) and linear interpolation (the next 14
    bits), rounded to unsigned 0.18 (17 bits); the scale multiply uses ``g - 1/2`` and
    adds ``v/2`` exactly, which buys one bit of ``g``; ``u = v * g * 2**(k-1)``.
    """
    v = np.asarray(v, dtype=np.int64)
    s = np.sum(v * v, axis=-1)  # unsigned 4.32, < 3 * 2**34
    k = renorm_shift(s)
    sn = s << (2 * k)  # in [2**34, 2**36) unless s == 0
    idx = sn >> (36 - RSQRT_INDEX_BITS)
    r = (sn >> (36 - RSQRT_INDEX_BITS - RSQRT_INTERP_BITS)) & ((1 << RSQRT_INTERP_BITS) - 1)
    base, step = _RSQRT
    gq = base[idx] - ((step[idx] * r + (1 << (RSQRT_INTERP_BITS - 1))) >> RSQRT_INTERP_BITS)
    sh = RSQRT_FRAC - 18
    gm = np.clip((gq + (1 << (sh - 1))) >> sh, 0, UNIT_MAX)  # g - 1/2, 0.18
    p = (v << 17) + v * gm[..., None]  # v*g at 34 fraction bits
    u = np.clip(((p << k[..., None]) + (1 << 17)) >> 18, -UNIT_MAX, UNIT_MAX)
    if detail:
        return u, {"s": s, "k": k, "idx": idx, "r": r, "gm": gm}
    return u


def dot(a, b) -> np.ndarray:
    """Dot product of signed 1.17 vectors, signed 1.17, clamped to +-(2**17 - 1)."""
    p = np.sum(np.asarray(a, dtype=np.int64) * np.asarray(b, dtype=np.int64), axis=-1)
    return np.clip((p + (1 << 16)) >> 17, -UNIT_MAX, UNIT_MAX)


def half_vector_input(lu, vu) -> np.ndarray:
    """``(L + V)/2`` of two unit vectors (signed 1.17) as a signed 2.16 renorm input."""
    return (np.asarray(lu, dtype=np.int64) + np.asarray(vu, dtype=np.int64) + 1) >> 1


def phong_x(nl, nv, lv) -> np.ndarray:
    """R.V = 2(N.L)(N.V) - L.V, signed 1.17 inputs, clamped to [0, 2**17 - 1]."""
    p = 2 * nl * nv - (lv << 17)
    return np.clip((p + (1 << 16)) >> 17, 0, UNIT_MAX)


def log2_table() -> tuple[np.ndarray, np.ndarray]:
    """``log2(m)`` for m in [1, 2) at the 1024 bins of the top 10 fraction bits, unsigned
    0.22: (``base``, ``step``) of the linear interpolation ``base + step * r / 64``. The
    chord between bin ends lies below the concave log; ``base`` is raised by half its
    largest shortfall (at the bin centre), which halves the worst interpolation error."""
    n = 1 << POW_INDEX_BITS
    i = np.arange(n + 1, dtype=np.float64)
    f = np.log2(1 + i / n)
    sag = np.log2(1 + (i[:-1] + 0.5) / n) - (f[:-1] + f[1:]) / 2
    base = np.floor((f[:-1] + sag / 2) * (1 << LOG_FRAC) + 0.5).astype(np.int64)
    step = np.floor((f[1:] - f[:-1]) * (1 << LOG_FRAC) + 0.5).astype(np.int64)
    return base, step


def exp2_table() -> tuple[np.ndarray, np.ndarray]:
    """``2**-f`` for f in [0, 1) at the 1024 bins of the top 10 bits, unsigned 1.23:
    (``base``, ``step``) of ``base - step * r / 4096`` (``step`` = the drop to the next
    bin's base)."""
    n = 1 << POW_INDEX_BITS
    j = np.arange(n + 1, dtype=np.float64)
    e = np.floor(2.0 ** (-j / n) * (1 << EXP_FRAC) + 0.5).astype(np.int64)
    return e[:-1], e[:-1] - e[1:]


_LOG2 = log2_table()
_EXP2 = exp2_table()


def power(x, h: int, detail: bool = False):
    """``x^h``, x unsigned 0.17, h 0..255, as ``2**-(h * -log2 x)``.

    ``x = (m/2) * 2**-e`` (e leading zeros of 17 bits, m in [1, 2) with 16 fraction
    bits); ``log2 m`` by table and linear interpolation (unsigned 0.22, top 10 bits
    index, 6 bits interpolate); ``L = -log2 x = 1 + e - log2 m`` (unsigned 5.22, exact
    difference); ``y = h * L`` exact (unsigned 13.22: two products, L's top 18 and low
    9 bits); ``2**-frac(y)`` by table and interpolation (unsigned 1.23, 10 + 12 bits),
    shifted right by ``int(y)`` and rounded to 0.17. ``y >= 18`` gives 0 (below half an
    LSB), so does ``x = 0``; ``h = 0`` gives 1.0 (2**17). The result is at most
    2**17 - 1 for h >= 1.
    """
    x = np.asarray(x, dtype=np.int64)
    h = int(h)
    e = UNIT_FRAC - bit_length(x)  # leading zeros, 17 for x = 0
    mant = (x << e) & ((1 << 16) - 1)  # m - 1, 16 fraction bits
    idx, r = mant >> 6, mant & 63
    lb, ls = _LOG2
    lg = lb[idx] + ((ls[idx] * r + 32) >> 6)
    L = ((1 + e) << LOG_FRAC) - lg
    y = h * L
    yi, yf = y >> LOG_FRAC, y & ((1 << LOG_FRAC) - 1)
    j, r2 = yf >> 12, yf & 4095
    eb, es = _EXP2
    E = eb[j] - ((es[j] * r2 + 2048) >> 12)  # 2**-frac(y), unsigned 1.23
    sh = np.minimum(yi, 17)
    res = np.minimum(((E >> (EXP_FRAC - UNIT_FRAC - 1 + sh)) + 1) >> 1, UNIT_MAX)
    res = np.where((yi >= 18) | (x == 0), 0, res)
    if h == 0:
        res = np.full_like(x, ONE)
    if detail:
        return res, {"e": e, "lg": lg, "L": L, "y": y, "E": E}
    return res


def to_colour(acc) -> np.ndarray:
    """Sum at 24 fraction bits -> 8-bit colour, ``min(255, round(acc * 255))``."""
    acc = np.asarray(acc, dtype=np.int64)
    return np.minimum((acc * 255 + (1 << (TERM_FRAC - 1))) >> TERM_FRAC, 255)


# ---------------------------------------------------------------------------------------
# the whole unit


@dataclass
class LightingResult:
    """Outputs and the intermediate terms of :func:`light_fragments` (n = fragments)."""

    color: np.ndarray  #: (n, 3) uint8 saturated total
    diffuse: np.ndarray  #: (n, 3) uint8 saturated rA*Iamb + diffuse sum
    specular: np.ndarray  #: (n, 3) uint8 saturated specular sum
    normal: np.ndarray  #: (n, 3) unit normal, signed 1.17
    ndotl: np.ndarray  #: (n, K) max(0, N.L), unsigned 0.17
    x: np.ndarray  #: (n, K) max(0, X), unsigned 0.17
    spec: np.ndarray  #: (n, K) gated X^h, unsigned 0.17
    acc: np.ndarray  #: (n, 3) total before the colour conversion, 24 fraction bits
    acc_diffuse: np.ndarray  #: (n, 3)
    acc_specular: np.ndarray  #: (n, 3)


def light_fragments(
    cfg: LightingConfig,
    light,
    view,
    *,
    texel=None,
    heights=None,
    specular: str = "phong",
    renormalize_inputs: bool = True,
) -> LightingResult:
    """Light n fragments exactly as :class:`hdl.lighting.LightingUnit` does.

    ``light`` (n, K, 3) and ``view`` (n, 3) raw signed 2.16; the normal from ``texel``
    (n, 3) uint8 (normal-map source) or ``heights`` (n, 4) uint8 = left, right, up,
    down (height source, ``cfg.strength``). ``renormalize_inputs=False`` is a model-only
    what-if: the texel normal, L and V are used as delivered (only rescaled to 1.17),
    to measure what skipping the renormalization costs; H and the height-map normal are
    still normalized (they are not unit vectors at all otherwise).
    """
    check_params(cfg.n_lights, specular, "map" if heights is None else "height")
    L = np.asarray(light, dtype=np.int64)
    V = np.asarray(view, dtype=np.int64)
    if L.ndim == 2:
        L = L[:, None, :]
    n = V.shape[0]
    if V.shape != (n, 3) or L.shape != (n, cfg.n_lights, 3):
        raise LightingConfigError(
            f"light must be (n, {cfg.n_lights}, 3) and view (n, 3), got {L.shape}, {V.shape}"
        )
    VEC_IN.check(L, "light vector")
    VEC_IN.check(V, "view vector")
    if (texel is None) == (heights is None):
        raise LightingConfigError("give exactly one normal source: texel or heights")

    def as_unit(v):
        return np.clip(np.asarray(v, dtype=np.int64) * 2, -UNIT_MAX, UNIT_MAX)

    if texel is not None:
        raw_n = expand_texel(np.asarray(texel).reshape(n, 3))
        N = renormalize(raw_n) if renormalize_inputs else as_unit(raw_n)
    else:
        hts = np.asarray(heights).reshape(n, 4)
        N = renormalize(height_normal(hts[:, 0], hts[:, 1], hts[:, 2], hts[:, 3], cfg.strength))
    Lu = renormalize(L) if renormalize_inputs else as_unit(L)
    Vu = renormalize(V) if renormalize_inputs else as_unit(V)
    nl = dot(N[:, None, :], Lu)
    if specular == "phong":
        nv = dot(N, Vu)[:, None]
        lv = dot(Lu, Vu[:, None, :])
        x = phong_x(nl, nv, lv)
    elif specular == "blinn":
        H = renormalize(half_vector_input(Lu, Vu[:, None, :]))
        x = np.maximum(dot(N[:, None, :], H), 0)
    else:
        x = np.maximum(dot(Vu[:, None, :], Lu), 0)
    live = np.any(L != 0, axis=-1) & np.any(V != 0, axis=-1)[:, None]
    spec = np.where(live, power(x, cfg.shininess), 0)
    ndotl = np.maximum(nl, 0)

    co = coefficients(cfg)
    sh = UNIT_FRAC + COEF.frac_bits - TERM_FRAC  # 8
    t_d = (co["kd"][None, :, :] * ndotl[:, :, None] + (1 << (sh - 1))) >> sh
    t_s = (co["ks"][None, :, :] * spec[:, :, None] + (1 << (sh - 1))) >> sh
    acc_d = (co["ka"][None, :] << (TERM_FRAC - COEF.frac_bits)) + t_d.sum(axis=1)
    acc_s = t_s.sum(axis=1)
    acc = acc_d + acc_s
    return LightingResult(
        color=to_colour(acc).astype(np.uint8),
        diffuse=to_colour(acc_d).astype(np.uint8),
        specular=to_colour(acc_s).astype(np.uint8),
        normal=N,
        ndotl=ndotl,
        x=x,
        spec=spec,
        acc=acc,
        acc_diffuse=acc_d,
        acc_specular=acc_s,
    )
