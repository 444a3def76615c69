"""The accelerator top for the Gouraud path: command stream in, frames in external memory.

Data flow (one pipe)::

    cmd --> front end --+--> Rasterizer --> ColourCombine --> PixelEngine ==> MemoryArbiter ==> ext
        (register writes)                                    depth, colour      (one memory)
                                                              memory ports

Every block keeps its own stream interface and its own handshake; the top only joins
streams field by field and adds no buffering that would hide a stall. The texture sampler
(between the rasterizer and the combine unit) and the lighting unit slot in at the
marked join (``_combine_input``): the combine unit already takes ``texel``, ``diffuse``
and ``specular`` inputs, held at zero here.
"""

from __future__ import annotations

from amaranth.hdl import Cat, Module, Mux, Signal
from amaranth.lib import data, stream, wiring
from amaranth.lib.wiring import In, Out, connect

from model.combine_int import CombineMode
from model.errors import ConfigError
from model.pixel_int import PixelConfig
from model.setup import RasterFormat

from .combine import ColourCombine
from .memport import MemPortSignature
from .memsys import CLIENT_COUNTERS, MemoryArbiter
from .pixel import WORD_BITS, PixelEngine
from .raster import Rasterizer, command_layout

#: register addresses of the register file (32-bit registers, written by ``cmd`` op 1)
REG_CONTROL = 0
REG_DEPTH_BASE = 1
REG_COLOR_BASE = 2
REG_STRIDE = 3
REGISTER_NAMES = {
    REG_CONTROL: "control",
    REG_DEPTH_BASE: "depth_base",
    REG_COLOR_BASE: "color_base",
    REG_STRIDE: "stride",
}
REG_ADDR_BITS = 4

#: CONTROL register fields: (name, lsb, width)
CONTROL_FIELDS = (
    ("shading", 0, 2),
    ("texture", 2, 1),
    ("tex_fn", 3, 1),
    ("specular", 4, 1),
    ("depth_func", 8, 3),
    ("depth_write", 11, 1),
    ("color_write", 12, 1),
    ("color_format", 13, 1),
    ("dither", 14, 1),
    ("blend", 15, 1),
)

OP_DRAW = 0
OP_REG = 1

#: the top's counters: ``Out(32)`` ports (wrap at 2**32)
TOP_COUNTERS = (
    "active_cycles",  # clocks with anything inside the top
    "flush_cycles",  # clocks a register write waited for earlier draws to retire
    "fragments",  # fragments out of the rasterizer
    "raster_busy",
    "raster_stall",
    "raster_idle",
    "combine_busy",  # clocks with a fragment inside the combine unit
    "combine_stall",  # clocks its output waited for the pixel engine
    "pixel_fragments_in",
    "pixel_depth_passed",
    "pixel_written",
    "pixel_busy",
    "pixel_hazard_stall",
    "pixel_input_stall",
)
MEM_CLIENTS = ("depth", "color")


def register_write_layout() -> data.StructLayout:
    return data.StructLayout({"addr": REG_ADDR_BITS, "data": 32})


def top_command_layout(fmt: RasterFormat) -> data.StructLayout:
    """``op`` (1 bit: 0 draw, 1 register write) and ``arg``: the rasterizer command
    (:func:`hdl.raster.command_layout`) or a register write ``{addr 4, data 32}``
    (sharing the low bits)."""
    arg = data.UnionLayout({"tri": command_layout(fmt), "reg": register_write_layout()})
    return data.StructLayout({"op": 1, "arg": arg})


def control_word(mode: CombineMode, pixel: PixelConfig) -> int:
    """The CONTROL register value for a combine mode and pixel-engine flags."""
    vals = {**mode.fields(), **pixel.fields()}
    word = 0
    for name, lsb, width in CONTROL_FIELDS:
        v = int(vals[name])
        if not 0 <= v < (1 << width):
            raise ConfigError(f"CONTROL register: {name}={v} does not fit {width} bits")
        word |= v << lsb
    return word


