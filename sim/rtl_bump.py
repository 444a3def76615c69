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

from hdl.lighting import LightingUnit
from hdl.regmap import layout_leaves
from model import lighting_int as li
from model.errors import AkcelError

_leaves = layout_leaves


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
                f"field {'.'.join(map(str, path))}: value outside [{lo}, {hi}]"
            )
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


def pack_fragments(
    unit: LightingUnit, light, view, *, texel=None, heights=None, tag=None
) -> list[int]:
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
            f"config has {cfg.n_lights} lights, the unit was built for {unit.n_lights}"
        )
    vals = {("shininess",): cfg.shininess, ("strength",): cfg.strength}
    for c in range(3):
        vals[("ambient", c)] = cfg.ambient[c]
        vals[("mat_ambient", c)] = cfg.mat_ambient[c]
        vals[("mat_diffuse", c)] = cfg.mat_diffuse[c]
        vals[("mat_specular", c)] = cfg.mat_specular[c]
        for k in range(unit.n_lights):
            vals[("light_rgb", k, c)] = cfg.light_rgb[k, c]
    return pack_leaves(unit.regs.shape(), vals)[0]


def unpack_outputs(unit: LightingUnit, words) -> dict:
    """``color``, ``diffuse``, ``specular`` (n, 3) uint8 and ``tag`` from output words."""
    f = unpack_leaves(unit.o.payload.shape(), words)
    out = {
        key: np.stack([f[(key, ch)] for ch in "rgb"], axis=-1).astype(np.uint8)
        for key in ("color", "diffuse", "specular")
    }
    if unit.tag_width:
        out["tag"] = f[("tag",)]
    return out


def config_setup(unit: LightingUnit, cfg: li.LightingConfig, settle: int = 3):
    """A ``run_streams`` setup that writes the configuration and waits ``settle`` clocks
    (0 is enough: the unit's per-draw products are fresh before the first fragment
    needs them, :attr:`hdl.lighting.LightingUnit.coefficient_refresh`)."""
    word = pack_config(unit, cfg)

    async def setup(ctx):
        ctx.set(unit.regs.as_value(), word)
        if settle:
            await ctx.tick().repeat(settle)

    return setup


class BumpSceneError(AkcelError):
    """A bump scene cannot be run through the lighting unit."""


# ---------------------------------------------------------------------------------------
# the render path


#: the largest raw component the iterator scale aims at (just below 2.0 in signed 2.16)
_VEC_FULL_SCALE = 1.99


def _unit_inputs(scene, frags, sel, mat):
    """What the texture unit and the iterator deliver for the selected fragments: the
    normal-map texel (uint8, sampled as the golden samples it), tangent-space L (n, K, 3)
    and V (n, 3) as raw signed 2.16, each vector scaled by one per-draw constant."""
    from model.bump import encode_normal_u8, world_to_tangent
    from model.shading import texture_lod

    nm = mat.normal_map
    lod = None
    if nm.mips is not None and frags.duv_dx is not None:
        lod = texture_lod(nm, frags.duv_dx[sel], frags.duv_dy[sel])
    # the golden expands 8-bit texels to floats before filtering; re-encoding the filtered
    # value to 8 bits is what a texture unit with 8-bit filtering delivers (exact for
    # nearest sampling without mipmaps, within 1/2 LSB otherwise)
    texel = encode_normal_u8(nm.sample(frags.uv[sel], lod))
    t, b, n = frags.tangent[sel], frags.bitangent[sel], frags.normal[sel]
    lt = world_to_tangent(frags.light_vec[sel], t, b, n)
    vt = world_to_tangent(frags.view_vec[sel], t, b, n)

    def quantize(v, what):
        peak = float(np.abs(v).max())
        scale = _VEC_FULL_SCALE / peak if peak > 0 else 1.0
        return li.VEC_IN.to_raw(v * scale, what)

    light = np.stack([quantize(lt[:, k], f"light {k} vector") for k in range(lt.shape[1])], axis=1)
    return texel, light, quantize(vt, "view vector")


def scene_config(scene, mat, where: str = "") -> li.LightingConfig:
    """The unit's registers for one material of ``scene`` (errors name the field): the
    accelerator driver's :func:`sim.scene_driver.lighting_registers` for the scene's own
    light count."""
    from model.errors import SceneError

    from .scene_driver import lighting_registers

    try:
        return lighting_registers(scene, mat, len(scene.lights))
    except SceneError as exc:
        raise BumpSceneError(str(exc)) from None


def _run_unit(unit, words, n, cfg, engine, progress_bar, vcd):
    """Stream ``words`` through ``unit``; returns (output words, cycles, input transfer
    cycles)."""
    if engine == "compiled":
        from sim.compiled import compile_component

        name = f"lighting_{unit.specular}_{unit.normal_source}_{unit.n_lights}"
        model = compile_component(unit, name, progress=progress_bar is not None)
        run = model.run({"i": words}, {"o": n}, config={"regs": pack_config(unit, cfg)})
        if progress_bar is not None:
            progress_bar.update(run.cycles)
        return run.outputs["o"], run.cycles, run.in_cycles["i"]
    if engine != "pysim":
        raise BumpSceneError(f"engine {engine!r} unknown; allowed: pysim, compiled")
    from sim.streams import run_streams

    extra = ()
    if progress_bar is not None:

        async def ticker(ctx):
            while True:  # a timed wait is cheaper than waking up every clock
                await ctx.delay(128e-8)
                progress_bar.update(128)

        extra = (ticker,)
    run = run_streams(
        unit, {"i": words}, {"o": n}, setup=config_setup(unit, cfg), extra_processes=extra, vcd=vcd
    )
    return run.outputs["o"], run.cycles, run.in_cycles["i"]


