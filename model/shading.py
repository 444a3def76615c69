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
from .lighting import lighting_terms, normalize


def texture_lod(tex, duv_dx, duv_dy) -> np.ndarray:
    """Mip level per fragment: log2 of the larger screen footprint in texels (>= 0)."""
    size = np.array([tex.width, tex.height], dtype=np.float64)
    rx = np.linalg.norm(duv_dx * size, axis=1)
    ry = np.linalg.norm(duv_dy * size, axis=1)
    rho = np.maximum(np.maximum(rx, ry), 1e-12)
    return np.maximum(np.log2(rho), 0.0)


def sample_texture(tex, frags, sel) -> np.ndarray:
    """The texture's RGB at the selected fragments (mipmapped when the texture has mips)."""
    uv = frags.uv[sel]
    lod = None
    if tex.mips is not None and frags.duv_dx is not None:
        lod = texture_lod(tex, frags.duv_dx[sel], frags.duv_dy[sel])
    t = tex.sample(uv, lod)
    return np.repeat(t, 3, axis=1) if t.shape[1] == 1 else t[:, :3]


def perpixel_normals(normal_map, frags, sel) -> np.ndarray:
    """World normals from a tangent-space normal map at the selected fragments."""
    lod = None
    if normal_map.mips is not None and frags.duv_dx is not None:
        lod = texture_lod(normal_map, frags.duv_dx[sel], frags.duv_dy[sel])
    n_ts = normalize(normal_map.sample(frags.uv[sel], lod))
    return tangent_to_world(n_ts, frags.tangent[sel], frags.bitangent[sel], frags.normal[sel])


def lit_terms(scene, mat, normals, frags, sel):
    """(base, specular) lit per pixel with the given normals at the selected fragments."""
    from .pipeline import light_colours

    lrgb = light_colours(scene, frags.position[sel])
    if lrgb.shape[-2] == 0:
        base = np.broadcast_to(mat.ambient * scene.ambient, normals.shape).copy()
        return base, np.zeros_like(base)
    return lighting_terms(normals, frags.light_vec[sel], frags.view_vec[sel], lrgb,
                          scene.ambient, mat, scene.specular_model)


def shade_fragments(scene, frags) -> np.ndarray:
    """Final colours (n, 3) in [0, 1] of a pass's fragments (see the module docstring)."""
    from .scenes import SHADING_MODES

    n = len(frags)
    out = np.zeros((n, 3))
    if n == 0:
        return out
    per_pixel = (SHADING_MODES.index("phong"), SHADING_MODES.index("perpixel"))
    perpix = SHADING_MODES.index("perpixel")
    for mi, mat in enumerate(scene.materials):
        sel_m = frags.material == mi
        if not np.any(sel_m):
            continue
        idx = np.nonzero(sel_m)[0]
        mode = frags.shading[idx]
        base = frags.base_rgb[idx].copy()
        spec = frags.spec_rgb[idx].copy()
        lit = np.isin(mode, per_pixel)
        if np.any(lit):
            li = idx[lit]
            if mat.normal_map is not None:
                use_map = mode[lit] == perpix
                normals = normalize(frags.normal[li])
                if np.any(use_map):
                    normals[use_map] = perpixel_normals(mat.normal_map, frags, li[use_map])
            else:
                normals = normalize(frags.normal[li])
            b, s = lit_terms(scene, mat, normals, frags, li)
            base[lit] = b
            spec[lit] = s
        texel = sample_texture(mat.texture, frags, idx) if mat.texture is not None else 1.0
        out[idx] = base * texel + spec
    return np.clip(out, 0.0, 1.0)
