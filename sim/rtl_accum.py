"""RTL path for hardware-level scenes with AA: passes through the accumulation blender.

``render(scene)`` takes the AA pattern of ``scene.aa`` (:func:`model.aa.aa_pattern`),
renders each pass with the float model (:func:`model.raster.render_hw_pass`, one per
jitter offset, or one ``k`` times bigger pass for ordered-grid modes), quantizes each
pass to RGB888 as its colour buffer would hold it, and streams the passes through
:class:`hdl.accum.AccumBlender` cycle by cycle in pysim, with the memory played by
:class:`sim.memory.MemoryModel`: LOAD the first pass, ACCUMULATE the others, RESOLVE by
the total weight. The resolved frame is compared with the float golden AA frame
(:func:`model.aa.render_hw_scene`) and checked bit for bit against the integer model
(:class:`model.accum_int.AccumBuffer`).

The passes come from the float model by default; ``render(scene, passes="gouraud-rtl")``
draws each pass with the Gouraud rasterizer RTL instead (``report.json``:
``passes_source``).

:func:`run_blender` is the generic driver (commands + pixel frames in, resolved pixels,
memory image, cycles and counters out) used by this path, the tests and the benchmark.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hdl.accum import RGB888, AccumBlender
from model.accum_int import (
    OP_ACCUMULATE,
    OP_CLEAR,
    OP_LOAD,
    OP_RESOLVE,
    SCALE_15,
    AccumBuffer,
    AccumConfig,
    AccumConfigError,
    check_resolve,
    check_sequence,
    rgb888_from_rgb565,
)
from model.errors import AkcelError

from .memory import MemoryConfig, MemoryModel
from .report import RenderResult
from .streams import pack, run_streams, unpack


@dataclass
class Command:
    """One blender command (see :func:`hdl.accum.command_layout`)."""

    op: int
    weight: int = 1
    scale: int = 1
    divisor: int = 1
    rgb565: bool = False
    dither: bool = False
    ogss15: bool = False  #: a 1.5 x 1.5 pass (ogss15 instances)

    @property
    def model_scale(self):
        return SCALE_15 if self.ogss15 else self.scale


def clear() -> Command:
    return Command(OP_CLEAR)


def load(weight: int = 1, scale=1) -> Command:
    """LOAD a pass; ``scale`` 1..4, or 1.5 (GeForce2-style 1.5 x 1.5)."""
    if scale == SCALE_15:
        return Command(OP_LOAD, weight=weight, ogss15=True)
    return Command(OP_LOAD, weight=weight, scale=scale)


def accumulate(weight: int = 1, scale=1) -> Command:
    """ACCUMULATE a pass; ``scale`` 1..4, or 1.5."""
    if scale == SCALE_15:
        return Command(OP_ACCUMULATE, weight=weight, ogss15=True)
    return Command(OP_ACCUMULATE, weight=weight, scale=scale)


def resolve(divisor: int, rgb565: bool = False, dither: bool = False) -> Command:
    return Command(OP_RESOLVE, divisor=divisor, rgb565=rgb565, dither=dither)


@dataclass
class BlenderRun:
    """What :func:`run_blender` observed."""

    resolved: list[np.ndarray]  #: one (H, W, 3) uint8 frame per RESOLVE command
    memory: np.ndarray  #: the memory words after the run
    cycles: int
    cmd_cycles: list[int]  #: cycle at which each command was accepted
    memory_counters: dict = field(default_factory=dict)
    pixels_in: int = 0


def model_run(config: AccumConfig, commands, frames, init_words=None, init_weight=0):
    """The integer model's answer to the same commands: (resolved frames, memory words)."""
    buf = AccumBuffer(config)
    if init_words is not None:
        buf.set_words(init_words, init_weight)
    frames = iter(frames)
    out = []
    for c in commands:
        if c.op == OP_CLEAR:
            buf.clear()
        elif c.op == OP_LOAD:
            buf.load(next(frames), c.weight, c.model_scale)
        elif c.op == OP_ACCUMULATE:
            buf.accumulate(next(frames), c.weight, c.model_scale)
        else:
            out.append(buf.resolve(c.divisor, "rgb565" if c.rgb565 else "rgb888", c.dither))
    return out, buf.words()


