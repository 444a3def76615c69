"""The Gouraud rasterizer/interpolator: setup commands in, one fragment per clock out."""

from __future__ import annotations

from amaranth.hdl import Module, Mux, Signal, signed, unsigned
from amaranth.lib import data, stream, wiring
from amaranth.lib.wiring import In, Out

from model.setup import RasterFormat

#: Look-ahead offsets of the edge values kept per edge: value at x + c. Candidate c tells
#: whether pixels x .. x+c all lie left of the span, so the walker may jump by c + 1.
LOOKAHEAD = (0, 1, 3, 7, 15)


def _layout(fields) -> data.StructLayout:
    return data.StructLayout({n: (signed(w) if s else unsigned(w)) for n, s, w in fields})


def command_layout(fmt: RasterFormat) -> data.StructLayout:
    """The command payload (:meth:`model.setup.RasterFormat.command_fields`)."""
    return _layout(fmt.command_fields())


def fragment_layout(fmt: RasterFormat) -> data.StructLayout:
    """The fragment payload (:meth:`model.setup.RasterFormat.fragment_fields`)."""
    return _layout(fmt.fragment_fields())


class Rasterizer(wiring.Component):
    """Walks each command's box row by row and emits the covered pixels with their
    iterated, rounded and clamped attributes.

    Ports (formats of the default :class:`~model.setup.RasterFormat`; see
    ``docs/arch/gouraud.md`` for all of them):

    - ``cmd``: ``In(stream.Signature(command_layout(fmt)))``: box ``x0, y0, x1, y1``
      (unsigned 12, pixels, half-open); per edge ``e{i}`` (signed 36, edge value at the
      first pixel centre, top-left bias folded in), ``e{i}_dx``, ``e{i}_dy`` (signed 21,
      per pixel); per channel ``P``, ``P_dx``, ``P_dy`` (the channel's format, e.g.
      signed 12.12 for R, G, B, A, signed 20.12 for Z).
    - ``frag``: ``Out(stream.Signature(fragment_layout(fmt)))``: ``x``, ``y`` (unsigned
      12), per channel ``clamp(round(P), 0, 2**out_bits-1)`` (unsigned 8 for R, G, B, A,
      unsigned 16 for Z) or the raw iterated value (signed, the channel's format).
    - ``busy_cycles``, ``stall_cycles``, ``idle_cycles`` (``Out(32)``, when ``counters``):
      clocks the walker worked, waited for ``frag.ready``, had no command;
      ``finish_cycle``: clocks since reset at the end of the walker's last active clock.

    Coverage: a pixel is emitted when all three edge values are >= 0 (the sign bits), the
    top-left rule having been folded into the start values by setup. Traversal: each row
    starts at ``x0``; while the pixel is left of the span (an edge that grows with x is
    negative) the walker jumps by the largest of 1, 2, 4, 8, 16 pixels that its
    look-ahead values prove empty; it emits covered pixels one per clock and leaves the
    row at the span's end (an edge that falls with x is negative at the next pixel) in the
    same clock as the last fragment. The next command is loaded in the clock the current
    one finishes, from a one-command buffer that computes its look-ahead values meanwhile.

    Latency: 3 clocks from command to first fragment (buffer, walker, output register).
    Throughput: one fragment per clock inside a span; per row about ``log2`` of the empty
    left part in skip clocks; no clock between rows or between commands, except one bubble
    after a command that takes a single walker clock (``cmd.ready`` is the buffer's
    registered empty bit). The cycle count is modelled exactly by
    :func:`model.raster_int.stream_cycles`.

    Timing: the walker's loop is registered sign bits and flags -> a few LUT levels of
    decision -> a select among sums that were computed in parallel for every step size ->
    register; no adder follows the decision. Attribute iterators are modulo ``2**width``
    (see :mod:`model.setup`). Stream rules: ``frag.valid`` is a register; everything
    advances on ``~frag.valid | frag.ready``.
    """

    def __init__(self, fmt: RasterFormat | None = None, counters: bool = True):
        self.fmt = fmt or RasterFormat()
        self.counters = counters
        ports = {
            "cmd": In(stream.Signature(command_layout(self.fmt))),
            "frag": Out(stream.Signature(fragment_layout(self.fmt))),
        }
        if counters:
            names = ("busy_cycles", "stall_cycles", "idle_cycles", "finish_cycle")
            ports |= {n: Out(32) for n in names}
        super().__init__(ports)

    def elaborate(self, platform):
        m = Module()
        fmt = self.fmt
        ew, sw, pb = fmt.edge_width, fmt.step_width, fmt.pixel_bits
        nk = len(LOOKAHEAD)
        cmd = self.cmd.payload

        en = Signal()  # the walker and the output register advance together
        m.d.comb += en.eq(~self.frag.valid | self.frag.ready)

        # ---- command buffer: the next command, its first row's look-ahead edge values
        # (E + c*e_dx by shift-and-add, c = 2**k - 1), its box width and last-row flag.
        # cmd.ready is the registered "empty" bit alone, so the walker's decision never
        # reaches the buffer's load enable (timing); a one-clock bubble follows commands
        # that take a single walker clock.
        p_valid = Signal()
        p_cmd = Signal(command_layout(fmt))
        p_look = [[Signal(signed(ew), name=f"p_e{e}_{c}") for c in LOOKAHEAD] for e in range(3)]
        p_width = Signal(pb + 1)
        p_last_row = Signal()
        take = Signal()
        m.d.comb += self.cmd.ready.eq(~p_valid)
        with m.If(self.cmd.ready):
            m.d.sync += [
                p_valid.eq(self.cmd.valid),
                p_cmd.eq(cmd),
                p_width.eq(cmd.x1 - cmd.x0),
                p_last_row.eq(cmd.y0 + 1 == cmd.y1),
            ]
            for e in range(3):
                start, step_x = cmd[f"e{e}"], cmd[f"e{e}_dx"]
                for k, c in enumerate(LOOKAHEAD):
                    m.d.sync += p_look[e][k].eq(start + (step_x << k) - step_x if c else start)
        with m.Elif(take):
            m.d.sync += p_valid.eq(0)

        # ---- walker state
        active = Signal()
        x = Signal(pb + 1)
        y = Signal(pb)
        x0 = Signal(pb)
        y1 = Signal(pb)
        width = Signal(pb + 1)  # x1 - x0
        remain = Signal(pb + 1)  # x1 - x: pixels of the box row from x on
        last_row = Signal()  # y + 1 == y1
        ea = [Signal(signed(sw), name=f"e{e}_dx") for e in range(3)]
        eb = [Signal(signed(sw), name=f"e{e}_dy") for e in range(3)]
        grows = [Signal(name=f"e{e}_grows") for e in range(3)]  # e_dx > 0: a left edge
        val = [[Signal(signed(ew), name=f"e{e}_at{c}") for c in LOOKAHEAD] for e in range(3)]
        row = [[Signal(signed(ew), name=f"e{e}_row{c}") for c in LOOKAHEAD] for e in range(3)]
        chans = []
        for a in fmt.attrs:
            w = a.fmt.width
            chans.append(
                (
                    a,
                    Signal(signed(w), name=f"{a.name}_p"),
                    Signal(signed(w), name=f"{a.name}_row"),
                    Signal(signed(w), name=f"{a.name}_dx"),
                    Signal(signed(w), name=f"{a.name}_dy"),
                )
            )

        # ---- decision, from registered bits only (sign bits, flags, remain vs constants)
        left = [Signal(name=f"left{c}") for c in LOOKAHEAD]  # some growing edge < 0 at x+c
        right = [Signal(name=f"right{c}") for c in LOOKAHEAD]  # some other edge < 0 at x+c
        for k in range(nk):
            neg = [val[e][k][-1] for e in range(3)]
            m.d.comb += left[k].eq((neg[0] & grows[0]) | (neg[1] & grows[1]) | (neg[2] & grows[2]))
            m.d.comb += right[k].eq(
                (neg[0] & ~grows[0]) | (neg[1] & ~grows[1]) | (neg[2] & ~grows[2])
            )
        fits = [Signal(name=f"fits{1 << k}") for k in range(nk)]  # x + 2**k < x1
        for k in range(nk):
            m.d.comb += fits[k].eq(remain > (1 << k))
        inside = Signal()
        m.d.comb += inside.eq(~left[0] & ~right[0])
        # left of the span: jump by 2**jump, the farthest look-ahead still left of it
        jump = Signal(range(nk))
        right_at_jump = Signal()
        fits_at_jump = Signal()
        m.d.comb += [jump.eq(0), right_at_jump.eq(right[0]), fits_at_jump.eq(fits[0])]
        for k in range(1, nk):
            with m.If(left[k]):
                m.d.comb += [jump.eq(k), right_at_jump.eq(right[k]), fits_at_jump.eq(fits[k])]
        step = Signal(range(nk))
        m.d.comb += step.eq(Mux(inside, 0, jump))
        stay = Signal()  # the next pixel visited is in this row
        m.d.comb += stay.eq(
            Mux(inside, ~right[1] & fits[0], ~right[0] & ~right_at_jump & fits_at_jump)
        )
        done = Signal()
        m.d.comb += done.eq(active & ~stay & last_row)
        m.d.comb += take.eq(p_valid & en & (~active | done))

        def stepped(value, inc, name):
            # all five step sizes added in parallel; the decision only selects (timing)
            sums = []
            for k in range(nk):
                s_k = Signal(value.shape(), name=f"{name}_plus{1 << k}")
                m.d.comb += s_k.eq(value + (inc << k))
                sums.append(s_k)
            out = Signal(value.shape(), name=f"{name}_next")
            with m.Switch(step):
                for k in range(nk):
                    with m.Case(k):
                        m.d.comb += out.eq(sums[k])
            return out

        nxt_val = [
            [stepped(val[e][k], ea[e], f"e{e}_at{c}") for k, c in enumerate(LOOKAHEAD)]
            for e in range(3)
        ]
        nxt_p = [stepped(p, dx, a.name) for a, p, _prow, dx, _dy in chans]
        with m.If(en & active):
            with m.If(stay):
                m.d.sync += [x.eq(x + (1 << step)), remain.eq(remain - (1 << step))]
                for e in range(3):
                    for k in range(nk):
                        m.d.sync += val[e][k].eq(nxt_val[e][k])
                for (_a, p, _prow, _dx, _dy), nxt in zip(chans, nxt_p):
                    m.d.sync += p.eq(nxt)
            with m.Elif(~last_row):
                m.d.sync += [
                    y.eq(y + 1),
                    x.eq(x0),
                    remain.eq(width),
                    last_row.eq(y + 2 == y1),
                ]
                for e in range(3):
                    for k in range(nk):
                        m.d.sync += [
                            val[e][k].eq(row[e][k] + eb[e]),
                            row[e][k].eq(row[e][k] + eb[e]),
                        ]
                for _a, p, prow, _dx, dy in chans:
                    m.d.sync += [p.eq(prow + dy), prow.eq(prow + dy)]
            with m.Else():
                m.d.sync += active.eq(0)
        with m.If(take):
            m.d.sync += [
                active.eq(1),
                x.eq(p_cmd.x0),
                y.eq(p_cmd.y0),
                x0.eq(p_cmd.x0),
                y1.eq(p_cmd.y1),
                width.eq(p_width),
                remain.eq(p_width),
                last_row.eq(p_last_row),
            ]
            for e in range(3):
                m.d.sync += [
                    ea[e].eq(p_cmd[f"e{e}_dx"]),
                    eb[e].eq(p_cmd[f"e{e}_dy"]),
                    grows[e].eq(p_cmd[f"e{e}_dx"] > 0),
                ]
                for k in range(nk):
                    m.d.sync += [val[e][k].eq(p_look[e][k]), row[e][k].eq(p_look[e][k])]
            for a, p, prow, dx, dy in chans:
                m.d.sync += [
                    p.eq(p_cmd[a.name]),
                    prow.eq(p_cmd[a.name]),
                    dx.eq(p_cmd[f"{a.name}_dx"]),
                    dy.eq(p_cmd[f"{a.name}_dy"]),
                ]

        # ---- output register: round and clamp the iterated values of the emitted pixel
        out = self.frag.payload
        with m.If(en):
            m.d.sync += self.frag.valid.eq(active & inside)
            m.d.sync += [out.x.eq(x), out.y.eq(y)]
            for a, p, _prow, _dx, _dy in chans:
                if a.out_bits is None:
                    m.d.sync += out[a.name].eq(p)
                    continue
                f = a.fmt.frac_bits
                rounded = Signal(signed(a.fmt.width + 1), name=f"{a.name}_round")
                m.d.comb += rounded.eq((p + (1 << (f - 1))) >> f if f else p)
                top = (1 << a.out_bits) - 1
                m.d.sync += out[a.name].eq(
                    Mux(rounded < 0, 0, Mux(rounded > top, top, rounded[: a.out_bits]))
                )

        if self.counters:
            with m.If(active & en):
                m.d.sync += self.busy_cycles.eq(self.busy_cycles + 1)
            with m.If(active & ~en):
                m.d.sync += self.stall_cycles.eq(self.stall_cycles + 1)
            with m.If(~active):
                m.d.sync += self.idle_cycles.eq(self.idle_cycles + 1)
            clock = Signal(32)  # clocks since reset (= busy + stall + idle)
            m.d.sync += clock.eq(clock + 1)
            with m.If(active):
                m.d.sync += self.finish_cycle.eq(clock + 1)
        return m
