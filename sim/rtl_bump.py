"""RTL path for bump scenes: the lighting unit (:class:`hdl.lighting.LightingUnit`) run
cycle by cycle on the fragments of the model pipeline.

The full pipeline does not exist yet, so the model supplies the fragments
(:func:`model.pipeline.fragments`): per visible pixel the texture coordinates, the
interpolated tangent frame, light and view vectors. This path turns them into what the
iterator and the texture unit would deliver to the lighting unit (height texels sampled
at ``uv``, tangent-space L and V as signed 2.16), runs the unit, reconstructs the frame
and compares it with the float golden frame of the same scene.

Also here: :func:`pack_fragments` / :func:`pack_config` / :func:`unpack_outputs`, the
payload packing every test of the unit uses.
"""

from __future__ import annotations

import numpy as np
from amaranth.hdl import Shape
from amaranth.lib import data

from hdl.lighting import LightingUnit
from model import lighting_int as li
from model.errors import AkcelError


def _leaves(layout, offset=0, path=()):
    """(path, offset, width, signed) of every scalar field of a nested layout."""
    if isinstance(layout, data.StructLayout):
        for name, fld in layout:
            yield from _leaves(fld.shape, offset + fld.offset, path + (name,))
    elif isinstance(layout, data.ArrayLayout):
        for idx, fld in layout:
            yield from _leaves(fld.shape, offset + fld.offset, path + (idx,))
    else:
        shape = Shape.cast(layout)
        yield path, offset, shape.width, shape.signed


def pack_leaves(layout, values: dict) -> list[int]:
    """Pack ``values`` (leaf path tuple -> int array, or scalar) into one int per item."""
    leaves = list(_leaves(layout))
    n = max((np.size(v) for v in values.values()), default=1)
    acc = np.zeros(n, dtype=object)
    for path, offset, width, sgn in leaves:
        if path not in values:
            raise KeyError(f"pack: no value for field {'.'.join(map(str, path))}")
        v = np.broadcast_to(np.asarray(values[path], dtype=np.int64), (n,))
        lo, hi = (-(1 << (width - 1)), (1 << (width - 1)) - 1) if sgn else (0, (1 << width) - 1)
        if v.size and (v.min() < lo or v.max() > hi):
            raise li.LightingConfigError(
                f"field {'.'.join(map(str, path))}: value outside [{lo}, {hi}]")
        acc = acc + ((v.astype(object) & ((1 << width) - 1)) << offset)
    return [int(x) for x in acc]


def unpack_leaves(layout, words) -> dict:
    col = np.asarray(list(words), dtype=object)
    out = {}
    for path, offset, width, sgn in _leaves(layout):
        v = (col >> offset) & ((1 << width) - 1)
        if sgn:
            v = np.where(v >= (1 << (width - 1)), v - (1 << width), v)
        out[path] = v.astype(np.int64)
    return out


def pack_fragments(unit: LightingUnit, light, view, *, texel=None, heights=None,
                   tag=None) -> list[int]:
    """Input words for ``unit``: ``light`` (n, K, 3) and ``view`` (n, 3) raw signed 2.16,
    ``texel`` (n, 3) or ``heights`` (n, 4: left, right, up, down) uint8."""
    L = np.asarray(light, dtype=np.int64).reshape(-1, unit.n_lights, 3)
    V = np.asarray(view, dtype=np.int64).reshape(-1, 3)
    vals = {}
    if unit.normal_source == "map":
        t = np.asarray(texel).reshape(-1, 3)
        for i, c in enumerate("xyz"):
            vals[("normal", c)] = t[:, i]
    else:
        h = np.asarray(heights).reshape(-1, 4)
        for i, c in enumerate(("left", "right", "up", "down")):
            vals[("normal", c)] = h[:, i]
    for k in range(unit.n_lights):
        for i, c in enumerate("xyz"):
            vals[("light", k, c)] = L[:, k, i]
    for i, c in enumerate("xyz"):
        vals[("view", c)] = V[:, i]
    if unit.tag_width:
        vals[("tag",)] = np.zeros(len(V), np.int64) if tag is None else np.asarray(tag)
    return pack_leaves(unit.i.payload.shape(), vals)


def pack_config(unit: LightingUnit, cfg: li.LightingConfig) -> int:
    """The configuration port's value for ``cfg``."""
    if cfg.n_lights != unit.n_lights:
        raise li.LightingConfigError(
            f"config has {cfg.n_lights} lights, the unit was built for {unit.n_lights}")
    vals = {("shininess",): cfg.shininess, ("strength",): cfg.strength}
    for c in range(3):
        vals[("ambient", c)] = cfg.ambient[c]
        vals[("mat_ambient", c)] = cfg.mat_ambient[c]
        vals[("mat_diffuse", c)] = cfg.mat_diffuse[c]
        vals[("mat_specular", c)] = cfg.mat_specular[c]
        for k in range(unit.n_lights):
            vals[("light_rgb", k, c)] = cfg.light_rgb[k, c]
    return pack_leaves(unit.config.shape(), vals)[0]


def unpack_outputs(unit: LightingUnit, words) -> dict:
    """``color``, ``diffuse``, ``specular`` (n, 3) uint8 and ``tag`` from output words."""
    f = unpack_leaves(unit.o.payload.shape(), words)
    out = {key: np.stack([f[(key, ch)] for ch in "rgb"], axis=-1).astype(np.uint8)
           for key in ("color", "diffuse", "specular")}
    if unit.tag_width:
        out["tag"] = f[("tag",)]
    return out


def config_setup(unit: LightingUnit, cfg: li.LightingConfig):
    """A ``run_streams`` setup that writes the configuration and lets the coefficient
    stages settle."""
    word = pack_config(unit, cfg)

    async def setup(ctx):
        ctx.set(unit.config.as_value(), word)
        await ctx.tick().repeat(3)

    return setup


class BumpSceneError(AkcelError):
    """A bump scene cannot be run through the lighting unit."""
