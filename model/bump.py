"""Bump mapping, float golden: height maps to normals, DOT3 normal maps, tangent space.

Tangent space: ``T`` = direction of increasing texture u (texel x, image columns),
``B`` = direction of increasing v (texel y, image rows, row 0 at v = 0), ``N`` = the
surface normal. A tangent-space normal ``(nx, ny, nz)`` means ``nx*T + ny*B + nz*N``.

- :func:`height_to_normals`: the seed's emboss/height texture, central differences
  ``dh/dx = (h[x+1] - h[x-1]) / 2`` (per texel), ``n = normalize(-s*dh/dx, -s*dh/dy, 1)``
  with bump strength ``s``. A flat height field gives (0, 0, 1) exactly.
- :func:`expand_normal_u8`: DOT3's unsigned 8-bit texel expanded as ``2*x/255 - 1``
  (no exact zero: 127 -> -1/255, 128 -> +1/255; the model keeps that, it does not hide it).
- :func:`encode_normal_u8`: the inverse, ``round((n + 1) / 2 * 255)``, for building maps.
"""

from __future__ import annotations

import numpy as np

from .errors import AkcelError
from .lighting import normalize


class BumpError(AkcelError):
    """A height map, normal map or tangent frame is invalid."""


def height_to_normals(height, strength: float = 1.0, wrap: bool = True) -> np.ndarray:
    """Unit tangent-space normals (H, W, 3) from a height field (H, W).

    Heights are in texel units times ``strength`` (a height step of 1 between neighbours
    two texels apart tilts the normal 26.6 degrees at strength 1). ``wrap=True`` takes the
    neighbours of edge texels from the opposite edge (a tiling texture); ``wrap=False``
    repeats the edge texel (one-sided difference halved at the border).
    """
    h = np.asarray(height, dtype=np.float64)
    if h.ndim != 2 or h.shape[0] < 1 or h.shape[1] < 1:
        raise BumpError(f"height map must be a 2-D array (H, W), got shape {h.shape}")
    if not np.all(np.isfinite(h)):
        raise BumpError("height map contains NaN or infinite values")
    if not np.isfinite(strength):
        raise BumpError(f"bump strength {strength!r} must be finite")
    if wrap:
        dx = (np.roll(h, -1, axis=1) - np.roll(h, 1, axis=1)) * 0.5
        dy = (np.roll(h, -1, axis=0) - np.roll(h, 1, axis=0)) * 0.5
    else:
        p = np.pad(h, 1, mode="edge")
        dx = (p[1:-1, 2:] - p[1:-1, :-2]) * 0.5
        dy = (p[2:, 1:-1] - p[:-2, 1:-1]) * 0.5
    n = np.stack([-strength * dx, -strength * dy, np.ones_like(h)], axis=-1)
    return normalize(n)


def expand_normal_u8(texel_u8) -> np.ndarray:
    """DOT3 expansion of unsigned 8-bit channels: ``2*x/255 - 1`` in [-1, 1] (float)."""
    t = np.asarray(texel_u8)
    if t.dtype != np.uint8:
        if np.any((t < 0) | (t > 255)):
            raise BumpError("normal-map texels must be unsigned 8-bit values in 0..255")
    return 2.0 * t.astype(np.float64) / 255.0 - 1.0


def encode_normal_u8(n) -> np.ndarray:
    """Unit normals in [-1, 1] to unsigned 8-bit texels, ``floor((n+1)/2*255 + 0.5)``."""
    n = np.clip(np.asarray(n, dtype=np.float64), -1.0, 1.0)
    return np.floor((n + 1.0) * 0.5 * 255.0 + 0.5).astype(np.uint8)


def orthonormal_tbn(tangent, bitangent, normal):
    """Gram-Schmidt the interpolated frame: returns unit (T, B, N), each (n, 3).

    N is normalized; T is made perpendicular to N; B keeps the handedness of the input
    bitangent (mirrored UVs stay mirrored) and is made perpendicular to both.
    """
    N = normalize(normal)
    T = np.asarray(tangent, dtype=np.float64)
    T = normalize(T - np.einsum("...i,...i->...", T, N)[..., None] * N)
    B0 = np.asarray(bitangent, dtype=np.float64)
    B = _cross(N, T)
    B *= np.where(np.einsum("...i,...i->...", B, B0) < 0, -1.0, 1.0)[..., None]
    return T, B, N


def _cross(a, b):
    """a x b along the last axis (np.cross is several times slower on long arrays)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def tangent_to_world(n_ts, tangent, bitangent, normal) -> np.ndarray:
    """Tangent-space vectors (n, 3) to world space through the orthonormalized frame."""
    T, B, N = orthonormal_tbn(tangent, bitangent, normal)
    n_ts = np.asarray(n_ts, dtype=np.float64)
    return n_ts[..., 0:1] * T + n_ts[..., 1:2] * B + n_ts[..., 2:3] * N


def world_to_tangent(v, tangent, bitangent, normal) -> np.ndarray:
    """World vectors (n, 3) or (n, K, 3) into the tangent frame (what DOT3 hardware
    interpolates: the light vector expressed in T, B, N coordinates)."""
    T, B, N = orthonormal_tbn(tangent, bitangent, normal)
    v = np.asarray(v, dtype=np.float64)
    if v.ndim == 3:
        T, B, N = T[:, None, :], B[:, None, :], N[:, None, :]
    return np.stack(
        [
            np.einsum("...i,...i->...", v, T),
            np.einsum("...i,...i->...", v, B),
            np.einsum("...i,...i->...", v, N),
        ],
        axis=-1,
    )
