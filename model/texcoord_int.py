"""Bit-exact integer model of the texture-coordinate unit (:class:`hdl.texcoord.TexCoordUnit`).

Per fragment the rasterizer delivers ``q`` (1/w, per-triangle normalized), ``uq``, ``vq``
(u*q, v*q) and the four screen derivatives ``nux, nvx, nuy, nvy`` (du/dx * q**2, ...). The
unit divides by ``q`` (perspective correction) and computes, per texture unit (TMU), the
mip level of detail from the derivatives and that TMU's level-0 size.

Formats (raw two's-complement integers; ``signed I.F``: I integer bits with the sign):

=================  ===================  ==================================================
quantity           format               notes
=================  ===================  ==================================================
q                  signed 2.38          > 0 (q <= 0 gives u = v = 0, lod 0)
uq, vq             signed 8.32
nux nvx nuy nvy    signed 4.44
u, v (output)      signed 8.24          uq/q, saturated on overflow
lod level, frac    unsigned 4, 8        lod = level + frac/256 in [0, max_level]
=================  ===================  ==================================================

Perspective divide (:func:`reciprocal`, :func:`divide`). ``q = m * 2**-s`` with the
leading-zero count ``s`` of q's 39 magnitude bits (0..38) and ``m = 1 + f`` in [1, 2) (38
fraction bits). ``1/m`` is a piecewise quadratic ``c0 - a1*d + c2*d**2`` over 512
segments (index: the top 9 bits of f, ``d`` the rest; Chebyshev-node fits, c0 re-centred
on the integer error): ``c0`` unsigned 0.34, ``a1`` unsigned 1.25, ``c2`` unsigned 1.16;
the product ``a1*d`` uses d's bits 2**-10..2**-26 exactly (two 17x17 products, a1 split
9 + 17 bits) and bits 2**-27..2**-34 against a1's top 11 bits; ``d**2`` is the square of
the 17-bit part. ``r`` is unsigned 0.34, below 1. Then ``U = (uq << s) >> 8`` (signed 8.24,
floor; overflow when ``uq << s`` leaves 40 bits, i.e. ``s`` exceeds uq's redundant sign
bits) and ``u = round(U * r)`` from four 17-bit partial products. Every multiply has
operands of at most 18 bits (an unsigned one against a signed one at most 17), so each
is one ECP5 MULT18X18D.

Error bound (measured, see tests): ``|r - 1/m| < 2**-31`` and, for every unsaturated
output, ``|u - uq/q| < 2**-22`` (any q > 0, not only 2**-12..1).

Level of detail (:func:`lod`). Each derivative's magnitude (ones' complement: ``|D|``
for D >= 0, ``|D| - 2**-44`` below zero) is normalized by its leading-zero count to a
12-bit mantissa (leading one kept) and an exponent; the four mantissas are squared
(shared by all TMUs). Per TMU the squares of a pair (``W*nux``, ``H*nvx``) are aligned by
``2*(exponent + lw)`` / ``2*(exponent + lh)`` and added; the larger of the two pairs
(rho_x**2, rho_y**2) is taken by comparing (exponent, top mantissa bits) and its log2 is
the exponent plus a 256-entry table of log2 of the mantissa. ``-2*log2(q)`` is
``2*s - 2*log2(m)`` from a 1024-entry table. Tables hold 12 fraction bits;
``lod = log2(rho**2)/2 - 2*log2(q)`` is rounded to 8 fraction bits and clamped to
``[0, max_level]``; zero derivatives (and ``mip = 0``) give 0.
Error bound against the float formula (``model.shading.texture_lod`` with
``du/dx = nux/q**2``, clamped to ``[0, max_level]``): below 1/128 of a level (measured).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .errors import ConfigError
from .fixed import FixedFormat

#: input and output formats of the fragment path
Q_FMT = FixedFormat(2, 38, signed=True)
UQ_FMT = FixedFormat(8, 32, signed=True)
DERIV_FMT = FixedFormat(4, 44, signed=True)
UV_FMT = FixedFormat(8, 24, signed=True)

#: reciprocal: 2**RECIP_SEG_BITS quadratic segments over [1, 2)
RECIP_SEG_BITS = 9
C0_FRAC, A1_FRAC, C2_FRAC = 34, 25, 16
#: the reciprocal r, unsigned 0.34
R_FRAC = 34
#: log2 tables: index bits and fraction bits of the entries
LOG_Q_BITS = 10
LOG_RHO_BITS = 8
LOG_FRAC = 12
#: mantissa bits of a normalized derivative (leading one included)
MANT_BITS = 12
#: log2(rho**2) = key - 88 + log2(mantissa): 88 = 2*44, the squared 4.44 scale (the
#: mantissa's own 2*(MANT_BITS-1) cancels against the sum's leading-one position)
LOD_KEY_BIAS = 2 * DERIV_FMT.frac_bits
#: Y (units 2**-(LOG_FRAC+1)) -> lod in units 2**-8: shift, with the rounding half folded in
LOD_SHIFT = LOG_FRAC + 1 - 8
#: the largest lw / lh (log2 of a level-0 side of 1024)
MAX_LOG_SIZE = 10


class TexCoordConfigError(ConfigError):
    """A texture-coordinate unit parameter or per-TMU configuration value is out of range."""


@dataclass(frozen=True)
class TmuLodConfig:
    """One TMU's LOD registers: ``lw``, ``lh`` = log2 of the level-0 width / height
    (0..10), ``max_level`` the last stored mip level (0..max(lw, lh)), ``mip`` (0: lod 0,
    1: compute the lod)."""

    lw: int = 0
    lh: int = 0
    max_level: int = 0
    mip: int = 1

    def check(self, tmu: int = 0) -> TmuLodConfig:
        for name, lo, hi in (
            ("lw", 0, MAX_LOG_SIZE),
            ("lh", 0, MAX_LOG_SIZE),
            ("mip", 0, 1),
        ):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or not lo <= v <= hi:
                raise TexCoordConfigError(
                    f"texcoord cfg tmu {tmu}: {name}={v!r} outside {lo}..{hi}"
                )
        top = max(self.lw, self.lh)
        v = self.max_level
        if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or not 0 <= v <= top:
            raise TexCoordConfigError(
                f"texcoord cfg tmu {tmu}: max_level={v!r} outside 0..{top} "
                f"(max(lw, lh) for lw={self.lw}, lh={self.lh})"
            )
        return self


#: bits of one TMU's entry in the cfg port: lw | lh << 4 | max_level << 8 | mip << 12
TMU_CFG_BITS = 13


def check_cfg(cfgs, n_tmus: int) -> list[TmuLodConfig]:
    """Validate a sequence of ``n_tmus`` :class:`TmuLodConfig` (or dicts of its fields)."""
    cfgs = list(cfgs)
    if len(cfgs) != n_tmus:
        raise TexCoordConfigError(f"texcoord cfg: {len(cfgs)} TMU entries, expected {n_tmus}")
    out = []
    for k, c in enumerate(cfgs):
        if isinstance(c, dict):
            unknown = set(c) - {"lw", "lh", "max_level", "mip"}
            if unknown:
                raise TexCoordConfigError(
                    f"texcoord cfg tmu {k}: unknown fields {sorted(unknown)}; "
                    "fields: lw, lh, max_level, mip"
                )
            c = TmuLodConfig(**c)
        out.append(c.check(k))
    return out


def pack_cfg(cfgs, n_tmus: int) -> int:
    """The cfg port's value (``hdl.texcoord.cfg_layout(n_tmus)``, TMU 0 at the LSBs)."""
    word = 0
    for k, c in enumerate(check_cfg(cfgs, n_tmus)):
        word |= (c.lw | c.lh << 4 | c.max_level << 8 | c.mip << 12) << (TMU_CFG_BITS * k)
    return word