def run_blender(
    dut: AccumBlender,
    commands,
    frames,
    *,
    memory: MemoryConfig | None = None,
    memory_words: int | None = None,
    init_words=None,
    seed: int = 0,
    valid_prob: float = 1.0,
    ready_prob: float = 1.0,
    progress=None,
    engine: str = "pysim",
    vcd: str | None = None,
) -> BlenderRun:
    """Run ``commands`` (list of :class:`Command`) on ``dut`` in pysim.

    ``frames``: one uint8 (kH, kW, 3) frame per LOAD/ACCUMULATE, in order.
    ``init_words``: the accumulation buffer's initial memory words (raster order).
    ``progress(cycles)``: called every 1024 cycles (e.g. a tqdm update; pysim only).
    ``engine``: ``"pysim"`` or ``"compiled"`` (:func:`sim.compiled.run_engine`, Verilator,
    with the same memory model in its harness).
    """
    cfg = dut.config
    if not commands or commands[-1].op != OP_RESOLVE:
        # the run ends when the last resolved pixel is out; a RESOLVE runs only after the
        # previous command's writes are all accepted, so the memory image is final then
        raise ValueError("run_blender: the command list must end with a RESOLVE")
    words = memory_words or cfg.base_addr + cfg.words
    if words < cfg.base_addr + cfg.words:
        dut._MustUse__silence = True
        raise AccumConfigError(
            f"a {cfg.width}x{cfg.height} accumulation buffer at base {cfg.base_addr} needs "
            f"{cfg.base_addr + cfg.words} words; the memory holds {words}"
        )
    mem = MemoryModel(dut.mem, words, memory or MemoryConfig(seed=seed))
    if init_words is not None:
        mem.store[cfg.base_addr : cfg.base_addr + cfg.words] = np.asarray(
            init_words, dtype=np.uint64
        )
    fields = {
        "op": [c.op for c in commands],
        "weight": [c.weight for c in commands],
        "scale": [c.scale for c in commands],
        "divisor": [c.divisor for c in commands],
        "rgb565": [int(c.rgb565) for c in commands],
        "dither": [int(c.dither) for c in commands],
    }
    if cfg.ogss15:
        fields["ogss15"] = [int(c.ogss15) for c in commands]
    elif any(c.ogss15 for c in commands):
        dut._MustUse__silence = True
        raise AccumConfigError("a 1.5x1.5 pass needs a blender built with ogss15=True")
    cmd_words = pack(dut.cmd_layout, fields)
    pix = [np.asarray(f, dtype=np.uint8).reshape(-1, 3) for f in frames]
    pix = np.concatenate(pix) if pix else np.zeros((0, 3), np.uint8)
    inputs = {"cmd": cmd_words}
    if len(pix):
        inputs["pixels"] = pack(RGB888, {"r": pix[:, 0], "g": pix[:, 1], "b": pix[:, 2]})
    n_resolve = sum(1 for c in commands if c.op == OP_RESOLVE)
    outputs = {"resolved": n_resolve * cfg.words}
    mem.progress = progress
    extra = [mem.process]
    if engine == "pysim":
        run = run_streams(
            dut,
            inputs,
            outputs,
            seed=seed,
            valid_prob=valid_prob,
            ready_prob=ready_prob,
            extra_processes=extra,
            vcd=vcd,
        )
    else:
        # FP's compiled engine plays the same memory model in its C++ harness
        from .compiled import run_engine

        run = run_engine(
            engine,
            dut,
            inputs,
            outputs,
            name="akcel_accum",
            memories=[mem],
            seed=seed,
            valid_prob=valid_prob,
            ready_prob=ready_prob,
        )
    frames_out = []
    if n_resolve:
        got = unpack(RGB888, run.outputs["resolved"])
        arr = np.stack([got["r"], got["g"], got["b"]], axis=-1).astype(np.uint8)
        frames_out = list(arr.reshape(n_resolve, cfg.height, cfg.width, 3))
    return BlenderRun(
        resolved=frames_out,
        memory=mem.store[cfg.base_addr : cfg.base_addr + cfg.words].copy(),
        cycles=run.cycles,
        cmd_cycles=list(run.in_cycles["cmd"]),
        memory_counters=dict(mem.counters),
        pixels_in=len(pix),
    )


