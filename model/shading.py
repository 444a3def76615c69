"""Shading modes, float golden: which normal is lit where, and how texture combines.

Modes (per mesh, :data:`model.scenes.SHADING_MODES`):

- ``flat``: lit once per triangle, at its first vertex (position and normal), as
  Direct3D's flat mode did; the whole face gets that colour.
- ``gouraud``: lit at the three vertices, the colours interpolated across the triangle
  (screen-linear, like the period's colour iterators): a highlight that falls between
  vertices is lost, the seed article's point.
- ``phong``: the normal interpolated (perspective-correct) and renormalized, lit per pixel.
- ``perpixel``: the normal per pixel from the material's tangent-space normal map (DOT3,
  8-bit texels expanded as 2x-1, sampled, renormalized), turned to world space through the
  interpolated tangent frame, lit per pixel. Without a normal map it equals ``phong``.

Texture: ``colour = clamp(base * texel + specular, 0, 1)`` where ``base`` is the ambient +
diffuse part and ``specular`` the specular part (OpenGL's separate specular colour: a dark
texture still shows a white highlight). Untextured: ``texel = 1``, i.e. exactly
:func:`model.lighting.shade`. Textures are sampled with their filter and wrap mode,
trilinear between mip levels when the texture has mipmaps (LOD from the uv derivatives).
"""

from __future__ import annotations

import numpy as np

from .bump import tangent_to_world
from .lighting import normalize, phong_terms


def texture_lod(tex, duv_dx, duv_dy) -> np.ndarray:
    """Mip level per fragment: log2 of the larger screen footprint in texels (>= 0)."""
    size = np.array([tex.width, tex.height], dtype=np.float64)
    rx = np.linalg.norm(duv_dx * size, axis=1)
    ry = np.linalg.norm(duv_dy * size, axis=1)
    rho = np.maximum(np.maximum(rx, ry), 1e-12)
    return np.maximum(np.log2(rho), 0.0)


def _rows(a, sel):
    """Rows ``sel`` of ``a``: a slice is free, an index array gathers with np.take (several
    times faster than fancy indexing on (n, 3) arrays)."""
    return a[sel] if isinstance(sel, slice) else np.take(a, sel, axis=0)


def _lod_for(tex, frags, sel, cache):
    """The mip LOD of ``tex`` at ``sel`` (None without mips); ``cache`` (a dict or None)
    shares it between maps of the same size sampled at the same fragments."""
    if tex.mips is None or frags.duv_dx is None:
        return None
    key = (tex.width, tex.height, sel.size if hasattr(sel, "size") else None)
    if cache is not None and key in cache and cache[key][0] is sel:
        return cache[key][1]
    lod = texture_lod(tex, _rows(frags.duv_dx, sel), _rows(frags.duv_dy, sel))
    if cache is not None:
        cache[key] = (sel, lod)
    return lod


def sample_texture(tex, frags, sel, _cache=None) -> np.ndarray:
    """The texture's RGB at the selected fragments (mipmapped when the texture has mips)."""
    uv = _rows(frags.uv, sel)
    lod = _lod_for(tex, frags, sel, _cache)
    t = tex.sample(uv, lod)
    return np.repeat(t, 3, axis=1) if t.shape[1] == 1 else t[:, :3]


def perpixel_normals(normal_map, frags, sel, _cache=None) -> np.ndarray:
    """World normals from a tangent-space normal map at the selected fragments."""
    lod = _lod_for(normal_map, frags, sel, _cache)
    n_ts = normalize(normal_map.sample(_rows(frags.uv, sel), lod))
    return tangent_to_world(
        n_ts, _rows(frags.tangent, sel), _rows(frags.bitangent, sel), _rows(frags.normal, sel)
    )


def lit_terms(scene, normals, frags, sel, materials):
    """(base, specular), each (m, 3), lit per pixel with the given normals at the selected
    fragments; ``materials`` (m,) the material index of each (per-fragment reflectances)."""
    from .pipeline import light_colours

    mats = scene.materials
    amb = np.array([m.ambient for m in mats])[materials] * scene.ambient
    if not scene.lights:
        return amb, np.zeros_like(amb)
    dif = np.array([m.diffuse for m in mats])[materials]
    spe = np.array([m.specular for m in mats])[materials]
    shin = np.array([m.shininess for m in mats])[materials]
    ndotl, spec = phong_terms(
        normals, _rows(frags.light_vec, sel), _rows(frags.view_vec, sel), scene.specular_model, shin
    )
    lrgb = light_colours(scene, _rows(frags.position, sel), _rows(frags.light_vec, sel))
    if lrgb.ndim == 3:
        d = np.einsum("nk,nkc->nc", ndotl, lrgb)
        s = np.einsum("nk,nkc->nc", spec, lrgb)
    else:
        d = ndotl @ lrgb
        s = spec @ lrgb
    return amb + d * dif, s * spe


def shade_fragments(scene, frags) -> np.ndarray:
    """Final colours (n, 3) in [0, 1] of a pass's fragments (see the module docstring).

    Per-pixel lighting runs once over every phong/perpixel fragment with per-fragment
    material reflectances; only normal maps and textures are sampled per material."""
    from .scenes import SHADING_MODES

    n = len(frags)
    if n == 0:
        return np.zeros((0, 3))
    phong, perpix = SHADING_MODES.index("phong"), SHADING_MODES.index("perpixel")
    mode = frags.shading
    matidx = frags.material
    base = frags.base_rgb.copy()
    spec = frags.spec_rgb.copy()
    lit = (mode == phong) | (mode == perpix)
    per_mat = [np.flatnonzero(matidx == mi) for mi in range(len(scene.materials))]
    # a normal map and a colour texture of one size share their mip LOD
    lod_cache = [{} for _ in scene.materials]
    if np.any(lit):
        li = slice(None) if np.all(lit) else np.flatnonzero(lit)
        normals = normalize(_rows(frags.normal, li))
        lmat = _rows(matidx, li)
        lmode = _rows(mode, li)
        for mi, mat in enumerate(scene.materials):
            if mat.normal_map is None:
                continue
            sub = np.flatnonzero((lmat == mi) & (lmode == perpix))
            if sub.size:
                idx = sub if isinstance(li, slice) else li[sub]
                if idx.size == per_mat[mi].size:  # the whole material: the same rows
                    idx = per_mat[mi]
                normals[sub] = perpixel_normals(mat.normal_map, frags, idx, lod_cache[mi])
        b, s = lit_terms(scene, normals, frags, li, lmat)
        base[li] = b
        spec[li] = s
    for mi, mat in enumerate(scene.materials):
        sel = per_mat[mi]
        if mat.texture is not None and sel.size:
            base[sel] *= sample_texture(mat.texture, frags, sel, lod_cache[mi])
    out = base
    out += spec
    return np.clip(out, 0.0, 1.0, out=out)