def check_n_tmus(n_tmus) -> int:
    if not isinstance(n_tmus, int) or isinstance(n_tmus, bool) or not 1 <= n_tmus <= 4:
        raise TexCoordConfigError(f"TexCoordUnit: n_tmus={n_tmus!r} outside 1..4")
    return n_tmus


# ---------------------------------------------------------------------------------------
# tables (built once; the RTL's ROMs hold exactly these integers)


@lru_cache(maxsize=1)
def recip_tables() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(c0, a1, c2)`` raw int64 arrays of 512 entries: ``1/(1 + i/512 + d) ~ c0 - a1*d +
    c2*d**2`` (c0 0.34, a1 1.25, c2 1.16, all unsigned)."""
    n = 1 << RECIP_SEG_BITS
    h = 1.0 / n
    x0 = 1.0 + np.arange(n) / n
    # Chebyshev nodes of [0, h] give a near-minimax interpolating quadratic
    nodes = h / 2 * (1 - np.cos((2 * np.arange(3) + 1) * np.pi / 6))
    vand = np.vander(nodes, 3, increasing=True)  # columns 1, d, d^2
    ys = 1.0 / (x0[:, None] + nodes[None, :])
    coef = np.linalg.solve(vand[None, :, :], ys[:, :, None])[:, :, 0]
    c0 = np.round(coef[:, 0] * 2.0**C0_FRAC).astype(np.int64)
    a1 = np.round(-coef[:, 1] * 2.0**A1_FRAC).astype(np.int64)
    c2 = np.round(coef[:, 2] * 2.0**C2_FRAC).astype(np.int64)
    # re-centre c0 on the integer datapath's error over each segment (the truncations
    # all bias the same way)
    fine = np.arange(0, 1 << 29, (1 << 29) // 256, dtype=np.int64)
    fine = np.concatenate([fine, [(1 << 29) - 1]])
    idx = np.repeat(np.arange(n, dtype=np.int64), fine.size)
    mf = (idx << 29) | np.tile(fine, n)
    r = _recip_raw(mf, c0, a1, c2)
    exact = 2.0**R_FRAC / (1.0 + mf / 2.0**38)
    err = (r - exact).reshape(n, -1)
    c0 = c0 - np.round((err.max(axis=1) + err.min(axis=1)) / 2).astype(np.int64)
    c0 = np.minimum(c0, (1 << C0_FRAC) - 1)  # r < 1 everywhere (r is largest at d = 0)
    return c0, a1, c2


def _log_table(bits: int) -> np.ndarray:
    mid = 1.0 + (np.arange(1 << bits) + 0.5) / (1 << bits)
    return np.round(np.log2(mid) * (1 << LOG_FRAC)).astype(np.int64)


@lru_cache(maxsize=1)
def log_q_table() -> np.ndarray:
    """``log2(m)`` of q's mantissa, unsigned 0.12, indexed by f's top 10 bits."""
    return _log_table(LOG_Q_BITS)


@lru_cache(maxsize=1)
def log_rho_table() -> np.ndarray:
    """``log2`` of the squared-footprint mantissa, unsigned 0.12, indexed by 8 bits."""
    return _log_table(LOG_RHO_BITS)


# ---------------------------------------------------------------------------------------
# datapath, stage by stage as the RTL computes it


def _bit_length(a: np.ndarray) -> np.ndarray:
    """Bit length of non-negative int64 values below 2**53 (0 for 0)."""
    a = np.asarray(a, dtype=np.int64)
    return np.where(a > 0, np.frexp(a.astype(np.float64))[1], 0).astype(np.int64)


def normalize_q(q) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(s, mfrac, q_ok)``: q = (1 + mfrac/2**38) * 2**-s for q > 0 (s in 0..38)."""
    q = np.asarray(q, dtype=np.int64)
    q_ok = q > 0
    qm = np.where(q_ok, q, 1 << 38) & ((1 << 39) - 1)
    s = 39 - _bit_length(qm)
    mfrac = (qm << s) & ((1 << 38) - 1)
    return s, mfrac, q_ok


