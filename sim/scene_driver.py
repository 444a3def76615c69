"""The driver for full scenes: camera, meshes, materials, lights -> the full top's draws.

What a 2000-era host driver (with the geometry done on the CPU or a T&L unit) sends the
full :class:`hdl.top.AcceleratorTop`, per AA pass:

1. **geometry** (the golden model's own stages, :func:`model.pipeline.prepare` and
   :func:`model.pipeline.project`): world -> screen, near clipping, culling; vertex
   lighting of flat / Gouraud meshes (the host's T&L, float);
2. **per-vertex channels** (:func:`vertex_channels`): base and specular colour, Z, the
   perspective iterators Q = k/w (k per triangle so that the largest vertex Q is 1.0),
   UQ = u*Q, VQ = v*Q (texture coordinates moved by a whole number of repeats per
   triangle when both textures wrap), the LOD numerators NUX = du/dx*Q^2 ... (exactly
   screen-linear: ``d(uQ)/dx*Q - uQ*dQ/dx``), the tangent-space light and view vectors
   times Q (so their screen-linear interpolation is perspective-correct up to a positive
   factor, which the lighting unit's normalization removes), each vector scaled per
   triangle to use the 2.26 iterator's range;
3. **triangle setup** (:func:`model.setup.setup_triangles`) in the full format
   (:func:`model.setup.full_attrs`), one draw per (material, shading mode) run of
   triangles in scene order, each draw preceded by its register writes (combine mode,
   texture units, lighting unit);
4. the **board memory image**: depth and colour buffers cleared, every texture's mip
   chain in the texture unit's layout, a 1x1 white texture (untextured draws) and a 1x1
   flat normal (meshes without a normal map).

Everything here is vectorized NumPy over triangles; nothing depends on the engine.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from model.errors import SceneError, SetupError
from model.setup import RasterCommands, RasterFormat, full_attrs, setup_triangles

#: largest |component| a tangent-space vector is scaled to (signed 2.26 iterates < 2)
VEC_FULL_SCALE = 1.99
#: smallest vertex Q / largest vertex Q of one triangle (the texture unit's reciprocal range)
MIN_Q = 2.0**-12
#: |du/dx * Q^2| the driver keeps the 4.44 LOD iterators within (see vertex_channels)
LOD_LIMIT = 4.0


@dataclass
class VertexChannels:
    """Per projected triangle: ``xy`` (T, 3, 2) and one (T, 3) float array per channel
    of :func:`model.setup.full_attrs` (values in the channel's units)."""

    xy: np.ndarray
    values: dict
    material: np.ndarray  #: (T,) material index
    shading: np.ndarray  #: (T,) index into SHADING_MODES
    parent: np.ndarray  #: (T,) index into the prepared soup


def _gradients(xy, vals):
    from model.pipeline import _screen_gradients

    return _screen_gradients(xy, vals)


def _scale_vectors(v, where):
    """(T, 3, 3) per-vertex vectors -> scaled so the largest |component| of each
    triangle's three vertices is VEC_FULL_SCALE (zero vectors stay zero)."""
    peak = np.abs(v).max(axis=(1, 2))
    scale = np.divide(VEC_FULL_SCALE, peak, out=np.zeros_like(peak), where=peak > 0)
    if not np.all(np.isfinite(v)):
        raise SetupError(f"{where}: a vector is not finite")
    return v * scale[:, None, None]


def _box_peak(xy, vals, width, height):
    """Largest |value| (T,) of per-vertex linear channels ``vals`` (T, 3, K) over each
    triangle's bounding box cut to the frame (corner pixels): the bound that matters when
    vertices lie far off screen in the guard band."""
    gx, gy = _gradients(xy, vals)
    x0 = np.clip(xy[..., 0].min(axis=1), 0, width)
    x1 = np.clip(xy[..., 0].max(axis=1), 0, width)
    y0 = np.clip(xy[..., 1].min(axis=1), 0, height)
    y1 = np.clip(xy[..., 1].max(axis=1), 0, height)
    peak = np.zeros(xy.shape[0])
    for cx in (x0, x1):
        for cy in (y0, y1):
            v = vals[:, 0] + gx * (cx - xy[:, 0, 0])[:, None] + gy * (cy - xy[:, 0, 1])[:, None]
            peak = np.maximum(peak, np.abs(v).max(axis=1))
    return peak


def vertex_channels(scene, prep, pj, lights: int, scale: int = 1) -> VertexChannels:
    """Step 2 of the module docstring for the projected triangles ``pj`` of ``scene``."""
    from model.bump import world_to_tangent
    from model.pipeline import light_vectors

    t = pj.parent.size
    w = pj.weights  # (T, 3 new vertices, 3 parent vertices)

    def blend(a):
        return np.einsum("tji,tik->tjk", w, a[pj.parent])

    uv = blend(prep.uv)
    pos = blend(prep.pos)
    nrm, tan, bit = blend(prep.normal), blend(prep.tangent), blend(prep.bitangent)
    base, spec = blend(prep.base_rgb), blend(prep.spec_rgb)
    mat = prep.material[pj.parent]
    vals = {
        "r": base[..., 0],
        "g": base[..., 1],
        "b": base[..., 2],
        "a": np.ones((t, 3)),
        "sr": spec[..., 0],
        "sg": spec[..., 1],
        "sb": spec[..., 2],
        "z": np.clip(pj.z, 0.0, 1.0),
    }
    # ---- texture iterators
    iw = pj.inv_w if scene.perspective_correct else np.ones_like(pj.inv_w)
    q = iw / iw.max(axis=1, keepdims=True)
    low = q.min(axis=1)
    if t and low.min() < MIN_Q:
        k = int(np.argmin(low))
        raise SetupError(
            f"triangle {int(pj.parent[k])}: its vertices' 1/w differ by {1 / low[k]:.3g}x; "
            f"the texture unit's reciprocal takes up to {1 / MIN_Q:.0f}x (split the mesh)"
        )
    wraps = np.array(
        [
            all(
                tex is None or tex.wrap == "wrap"
                for tex in (scene.materials[m].texture, scene.materials[m].normal_map)
            )
            for m in range(len(scene.materials))
        ],
        dtype=bool,
    )
    shift = np.floor(uv.min(axis=1))  # (T, 2)
    if len(scene.materials):
        shift = np.where(wraps[mat][:, None], shift, 0.0)
    uv = uv - shift[:, None, :]
    uq, vq = uv[..., 0] * q, uv[..., 1] * q
    gx, gy = _gradients(pj.xy, np.stack([uq, vq, q], axis=-1))
    nux = gx[:, 0:1] * q - gx[:, 2:3] * uq
    nvx = gx[:, 1:2] * q - gx[:, 2:3] * vq
    nuy = gy[:, 0:1] * q - gy[:, 2:3] * uq
    nvy = gy[:, 1:2] * q - gy[:, 2:3] * vq
    # a sliver (a sphere's pole) can have derivatives beyond the 4.44 iterators, i.e. an
    # LOD above 10 for a 1024-texel map: scale its four numerators down together, which
    # lowers its LOD by log2(factor) — still above any stored level, so the clamped LOD
    # the texture unit uses is unchanged
    lod_num = np.stack([nux, nvx, nuy, nvy], axis=-1)  # (T, 3, 4)
    peak = np.minimum(
        np.abs(lod_num).max(axis=(1, 2)),
        _box_peak(pj.xy, lod_num, scene.width * scale, scene.height * scale),
    )
    shrink = np.maximum(peak / LOD_LIMIT, 1.0)[:, None]
    vals.update(nux=nux / shrink, nvx=nvx / shrink, nuy=nuy / shrink, nvy=nvy / shrink)
    vals.update(q=q, uq=uq, vq=vq)
    # ---- tangent-space vectors times Q
    if lights:
        flat_pos = pos.reshape(-1, 3)
        frame = (tan.reshape(-1, 3), bit.reshape(-1, 3), nrm.reshape(-1, 3))
        lv = world_to_tangent(light_vectors(scene, flat_pos), *frame).reshape(t, 3, -1, 3)
        vv = world_to_tangent(scene.camera.eye - flat_pos, *frame).reshape(t, 3, 3)
        for k in range(lights):
            v = _scale_vectors(lv[:, :, k] * q[..., None], f"light {k} vector")
            for i, c in enumerate("xyz"):
                vals[f"l{k}{c}"] = v[..., i]
        v = _scale_vectors(vv * q[..., None], "view vector")
        for i, c in enumerate("xyz"):
            vals[f"v{c}"] = v[..., i]
    return VertexChannels(pj.xy, vals, mat, prep.shading[pj.parent], pj.parent)


@dataclass
class DrawGroup:
    """One draw: a run of triangles with one material and shading mode."""

    material: int
    shading: int
    cmds: RasterCommands


def scene_draws(scene, offset=(0.0, 0.0), scale: int = 1, prep=None, lights=None):
    """Steps 1-3 for one pass: (RasterFormat, [DrawGroup]) in draw order."""
    from model.pipeline import prepare, project

    if lights is None:
        lights = len(scene.lights)
    prep = prep if prep is not None else prepare(scene)
    pj = project(scene, prep, offset, scale)
    fmt = RasterFormat(subpixel_bits=scene.subpixel_bits, attrs=full_attrs(lights))
    width, height = scene.width * scale, scene.height * scale
    if width > fmt.max_pixel or height > fmt.max_pixel:
        raise SceneError(
            f"scene {scene.name!r}: pass {width}x{height} exceeds the rasterizer's "
            f"{fmt.max_pixel}-pixel frame"
        )
    ch = vertex_channels(scene, prep, pj, lights, scale)
    t = ch.parent.size
    if t == 0:
        return fmt, []
    # runs of equal (material, shading) in scene order
    key = ch.material * 8 + ch.shading
    cut = np.flatnonzero(np.diff(key)) + 1
    starts = np.concatenate([[0], cut])
    ends = np.concatenate([cut, [t]])
    cmds = setup_triangles(
        ch.xy,
        ch.values,
        fmt,
        scissor=(0, 0, width, height),
        source=f"scene {scene.name!r}",
    )
    groups = []
    for s, e in zip(starts, ends):
        sel = np.flatnonzero((cmds.tri >= s) & (cmds.tri < e))
        if sel.size:
            groups.append(DrawGroup(int(ch.material[s]), int(ch.shading[s]), cmds.select(sel)))
    return fmt, groups


@dataclass
class TextureSlot:
    """A texture placed in the board memory."""

    name: str
    base: int
    lw: int
    lh: int
    fmt: int  #: 0 DXT1, 1 RGBA8888
    levels: int
    filter: int  #: 0 nearest, 1 bilinear
    wrap: int  #: 0 repeat, 1 clamp
    mip: int  #: 0 off, 2 trilinear
    words: np.ndarray = field(repr=False, default=None)
