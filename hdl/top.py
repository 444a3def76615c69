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

from dataclasses import dataclass
from types import SimpleNamespace

from amaranth.hdl import Cat, Const, Module, Mux, Signal, signed, unsigned
from amaranth.lib import data, stream, wiring
from amaranth.lib.fifo import SyncFIFOBuffered
from amaranth.lib.wiring import In, Out, connect

from model.combine_int import CombineMode
from model.errors import ConfigError
from model.pixel_int import PixelConfig
from model.setup import RasterFormat, full_attrs

from .combine import ColourCombine
from .fill import FILL_RUNS, FillUnit, fill_command_layout
from .memport import MemPortSignature
from .memsys import CLIENT_COUNTERS, MemoryArbiter
from .pipe import SkidBuffer, late_count
from .pixel import WORD_BITS, PixelEngine
from .raster import Rasterizer, command_layout
from .regmap import register_entries, register_name

#: the top's own registers (the first entries of the register map)
TOP_REGISTERS = ("control", "depth_base", "color_base", "stride")
REG_CONTROL, REG_DEPTH_BASE, REG_COLOR_BASE, REG_STRIDE = range(4)
REGISTER_NAMES = dict(enumerate(TOP_REGISTERS))
REG_ADDR_BITS = 8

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
OP_ACCUM = 2
OP_FILL = 3
OP_BITS = 2