def _quantize(frame) -> np.ndarray:
    """A float pass in [0, 1] as its RGB888 colour buffer holds it (round to nearest)."""
    return np.clip(np.floor(np.asarray(frame, dtype=np.float64) * 255.0 + 0.5), 0, 255).astype(
        np.uint8
    )


PASS_SOURCES = ("model", "gouraud-rtl")


def scene_passes(scene, source: str = "model", engine: str = "pysim"):
    """(frames uint8, scale) of ``scene``'s AA passes.

    ``source="model"``: the float model (:func:`model.raster.render_hw_pass`), quantized
    to RGB888. ``"gouraud-rtl"``: each pass is the scene moved by the pass offset (and
    multiplied by the ogss scale) drawn by the Gouraud rasterizer RTL
    (:func:`sim.rtl_gouraud.render`, ``engine`` pysim or compiled).
    """
    from model.aa import aa_pattern
    from model.raster import render_hw_pass

    if source not in PASS_SOURCES:
        raise AkcelError(f"pass source {source!r}: allowed {', '.join(PASS_SOURCES)}")
    pat = aa_pattern(scene.aa)
    k = int(pat.scale) if pat.kind == "ogss" else 1
    offsets = np.asarray(pat.offsets, dtype=np.float64).reshape(-1, 2)
    if pat.kind == "ogss":
        offsets = np.zeros((1, 2))
    if source == "model":
        return [
            _quantize(render_hw_pass(scene, offset=(float(o[0]), float(o[1])), scale=k))
            for o in offsets
        ], k
    import dataclasses

    from . import rtl_gouraud

    frames = []
    for i, o in enumerate(offsets):
        sub = dataclasses.replace(
            scene,
            width=scene.width * k,
            height=scene.height * k,
            xy=(scene.xy + o) * k,
            aa="none",
            name=f"{scene.name}_pass{i}",
        )
        frames.append(rtl_gouraud.render(sub, engine=engine, progress=False).frame)
    return frames, k


