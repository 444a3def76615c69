"""``akcel render``: scene -> (golden model | RTL | bit-exact integer model) -> files.

The golden model is :func:`model.pipeline.render_golden`. The RTL backend picks the RTL
path that can run the scene (:func:`rtl_path_for`): each path is a module with
``render(scene, *, engine, pipes, progress, vcd, vcd_window) -> RenderResult``, and
:func:`sim.report.write_render` writes its files. Paths, most specific first:

- ``sim.rtl_pipeline``: the full accelerator top (every scene it supports);
- ``sim.rtl_bump``: scenes named ``*bump*``, the bump/lighting unit on model fragments;
- ``sim.rtl_accum``: hardware-level triangle scenes with AA, passes accumulated by the
  accumulation-buffer blender;
- ``sim.rtl_gouraud``: hardware-level triangle scenes, the Gouraud rasterizer.
"""

from __future__ import annotations

import importlib
import json
import time
from pathlib import Path

from model.errors import AkcelError

from .compare import format_summary, save_png
from .report import write_render


def _try_import(name: str):
    try:
        return importlib.import_module(name)
    except ModuleNotFoundError as exc:
        if exc.name != name:
            raise
        return None


def rtl_path_for(scene):
    """The module that renders ``scene`` through RTL, or an error saying why none can."""
    from model.hwscene import HwScene

    candidates = []
    pipeline = _try_import("sim.rtl_pipeline")
    if pipeline is not None and pipeline.supports(scene):
        return pipeline
    name = getattr(scene, "name", "")
    if "bump" in name:
        candidates.append("sim.rtl_bump")
    if isinstance(scene, HwScene):
        candidates.append("sim.rtl_accum" if scene.aa != "none" else "sim.rtl_gouraud")
    for modname in candidates:
        mod = _try_import(modname)
        if mod is not None:
            return mod
    raise AkcelError(
        f"scene {name!r}: no RTL path can render it yet (it needs the full accelerator "
        "top); RTL paths exist for hardware-level triangle scenes and bump scenes"
    )


def render_command(args) -> int:
    from model.pipeline import render_golden
    from model.scenes import load_scene

    scene = load_scene(args.scene, size=args.size, aa=args.aa)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if args.backend == "model":
        golden = render_golden(scene, keep_passes=args.save_passes)
        save_png(out / "frame.png", golden.frame)
        for k, p in enumerate(golden.passes or []):
            save_png(out / f"pass{k:02d}.png", p)
        elapsed = time.perf_counter() - t0
        (out / "report.json").write_text(
            json.dumps(
                {
                    "scene": scene.name,
                    "backend": "model",
                    "width": golden.frame.shape[1],
                    "height": golden.frame.shape[0],
                    "seconds": round(elapsed, 3),
                },
                indent=2,
            )
            + "\n"
        )
        print(
            f"{scene.name}: golden model frame {golden.frame.shape[1]}x"
            f"{golden.frame.shape[0]} in {elapsed:.2f} s -> {out / 'frame.png'}"
        )
        return 0

    if args.backend == "fixed":
        mod = _try_import("sim.rtl_pipeline")
        if mod is None or not hasattr(mod, "render_fixed"):
            raise AkcelError(
                "--backend fixed needs the full pipeline's integer model, which is not built yet"
            )
        result = mod.render_fixed(scene)
    else:
        mod = rtl_path_for(scene)
        engine = args.engine
        if engine == "auto":
            pixels = scene.width * scene.height
            engine = "pysim" if pixels <= 64 * 64 else "compiled"
        vcd_window = args.vcd_window
        if args.vcd and vcd_window is None:
            vcd_window = "0:2000"
        result = mod.render(
            scene,
            engine=engine,
            pipes=args.pipes,
            progress=not args.no_progress,
            vcd=args.vcd,
            vcd_window=vcd_window,
        )
    result.scene = scene.name
    report = write_render(result, out)
    elapsed = time.perf_counter() - t0
    rate = ""
    if "fill_rate_mpix_s" in report:
        rate = (
            f", {report['pixels_per_clock']} pixels/clock = {report['fill_rate_mpix_s']} Mpix/s"
            f" at {report['clock_mhz']:g} MHz"
        )
    print(
        f"{scene.name}: {result.backend}/{result.engine} {report['width']}x{report['height']}"
        f" in {elapsed:.1f} s, {report['cycles']} cycles{rate}"
    )
    # write_render compared the frames already: its report holds the summary's figures
    print(format_summary({**report, "pixels": report["width"] * report["height"]}))
    print(f"files: {out}/frame.png golden.png diff.png report.json")
    return 0
