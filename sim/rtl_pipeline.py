"""RTL path of the accelerator top (:class:`hdl.top.AcceleratorTop`): ``akcel render``.

``render(scene, ...)`` drives a scene through the whole top, cycle by cycle: the driver
(:mod:`sim.driver`) makes the command stream and the cleared board memory, the top
renders into the board memory (:class:`sim.board_memory.BoardMemory` in pysim; the
compiled engine's harness plays the same latency and bandwidth without rows), and the
frame is read back from the colour buffer. ``render_fixed(scene)`` is the bit-exact
integer model of the same top (the blocks' integer models chained), which the RTL frame
equals byte for byte. ``supports(scene)`` says which scenes the top renders:
hardware-level triangle scenes without AA.
"""

from __future__ import annotations

import concurrent.futures
import time
from dataclasses import dataclass, field

import numpy as np

from model.errors import AkcelError

from .board_memory import BoardMemory, BoardMemoryConfig
from .driver import DrawPlan
from .memory import MemoryConfig, MemoryModel
from .report import RenderResult

ENGINES = ("pysim", "compiled")
#: the clock the report states fill rates at (the RasterIX-class FPGA target)
CLOCK_MHZ = 100.0


def supports(scene) -> bool:
    """True for what the top renders: every full scene and every triangle scene."""
    from model.hwscene import HwScene
    from model.scenes import Scene

    return isinstance(scene, HwScene | Scene)


# ---------------------------------------------------------------------------------------
# the integer model of the top


@dataclass
class FixedRun:
    frame: np.ndarray  #: (H, W, 3) uint8
    memory: np.ndarray  #: final board memory, uint32 words
    counters: dict = field(default_factory=dict)


def run_fixed(plan: DrawPlan) -> FixedRun:
    """The top's integer model on one pass: rasterizer -> combine -> pixel engine."""
    from model.combine_int import combine
    from model.pixel_int import process_fragments, read_color
    from model.raster_int import rasterize_commands

    frags = rasterize_commands(plan.cmds)
    n = len(frags)
    v = frags.values
    shade = np.stack([v[c] for c in "rgba"], axis=1)
    zero4 = np.zeros((n, 4), np.int64)
    zero3 = np.zeros((n, 3), np.int64)
    rgb, alpha = combine(plan.mode, shade, zero4, zero3, zero3)
    memory = plan.memory_init.copy()
    pix = process_fragments(
        {
            "x": frags.x,
            "y": frags.y,
            "z": v["z"],
            "r": rgb[:, 0],
            "g": rgb[:, 1],
            "b": rgb[:, 2],
            "a": alpha,
        },
        plan.pixel,
        memory,
        z_bits=16,
    )
    lay = plan.layout
    frame = read_color(memory, plan.pixel, lay.width, lay.height)
    counters = {"fragments": n, "depth_passed": pix.depth_passed, "written": pix.written}
    return FixedRun(frame, memory, counters)


def render_fixed(scene, pipes: int = 1) -> RenderResult:
    """The bit-exact integer model of the whole top (``akcel render --backend fixed``):
    every pass, the accumulation and the resolve, without simulation."""
    from model.pipeline import render_golden

    from .scene_driver import plan_any, run_fixed_scene

    if not supports(scene):
        raise AkcelError(f"scene {getattr(scene, 'name', '')!r}: not a scene the top renders")
    t0 = time.perf_counter()
    plan = plan_any(scene, pipes=pipes)
    frame, _, counters = run_fixed_scene(plan)
    extra = {
        **counters,
        "passes": plan.pattern.passes if plan.pattern.kind == "accum" else 1,
        "aa": plan.pattern.mode,
        "triangles": plan.triangles,
        "model_seconds": round(time.perf_counter() - t0, 3),
        "golden": plan.golden,
    }
    return RenderResult(
        frame=frame,
        golden=render_golden(scene).frame,
        cycles=0,
        backend="fixed",
        engine="numpy",
        scene=plan.scene_name,
        extra=extra,
    )


# ---------------------------------------------------------------------------------------
# the RTL


