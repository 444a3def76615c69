"""Bit-exact integer model of the colour-combine unit (:mod:`hdl.combine`).

Per fragment the unit takes four colours, all unsigned 8-bit per channel (0..255 meaning
0.0..1.0):

- ``shade``: the iterated Gouraud RGBA from the rasterizer (flat shading is the same
  input with zero gradients, lit per triangle by the host);
- ``texel``: the filtered RGBA texel from the sampler;
- ``diffuse``: the lit diffuse colour RGB (ambient + diffuse terms) from the lighting unit;
- ``specular``: the lit specular colour RGB from the lighting unit.

and a per-draw mode (:class:`CombineMode`). What it computes, per channel::

    base  = diffuse            if shading in (phong, perpixel)   # lit per pixel
            shade.rgb          if shading in (flat, gouraud)     # lit per vertex / triangle
    (p, q) = (texel, base)     texture on, modulate
             (texel, 255)      texture on, decal
             (255,   base)     texture off
    c     = div255(p * q)                                        # exact round(p*q/255)
    rgb   = min(255, c + specular)   if specular add on, else c  # saturating add
    alpha = div255(pa * qa) with (pa, qa) = (texel.a, shade.a) / (texel.a, 255) / (255, shade.a)

``div255(x) = (x + 128 + ((x + 128) >> 8)) >> 8`` equals ``round(x / 255)`` exactly for
every ``x`` in ``0..255*255`` (no ties exist: ``x/255`` is never ``k + 1/2``), and
``div255(255 * v) = v``, so the off and decal cases go through the same multiplier
without changing the value: the RTL has one data path, no bypass.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import ConfigError
from .fixed import FixedRangeError

SHADING_MODES = ("flat", "gouraud", "phong", "perpixel")
TEXTURE_FUNCTIONS = ("modulate", "decal")


@dataclass(frozen=True)
class CombineMode:
    """The combine unit's per-draw mode register (field widths as in the RTL).

    ``shading``: index into :data:`SHADING_MODES` (2 bits); ``texture``: texture enable;
    ``tex_fn``: index into :data:`TEXTURE_FUNCTIONS` (1 bit); ``specular``: specular add.
    """

    shading: int = 1
    texture: bool = False
    tex_fn: int = 0
    specular: bool = False

    @classmethod
    def named(cls, shading="gouraud", texture=False, tex_fn="modulate", specular=False):
        """Build a mode from names, e.g. ``CombineMode.named("phong", texture=True)``."""
        if shading not in SHADING_MODES:
            raise ConfigError(f"combine mode: shading {shading!r} is not one of {SHADING_MODES}")
        if tex_fn not in TEXTURE_FUNCTIONS:
            raise ConfigError(f"combine mode: tex_fn {tex_fn!r} is not one of {TEXTURE_FUNCTIONS}")
        return cls(
            SHADING_MODES.index(shading),
            bool(texture),
            TEXTURE_FUNCTIONS.index(tex_fn),
            bool(specular),
        )

    def check(self) -> CombineMode:
        if not 0 <= int(self.shading) < len(SHADING_MODES):
            raise ConfigError(f"combine mode: shading {self.shading} outside 0..3 {SHADING_MODES}")
        if not 0 <= int(self.tex_fn) < len(TEXTURE_FUNCTIONS):
            raise ConfigError(
                f"combine mode: tex_fn {self.tex_fn} outside 0..1 {TEXTURE_FUNCTIONS}"
            )
        return self

    def fields(self) -> dict[str, int]:
        """Register field values, as the RTL's ``mode`` port takes them."""
        self.check()
        return {
            "shading": int(self.shading),
            "texture": int(bool(self.texture)),
            "tex_fn": int(self.tex_fn),
            "specular": int(bool(self.specular)),
        }


def div255(x):
    """``round(x / 255)`` for integers ``0 <= x <= 255*255``, as the RTL computes it."""
    x = np.asarray(x)
    if x.dtype.kind not in "iu" or x.dtype.itemsize < 4:
        x = x.astype(np.int64)
    t = x + 128
    return (t + (t >> 8)) >> 8


def _u8(arr, name: str, channels: int) -> np.ndarray:
    a = np.asarray(arr)
    if a.ndim != 2 or a.shape[1] != channels:
        raise ConfigError(f"combine input {name}: shape {a.shape}, expected (n, {channels})")
    if a.size and (int(a.min()) < 0 or int(a.max()) > 255):
        bad = int(a.min()) if int(a.min()) < 0 else int(a.max())
        raise FixedRangeError(f"combine input {name}: value {bad} outside unsigned 8-bit 0..255")
    return a.astype(np.int32)  # 8-bit values: products fit 32 bits


def combine(mode: CombineMode, shade, texel, diffuse, specular) -> tuple[np.ndarray, np.ndarray]:
    """Combine ``n`` fragments: ``shade``, ``texel`` (n, 4) RGBA8; ``diffuse``, ``specular``
    (n, 3) RGB8. Returns ``(rgb (n, 3) uint8, alpha (n,) uint8)``, bit-exact with the RTL."""
    f = mode.fields()
    shade = _u8(shade, "shade", 4)
    texel = _u8(texel, "texel", 4)
    diffuse = _u8(diffuse, "diffuse", 3)
    specular = _u8(specular, "specular", 3)
    n = shade.shape[0]
    if not (texel.shape[0] == diffuse.shape[0] == specular.shape[0] == n):
        raise ConfigError("combine inputs: shade, texel, diffuse, specular differ in length")
    base = diffuse if f["shading"] >= 2 else shade[:, :3]
    # the RTL multiplies the off and decal cases by 255; div255(255 * v) == v makes
    # these shortcuts exact (tested)
    if not f["texture"]:
        rgb, alpha = base, shade[:, 3]
    elif f["tex_fn"] == 0:
        rgb, alpha = div255(texel[:, :3] * base), div255(texel[:, 3] * shade[:, 3])
    else:
        rgb, alpha = texel[:, :3], texel[:, 3]
    if f["specular"]:
        rgb = np.minimum(rgb + specular, 255)
    return rgb.astype(np.uint8), alpha.astype(np.uint8)
