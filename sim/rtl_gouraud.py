"""RTL path for hardware-level triangle scenes: setup -> Rasterizer RTL -> frame.

``render(scene)`` runs :func:`model.setup.setup_hw_scene` (the driver), streams the
commands through :class:`hdl.raster.Rasterizer` cycle by cycle (pysim through
:func:`sim.streams.run_streams`, or the compiled engine), checks the fragment count
against the bit-exact integer model (:mod:`model.raster_int`) so a lost or extra
fragment fails, and rebuilds the frame from the fragment stream with a small software
pixel engine (:func:`resolve_fragments`: 16-bit Z, depth test less-than against a buffer
cleared to 65535, i.e. 1.0; without Z later triangles overwrite). That stand-in is
replaced by the pixel-engine RTL once the full pipeline exists. The golden frame is
:func:`model.aa.render_hw_scene`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from model.errors import AkcelError
from model.raster_int import rasterize_commands, stream_cycles
from model.setup import RasterCommands, RasterFormat, setup_hw_scene

from .report import RenderResult
from .streams import pack, run_streams, unpack

ENGINES = ("pysim", "compiled")


@dataclass
class RasterRun:
    """One run of the rasterizer RTL over a command batch."""

    fields: dict  #: fragment payload field -> (n,) int64, in stream order
    #: clocks from the first command offered until the last fragment is taken and the
    #: walker is idle
    cycles: int
    busy: int  #: walker clocks doing work
    stall: int  #: walker clocks waiting for frag.ready
    idle: int  #: clocks without a command (cycles - busy - stall)
    seconds: float  #: wall-clock simulation time
    engine: str
    #: CPU seconds of this process (pysim's cost on a loaded machine; the compiled engine
    #: runs in a child process, not counted)
    cpu_seconds: float = 0.0

    @property
    def fragments(self) -> int:
        return int(len(self.fields["x"]))


def run_rasterizer(
    cmds: RasterCommands,
    *,
    engine: str = "pysim",
    seed: int = 0,
    valid_prob: float = 1.0,
    ready_prob: float = 1.0,
    progress: bool = False,
    vcd: str | None = None,
) -> RasterRun:
    """Stream ``cmds`` through the RTL; the fragment count expected is the integer model's."""
    from hdl.raster import Rasterizer, command_layout, fragment_layout

    if engine not in ENGINES:
        raise AkcelError(f"engine {engine!r}: allowed {', '.join(ENGINES)}")
    fmt = cmds.fmt
    expected = len(rasterize_commands(cmds))
    words = pack(command_layout(fmt), cmds.fields()) if len(cmds) else []
    dut = Rasterizer(fmt)
    t0 = time.perf_counter()
    c0 = time.process_time()
    if engine == "compiled":
        if vcd:
            raise AkcelError("--vcd: waveforms are dumped by the pysim engine only")
        from .compiled import compile_component

        model = compile_component(dut, "akcel_raster", progress=progress)
        t0 = time.perf_counter()
        run = model.run(
            {"cmd": words},
            {"frag": expected},
            seed=seed,
            valid_prob=valid_prob,
            ready_prob=ready_prob,
        )
        signals = run.signals
    else:
        counters = {}

        async def sample_counters(ctx):
            # background: the harness runs 16 drain clocks after the last fragment, so the
            # last sample is taken after the walker finished
            names = ("busy_cycles", "stall_cycles", "finish_cycle")
            while True:
                for _ in range(4):
                    await ctx.tick()
                counters.update({n: ctx.get(getattr(dut, n)) for n in names})

        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=expected, unit="frag", desc="rasterizer RTL (pysim)", leave=False)

        def on_progress(done, total):
            if bar is not None:
                bar.update(done - bar.n)

        try:
            run = run_streams(
                dut,
                {"cmd": words},
                {"frag": expected},
                seed=seed,
                valid_prob=valid_prob,
                ready_prob=ready_prob,
                vcd=vcd,
                progress=on_progress,
                extra_processes=[sample_counters],
            )
        finally:
            if bar is not None:
                bar.update(expected - bar.n)
                bar.close()
        signals = counters
    seconds = time.perf_counter() - t0
    cpu = time.process_time() - c0
    busy, stall = signals.get("busy_cycles", 0), signals.get("stall_cycles", 0)
    # the block is done when the last fragment is taken and the walker is idle
    finish = signals.get("finish_cycle", 0)
    last = [c[-1] for c in (run.out_cycles.get("frag", []), run.in_cycles.get("cmd", [])) if c]
    # counted from the clock the first command is offered (the harness's clock 0 or 1)
    start = run.in_cycles["cmd"][0] if run.in_cycles.get("cmd") else 0
    cycles = int(max([c + 1 for c in last] + [finish + 1])) - start if last else 0
    fields = unpack(fragment_layout(fmt), run.outputs["frag"])
    idle = int(max(0, cycles - busy - stall))
    return RasterRun(fields, cycles, int(busy), int(stall), idle, seconds, engine, cpu)