@dataclass
class TopRun:
    frame: np.ndarray  #: (H, W, 3) uint8, read back from the board memory
    memory: np.ndarray  #: final board memory, uint32 words
    counters: dict  #: the top's counters (hdl.top.TOP_COUNTERS, mem_<client>_<counter>)
    memory_counters: dict  #: the board memory's traffic counters
    seconds: float
    engine: str
    #: one final memory image per memory channel (pipes > 1: one per pipe)
    memories: list = field(default_factory=list)


def run_top(
    plan: DrawPlan,
    *,
    engine: str = "pysim",
    memory: BoardMemoryConfig | MemoryConfig | None = None,
    seed: int = 0,
    valid_prob: float = 1.0,
    progress: bool = False,
    vcd: str | None = None,
    vcd_window=None,
) -> TopRun:
    """Simulate the top on one pass; the frame comes from the board memory's colour buffer.

    ``memory``: the board memory's timing; a :class:`sim.memory.MemoryConfig` instead
    (pysim only) plays ``MemoryModel``, e.g. with a random latency range and stalls.
    ``valid_prob``: random gaps in the command stream(s). With ``plan.pipes`` > 1 the
    :class:`hdl.top.MultiPipeTop` runs, one memory channel per pipe; the frame takes each
    band from its pipe's channel and the counters are summed over the pipes
    (``active_cycles``: clocks with any pipe busy).
    """
    from hdl.top import AcceleratorTop, MultiPipeTop
    from model.pixel_int import read_color
    from model.raster_int import rasterize_commands

    pipes = plan.pipes
    if pipes == 1:
        dut = AcceleratorTop(plan.fmt)
    else:
        dut = MultiPipeTop(plan.fmt, pipes=pipes)
    expected = len(rasterize_commands(plan.cmds))
    sim = simulate(
        dut,
        plan.pipe_words,
        plan.memory_init,
        expected,
        engine=engine,
        memory=memory,
        seed=seed,
        valid_prob=valid_prob,
        progress=progress,
        vcd=vcd,
        vcd_window=vcd_window,
        name=f"akcel_top{pipes}",
    )
    lay = plan.layout
    frames = [read_color(st, plan.pixel, lay.width, lay.height) for st in sim.stores]
    if pipes == 1:
        frame = frames[0]
    else:
        owner = (np.arange(lay.height) // plan.band_rows) % pipes
        frame = frames[0].copy()
        for k in range(1, pipes):
            frame[owner == k] = frames[k][owner == k]
    return TopRun(
        frame,
        sim.stores[0],
        sim.counters,
        sim.board,
        sim.seconds,
        engine,
        sim.stores,
    )


@dataclass
class SimResult:
    stores: list  #: final memory image per channel, uint32
    counters: dict  #: one pipe's counter names, summed over pipes
    board: dict  #: board-memory counters (summed over channels)
    seconds: float
    raw: dict  #: every counter port as read
    #: per command stream: the cycle each command word was accepted
    in_cycles: list = field(default_factory=list)


def simulate(
    dut,
    pipe_words: list,
    memory_init: np.ndarray,
    expected_fragments: int,
    *,
    engine: str = "pysim",
    memory=None,
    seed: int = 0,
    valid_prob: float = 1.0,
    progress: bool = False,
    vcd: str | None = None,
    vcd_window=None,
    name: str = "akcel_top",
    deadline: int | None = None,
) -> SimResult:
    """Run a top (:class:`hdl.top.AcceleratorTop` or :class:`~hdl.top.MultiPipeTop`) on
    its command streams ``pipe_words`` (one list per pipe) until every command is taken
    and the top is idle, on ``engine``, with ``memory_init`` in every channel's memory."""
    from hdl.top import MultiPipeTop

    from .streams import StreamTimeout, run_streams

    if engine not in ENGINES:
        raise AkcelError(f"engine {engine!r}: allowed {', '.join(ENGINES)}")
    memory = memory or BoardMemoryConfig()
    if isinstance(memory, MemoryConfig) and engine != "pysim":
        raise AkcelError("a sim.memory.MemoryConfig memory runs on the pysim engine only")
    multi = isinstance(dut, MultiPipeTop)
    pipes = dut.pipes if multi else 1
    one = dut.counter_names()
    if multi:
        cmd_ports = [f"cmd{k}" for k in range(pipes)]
        ext_ports = [f"ext{k}" for k in range(pipes)]
        names = ["active_cycles"] + [f"p{k}_{n}" for k in range(pipes) for n in one]
    else:
        cmd_ports, ext_ports, names = ["cmd"], ["ext"], list(one)
    inputs = dict(zip(cmd_ports, pipe_words))
    total_words = sum(len(w) for w in pipe_words)
    words = int(memory_init.size)
    if deadline is None:
        deadline = 400 * (expected_fragments + total_words) + 50000
    t0 = time.perf_counter()
    if engine == "compiled":
        if memory.row_miss_cycles:
            # the compiled harness plays sim.memory.MemoryModel: latency and bandwidth only
            memory = BoardMemoryConfig(**{**memory.__dict__, "row_miss_cycles": 0})
        from .compiled import MemoryImage, compile_component

        model = compile_component(dut, name, progress=progress, trace=bool(vcd))
        t0 = time.perf_counter()
        image = MemoryImage(words, memory.memory_config(4), memory_init)
        kw = {}
        if vcd:
            kw = {"vcd": vcd, "vcd_window": vcd_window}
        prog, bar = {}, None
        if progress:
            from tqdm import tqdm

            bar = tqdm(
                total=expected_fragments, unit="frag", desc=f"{name} (compiled)", leave=False
            )

            def show(cycle, values):
                bar.set_postfix_str(f"{cycle} cyc", refresh=False)
                bar.update(sum(values.values()) - bar.n)

            frag = [f"p{k}_fragments" for k in range(pipes)] if multi else ["fragments"]
            prog = {"progress": show, "progress_signals": frag}
        try:
            run = model.run(
                inputs,
                {},
                seed=seed,
                valid_prob=valid_prob,
                memories={e: image for e in ext_ports},
                wait_for={"idle": 1},
                max_cycles=deadline,
                **kw,
                **prog,
            )
        finally:
            if bar is not None:
                bar.close()
        stores = [np.asarray(run.memories[e].store).astype(np.uint32) for e in ext_ports]
        raw = {k: int(run.signals[k]) for k in names}
        accepted = [list(run.in_cycles.get(c, [])) for c in cmd_ports]
        mem_counters = [dict(run.memories[e].counters) for e in ext_ports]
    else:
        init = memory_init.astype(np.uint64)
        mems = []
        for e in ext_ports:
            port = getattr(dut, e)
            if isinstance(memory, MemoryConfig):
                mems.append(MemoryModel(port, words, memory, init=init))
            else:
                mems.append(BoardMemory(port, words, memory, init=init))
        raw = {}
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=expected_fragments, unit="frag", desc=f"{name} (pysim)", leave=False)
        frag_sigs = (
            [getattr(dut, f"p{k}_fragments") for k in range(pipes)] if multi else [dut.fragments]
        )
        ports = [getattr(dut, c) for c in cmd_ports]
        counts = [len(w) for w in pipe_words]

        async def finish(ctx):
            # every command taken and the top idle: the frame is in memory
            taken = [0] * len(ports)
            cycle = 0
            probes = [*[p.valid for p in ports], *[p.ready for p in ports], dut.idle, *frag_sigs]
            while True:
                vals = (await ctx.tick().sample(*probes))[-len(probes) :]
                cycle += 1
                for k in range(len(ports)):
                    taken[k] += int(bool(vals[k] and vals[len(ports) + k]))
                if bar is not None and cycle % 256 == 0:
                    bar.set_postfix_str(f"{cycle} cyc", refresh=False)
                    bar.update(sum(int(v) for v in vals[2 * len(ports) + 1 :]) - bar.n)
                if taken == counts and vals[2 * len(ports)]:
                    break
                if cycle > deadline:
                    raise StreamTimeout(
                        f"accelerator top: not idle after {cycle} cycles ({sum(taken)} of "
                        f"{total_words} commands taken)"
                    )
            for n in names:
                raw[n] = int(ctx.get(getattr(dut, n)))

        kw = {"vcd": vcd, "vcd_window": vcd_window if vcd else None}
        try:
            res = run_streams(
                dut,
                inputs,
                {},
                seed=seed,
                valid_prob=valid_prob,
                extra_processes=[m.process for m in mems],
                finish=finish,
                **kw,
            )
        finally:
            if bar is not None:
                bar.update(expected_fragments - bar.n)
                bar.close()
        stores = [m.store.astype(np.uint32) for m in mems]
        mem_counters = [dict(m.counters) for m in mems]
        accepted = [list(res.in_cycles.get(c, [])) for c in cmd_ports]
    seconds = time.perf_counter() - t0
    if not multi:
        counters, board = raw, mem_counters[0]
    else:
        counters = {n: sum(raw[f"p{k}_{n}"] for k in range(pipes)) for n in one}
        counters["active_cycles"] = raw["active_cycles"]
        counters["per_pipe_active_cycles"] = [raw[f"p{k}_active_cycles"] for k in range(pipes)]
        board = {
            key: sum(c.get(key, 0) for c in mem_counters)
            for key in mem_counters[0]
            if key != "cycles"
        }
        board["cycles"] = max(c.get("cycles", 0) for c in mem_counters)
        board["channels"] = pipes
    return SimResult(stores, counters, board, seconds, raw, accepted)


