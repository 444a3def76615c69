"""Float golden rasterization: snapping, integer edge functions, top-left rule, depth buffer,
perspective-correct interpolation.

Exactly what an integer rasterizer must reproduce (GR's RTL compares with this):

1. **Snapping.** A vertex in pixel units becomes the integer ``floor(v * 2**b + 0.5)``
   (:func:`snap`; ``b`` = ``subpixel_bits``, default 4 as the Voodoo's 12.4). Everything
   after snapping is integer arithmetic, so coverage is exact.
2. **Sample points.** Pixel ``(x, y)`` is sampled at its centre ``(x + 0.5, y + 0.5)``,
   i.e. ``(2x + 1) * 2**(b-1)`` in snapped units. The code works in units of
   ``2**-(b+1)`` pixel (snapped coordinates doubled, centre ``(2x + 1) * 2**b``) so that
   ``b = 0`` is exact too; doubling scales every edge function by 4 and changes no sign.
3. **Edge functions.** With snapped vertices ``v0, v1, v2`` and
   ``E(a, b, p) = (b.x - a.x) * (p.y - a.y) - (b.y - a.y) * (p.x - a.x)``,
   ``area = E(v0, v1, v2)``. ``area == 0``: degenerate, covers nothing. ``area < 0``:
   the triangle is treated as if ``v1`` and ``v2`` were swapped (both windings are drawn;
   implemented by negating every edge function, ``-E(a, b, p) = E(b, a, p)``; the
   barycentric weights are reported for the caller's vertex order). With ``area > 0``
   (clockwise on the y-down screen) ``w0 = E(v1, v2, p)``, ``w1 = E(v2, v0, p)``,
   ``w2 = E(v0, v1, p)`` (``w0 + w1 + w2 = area``); ``w_i`` belongs to the edge opposite
   vertex ``i``.
4. **Top-left rule** (D3D10). For that positive orientation an edge ``a -> b`` with
   ``dx = b.x - a.x``, ``dy = b.y - a.y`` is a *top* edge when ``dy == 0 and dx > 0``
   (exactly horizontal, the third vertex below it) and a *left* edge when ``dy < 0``.
   A pixel is covered when every ``w_i > 0``, or ``w_i == 0`` on a top or left edge:
   ``w_i >= 0`` for top-left edges and ``w_i >= 1`` for the others. Two triangles sharing
   an edge therefore cover each pixel on it exactly once.
5. **Barycentric weights** ``bary_i = w_i / area`` (float64, of the snapped vertices),
   at the pixel centre.
6. **Scissor** ``(x0, y0, x1, y1)``: half-open pixel rectangle, default the whole frame.

Coverage comes out in raster order (y, then x). Rasterization is vectorized per batch of
triangles: triangles are grouped by the power-of-two size of their bounding box and each
group is evaluated on one ``(T, h, w)`` NumPy grid, so thousands of small triangles cost a
few array operations rather than a Python loop each.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import AkcelError, SetupError

SUBPIXEL_BITS = 4
#: Snapped coordinates must stay below this magnitude: doubled, their differences stay below
#: 2**31, so every edge-function product is below 2**62 and every sum fits int64 exactly
#: (2**25 pixels with 4 sub-pixel bits, 8192 pixels with the maximum 16).
MAX_SNAPPED = 1 << 29
#: Depth compare functions (OpenGL / D3D names; the new fragment's depth is the left operand).
DEPTH_COMPARES = ("never", "less", "lequal", "equal", "greater", "gequal", "notequal", "always")
#: Grid cells (triangles x bounding-box pixels) evaluated per NumPy batch.
_BATCH_CELLS = 1 << 20
#: Bounding boxes larger than this many pixels are rasterized one triangle at a time on
#: their exact box (padding them to a power of two would waste too much).
_BIG_BOX = 4096
_NEVER = np.int64(1) << 62  # a threshold no edge function reaches


class RasterError(AkcelError):
    """A rasterizer argument is outside its documented range."""


@dataclass
class Coverage:
    """The pixels one triangle covers, in raster order (y then x)."""

    x: np.ndarray  #: (n,) int64 pixel column
    y: np.ndarray  #: (n,) int64 pixel row
    bary: np.ndarray  #: (n, 3) float64 weights of the 3 (snapped) vertices at the centre

    def __len__(self) -> int:
        return int(self.x.shape[0])


@dataclass
class TriangleFragments:
    """Every fragment of a batch of triangles, sorted by triangle then raster order."""

    tri: np.ndarray  #: (n,) int64 index of the triangle in the batch (= draw order)
    x: np.ndarray  #: (n,) int64
    y: np.ndarray  #: (n,) int64
    bary: np.ndarray  #: (n, 3) float64

    def __len__(self) -> int:
        return int(self.x.shape[0])


@dataclass
class VisibleFragments:
    """The winning fragment of every covered pixel after the depth test, in raster order."""

    width: int
    height: int
    tri: np.ndarray  #: (n,) int64 triangle index
    x: np.ndarray  #: (n,) int64
    y: np.ndarray  #: (n,) int64
    bary: np.ndarray  #: (n, 3) float64
    depth: np.ndarray  #: (n,) float64 screen-linear interpolated z (0 without z)

    def __len__(self) -> int:
        return int(self.x.shape[0])

    def id_buffer(self) -> np.ndarray:
        """(H, W) int64 triangle index per pixel, -1 where nothing was drawn."""
        ids = np.full((self.height, self.width), -1, dtype=np.int64)
        ids[self.y, self.x] = self.tri
        return ids

    def to_frame(self, values: np.ndarray, background) -> np.ndarray:
        """Scatter per-fragment ``values`` (n, C) into an (H, W, C) frame over ``background``."""
        values = np.asarray(values, dtype=np.float64)
        bg = np.asarray(background, dtype=np.float64).reshape(-1)
        frame = np.empty((self.height, self.width, bg.shape[0]), dtype=np.float64)
        frame[:] = bg
        frame[self.y, self.x] = values
        return frame


def snap(xy, subpixel_bits: int = SUBPIXEL_BITS) -> np.ndarray:
    """Pixel coordinates to the sub-pixel grid: int64 ``floor(xy * 2**bits + 0.5)``."""
    if not isinstance(subpixel_bits, int | np.integer) or not 0 <= subpixel_bits <= 16:
        raise RasterError(f"subpixel_bits = {subpixel_bits!r}: allowed 0..16")
    scaled = np.asarray(xy, dtype=np.float64) * float(1 << int(subpixel_bits))
    if not np.all(np.isfinite(scaled)):
        raise SetupError("vertex coordinates: non-finite value cannot be snapped")
    if scaled.size and np.abs(scaled).max() >= MAX_SNAPPED:
        bad = float(np.abs(scaled).max()) / (1 << int(subpixel_bits))
        raise SetupError(
            f"vertex coordinate {bad:g} px is too large to rasterize; allowed |v| < "
            f"{MAX_SNAPPED / (1 << int(subpixel_bits)):g} px"
        )
    return np.floor(scaled + 0.5).astype(np.int64)


def _scissor(scissor, width: int, height: int) -> tuple[int, int, int, int]:
    if not (isinstance(width, int | np.integer) and isinstance(height, int | np.integer)):
        raise RasterError(f"frame size must be integers, not {width!r} x {height!r}")
    if width < 1 or height < 1:
        raise RasterError(f"frame size {width} x {height}: width and height must be >= 1")
    if scissor is None:
        return 0, 0, int(width), int(height)
    try:
        x0, y0, x1, y1 = (int(v) for v in scissor)
    except (TypeError, ValueError):
        raise RasterError(f"scissor must be (x0, y0, x1, y1) integers, not {scissor!r}") from None
    # clamp to the frame: a scissor larger than the frame just means "the whole frame"
    return max(0, x0), max(0, y0), min(int(width), x1), min(int(height), y1)


def _pow2ceil(n: np.ndarray) -> np.ndarray:
    n = np.maximum(n, 1)
    return (1 << np.ceil(np.log2(n)).astype(np.int64)).astype(np.int64)


def _raster_group(v, sgn, area, x0, y0, x1, y1, gh: int, gw: int, unit: int):
    """Edge-function test of triangles ``v`` (T, 3, 2) (doubled snapped units; ``sgn`` the sign
    of each signed area, ``area`` its magnitude) on a (gh, gw) grid anchored at each bounding
    box corner ``(x0, y0)``; returns the fragments as (triangle-in-group, x, y, w (n, 3)),
    each triangle's in raster order.

    A negative triangle's edge functions are negated: ``-E(a, b, p) = E(b, a, p)`` is the
    same as swapping two vertices (module docstring) but keeps the caller's vertex order, so
    the weights need no reordering; the top-left test uses the reversed edge direction.

    Each edge function is separable, ``E = dx * (cy - ay) - dy * (cx - ax)`` = a row term
    plus a column term, so the (T, gh, gw) test is one broadcast compare per edge:
    ``col >= bias - row``."""
    px = x0[:, None] + np.arange(gw, dtype=np.int64)[None, :]  # (T, gw) pixel columns
    py = y0[:, None] + np.arange(gh, dtype=np.int64)[None, :]  # (T, gh) pixel rows
    cx = (2 * px + 1) * unit  # pixel centres in doubled snapped units
    cy = (2 * py + 1) * unit
    rows, cols = [], []
    inside = None
    for i in range(3):
        a = v[:, (i + 1) % 3]
        b = v[:, (i + 2) % 3]
        dx = (sgn * (b[:, 0] - a[:, 0]))[:, None]  # direction of the positive-area edge
        dy = (sgn * (b[:, 1] - a[:, 1]))[:, None]
        row = dx * (cy - a[:, 1, None])  # (T, gh)
        col = -dy * (cx - a[:, 0, None])  # (T, gw)
        # top-left rule: w == 0 counts only on top (dy == 0, dx > 0) or left (dy < 0) edges
        top_left = (dy < 0) | ((dy == 0) & (dx > 0))
        thr = np.where(top_left, 0, 1) - row
        if i == 0:  # the padding outside the real bounding box never passes
            thr = np.where(py < y1[:, None], thr, _NEVER)
            col_test = np.where(px < x1[:, None], col, -_NEVER)
        else:
            col_test = col
        hit = col_test[:, None, :] >= thr[:, :, None]
        inside = hit if inside is None else inside & hit
        rows.append(row)
        cols.append(col)
    t, yy, xx = np.nonzero(inside)
    w = np.empty((t.size, 3), np.int64)
    for i in (1, 2):
        w[:, i] = rows[i][t, yy] + cols[i][t, xx]
    w[:, 0] = area[t] - w[:, 1] - w[:, 2]  # the three always sum to the area
    return t, px[t, xx], py[t, yy], w


def _raster_spans(v, sgn, area, x0, y0, x1, y1, unit: int):
    """Span rasterization of triangles ``v`` (T, 3, 2) (same arguments as
    :func:`_raster_group`): for every row of every bounding box, each edge's inequality
    ``w_i(x) >= bias_i`` is linear in x, so the covered run ``[lo, hi]`` follows from an
    exact integer floor division; the runs are then expanded into fragments. Returns
    (triangle, x, y, w (n, 3)) sorted by triangle, then y, then x; no wasted cells."""
    bh = y1 - y0
    nrows = int(bh.sum())
    row_t = np.repeat(np.arange(v.shape[0]), bh)
    row_y = y0[row_t] + (np.arange(nrows) - np.repeat(np.cumsum(bh) - bh, bh))
    cy = (2 * row_y + 1) * unit
    lo = x0[row_t].copy()
    hi = x1[row_t] - 1
    cs, dys = [], []
    for i in range(3):
        a = v[:, (i + 1) % 3]
        b = v[:, (i + 2) % 3]
        dx = sgn * (b[:, 0] - a[:, 0])  # direction of the positive-area edge
        dy = sgn * (b[:, 1] - a[:, 1])
        bias = np.where((dy < 0) | ((dy == 0) & (dx > 0)), 0, 1)  # top-left rule
        # w(px) = c - 2*unit*dy*px on this row, with c = dx*(cy - ay) + dy*(ax - unit)
        c = dx[row_t] * (cy - a[row_t, 1]) + (dy * (a[:, 0] - unit))[row_t]
        num = c - bias[row_t]  # covered iff num - 2*unit*dy*px >= 0
        dyr = dy[row_t]
        den = 2 * unit * np.maximum(np.abs(dyr), 1)
        q = np.floor_divide(num, den)
        hi = np.where(dyr > 0, np.minimum(hi, q), hi)  # px <= num / den
        lo = np.where(dyr < 0, np.maximum(lo, -q), lo)  # px >= ceil(-num / den)
        hi = np.where((dyr == 0) & (num < 0), lo - 1, hi)  # horizontal edge: all or none
        cs.append(c)
        dys.append(dyr)
    length = np.maximum(hi - lo + 1, 0)
    n = int(length.sum())
    frag_row = np.repeat(np.arange(nrows), length)
    x = lo[frag_row] + (np.arange(n) - np.repeat(np.cumsum(length) - length, length))
    t = row_t[frag_row]
    w = np.empty((n, 3), np.int64)
    for i in (1, 2):
        w[:, i] = cs[i][frag_row] - 2 * unit * dys[i][frag_row] * x
    w[:, 0] = area[t] - w[:, 1] - w[:, 2]
    return t, x, row_y[frag_row], w


def _coverage(xy_fixed, width, height, subpixel_bits, scissor, method="spans"):
    """Fragments of a batch: (tri, x, y, w (n, 3) edge values in the caller's vertex order,
    area (T,) positive) or None when nothing is covered. ``method="spans"`` (default) returns
    them sorted by (tri, y, x); ``"grid"`` (the bounding-box grid, kept as an independent
    cross-check) unsorted."""
    sx0, sy0, sx1, sy1 = _scissor(scissor, width, height)
    v = np.asarray(xy_fixed)
    if v.ndim != 3 or v.shape[1:] != (3, 2):
        raise RasterError(f"xy_fixed must have shape (T, 3, 2), not {v.shape}")
    if not np.issubdtype(v.dtype, np.integer):
        raise RasterError(f"xy_fixed must be snapped integers (see snap()), not {v.dtype}")
    v = v.astype(np.int64)
    if v.size and np.abs(v).max() >= MAX_SNAPPED:
        raise SetupError(f"snapped vertex {int(np.abs(v).max())} exceeds {MAX_SNAPPED}")
    if v.shape[0] == 0 or sx0 >= sx1 or sy0 >= sy1:
        return None
    unit = 1 << int(subpixel_bits)
    v2 = 2 * v
    e1 = v2[:, 1] - v2[:, 0]
    e2 = v2[:, 2] - v2[:, 0]
    area = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    sgn = np.where(area < 0, -1, 1).astype(np.int64)
    area = np.abs(area)

    # bounding boxes in pixels whose centres may be inside, clipped to the scissor
    lo = v2.min(axis=1)
    hi = v2.max(axis=1)
    # centre (2x+1)*unit >= lo  <=>  x >= (lo/unit - 1)/2 ; conservative floor/ceil is enough
    bx0 = np.maximum(np.floor_divide(lo[:, 0] // unit - 1, 2), sx0)
    by0 = np.maximum(np.floor_divide(lo[:, 1] // unit - 1, 2), sy0)
    bx1 = np.minimum(np.floor_divide(hi[:, 0] // unit, 2) + 1, sx1)
    by1 = np.minimum(np.floor_divide(hi[:, 1] // unit, 2) + 1, sy1)
    live = (area > 0) & (bx1 > bx0) & (by1 > by0)
    idx = np.nonzero(live)[0]
    if idx.size == 0:
        return None
    if method == "spans":
        # chunks of about _BATCH_CELLS bounding-box rows bound the temporary arrays
        rows = np.cumsum(by1[idx] - by0[idx])
        cuts = np.searchsorted(rows, np.arange(_BATCH_CELLS, int(rows[-1]), _BATCH_CELLS))
        parts = []
        for sel in np.split(idx, np.unique(cuts)):
            if sel.size:
                t, x, y, w = _raster_spans(
                    v2[sel], sgn[sel], area[sel], bx0[sel], by0[sel], bx1[sel], by1[sel], unit
                )
                parts.append((sel[t], x, y, w))
        if len(parts) == 1:
            return (*parts[0], area)
        return tuple(np.concatenate([p[k] for p in parts]) for k in range(4)) + (area,)
    bw = bx1[idx] - bx0[idx]
    bh = by1[idx] - by0[idx]
    big = bw * bh > _BIG_BOX
    gw = _pow2ceil(bw)
    gh = _pow2ceil(bh)

    parts = []  # (tri, x, y, w)

    def run(sel, h, w):
        t, x, y, ww = _raster_group(
            v2[sel], sgn[sel], area[sel], bx0[sel], by0[sel], bx1[sel], by1[sel], h, w, unit
        )
        parts.append((sel[t], x, y, ww))

    for k in np.nonzero(big)[0]:
        run(idx[k : k + 1], int(bh[k]), int(bw[k]))
    small = ~big
    if np.any(small):
        keys = gh[small] * (1 << 20) + gw[small]
        sidx = idx[small]
        for key in np.unique(keys):
            members = sidx[keys == key]
            h, w = int(key >> 20), int(key & ((1 << 20) - 1))
            per = max(1, _BATCH_CELLS // (h * w))
            for s in range(0, members.size, per):
                run(members[s : s + per], h, w)
    if len(parts) == 1:
        return (*parts[0], area)
    return tuple(np.concatenate([p[k] for p in parts]) for k in range(4)) + (area,)


def _empty_fragments() -> TriangleFragments:
    zi = np.zeros(0, np.int64)
    return TriangleFragments(zi, zi, zi, np.zeros((0, 3)))


def rasterize_triangles(
    xy_fixed,
    width: int,
    height: int,
    subpixel_bits: int = SUBPIXEL_BITS,
    scissor=None,
    method: str = "spans",
) -> TriangleFragments:
    """Rasterize a batch of snapped triangles (T, 3, 2) int64; fragments sorted by triangle,
    then raster order. Same rules as :func:`rasterize_triangle` (see the module docstring).

    ``method``: ``spans`` (per-row covered runs from exact integer divisions, the fast
    default) or ``grid`` (every bounding-box pixel tested, an independent implementation of
    the same rules that the tests compare with)."""
    if method not in ("spans", "grid"):
        raise RasterError(f"method = {method!r}: allowed spans, grid")
    cov = _coverage(xy_fixed, width, height, subpixel_bits, scissor, method)
    if cov is None:
        return _empty_fragments()
    tri, x, y, w, area = cov
    if method == "grid":
        order = np.argsort((tri * int(height) + y) * int(width) + x)
        tri, x, y, w = tri[order], x[order], y[order], w[order]
    bary = w.astype(np.float64) / area[tri, None].astype(np.float64)
    return TriangleFragments(tri=tri, x=x, y=y, bary=bary)


def rasterize_triangle(
    xy_fixed, width: int, height: int, subpixel_bits: int = SUBPIXEL_BITS, scissor=None
) -> Coverage:
    """The pixels one snapped triangle (3, 2) int64 covers, in raster order, with barycentric
    weights. Rules: see the module docstring (pixel centres at +0.5, top-left rule, either
    winding, degenerate covers nothing, scissor = half-open ``(x0, y0, x1, y1)``)."""
    v = np.asarray(xy_fixed)
    if v.shape != (3, 2):
        raise RasterError(f"xy_fixed must have shape (3, 2), not {v.shape}")
    f = rasterize_triangles(v[None], width, height, subpixel_bits, scissor)
    return Coverage(x=f.x, y=f.y, bary=f.bary)


def _check_compare(compare: str) -> str:
    if compare not in DEPTH_COMPARES:
        raise RasterError(f"depth compare {compare!r}: allowed {', '.join(DEPTH_COMPARES)}")
    return compare


_CMP = {
    "never": lambda d, b: np.zeros(d.shape, bool),
    "less": np.less,
    "lequal": np.less_equal,
    "equal": np.equal,
    "greater": np.greater,
    "gequal": np.greater_equal,
    "notequal": np.not_equal,
    "always": lambda d, b: np.ones(d.shape, bool),
}


def _group_starts(keys_sorted: np.ndarray) -> np.ndarray:
    """Boolean mask of the first element of each run of equal keys."""
    m = np.ones(keys_sorted.shape, bool)
    m[1:] = keys_sorted[1:] != keys_sorted[:-1]
    return m


def _last_per_group(hit: np.ndarray, group: np.ndarray) -> np.ndarray:
    """Positions of the last True of each group (groups contiguous and ascending)."""
    idx = np.nonzero(hit)[0]
    g = group[idx]
    keep = np.ones(idx.shape, bool)
    keep[:-1] = g[1:] != g[:-1]
    return idx[keep]


class DepthBuffer:
    """A float depth buffer with test and write, resolving a whole batch of fragments at once.

    ``compare`` is one of :data:`DEPTH_COMPARES`; a fragment passes when
    ``compare(fragment_depth, stored_depth)``. ``write``: passing fragments store their
    depth. :meth:`resolve` gives exactly the result of testing the fragments one by one in
    draw order (proved per compare in docs/arch/golden-raster.md), but vectorized.
    """

    def __init__(
        self, width: int, height: int, compare: str = "less", clear: float = 1.0, write=True
    ):
        _scissor(None, width, height)
        self.width, self.height = int(width), int(height)
        self.compare = _check_compare(compare)
        self.write = bool(write)
        self.values = np.full((self.height, self.width), float(clear), dtype=np.float64)

    def resolve(self, x, y, depth, order=None) -> np.ndarray:
        """Indices (into the given fragment arrays) of the fragment that ends up in each pixel
        (the last one that passed), sorted by pixel in raster order; updates the buffer.

        ``order``: draw order of each fragment (default: the array order). Within one pixel
        the orders must be distinct (one fragment per triangle per pixel)."""
        x = np.asarray(x, np.int64)
        y = np.asarray(y, np.int64)
        d = np.asarray(depth, np.float64)
        n = x.shape[0]
        if n == 0 or self.compare == "never":
            return np.zeros(0, np.int64)
        pix = y * self.width + x
        order = np.arange(n, dtype=np.int64) if order is None else np.asarray(order, np.int64)
        flat = self.values.reshape(-1)
        cmp = self.compare
        if cmp == "notequal" and self.write:
            win = self._resolve_notequal(pix, d, order, flat)
        else:
            # no sort: per-pixel extremes by unbuffered scatter (ufunc.at), then the winner of
            # each pixel is the fragment holding the extreme draw order among the candidates
            stored = flat[pix]
            if not self.write or cmp in ("equal", "always"):
                # the stored depth does not change between fragments (or every fragment
                # overwrites it): each passes against the initial value; the last one wins
                cand = _CMP[cmp](d, stored)
                last = True
            else:
                # less / greater: the first fragment reaching the extreme depth wins; lequal /
                # gequal: the last one at it; it wins only if it passes the initial value
                low = cmp in ("less", "lequal")
                ext = np.full(flat.shape, np.inf if low else -np.inf)
                (np.minimum if low else np.maximum).at(ext, pix, d)
                cand = (d == ext[pix]) & _CMP[cmp](d, stored)
                last = cmp in ("lequal", "gequal")
            pc, oc = pix[cand], order[cand]
            best = np.full(flat.shape, -1 if last else np.iinfo(np.int64).max, np.int64)
            (np.maximum if last else np.minimum).at(best, pc, oc)
            chosen = np.nonzero(cand)[0][oc == best[pc]]
            # one winner per pixel: scatter into a pixel-indexed slot to get raster order
            slot = np.full(flat.shape, -1, np.int64)
            slot[pix[chosen]] = chosen
            win = slot[slot >= 0]
        if self.write and cmp != "equal":
            flat[pix[win]] = d[win]
        return win

    @staticmethod
    def _resolve_notequal(pix, d, order, flat):
        # the stored depth after fragment k is always d_k (a failing one has d_k == stored), so
        # fragment k passes iff d_k != d_{k-1} (d_0 = the initial value): needs pixel order
        s = np.lexsort((order, pix))
        ps, ds = pix[s], d[s]
        first = _group_starts(ps)
        group = np.cumsum(first) - 1
        stored = flat[ps]
        prev = np.where(first, stored, np.roll(ds, 1))
        return s[_last_per_group(ds != prev, group)]


def visible_fragments(
    xy_fixed,
    width: int,
    height: int,
    z=None,
    compare: str = "less",
    clear: float = 1.0,
    depth_buffer: DepthBuffer | None = None,
    subpixel_bits: int = SUBPIXEL_BITS,
    scissor=None,
) -> VisibleFragments:
    """Rasterize triangles (T, 3, 2) snapped, in draw order, through a depth test.

    ``z`` (T, 3) per-vertex depth, interpolated linearly in screen space (as z/w is), or
    None: no depth test, later triangles overwrite earlier ones. ``depth_buffer``: an
    existing :class:`DepthBuffer` to test against and update (e.g. across draw calls);
    otherwise a new one with ``compare`` and ``clear``. Returns the winner per pixel."""
    nt = np.asarray(xy_fixed).shape[0] if np.ndim(xy_fixed) == 3 else -1
    if z is not None:
        zz = np.asarray(z, np.float64)
        if zz.shape != (nt, 3):
            raise RasterError(f"z must have shape ({nt}, 3), not {zz.shape}")
        db = depth_buffer or DepthBuffer(width, height, compare, clear)
        if (db.width, db.height) != (int(width), int(height)):
            raise RasterError(
                f"depth buffer is {db.width}x{db.height}, the frame is {width}x{height}"
            )
    cov = _coverage(xy_fixed, width, height, subpixel_bits, scissor)
    if cov is None:
        zi = np.zeros(0, np.int64)
        return VisibleFragments(int(width), int(height), zi, zi, zi, np.zeros((0, 3)), np.zeros(0))
    tri, x, y, w, area = cov
    inv_area = 1.0 / np.maximum(area, 1).astype(np.float64)  # degenerate ones have no fragments
    if z is None:
        # no depth test: the last triangle drawn at a pixel wins
        depth = np.zeros(tri.shape[0])
        win = DepthBuffer(width, height, "always", 0.0, write=False).resolve(x, y, depth, tri)
    else:
        # z0 + w1 * dz1/area + w2 * dz2/area: per-triangle gradients, exact for constant z
        g1 = (zz[:, 1] - zz[:, 0]) * inv_area
        g2 = (zz[:, 2] - zz[:, 0]) * inv_area
        depth = zz[tri, 0] + w[:, 1] * g1[tri] + w[:, 2] * g2[tri]
        win = db.resolve(x, y, depth, tri)
    tw = tri[win]
    bary = w[win].astype(np.float64) * inv_area[tw, None]
    return VisibleFragments(
        width=int(width),
        height=int(height),
        tri=tw,
        x=x[win],
        y=y[win],
        bary=bary,
        depth=depth[win],
    )


def _lerp3(b: np.ndarray, a: np.ndarray) -> np.ndarray:
    """``sum_i b_i a_i`` (b (n, 3) summing to 1, a (n, 3, K)) written as
    ``a_0 + b_1 (a_1 - a_0) + b_2 (a_2 - a_0)`` (start value plus gradients, as the hardware
    iterates it): a constant attribute comes out exactly constant, so equal depths tie."""
    return a[:, 0] + b[:, 1, None] * (a[:, 1] - a[:, 0]) + b[:, 2, None] * (a[:, 2] - a[:, 0])


def interpolate(bary, attrs, inv_w=None, affine: bool = False) -> np.ndarray:
    """Interpolate per-vertex attributes at fragments.

    ``bary``: a :class:`Coverage`/fragments object or an (n, 3) array. ``attrs``: (3, K) for
    one triangle or (n, 3, K) per fragment (e.g. ``attrs[frags.tri]``); a trailing K may be
    omitted ((3,) or (n, 3)). ``inv_w``: 1/w of the vertices, (3,) or (n, 3): perspective-
    correct ``sum(b_i a_i / w_i) / sum(b_i / w_i)``; ``None`` or ``affine=True``: screen-linear
    ``sum(b_i a_i)`` (what affine texture mapping of the period did). Returns (n, K)."""
    b = np.asarray(getattr(bary, "bary", bary), dtype=np.float64)
    a = np.asarray(attrs, dtype=np.float64)
    squeeze = False
    if a.ndim == 1 or (a.ndim == 2 and a.shape[0] != 3):
        a = a[..., None]
        squeeze = True
    if a.ndim == 2:
        a = np.broadcast_to(a, (b.shape[0], *a.shape))
    if a.shape[:2] != (b.shape[0], 3):
        raise RasterError(f"attrs shape {np.shape(attrs)} does not match {b.shape[0]} fragments")
    if inv_w is None or affine:
        out = _lerp3(b, a)
    else:
        iw = np.broadcast_to(np.asarray(inv_w, np.float64), b.shape)
        bw = b * iw
        bw = bw / bw.sum(axis=1, keepdims=True)
        out = _lerp3(bw, a)
    return out[:, 0] if squeeze else out


def render_hw_pass(
    scene, offset=(0.0, 0.0), scale: int = 1, subpixel_bits: int = SUBPIXEL_BITS
) -> np.ndarray:
    """One pass of a :class:`model.hwscene.HwScene`: an (H*scale, W*scale, 3) float64 frame.

    Every vertex is moved by ``+offset`` pixels, then multiplied by ``scale`` (ordered-grid
    supersampling), then snapped; Gouraud colour = barycentric-weighted vertex RGB; depth
    test less-than against 1.0 when the scene has z, else later triangles overwrite."""
    if not isinstance(scale, int | np.integer) or not 1 <= scale <= 16:
        raise RasterError(f"scale = {scale!r}: allowed integers 1..16")
    off = np.asarray(offset, dtype=np.float64).reshape(2)
    w, h = scene.width * int(scale), scene.height * int(scale)
    xy = snap((scene.xy + off) * scale, subpixel_bits)
    vis = visible_fragments(
        xy, w, h, z=scene.z, compare="less", clear=1.0, subpixel_bits=subpixel_bits
    )
    rgb = _lerp3(vis.bary, scene.rgb[vis.tri])
    return vis.to_frame(np.clip(rgb, 0.0, 1.0), scene.background)