def render(
    scene,
    *,
    engine: str = "pysim",
    pipes: int = 1,
    progress: bool = True,
    vcd=None,
    vcd_window=None,
    memory: MemoryConfig | None = None,
    max_weight: int = 256,
    rgb565: bool = False,
    dither: bool = False,
    passes: str = "model",
    passes_engine: str = "pysim",
) -> RenderResult:
    """Accumulate and resolve ``scene``'s AA passes through the RTL; see the module doc.

    ``passes``: where the passes come from, ``"model"`` (default) or ``"gouraud-rtl"``
    (:func:`scene_passes`; ``passes_engine`` is then the rasterizer's engine).
    """
    from model.aa import render_hw_scene

    if engine not in ("pysim", "compiled"):
        raise AkcelError(f"engine {engine!r}: allowed pysim or compiled")
    if vcd is not None and engine != "pysim":
        raise AkcelError("--vcd: waveforms are dumped by the pysim engine only")
    if pipes != 1:
        raise AkcelError(f"--pipes {pipes}: the accumulation path has one blender")
    if vcd_window is not None and progress:
        print("akcel: note: the pysim waveform covers the whole run (--vcd-window ignored)")
    if getattr(scene, "aa", "none") == "none":
        raise AkcelError(
            f"scene {scene.name!r} has aa 'none': the accumulation path needs an AA mode"
        )
    frames, scale = scene_passes(scene, passes, passes_engine)
    n = len(frames)
    divisor = n * scale * scale
    cfg = AccumConfig(scene.width, scene.height, max_weight=max_weight, max_scale=max(2, scale))
    check_sequence(cfg, n, 1, scale)
    check_resolve(cfg, divisor, "rgb565" if rgb565 else "rgb888")
    dut = AccumBlender(scene.width, scene.height, max_weight=max_weight, max_scale=max(2, scale))
    commands = [load(1, scale)] + [accumulate(1, scale) for _ in frames[1:]]
    commands.append(resolve(divisor, rgb565, dither))
    mem_cfg = memory or MemoryConfig(latency=8, words_per_clock=2.0, seed=1)

    bar = None
    cb = None
    if progress and engine == "pysim":
        from tqdm import tqdm

        est = sum(f.shape[0] * f.shape[1] for f in frames) + cfg.words + 40 * (n + 1)
        bar = tqdm(total=est, unit="cyc", desc=f"accum {scene.name or 'scene'} x{n}")

        def cb(cycles):
            bar.update(cycles - bar.n)

    try:
        run = run_blender(
            dut, commands, frames, memory=mem_cfg, progress=cb, engine=engine, vcd=vcd
        )
        if bar is not None:  # the estimate was approximate: end the bar at the true count
            bar.total = run.cycles
            bar.update(run.cycles - bar.n)
    finally:
        if bar is not None:
            bar.close()
    resolved = run.resolved[0]
    want, _ = model_run(cfg, commands, frames)
    bit_exact = bool(np.array_equal(resolved, want[0]))
    frame = rgb888_from_rgb565(resolved) if rgb565 else resolved
    golden = render_hw_scene(scene).frame
    cc = run.cmd_cycles + [run.cycles]
    per_cmd = [int(b - a) for a, b in zip(cc[:-1], cc[1:])]
    mc = run.memory_counters
    lo, hi = mem_cfg.latency_range
    return RenderResult(
        frame=frame,
        golden=golden,
        cycles=run.cycles,
        backend="rtl",
        engine=engine,
        scene=scene.name,
        extra={
            "path": "sim.rtl_accum",
            "aa": scene.aa,
            "passes": n,
            "scale": scale,
            "divisor": divisor,
            "passes_source": "float model (model.raster.render_hw_pass), quantized to RGB888"
            if passes == "model"
            else f"Gouraud rasterizer RTL (sim.rtl_gouraud, {passes_engine})",
            "output_format": ("rgb565" + ("+dither" if dither else "")) if rgb565 else "rgb888",
            "fragments": run.pixels_in,
            "cycles_per_pass": per_cmd[:n],
            "resolve_cycles": per_cmd[n],
            "bit_exact_vs_integer_model": bit_exact,
            "memory_latency": [lo, hi] if lo != hi else lo,
            "memory_words_per_clock": mem_cfg.words_per_clock,
            "memory_bytes_read": mc["bytes_read"],
            "memory_bytes_written": mc["bytes_written"],
            "memory_reads": mc["reads"],
            "memory_writes": mc["writes"],
            "memory_read_wait_cycles": mc["read_wait_cycles"],
            "memory_write_wait_cycles": mc["write_wait_cycles"],
            "accumulator_channel_bits": cfg.channel_bits,
            "max_weight": cfg.max_weight,
        },
    )


# ======================================================================================
# The accumulation unit of the accelerator top (hdl.accum_unit.AccumUnit): passes in memory
# ======================================================================================


@dataclass
class UnitRun:
    """What :func:`run_unit` observed."""

    memory: np.ndarray  #: the whole memory image after the run (uint32)
    cycles: int
    cmd_cycles: list[int]  #: cycle at which each command was accepted
    counters: dict = field(default_factory=dict)  #: the unit's counters at the end (pysim)
    memory_counters: dict = field(default_factory=dict)


def unit_command(op: int, weight: int = 1, divisor: int = 1, rgb565=False, dither=False):
    from model.accum_int import AccumCommand

    return AccumCommand(op, weight, divisor, rgb565, dither)