def _report(plan: DrawPlan, run: TopRun, memory: BoardMemoryConfig) -> dict:
    c = run.counters
    cycles = c["active_cycles"]
    written = c["pixel_written"]
    per_client = {}
    for client in ("depth", "color"):
        per_client[client] = {
            "reads": c[f"mem_{client}_reads"],
            "writes": c[f"mem_{client}_writes"],
            "bytes_read": 4 * c[f"mem_{client}_reads"],
            "bytes_written": c[f"mem_{client}_bytes_written"],
            "read_wait_cycles": c[f"mem_{client}_read_wait_cycles"],
            "write_wait_cycles": c[f"mem_{client}_write_wait_cycles"],
        }
    raster_idle = max(0, cycles - c["raster_busy"] - c["raster_stall"])
    return {
        "cycles_per_pass": [cycles],
        "passes": 1,
        "pipes": plan.pipes,
        "band_rows": plan.band_rows if plan.pipes > 1 else None,
        "per_pipe_active_cycles": c.get("per_pipe_active_cycles", [cycles]),
        "commands": plan.draws,
        "fragments": {
            "generated": c["fragments"],
            "passed": c["pixel_depth_passed"],
            "written": written,
        },
        "busy": {
            "rasterizer": c["raster_busy"],
            "combine": c["combine_busy"],
            "pixel": c["pixel_busy"],
        },
        "stall": {
            "rasterizer": c["raster_stall"],
            "combine": c["combine_stall"],
            "pixel_hazard": c["pixel_hazard_stall"],
            "pixel_input": c["pixel_input_stall"],
            "register_flush": c["flush_cycles"],
        },
        "idle": {
            "rasterizer": raster_idle,
            "combine": max(0, cycles - c["combine_busy"]),
            "pixel": max(0, cycles - c["pixel_busy"]),
        },
        "memory": {
            "clients": per_client,
            "board": run.memory_counters,
            "config": {"kind": type(memory).__name__, **memory.__dict__},
            "bytes_per_clock_used": round(
                (
                    run.memory_counters.get("bytes_read", 0)
                    + run.memory_counters.get("bytes_written", 0)
                )
                / cycles,
                3,
            )
            if cycles
            else 0.0,
        },
        "clock_mhz": CLOCK_MHZ,
        "fill_rate_mpix_s": round(written / cycles * CLOCK_MHZ, 2) if cycles else 0.0,
        "pixels_per_clock": round(written / cycles, 4) if cycles else 0.0,
        "sim_seconds": round(run.seconds, 3),
        "sim_cycles_per_second": round(cycles / run.seconds, 1) if run.seconds > 0 else None,
        "golden": "model.aa.render_hw_scene (float, model.raster rules)",
    }


