"""Triangle setup, the "driver": screen-space triangles -> fixed-point rasterizer commands.

One command per drawable triangle, consumed by :class:`hdl.raster.Rasterizer` (the RTL)
and by :func:`model.raster_int.rasterize_commands` (its bit-exact integer model).

Formats (defaults are the 3dfx Voodoo's, ``../shared/reference/pipeline.md``)

============================  ====================  =====================================
quantity                      default format        meaning
============================  ====================  =====================================
vertex x, y                   signed 12.4           :func:`model.raster.snap`, 1/16 pixel
bounding box x0, y0, x1, y1   unsigned 12           pixels, half-open, cut to the scissor
edge start ``e``              signed 36             edge function at the first pixel
                                                  centre of the box, 1/256 pixel^2,
                                                  top-left bias folded in
edge steps ``e_dx, e_dy``     signed 21             per pixel step (``A*16``, ``B*16``)
R, G, B, A                    signed 12.12          0..255 colour units (1.0 = 255)
Z                             signed 20.12          0..65535 depth units (1.0 = 65535)
texture S/W, T/W (optional)   signed 14.18          texels / w
1/W (optional)                signed 2.30
light vector (optional)       signed 4.12           unit-vector components
============================  ====================  =====================================

Each attribute channel ``P`` has a start value ``P`` at the centre of the first pixel of
the (scissored) bounding box and gradients ``P_dx``, ``P_dy`` per pixel, all in the
channel's format. The rasterizer iterates ``P += P_dx`` along x and ``P_row += P_dy`` down
rows, so the value at pixel ``(x0 + i, y0 + j)`` is exactly ``P + i*P_dx + j*P_dy``.

Why the start value sits at the box corner and is stored modulo ``2**width``: the
iterator is a ``width``-bit two's-complement adder, i.e. arithmetic modulo ``2**width``,
so the value it reaches at a pixel is exact whenever the *true* value there fits the
format, whatever the (wrapped) values at the box corner or in skipped pixels were.
Setup therefore checks what matters: every vertex value (hence, by convexity, every
covered pixel's value, which is a barycentric blend of them) fits the format with a
margin for the quantization error. A sliver with a huge gradient is rendered exactly
instead of being refused. Nothing that is emitted ever wraps.

Error bound: start and gradients are rounded to nearest (error <= 1/2 LSB each), so at
pixel ``(x0+i, y0+j)`` the iterated value is within ``(1 + i + j) / 2`` LSB of the exact
plane of the snapped vertices. With 12 fraction bits and a box of at most 2048 x 2048
pixels that is below 2**-1 output units: colour (rounded to 8 bits) and Z (rounded to
16 bits) are within 1 LSB of ``round(golden)`` and within ``0.5 + 2**-1`` of the exact
golden value; :meth:`RasterCommands.error_bound` gives the bound per command.

Refused with :class:`model.errors.SetupError` (never wrapped): vertices outside the
coordinate format, a scissor outside the pixel range, attribute values outside their
format. Degenerate (zero-area after snapping) triangles and triangles entirely outside
the scissor produce no command.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from .errors import ConfigError, SetupError
from .fixed import FixedFormat
from .raster import snap


@dataclass(frozen=True)
class AttrSpec:
    """One iterated channel.

    ``fmt``: iterator format (signed). ``scale``: float attribute value * scale = value in
    format units (255 for colour, 65535 for Z, 1 for raw extras). ``out_bits``: the
    fragment carries ``clamp(round(P), 0, 2**out_bits - 1)`` as unsigned ``out_bits``;
    ``None``: the fragment carries the full iterated value (signed, ``fmt``).
    """

    name: str
    fmt: FixedFormat
    scale: float = 1.0
    out_bits: int | None = None

    def __post_init__(self):
        if not self.name.isidentifier() or self.name in ("x", "y") or self.name[0] == "_":
            raise ConfigError(f"attribute name {self.name!r}: must be an identifier, not x/y")
        if not self.fmt.signed or not 2 <= self.fmt.width <= 48:
            raise ConfigError(
                f"attribute {self.name}: format {self.fmt} must be signed, 2..48 bits wide"
            )
        if self.out_bits is not None and not 1 <= self.out_bits <= self.fmt.int_bits - 1:
            raise ConfigError(
                f"attribute {self.name}: out_bits {self.out_bits} must be 1.."
                f"{self.fmt.int_bits - 1} (the format's integer bits without sign)"
            )
        if not np.isfinite(self.scale) or self.scale == 0:
            raise ConfigError(f"attribute {self.name}: scale {self.scale} must be finite, nonzero")

    @property
    def out_width(self) -> int:
        return self.fmt.width if self.out_bits is None else self.out_bits


COLOUR = FixedFormat(12, 12, signed=True)
DEPTH = FixedFormat(20, 12, signed=True)
#: R, G, B, A (8-bit clamped) and Z (16-bit clamped): the Gouraud rasterizer's channels.
GOURAUD_ATTRS = (
    AttrSpec("r", COLOUR, 255.0, 8),
    AttrSpec("g", COLOUR, 255.0, 8),
    AttrSpec("b", COLOUR, 255.0, 8),
    AttrSpec("a", COLOUR, 255.0, 8),
    AttrSpec("z", DEPTH, 65535.0, 16),
)
#: Perspective-correct texture coordinates: S/W, T/W (texels) and 1/W, raw.
TEXTURE_ATTRS = (
    AttrSpec("sw", FixedFormat(14, 18, signed=True)),
    AttrSpec("tw", FixedFormat(14, 18, signed=True)),
    AttrSpec("q", FixedFormat(2, 30, signed=True)),
)
#: Interpolated light vector for bump mapping, raw signed 4.12.
LIGHT_ATTRS = tuple(AttrSpec(n, FixedFormat(4, 12, signed=True)) for n in ("lx", "ly", "lz"))


#: The full top's channels (see docs/arch/top.md): base colour R, G, B, A and the
#: separate specular colour SR, SG, SB (Gouraud/flat meshes: vertex-lit, screen-linear),
#: Z; the texture iterators Q = k/w (k per triangle: the largest vertex Q is 1.0), UQ, VQ
#: = u*Q, v*Q (normalized texture units) and the LOD numerators NUX, NVX, NUY, NVY =
#: du/dx*Q^2 ... (screen-linear, so iterated exactly); the tangent-space light vectors
#: L0, L1 and view vector V, each multiplied by Q (perspective-correct up to a scale the
#: lighting unit's normalization removes), signed 2.26 (the fragment keeps 2.16).
Q_FMT = FixedFormat(2, 38, signed=True)
UQ_FMT = FixedFormat(8, 32, signed=True)
LOD_FMT = FixedFormat(4, 44, signed=True)
VEC_FMT = FixedFormat(2, 26, signed=True)
#: number of light vectors the full format iterates (the lighting unit takes 1..4)
FULL_LIGHTS = 2


def full_attrs(lights: int = FULL_LIGHTS) -> tuple[AttrSpec, ...]:
    """The full top's rasterizer channels for ``lights`` light vectors (0..4)."""
    attrs = list(GOURAUD_ATTRS[:4])
    attrs += [AttrSpec(n, COLOUR, 255.0, 8) for n in ("sr", "sg", "sb")]
    attrs.append(GOURAUD_ATTRS[4])
    attrs.append(AttrSpec("q", Q_FMT))
    attrs += [AttrSpec(n, UQ_FMT) for n in ("uq", "vq")]
    attrs += [AttrSpec(n, LOD_FMT) for n in ("nux", "nvx", "nuy", "nvy")]
    vecs = [f"l{k}" for k in range(lights)] + (["v"] if lights else [])
    attrs += [AttrSpec(f"{v}{c}", VEC_FMT) for v in vecs for c in "xyz"]
    return tuple(attrs)