def render(
    scene,
    *,
    engine: str = "pysim",
    pipes: int = 1,
    progress: bool = True,
    vcd: str | None = None,
    vcd_window=None,
):
    """Render a bump scene through the lighting unit; see the module docstring.

    Every mesh must use ``perpixel`` shading with a normal map or bump height map,
    1..4 lights without distance attenuation; the unit is elaborated with the scene's
    specular model and the normal-map source. AA modes run one unit pass per AA pass
    and average the 8-bit frames (ogss: box filter). ``pipes`` > 1 is not modelled by
    this path (one unit) and is reported as such.
    """
    from model.aa import aa_pattern, box_downsample
    from model.pipeline import fragments, prepare, render_golden
    from model.scenes import SHADING_MODES, Scene

    from .compare import to_u8
    from .report import RenderResult

    name = getattr(scene, "name", "")
    where = f"scene {name!r}: "
    if not isinstance(scene, Scene):
        raise BumpSceneError(
            f"{where}the bump RTL path needs a full scene (camera, lights, "
            "materials with bump maps), not a hardware-level triangle list"
        )
    if not 1 <= len(scene.lights) <= li.MAX_LIGHTS:
        raise BumpSceneError(
            f"{where}{len(scene.lights)} lights; the lighting unit takes 1..{li.MAX_LIGHTS}"
        )
    if scene.specular_model not in li.SPECULAR_MODELS:
        raise BumpSceneError(f"{where}specular_model {scene.specular_model!r} unknown")
    perpixel = SHADING_MODES.index("perpixel")
    configs = {}
    for mi, mat in enumerate(scene.materials):
        configs[mi] = scene_config(scene, mat, where)
    if vcd and engine != "pysim":
        raise BumpSceneError("--vcd: waveforms are dumped by the pysim engine only")
    if vcd and vcd_window is not None and progress:
        print("akcel: note: the pysim waveform covers the first draw (--vcd-window ignored)")
    pattern = aa_pattern(scene.aa)
    passes = (
        [((0.0, 0.0), pattern.scale)]
        if pattern.kind != "accum"
        else [(tuple(off), 1) for off in pattern.offsets]
    )
    prep = prepare(scene)
    pass_frags = [fragments(scene, off, scale, prep) for off, scale in passes]
    for frags in pass_frags:
        bad = np.nonzero(frags.shading != perpixel)[0]
        if bad.size:
            mesh = SHADING_MODES[int(frags.shading[bad[0]])]
            raise BumpSceneError(
                f"{where}a mesh with {mesh!r} shading is visible; the bump "
                "path lights perpixel meshes only"
            )
        for mi in np.unique(frags.material):
            if scene.materials[mi].normal_map is None:
                raise BumpSceneError(
                    f"{where}materials.{scene.materials[mi].name}: no "
                    "normal_map or bump; the bump path needs one"
                )
    unit = LightingUnit(len(scene.lights), scene.specular_model, "map")
    total = sum(len(f) for f in pass_frags)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(
            total=total + 64 * len(pass_frags), unit="cyc", desc=f"{name} lighting", leave=False
        )
    cycles = 0
    busy = 0  # cycles in which the unit accepted a fragment
    draws = 0
    frames = []
    bg = to_u8(scene.background.reshape(1, 1, 3))[0, 0]
    try:
        for frags, (_, scale) in zip(pass_frags, passes):
            frame = np.empty((frags.height, frags.width, 3), np.uint8)
            frame[:] = bg
            for mi in np.unique(frags.material):
                sel = np.nonzero(frags.material == mi)[0]
                texel, light, view = _unit_inputs(scene, frags, sel, scene.materials[mi])
                words = pack_fragments(unit, light, view, texel=texel)
                out_words, cyc, accepted = _run_unit(
                    unit,
                    words,
                    len(sel),
                    configs[int(mi)],
                    engine,
                    bar,
                    vcd if draws == 0 else None,
                )
                cycles += cyc
                busy += len(accepted)
                draws += 1
                frame[frags.y[sel], frags.x[sel]] = unpack_outputs(unit, out_words)["color"]
            frames.append(
                box_downsample(frame.astype(np.float64), scale)
                if scale > 1
                else frame.astype(np.float64)
            )
    finally:
        if bar is not None:
            bar.close()
    frame = (
        to_u8(np.mean(frames, axis=0) / 255.0)
        if len(frames) > 1 or passes[0][1] > 1
        else frames[0].astype(np.uint8)
    )
    golden = render_golden(scene).frame
    return RenderResult(
        frame=frame,
        golden=golden,
        cycles=cycles,
        backend="rtl",
        engine=engine,
        scene=name,
        extra={
            "block": "hdl.lighting.LightingUnit",
            "specular_model": scene.specular_model,
            "lights": len(scene.lights),
            "fragments": total,
            "passes": len(passes),
            "draws": draws,
            "latency": unit.latency,
            "multipliers": unit.multipliers,
            "fragments_per_cycle": round(total / cycles, 4) if cycles else 0.0,
            # the render path never applies backpressure, so the unit never stalls; idle
            # cycles are the register setup, pipeline fill and drain of each draw
            "busy_cycles": busy,
            "stall_cycles": 0,
            "idle_cycles": cycles - busy,
            "pipes": 1,
            "pipes_requested": pipes,
        },
    )
