"""The pixel engine: depth test and write, colour write with optional alpha blend.

Reads and writes the depth and colour buffers through two :class:`hdl.memport.MemPortSignature`
ports (32-bit words), pipelined so that one fragment per clock goes through while the memory
keeps up, with read-after-write hazards between fragments of the same pixel resolved by
holding the younger fragment (nothing lost, order kept). The arithmetic is specified, and
modelled bit-exactly, by :mod:`model.pixel_int`.
"""

from __future__ import annotations

from amaranth.hdl import Array, Cat, Const, Module, Mux, Signal
from amaranth.lib import data, fifo, stream, wiring
from amaranth.lib.wiring import In, Out

from model.errors import ConfigError

from .combine import pixel_fragment_layout
from .memport import MemPortSignature
from .pipe import PipeCtrl, delay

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
        }
    )


class _Handshake:
    """The valid/ready pair between two internal pipeline sections (for PipeCtrl)."""

    def __init__(self, name):
        self.valid = Signal(name=f"{name}_valid")
        self.ready = Signal(name=f"{name}_ready")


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

    Timing: E1 ``y*stride`` (registered multiply), E2 word addresses
    ``base + y*stride + x`` (halved for 16-bit pixels), then issue (reads requested; the
    fragment enters an in-flight queue of ``queue_depth`` entries); once its read data is
    back (any memory latency): R1 depth compare and colour unpack, R2 blend products
    (registered multiplies), R3/R4 exact ``/255``, R5/R6 RGB565 quantization (dither or
    round), R7 word/mask packing, which presents the writes. At most two chained adders
    per stage (>= 125 MHz intent on ECP5). With memory answering in ``L`` cycles:
    ``L + 10`` clocks from a fragment's acceptance on ``i`` to its write requests.
    Throughput one fragment per clock while each port accepts a read and a write per
    clock and no fragment finds an older fragment of the same pixel in flight; up to
    ``queue_depth`` reads are outstanding per port, so ``queue_depth`` >= ``L`` keeps the
    rate. Hazard rule: a fragment that reads (depth test or blend) waits at issue while
    any older fragment of the same (x, y) is between issue and its write requests; its
    reads are therefore accepted on a later edge than the older writes, and the memory
    port contract returns the new data. ``read_resp.ready`` is always high (the response
    FIFOs have room for every outstanding read).
    """

    RESOLVE_STAGES = 7

    def __init__(
        self,
        x_bits: int = 11,
        y_bits: int = 11,
        z_bits: int = 24,
        addr_bits: int = 24,
        queue_depth: int = 16,
    ):
        if not 2 <= queue_depth <= 64 or queue_depth & (queue_depth - 1):
            raise ConfigError(
                f"pixel engine: queue_depth={queue_depth} must be a power of two in 2..64"
            )
        if not 8 <= addr_bits <= 32:
            raise ConfigError(f"pixel engine: addr_bits={addr_bits} outside 8..32")
        self.x_bits, self.y_bits, self.z_bits = x_bits, y_bits, z_bits
        self.addr_bits = addr_bits
        self.queue_depth = queue_depth
        #: hazard-ring slots: the queue plus the resolve stages, rounded up to a power of 2
        self.cam_slots = 1 << (queue_depth + self.RESOLVE_STAGES - 1).bit_length()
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
        cfg = self.cfg
        frag = self.i.payload

        # ---- E1, E2: pixel index and word addresses -----------------------------------
        e_out = _Handshake("issue")
        ectl = PipeCtrl(m, self.i, e_out, depth=2, name="entry")
        e1_prod = Signal(self.y_bits + STRIDE_BITS)
        e1_flags = Signal(flags_layout)
        e1_zbase = Signal(ab)
        e1_cbase = Signal(ab)
        with m.If(ectl.en):
            m.d.sync += [
                e1_prod.eq(frag.y * cfg.stride),  # registered multiply (DSP)
                e1_zbase.eq(cfg.depth_base),
                e1_cbase.eq(cfg.color_base),
            ]
            for name in flags_layout.members:
                m.d.sync += e1_flags[name].eq(cfg[name])
        e1_frag = delay(m, ectl, frag, 1, "e1_frag")

        # E2: index = y*stride + x, then base + index (or + index/2 for 16-bit pixels)
        idx = Signal(self.y_bits + STRIDE_BITS + 1)
        m.d.comb += idx.eq(e1_prod + e1_frag.x)
        ei_frag = delay(m, ectl, e1_frag, 1, "e2_frag")
        ei_flags = delay(m, ectl, e1_flags, 1, "e2_flags")
        ei_zaddr = Signal(ab)
        ei_zsel = Signal()
        ei_caddr = Signal(ab)
        ei_csel = Signal()
        with m.If(ectl.en):
            if zb == 16:
                m.d.sync += [ei_zaddr.eq(e1_zbase + (idx >> 1)), ei_zsel.eq(idx[0])]
            else:
                m.d.sync += [ei_zaddr.eq(e1_zbase + idx), ei_zsel.eq(0)]
            with m.If(e1_flags.color_format == 0):
                m.d.sync += [ei_caddr.eq(e1_cbase + (idx >> 1)), ei_csel.eq(idx[0])]
            with m.Else():
                m.d.sync += [ei_caddr.eq(e1_cbase + idx), ei_csel.eq(0)]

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
        queue = m.submodules.queue = fifo.SyncFIFO(width=entry_layout.size, depth=n)
        zresp = m.submodules.zresp = fifo.SyncFIFO(width=WORD_BITS, depth=n)
        cresp = m.submodules.cresp = fifo.SyncFIFO(width=WORD_BITS, depth=n)

        # Hazard tracking: every fragment from issue until its writes are accepted holds a
        # slot of a ring (allocated in issue order, freed in retire order) with its (x, y).
        # The fragment entering the issue stage (E2) is compared with every slot while in
        # E1 and the match vector is registered: the issue decision is an AND-OR of
        # registers. (Registering the OR as well measured slower after place and route.)
        c = self.cam_slots
        cam_valid = Signal(c)
        cam_x = Array(Signal(self.x_bits, name=f"cam_x{k}") for k in range(c))
        cam_y = Array(Signal(self.y_bits, name=f"cam_y{k}") for k in range(c))
        cam_tail = Signal(range(c))
        cam_head = Signal(range(c))
        cam_used = Signal(range(c + 1))  # a count, not a mux of cam_valid, on the issue path
        issue_match = Signal(c)

        func2 = ei_flags.depth_func
        need_zr = (func2 != 0) & (func2 != 7)
        need_cr = ei_flags.blend & ei_flags.color_write & (func2 != 0)

        # the resolve pipeline R1..R7 (defined below)
        r_in = _Handshake("resolve")
        w_out = _Handshake("write")
        rs = self.RESOLVE_STAGES
        rctl = PipeCtrl(m, r_in, w_out, depth=rs, name="resolve")
        head_entry = data.View(entry_layout, queue.r_data)

        hazard = Signal()
        m.d.comb += hazard.eq((issue_match & cam_valid).any() & (need_zr | need_cr))

        zr_sent = Signal()
        cr_sent = Signal()
        can_issue = ectl.valid[-1] & ~hazard & queue.w_rdy & (cam_used != c)
        zr_req = self.depth_mem.read_req
        cr_req = self.color_mem.read_req
        m.d.comb += [
            zr_req.valid.eq(can_issue & need_zr & ~zr_sent),
            zr_req.payload.addr.eq(ei_zaddr),
            cr_req.valid.eq(can_issue & need_cr & ~cr_sent),
            cr_req.payload.addr.eq(ei_caddr),
        ]
        z_done = ~need_zr | zr_sent | zr_req.ready
        c_done = ~need_cr | cr_sent | cr_req.ready
        issue = Signal()
        m.d.comb += [issue.eq(can_issue & z_done & c_done), e_out.ready.eq(issue)]
        with m.If(issue):
            m.d.sync += [zr_sent.eq(0), cr_sent.eq(0)]
        with m.Else():
            with m.If(zr_req.valid & zr_req.ready):
                m.d.sync += zr_sent.eq(1)
            with m.If(cr_req.valid & cr_req.ready):
                m.d.sync += cr_sent.eq(1)

        new_entry = Signal(entry_layout)
        m.d.comb += [
            new_entry.z.eq(ei_frag.z),
            new_entry.color.eq(ei_frag.color),
            new_entry.flags.eq(ei_flags),
            new_entry.zaddr.eq(ei_zaddr),
            new_entry.zsel.eq(ei_zsel),
            new_entry.caddr.eq(ei_caddr),
            new_entry.csel.eq(ei_csel),
            new_entry.need_zr.eq(need_zr),
            new_entry.need_cr.eq(need_cr),
            new_entry.dxy.eq(Cat(ei_frag.x[0:2], ei_frag.y[0:2])),
            queue.w_data.eq(new_entry),
            queue.w_en.eq(issue),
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
        m.d.comb += r_in.valid.eq(
            queue.r_rdy & (~h.need_zr | zresp.r_rdy) & (~h.need_cr | cresp.r_rdy)
        )
        pop = Signal()
        m.d.comb += [
            pop.eq(r_in.valid & r_in.ready),
            queue.r_en.eq(pop),
            zresp.r_en.eq(pop & h.need_zr),
            cresp.r_en.eq(pop & h.need_cr),
        ]

        # ---- hazard ring: allocate at issue, free at retire (writes accepted) ----------
        retire = w_out.valid & w_out.ready
        set_mask = Mux(issue, Const(1, c) << cam_tail, 0)
        clr_mask = Mux(retire, Const(1, c) << cam_head, 0)
        m.d.sync += cam_valid.eq((cam_valid | set_mask) & ~clr_mask)
        with m.If(issue):
            m.d.sync += [
                cam_x[cam_tail].eq(ei_frag.x),
                cam_y[cam_tail].eq(ei_frag.y),
                cam_tail.eq(cam_tail + 1),
            ]
        with m.If(retire):
            m.d.sync += cam_head.eq(cam_head + 1)
        with m.If(issue & ~retire):
            m.d.sync += cam_used.eq(cam_used + 1)
        with m.Elif(retire & ~issue):
            m.d.sync += cam_used.eq(cam_used - 1)
        # E1's fragment against every slot; the slot the issuing fragment takes on this very
        # edge holds its (x, y) from the next cycle on, so compare with it for that one
        issuing_same = (ei_frag.x == e1_frag.x) & (ei_frag.y == e1_frag.y)
        with m.If(ectl.en):
            for k in range(c):
                slot_same = (cam_x[k] == e1_frag.x) & (cam_y[k] == e1_frag.y)
                mine = issue & (cam_tail == k)
                m.d.sync += issue_match[k].eq(Mux(mine, issuing_same, slot_same))

        # ---- R1: depth compare, destination colour unpack ---------------------------
        zword = zresp.r_data
        z_old = Mux(h.zsel, zword[16:32], zword[0:16]) if zb == 16 else zword[0:24]
        z_new = h.z
        passed = Signal()
        with m.Switch(h.flags.depth_func):
            for code, expr in enumerate(
                (
                    Const(0, 1),
                    z_new < z_old,
                    z_new == z_old,
                    z_new <= z_old,
                    z_new > z_old,
                    z_new != z_old,
                    z_new >= z_old,
                    Const(1, 1),
                )
            ):
                with m.Case(code):
                    m.d.comb += passed.eq(expr)
        cword = cresp.r_data
        half = Mux(h.csel, cword[16:32], cword[0:16])
        dst_r5, dst_g6, dst_b5 = half[11:16], half[5:11], half[0:5]
        dst565 = [Cat(dst_r5[2:5], dst_r5), Cat(dst_g6[4:6], dst_g6), Cat(dst_b5[2:5], dst_b5)]
        dst888 = [cword[16:24], cword[8:16], cword[0:8]]
        r1_pass = Signal()
        r1_dst = [Signal(8, name=f"r1_dst_{c}") for c in "rgb"]
        r1_a = Signal(8)  # source weight: alpha when blending, else 255 (src passes exactly)
        r1_inv_a = Signal(8)
        a_eff = Mux(h.flags.blend, h.color[24:32], 255)
        with m.If(rctl.en):
            m.d.sync += [r1_pass.eq(passed), r1_a.eq(a_eff), r1_inv_a.eq(255 - a_eff)]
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
        r2_pass = delay(m, rctl, r1_pass, 1, "r2_pass")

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
        w_zaddr = delay(m, rctl, r6.zaddr, 1, "w_zaddr")
        w_caddr = delay(m, rctl, r6.caddr, 1, "w_caddr")
        with m.If(rctl.en):
            m.d.sync += [
                w_need_z.eq(r6_pass & r6.flags.depth_write),
                w_need_c.eq(r6_pass & r6.flags.color_write),
            ]
            with m.If(r6.flags.color_format):
                m.d.sync += [w_cdata.eq(r6_888), w_cmask.eq(0b0111)]
            with m.Elif(r6.csel):
                m.d.sync += [w_cdata.eq(r6_565 << 16), w_cmask.eq(0b1100)]
            with m.Else():
                m.d.sync += [w_cdata.eq(r6_565), w_cmask.eq(0b0011)]
            if zb == 16:
                m.d.sync += [
                    w_zdata.eq(Mux(r6.zsel, r6.z << 16, r6.z)),
                    w_zmask.eq(Mux(r6.zsel, 0b1100, 0b0011)),
                ]
            else:
                m.d.sync += [w_zdata.eq(r6.z), w_zmask.eq(0b0111)]

        zw_req = self.depth_mem.write_req
        cw_req = self.color_mem.write_req
        zw_sent = Signal()
        cw_sent = Signal()
        m.d.comb += [
            zw_req.valid.eq(w_out.valid & w_need_z & ~zw_sent),
            zw_req.payload.addr.eq(w_zaddr),
            zw_req.payload.data.eq(w_zdata),
            zw_req.payload.mask.eq(w_zmask),
            cw_req.valid.eq(w_out.valid & w_need_c & ~cw_sent),
            cw_req.payload.addr.eq(w_caddr),
            cw_req.payload.data.eq(w_cdata),
            cw_req.payload.mask.eq(w_cmask),
            w_out.ready.eq(
                (~w_need_z | zw_sent | zw_req.ready) & (~w_need_c | cw_sent | cw_req.ready)
            ),
        ]
        with m.If(retire):
            m.d.sync += [zw_sent.eq(0), cw_sent.eq(0)]
        with m.Else():
            with m.If(zw_req.valid & zw_req.ready):
                m.d.sync += zw_sent.eq(1)
            with m.If(cw_req.valid & cw_req.ready):
                m.d.sync += cw_sent.eq(1)

        # ---- counters ---------------------------------------------------------------
        st = self.stats
        busy = Cat(*ectl.valid, *rctl.valid, queue.r_rdy).any()
        m.d.comb += self.idle.eq(~busy)
        with m.If(self.i.valid & self.i.ready):
            m.d.sync += st.fragments_in.eq(st.fragments_in + 1)
        with m.If(rctl.en & rctl.valid[0] & r1_pass):
            m.d.sync += st.depth_passed.eq(st.depth_passed + 1)
        with m.If(retire & w_need_c):
            m.d.sync += st.written.eq(st.written + 1)
        with m.If(busy):
            m.d.sync += st.busy_cycles.eq(st.busy_cycles + 1)
        with m.If(ectl.valid[-1] & hazard):
            m.d.sync += st.hazard_stall_cycles.eq(st.hazard_stall_cycles + 1)
        with m.If(self.i.valid & ~self.i.ready):
            m.d.sync += st.input_stall_cycles.eq(st.input_stall_cycles + 1)
        return m