def resolve_fragments(fields: dict, width: int, height: int, background, depth_test: bool):
    """The software stand-in for the pixel engine: (H, W, 3) uint8 frame from fragments in
    stream order. Depth test: a fragment is written when ``z < stored`` (16-bit, cleared
    to 65535); for a pixel that is the first fragment with the smallest ``z`` below 65535.
    Without depth test the last fragment of each pixel wins. Vectorized (sort, no loop)."""
    bg = np.clip(np.floor(np.asarray(background, np.float64) * 255 + 0.5), 0, 255)
    frame = np.empty((height, width, 3), dtype=np.uint8)
    frame[:] = bg.astype(np.uint8)
    x, y = np.asarray(fields["x"]), np.asarray(fields["y"])
    if x.size == 0:
        return frame
    order = np.arange(x.size)
    pix = y * width + x
    if depth_test:
        z = np.asarray(fields["z"])
        keep = z < 65535
        # per pixel: smallest z first, then earliest: the first row of each pixel wins
        srt = np.lexsort((order[keep], z[keep], pix[keep]))
        idx = np.nonzero(keep)[0][srt]
    else:
        idx = np.lexsort((-order, pix))  # latest first
    p = pix[idx]
    first = np.ones(p.size, dtype=bool)
    first[1:] = p[1:] != p[:-1]
    win = idx[first]
    rgb = np.stack([fields[c][win] for c in "rgb"], axis=-1).astype(np.uint8)
    frame[y[win], x[win]] = rgb
    return frame


def render(
    scene,
    *,
    engine="pysim",
    pipes=1,
    progress=True,
    vcd=None,
    vcd_window=None,
    fmt: RasterFormat | None = None,
) -> RenderResult:
    """Render a :class:`model.hwscene.HwScene` (``aa`` none) through the rasterizer RTL."""
    from model.aa import render_hw_scene

    if getattr(scene, "aa", "none") != "none":
        raise AkcelError(
            f"scene {scene.name!r} has aa={scene.aa!r}: the Gouraud path renders one pass; "
            "AA scenes go through the accumulation path (sim.rtl_accum)"
        )
    if pipes != 1:
        raise AkcelError(f"--pipes {pipes}: the Gouraud rasterizer path has one pipe")
    if vcd_window is not None and progress:
        print("akcel: note: the pysim waveform covers the whole run (--vcd-window ignored)")
    fmt = fmt or RasterFormat()
    cmds = setup_hw_scene(scene, fmt)
    run = run_rasterizer(cmds, engine=engine, progress=progress, vcd=vcd)
    depth = scene.z is not None
    frame = resolve_fragments(run.fields, scene.width, scene.height, scene.background, depth)
    golden = render_hw_scene(scene).frame
    n = run.fragments
    extra = {
        "fragments": n,
        "fragments_per_cycle": round(n / run.cycles, 4) if run.cycles else 0.0,
        # the integer model's cycle count (model.raster_int.stream_cycles), exact for this
        # full-rate run: a check of the traversal and a fast estimate for big frames
        "cycles_model": stream_cycles(cmds),
        "triangles": int(scene.num_triangles),
        "commands": len(cmds),
        "busy": {"rasterizer": run.busy},
        "stall": {"rasterizer": run.stall},
        "idle": {"rasterizer": run.idle},
        "sim_seconds": round(run.seconds, 3),
        "fragments_per_second": round(n / run.seconds, 1) if run.seconds > 0 else None,
        "pixel_engine": "software stand-in: 16-bit Z less-than, no blend"
        if depth
        else "software stand-in: no depth test, later triangles overwrite",
        "golden": "model.aa.render_hw_scene (float, model.raster rules)",
    }
    return RenderResult(
        frame=frame,
        golden=golden,
        cycles=run.cycles,
        backend="rtl",
        engine=engine,
        scene=scene.name,
        extra=extra,
    )
