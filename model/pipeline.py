"""The whole golden pipeline, float: scene -> frame, and each stage as a function on arrays.

Data flow of one pass (:func:`fragments` then :func:`shade_fragments`), for a full
:class:`model.scenes.Scene`:

1. **Vertices** (:func:`prepare`): every mesh's triangles gathered into one soup in draw
   order; vertex lighting (for ``gouraud``/``flat`` meshes) done once per scene.
2. **Geometry** (:func:`project`): world -> view (look-at) -> clip (perspective, D3D depth
   ``z_ndc = f/(f-n) * (1 - n/w)`` in [0, 1]); triangles crossing the near plane are
   clipped (1 or 2 triangles, attributes carried as weights of the original vertices);
   triangles wholly outside one frustum side plane are dropped; viewport to pixels
   (origin top-left, y down); optional back-face culling (counter-clockwise = front).
3. **Raster** (:func:`model.raster.visible_fragments`): snap to the sub-pixel grid, edge
   functions with the top-left rule, depth test less-than (buffer cleared to 1.0).
   Fragments outside depth [0, 1] are dropped (the far plane).
4. **Interpolation**: perspective-correct uv, normal, tangent, bitangent, world position
   (affine uv when the scene says ``perspective_correct: false``); Gouraud colours are
   interpolated screen-linearly, as the period's colour iterators did.
5. **Shading** (:mod:`model.shading`) and **texture** (:mod:`model.texture`), then
   **AA** (:func:`model.aa.render_with_aa`).

A :class:`model.hwscene.HwScene` goes to :func:`model.aa.render_hw_scene` directly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .aa import GoldenRender, aa_pattern, render_hw_scene, render_with_aa
from .errors import SetupError
from .hwscene import HwScene
from .lighting import lighting_terms, normalize
from .raster import snap, visible_fragments


@dataclass
class Fragments:
    """The visible fragments of one pass (after the depth test), per pixel, raster order.

    Contract fields: ``x``, ``y`` (n,) int64; ``depth`` (n,) float; ``uv`` (n, 2)
    texture coordinates (perspective-correct unless the scene says affine); ``rgb``
    (n, 3) Gouraud colour (HwScene: the vertex colours; full scene: the vertex-lit colour,
    clamped per vertex, interpolated screen-linearly); ``normal``, ``tangent``,
    ``bitangent`` (n, 3) interpolated world vectors (unnormalized); ``light_vec``
    (n, K, 3) surface->light (world, unnormalized; directional lights: -direction);
    ``view_vec`` (n, 3) surface->eye; ``material`` (n,) int index into scene.materials.

    Extra: ``tri`` (n,) triangle index in the prepared soup, ``position`` (n, 3) world
    position, ``shading`` (n,) index into SHADING_MODES, ``base_rgb``/``spec_rgb`` (n, 3)
    the Gouraud ambient+diffuse and specular parts separately, ``duv_dx``/``duv_dy``
    (n, 2) screen derivatives of uv (per pixel of this pass) for mip selection.
    """

    width: int
    height: int
    x: np.ndarray
    y: np.ndarray
    depth: np.ndarray
    uv: np.ndarray
    rgb: np.ndarray
    normal: np.ndarray
    tangent: np.ndarray
    bitangent: np.ndarray
    light_vec: np.ndarray
    view_vec: np.ndarray
    material: np.ndarray
    tri: np.ndarray | None = None
    position: np.ndarray | None = None
    shading: np.ndarray | None = None
    base_rgb: np.ndarray | None = None
    spec_rgb: np.ndarray | None = None
    duv_dx: np.ndarray | None = None
    duv_dy: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.x.shape[0])

    def to_frame(self, values, background) -> np.ndarray:
        bg = np.asarray(background, dtype=np.float64).reshape(-1)
        frame = np.empty((self.height, self.width, bg.shape[0]))
        frame[:] = bg
        frame[self.y, self.x] = values
        return frame


# ----------------------------------------------------------------------------- stage 1


@dataclass
class Prepared:
    """A full scene's triangle soup with everything that does not depend on the pass."""

    pos: np.ndarray  #: (T, 3, 3) world positions
    normal: np.ndarray  #: (T, 3, 3)
    tangent: np.ndarray  #: (T, 3, 3)
    bitangent: np.ndarray  #: (T, 3, 3)
    uv: np.ndarray  #: (T, 3, 2)
    material: np.ndarray  #: (T,) int
    shading: np.ndarray  #: (T,) int index into SHADING_MODES
    base_rgb: np.ndarray  #: (T, 3, 3) vertex-lit ambient+diffuse, clamped
    spec_rgb: np.ndarray  #: (T, 3, 3) vertex-lit specular, clamped