@dataclass(frozen=True)
class RasterFormat:
    """Command and fragment formats of one rasterizer configuration.

    ``coord_int_bits.subpixel_bits``: signed vertex format (12.4: -2048..2047.9375 px).
    Pixel coordinates (box, fragment x, y) are unsigned ``coord_int_bits`` wide; the
    frame / scissor must lie in ``0 .. 2**(coord_int_bits-1)``.
    """

    coord_int_bits: int = 12
    subpixel_bits: int = 4
    attrs: tuple[AttrSpec, ...] = GOURAUD_ATTRS

    def __post_init__(self):
        if not 1 <= self.subpixel_bits <= 8:
            raise ConfigError(f"subpixel_bits {self.subpixel_bits}: allowed 1..8")
        if not 4 <= self.coord_int_bits <= 14:
            raise ConfigError(f"coord_int_bits {self.coord_int_bits}: allowed 4..14")
        names = [a.name for a in self.attrs]
        if len(set(names)) != len(names):
            raise ConfigError(f"attribute names must be distinct: {names}")

    @property
    def vertex_fmt(self) -> FixedFormat:
        return FixedFormat(self.coord_int_bits, self.subpixel_bits, signed=True)

    @property
    def pixel_bits(self) -> int:
        return self.coord_int_bits

    @property
    def max_pixel(self) -> int:
        """Largest scissor / frame edge (exclusive pixel coordinate)."""
        return 1 << (self.coord_int_bits - 1)

    @property
    def step_width(self) -> int:
        """Signed width of the edge steps: a vertex difference (width + 1) times 2**sub."""
        return self.vertex_fmt.width + 1 + self.subpixel_bits

    @property
    def edge_width(self) -> int:
        """Signed width of edge-function values: two products of a difference and a
        distance (each < 2**(width+1) in magnitude, distances include the rasterizer's
        16-pixel look-ahead), plus sign and a guard bit."""
        return 2 * (self.vertex_fmt.width + 1) + 2

    def command_fields(self) -> list[tuple[str, bool, int]]:
        """(name, signed, width) of every command field, LSB first."""
        pb, ew, sw = self.pixel_bits, self.edge_width, self.step_width
        f = [(n, False, pb) for n in ("x0", "y0", "x1", "y1")]
        for i in range(3):
            f += [(f"e{i}", True, ew), (f"e{i}_dx", True, sw), (f"e{i}_dy", True, sw)]
        for a in self.attrs:
            w = a.fmt.width
            f += [(a.name, True, w), (f"{a.name}_dx", True, w), (f"{a.name}_dy", True, w)]
        return f

    def fragment_fields(self) -> list[tuple[str, bool, int]]:
        """(name, signed, width) of every fragment field, LSB first."""
        f = [("x", False, self.pixel_bits), ("y", False, self.pixel_bits)]
        f += [(a.name, a.out_bits is None, a.out_width) for a in self.attrs]
        return f


