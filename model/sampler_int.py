"""Bit-exact integer model of the texture sampler (:class:`hdl.sampler.TextureSampler`).

A power-of-two texture of ``W x H`` texels is stored as DXT1 blocks, block index
``(ty >> 2) * (W / 4) + (tx >> 2)``. A request is a texture coordinate ``(u, v)`` in texel
units, signed fixed point ``signed 16.F`` (``F = frac_bits``, 1..8): texel ``i`` covers
``[i, i+1)``, its centre is at ``i + 0.5``.

- ``nearest``: the texel containing the point, ``(floor(u), floor(v))``.
- ``bilinear``: ``s = u - 1/2``; ``x0 = floor(s)``, ``x1 = x0 + 1``, weight
  ``fu = frac(s)`` in F bits (likewise ``v``). Per channel, exactly as the RTL does it:
  ``top = t00*(2^F - fu) + t10*fu``, ``bot = t01*(2^F - fu) + t11*fu``,
  ``out = (top*(2^F - fv) + bot*fv + 2^(2F-1)) >> 2F``: the real bilinear blend of the
  four decoded texels at the fixed-point weights, rounded to nearest (ties up), so within
  0.5 LSB of :func:`sample_float`.
- ``wrap``: ``x & (W-1)``; ``clamp``: ``x`` clamped to ``0..W-1`` (clamp-to-edge).

All four channels (RGBA) are filtered the same way; the texels come from
:func:`model.dxt1.decode` in the chosen decoder ``mode``.
"""

from __future__ import annotations

import numpy as np

from . import dxt1
from .errors import ConfigError

FILTERS = ("nearest", "bilinear")
ADDRESS_MODES = ("wrap", "clamp")
#: integer bits of a coordinate (sign included)
COORD_INT_BITS = 16


class SamplerError(ConfigError):
    """A sampler parameter or request is outside its documented range."""


def check_config(width: int, height: int, filter: str, address: str, frac_bits: int):
    for what, v in (("width", width), ("height", height)):
        if not (isinstance(v, int | np.integer) and 4 <= v <= 4096 and v & (v - 1) == 0):
            raise SamplerError(f"sampler texture {what} {v!r}: must be a power of two in 4..4096")
    if filter not in FILTERS:
        raise SamplerError(f"sampler filter {filter!r}: must be one of {', '.join(FILTERS)}")
    if address not in ADDRESS_MODES:
        raise SamplerError(
            f"sampler address mode {address!r}: must be one of {', '.join(ADDRESS_MODES)}"
        )
    if not (isinstance(frac_bits, int | np.integer) and 1 <= frac_bits <= 8):
        raise SamplerError(f"sampler frac_bits {frac_bits!r}: must be an integer in 1..8")


def coord_range(frac_bits: int) -> tuple[int, int]:
    """Raw integer range of a ``signed 16.F`` coordinate."""
    w = COORD_INT_BITS + frac_bits
    return -(1 << (w - 1)), (1 << (w - 1)) - 1


def _check_coords(u, v, frac_bits: int):
    u = np.asarray(u, dtype=np.int64)
    v = np.asarray(v, dtype=np.int64)
    if u.shape != v.shape:
        raise SamplerError(f"sampler: u has shape {u.shape}, v has {v.shape}")
    lo, hi = coord_range(frac_bits)
    for what, c in (("u", u), ("v", v)):
        if c.size and (c.min() < lo or c.max() > hi):
            bad = int(c.min()) if c.min() < lo else int(c.max())
            raise SamplerError(
                f"sampler coordinate {what} = {bad} (raw) outside signed "
                f"{COORD_INT_BITS}.{frac_bits}: [{lo}, {hi}]"
            )
    return u, v


def address(x, size: int, mode: str) -> np.ndarray:
    x = np.asarray(x, dtype=np.int64)
    if mode == "wrap":
        return x & (size - 1)
    return np.clip(x, 0, size - 1)


def texel_coords(u, v, width, height, filter, address_mode, frac_bits):
    """Texel columns ``(n, 2)``, rows ``(n, 2)`` (second entries = the +1 neighbours) and the
    F-bit weights ``fu``, ``fv``; for ``nearest`` both entries are the same and weights 0."""
    one = 1 << frac_bits
    if filter == "nearest":
        x0, y0 = u >> frac_bits, v >> frac_bits
        fu = fv = np.zeros_like(u)
        xs = np.stack([x0, x0], -1)
        ys = np.stack([y0, y0], -1)
    else:
        su, sv = u - one // 2, v - one // 2
        x0, y0 = su >> frac_bits, sv >> frac_bits
        fu, fv = su & (one - 1), sv & (one - 1)
        xs = np.stack([x0, x0 + 1], -1)
        ys = np.stack([y0, y0 + 1], -1)
    return address(xs, width, address_mode), address(ys, height, address_mode), fu, fv


def sample(
    blocks,
    width: int,
    height: int,
    u,
    v,
    *,
    filter: str = "bilinear",
    address_mode: str = "wrap",
    frac_bits: int = 4,
    mode: str = "ideal",
    alpha: bool = True,
) -> np.ndarray:
    """Sample the DXT1 texture at raw fixed-point coordinates ``u``, ``v``: ``(n, 4)`` uint8."""
    check_config(width, height, filter, address_mode, frac_bits)
    u, v = _check_coords(u, v, frac_bits)
    tex = dxt1.decode(blocks, width, height, mode, alpha).astype(np.int64)
    xs, ys, fu, fv = texel_coords(u, v, width, height, filter, address_mode, frac_bits)
    if filter == "nearest":
        return tex[ys[..., 0], xs[..., 0]].astype(np.uint8)
    one = 1 << frac_bits
    t00 = tex[ys[..., 0], xs[..., 0]]
    t10 = tex[ys[..., 0], xs[..., 1]]
    t01 = tex[ys[..., 1], xs[..., 0]]
    t11 = tex[ys[..., 1], xs[..., 1]]
    wu, wv = fu[..., None], fv[..., None]
    top = t00 * (one - wu) + t10 * wu
    bot = t01 * (one - wu) + t11 * wu
    out = (top * (one - wv) + bot * wv + (1 << (2 * frac_bits - 1))) >> (2 * frac_bits)
    return out.astype(np.uint8)


def sample_float(
    texture, u, v, *, filter: str = "bilinear", address_mode: str = "wrap", frac_bits: int = 4
) -> np.ndarray:
    """Float reference: real bilinear (or nearest) filtering of ``texture`` ``(H, W, C)``
    at the same coordinates, real weights, no rounding. Returns ``(n, C)`` float64."""
    tex = np.asarray(texture, dtype=np.float64)
    h, w = tex.shape[:2]
    u, v = _check_coords(u, v, frac_bits)
    uf = u / (1 << frac_bits)
    vf = v / (1 << frac_bits)
    if filter == "nearest":
        x = address(np.floor(uf).astype(np.int64), w, address_mode)
        y = address(np.floor(vf).astype(np.int64), h, address_mode)
        return tex[y, x]
    su, sv = uf - 0.5, vf - 0.5
    x0, y0 = np.floor(su).astype(np.int64), np.floor(sv).astype(np.int64)
    a, b = (su - x0)[..., None], (sv - y0)[..., None]
    xa, xb = address(x0, w, address_mode), address(x0 + 1, w, address_mode)
    ya, yb = address(y0, h, address_mode), address(y0 + 1, h, address_mode)
    return (
        (1 - a) * (1 - b) * tex[ya, xa]
        + a * (1 - b) * tex[ya, xb]
        + (1 - a) * b * tex[yb, xa]
        + a * b * tex[yb, xb]
    )