class AcceleratorTop(wiring.Component):
    """The Gouraud-path accelerator: rasterizer, colour combine, pixel engine, memory.

    Parameters: ``fmt`` (the rasterizer's :class:`~model.setup.RasterFormat`, default
    Gouraud RGBA + Z16), ``addr_bits`` (word address width of the external memory),
    ``pipes`` (1; several pipes are :class:`MultiPipeTop`), ``queue_depth`` (the pixel
    engine's reads in flight per port), ``max_outstanding`` (reads in flight at the
    external memory).

    Ports
    -----
    ``cmd``: ``In(stream.Signature(top_command_layout(fmt)))``. ``op`` 0: a rasterizer
    command (box, edges, R/G/B/A signed 12.12, Z signed 20.12; see :mod:`model.setup`);
    ``op`` 1: a register write ``{addr, data}``: CONTROL (0, :data:`CONTROL_FIELDS`: the
    combine mode and the pixel engine's flags), DEPTH_BASE (1) and COLOR_BASE (2), word
    addresses, STRIDE (3), pixels per row. A register write waits until every fragment of
    earlier draws has left the pixel engine (a flush, as state changes on the Voodoo did),
    so it takes effect exactly between two draws.

    ``ext``: ``Out(MemPortSignature(addr_bits, 32))``: depth buffer (Z16, two pixels per
    word), colour buffer (RGB888 or RGB565) and, later, textures, in one memory.

    ``idle``: ``Out(1)``: nothing inside (every write handed to the memory).
    Counters ``Out(32)``: :data:`TOP_COUNTERS`, and ``mem_<client>_<counter>`` for clients
    ``depth``, ``color`` (:data:`hdl.memsys.CLIENT_COUNTERS`).

    Latency: command to first fragment 3 clocks (rasterizer), + 4 (combine), + memory
    latency + 10 (pixel engine) + 1 (arbiter) to its writes. Throughput: one fragment per
    clock while the memory keeps up: without depth test one colour write per fragment;
    with depth test a depth read and two writes per fragment, so the arbiter's single
    write channel limits it to one fragment every two clocks.
    """

    def __init__(
        self,
        fmt: RasterFormat | None = None,
        *,
        addr_bits: int = 24,
        pipes: int = 1,
        queue_depth: int = 16,
        max_outstanding: int = 32,
    ):
        self._MustUse__silence = True
        self.fmt = fmt or RasterFormat()
        names = [a.name for a in self.fmt.attrs]
        if names != ["r", "g", "b", "a", "z"]:
            raise ConfigError(
                f"accelerator top: the rasterizer must iterate r, g, b, a, z, not {names}"
            )
        if pipes != 1:
            raise ConfigError(f"accelerator top: pipes={pipes}: one pipe (see MultiPipeTop)")
        self._MustUse__silence = False
        self.addr_bits = addr_bits
        self.pipes = pipes
        self.queue_depth = queue_depth
        self.max_outstanding = max_outstanding
        self.z_bits = 16
        self.cmd_layout = top_command_layout(self.fmt)
        ports = {
            "cmd": In(stream.Signature(self.cmd_layout)),
            "ext": Out(MemPortSignature(addr_bits, WORD_BITS)),
            "idle": Out(1),
        }
        for n in TOP_COUNTERS:
            ports[n] = Out(32)
        for c in MEM_CLIENTS:
            for k in CLIENT_COUNTERS:
                ports[f"mem_{c}_{k}"] = Out(32)
        super().__init__(ports)

    def elaborate(self, platform):
        m = Module()
        fmt = self.fmt
        xb = yb = fmt.pixel_bits - 1  # frames are at most 2**(pixel_bits-1) a side
        m.submodules.raster = rast = Rasterizer(fmt)
        m.submodules.combine = comb = ColourCombine(xb, yb, self.z_bits)
        m.submodules.pixel = pix = PixelEngine(
            xb, yb, self.z_bits, self.addr_bits, queue_depth=self.queue_depth
        )
        m.submodules.memsys = mem = MemoryArbiter(
            MEM_CLIENTS, self.addr_bits, WORD_BITS, max_outstanding=self.max_outstanding
        )

        # ---- register file
        control = Signal(32)
        depth_base = Signal(self.addr_bits)
        color_base = Signal(self.addr_bits)
        stride = Signal(12)
        ctl = {name: control[lsb : lsb + w] for name, lsb, w in CONTROL_FIELDS}
        for name in ("shading", "texture", "tex_fn", "specular"):
            m.d.comb += comb.mode[name].eq(ctl[name])
        for name in ("depth_func", "depth_write", "color_write", "color_format", "dither", "blend"):
            m.d.comb += pix.cfg[name].eq(ctl[name])
        m.d.comb += [
            pix.cfg.depth_base.eq(depth_base),
            pix.cfg.color_base.eq(color_base),
            pix.cfg.stride.eq(stride),
        ]

        # ---- rasterizer idle, seen from its counters one clock late (it has no idle
        # port): the walker was inactive last clock when idle_cycles moved; its command
        # buffer was empty last clock and is now; no fragment waits at its output
        prev_idle_count = Signal(32)
        buf_empty_prev = Signal()
        m.d.sync += [prev_idle_count.eq(rast.idle_cycles), buf_empty_prev.eq(rast.cmd.ready)]
        rast_quiet = Signal()
        m.d.comb += rast_quiet.eq(
            (rast.idle_cycles != prev_idle_count)
            & buf_empty_prev
            & rast.cmd.ready
            & ~rast.frag.valid
        )

        # fragments inside the combine unit (its latency is 4: at most 4)
        comb_inflight = Signal(range(8))
        comb_in = comb.i.valid & comb.i.ready
        comb_out = comb.o.valid & comb.o.ready
        m.d.sync += comb_inflight.eq(comb_inflight + comb_in - comb_out)
        drained = Signal()
        m.d.comb += drained.eq(rast_quiet & (comb_inflight == 0) & pix.idle)

        # ---- front end: draws to the rasterizer, register writes once drained
        cmd = self.cmd.payload
        is_reg = cmd.op == OP_REG
        m.d.comb += [
            rast.cmd.valid.eq(self.cmd.valid & ~is_reg),
            rast.cmd.payload.eq(cmd.arg.tri),
            self.cmd.ready.eq(Mux(is_reg, drained, rast.cmd.ready)),
        ]
        reg = cmd.arg.reg
        with m.If(self.cmd.valid & is_reg & drained):
            with m.Switch(reg.addr):
                with m.Case(REG_CONTROL):
                    m.d.sync += control.eq(reg.data)
                with m.Case(REG_DEPTH_BASE):
                    m.d.sync += depth_base.eq(reg.data)
                with m.Case(REG_COLOR_BASE):
                    m.d.sync += color_base.eq(reg.data)
                with m.Case(REG_STRIDE):
                    m.d.sync += stride.eq(reg.data)

        # ---- rasterizer -> combine: the join where the sampler and lighting slot in
        frag = rast.frag.payload
        ci = comb.i.payload
        m.d.comb += [
            comb.i.valid.eq(rast.frag.valid),
            rast.frag.ready.eq(comb.i.ready),
            ci.x.eq(frag.x),
            ci.y.eq(frag.y),
            ci.z.eq(frag.z),
        ]
        for ch in "rgba":
            m.d.comb += ci.shade[ch].eq(frag[ch])
        # texel, diffuse, specular: no texture / lighting unit yet (held at 0)

        # ---- combine -> pixel engine -> memory
        connect(m, comb.o, pix.i)
        connect(m, pix.depth_mem, mem.depth)
        connect(m, pix.color_mem, mem.color)
        connect(m, mem.ext, wiring.flipped(self.ext))

        idle = Signal()
        m.d.comb += [idle.eq(drained & mem.idle & ~self.cmd.valid), self.idle.eq(idle)]

        # ---- counters
        def count(name, cond):
            sig = getattr(self, name)
            with m.If(cond):
                m.d.sync += sig.eq(sig + 1)

        count("active_cycles", ~(drained & mem.idle))
        count("flush_cycles", self.cmd.valid & is_reg & ~drained)
        count("fragments", rast.frag.valid & rast.frag.ready)
        count("combine_busy", comb_inflight != 0)
        count("combine_stall", comb.o.valid & ~comb.o.ready)
        m.d.comb += [
            self.raster_busy.eq(rast.busy_cycles),
            self.raster_stall.eq(rast.stall_cycles),
            self.raster_idle.eq(rast.idle_cycles),
            self.pixel_fragments_in.eq(pix.stats.fragments_in),
            self.pixel_depth_passed.eq(pix.stats.depth_passed),
            self.pixel_written.eq(pix.stats.written),
            self.pixel_busy.eq(pix.stats.busy_cycles),
            self.pixel_hazard_stall.eq(pix.stats.hazard_stall_cycles),
            self.pixel_input_stall.eq(pix.stats.input_stall_cycles),
        ]
        for c in MEM_CLIENTS:
            for k in CLIENT_COUNTERS:
                m.d.comb += getattr(self, f"mem_{c}_{k}").eq(getattr(mem, f"{c}_{k}"))
        return m


