"""The pixel engine: depth test and write, colour write with optional alpha blend.

Reads and writes the depth and colour buffers through two :class:`hdl.memport.MemPortSignature`
ports (32-bit words), pipelined so that one fragment per clock goes through while the memory
keeps up, with read-after-write hazards between fragments of the same pixel resolved by
holding the younger fragment (nothing lost, order kept). The arithmetic is specified, and
modelled bit-exactly, by :mod:`model.pixel_int`.
"""

from __future__ import annotations

from amaranth.hdl import Array, Cat, Const, Module, Mux, Signal
from amaranth.lib import data, stream, wiring
from amaranth.lib.memory import Memory
from amaranth.lib.wiring import In, Out

from model.errors import ConfigError

from .combine import pixel_fragment_layout
from .dsp import multiply
from .memport import MemPortSignature
from .pipe import PipeCtrl, SkidRegister, delay, late_count

WORD_BITS = 32
STRIDE_BITS = 12


def pixel_config_layout(addr_bits: int = 24) -> data.StructLayout:
    """The per-draw registers; meanings in :class:`model.pixel_int.PixelConfig`."""
    return data.StructLayout(
        {
            "depth_func": 3,
            "depth_write": 1,
            "color_write": 1,
            "color_format": 1,
            "dither": 1,
            "blend": 1,
            "interleave": 1,  # Z16 and RGB565 of a pixel in one word (z_bits 16 only)
            "depth_base": addr_bits,
            "color_base": addr_bits,
            "stride": STRIDE_BITS,
        }
    )


#: free-running event counters (wrap at 2**32)
PixelStatsLayout = data.StructLayout(
    {
        "fragments_in": 32,  # fragments accepted on ``i``
        "depth_passed": 32,  # fragments that passed the depth test
        "written": 32,  # colour writes issued
        "busy_cycles": 32,  # cycles with any fragment inside the engine
        "hazard_stall_cycles": 32,  # cycles the issue stage held a fragment for an older same pixel
        "input_stall_cycles": 32,  # cycles ``i.valid`` was high and ``i.ready`` low
    }
)


def _flag_layout():
    return data.StructLayout(
        {
            "depth_func": 3,
            "depth_write": 1,
            "color_write": 1,
            "color_format": 1,
            "dither": 1,
            "blend": 1,
            "interleave": 1,
        }
    )


class _Handshake:
    """The valid/ready pair between two internal pipeline sections (for PipeCtrl)."""

    def __init__(self, name):
        self.valid = Signal(name=f"{name}_valid")
        self.ready = Signal(name=f"{name}_ready")


class _ResponseFifo(wiring.Component):
    """A first-word-fall-through FIFO like ``amaranth.lib.fifo.SyncFIFO`` (same ports,
    same behaviour cycle for cycle) whose ``r_rdy`` and ``w_rdy`` are registers: the
    pixel engine's pop decision depends on ``r_rdy`` and fans out to the read pointer,
    so a level compare in front of it was two LUT levels on a critical path."""

    def __init__(self, width: int, depth: int):
        self.width, self.depth = width, depth
        super().__init__(
            {
                "w_data": In(width),
                "w_en": In(1),
                "w_rdy": Out(1, init=1),
                "r_data": Out(width),
                "r_en": In(1),
                "r_rdy": Out(1),
            }
        )

    def elaborate(self, platform):
        m = Module()
        n = self.depth
        storage = m.submodules.storage = Memory(shape=self.width, depth=n, init=[])
        w_port = storage.write_port()
        r_port = storage.read_port(domain="comb")
        produce = Signal(range(n))
        consume = Signal(range(n))
        level = Signal(range(n + 1))
        do_read = self.r_rdy & self.r_en
        do_write = self.w_rdy & self.w_en
        m.d.comb += [
            w_port.addr.eq(produce),
            w_port.data.eq(self.w_data),
            w_port.en.eq(do_write),
            r_port.addr.eq(consume),
            self.r_data.eq(r_port.data),
        ]
        with m.If(do_write):
            m.d.sync += produce.eq(produce + 1)
        with m.If(do_read):
            m.d.sync += consume.eq(consume + 1)
        with m.If(do_write & ~do_read):
            m.d.sync += [level.eq(level + 1), self.r_rdy.eq(1), self.w_rdy.eq(level != n - 1)]
        with m.If(do_read & ~do_write):
            m.d.sync += [level.eq(level - 1), self.r_rdy.eq(level != 1), self.w_rdy.eq(1)]
        return m