def run_unit(
    dut,
    regs,
    commands,
    memory_init,
    *,
    memory: MemoryConfig | None = None,
    seed: int = 0,
    valid_prob: float = 1.0,
    engine: str = "pysim",
    max_cycles: int | None = None,
    check: bool = True,
) -> UnitRun:
    """Run ``commands`` (:class:`model.accum_int.AccumCommand`) on an
    :class:`hdl.accum_unit.AccumUnit` with registers ``regs``
    (:class:`model.accum_int.AccumRegs`) over a memory whose initial image is
    ``memory_init`` (np.uint32 words), played by :class:`sim.memory.MemoryModel`
    (``memory``: its timing). ``regs`` may also be a list, one per command (pysim only):
    the next command's registers are set on the clock after each command is accepted,
    while it runs (the unit samples ``cfg`` on acceptance). ``valid_prob``: command valid
    gaps. ``check``: refuse bad registers and commands first
    (:func:`model.accum_int.check_unit_regs`, :func:`~model.accum_int.check_unit_commands`).
    The run ends when every command has been accepted and the unit is idle again.
    """
    from model.accum_int import check_unit_commands, check_unit_regs

    from .streams import StreamTimeout

    init = np.asarray(memory_init)
    per_cmd = list(regs) if isinstance(regs, list | tuple) else [regs] * len(commands)
    if init.dtype != np.uint32 or init.ndim != 1 or len(per_cmd) != len(commands):
        dut._MustUse__silence = True
        raise AccumConfigError(
            "run_unit: memory_init must be a 1-D np.uint32 array, and regs one AccumRegs or "
            "one per command"
        )
    if check:
        try:
            total = 0
            for c, r in zip(commands, per_cmd):
                check_unit_regs(dut.params, r, len(init))
                total = check_unit_commands(dut.params, r, [c], total)
        except AccumConfigError:
            dut._MustUse__silence = True
            raise
    regs = per_cmd[0]
    mem = MemoryModel(dut.mem, len(init), memory or MemoryConfig(seed=seed))
    mem.store[:] = init.astype(np.uint64)
    names = ("op", "weight", "divisor", "rgb565", "dither")
    cmd_words = pack(dut.cmd_layout, {k: [c.fields()[k] for c in commands] for k in names})
    cfg_values = [pack(dut.cfg_layout, {k: [v] for k, v in r.fields().items()})[0] for r in per_cmd]
    cfg_value = cfg_values[0]
    if max_cycles is None:
        # a generous deadline: every request at a quarter of the memory's rate, plus latency
        p = dut.params
        px = max(r.width * r.height * (2 * r.scale**2 + 3 * p.words_per_pixel) for r in per_cmd)
        reqs = px * max(1, len(commands))
        lo, hi = mem.config.latency_range
        slow = 1.0 / max(0.05, min(mem.config.words_per_clock / 2, 1 - mem.config.stall_prob))
        max_cycles = int(4 * slow * reqs + (hi + 40) * (len(commands) + 1) + 2000)

    if engine != "pysim":
        from .compiled import run_engine

        if len(set(cfg_values)) > 1:
            dut._MustUse__silence = True
            raise AkcelError("run_unit: registers per command need the pysim engine")
        run = run_engine(
            engine,
            dut,
            {"cmd": cmd_words},
            {},
            name="akcel_accum_unit",
            config={"cfg": cfg_value},
            memories=[mem],
            wait_for={"idle": 1},
            seed=seed,
            valid_prob=valid_prob,
            max_cycles=max_cycles,
        )
        counters = {}
    else:
        counters = {}
        state = {"taken": 0}

        async def setup(ctx):
            ctx.set(dut.cfg.as_value(), cfg_value)

        async def finish(ctx):
            n = len(commands)
            cycle = 0
            while True:
                *_, v, r, idle = await ctx.tick().sample(dut.cmd.valid, dut.cmd.ready, dut.idle)
                cycle += 1
                state["taken"] += int(v and r)
                if v and r and state["taken"] < n:  # the next command's registers, at once
                    ctx.set(dut.cfg.as_value(), cfg_values[state["taken"]])
                if state["taken"] == n and idle:
                    break
                if cycle > max_cycles:
                    raise StreamTimeout(
                        f"AccumUnit: {state['taken']} of {n} commands accepted and not idle "
                        f"after {cycle} cycles (deadline {max_cycles})"
                    )
            for name in ("busy_cycles", "stall_cycles", "idle_cycles", "reads", "writes"):
                counters[name] = int(ctx.get(getattr(dut, name)))

        run = run_streams(
            dut,
            {"cmd": cmd_words},
            {},
            seed=seed,
            valid_prob=valid_prob,
            setup=setup,
            finish=finish,
            extra_processes=[mem.process],
        )
    return UnitRun(
        memory=mem.store.astype(np.uint32),
        cycles=run.cycles,
        cmd_cycles=list(run.in_cycles["cmd"]),
        counters=counters,
        memory_counters=dict(mem.counters),
    )
