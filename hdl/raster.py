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
      clocks the walker worked, waited for ``frag.ready``, had no command.

    Coverage: a pixel is emitted when all three edge values are >= 0 (the sign bits), the
    top-left rule having been folded into the start values by setup. Traversal: each row
    starts at ``x0``; while the pixel is left of the span (an edge that grows with x is
    negative) the walker jumps by the largest of 1, 2, 4, 8, 16 pixels that its
    look-ahead values prove empty; it emits covered pixels one per clock and leaves the
    row at the span's end (an edge that falls with x is negative at the next pixel) in the
    same clock as the last fragment. The next command is loaded in the clock the current
    one finishes (a one-command buffer computes its look-ahead values meanwhile).

    Latency: 3 clocks from command to first fragment (buffer, walker, output register).
    Throughput: one fragment per clock inside a span; per row about ``log2`` of the empty
    left part in skip clocks; no clock between rows or between commands in the best case.
    Attribute iterators are modulo ``2**width`` (see :mod:`model.setup`). Stream rules:
    ``frag.valid`` is a register; everything advances on ``~frag.valid | frag.ready``.
    """

    def __init__(self, fmt: RasterFormat | None = None, counters: bool = True):
        self.fmt = fmt or RasterFormat()
        self.counters = counters
        ports = {
            "cmd": In(stream.Signature(command_layout(self.fmt))),
            "frag": Out(stream.Signature(fragment_layout(self.fmt))),
        }
        if counters:
            ports |= {n: Out(32) for n in ("busy_cycles", "stall_cycles", "idle_cycles")}
        super().__init__(ports)

    def elaborate(self, platform):
        m = Module()
        fmt = self.fmt
        ew, sw, pb = fmt.edge_width, fmt.step_width, fmt.pixel_bits
        nk = len(LOOKAHEAD)
        cmd = self.cmd.payload

        en = Signal()  # the walker and the output register advance together
        m.d.comb += en.eq(~self.frag.valid | self.frag.ready)

        # ---- command buffer: holds the next command and its first row's look-ahead values
        p_valid = Signal()
        p_cmd = Signal(command_layout(fmt))
        p_look = [[Signal(signed(ew), name=f"p_e{e}_{c}") for c in LOOKAHEAD] for e in range(3)]
        take = Signal()
        m.d.comb += self.cmd.ready.eq(~p_valid | take)
        with m.If(self.cmd.ready):
            m.d.sync += p_valid.eq(self.cmd.valid)
            m.d.sync += p_cmd.eq(cmd)
            for e in range(3):
                for k, c in enumerate(LOOKAHEAD):
                    m.d.sync += p_look[e][k].eq(cmd[f"e{e}"] + c * cmd[f"e{e}_dx"])

        # ---- walker state
        active = Signal()
        x = Signal(pb + 1)
        y = Signal(pb)
        x0 = Signal(pb)
        x1 = Signal(pb)
        y1 = Signal(pb)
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

        # ---- decision, from registered sign bits only
        left = [Signal(name=f"left{c}") for c in LOOKAHEAD]  # some growing edge < 0 at x+c
        right = [Signal(name=f"right{c}") for c in LOOKAHEAD]  # some other edge < 0 at x+c
        for k in range(nk):
            neg = [val[e][k][-1] for e in range(3)]
            m.d.comb += left[k].eq((neg[0] & grows[0]) | (neg[1] & grows[1]) | (neg[2] & grows[2]))
            m.d.comb += right[k].eq(
                (neg[0] & ~grows[0]) | (neg[1] & ~grows[1]) | (neg[2] & ~grows[2])
            )
        inside = Signal()
        m.d.comb += inside.eq(~left[0] & ~right[0])
        jump = Signal(range(nk))  # log2 of the skip: the farthest look-ahead still left
        right_at_jump = Signal()
        m.d.comb += [jump.eq(0), right_at_jump.eq(right[0])]
        for k in range(1, nk):
            with m.If(left[k]):
                m.d.comb += [jump.eq(k), right_at_jump.eq(right[k])]
        step = Signal(range(nk))
        m.d.comb += step.eq(Mux(inside, 0, jump))
        x_next = Signal(pb + 2)
        m.d.comb += x_next.eq(x + (1 << step))
        stay = Signal()  # the next pixel visited is in this row
        m.d.comb += stay.eq(
            (inside | ~right[0]) & ~Mux(inside, right[1], right_at_jump) & (x_next < x1)
        )
        last_row = Signal()
        m.d.comb += last_row.eq(y + 1 == y1)
        done = Signal()
        m.d.comb += done.eq(active & ~stay & last_row)
        m.d.comb += take.eq(p_valid & en & (~active | done))

        with m.If(en & active):
            with m.If(stay):
                m.d.sync += x.eq(x_next)
                for e in range(3):
                    for k in range(nk):
                        m.d.sync += val[e][k].eq(val[e][k] + (ea[e] << step))
                for _a, p, _prow, dx, _dy in chans:
                    m.d.sync += p.eq(p + (dx << step))
            with m.Elif(~last_row):
                m.d.sync += [y.eq(y + 1), x.eq(x0)]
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
                x1.eq(p_cmd.x1),
                y1.eq(p_cmd.y1),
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
        return m