def light_vectors(scene, points) -> np.ndarray:
    """(n, K, 3) surface->light vectors at world points (n, 3), unnormalized."""
    n = points.shape[0]
    out = np.empty((n, len(scene.lights), 3))
    for k, light in enumerate(scene.lights):
        if light.kind == "point":
            out[:, k] = light.position - points
        else:
            out[:, k] = -light.direction
    return out


def light_colours(scene, points=None) -> np.ndarray:
    """Light colours IL: (K, 3), or (n, K, 3) at world ``points`` when a point light has
    distance attenuation ``1 / (c + l*d + q*d^2)`` (OpenGL's fixed-function form)."""
    base = np.array([li.color for li in scene.lights], dtype=np.float64).reshape(-1, 3)
    if points is None or not any(li.attenuation is not None for li in scene.lights):
        return base
    out = np.broadcast_to(base, (points.shape[0], *base.shape)).copy()
    for k, li in enumerate(scene.lights):
        if li.attenuation is not None and li.kind == "point":
            c, l, q = li.attenuation
            d = np.linalg.norm(li.position - points, axis=1)
            out[:, k] *= (1.0 / np.maximum(c + l * d + q * d * d, 1e-12))[:, None]
    return out


def prepare(scene) -> Prepared:
    """Stage 1: gather the meshes into one soup and light the vertices (once per scene)."""
    from .scenes import SHADING_MODES

    parts = {k: [] for k in ("pos", "normal", "tangent", "bitangent", "uv", "material",
                             "shading")}
    for mesh in scene.meshes:
        f = mesh.faces
        parts["pos"].append(mesh.positions[f])
        parts["normal"].append(mesh.normals[f])
        parts["tangent"].append(mesh.tangents[f])
        parts["bitangent"].append(mesh.bitangents[f])
        parts["uv"].append(mesh.uvs[f])
        parts["material"].append(np.full(f.shape[0], mesh.material, np.int64))
        parts["shading"].append(np.full(f.shape[0], SHADING_MODES.index(mesh.shading), np.int64))
    if not scene.meshes:
        z3 = np.zeros((0, 3, 3))
        return Prepared(z3, z3, z3, z3, np.zeros((0, 3, 2)), np.zeros(0, np.int64),
                        np.zeros(0, np.int64), z3, z3)
    cat = {k: np.concatenate(v) for k, v in parts.items()}
    t = cat["pos"].shape[0]
    base = np.zeros((t, 3, 3))
    spec = np.zeros((t, 3, 3))
    flat = SHADING_MODES.index("flat")
    lrgb = light_colours(scene)
    for mi, mat in enumerate(scene.materials):
        sel = np.nonzero(cat["material"] == mi)[0]
        if sel.size == 0:
            continue
        p = cat["pos"][sel].reshape(-1, 3)
        nrm = cat["normal"][sel].reshape(-1, 3)
        v = scene.camera.eye - p
        if lrgb.shape[0]:
            b, s = lighting_terms(nrm, light_vectors(scene, p), v, light_colours(scene, p),
                                  scene.ambient, mat,
                                  scene.specular_model)
        else:
            b = np.broadcast_to(mat.ambient * scene.ambient, p.shape).copy()
            s = np.zeros_like(p)
        base[sel] = np.clip(b, 0, 1).reshape(-1, 3, 3)
        spec[sel] = np.clip(s, 0, 1).reshape(-1, 3, 3)
    # flat shading: the colour lit at the triangle's first vertex, for the whole face
    fl = cat["shading"] == flat
    base[fl] = base[fl][:, :1]
    spec[fl] = spec[fl][:, :1]
    return Prepared(base_rgb=base, spec_rgb=spec, **cat)


# ----------------------------------------------------------------------------- stage 2


def view_matrix(camera) -> np.ndarray:
    """(3, 4) world -> view: x right, y up, z = distance along the view direction."""
    f = normalize(camera.target - camera.eye)
    r = normalize(np.cross(f, camera.up))
    u = np.cross(r, f)
    rot = np.stack([r, u, f])
    return np.concatenate([rot, -(rot @ camera.eye)[:, None]], axis=1)