@dataclass
class SceneRun:
    frame: np.ndarray  #: (H, W, 3) uint8, the final frame read back from memory
    memories: list  #: final memory image per channel (pipe)
    counters: dict
    board: dict
    seconds: float
    engine: str
    #: clocks of each AA pass (from its first command word to the next pass's)
    pass_cycles: list = field(default_factory=list)


def read_frame(plan, stores) -> np.ndarray:
    """The final frame of ``plan`` from the memory image(s): with pipes > 1 every row from
    the pipe whose bands cover it."""
    from model.pixel_int import PixelConfig, read_color

    lay = plan.layout
    cfg = PixelConfig(color_base=lay.frame_base, stride=lay.frame_stride)
    frames = [read_color(st, cfg, lay.width, lay.height) for st in stores]
    if len(frames) == 1:
        return frames[0]
    scale = lay.pass_width // lay.width
    owner = ((np.arange(lay.height) * scale) // plan.band_rows) % len(frames)
    frame = frames[0].copy()
    for k in range(1, len(frames)):
        frame[owner == k] = frames[k][owner == k]
    return frame


def build_top(plan):
    """The top a plan runs on: :class:`hdl.top.AcceleratorTop` built with the plan's
    :class:`hdl.top.TopConfig`, or :class:`hdl.top.MultiPipeTop` for pipes > 1."""
    from hdl.top import AcceleratorTop, MultiPipeTop

    if plan.pipes == 1:
        return AcceleratorTop(config=plan.config)
    return MultiPipeTop(pipes=plan.pipes, config=plan.config)


def top_name(plan) -> str:
    c = plan.config
    parts = [f"akcel_top{plan.pipes}"]
    if c.full:
        parts.append(f"t{c.tmus}l{c.lights}{c.specular[0]}")
    if c.accum:
        parts.append(f"a{c.accum_max_weight}")
    return "_".join(parts)


def run_scene(
    plan,
    *,
    engine: str = "pysim",
    memory=None,
    seed: int = 0,
    valid_prob: float = 1.0,
    progress: bool = False,
    vcd: str | None = None,
    vcd_window=None,
) -> SceneRun:
    """Simulate a :class:`sim.scene_driver.ScenePlan` (every pass, the accumulation and the
    resolve) on the top; the frame is read back from the board memory."""
    dut = build_top(plan)
    sim = simulate(
        dut,
        plan.pipe_words,
        plan.memory_init,
        plan.fragments_expected,
        engine=engine,
        memory=memory,
        seed=seed,
        valid_prob=valid_prob,
        progress=progress,
        vcd=vcd,
        vcd_window=vcd_window,
        name=top_name(plan),
    )
    frame = read_frame(plan, sim.stores)
    from .scene_driver import pass_starts

    # a pass begins when its first command word is taken (the latest over the pipes)
    lists = plan.pipe_items if plan.pipes > 1 else [plan.items]
    begin = None
    for items, acc in zip(lists, sim.in_cycles):
        st = [acc[i] if i < len(acc) else 0 for i in pass_starts(plan, items)]
        begin = st if begin is None else [max(a, b) for a, b in zip(begin, st)]
    total = sim.counters["active_cycles"]
    pass_cycles = []
    if begin:
        edges = [*begin[1:], max(total, begin[-1])]
        pass_cycles = [int(b - a) for a, b in zip(begin, edges)]
        pass_cycles[0] += int(begin[0])  # the first pass also holds the start-up
    return SceneRun(frame, sim.stores, sim.counters, sim.board, sim.seconds, engine, pass_cycles)


def scene_report(plan, run: SceneRun, memory) -> dict:
    """The per-frame report (JSON / CSV) of a scene run."""
    c = run.counters
    cycles = c["active_cycles"]
    written = c["pixel_written"]
    cfg = plan.config
    per_client = {}
    for client in cfg.clients:
        per_client[client] = {
            "reads": c[f"mem_{client}_reads"],
            "writes": c[f"mem_{client}_writes"],
            "bytes_read": 4 * c[f"mem_{client}_reads"],
            "bytes_written": c[f"mem_{client}_bytes_written"],
            "read_wait_cycles": c[f"mem_{client}_read_wait_cycles"],
            "write_wait_cycles": c[f"mem_{client}_write_wait_cycles"],
        }
    busy = {"rasterizer": c["raster_busy"], "combine": c["combine_busy"], "pixel": c["pixel_busy"]}
    stall = {
        "rasterizer": c["raster_stall"],
        "combine": c["combine_stall"],
        "pixel_hazard": c["pixel_hazard_stall"],
        "pixel_input": c["pixel_input_stall"],
        "register_flush": c["flush_cycles"],
    }
    for st in cfg.stages:
        busy[st] = c[f"{st}_busy"]
        stall[st] = c[f"{st}_stall"]
    if cfg.accum:
        busy["accum"] = c["accum_busy"]
    if cfg.fill:
        busy["fill"] = c["fill_busy"]
    stall["draw_wait"] = c["draw_wait_cycles"]
    idle = {k: max(0, cycles - v) for k, v in busy.items()}
    idle["rasterizer"] = max(0, cycles - c["raster_busy"] - c["raster_stall"])
    tmu = {}
    if cfg.full:
        for t in range(cfg.tmus):
            d = {
                k: c.get(f"tmu{t}_{k}", 0)
                for k in ("cache_hits", "cache_misses", "mem_reads", "miss_stall_cycles")
            }
            looks = d["cache_hits"] + d["cache_misses"]
            d["hit_rate"] = round(d["cache_hits"] / looks, 4) if looks else None
            tmu[f"tmu{t}"] = d
    passes = plan.pattern.passes if plan.pattern.kind == "accum" else 1
    board = run.board
    return {
        "passes": passes,
        "aa": plan.pattern.mode,
        "pipes": plan.pipes,
        "band_rows": plan.band_rows if plan.pipes > 1 else None,
        "per_pipe_active_cycles": c.get("per_pipe_active_cycles", [cycles]),
        "cycles_per_pass": run.pass_cycles,
        "cycles_per_pass_mean": round(cycles / passes, 1),
        "draws": plan.draws,
        "triangles": plan.triangles,
        "fragments": {
            "generated": c["fragments"],
            "passed": c["pixel_depth_passed"],
            "written": written,
        },
        "busy": busy,
        "stall": stall,
        "idle": idle,
        # clocks the accumulation of one pass ran beside the fragments of the next
        "accum_overlap_cycles": c.get("accum_overlap_cycles", 0),
        "texture_units": tmu,
        "memory": {
            "clients": per_client,
            "board": board,
            "config": {"kind": type(memory).__name__, **memory.__dict__},
            "bytes_per_clock_used": round(
                (board.get("bytes_read", 0) + board.get("bytes_written", 0)) / cycles, 3
            )
            if cycles
            else 0.0,
        },
        "top_config": {**plan.config.__dict__},
        "clock_mhz": CLOCK_MHZ,
        "fill_rate_mpix_s": round(written / cycles * CLOCK_MHZ, 2) if cycles else 0.0,
        "pixels_per_clock": round(written / cycles, 4) if cycles else 0.0,
        "sim_seconds": round(run.seconds, 3),
        "sim_cycles_per_second": round(cycles / run.seconds, 1) if run.seconds > 0 else None,
        "golden": plan.golden,
    }


def render(
    scene,
    *,
    engine="pysim",
    pipes=1,
    progress=True,
    vcd=None,
    vcd_window=None,
    memory: BoardMemoryConfig | None = None,
) -> RenderResult:
    """Render ``scene`` (any built-in kind: full scenes through the full top, triangle
    scenes through the Gouraud top; every AA pass through the accumulation unit)."""
    from model.pipeline import render_golden

    from .scene_driver import plan_any

    memory = memory or BoardMemoryConfig()
    plan = plan_any(scene, pipes=pipes)
    # the float golden frame is computed beside the simulation (the compiled engine runs
    # in a subprocess and NumPy releases the GIL): on two cores it costs no wall time
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        golden = pool.submit(lambda: render_golden(scene).frame)
        run = run_scene(
            plan, engine=engine, memory=memory, progress=progress, vcd=vcd, vcd_window=vcd_window
        )
        extra = scene_report(plan, run, memory)
        golden_frame = golden.result()
    return RenderResult(
        frame=run.frame,
        golden=golden_frame,
        cycles=run.counters["active_cycles"],
        backend="rtl",
        engine=engine,
        scene=plan.scene_name,
        extra=extra,
    )