def _recip_raw(mfrac, c0, a1, c2) -> np.ndarray:
    idx = mfrac >> 29
    dh = (mfrac >> 12) & 0x1FFFF
    dl = (mfrac >> 4) & 0xFF
    a = a1[idx]
    p1 = (a >> 17) * dh
    p2 = ((a & 0x1FFFF) * dh) >> 17
    p3 = ((a >> 15) * dl) >> 10
    p4 = (c2[idx] * ((dh * dh) >> 17)) >> 17
    r = (c0[idx] + p4 - p3) - (p1 + p2)
    return np.clip(r, 0, (1 << R_FRAC) - 1)


def reciprocal(mfrac) -> np.ndarray:
    """``1/m`` of ``m = 1 + mfrac/2**38`` as unsigned 0.34 (int64)."""
    return _recip_raw(np.asarray(mfrac, dtype=np.int64), *recip_tables())


def redundant_sign_bits(x, width: int) -> np.ndarray:
    """How many bits below the sign bit of a ``width``-bit signed value equal it."""
    x = np.asarray(x, dtype=np.int64)
    t = np.where(x < 0, ~x, x)  # leading sign copies become leading zeros
    return (width - 1) - _bit_length(t)


def divide(uq, s, r, q_ok) -> np.ndarray:
    """``u = uq / q`` (signed 8.24) from ``s`` and the reciprocal ``r`` of q's mantissa."""
    uq = np.asarray(uq, dtype=np.int64)
    # U = (uq << s) >> 8, signed 9.24 (one integer bit more than u: U = u*m, m < 2), the
    # 33-bit window the RTL keeps; ovf when uq << s leaves 41 bits (garbage, replaced)
    ovf = s > redundant_sign_bits(uq, UQ_FMT.width) + 1
    ut = np.where(s >= 8, uq << np.maximum(s - 8, 0), uq >> np.maximum(8 - s, 0))
    ut = np.where(ovf, 0, ut)
    u_hi, u_lo = ut >> 17, ut & 0x1FFFF
    r_hi, r_lo = r >> 17, r & 0x1FFFF
    a = u_hi * r_hi
    mid = u_hi * r_lo + u_lo * r_hi + ((u_lo * r_lo) >> 17)
    u = ((a << 17) + (1 << 16) + mid) >> 17
    u = np.clip(u, UV_FMT.min_int, UV_FMT.max_int)  # |u| < 256 here; 8.24 holds < 128
    sat = np.where(uq < 0, UV_FMT.min_int, UV_FMT.max_int)
    u = np.where(ovf, sat, u)
    return np.where(q_ok, u, 0)