def clip_coordinates(scene, pos) -> np.ndarray:
    """World positions (..., 3) to clip space (..., 4) = (x', y', z', w) with D3D depth:
    the visible volume is -w <= x', y' <= w, 0 <= z' <= w (z' = 0 on the near plane)."""
    cam = scene.camera
    vm = view_matrix(cam)
    v = pos @ vm[:, :3].T + vm[:, 3]
    ty = np.tan(np.radians(cam.fov_y) / 2)
    aspect = scene.width / scene.height
    d = v[..., 2]
    zc = (d - cam.near) * (cam.far / (cam.far - cam.near))
    return np.stack([v[..., 0] / (ty * aspect), v[..., 1] / ty, zc, d], axis=-1)


def clip_near(clip) -> tuple[np.ndarray, np.ndarray]:
    """Clip triangles (T, 3, 4) against the near plane z' >= 0.

    Returns ``(parent, weights)``: ``parent`` (T',) the source triangle of each output
    triangle, ``weights`` (T', 3, 3): output vertex j = sum_i weights[j, i] * source vertex i
    (clip space is linear, so every attribute follows the same weights). Order is kept."""
    d = clip[..., 2]
    inside = d >= 0
    count = inside.sum(axis=1)
    eye3 = np.eye(3)
    parents, weights = [], []
    keep = np.nonzero(count == 3)[0]
    parents.append(keep)
    weights.append(np.broadcast_to(eye3, (keep.size, 3, 3)))
    for n_in in (1, 2):
        idx = np.nonzero(count == n_in)[0]
        if idx.size == 0:
            continue
        ins = inside[idx]
        # rotate each triangle so that the odd vertex (the lone inside / lone outside one)
        # comes first; rotation keeps the winding
        odd = np.argmax(ins if n_in == 1 else ~ins, axis=1)
        perm = (odd[:, None] + np.arange(3)[None, :]) % 3
        dd = np.take_along_axis(d[idx], perm, axis=1)
        basis = eye3[perm]  # (m, 3, 3): row j = the original vertex at rotated position j
        a, b, c = basis[:, 0], basis[:, 1], basis[:, 2]
        tab = (dd[:, 0] / (dd[:, 0] - dd[:, 1]))[:, None]
        tac = (dd[:, 0] / (dd[:, 0] - dd[:, 2]))[:, None]
        pab = a + tab * (b - a)
        pac = a + tac * (c - a)
        if n_in == 1:  # a inside: one triangle a, ab, ac
            parents.append(idx)
            weights.append(np.stack([a, pab, pac], axis=1))
        else:  # a outside: quad ab, b, c, ac -> two triangles
            parents.append(np.repeat(idx, 2))
            w = np.empty((idx.size, 2, 3, 3))
            w[:, 0] = np.stack([pab, b, c], axis=1)
            w[:, 1] = np.stack([pab, c, pac], axis=1)
            weights.append(w.reshape(-1, 3, 3))
    parent = np.concatenate(parents)
    wts = np.concatenate([np.asarray(w).reshape(-1, 3, 3) for w in weights])
    order = np.argsort(parent, kind="stable")  # draw order = the original triangle order
    return parent[order], wts[order]


@dataclass
class Projected:
    """Screen-space triangles of one pass (after clipping, culling)."""

    parent: np.ndarray  #: (T',) index into the prepared soup
    weights: np.ndarray  #: (T', 3, 3) vertex weights of the parent's vertices
    xy: np.ndarray  #: (T', 3, 2) pixel coordinates (offset and scale applied)
    z: np.ndarray  #: (T', 3) z_ndc in [0, 1] on the visible range
    inv_w: np.ndarray  #: (T', 3) 1 / w