def _wrap(raw: np.ndarray, width: int) -> np.ndarray:
    """Two's-complement ``raw`` modulo ``2**width`` (the iterator's own arithmetic)."""
    half = np.int64(1) << np.int64(width - 1)
    return ((raw + half) & ((half << 1) - 1)) - half


@dataclass
class RasterCommands:
    """Setup's output, one row per command (structure of arrays, int64)."""

    fmt: RasterFormat
    tri: np.ndarray  #: (n,) index of the source triangle (draw order)
    bbox: np.ndarray  #: (n, 4) x0, y0, x1, y1 (half-open pixels, scissored)
    edge: np.ndarray  #: (n, 3, 3) per edge: start e, step e_dx, step e_dy
    attr: np.ndarray  #: (n, C, 3) per channel: start, dx, dy (raw, modulo 2**width)
    #: (n, 3, 2) snapped vertices (caller's order) the command was made from
    xy_fixed: np.ndarray = field(default=None)

    def __len__(self) -> int:
        return int(self.tri.shape[0])

    def fields(self) -> dict[str, np.ndarray]:
        """Field name -> (n,) int64 values, for :func:`sim.streams.pack`."""
        out = {n: self.bbox[:, k] for k, n in enumerate(("x0", "y0", "x1", "y1"))}
        for i in range(3):
            out[f"e{i}"], out[f"e{i}_dx"], out[f"e{i}_dy"] = (self.edge[:, i, k] for k in range(3))
        for c, a in enumerate(self.fmt.attrs):
            out[a.name] = self.attr[:, c, 0]
            out[f"{a.name}_dx"] = self.attr[:, c, 1]
            out[f"{a.name}_dy"] = self.attr[:, c, 2]
        return out

    def error_bound(self) -> np.ndarray:
        """(n,) worst-case iterator error in LSB of the iterator format: ``(1 + w + h)/2``
        for a w x h box (quantized start plus one quantized gradient per step)."""
        w = self.bbox[:, 2] - self.bbox[:, 0]
        h = self.bbox[:, 3] - self.bbox[:, 1]
        return (1 + (w - 1) + (h - 1)) / 2.0

    def select(self, idx) -> RasterCommands:
        """The commands at ``idx`` (e.g. a slice), same format."""
        xyf = None if self.xy_fixed is None else self.xy_fixed[idx]
        return RasterCommands(
            self.fmt, self.tri[idx], self.bbox[idx], self.edge[idx], self.attr[idx], xyf
        )


