"""Anti-aliasing patterns and the golden AA frame.

Modes (the same names in scene files and on the command line):

========== ====== ======================================================================
mode       kind   samples
========== ====== ======================================================================
none       none   1 pass, no offset
ogss2      ogss   render 2x2 bigger, box-filter down (NVIDIA driver FSAA)
rgss2      accum  VSA-100 2x rotated grid: (-1/4, -1/4), (+1/4, +1/4)
rgss4      accum  VSA-100 4x: (-1/8, -3/8), (+3/8, -1/8), (-3/8, +1/8), (+1/8, +3/8)
grid4      accum  2x2 regular grid, offsets +-1/4
grid16     accum  4x4 regular grid, offsets (i + 0.5)/4 - 0.5
jitterN    accum  N = 1..256 seeded uniform offsets in [-0.5, 0.5), quantized to 1/16 px
========== ====== ======================================================================

An ``accum`` pass ``k`` renders the whole scene with every vertex moved by
``offsets[k]`` pixels (equivalently: the pixel is sampled at its centre minus the offset;
all fixed patterns are point-symmetric, so the set of samples is the same either way), and
the N passes are averaged (the accumulation buffer: summed wide, divided by N).

Every offset is a multiple of 1/16 pixel (the VSA-100 held them in 3.4 fixed point), so
with the default 4 sub-pixel bits ``snap(v + offset) == snap(v) + 16 * offset`` exactly:
an RTL path may add the offsets to already-snapped vertices and match the golden model.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .errors import AkcelError

AA_MODES = ("none", "ogss2", "rgss2", "rgss4", "grid4", "grid16", "jitterN")
MAX_JITTER = 256
#: Offsets are held in 1/16 pixel (3.4 fixed point, like the VSA-100's jitter registers).
OFFSET_FRAC_BITS = 4

_FIXED = {
    "rgss2": [(-0.25, -0.25), (0.25, 0.25)],
    "rgss4": [(-0.125, -0.375), (0.375, -0.125), (-0.375, 0.125), (0.125, 0.375)],
    "grid4": [(dx, dy) for dy in (-0.25, 0.25) for dx in (-0.25, 0.25)],
    "grid16": [((i + 0.5) / 4 - 0.5, (j + 0.5) / 4 - 0.5) for j in range(4) for i in range(4)],
}


class AAError(AkcelError):
    """An AA mode name or AA argument is not valid."""


@dataclass
class AAPattern:
    mode: str
    kind: str  #: "none" | "accum" (N jittered passes averaged) | "ogss" (k x k bigger, box)
    offsets: np.ndarray  #: (N, 2) float64 pixel offsets of each pass; [[0, 0]] for none/ogss
    scale: int  #: k for ogss (2 for ogss2), else 1

    @property
    def passes(self) -> int:
        return int(self.offsets.shape[0])


@dataclass
class GoldenRender:
    frame: np.ndarray  #: (H, W, 3) float64 in [0, 1]
    passes: list | None  #: the accum passes, or [the big ogss frame], when asked


def aa_pattern(mode: str, seed: int = 0) -> AAPattern:
    """The pattern of an AA mode name; unknown names raise :class:`AAError` listing the valid
    ones. ``seed`` picks the jitterN offsets (same seed, same offsets)."""
    if not isinstance(mode, str):
        raise AAError(f"AA mode must be a string, not {mode!r}")
    if mode == "none":
        return AAPattern(mode, "none", np.zeros((1, 2)), 1)
    if mode == "ogss2":
        return AAPattern(mode, "ogss", np.zeros((1, 2)), 2)
    if mode in _FIXED:
        return AAPattern(mode, "accum", np.array(_FIXED[mode], dtype=np.float64), 1)
    m = re.fullmatch(r"jitter(\d+)", mode)
    if m:
        n = int(m.group(1))
        if not 1 <= n <= MAX_JITTER:
            raise AAError(f"AA mode {mode!r}: jitterN needs N in 1..{MAX_JITTER}, not {n}")
        rng = np.random.default_rng(seed)
        q = 1 << OFFSET_FRAC_BITS
        # uniform on the 1/16 grid of [-0.5, 0.5): exactly representable in 3.4 fixed point
        offsets = rng.integers(-q // 2, q // 2, size=(n, 2)).astype(np.float64) / q
        return AAPattern(mode, "accum", offsets, 1)
    raise AAError(
        f"unknown AA mode {mode!r}; valid: none, ogss2, rgss2, rgss4, grid4, grid16, "
        f"jitterN (N = 1..{MAX_JITTER}, e.g. jitter8)"
    )


def box_downsample(frame, k: int) -> np.ndarray:
    """(k*H, k*W, C) -> (H, W, C): the mean of each k x k block (ordered-grid resolve)."""
    f = np.asarray(frame, dtype=np.float64)
    if f.ndim != 3 or f.shape[0] % k or f.shape[1] % k:
        raise AAError(f"box_downsample: frame {f.shape} is not (k*H, k*W, C) for k = {k}")
    h, w, c = f.shape[0] // k, f.shape[1] // k, f.shape[2]
    return f.reshape(h, k, w, k, c).mean(axis=(1, 3))


def resolve_passes(passes) -> np.ndarray:
    """(N, H, W, C) (or a list of frames) -> their mean: the accumulation buffer resolve."""
    p = np.asarray(passes, dtype=np.float64)
    if p.ndim != 4 or p.shape[0] == 0:
        raise AAError(f"resolve_passes: need (N, H, W, C) with N >= 1, not {p.shape}")
    return p.mean(axis=0)


def render_with_aa(
    render_pass: Callable[[np.ndarray, int], np.ndarray],
    pattern: AAPattern | str,
    keep_passes: bool = False,
    seed: int = 0,
) -> GoldenRender:
    """The generic AA pass loop: ``render_pass(offset (2,), scale) -> (scale*H, scale*W, C)``
    float frame is called once per pass; the result is resolved by the pattern's kind.
    G2's full-scene pipeline passes its own ``render_pass``."""
    if isinstance(pattern, str):
        pattern = aa_pattern(pattern, seed)
    if pattern.kind == "ogss":
        big = np.asarray(render_pass(np.zeros(2), pattern.scale), dtype=np.float64)
        frame = box_downsample(big, pattern.scale)
        return GoldenRender(frame, [big] if keep_passes else None)
    passes = [np.asarray(render_pass(off, 1), dtype=np.float64) for off in pattern.offsets]
    frame = passes[0] if len(passes) == 1 else resolve_passes(passes)
    return GoldenRender(frame, passes if keep_passes else None)


def render_hw_scene(scene, keep_passes: bool = False, seed: int = 0) -> GoldenRender:
    """The float golden frame of a :class:`model.hwscene.HwScene` with its ``aa`` mode."""
    from .raster import render_hw_pass

    return render_with_aa(
        lambda off, scale: render_hw_pass(scene, offset=off, scale=scale),
        aa_pattern(scene.aa, seed),
        keep_passes=keep_passes,
    )