def project(scene, prep: Prepared, offset=(0.0, 0.0), scale: int = 1) -> Projected:
    """Stage 2: clip space, near clipping, trivial rejection, viewport, culling."""
    clip = clip_coordinates(scene, prep.pos)
    parent, wts = clip_near(clip)
    c = np.einsum("tji,tik->tjk", wts, clip[parent])
    # drop triangles wholly outside one side plane (their pixels would be off screen)
    w = c[..., 3]
    out = np.zeros(parent.shape, bool)
    for axis in (0, 1):
        out |= np.all(c[..., axis] > w, axis=1) | np.all(c[..., axis] < -w, axis=1)
    out |= np.all(c[..., 2] > w, axis=1)  # beyond the far plane
    keep = ~out
    parent, wts, c = parent[keep], wts[keep], c[keep]
    w = np.maximum(c[..., 3], 1e-30)
    inv_w = 1.0 / w
    off = np.asarray(offset, dtype=np.float64).reshape(2)
    sx = ((c[..., 0] * inv_w + 1.0) * 0.5 * scene.width + off[0]) * scale
    sy = ((1.0 - c[..., 1] * inv_w) * 0.5 * scene.height + off[1]) * scale
    xy = np.stack([sx, sy], axis=-1)
    z = c[..., 2] * inv_w
    if scene.cull != "none":
        e1 = xy[:, 1] - xy[:, 0]
        e2 = xy[:, 2] - xy[:, 0]
        area = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
        # y down: a counter-clockwise (front) triangle has negative area on screen
        keep = area < 0 if scene.cull == "back" else area > 0
        parent, wts, xy, z, inv_w = parent[keep], wts[keep], xy[keep], z[keep], inv_w[keep]
    limit = 1 << 26  # pixels: keeps the rasterizer's integer edge functions far from overflow
    if xy.size and np.abs(xy).max() > limit:
        raise SetupError(f"a triangle reaches {np.abs(xy).max():.3g} px off screen (limit "
                         f"{limit}); move the camera's near plane out or split the mesh")
    return Projected(parent, wts, xy, z, inv_w)


# ----------------------------------------------------------------------------- stage 3-4

#: Layout of the perspective-correct attribute block of a projected triangle's vertices.
_PERSP = (("uv", 2), ("pos", 3), ("normal", 3), ("tangent", 3), ("bitangent", 3))


def _screen_gradients(xy, q):
    """Plane gradients d/dx, d/dy (T, K) of per-vertex values q (T, 3, K) over screen
    triangles xy (T, 3, 2) (zero for degenerate triangles, which cover nothing anyway)."""
    e1 = xy[:, 1] - xy[:, 0]
    e2 = xy[:, 2] - xy[:, 0]
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    inv = np.divide(1.0, det, out=np.zeros_like(det), where=det != 0)[:, None]
    d1 = q[:, 1] - q[:, 0]
    d2 = q[:, 2] - q[:, 0]
    gx = (d1 * e2[:, 1:2] - d2 * e1[:, 1:2]) * inv
    gy = (d2 * e1[:, 0:1] - d1 * e2[:, 0:1]) * inv
    return gx, gy


def _weighted(tri_attr, t, w):
    """sum_i w_i * tri_attr[t, i] for per-triangle vertex blocks (T, 3, K): one gather."""
    a = tri_attr[t]
    return w[:, 0, None] * a[:, 0] + w[:, 1, None] * a[:, 1] + w[:, 2, None] * a[:, 2]


def _empty_fragments(width, height, k):
    z = np.zeros(0)
    z2 = np.zeros((0, 2))
    z3 = np.zeros((0, 3))
    zi = np.zeros(0, np.int64)
    return Fragments(width, height, zi, zi, z, z2, z3, z3, z3, z3, np.zeros((0, k, 3)), z3, zi,
                     zi, z3, zi, z3, z3, z2, z2)