class MultiPipeTop(wiring.Component):
    """``pipes`` copies of :class:`AcceleratorTop`, each with its own command stream and
    its own memory channel: scan-line-band interleaving, as the Voodoo5's VSA-100 chips
    split a frame (each chip with its own memory).

    The driver (:func:`sim.driver.split_bands`) cuts every rasterizer command into bands
    of ``band_rows`` rows and sends band ``b`` to pipe ``b % pipes``; the cut is exact
    (start values moved by whole steps), so the frame equals the one-pipe frame.

    Ports: ``cmd<k>``, ``ext<k>`` as :class:`AcceleratorTop`'s ``cmd`` and ``ext``; counters
    ``p<k>_<name>`` for every counter of pipe ``k``; ``active_cycles`` (``Out(32)``):
    clocks with any pipe busy; ``idle``: every pipe idle.
    """

    def __init__(self, fmt: RasterFormat | None = None, *, pipes: int = 2, **kw):
        self._MustUse__silence = True
        if pipes not in (2, 4):
            raise ConfigError(f"multi-pipe top: pipes={pipes}: allowed 2 or 4")
        self._MustUse__silence = False
        self.fmt = fmt or RasterFormat()
        self.pipes = pipes
        self.kw = kw
        self.pipe_tops = [AcceleratorTop(self.fmt, **kw) for _ in range(pipes)]
        one = self.pipe_tops[0]
        ports = {"idle": Out(1), "active_cycles": Out(32)}
        for k in range(pipes):
            ports[f"cmd{k}"] = In(stream.Signature(one.cmd_layout))
            ports[f"ext{k}"] = Out(MemPortSignature(one.addr_bits, WORD_BITS))
            for name in self.counter_names():
                ports[f"p{k}_{name}"] = Out(32)
        super().__init__(ports)

    @staticmethod
    def counter_names() -> list[str]:
        return list(TOP_COUNTERS) + [f"mem_{c}_{k}" for c in MEM_CLIENTS for k in CLIENT_COUNTERS]

    def elaborate(self, platform):
        m = Module()
        idles = []
        for k, top in enumerate(self.pipe_tops):
            m.submodules[f"pipe{k}"] = top
            connect(m, wiring.flipped(getattr(self, f"cmd{k}")), top.cmd)
            connect(m, top.ext, wiring.flipped(getattr(self, f"ext{k}")))
            for name in self.counter_names():
                m.d.comb += getattr(self, f"p{k}_{name}").eq(getattr(top, name))
            idles.append(top.idle)
        all_idle = Signal()
        m.d.comb += [all_idle.eq(Cat(*idles).all()), self.idle.eq(all_idle)]
        with m.If(~all_idle):
            m.d.sync += self.active_cycles.eq(self.active_cycles + 1)
        return m