#: the top's counters: ``Out(32)`` ports (wrap at 2**32)
TOP_COUNTERS = (
    "active_cycles",  # clocks with anything inside the top
    # clocks a register write / accumulation or fill command waited (for the fragment
    # path to drain, or for the unit it goes to to finish its previous command)
    "flush_cycles",
    "draw_wait_cycles",  # clocks a draw waited for a fill (or the accumulation of its buffer)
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
#: per-stage counters of the full top's texture / lighting chain (``<stage>_<name>``)
STAGE_COUNTERS = ("busy", "stall")
#: the texture units' own counters, passed through as ``tmu<k>_<name>`` when present
TMU_COUNTERS = ("cache_hits", "cache_misses", "mem_reads", "miss_stall_cycles")
MEM_CLIENTS = ("depth", "color")


@dataclass(frozen=True)
class TopConfig:
    """What an :class:`AcceleratorTop` is built with (elaboration parameters).

    ``tmus``: 0 (the Gouraud path: rasterizer -> combine -> pixel engine) or 2 (the full
    path: texture-coordinate unit, colour-texture unit, normal-map unit); ``lights``:
    0 (no lighting unit) or 1..4 (a :class:`hdl.lighting.LightingUnit` with that many
    lights and specular model ``specular``; needs ``tmus=2``); ``accum``: an
    accumulation unit (:class:`hdl.accum_unit.AccumUnit`) for AA passes, sums up to
    ``accum_max_weight``; ``dxt1_mode``: the texture units' DXT1 decoder variant.
    """

    tmus: int = 0
    lights: int = 0
    specular: str = "blinn"
    accum: bool = False
    accum_max_weight: int = 4
    dxt1_mode: str = "ideal"
    subpixel_bits: int = 4
    #: fragments the side FIFO beside the texture / lighting chain holds
    #: (>= the chain's latency for full throughput: texcoord + 2 TMUs + lighting ~140 clocks)
    side_depth: int = 256
    #: lines (4 words each) of each texture unit's cache: 256 = 4 KiB (the demo's normal
    #: maps miss 9.3 % of lookups with 64 lines, 6.2 % with 256; colour textures 2.7 / 1.2 %)
    cache_lines: int = 256
    #: a fill unit (:class:`FillUnit`, command op 3): clears write whole words, one a clock,
    #: beside the fragment path
    fill: bool = True

    def __post_init__(self):
        if self.tmus not in (0, 2):
            raise ConfigError(f"top config: tmus={self.tmus}: allowed 0 or 2")
        if not 0 <= self.lights <= 4:
            raise ConfigError(f"top config: lights={self.lights}: allowed 0..4")
        if self.lights and not self.tmus:
            raise ConfigError("top config: the lighting unit needs tmus=2 (its normal map)")
        if not 8 <= self.side_depth <= 4096:
            # the forks' registered room flags give up two entries of every FIFO
            raise ConfigError(f"top config: side_depth={self.side_depth}: allowed 8..4096")

    @property
    def full(self) -> bool:
        return self.tmus > 0

    def raster_format(self) -> RasterFormat:
        if not self.full:
            return RasterFormat(subpixel_bits=self.subpixel_bits)
        return RasterFormat(subpixel_bits=self.subpixel_bits, attrs=full_attrs(self.lights))

    @property
    def clients(self) -> tuple[str, ...]:
        c = list(MEM_CLIENTS)
        if self.full:
            c += ["tex0", "tex1"]
        if self.accum:
            c.append("accum")
        if self.fill:
            c.append("fill")
        return tuple(c)

    @property
    def stages(self) -> tuple[str, ...]:
        """The full path's chain stages between the rasterizer and the combine unit."""
        if not self.full:
            return ()
        return ("texcoord", "tmu0", "tmu1") + (("lighting",) if self.lights else ())


def top_register_layout(addr_bits: int) -> data.StructLayout:
    return data.StructLayout(
        {"control": 32, "depth_base": addr_bits, "color_base": addr_bits, "stride": 12}
    )


def register_blocks(config: TopConfig, addr_bits: int = 24) -> list:
    """``[(block, cfg layout)]`` in register-map order for a top built with ``config``."""
    blocks = [("top", top_register_layout(addr_bits))]
    if config.full:
        from .texcoord import cfg_layout as texcoord_cfg
        from .tmu import cfg_layout as tmu_cfg

        blocks += [
            ("texcoord", texcoord_cfg(config.tmus)),
            ("tmu0", tmu_cfg(addr_bits)),
            ("tmu1", tmu_cfg(addr_bits)),
        ]
    if config.lights:
        from .lighting import config_layout

        blocks.append(("lighting", config_layout(config.lights)))
    if config.accum:
        from .accum_unit import unit_config_layout

        blocks.append(("accum", unit_config_layout(addr_bits)))
    return blocks


def register_map(config: TopConfig, addr_bits: int = 24) -> dict[str, tuple[int, int]]:
    """``{"block.field.path": (address, width)}`` of every register of the top."""
    entries = register_entries(register_blocks(config, addr_bits))
    if len(entries) > (1 << REG_ADDR_BITS):
        raise ConfigError(f"register map: {len(entries)} registers exceed {REG_ADDR_BITS} bits")
    return {register_name(b, p): (a, w) for a, (b, p, w) in enumerate(entries)}


def register_write_layout() -> data.StructLayout:
    return data.StructLayout({"addr": REG_ADDR_BITS, "data": 32})


def top_command_layout(
    fmt: RasterFormat, config: TopConfig | None = None, addr_bits: int = 24
) -> data.StructLayout:
    """``op`` (2 bits: 0 draw, 1 register write, 2 accumulation command, 3 fill) and
    ``arg``: the rasterizer command (:func:`hdl.raster.command_layout`), a register write
    ``{addr 8, data 32}``, an accumulation-unit command or a fill
    (:func:`fill_command_layout`), sharing the low bits."""
    arg = {"tri": command_layout(fmt), "reg": register_write_layout()}
    if config is not None and config.fill:
        arg["fill"] = fill_command_layout(addr_bits)
    if config is not None and config.accum:
        from model.accum_int import AccumUnitParams

        from .accum_unit import unit_command_layout

        arg["accum"] = unit_command_layout(AccumUnitParams(addr_bits, config.accum_max_weight))
    return data.StructLayout({"op": OP_BITS, "arg": data.UnionLayout(arg)})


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


def _vec_fields(lights: int) -> list[str]:
    return [f"l{k}" for k in range(lights)] + (["v"] if lights else [])


def _handshake(m, sources, sinks, pops, pushes):
    """One transfer from the ``sources`` streams (and the read side of the ``pops`` FIFOs)
    to the ``sinks`` streams (and the write side of the ``pushes`` FIFOs): it happens in a
    clock when every source is valid, every popped FIFO has an entry, every pushed FIFO
    has room and every sink is ready. A sink's ``valid`` depends on the other parties'
    ``valid``/room only, never on a ``ready`` (the stream rule); payloads are the
    caller's."""
    from functools import reduce
    from operator import and_

    def all_of(terms):
        return reduce(and_, terms, Const(1))

    offer = [s.valid for s in sources] + [f.r_rdy for f in pops] + [f.w_rdy for f in pushes]
    take = [s.ready for s in sinks]
    for s in sinks:
        m.d.comb += s.valid.eq(all_of(offer))
    for s in sources:
        m.d.comb += s.ready.eq(all_of([t for t in offer if t is not s.valid] + take))
    go = all_of(offer + take)
    for f in pops:
        m.d.comb += f.r_en.eq(go)
    for f in pushes:
        m.d.comb += f.w_en.eq(go)


def _skid_after(m, name, producer):
    """A :class:`SkidBuffer` fed by the ``producer`` stream; returns the skid's output."""
    sk = m.submodules[name] = SkidBuffer(producer.payload.shape())
    connect(m, producer, sk.i)
    return sk.o


def _skid_before(m, name, consumer):
    """A :class:`SkidBuffer` feeding the ``consumer`` stream; returns the skid's input."""
    sk = m.submodules[name] = SkidBuffer(consumer.payload.shape())
    connect(m, sk.o, consumer)
    return sk.i


class AcceleratorTop(wiring.Component):
    """The accelerator: command stream in, frames in external memory.

    Parameters: ``fmt`` (the rasterizer's :class:`~model.setup.RasterFormat`; by default
    the one ``config`` implies), ``config`` (:class:`TopConfig`: which units are built),
    ``addr_bits`` (word address width of the external memory), ``pipes`` (1; several
    pipes are :class:`MultiPipeTop`), ``queue_depth`` (the pixel engine's reads in
    flight per port), ``max_outstanding`` (reads in flight at the external memory).

    Data flow of the full path (``config.tmus == 2``)::

        cmd -> Rasterizer -+-> TexCoordUnit -+-> tmu0 -+-> tmu1 --> LightingUnit --+
                           |  (u = uq/q, LOD) |(colour) |(normal) ^ (diffuse, spec) |
                           |                  +-coord---+-> texel0-----------------+|
                           +-> vec FIFO (light and view vectors) -+                 ||
                           +-> side FIFO (x, y, z, Gouraud base, specular) -------+-> ColourCombine
                                                            -> PixelEngine -> [AccumUnit]
        depth, color, tex0, tex1, accum memory ports -> MemoryArbiter -> ext

    The rasterizer's fragment is forked once (it leaves only when the chain and the vec
    and side FIFOs all take it) and joined once before the combine unit, so order is kept
    and every stall reaches the rasterizer. What a later unit needs travels round the
    units in between in a FIFO (``config.side_depth`` deep each), not as a pass-through tag
    down their pipelines: the side FIFO (to the combine unit), the vec FIFO (vectors to the
    lighting unit), the coord FIFO (tmu1's coordinates round tmu0) and the texel FIFO
    (tmu0's texel round tmu1 and the lighting unit). Each spans part of the side FIFO's
    span, so none stalls before the side FIFO does. With ``tmus == 0`` the rasterizer feeds the
    combine unit directly (the Gouraud path; texel, diffuse and specular inputs held at 0).

    Ports
    -----
    ``cmd``: ``In(stream.Signature(top_command_layout(fmt, config)))``. ``op`` 0: a
    rasterizer command; ``op`` 1: a register write ``{addr, data}`` (:func:`register_map`:
    CONTROL (0, :data:`CONTROL_FIELDS`), DEPTH_BASE (1), COLOR_BASE (2) word addresses,
    STRIDE (3) pixels per row, then every field of every unit's configuration layout);
    ``op`` 2: an accumulation-unit command. Register writes and accumulation commands
    wait until every fragment of earlier draws has left the pixel engine (a flush, as
    state changes on the Voodoo did) and the accumulation unit is idle; draws wait for the
    accumulation unit too (it reads the colour buffer the next pass overwrites).

    ``ext``: ``Out(MemPortSignature(addr_bits, 32))``: depth buffer (Z16, two pixels per
    word), colour buffer (RGB888 or RGB565), textures, accumulation buffer, one memory.

    ``idle``: ``Out(1)``: nothing inside (every write handed to the memory).
    Counters ``Out(32)``: :meth:`counter_names` (:data:`TOP_COUNTERS`, per-stage
    ``<stage>_busy`` / ``_stall``, ``tmu<k>_<cache counter>``, ``accum_busy``, and
    ``mem_<client>_<counter>`` per memory client, :data:`hdl.memsys.CLIENT_COUNTERS`).

    Latency (Gouraud path): command to first fragment 5 clocks (rasterizer), + 4
    (combine), + memory latency + 11 (pixel engine) + 1 (arbiter) to its writes; the full
    path adds the chain's latencies (texture-coordinate unit, two texture units with
    their cache misses, lighting unit). Throughput: one fragment per clock while the
    memory keeps up; with depth test a depth read and two writes per fragment, so the
    arbiter's single write channel limits it to one fragment every two clocks.
    """

    def __init__(
        self,
        fmt: RasterFormat | None = None,
        *,
        config: TopConfig | None = None,
        addr_bits: int = 24,
        pipes: int = 1,
        queue_depth: int = 16,
        max_outstanding: int = 32,
    ):
        self._MustUse__silence = True
        self.config = config = config or TopConfig()
        self.fmt = fmt or config.raster_format()
        names = [a.name for a in self.fmt.attrs]
        want = [a.name for a in config.raster_format().attrs]
        if names != want:
            raise ConfigError(f"accelerator top: the rasterizer must iterate {want}, not {names}")
        if pipes != 1:
            raise ConfigError(f"accelerator top: pipes={pipes}: one pipe (see MultiPipeTop)")
        self._MustUse__silence = False
        self.addr_bits = addr_bits
        self.pipes = pipes
        self.queue_depth = queue_depth
        self.max_outstanding = max_outstanding
        self.z_bits = 16
        self.cmd_layout = top_command_layout(self.fmt, config, addr_bits)
        self.registers = register_map(config, addr_bits)
        ports = {
            "cmd": In(stream.Signature(self.cmd_layout)),
            "ext": Out(MemPortSignature(addr_bits, WORD_BITS)),
            "idle": Out(1),
        }
        for n in self.counter_names():
            ports[n] = Out(32)
        super().__init__(ports)

    def counter_names(self) -> list[str]:
        cfg = self.config
        names = list(TOP_COUNTERS)
        names += [f"{st}_{k}" for st in cfg.stages for k in STAGE_COUNTERS]
        if cfg.full:
            names += [f"tmu{t}_{k}" for t in range(cfg.tmus) for k in TMU_COUNTERS]
        if cfg.accum:
            names += ["accum_busy", "accum_overlap_cycles"]
        if cfg.fill:
            names += ["fill_busy"]
        names += [f"mem_{c}_{k}" for c in cfg.clients for k in CLIENT_COUNTERS]
        return names

    def elaborate(self, platform):
        m = Module()
        cfg = self.config
        fmt = self.fmt
        xb = yb = fmt.pixel_bits - 1  # frames are at most 2**(pixel_bits-1) a side
        m.submodules.raster = rast = Rasterizer(fmt)
        m.submodules.combine = comb = ColourCombine(xb, yb, self.z_bits)
        m.submodules.pixel = pix = PixelEngine(
            xb, yb, self.z_bits, self.addr_bits, queue_depth=self.queue_depth
        )
        # the accumulation and fill units are the arbiter's background clients (they
        # yield to the fragment path's requests: see MemoryArbiter)
        m.submodules.memsys = mem = MemoryArbiter(
            cfg.clients,
            self.addr_bits,
            WORD_BITS,
            max_outstanding=self.max_outstanding,
            background=[c for c in ("accum", "fill") if c in cfg.clients],
        )
        units = {}  # block name -> its cfg port (register targets)
        units["top"] = None
        if cfg.full:
            from .texcoord import TexCoordUnit
            from .tmu import TextureUnit

            # no pass-through tags: what a later unit needs goes round the chain in a
            # FIFO (``_full_path``), not down every unit's pipeline registers
            m.submodules.texcoord = tc = TexCoordUnit(n_tmus=cfg.tmus)
            m.submodules.tmu0 = tmu0 = TextureUnit(
                self.addr_bits, dxt1_mode=cfg.dxt1_mode, cache_lines=cfg.cache_lines
            )
            m.submodules.tmu1 = tmu1 = TextureUnit(
                self.addr_bits, dxt1_mode=cfg.dxt1_mode, cache_lines=cfg.cache_lines
            )
            units.update(texcoord=tc.cfg, tmu0=tmu0.cfg, tmu1=tmu1.cfg)
        if cfg.lights:
            from .lighting import LightingUnit

            m.submodules.lighting = light = LightingUnit(cfg.lights, cfg.specular, "map")
            units["lighting"] = light.regs
        if cfg.accum:
            from .accum_unit import AccumUnit

            m.submodules.accum = acc = AccumUnit(
                addr_bits=self.addr_bits, max_weight=cfg.accum_max_weight
            )
            units["accum"] = acc.cfg
        if cfg.fill:
            m.submodules.fill = fill = FillUnit(self.addr_bits)

        # ---- register file: one register per configuration field (hdl.regmap)
        regs = register_blocks(cfg, self.addr_bits)
        top_regs = Signal(regs[0][1])
        entries = register_entries(regs)
        targets = []
        for block, path, _width in entries:
            view = top_regs if block == "top" else units[block]
            for p in path:
                view = view[p]
            targets.append(view)
        control = top_regs.control
        ctl = {name: control[lsb : lsb + w] for name, lsb, w in CONTROL_FIELDS}
        for name in ("shading", "texture", "tex_fn", "specular"):
            m.d.comb += comb.mode[name].eq(ctl[name])
        for name in ("depth_func", "depth_write", "color_write", "color_format", "dither", "blend"):
            m.d.comb += pix.cfg[name].eq(ctl[name])
        m.d.comb += [
            pix.cfg.depth_base.eq(top_regs.depth_base),
            pix.cfg.color_base.eq(top_regs.color_base),
            pix.cfg.stride.eq(top_regs.stride),
        ]
        # block cfg ports are inputs of the blocks: registers drive them
        block_regs = []
        for (block, path, width), target in zip(entries, targets):
            if block == "top":
                block_regs.append(target)
                continue
            r = Signal(width, name="reg_" + register_name(block, path).replace(".", "_"))
            m.d.comb += target.eq(r)
            block_regs.append(r)

        # ---- rasterizer idle
        if hasattr(rast, "idle"):
            rast_quiet = rast.idle
        else:
            # seen from its counters one clock late: the walker was inactive last clock
            # when idle_cycles moved; its command buffer was empty last clock and is now;
            # no fragment waits at its output
            prev_idle_count = Signal(32)
            buf_empty_prev = Signal()
            m.d.sync += [
                prev_idle_count.eq(rast.idle_cycles),
                buf_empty_prev.eq(rast.cmd.ready),
            ]
            rast_quiet = Signal()
            m.d.comb += rast_quiet.eq(
                (rast.idle_cycles != prev_idle_count)
                & buf_empty_prev
                & rast.cmd.ready
                & ~rast.frag.valid
            )

        # The combine unit hands its fragments to the pixel engine through a skid register,
        # so the combine unit's enable (and the joins and the lighting queue behind it) wait
        # on a flip-flop, not on the pixel engine's issue logic.
        comb_o = _skid_after(m, "comb_skid", comb.o)
        # fragments between the rasterizer's output and the pixel engine's input (the
        # combine unit and its skid register)
        comb_inflight = Signal(range(16))
        comb_in = comb.i.valid & comb.i.ready
        comb_out = comb_o.valid & comb_o.ready
        comb_next = Signal(range(16))
        comb_empty = Signal(init=1)
        m.d.comb += comb_next.eq(comb_inflight + comb_in - comb_out)
        m.d.sync += [comb_inflight.eq(comb_next), comb_empty.eq(comb_next == 0)]
        frag_out = rast.frag.valid & rast.frag.ready
        chain_inflight = Signal(range(4096))
        chain_next = Signal(range(4096))
        chain_empty = Signal(init=1)
        m.d.comb += chain_next.eq(chain_inflight + frag_out - comb_in)
        m.d.sync += [chain_inflight.eq(chain_next), chain_empty.eq(chain_next == 0)]
        # the fragment path holds nothing (every write of earlier draws handed to the arbiter)
        frags_drained_now = Signal()
        m.d.comb += frags_drained_now.eq(rast_quiet & chain_empty & comb_empty & pix.idle)
        # The front end's gate is that flag one clock late: a register, so the commands'
        # accept logic and the register-write selects (which reach every unit) do not wait
        # on the rasterizer's and pixel engine's state logic. Only a draw fills the path,
        # so the registered flag is cleared by the take of a draw; otherwise it trails the
        # path's state by one clock, which only ever delays a command by a clock.
        frags_drained = Signal(init=1)
        accum_idle = ~acc.busy if cfg.accum else 1
        fill_idle = ~fill.busy if cfg.fill else 1
        drained = Signal()  # nothing runs at all
        m.d.comb += drained.eq(frags_drained_now & accum_idle & fill_idle)

        # ---- front end
        # - register writes wait for the fragment path to drain (state changes between
        #   draws); not for the accumulation or fill unit (the accumulation unit latches
        #   its registers when it takes a command, a fill carries its values);
        # - an accumulation command waits for the fragment path (it reads what the pass
        #   wrote) and for any fill (the next pass's buffers are ready when it starts);
        # - a fill waits for the fragment path (it clears what draws use), unless it is
        #   ``ahead`` (for a later pass's buffers), and, if a run starts at the source
        #   buffer of the running accumulation command, for that command;
        # - a draw waits for a running fill that is not ``ahead`` and, if the running
        #   accumulation command reads its colour buffer (COLOR_BASE), for that command.
        # So with two depth and colour buffers in turn (the driver), pass k+1's buffers
        # are filled while pass k draws, and pass k+1 draws beside the accumulation of k.
        # The buffer checks compare start addresses: the driver's buffers (and, with
        # pipes, its bands: fills and accumulation commands cut at the same rows) are
        # disjoint or start together.
        cmd = self.cmd.payload
        reg_pending = Signal()  # a register write taken last clock lands this clock
        cmd_valid = self.cmd.valid & ~reg_pending
        is_draw = cmd.op == OP_DRAW
        is_reg = cmd.op == OP_REG
        is_acc = cmd.op == OP_ACCUM
        is_fill = cmd.op == OP_FILL
        acc_src = Signal(self.addr_bits)  # the running accumulation command's source buffer
        fill_ahead = Signal()  # the running fill is for a later pass

        def acc_reads(base):
            if not cfg.accum:
                return Const(0)
            return acc.busy & (acc_src == base)

        if cfg.accum:
            with m.If(acc.cmd.valid & acc.cmd.ready):
                m.d.sync += acc_src.eq(acc.cfg.src_base)
        fill_holds_draws = (fill.busy & ~fill_ahead) if cfg.fill else Const(0)
        draw_ok = Signal()
        m.d.comb += draw_ok.eq(~fill_holds_draws & ~acc_reads(top_regs.color_base))
        m.d.comb += [
            rast.cmd.valid.eq(cmd_valid & is_draw & draw_ok),
            rast.cmd.payload.eq(cmd.arg.tri),
        ]
        if cfg.accum:
            acc_go = Signal()
            m.d.comb += [
                acc_go.eq(frags_drained & fill_idle),
                acc.cmd.valid.eq(cmd_valid & is_acc & acc_go),
                acc.cmd.payload.eq(cmd.arg.accum),
            ]
            acc_ready = acc.cmd.ready & acc_go
        else:
            acc_ready = 1  # an unknown op is consumed and ignored
        if cfg.fill:
            fc = cmd.arg.fill
            runs = [fc[f"base{k}"] for k in range(FILL_RUNS)]
            fill_go = Signal()
            m.d.comb += [
                fill_go.eq((frags_drained | fc.ahead) & ~Cat(*[acc_reads(b) for b in runs]).any()),
                fill.cmd.valid.eq(cmd_valid & is_fill & fill_go),
                fill.cmd.payload.eq(fc),
            ]
            with m.If(fill.cmd.valid & fill.cmd.ready):
                m.d.sync += fill_ahead.eq(fc.ahead)
            fill_ready = fill.cmd.ready & fill_go
        else:
            fill_ready = 1
        # A register write is applied one clock after it is taken, from a registered
        # one-hot select and data: each register's clock enable is then one flip-flop,
        # whatever unit it lies in. No command is taken in that clock, so the next one
        # sees the register written (a unit that latches its registers when it takes a
        # command latches the new value).
        reg = cmd.arg.reg
        reg_sel = Signal(max(1, len(block_regs)))
        reg_data = Signal(reg.data.shape())
        m.d.comb += self.cmd.ready.eq(
            ~reg_pending
            & Mux(
                is_draw,
                rast.cmd.ready & draw_ok,
                Mux(is_reg, frags_drained, Mux(is_acc, acc_ready, fill_ready)),
            )
        )
        reg_take = cmd_valid & is_reg & frags_drained
        m.d.sync += [reg_sel.eq(0), reg_pending.eq(reg_take)]
        with m.If(reg_take):
            m.d.sync += reg_data.eq(reg.data)
            with m.Switch(reg.addr):
                for addr in range(len(block_regs)):
                    with m.Case(addr):
                        m.d.sync += reg_sel[addr].eq(1)
        for addr, target in enumerate(block_regs):
            with m.If(reg_sel[addr]):
                m.d.sync += target.eq(reg_data)
        draw_take = self.cmd.valid & self.cmd.ready & is_draw
        m.d.sync += frags_drained.eq(frags_drained_now & ~draw_take)

        # ---- rasterizer -> (chain, side FIFO) -> combine
        frag = rast.frag.payload
        ci = comb.i.payload
        stage_counts = {}
        if not cfg.full:
            m.d.comb += [
                comb.i.valid.eq(rast.frag.valid),
                rast.frag.ready.eq(comb.i.ready),
                ci.x.eq(frag.x),
                ci.y.eq(frag.y),
                ci.z.eq(frag.z),
            ]
            for ch in "rgba":
                m.d.comb += ci.shade[ch].eq(frag[ch])
        else:
            self._full_path(
                m, rast, comb, tc, tmu0, tmu1, light if cfg.lights else None, ctl, stage_counts
            )

        # ---- combine -> skid -> pixel engine -> memory
        connect(m, comb_o, pix.i)
        connect(m, pix.depth_mem, mem.depth)
        connect(m, pix.color_mem, mem.color)
        if cfg.full:
            connect(m, tmu0.mem, mem.tex0)
            connect(m, tmu1.mem, mem.tex1)
        # the accumulation and fill units run beside the draws in the background: the
        # arbiter takes their requests only in clocks its slices hold none of the fragment
        # path's of the same kind (the pixel engine's writes and the depth / texture reads
        # keep their full rate; the background units use the idle slots)
        if cfg.accum:
            connect(m, acc.mem, mem.accum)
        if cfg.fill:
            connect(m, fill.mem, mem.fill)
        connect(m, mem.ext, wiring.flipped(self.ext))

        pending = []

        # ---- counters
        def count(name, cond, late=False):
            sig = getattr(self, name)
            if late:  # final once its event has gone: ``idle`` waits for ``pending``
                _, ev = late_count(m, cond, sig, name=f"ev_{name}")
                pending.append(ev)
                return
            with m.If(cond):
                m.d.sync += sig.eq(sig + 1)

        count("active_cycles", ~(drained & mem.idle), late=True)
        count("flush_cycles", self.cmd.valid & ~is_draw & ~self.cmd.ready, late=True)
        count("draw_wait_cycles", self.cmd.valid & is_draw & ~draw_ok, late=True)
        count("fragments", frag_out, late=True)
        count("combine_busy", ~comb_empty)
        count("combine_stall", comb.o.valid & ~comb.o.ready, late=True)
        for st, (busy, stall) in stage_counts.items():
            count(f"{st}_busy", busy)
            count(f"{st}_stall", stall, late=True)
        idle = Signal()
        m.d.comb += [
            idle.eq(drained & mem.idle & ~self.cmd.valid & ~reg_pending & ~Cat(*pending).any()),
            self.idle.eq(idle),
        ]
        if cfg.accum:
            count("accum_busy", acc.busy)
            # the accumulation of one pass beside the fragments of the next
            count("accum_overlap_cycles", acc.busy & ~frags_drained)
        if cfg.fill:
            count("fill_busy", fill.busy)
        if cfg.full:
            for t, unit in enumerate((tmu0, tmu1)):
                for k in TMU_COUNTERS:
                    if hasattr(unit, k):
                        m.d.comb += getattr(self, f"tmu{t}_{k}").eq(getattr(unit, k))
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
        for c in cfg.clients:
            for k in CLIENT_COUNTERS:
                m.d.comb += getattr(self, f"mem_{c}_{k}").eq(getattr(mem, f"{c}_{k}"))
        return m

    def _full_path(self, m, rast, comb, tc, tmu0, tmu1, light, ctl, stage_counts):
        """Fork the rasterizer's fragment into the texture / lighting chain and the FIFOs
        beside it, and join them where their contents are used (see the class docstring).

        Every FIFO is ``config.side_depth`` deep and spans part of the side FIFO's span
        (pushed no earlier, popped no later), so it holds at most as many fragments as the
        side FIFO and is never the one that stalls: the chain's cycles are those of
        passing everything down the units' own pipelines, for a fraction of the
        flip-flops (the vectors alone were ~8k of the top's FFs as tags)."""
        cfg = self.config
        # The rasterizer hands its fragments to the fork through a skid register: its
        # output register's enable (thousands of clock enables) then waits on the skid's
        # flip-flop, not on the fork's AND of the FIFOs' room and the chain's ready (the
        # full top's critical path without it: vec_fifo level -> fork -> rasterizer
        # output CE, 15.8 ns, 14.4 of it routing).
        frag_o = _skid_after(m, "frag_skid", rast.frag)
        frag = frag_o.payload
        rgba = data.StructLayout({c: 8 for c in "rgba"})
        vecs = _vec_fields(cfg.lights)
        vec_layout = data.StructLayout({f"{v}{c}": signed(18) for v in vecs for c in "xyz"})
        side_layout = data.StructLayout(
            {
                "x": frag.x.shape(),
                "y": frag.y.shape(),
                "z": self.z_bits,
                "shade": data.StructLayout({c: 8 for c in "rgba"}),
                "spec": data.StructLayout({c: 8 for c in "rgb"}),
            }
        )
        #: tmu1's coordinates, from the texture-coordinate unit round tmu0
        coord_layout = data.StructLayout(
            {"u": unsigned(32), "v": unsigned(32), "level": unsigned(4), "frac": unsigned(8)}
        )

        def beside(name, layout):
            fifo = SyncFIFOBuffered(width=layout.size, depth=cfg.side_depth)
            m.submodules[name] = fifo
            return fifo, data.View(layout, fifo.r_data)

        def room(name, fifo):
            """``fifo``'s write side for a fork or join, its ``w_rdy`` a register: "at most
            ``depth - 3`` entries last clock", so the inner queue (``depth - 1`` entries
            behind the output register) has room this clock whatever was pushed then. The
            handshake's AND then waits on a flip-flop, not on the FIFO's level compare;
            two entries of ``side_depth`` are given up for it."""
            flag = Signal(name=f"{name}_room")
            m.d.sync += flag.eq(fifo.level < cfg.side_depth - 2)
            return SimpleNamespace(w_rdy=flag, w_en=fifo.w_en)

        side, side_out = beside("side", side_layout)
        coord, coord_out = beside("coord_fifo", coord_layout)
        texel_fifo, texel0 = beside("texel_fifo", rgba)
        vec_fifo, vec_out = beside("vec_fifo", vec_layout) if light is not None else (None, None)

        side_in = Signal(side_layout)
        m.d.comb += [side_in.x.eq(frag.x), side_in.y.eq(frag.y), side_in.z.eq(frag.z)]
        for c in "rgba":
            m.d.comb += side_in.shade[c].eq(frag[c])
        for c, src in zip("rgb", ("sr", "sg", "sb")):
            m.d.comb += side_in.spec[c].eq(frag[src])
        m.d.comb += side.w_data.eq(side_in)
        if vec_fifo is not None:
            vec_in = Signal(vec_layout)
            for v in vecs:
                for c in "xyz":
                    # signed 2.26 iterator -> signed 2.16 (floor): the top 18 bits
                    m.d.comb += vec_in[f"{v}{c}"].eq(frag[f"{v}{c}"][10:])
            m.d.comb += vec_fifo.w_data.eq(vec_in)

        # Each unit of the chain hands its output on through a skid register, whose ready
        # is a flip-flop: a unit's pipeline enable (thousands of clock enables) then
        # depends on its own skid only, not on a chain of readies through the units and
        # handshakes downstream, which crossed the die in the full top. The texture
        # units and the texture-coordinate unit take their input through one too, so a
        # fork or join (and the FIFOs and units on its other side) waits on a flip-flop
        # instead of the unit's own input ready (tmu1's came from its cache-hit logic).
        tc_i, tmu0_i, tmu1_i = (
            _skid_before(m, "tc_in_skid", tc.i),
            _skid_before(m, "tmu0_in_skid", tmu0.i),
            _skid_before(m, "tmu1_in_skid", tmu1.i),
        )

        # fork: the fragment leaves the rasterizer when the chain and every FIFO take it
        ti = tc_i.payload
        _handshake(
            m,
            [frag_o],
            [tc_i],
            pops=[],
            pushes=[room("side", side)] + ([room("vec_fifo", vec_fifo)] if vec_fifo else []),
        )
        for n in ("q", "uq", "vq", "nux", "nvx", "nuy", "nvy"):
            m.d.comb += ti[n].eq(frag[n])

        tc_o, tmu0_o, tmu1_o = (
            _skid_after(m, "tc_skid", tc.o),
            _skid_after(m, "tmu0_skid", tmu0.o),
            _skid_after(m, "tmu1_skid", tmu1.o),
        )

        # texcoord -> tmu0 (colour texel); tmu1's coordinates go round tmu0
        to = tc_o.payload
        t0 = tmu0_i.payload
        _handshake(m, [tc_o], [tmu0_i], pops=[], pushes=[room("coord_fifo", coord)])
        m.d.comb += [
            t0.u.eq(to.u),
            t0.v.eq(to.v),
            t0.level.eq(to.lod[0].level),
            t0.frac.eq(to.lod[0].frac),
            coord.w_data.eq(Cat(to.u, to.v, to.lod[1].level, to.lod[1].frac)),
        ]
        # tmu0 -> tmu1 (normal texel); the colour texel goes round tmu1 (and lighting)
        t1 = tmu1_i.payload
        _handshake(m, [tmu0_o], [tmu1_i], pops=[coord], pushes=[room("texel_fifo", texel_fifo)])
        m.d.comb += [
            t1.u.eq(coord_out.u),
            t1.v.eq(coord_out.v),
            t1.level.eq(coord_out.level),
            t1.frac.eq(coord_out.frac),
            texel_fifo.w_data.eq(tmu0_o.payload.rgba),
        ]
        o1 = tmu1_o.payload
        if light is not None:
            li = light.i.payload
            _handshake(m, [tmu1_o], [light.i], pops=[vec_fifo], pushes=[])
            m.d.comb += [
                li.normal.x.eq(o1.rgba.r),
                li.normal.y.eq(o1.rgba.g),
                li.normal.z.eq(o1.rgba.b),
            ]
            for k in range(cfg.lights):
                for c in "xyz":
                    m.d.comb += li.light[k][c].eq(vec_out[f"l{k}{c}"])
            for c in "xyz":
                m.d.comb += li.view[c].eq(vec_out[f"v{c}"])
            last = light.o
        else:
            last = tmu1_o

        # join: the combine unit takes a fragment when the chain and the FIFOs have it
        ci = comb.i.payload
        _handshake(m, [last], [comb.i], pops=[side, texel_fifo], pushes=[])
        m.d.comb += [
            ci.x.eq(side_out.x),
            ci.y.eq(side_out.y),
            ci.z.eq(side_out.z),
            ci.shade.eq(side_out.shade),
            ci.texel.eq(texel0),
        ]
        if light is not None:
            lo = light.o.payload
            lit = ctl["shading"] >= 2  # phong / perpixel: the lighting unit's colours
            m.d.comb += ci.diffuse.eq(lo.diffuse)
            for c in "rgb":
                m.d.comb += ci.specular[c].eq(Mux(lit, lo.specular[c], side_out.spec[c]))
        else:
            m.d.comb += ci.specular.eq(side_out.spec)

        # per-stage counters: busy = a fragment inside, stall = output waiting
        chain = [("texcoord", tc), ("tmu0", tmu0), ("tmu1", tmu1)]
        if light is not None:
            chain.append(("lighting", light))
        for name, unit in chain:
            inside = Signal(range(256), name=f"{name}_inside")
            i_go = unit.i.valid & unit.i.ready
            o_go = unit.o.valid & unit.o.ready
            m.d.sync += inside.eq(inside + i_go - o_go)
            stage_counts[name] = (inside != 0, unit.o.valid & ~unit.o.ready)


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
        self.pipes = pipes
        self.kw = kw
        self.pipe_tops = [AcceleratorTop(fmt, **kw) for _ in range(pipes)]
        one = self.pipe_tops[0]
        self.fmt = one.fmt
        self.config = one.config
        self.registers = one.registers
        self._names = one.counter_names()
        ports = {"idle": Out(1), "active_cycles": Out(32)}
        for k in range(pipes):
            ports[f"cmd{k}"] = In(stream.Signature(one.cmd_layout))
            ports[f"ext{k}"] = Out(MemPortSignature(one.addr_bits, WORD_BITS))
            for name in self.counter_names():
                ports[f"p{k}_{name}"] = Out(32)
        super().__init__(ports)

    def counter_names(self) -> list[str]:
        """The counters of one pipe (each exported as ``p<k>_<name>``)."""
        return list(self._names)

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