def fragments(scene, offset=(0.0, 0.0), scale: int = 1, prep: Prepared | None = None) \
        -> Fragments:
    """The visible fragments of one pass (after the depth test), with every attribute the
    shading stages need. ``offset`` moves every vertex by that many pixels (AA jitter),
    ``scale`` renders ``scale`` times larger (ordered-grid supersampling)."""
    if isinstance(scene, HwScene):
        return _hw_fragments(scene, offset, scale)
    prep = prep if prep is not None else prepare(scene)
    width, height = scene.width * scale, scene.height * scale
    k = len(scene.lights)
    pj = project(scene, prep, offset, scale)
    if pj.parent.size == 0:
        return _empty_fragments(width, height, k)
    xy_fixed = snap(pj.xy, scene.subpixel_bits)
    vis = visible_fragments(xy_fixed, width, height, z=pj.z, compare="less", clear=1.0,
                            subpixel_bits=scene.subpixel_bits)
    keep = (vis.depth >= 0.0) & (vis.depth <= 1.0)
    t = vis.tri[keep]
    b = vis.bary[keep]
    parent = pj.parent[t]

    # vertex blocks of the projected (clipped) triangles: T' x 3 x K, small next to n
    def tri_block(arrays):
        a = np.concatenate([x[pj.parent] for x in arrays], axis=-1)
        return np.einsum("tji,tik->tjk", pj.weights, a)

    persp = tri_block([prep.uv, prep.pos, prep.normal, prep.tangent, prep.bitangent])
    affine = tri_block([prep.base_rgb, prep.spec_rgb])
    iw_tri = pj.inv_w if scene.perspective_correct else np.ones_like(pj.inv_w)
    bw = b * pj.inv_w[t]
    bw /= bw.sum(axis=1, keepdims=True)
    vals = _weighted(persp, t, bw)
    cols = [0]
    for _, width_k in _PERSP:
        cols.append(cols[-1] + width_k)
    uv, pos, normal, tangent, bitangent = (vals[:, cols[i]:cols[i + 1]] for i in range(5))
    if not scene.perspective_correct:  # affine texture mapping: uv screen-linear
        uv = _weighted(persp[..., :2], t, b)
    gouraud = _weighted(affine, t, b)
    base, spec = gouraud[:, :3], gouraud[:, 3:]
    # uv derivatives: u/w, v/w, 1/w are affine on screen
    q = np.concatenate([persp[..., :2] * iw_tri[..., None], iw_tri[..., None]], axis=-1)
    gx, gy = _screen_gradients(pj.xy, q)
    iw = np.einsum("ni,ni->n", b, iw_tri[t])
    duv_dx = (gx[t, :2] - uv * gx[t, 2:3]) / iw[:, None]
    duv_dy = (gy[t, :2] - uv * gy[t, 2:3]) / iw[:, None]
    return Fragments(
        width=width, height=height, x=vis.x[keep], y=vis.y[keep], depth=vis.depth[keep],
        uv=uv, rgb=np.clip(base + spec, 0, 1), normal=normal, tangent=tangent,
        bitangent=bitangent, light_vec=light_vectors(scene, pos),
        view_vec=scene.camera.eye - pos, material=prep.material[parent], tri=parent,
        position=pos, shading=prep.shading[parent], base_rgb=base, spec_rgb=spec,
        duv_dx=duv_dx, duv_dy=duv_dy,
    )


def _hw_fragments(scene: HwScene, offset, scale) -> Fragments:
    from .raster import SUBPIXEL_BITS

    w, h = scene.width * scale, scene.height * scale
    off = np.asarray(offset, dtype=np.float64).reshape(2)
    xy = snap((scene.xy + off) * scale, SUBPIXEL_BITS)
    vis = visible_fragments(xy, w, h, z=scene.z, compare="less", clear=1.0)
    n = len(vis)
    rgb = np.clip(np.einsum("ni,nic->nc", vis.bary, scene.rgb[vis.tri]), 0, 1)
    z3 = np.zeros((n, 3))
    return Fragments(w, h, vis.x, vis.y, vis.depth, np.zeros((n, 2)), rgb, z3, z3, z3,
                     np.zeros((n, 0, 3)), z3, np.zeros(n, np.int64), tri=vis.tri)


# ----------------------------------------------------------------------------- passes


def render_pass(scene, offset=(0.0, 0.0), scale: int = 1, prep: Prepared | None = None) \
        -> np.ndarray:
    """One pass: an (H*scale, W*scale, 3) float frame in [0, 1]."""
    from .shading import shade_fragments

    if isinstance(scene, HwScene):
        from .raster import render_hw_pass

        return render_hw_pass(scene, offset, scale)
    prep = prep if prep is not None else prepare(scene)
    frags = fragments(scene, offset, scale, prep)
    return frags.to_frame(shade_fragments(scene, frags), scene.background)


def render_golden(scene, keep_passes: bool = False, seed: int = 0) -> GoldenRender:
    """The float golden frame of a HwScene or a full Scene, with the scene's AA mode."""
    if isinstance(scene, HwScene):
        return render_hw_scene(scene, keep_passes=keep_passes, seed=seed)
    prep = prepare(scene)
    return render_with_aa(lambda off, scale: render_pass(scene, off, scale, prep),
                          aa_pattern(scene.aa, seed), keep_passes=keep_passes)
