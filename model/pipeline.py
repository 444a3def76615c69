"""The whole golden pipeline, float: scene -> frame, and each stage as a function on arrays.

Data flow of one pass (:func:`fragments` then :func:`shade_fragments`), for a full
:class:`model.scenes.Scene`:

1. **Vertices** (:func:`prepare`): every mesh's triangles gathered into one soup in draw
   order; vertex lighting (for ``gouraud``/``flat`` meshes) done once per scene.
2. **Geometry** (:func:`project`, built on G1's :mod:`model.geometry`): world -> eye
   (look-at) -> clip (gluPerspective); the viewport maps depth to [0, 1], which equals
   ``f/(f-n) * (1 - n/d)`` at eye distance d; triangles crossing the near plane are
   clipped (1 or 2 triangles; the original vertices' weights are clipped along, so every
   attribute follows), as are the rare ones reaching beyond a guard band 16x the screen;
   triangles wholly outside one frustum side plane or beyond the far
   plane are dropped; pixels with origin top-left, y down; optional face culling
   (counter-clockwise on screen = front).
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

from . import geometry
from .aa import GoldenRender, aa_pattern, render_hw_scene, render_with_aa
from .errors import SetupError
from .hwscene import HwScene
from .lighting import lighting_terms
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

    def take(self, order) -> Fragments:
        """The fragments permuted (or selected) by an index array, every field alike."""
        from dataclasses import fields

        kw = {}
        for f in fields(self):
            v = getattr(self, f.name)
            kw[f.name] = np.take(v, order, axis=0) if isinstance(v, np.ndarray) else v
        return Fragments(**kw)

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


def light_colours(scene, points=None, light_vec=None) -> np.ndarray:
    """Light colours IL: (K, 3), or (n, K, 3) at world ``points`` when a point light has
    distance attenuation ``1 / (c + l*d + q*d^2)`` (OpenGL's fixed-function form).
    ``light_vec`` (n, K, 3), when given, is the points' surface->light vectors (saves
    recomputing them)."""
    base = np.array([li.color for li in scene.lights], dtype=np.float64).reshape(-1, 3)
    if points is None or not any(li.attenuation is not None for li in scene.lights):
        return base
    out = np.broadcast_to(base, (points.shape[0], *base.shape)).copy()
    for k, li in enumerate(scene.lights):
        if li.attenuation is not None and li.kind == "point":
            c, l, q = li.attenuation
            v = light_vec[:, k] if light_vec is not None else li.position - points
            d = np.sqrt(np.einsum("ni,ni->n", v, v))
            out[:, k] *= (1.0 / np.maximum(c + l * d + q * d * d, 1e-12))[:, None]
    return out


def prepare(scene) -> Prepared:
    """Stage 1: gather the meshes into one soup and light the vertices (once per scene)."""
    from .scenes import SHADING_MODES

    parts = {k: [] for k in ("pos", "normal", "tangent", "bitangent", "uv", "material", "shading")}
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
        return Prepared(
            z3,
            z3,
            z3,
            z3,
            np.zeros((0, 3, 2)),
            np.zeros(0, np.int64),
            np.zeros(0, np.int64),
            z3,
            z3,
        )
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
            b, s = lighting_terms(
                nrm,
                light_vectors(scene, p),
                v,
                light_colours(scene, p),
                scene.ambient,
                mat,
                scene.specular_model,
            )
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


def view_projection(scene) -> np.ndarray:
    """(4, 4) world -> clip: :func:`model.geometry.perspective` @ :func:`~model.geometry.look_at`
    (OpenGL conventions; the viewport maps depth to [0, 1], near 0, far 1)."""
    cam = scene.camera
    proj = geometry.perspective(cam.fov_y, scene.width / scene.height, cam.near, cam.far)
    return proj @ geometry.look_at(cam.eye, cam.target, cam.up)


@dataclass
class Projected:
    """Screen-space triangles of one pass (after clipping, culling)."""

    parent: np.ndarray  #: (T',) index into the prepared soup
    weights: np.ndarray  #: (T', 3, 3) vertex weights of the parent's vertices
    xy: np.ndarray  #: (T', 3, 2) pixel coordinates (offset and scale applied)
    z: np.ndarray  #: (T', 3) z_ndc in [0, 1] on the visible range
    inv_w: np.ndarray  #: (T', 3) 1 / w


GUARD_BAND = 16.0
_CLIP_PLANES = (
    geometry.NEAR_PLANE,
    np.array([1.0, 0.0, 0.0, GUARD_BAND]),
    np.array([-1.0, 0.0, 0.0, GUARD_BAND]),
    np.array([0.0, 1.0, 0.0, GUARD_BAND]),
    np.array([0.0, -1.0, 0.0, GUARD_BAND]),
)


def project(scene, prep: Prepared, offset=(0.0, 0.0), scale: int = 1) -> Projected:
    """Stage 2 (G1's :mod:`model.geometry`): clip space, near clipping, trivial rejection,
    viewport (+ offset, x scale), face culling."""
    t = prep.pos.shape[0]
    clip = geometry.transform(view_projection(scene), prep.pos.reshape(-1, 3)).reshape(t, 3, 4)
    # clip the vertex weights along with the positions: every attribute follows them. The
    # guard band (|x|, |y| <= 16 w, far outside the screen) only cuts triangles that reach
    # far off screen (near the eye), which keeps the rasterizer's integers small
    ct = geometry.clip_triangles(clip, np.broadcast_to(np.eye(3), (t, 3, 3)), _CLIP_PLANES)
    parent, wts, c = ct.source, ct.attrs, ct.clip
    # drop triangles wholly outside one side plane or beyond the far plane
    w = c[..., 3]
    out = np.all(c[..., 2] > w, axis=1)
    for axis in (0, 1):
        out |= np.all(c[..., axis] > w, axis=1) | np.all(c[..., axis] < -w, axis=1)
    keep = ~out
    parent, wts, c = parent[keep], wts[keep], c[keep]
    ndc, inv_w = geometry.perspective_divide(c)
    scr = geometry.viewport(ndc, scene.width, scene.height)
    off = np.asarray(offset, dtype=np.float64).reshape(2)
    xy = (scr[..., :2] + off) * scale
    z = scr[..., 2]
    keep = geometry.cull_mask(xy, scene.cull)  # counter-clockwise on screen = front
    parent, wts, xy, z, inv_w = parent[keep], wts[keep], xy[keep], z[keep], inv_w[keep]
    limit = 1 << 26  # pixels: keeps the rasterizer's integer edge functions far from overflow
    if xy.size and np.abs(xy).max() > limit:
        raise SetupError(
            f"a triangle reaches {np.abs(xy).max():.3g} px off screen (limit "
            f"{limit}); move the camera's near plane out or split the mesh"
        )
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
    """sum_i w_i * tri_attr[t, i] for per-triangle vertex blocks (T, 3, K) and weights that
    sum to 1, written ``a0 + w1 (a1 - a0) + w2 (a2 - a0)`` so that an attribute equal at the
    three vertices (a flat-shaded colour) comes out exactly constant. The differences are
    taken per triangle (T is small next to the fragment count) and gathered once each."""
    a0 = tri_attr[:, 0]
    d1 = tri_attr[:, 1] - a0
    d2 = tri_attr[:, 2] - a0
    # np.take along axis 0 gathers rows several times faster than fancy indexing
    out = np.take(a0, t, axis=0)
    out += w[:, 1, None] * np.take(d1, t, axis=0)
    out += w[:, 2, None] * np.take(d2, t, axis=0)
    return out


def _empty_fragments(width, height, k):
    z = np.zeros(0)
    z2 = np.zeros((0, 2))
    z3 = np.zeros((0, 3))
    zi = np.zeros(0, np.int64)
    return Fragments(
        width,
        height,
        zi,
        zi,
        z,
        z2,
        z3,
        z3,
        z3,
        z3,
        np.zeros((0, k, 3)),
        z3,
        zi,
        zi,
        z3,
        zi,
        z3,
        z3,
        z2,
        z2,
    )


def fragments(scene, offset=(0.0, 0.0), scale: int = 1, prep: Prepared | None = None) -> Fragments:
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
    # triangles that snap to zero area cover nothing: drop them before the rasterizer
    e1 = xy_fixed[:, 1] - xy_fixed[:, 0]
    e2 = xy_fixed[:, 2] - xy_fixed[:, 0]
    live = e1[:, 0] * e2[:, 1] != e1[:, 1] * e2[:, 0]
    if not np.all(live):
        pj = Projected(pj.parent[live], pj.weights[live], pj.xy[live], pj.z[live], pj.inv_w[live])
        xy_fixed = xy_fixed[live]
    if pj.parent.size == 0:
        return _empty_fragments(width, height, k)
    vis = visible_fragments(
        xy_fixed,
        width,
        height,
        z=pj.z,
        compare="less",
        clear=1.0,
        subpixel_bits=scene.subpixel_bits,
    )
    keep = (vis.depth >= 0.0) & (vis.depth <= 1.0)
    if np.all(keep):
        keep = slice(None)  # the usual case: no copies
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
    bw = b * np.take(pj.inv_w, t, axis=0)
    iw_persp = bw.sum(axis=1)  # 1/w at the fragment
    bw /= iw_persp[:, None]
    vals = _weighted(persp, t, bw)
    cols = [0]
    for _, width_k in _PERSP:
        cols.append(cols[-1] + width_k)
    uv, pos, normal, tangent, bitangent = (vals[:, cols[i] : cols[i + 1]] for i in range(5))
    if not scene.perspective_correct:  # affine texture mapping: uv screen-linear
        uv = _weighted(persp[..., :2], t, b)
    gouraud = _weighted(affine, t, b)
    base, spec = gouraud[:, :3], gouraud[:, 3:]
    # uv derivatives: u/w, v/w, 1/w are affine on screen
    q = np.concatenate([persp[..., :2] * iw_tri[..., None], iw_tri[..., None]], axis=-1)
    gx, gy = _screen_gradients(pj.xy, q)
    inv_iw = (1.0 / (iw_persp if scene.perspective_correct else np.ones_like(iw_persp)))[:, None]
    gx = np.take(gx, t, axis=0)
    gy = np.take(gy, t, axis=0)
    duv_dx = (gx[:, :2] - uv * gx[:, 2:3]) * inv_iw
    duv_dy = (gy[:, :2] - uv * gy[:, 2:3]) * inv_iw
    return Fragments(
        width=width,
        height=height,
        x=vis.x[keep],
        y=vis.y[keep],
        depth=vis.depth[keep],
        uv=uv,
        rgb=np.clip(base + spec, 0, 1),
        normal=normal,
        tangent=tangent,
        bitangent=bitangent,
        light_vec=light_vectors(scene, pos),
        view_vec=scene.camera.eye - pos,
        material=prep.material[parent],
        tri=parent,
        position=pos,
        shading=prep.shading[parent],
        base_rgb=base,
        spec_rgb=spec,
        duv_dx=duv_dx,
        duv_dy=duv_dy,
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
    return Fragments(
        w,
        h,
        vis.x,
        vis.y,
        vis.depth,
        np.zeros((n, 2)),
        rgb,
        z3,
        z3,
        z3,
        np.zeros((n, 0, 3)),
        z3,
        np.zeros(n, np.int64),
        tri=vis.tri,
    )


def to_hw_scene(scene, name: str | None = None) -> HwScene:
    """A full scene's Gouraud triangles as a hardware-level scene (what a triangle-setup
    host would send the Gouraud rasterizer): screen xy after geometry, the vertex-lit
    colour ``clamp(base + spec)`` per vertex (lighting at the vertices, whatever the
    mesh's shading mode says; textures and normal maps are not applied), z in [0, 1].

    Drawn by :func:`model.raster.render_hw_pass` it covers exactly the pixels of
    :func:`fragments`; the colours equal a ``gouraud`` render of an untextured scene
    wherever no vertex saturates (base + spec <= 1)."""
    if isinstance(scene, HwScene):
        return scene
    prep = prepare(scene)
    pj = project(scene, prep)
    rgb = np.einsum("tji,tik->tjk", pj.weights, prep.base_rgb[pj.parent] + prep.spec_rgb[pj.parent])
    return HwScene(
        width=scene.width,
        height=scene.height,
        background=np.asarray(scene.background, dtype=np.float64),
        xy=pj.xy,
        rgb=np.clip(rgb, 0.0, 1.0),
        z=np.clip(pj.z, 0.0, 1.0),
        aa=scene.aa,
        name=name if name is not None else f"{scene.name}-gouraud",
    )


# ----------------------------------------------------------------------------- passes


def render_pass(
    scene, offset=(0.0, 0.0), scale: int = 1, prep: Prepared | None = None
) -> np.ndarray:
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
    return render_with_aa(
        lambda off, scale: render_pass(scene, off, scale, prep),
        aa_pattern(scene.aa, seed),
        keep_passes=keep_passes,
    )