class PixelEngine(wiring.Component):
    """Depth test, depth write, colour write (RGB565 or RGB888) and alpha blend.

    Ports
    -----
    ``cfg``: ``In(pixel_config_layout(addr_bits))``, the per-draw registers: ``depth_func``
    3 bits (never, less, equal, lequal, greater, notequal, gequal, always), ``depth_write``,
    ``color_write``, ``color_format`` (0 RGB565, 1 RGB888), ``dither`` (RGB565 only),
    ``blend`` (``src*a + dst*(1-a)``), ``depth_base`` / ``color_base`` word addresses,
    ``stride`` pixels per row (12 bits). Sampled with each fragment as it enters and carried
    with it, so it may change as soon as the previous draw's last fragment is accepted.

    ``i``: stream of :func:`hdl.combine.pixel_fragment_layout`: ``x``, ``y`` unsigned pixel
    coordinates, ``z`` unsigned 0.z_bits, ``color`` RGBA8 (``a`` used by the blend only).

    ``depth_mem``, ``color_mem``: :class:`hdl.memport.MemPortSignature` ``(addr_bits, 32)``.
    Depth: Z24 one pixel per word (bits 0..23, mask ``0b0111``), Z16 two per word.
    Colour: RGB888 ``0x00RRGGBB`` one per word, RGB565 two per word (pixel ``i`` in half
    ``i & 1``). Pixel index ``i = y*stride + x``; words written with byte masks only.
    A depth read is issued only for a test that needs it (not never/always); a colour read
    only when blending.

    ``stats``: ``Out(PixelStatsLayout)`` event counters. ``idle``: ``Out(1)``, no fragment
    anywhere inside (the top waits for it before reading the buffers).

    Timing: E0 the fragment and ``cfg`` registered (``y`` and ``stride`` in the
    multiplier's operand registers), E1 ``y*stride`` (the multiplier's product register,
    :func:`hdl.dsp.multiply`), E2 the pixel index ``y*stride + x``
    and the hazard match vector, E3 word addresses ``base + index`` (halved for 16-bit
    pixels; the hazard OR also gets this clock), then issue (reads requested; the fragment
    enters an in-flight queue of ``queue_depth`` entries); once its read data is back (any
    memory latency): R1 depth compare (less, equal) and colour unpack, R2 the depth
    function's verdict and the blend products (registered multiplies), R3/R4 exact
    ``/255``, R5/R6 RGB565 quantization (dither or round), R7 word/mask packing, which
    presents the writes. Skid registers (no added latency) sit
    before the issue decision and before the write requests, so neither the late issue
    decision nor the memory's ``ready`` reaches a pipeline's shared enable; ``i.ready`` is
    a function of registers only. With memory answering in ``L`` cycles: ``L + 12``
    clocks from a fragment's acceptance on ``i`` to its write requests. Throughput one
    fragment per clock while each port accepts a read and a write per clock and no
    fragment finds an older fragment of the same pixel in flight; up to ``queue_depth``
    reads are outstanding per port, so ``queue_depth`` >= ``L`` keeps the rate.

    Hazard rule: a fragment that reads (depth test or blend) waits at issue while any
    older fragment of the same (x, y) is between issue and the clock after its write
    requests' acceptance;
    its reads are therefore accepted on a later edge than the older writes, and the memory
    port contract returns the new data. The check compares the low ``hazard_bits`` (6) of
    x and of y: pixels that agree there (64 apart) also wait, which costs cycles, never
    correctness. ``read_resp.ready`` is always high (the response FIFOs have room for every
    outstanding read).
    """

    RESOLVE_STAGES = 7

    def __init__(
        self,
        x_bits: int = 11,
        y_bits: int = 11,
        z_bits: int = 24,
        addr_bits: int = 24,
        queue_depth: int = 16,
        hazard_bits: int = 6,
    ):
        if not 2 <= queue_depth <= 64 or queue_depth & (queue_depth - 1):
            raise ConfigError(
                f"pixel engine: queue_depth={queue_depth} must be a power of two in 2..64"
            )
        if not 8 <= addr_bits <= 32:
            raise ConfigError(f"pixel engine: addr_bits={addr_bits} outside 8..32")
        if not 1 <= hazard_bits <= 16:
            raise ConfigError(f"pixel engine: hazard_bits={hazard_bits} outside 1..16")
        self.x_bits, self.y_bits, self.z_bits = x_bits, y_bits, z_bits
        #: low bits of x and of y the hazard slots keep and compare (conservative: pixels
        #: that agree in these bits count as the same pixel, which costs a stall, no error)
        self.hazard_x_bits = min(hazard_bits, x_bits)
        self.hazard_y_bits = min(hazard_bits, y_bits)
        self.addr_bits = addr_bits
        self.queue_depth = queue_depth
        #: hazard-ring slots, at least the queue + the resolve stages + the write skid
        #: register + the clock a slot is held after its writes, rounded up to a power of 2
        self.cam_slots = 1 << (queue_depth + self.RESOLVE_STAGES + 1).bit_length()
        self.frag_layout = pixel_fragment_layout(x_bits, y_bits, z_bits)
        self.cfg_layout = pixel_config_layout(addr_bits)
        super().__init__(
            {
                "cfg": In(self.cfg_layout),
                "i": In(stream.Signature(self.frag_layout)),
                "depth_mem": Out(MemPortSignature(addr_bits, WORD_BITS)),
                "color_mem": Out(MemPortSignature(addr_bits, WORD_BITS)),
                "stats": Out(PixelStatsLayout),
                "idle": Out(1),
            }
        )

    def elaborate(self, platform):
        m = Module()
        zb, ab = self.z_bits, self.addr_bits
        flags_layout = _flag_layout()
        # ---- E0: the fragment and the registers, registered; E1, E2: pixel index and
        # word addresses -------------------------------------------------------------
        e_out = _Handshake("issue")
        ectl = PipeCtrl(m, self.i, e_out, depth=4, name="entry")
        # E0 takes the input as it is accepted, so the multiply's operands (and every
        # other E1 input) are registers: the input is the top's skid-register mux, and
        # routed into the DSP as well it was the Gouraud top's critical path. The
        # multiplier keeps y and stride in its own input registers (E0) and its product
        # in its output register (E1) under ECP5 synthesis (hdl.dsp).
        frag = delay(m, ectl, self.i.payload, 1, "e0_frag")
        cfg = Signal(self.cfg_layout, name="e0_cfg")
        with m.If(ectl.en):
            m.d.sync += cfg.eq(self.cfg)
        e1_prod = multiply(m, self.i.payload.y, self.cfg.stride, en=ectl.en, name="ystride")
        e1_flags = Signal(flags_layout)
        e1_zbase = Signal(ab)
        e1_cbase = Signal(ab)
        e1_need_zr = Signal()
        e1_need_cr = Signal()
        # interleaved depth and colour exist only with 16-bit depth (the register is
        # ignored otherwise; the model refuses the combination)
        interleave = cfg.interleave if zb == 16 else Const(0, 1)
        needs_test = (cfg.depth_func != 0) & (cfg.depth_func != 7)
        needs_dst = cfg.blend & cfg.color_write & (cfg.depth_func != 0)
        with m.If(ectl.en):
            m.d.sync += [
                # a depth read only for a test that needs one, a colour read only to blend;
                # interleaved, the one word read carries both
                e1_need_zr.eq(needs_test | (needs_dst & interleave)),
                e1_need_cr.eq(needs_dst & ~interleave),
                e1_zbase.eq(cfg.depth_base),
                e1_cbase.eq(cfg.color_base),
            ]
            for name in flags_layout.members:
                m.d.sync += e1_flags[name].eq(interleave if name == "interleave" else cfg[name])
        e1_frag = delay(m, ectl, frag, 1, "e1_frag")

        # E2: index = y*stride + x; E3: base + index (or + index/2 for 16-bit pixels). (The
        # two adds in one clock were a 24-level carry path.)
        e2_idx = Signal(self.y_bits + STRIDE_BITS + 1)
        with m.If(ectl.en):
            m.d.sync += e2_idx.eq(e1_prod + e1_frag.x)
        e2_frag = delay(m, ectl, e1_frag, 1, "e2_frag")
        e2_flags = delay(m, ectl, e1_flags, 1, "e2_flags")
        e2_zbase = delay(m, ectl, e1_zbase, 1, "e2_zbase")
        e2_cbase = delay(m, ectl, e1_cbase, 1, "e2_cbase")
        e2_need_zr = delay(m, ectl, e1_need_zr, 1, "e2_need_zr")
        e2_need_cr = delay(m, ectl, e1_need_cr, 1, "e2_need_cr")

        # E3: the word addresses; it also gives the hazard OR over E2's registered match
        # vector a clock of its own before the fragment can be the issue candidate
        e2_fields = {
            "frag": e2_frag,
            "flags": e2_flags,
            "need_zr": e2_need_zr,
            "need_cr": e2_need_cr,
        }
        e3 = {k: delay(m, ectl, v, 1, f"e3_{k}") for k, v in e2_fields.items()}
        e3["zaddr"], e3["caddr"] = Signal(ab, name="e3_zaddr"), Signal(ab, name="e3_caddr")
        e3["zsel"], e3["csel"] = Signal(name="e3_zsel"), Signal(name="e3_csel")
        idx = e2_idx
        with m.If(ectl.en):
            with m.If(e2_flags.interleave):  # one word per pixel: colour low half, Z high
                m.d.sync += [
                    e3["zaddr"].eq(e2_zbase + idx),
                    e3["zsel"].eq(1),
                    e3["caddr"].eq(e2_zbase + idx),
                    e3["csel"].eq(0),
                ]
            with m.Else():
                if zb == 16:
                    m.d.sync += [e3["zaddr"].eq(e2_zbase + (idx >> 1)), e3["zsel"].eq(idx[0])]
                else:
                    m.d.sync += [e3["zaddr"].eq(e2_zbase + idx), e3["zsel"].eq(0)]
                with m.If(e2_flags.color_format == 0):
                    m.d.sync += [e3["caddr"].eq(e2_cbase + (idx >> 1)), e3["csel"].eq(idx[0])]
                with m.Else():
                    m.d.sync += [e3["caddr"].eq(e2_cbase + idx), e3["csel"].eq(0)]

        # ---- issue: reads, hazard check, in-flight queue ----------------------------
        entry_layout = data.StructLayout(
            {
                "z": zb,
                "color": 32,
                "flags": flags_layout,
                "zaddr": ab,
                "zsel": 1,
                "caddr": ab,
                "csel": 1,
                "need_zr": 1,
                "need_cr": 1,
                "dxy": 4,  # x & 3, y & 3 for the dither
            }
        )
        n = self.queue_depth
        # the in-flight queue: a ring whose free slot at the write pointer is written every
        # clock, so only the pointer (not the RAM's write enable) waits for the issue decision
        queue_ram = m.submodules.queue = Memory(shape=entry_layout.size, depth=n, init=[])
        q_w = queue_ram.write_port()
        q_r = queue_ram.read_port(domain="comb")
        q_wptr = Signal(range(n))
        q_rptr = Signal(range(n))
        q_level = Signal(range(n + 1))
        # level != n and level != 0 as registers of their own (updated with the level):
        # both sit at the start of the issue and pop decisions
        q_room = Signal(init=1)
        q_any = Signal()
        m.d.comb += q_r.addr.eq(q_rptr)
        zresp = m.submodules.zresp = _ResponseFifo(WORD_BITS, n)
        cresp = m.submodules.cresp = _ResponseFifo(WORD_BITS, n)

        # Hazard tracking: every fragment from issue until its writes are accepted holds a
        # slot of a ring (allocated in issue order, freed in retire order) with its (x, y).
        # Each waiting fragment (E2, skid) carries a registered match vector against the
        # slots: computed in E1 against every slot, and updated whenever an older fragment
        # allocates a slot while it waits, so the issue decision is an AND-OR of registers.
        c = self.cam_slots
        cam_valid = Signal(c)
        hx, hy = self.hazard_x_bits, self.hazard_y_bits
        cam_x = Array(Signal(hx, name=f"cam_x{k}") for k in range(c))
        cam_y = Array(Signal(hy, name=f"cam_y{k}") for k in range(c))
        cam_used = Signal(range(c + 1))  # a count, not a mux of cam_valid, on the issue path
        cam_room = Signal(init=1)  # cam_used != c, a register updated with the count
        # the tail and head slots one-hot (rotated on issue / retire): no decoder between
        # the issue / retire decisions and the slot registers they update
        tail_hot = Signal(c, init=1)
        head_hot = Signal(c, init=1)
        e2_match = Signal(c)
        e3_match = Signal(c)

        # The issue decision is late (hazard, queue room, memory ready); a skid register
        # between E2 and issue keeps it off the entry pipeline's enable.
        skid = SkidRegister(
            m,
            "issue",
            {**e3, "match": e3_match},
            e_out.valid,
        )
        m.d.comb += e_out.ready.eq(skid.src_ready)
        cand = skid.cand
        c_frag = cand["frag"]
        # The candidate's control bits as registers of their own (they equal
        # skid.valid and cand["need_*"]), loaded a clock ahead like hazard_match below
        c_valid = Signal()
        need_zr = Signal()
        need_cr = Signal()

        # the resolve pipeline R1..R7 (defined below)
        r_in = _Handshake("resolve")
        w_out = _Handshake("write")
        rs = self.RESOLVE_STAGES
        rctl = PipeCtrl(m, r_in, w_out, depth=rs, name="resolve")
        head_entry = data.View(entry_layout, q_r.data)

        # hazard_match: the candidate matches a live slot. A register, computed a clock
        # ahead for whichever fragment is the candidate next (see below); conservative by
        # one clock after the matching slot retires, never late.
        hazard_match = Signal()
        hazard = Signal()
        m.d.comb += hazard.eq(hazard_match & (need_zr | need_cr))

        zr_sent = Signal()
        cr_sent = Signal()
        can_issue = c_valid & ~hazard & q_room & cam_room
        zr_req = self.depth_mem.read_req
        cr_req = self.color_mem.read_req
        m.d.comb += [
            zr_req.valid.eq(can_issue & need_zr & ~zr_sent),
            zr_req.payload.addr.eq(cand["zaddr"]),
            cr_req.valid.eq(can_issue & need_cr & ~cr_sent),
            cr_req.payload.addr.eq(cand["caddr"]),
        ]
        z_done = ~need_zr | zr_sent | zr_req.ready
        c_done = ~need_cr | cr_sent | cr_req.ready
        issue = Signal()
        m.d.comb += [issue.eq(can_issue & z_done & c_done), skid.take.eq(issue)]
        with m.If(issue):
            m.d.sync += [zr_sent.eq(0), cr_sent.eq(0)]
        with m.Else():
            with m.If(zr_req.valid & zr_req.ready):
                m.d.sync += zr_sent.eq(1)
            with m.If(cr_req.valid & cr_req.ready):
                m.d.sync += cr_sent.eq(1)

        new_entry = Signal(entry_layout)
        m.d.comb += [
            new_entry.z.eq(c_frag.z),
            new_entry.color.eq(c_frag.color),
            new_entry.flags.eq(cand["flags"]),
            new_entry.zaddr.eq(cand["zaddr"]),
            new_entry.zsel.eq(cand["zsel"]),
            new_entry.caddr.eq(cand["caddr"]),
            new_entry.csel.eq(cand["csel"]),
            new_entry.need_zr.eq(need_zr),
            new_entry.need_cr.eq(need_cr),
            new_entry.dxy.eq(Cat(c_frag.x[0:2], c_frag.y[0:2])),
            q_w.addr.eq(q_wptr),
            q_w.data.eq(new_entry),
            q_w.en.eq(q_room),  # the slot at the write pointer is free
        ]

        # read responses: always accepted (room for every outstanding read)
        for port, rf in ((self.depth_mem, zresp), (self.color_mem, cresp)):
            m.d.comb += [
                rf.w_data.eq(port.read_resp.payload.data),
                rf.w_en.eq(port.read_resp.valid),
                port.read_resp.ready.eq(rf.w_rdy),
            ]

        # ---- pop: the oldest entry once its read data is back -----------------------
        h = head_entry
        # The head entry's two need bits as registers (the queue RAM's read behind the pop
        # decision was a 7-level path): a copy of every entry's need bits in flip-flops,
        # written like the RAM (the free slot at the write pointer, every clock), and the
        # head's loaded a clock ahead: the next entry's on a pop, the issuing fragment's
        # when it becomes the head at once (queue empty, or one entry that pops).
        need_copy = [[Signal(name=f"q_need_{port}{k}") for k in range(n)] for port in ("zr", "cr")]
        head_need = [Signal(name="head_need_zr"), Signal(name="head_need_cr")]
        q_rptr_next = Signal(range(n), init=1 % n)  # q_rptr + 1, a register
        q_single = Signal()  # q_level == 1
        m.d.comb += q_single.eq(q_level == 1)
        pop = Signal()
        for copies, head, cand_bit in zip(need_copy, head_need, (need_zr, need_cr)):
            for k in range(n):
                with m.If(q_room & (q_wptr == k)):
                    m.d.sync += copies[k].eq(cand_bit)
            ahead = Array(copies)[q_rptr_next]
            m.d.sync += head.eq(
                Mux(pop, Mux(q_single, cand_bit, ahead), Mux(q_any, head, cand_bit))
            )
        hn_zr, hn_cr = head_need
        m.d.comb += r_in.valid.eq(q_any & (~hn_zr | zresp.r_rdy) & (~hn_cr | cresp.r_rdy))
        m.d.comb += [
            pop.eq(r_in.valid & r_in.ready),
            zresp.r_en.eq(pop & hn_zr),
            cresp.r_en.eq(pop & hn_cr),
        ]
        with m.If(issue):
            m.d.sync += q_wptr.eq(q_wptr + 1)
        with m.If(pop):
            m.d.sync += [q_rptr.eq(q_rptr_next), q_rptr_next.eq(q_rptr_next + 1)]
        with m.If(issue & ~pop):
            m.d.sync += [q_level.eq(q_level + 1), q_room.eq(q_level != n - 1), q_any.eq(1)]
        with m.Elif(pop & ~issue):
            m.d.sync += [q_level.eq(q_level - 1), q_room.eq(1), q_any.eq(q_level != 1)]

        # ---- hazard ring: allocate at issue, free a clock after retire (writes accepted)
        # The slot is freed from the registered retire: retire (behind the arbiter's
        # ready) then drives a handful of flip-flops next to the write requests instead of
        # the 32-slot ring's valid bits and pointers too, whose spread placement pulled it
        # across the die (the Gouraud top's critical path on seed 2). A hazard clears one
        # clock later, never early.
        retire = Signal()
        freed = Signal()
        m.d.sync += freed.eq(retire)
        set_mask = Mux(issue, tail_hot, 0)
        clr_mask = Mux(freed, head_hot, 0)
        m.d.sync += cam_valid.eq((cam_valid | set_mask) & ~clr_mask)
        # the tail slot is free unless the ring is full: write the candidate's (x, y) into
        # it every clock, so the slot registers' enables do not wait for the issue decision
        for k in range(c):
            with m.If(cam_room & tail_hot[k]):
                m.d.sync += [cam_x[k].eq(c_frag.x[:hx]), cam_y[k].eq(c_frag.y[:hy])]
        with m.If(issue):
            m.d.sync += tail_hot.eq(tail_hot.rotate_left(1))
        with m.If(freed):
            m.d.sync += head_hot.eq(head_hot.rotate_left(1))
        with m.If(issue & ~freed):
            m.d.sync += [cam_used.eq(cam_used + 1), cam_room.eq(cam_used != c - 1)]
        with m.Elif(freed & ~issue):
            m.d.sync += [cam_used.eq(cam_used - 1), cam_room.eq(1)]

        # E1's fragment against every slot as it moves into E2; the slot the candidate takes
        # on this very edge holds its (x, y) from the next cycle on, so compare with the
        # candidate for that one. E2 waiting behind the skid register: the held fragment's
        # new slot is compared with E2's fragment (both registers).
        # Match vectors: E1's fragment is compared with every slot as it moves into E2; a
        # vector moves down with its fragment (E2 -> E3 -> skid register). On an edge where
        # the candidate allocates slot ``tail``, the vector arriving in (or staying in) a
        # stage gets bit ``tail`` from comparing that stage's fragment with the candidate:
        # the slot holds the candidate's (x, y) only from the next clock on.
        def same(a, b):
            return (a.x[:hx] == b.x[:hx]) & (a.y[:hy] == b.y[:hy])

        e3_frag = e3["frag"]
        held_frag = skid.regs["frag"]
        # compare registers with registers, then pick: the candidate's own mux stays off
        # these paths
        # The pair compares themselves are registers, computed a clock ahead from where
        # the fragments will be: with the entry pipeline moving (``en``) E1, E2, E3 load
        # the input, E1, E2; the skid register loads E3 while it is empty (then ``en`` is
        # high); otherwise everything stays and so does the compare. (Combinational,
        # the compare and its fan-out to the 64 vector bits made a 6-level path.)
        held, en = skid.held, ectl.en
        same_e3_e1, same_e3_e2 = Signal(name="same_e3_e1"), Signal(name="same_e3_e2")
        same_h_e1, same_h_e2, same_h_e3 = (Signal(name=f"same_held_e{k}") for k in (1, 2, 3))
        m.d.sync += [
            same_e3_e1.eq(Mux(en, same(e2_frag, frag), same_e3_e1)),
            same_e3_e2.eq(Mux(en, same(e2_frag, e1_frag), same_e3_e2)),
            same_h_e1.eq(Mux(held, Mux(en, same(held_frag, frag), same_h_e1), same(e3_frag, frag))),
            same_h_e2.eq(
                Mux(held, Mux(en, same(held_frag, e1_frag), same_h_e2), same(e3_frag, e1_frag))
            ),
            same_h_e3.eq(
                Mux(held, Mux(en, same(held_frag, e2_frag), same_h_e3), same(e3_frag, e2_frag))
            ),
        ]
        held_same_e2 = same_h_e2  # E2 holds only while the skid is full
        held_same_e3 = same_h_e3
        cand_same_e1 = Mux(held, same_h_e1, same_e3_e1)
        cand_same_e2 = Mux(held, same_h_e2, same_e3_e2)
        e1_match = Signal(c)  # E1's fragment against every slot (valid or not)
        # The free tail slot is rewritten with the candidate's (x, y) on every edge, whether
        # or not the candidate issues; so is each waiting stage's bit for it. Without an
        # issue the bit is meaningless but masked (the slot stays free); with one it is
        # right. The vectors therefore never wait for the (late, wide) issue decision.
        for k in range(c):
            m.d.comb += e1_match[k].eq((cam_x[k] == e1_frag.x[:hx]) & (cam_y[k] == e1_frag.y[:hy]))
            at_tail = cam_room & tail_hot[k]  # slot k is the one an issue would take
            with m.If(ectl.en):
                m.d.sync += [
                    e2_match[k].eq(Mux(at_tail, cand_same_e1, e1_match[k])),
                    e3_match[k].eq(Mux(at_tail, cand_same_e2, e2_match[k])),
                ]
            with m.Elif(at_tail):  # the entry pipeline holds only while the skid is full
                m.d.sync += [e2_match[k].eq(held_same_e2), e3_match[k].eq(held_same_e3)]
        # hazard_match and the candidate's control bits for the next clock, both ways, the
        # issue decision picking last. No issue: the candidate stays, or with none, E2's
        # fragment becomes it; no slot is allocated. Issue: the next candidate is E3's
        # fragment if the skid register was full, else E2's; the slot allocated on this
        # edge matches when the issuing fragment has the same (x, y) (that slot is not yet
        # valid, so it drops out of the AND). Slots retiring on this edge still count: the
        # hazard clears one clock late, never early.
        stay_e2 = ~skid.valid
        e3_next = skid.held & e_out.valid
        e2_valid = ectl.valid[2]
        # one OR over live slots per waiting stage, then pick: the picks stay out of the
        # 32-wide trees (kept, so they are not merged back into one tree behind a mux)
        live = {}
        for name, vec in (("held", skid.regs["match"]), ("e3", e3_match), ("e2", e2_match)):
            live[name] = Signal(name=f"{name}_hits_live_slot", attrs={"keep": 1})
            m.d.comb += live[name].eq((vec & cam_valid).any())
        for reg, stay, after_issue in (
            (
                hazard_match,
                Mux(skid.held, live["held"], Mux(e_out.valid, live["e3"], live["e2"])),
                Mux(e3_next, live["e3"] | held_same_e3, live["e2"] | cand_same_e2),
            ),
            (c_valid, skid.valid | e2_valid, e3_next | e2_valid),
            (
                need_zr,
                Mux(stay_e2, e2_need_zr, cand["need_zr"]),
                Mux(e3_next, e3["need_zr"], e2_need_zr),
            ),
            (
                need_cr,
                Mux(stay_e2, e2_need_cr, cand["need_cr"]),
                Mux(e3_next, e3["need_cr"], e2_need_cr),
            ),
        ):
            # kept nets: the synthesizer must not pull the late issue decision back
            # into the cones (it would, to share gates between the two cases)
            stay_net = Signal(name=f"{reg.name}_if_stay", attrs={"keep": 1})
            issue_net = Signal(name=f"{reg.name}_if_issue", attrs={"keep": 1})
            m.d.comb += [stay_net.eq(stay), issue_net.eq(after_issue)]
            m.d.sync += reg.eq(Mux(issue, issue_net, stay_net))

        # ---- R1: depth compare (less / equal registered; the function picks in R2),
        # destination colour unpack ----------------------------------------------------
        zword = zresp.r_data
        z_old = Mux(h.zsel, zword[16:32], zword[0:16]) if zb == 16 else zword[0:24]
        r1_less = Signal()
        r1_equal = Signal()
        with m.If(rctl.en):
            m.d.sync += [r1_less.eq(h.z < z_old), r1_equal.eq(h.z == z_old)]
        cword = Mux(h.flags.interleave, zword, cresp.r_data) if zb == 16 else cresp.r_data
        half = Mux(h.csel, cword[16:32], cword[0:16])
        dst_r5, dst_g6, dst_b5 = half[11:16], half[5:11], half[0:5]
        dst565 = [Cat(dst_r5[2:5], dst_r5), Cat(dst_g6[4:6], dst_g6), Cat(dst_b5[2:5], dst_b5)]
        dst888 = [cword[16:24], cword[8:16], cword[0:8]]
        r1_dst = [Signal(8, name=f"r1_dst_{c}") for c in "rgb"]
        r1_a = Signal(8)  # source weight: alpha when blending, else 255 (src passes exactly)
        r1_inv_a = Signal(8)
        a_eff = Mux(h.flags.blend, h.color[24:32], 255)
        with m.If(rctl.en):
            m.d.sync += [r1_a.eq(a_eff), r1_inv_a.eq(255 - a_eff)]
            for k in range(3):
                m.d.sync += r1_dst[k].eq(Mux(h.flags.color_format, dst888[k], dst565[k]))
        r1 = delay(m, rctl, h, 1, "r1")

        # ---- R2: blend products (registered multiplies) -----------------------------
        src1 = [r1.color[0:8], r1.color[8:16], r1.color[16:24]]
        r2_ps = [Signal(16, name=f"r2_ps_{c}") for c in "rgb"]
        r2_pd = [Signal(16, name=f"r2_pd_{c}") for c in "rgb"]
        with m.If(rctl.en):
            for k in range(3):
                m.d.sync += [r2_ps[k].eq(src1[k] * r1_a), r2_pd[k].eq(r1_dst[k] * r1_inv_a)]
        r2 = delay(m, rctl, r1, 1, "r2")
        lt, eq = r1_less, r1_equal
        passed = Signal()
        with m.Switch(r1.flags.depth_func):
            for code, expr in enumerate(
                (Const(0, 1), lt, eq, lt | eq, ~(lt | eq), ~eq, ~lt, Const(1, 1))
            ):
                with m.Case(code):
                    m.d.comb += passed.eq(expr)
        r2_pass = Signal()
        with m.If(rctl.en):
            m.d.sync += r2_pass.eq(passed)

        # ---- R3, R4: exact round(sum / 255) ----------------------------------------
        r3_t = [Signal(17, name=f"r3_t_{c}") for c in "rgb"]
        r4_rgb = [Signal(8, name=f"r4_{c}") for c in "rgb"]
        with m.If(rctl.en):
            for k in range(3):
                m.d.sync += r3_t[k].eq(r2_ps[k] + r2_pd[k] + 128)
                m.d.sync += r4_rgb[k].eq((r3_t[k] + (r3_t[k] >> 8)) >> 8)
        r4 = delay(m, rctl, r2, 2, "r4")
        r4_pass = delay(m, rctl, r2_pass, 2, "r4_pass")

        # ---- R5, R6: RGB565 quantization (dithered or rounded), two adders per stage ---
        # rounded: div255(v*31) = (t + (t >> 8)) >> 8 with t = (v << 5) - v + 128 (v*63: << 6)
        # dithered: (u + d) >> 4 with u = (v << 1) - (v >> 4) + (v >> 7) (G: << 2, >> 6)
        rr, gg, bb = r4_rgb
        r5_t = [Signal(14, name=f"r5_t_{c}") for c in "rgb"]
        r5_u = [Signal(10, name=f"r5_u_{c}") for c in "rgb"]
        with m.If(rctl.en):
            for k, v in enumerate((rr, gg, bb)):
                wide = 6 if k == 1 else 5
                m.d.sync += [
                    r5_t[k].eq((v << wide) - v + 128),
                    r5_u[k].eq((v << (wide - 4)) - (v >> 4) + (v >> (12 - wide))),
                ]
        r5 = delay(m, rctl, r4, 1, "r5")
        r5_pass = delay(m, rctl, r4_pass, 1, "r5_pass")

        dither_rom = Array(
            Const(v, 4) for v in (0, 8, 2, 10, 12, 4, 14, 6, 3, 11, 1, 9, 15, 7, 13, 5)
        )
        d = dither_rom[r5.dxy]
        rounded = [(t + (t >> 8)) >> 8 for t in r5_t]
        dithered = [(u + d) >> 4 for u in r5_u]
        r6_565 = Signal(16)
        with m.If(rctl.en):
            with m.If(r5.flags.dither):
                m.d.sync += r6_565.eq(Cat(dithered[2][0:5], dithered[1][0:6], dithered[0][0:5]))
            with m.Else():
                m.d.sync += r6_565.eq(Cat(rounded[2][0:5], rounded[1][0:6], rounded[0][0:5]))
        r6_888 = delay(m, rctl, Cat(bb, gg, rr), 2, "r6_888")
        r6 = delay(m, rctl, r5, 1, "r6")
        r6_pass = delay(m, rctl, r5_pass, 1, "r6_pass")

        # ---- R7: pack the words and masks, present the writes -----------------------
        w_cdata = Signal(32)
        w_cmask = Signal(4)
        w_zdata = Signal(32)
        w_zmask = Signal(4)
        w_need_z = Signal()
        w_need_c = Signal()
        w_wrote_c = Signal()  # a colour write, on either port (for the counter)
        w_zaddr = delay(m, rctl, r6.zaddr, 1, "w_zaddr")
        w_caddr = delay(m, rctl, r6.caddr, 1, "w_caddr")
        with m.If(rctl.en):
            fl = r6.flags
            m.d.sync += [
                w_wrote_c.eq(r6_pass & fl.color_write),
                w_need_z.eq(r6_pass & (fl.depth_write | (fl.interleave & fl.color_write))),
                w_need_c.eq(r6_pass & fl.color_write & ~fl.interleave),
            ]
            with m.If(r6.flags.color_format):
                m.d.sync += [w_cdata.eq(r6_888), w_cmask.eq(0b0111)]
            with m.Elif(r6.csel):
                m.d.sync += [w_cdata.eq(r6_565 << 16), w_cmask.eq(0b1100)]
            with m.Else():
                m.d.sync += [w_cdata.eq(r6_565), w_cmask.eq(0b0011)]
            if zb == 16:
                with m.If(fl.interleave):  # one write: colour bytes 0-1, Z bytes 2-3
                    m.d.sync += [
                        w_zdata.eq(Cat(r6_565, r6.z)),
                        w_zmask.eq(Cat(fl.color_write.replicate(2), fl.depth_write.replicate(2))),
                    ]
                with m.Else():
                    m.d.sync += [
                        w_zdata.eq(Mux(r6.zsel, r6.z << 16, r6.z)),
                        w_zmask.eq(Mux(r6.zsel, 0b1100, 0b0011)),
                    ]
            else:
                m.d.sync += [w_zdata.eq(r6.z), w_zmask.eq(0b0111)]

        # the write requests, behind a skid register: the memory's ready reaches only the
        # skid register and the sent flags, not the resolve pipeline's enable
        wskid = SkidRegister(
            m,
            "write",
            {
                "zaddr": w_zaddr,
                "zdata": w_zdata,
                "zmask": w_zmask,
                "need_z": w_need_z,
                "caddr": w_caddr,
                "cdata": w_cdata,
                "cmask": w_cmask,
                "need_c": w_need_c,
                "wrote_c": w_wrote_c,
            },
            w_out.valid,
        )
        wc = wskid.cand
        zw_req = self.depth_mem.write_req
        cw_req = self.color_mem.write_req
        zw_sent = Signal()
        cw_sent = Signal()
        m.d.comb += [
            w_out.ready.eq(wskid.src_ready),
            zw_req.valid.eq(wskid.valid & wc["need_z"] & ~zw_sent),
            zw_req.payload.addr.eq(wc["zaddr"]),
            zw_req.payload.data.eq(wc["zdata"]),
            zw_req.payload.mask.eq(wc["zmask"]),
            cw_req.valid.eq(wskid.valid & wc["need_c"] & ~cw_sent),
            cw_req.payload.addr.eq(wc["caddr"]),
            cw_req.payload.data.eq(wc["cdata"]),
            cw_req.payload.mask.eq(wc["cmask"]),
            retire.eq(
                wskid.valid
                & (~wc["need_z"] | zw_sent | zw_req.ready)
                & (~wc["need_c"] | cw_sent | cw_req.ready)
            ),
            wskid.take.eq(retire),
        ]
        with m.If(retire):
            m.d.sync += [zw_sent.eq(0), cw_sent.eq(0)]
        with m.Else():
            with m.If(zw_req.valid & zw_req.ready):
                m.d.sync += zw_sent.eq(1)
            with m.If(cw_req.valid & cw_req.ready):
                m.d.sync += cw_sent.eq(1)

        # ---- counters ---------------------------------------------------------------
        # An event that depends on a ``ready`` (the arbiter's, through ``retire`` and
        # ``i.ready``) is registered and counted a clock later, so the ready path ends at
        # one flip-flop instead of the clock enable of a 32-bit counter (it was the Gouraud
        # top's critical path); the output adds the pending event back, so every count is
        # the same in every clock as counting it at once.
        st = self.stats
        busy = Cat(*ectl.valid, skid.held, *rctl.valid, wskid.held, q_any).any()
        m.d.comb += self.idle.eq(~busy)

        def count(name, cond, late=False):
            base = Signal(32, name=f"stat_{name}")
            if late:
                value, _ = late_count(m, cond, base, name=f"stat_{name}", exact=True)
                m.d.comb += st[name].eq(value)
            else:
                with m.If(cond):
                    m.d.sync += base.eq(base + 1)
                m.d.comb += st[name].eq(base)

        count("fragments_in", self.i.valid & self.i.ready, late=True)
        count("depth_passed", rctl.en & rctl.valid[1] & r2_pass, late=True)
        count("written", retire & wc["wrote_c"], late=True)
        count("busy_cycles", busy)
        count("hazard_stall_cycles", skid.valid & hazard)
        count("input_stall_cycles", self.i.valid & ~self.i.ready, late=True)
        return m
