"""The Phong lighting model per RGB channel, float golden (vectorized NumPy).

``I = rA*Iamb + sum_k [ rd*IL_k*max(0, N.L_k) + rs*IL_k*max(0, X_k)^h ]`` per channel,
clamped to [0, 1], with the specular term ``X`` selectable (:data:`SPECULAR_MODELS`):

- ``phong``: ``X = R.V``, ``R = 2(N.L)N - L`` the reflection of L about N;
- ``blinn``: ``X = N.H``, ``H = normalize(L + V)`` (Direct3D's fixed function);
- ``seed``:  ``X = V.L``, literally as the seed article writes it (neither of the above:
  kept as a named variant rather than silently "fixed").

The formula is followed literally for all three: the specular term is ``max(0, X)^h``
and is NOT gated by ``N.L > 0`` (so a light behind the surface can still add a
highlight under ``seed``; that is what the formula says). All vectors are normalized
inside; a zero vector (a light at the surface point, a degenerate normal) contributes 0.

Shapes: ``N`` (n, 3) surface normals, ``L`` (n, K, 3) surface->light for each of K
lights, ``V`` (n, 3) surface->eye. Light colours (K, 3), ambient (3,), all in [0, 1]
(larger values are allowed: they are intensities, the result is clamped).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import AkcelError

SPECULAR_MODELS = ("phong", "blinn", "seed")

SHININESS_RANGE = (1.0, 128.0)


class LightingError(AkcelError):
    """A lighting parameter (material, specular model, array shape) is invalid."""


def _rgb(value, what: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(3, float(arr))
    if arr.shape != (3,) or not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise LightingError(f"{what}: {value!r} must be 3 finite non-negative numbers (R, G, B)")
    return arr


@dataclass
class Material:
    """Surface reflectances per RGB channel and the specular exponent.

    ``ambient`` rA, ``diffuse`` rd, ``specular`` rs: (3,) float, usually in [0, 1];
    ``shininess`` h in 1..128 (the OpenGL fixed-function range).
    """

    ambient: np.ndarray = field(default_factory=lambda: np.full(3, 0.2))
    diffuse: np.ndarray = field(default_factory=lambda: np.full(3, 0.8))
    specular: np.ndarray = field(default_factory=lambda: np.zeros(3))
    shininess: float = 16.0

    def __post_init__(self):
        self.ambient = _rgb(self.ambient, "material ambient")
        self.diffuse = _rgb(self.diffuse, "material diffuse")
        self.specular = _rgb(self.specular, "material specular")
        h = float(self.shininess)
        lo, hi = SHININESS_RANGE
        if not (lo <= h <= hi):
            raise LightingError(f"material shininess: {self.shininess!r} outside [{lo:g}, {hi:g}]")
        self.shininess = h


def normalize(v: np.ndarray) -> np.ndarray:
    """``v / |v|`` along the last axis; zero vectors stay zero (no NaN)."""
    v = np.asarray(v, dtype=np.float64)
    n = np.sqrt(np.einsum("...i,...i->...", v, v))[..., None]
    # 1/max(|v|, tiny): a zero vector times a huge factor is still exactly zero
    return v * (1.0 / np.maximum(n, 1e-300))


def _unit(v):
    """(normalized v, |v| > 0) along the last axis, the norm computed once."""
    v = np.asarray(v, dtype=np.float64)
    n = np.sqrt(np.einsum("...i,...i->...", v, v))
    return v * (1.0 / np.maximum(n, 1e-300))[..., None], n > 0


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("...i,...i->...", a, b)


def check_specular_model(specular: str) -> str:
    if specular not in SPECULAR_MODELS:
        raise LightingError(
            f"specular model {specular!r} unknown; allowed: {', '.join(SPECULAR_MODELS)}"
        )
    return specular


def phong_terms(N, L, V, specular: str = "phong", shininess: float = 16.0):
    """Diffuse and specular factors of K lights at n points.

    Returns ``(ndotl, spec)``, both (n, K): ``ndotl = max(0, N.L)`` and
    ``spec = max(0, X)^h`` with ``X`` per :data:`SPECULAR_MODELS` (not gated by N.L).
    ``shininess`` is one exponent or one per point ((n,), e.g. per-fragment materials).
    """
    check_specular_model(specular)
    N, n_ok = _unit(N)
    V, v_ok = _unit(V)
    L = np.asarray(L, dtype=np.float64)
    if N.ndim != 2 or N.shape[1] != 3 or V.shape != N.shape:
        raise LightingError(f"N and V must be (n, 3) arrays, got {N.shape} and {V.shape}")
    if L.ndim == 2:  # one light
        L = L[:, None, :]
    if L.ndim != 3 or L.shape[0] != N.shape[0] or L.shape[2] != 3:
        raise LightingError(f"L must be (n, K, 3) with n = {N.shape[0]}, got {L.shape}")
    L, l_ok = _unit(L)
    # a zero light vector or zero normal (or zero view vector) contributes nothing at all
    live = l_ok & (n_ok & v_ok)[:, None]
    Nk = N[:, None, :]
    Vk = V[:, None, :]
    nl = _dot(Nk, L)
    if specular == "phong":
        R = 2.0 * nl[..., None] * Nk - L
        x = _dot(R, Vk)
    elif specular == "blinn":
        x = _dot(Nk, normalize(L + Vk))
    else:  # seed: V.L, as the article writes it
        x = _dot(Vk, L)
    ndotl = np.maximum(nl, 0.0)
    h = np.asarray(shininess, dtype=np.float64)
    if h.ndim == 1:  # one exponent per point
        h = h[:, None]
    spec = np.where(live, np.maximum(x, 0.0) ** h, 0.0)
    return ndotl, spec


def shade(
    N, L, V, light_rgb, ambient_rgb, material: Material, specular: str = "phong", diffuse_rgb=None
):
    """Lit colour (n, 3) in [0, 1] of n points under K lights.

    ``light_rgb`` (K, 3) light colours IL_k, ``ambient_rgb`` (3,) Iamb. ``diffuse_rgb``
    (optional, (n, 3)) replaces the material's rd per point (e.g. a vertex colour);
    texture modulation is applied by the caller on the result (see model.shading).
    """
    light_rgb = np.asarray(light_rgb, dtype=np.float64).reshape(-1, 3)
    ambient_rgb = _rgb(ambient_rgb, "ambient light")
    ndotl, spec = phong_terms(N, L, V, specular, material.shininess)
    if ndotl.shape[1] != light_rgb.shape[0]:
        raise LightingError(
            f"{ndotl.shape[1]} light vectors per point but {light_rgb.shape[0]} light colours"
        )
    rd = material.diffuse if diffuse_rgb is None else np.asarray(diffuse_rgb, dtype=np.float64)
    diffuse = (ndotl @ light_rgb) * rd  # sum_k IL_k * max(0, N.L_k), per channel
    specular_sum = (spec @ light_rgb) * material.specular
    out = material.ambient * ambient_rgb + diffuse + specular_sum
    return np.clip(out, 0.0, 1.0)


def lighting_terms(N, L, V, light_rgb, ambient_rgb, material: Material, specular: str = "phong"):
    """The unclamped ambient+diffuse and specular colours, (n, 3) each.

    ``light_rgb`` is (K, 3), or (n, K, 3) for per-point light colours (attenuated point
    lights). Texture modulation in this model multiplies the ambient+diffuse part by the texel and
    adds the specular part after (OpenGL's separate specular colour), so that a dark
    texture still shows a white highlight; :func:`shade` is the untextured sum, clamped.
    """
    ambient_rgb = _rgb(ambient_rgb, "ambient light")
    ndotl, spec = phong_terms(N, L, V, specular, material.shininess)
    light_rgb = np.asarray(light_rgb, dtype=np.float64)
    if light_rgb.ndim == 3:  # (n, K, 3): per-point light colours (e.g. attenuated)
        diffuse = np.einsum("nk,nkc->nc", ndotl, light_rgb)
        specular_sum = np.einsum("nk,nkc->nc", spec, light_rgb)
    else:
        light_rgb = light_rgb.reshape(-1, 3)
        diffuse = ndotl @ light_rgb
        specular_sum = spec @ light_rgb
    base = material.ambient * ambient_rgb + diffuse * material.diffuse
    return base, specular_sum * material.specular