def _check_scissor(scissor, fmt: RasterFormat, source: str) -> tuple[int, int, int, int]:
    try:
        x0, y0, x1, y1 = (int(v) for v in scissor)
    except (TypeError, ValueError):
        raise SetupError(
            f"{source}: scissor must be (x0, y0, x1, y1) integers, not {scissor!r}"
        ) from None
    lim = fmt.max_pixel
    for name, v in zip(("x0", "y0", "x1", "y1"), (x0, y0, x1, y1)):
        if not 0 <= v <= lim:
            raise SetupError(
                f"{source}: scissor {name} = {v} is outside the {fmt.vertex_fmt} coordinate "
                f"range; allowed 0..{lim} (a wider coord_int_bits allows larger frames)"
            )
    return x0, y0, x1, y1


def gouraud_attributes(rgb, z=None, alpha=None) -> dict[str, np.ndarray]:
    """Per-vertex channel values for :data:`GOURAUD_ATTRS`: rgb (T, 3, 3) in [0, 1],
    z (T, 3) or None (iterated as 0), alpha (T, 3) or None (opaque)."""
    rgb = np.asarray(rgb, dtype=np.float64)
    t = rgb.shape[0]
    out = {"r": rgb[..., 0], "g": rgb[..., 1], "b": rgb[..., 2]}
    out["a"] = np.ones((t, 3)) if alpha is None else np.asarray(alpha, dtype=np.float64)
    out["z"] = np.zeros((t, 3)) if z is None else np.asarray(z, dtype=np.float64)
    return out


def perspective_attributes(st, w) -> dict[str, np.ndarray]:
    """S/W, T/W and 1/W per vertex (linear in screen space) for :data:`TEXTURE_ATTRS`:
    ``st`` (T, 3, 2) texel coordinates, ``w`` (T, 3) clip-space w (> 0)."""
    st = np.asarray(st, dtype=np.float64)
    w = np.asarray(w, dtype=np.float64)
    if np.any(~(w > 0)):
        raise SetupError(f"w must be > 0 at every vertex (smallest {np.nanmin(w):g})")
    return {"sw": st[..., 0] / w, "tw": st[..., 1] / w, "q": 1.0 / w}