def normalize_deriv(d) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(mant, p, zero)`` of a signed 4.44 derivative: its ones'-complement magnitude is
    ``mant * 2**(p - 11)`` truncated (12-bit mantissa, leading one at bit 11), p = 0..46."""
    d = np.asarray(d, dtype=np.int64)
    a = np.where(d < 0, ~d, d)
    bl = _bit_length(a)
    zero = bl == 0
    p = np.maximum(bl - 1, 0)
    mant = (a << (46 - p)) >> (47 - MANT_BITS)
    return np.where(zero, 0, mant), p, zero


def _pair(sq_a, p_a, z_a, sq_b, p_b, z_b, la, lb):
    """Squared footprint of one pair: (key, idx, zero); key = 2*g_big + k."""
    g_a, g_b = p_a + la, p_b + lb
    diff = g_a - g_b
    a_big = ~z_a & (z_b | (diff >= 0))
    big = np.where(a_big, sq_a, sq_b)
    small = np.where(a_big, sq_b, sq_a)
    g_big = np.where(a_big, g_a, g_b)
    sh = 2 * np.abs(diff)
    small = np.where(sh < 2 * MANT_BITS, small >> np.minimum(sh, 2 * MANT_BITS - 1), 0)
    total = big + small  # < 2**25
    k = np.where(total >= 1 << 24, 2, np.where(total >= 1 << 23, 1, 0))
    idx = (total >> (22 + k - LOG_RHO_BITS)) & ((1 << LOG_RHO_BITS) - 1)
    return 2 * g_big + k, idx, z_a & z_b


def q_lod_term(s, mfrac) -> np.ndarray:
    """``-2*log2(q)`` plus the constants of :func:`lod`, units 2**-(LOG_FRAC+1)."""
    tq = log_q_table()[mfrac >> (38 - LOG_Q_BITS)]
    return (s << (LOG_FRAC + 2)) - (tq << 2) - (LOD_KEY_BIAS << LOG_FRAC) + (1 << (LOD_SHIFT - 1))


def lod(nux, nvx, nuy, nvy, s, mfrac, q_ok, cfg: TmuLodConfig):
    """``(level, frac)`` of one TMU (uint arrays) from the derivatives and q."""
    (ma, pa, za), (mb, pb, zb), (mc, pc, zc), (md, pd, zd) = (
        normalize_deriv(x) for x in (nux, nvx, nuy, nvy)
    )
    sqa, sqb, sqc, sqd = ma * ma, mb * mb, mc * mc, md * md
    kx, ix, zx = _pair(sqa, pa, za, sqb, pb, zb, cfg.lw, cfg.lh)
    ky, iy, zy = _pair(sqc, pc, zc, sqd, pd, zd, cfg.lw, cfg.lh)
    cx = (kx << LOG_RHO_BITS) | ix
    cy = (ky << LOG_RHO_BITS) | iy
    sel_x = ~zx & (zy | (cx >= cy))
    key = np.where(sel_x, kx, ky)
    idx = np.where(sel_x, ix, iy)
    y = q_lod_term(s, mfrac) + (key << LOG_FRAC) + log_rho_table()[idx]
    l8 = y >> LOD_SHIFT
    l8 = np.clip(l8, 0, cfg.max_level << 8)
    l8 = np.where((zx & zy) | ~q_ok | (cfg.mip == 0), 0, l8)
    return (l8 >> 8).astype(np.int64), (l8 & 0xFF).astype(np.int64)


def texcoord(q, uq, vq, nux, nvx, nuy, nvy, cfgs) -> dict[str, np.ndarray]:
    """The unit's outputs for arrays of raw inputs: ``u``, ``v`` (signed 8.24, int64) and
    ``level``, ``frac`` of shape (n, n_tmus)."""
    cfgs = check_cfg(cfgs, len(list(cfgs)))
    fields = {"q": q, "uq": uq, "vq": vq, "nux": nux, "nvx": nvx, "nuy": nuy, "nvy": nvy}
    arr = {}
    for name, val in fields.items():
        fmt = Q_FMT if name == "q" else UQ_FMT if name in ("uq", "vq") else DERIV_FMT
        a = np.asarray(val, dtype=np.int64).reshape(-1)
        fmt.check(a, f"texcoord input {name} (raw, {fmt})")
        arr[name] = a
    n = {a.size for a in arr.values()}
    if len(n) != 1:
        raise TexCoordConfigError(f"texcoord inputs differ in length: {sorted(n)}")
    s, mfrac, q_ok = normalize_q(arr["q"])
    r = reciprocal(mfrac)
    out = {"u": divide(arr["uq"], s, r, q_ok), "v": divide(arr["vq"], s, r, q_ok)}
    lv, fr = zip(
        *(lod(arr["nux"], arr["nvx"], arr["nuy"], arr["nvy"], s, mfrac, q_ok, c) for c in cfgs)
    )
    out["level"] = np.stack(lv, axis=1)
    out["frac"] = np.stack(fr, axis=1)
    return out


def lod_float(q, nux, nvx, nuy, nvy, cfg: TmuLodConfig) -> np.ndarray:
    """The float golden lod for raw inputs, as ``model.shading.texture_lod`` computes it
    (``du/dx = nux/q**2``), clamped to ``[0, max_level]`` (0 without mipmapping)."""
    qf = Q_FMT.to_real(q)
    d = [DERIV_FMT.to_real(x) / qf**2 for x in (nux, nvx, nuy, nvy)]
    w, h = 2.0**cfg.lw, 2.0**cfg.lh
    rx = np.hypot(w * d[0], h * d[1])
    ry = np.hypot(w * d[2], h * d[3])
    rho = np.maximum(np.maximum(rx, ry), 1e-12)
    lodf = np.clip(np.log2(rho), 0.0, cfg.max_level)
    return np.where(cfg.mip == 0, 0.0, lodf)