def setup_triangles(
    xy,
    attrs: Mapping[str, np.ndarray],
    fmt: RasterFormat | None = None,
    scissor=None,
    source: str = "triangles",
) -> RasterCommands:
    """Screen-space triangles -> :class:`RasterCommands` (vectorized over triangles).

    ``xy``: (T, 3, 2) float pixel coordinates (origin top-left, y down). ``attrs``: one
    (T, 3) float array per channel of ``fmt.attrs`` (values before ``scale``). ``scissor``:
    half-open pixel rectangle ``(x0, y0, x1, y1)``, required (the frame). ``source`` names
    the input in error messages.
    """
    fmt = fmt or RasterFormat()
    if scissor is None:
        raise SetupError(f"{source}: a scissor rectangle (the frame) is required")
    sx0, sy0, sx1, sy1 = _check_scissor(scissor, fmt, source)
    xy = np.asarray(xy, dtype=np.float64)
    if xy.ndim != 3 or xy.shape[1:] != (3, 2):
        raise SetupError(f"{source}: xy must have shape (T, 3, 2), not {xy.shape}")
    t = xy.shape[0]
    names = [a.name for a in fmt.attrs]
    missing = [n for n in names if n not in attrs]
    extra = [n for n in attrs if n not in names]
    if missing or extra:
        raise SetupError(f"{source}: attributes given {sorted(attrs)}, the format iterates {names}")
    vals = []
    for a in fmt.attrs:
        v = np.asarray(attrs[a.name], dtype=np.float64)
        if v.shape != (t, 3):
            raise SetupError(
                f"{source}: attribute {a.name} must have shape ({t}, 3), not {v.shape}"
            )
        if not np.all(np.isfinite(v)):
            raise SetupError(f"{source}: attribute {a.name} has a non-finite value")
        vals.append(v * a.scale)

    sb = fmt.subpixel_bits
    unit = 1 << sb
    half = unit >> 1
    vf = fmt.vertex_fmt
    xyf = snap(xy, sb)
    if xyf.size:
        bad = np.nonzero((xyf < vf.min_int) | (xyf > vf.max_int))
        if bad[0].size:
            k, v, c = bad[0][0], bad[1][0], bad[2][0]
            raise SetupError(
                f"{source}: triangle {k} vertex {v} {'xy'[c]} = {xy[k, v, c]:g} px does not "
                f"fit the {vf} vertex format; allowed [{vf.min_value:g}, {vf.max_value:g}] "
                "(cut the triangle in geometry or use a wider coord_int_bits)"
            )

    X = xyf[..., 0]
    Y = xyf[..., 1]
    area2 = (X[:, 1] - X[:, 0]) * (Y[:, 2] - Y[:, 0]) - (Y[:, 1] - Y[:, 0]) * (X[:, 2] - X[:, 0])
    sign = np.sign(area2)
    # box of pixels whose centre (x*unit + half) lies within the vertices' extent
    bx0 = np.maximum(-((half - X.min(axis=1)) // unit), sx0)
    by0 = np.maximum(-((half - Y.min(axis=1)) // unit), sy0)
    bx1 = np.minimum((X.max(axis=1) - half) // unit + 1, sx1)
    by1 = np.minimum((Y.max(axis=1) - half) // unit + 1, sy1)
    keep = np.nonzero((area2 != 0) & (bx1 > bx0) & (by1 > by0))[0]
    X, Y, sign, a2 = X[keep], Y[keep], sign[keep], area2[keep]
    bx0, by0, bx1, by1 = bx0[keep], by0[keep], bx1[keep], by1[keep]
    n = keep.size

    # edge i runs v_i -> v_j; E = A (px - xi) + B (py - yi) is > 0 inside for either winding
    cx = bx0 * unit + half
    cy = by0 * unit + half
    edge = np.zeros((n, 3, 3), dtype=np.int64)
    for i in range(3):
        j = (i + 1) % 3
        A = -(Y[:, j] - Y[:, i]) * sign
        B = (X[:, j] - X[:, i]) * sign
        # top-left rule: a pixel centre exactly on an edge belongs to it only for a left edge
        # (E grows with x) or a top edge (horizontal, inside below); others need E >= 1
        top_left = (A > 0) | ((A == 0) & (B > 0))
        edge[:, i, 0] = A * (cx - X[:, i]) + B * (cy - Y[:, i]) - (~top_left).astype(np.int64)
        edge[:, i, 1] = A * unit
        edge[:, i, 2] = B * unit
    # the RTL looks up to 16 pixels right of the box for its span skip: check that range
    bw = bx1 - bx0
    bh = by1 - by0
    reach = np.abs(edge[:, :, 0]) + np.abs(edge[:, :, 1]) * (bw + 16)[:, None]
    reach += np.abs(edge[:, :, 2]) * bh[:, None]
    lim = 1 << (fmt.edge_width - 1)
    if n and reach.max() >= lim:  # cannot happen for in-range vertices; a guard, not a rule
        raise SetupError(f"{source}: edge function exceeds {fmt.edge_width} bits")

    attr = np.zeros((n, len(fmt.attrs), 3), dtype=np.int64)
    # plane of each channel through the snapped vertices, in pixel units
    px = X.astype(np.float64) / unit
    py = Y.astype(np.float64) / unit
    det = a2.astype(np.float64) / (unit * unit)
    dx1, dy1 = px[:, 1] - px[:, 0], py[:, 1] - py[:, 0]
    dx2, dy2 = px[:, 2] - px[:, 0], py[:, 2] - py[:, 0]
    ox = (cx - X[:, 0]).astype(np.float64) / unit  # box start relative to vertex 0
    oy = (cy - Y[:, 0]).astype(np.float64) / unit
    margin = (1 + bw + bh) / 2.0  # iterator error bound, LSB
    # box corners relative to the first pixel centre: a covered pixel lies inside the
    # triangle and inside the (scissored) box, so its value is bounded by the vertex
    # values and also by the values at the box's corner pixels; either bound suffices
    # (the box bound accepts triangles whose vertices lie far off screen in the guard band)
    corner_i = np.stack([np.zeros(n), bw - 1, np.zeros(n), bw - 1], axis=1).astype(np.float64)
    corner_j = np.stack([np.zeros(n), np.zeros(n), bh - 1, bh - 1], axis=1).astype(np.float64)
    for c, (a, v) in enumerate(zip(fmt.attrs, vals)):
        v = v[keep]
        scale = float(a.fmt.scale)
        lo = (a.fmt.min_int + margin) / scale
        hi = (a.fmt.max_int - margin) / scale
        d1 = v[:, 1] - v[:, 0]
        d2 = v[:, 2] - v[:, 0]
        gx = (d1 * dy2 - d2 * dy1) / det
        gy = (d2 * dx1 - d1 * dx2) / det
        start = v[:, 0] + gx * ox + gy * oy
        vert_bad = np.any((v < lo[:, None]) | (v > hi[:, None]), axis=1)
        corners = start[:, None] + gx[:, None] * corner_i + gy[:, None] * corner_j
        box_bad = np.any((corners < lo[:, None]) | (corners > hi[:, None]), axis=1)
        bad_tri = np.nonzero(vert_bad & box_bad)[0]
        if bad_tri.size:
            k = bad_tri[0]
            vert = int(np.argmax((v[k] < lo[k]) | (v[k] > hi[k])))
            raise SetupError(
                f"{source}: triangle {keep[k]} vertex {vert} attribute {a.name} = "
                f"{v[k, vert] / a.scale:g} does not fit {a.fmt} (scale {a.scale:g}); allowed "
                f"[{lo[k] / a.scale:g}, {hi[k] / a.scale:g}] at its vertices or at the "
                "corners of its on-screen box"
            )
        for k, q in enumerate((start, gx, gy)):
            raw = np.floor(q * scale + 0.5)
            # exact modulo 2**width in float first: |raw| may exceed int64 for a sliver
            m = float(1 << a.fmt.width)
            raw = raw - np.floor(raw / m) * m
            attr[:, c, k] = _wrap(raw.astype(np.int64), a.fmt.width)
    return RasterCommands(
        fmt=fmt,
        tri=keep.astype(np.int64),
        bbox=np.stack([bx0, by0, bx1, by1], axis=1).astype(np.int64),
        edge=edge,
        attr=attr,
        xy_fixed=xyf[keep],
    )


def setup_hw_scene(scene, fmt: RasterFormat | None = None, offset=(0.0, 0.0), scale: int = 1):
    """Commands of a :class:`model.hwscene.HwScene` pass (vertices moved by ``offset``
    pixels, then multiplied by ``scale``, as :func:`model.raster.render_hw_pass` does)."""
    fmt = fmt or RasterFormat()
    off = np.asarray(offset, dtype=np.float64).reshape(2)
    xy = (scene.xy + off) * scale
    w, h = scene.width * scale, scene.height * scale
    src = scene.name or "scene"
    if w > fmt.max_pixel or h > fmt.max_pixel:
        raise SetupError(
            f"{src}: frame {w}x{h} exceeds the {fmt.vertex_fmt} coordinate range of the "
            f"rasterizer (at most {fmt.max_pixel} pixels a side)"
        )
    return setup_triangles(
        xy, gouraud_attributes(scene.rgb, scene.z), fmt, (0, 0, w, h), source=src
    )
