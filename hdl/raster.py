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
        # registered coverage flags of the current look-ahead values (timing: the decision
        # starts from flip-flops, the flags of every possible next state are computed from
        # the sums' sign bits in parallel with it)
        left = [Signal(name=f"left{c}") for c in LOOKAHEAD]  # some growing edge < 0 at x+c
        right = [Signal(name=f"right{c}") for c in LOOKAHEAD]  # some other edge < 0 at x+c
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

        def flags(values, grow):
            """(left, right) bits per look-ahead for edge values[e][k] and grow[e]."""
            lf, rt = [], []
            for k in range(nk):
                neg = [values[e][k][-1] for e in range(3)]
                lf.append((neg[0] & grow[0]) | (neg[1] & grow[1]) | (neg[2] & grow[2]))
                rt.append((neg[0] & ~grow[0]) | (neg[1] & ~grow[1]) | (neg[2] & ~grow[2]))
            return lf, rt

        # ---- decision, from registered bits only (flags, remain vs constants)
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
        # Every walker register takes: go ? <stepped> : alt, where alt (load / next row /
        # hold) depends on registered bits only, so the late stay/step reach each
        # flip-flop through one 2:1 and one 5:1 select.
        adv = Signal()  # the walker advances this clock
        go = Signal()  # ... within its row
        load = Signal()  # takes the buffered command, unless go
        next_row = Signal()  # steps down a row, unless go
        m.d.comb += [
            adv.eq(en & active),
            go.eq(adv & stay),
            load.eq(p_valid & en & (~active | last_row)),
            next_row.eq(adv & ~last_row),
            take.eq(load & ~go),
        ]

        def update(reg, stepped, row_value, load_value):
            alt = Mux(load, load_value, Mux(next_row, row_value, reg))
            m.d.sync += reg.eq(Mux(go, stepped, alt))

        def select_step(value, inc, name):
            # all five step sizes added in parallel; the decision only selects
            sums = []
            for k in range(nk):
                s_k = Signal(value.shape(), name=f"{name}_plus{1 << k}")
                m.d.comb += s_k.eq(value + (inc << k) if inc is not None else value + (1 << k))
                sums.append(s_k)
            out = Signal(value.shape(), name=f"{name}_next")
            with m.Switch(step):
                for k in range(nk):
                    with m.Case(k):
                        m.d.comb += out.eq(sums[k])
            return out, sums

        row_next = [
            [Signal(signed(ew), name=f"e{e}_row{c}_next") for c in LOOKAHEAD] for e in range(3)
        ]
        stepped_val = [[None] * nk for _ in range(3)]
        sums_val = [[None] * nk for _ in range(3)]
        for e in range(3):
            for k, c in enumerate(LOOKAHEAD):
                m.d.comb += row_next[e][k].eq(row[e][k] + eb[e])
                stepped_val[e][k], sums_val[e][k] = select_step(val[e][k], ea[e], f"e{e}_at{c}")
                update(val[e][k], stepped_val[e][k], row_next[e][k], p_look[e][k])
                update(row[e][k], row[e][k], row_next[e][k], p_look[e][k])

        # flags of each possible next state
        p_grows = [p_cmd[f"e{e}_dx"] > 0 for e in range(3)]
        p_left, p_right = flags(p_look, p_grows)
        r_left, r_right = flags(row_next, grows)
        s_flags = [
            flags([[sums_val[e][k][s] for k in range(nk)] for e in range(3)], grows)
            for s in range(nk)
        ]
        for k in range(nk):
            for bit, pick in ((left[k], 0), (right[k], 1)):
                sel = Signal(name=f"{bit.name}_next")
                with m.Switch(step):
                    for s in range(nk):
                        with m.Case(s):
                            m.d.comb += sel.eq(s_flags[s][pick][k])
                update(bit, sel, (r_left, r_right)[pick][k], (p_left, p_right)[pick][k])

        x_stepped, _ = select_step(x, None, "x")
        update(x, x_stepped, x0, p_cmd.x0)
        remain_sums = [remain - (1 << k) for k in range(nk)]
        remain_stepped = Signal.like(remain)
        with m.Switch(step):
            for k in range(nk):
                with m.Case(k):
                    m.d.comb += remain_stepped.eq(remain_sums[k])
        update(remain, remain_stepped, width, p_width)
        update(y, y, y + 1, p_cmd.y0)
        update(last_row, last_row, y + 2 == y1, p_last_row)
        for reg, value in (
            [(x0, p_cmd.x0), (y1, p_cmd.y1), (width, p_width)]
            + [(ea[e], p_cmd[f"e{e}_dx"]) for e in range(3)]
            + [(eb[e], p_cmd[f"e{e}_dy"]) for e in range(3)]
            + [(grows[e], p_grows[e]) for e in range(3)]
        ):
            update(reg, reg, reg, value)
        for a, p, prow, dx, dy in chans:
            p_stepped, _ = select_step(p, dx, a.name)
            row_p = Signal.like(p, name=f"{a.name}_row_next")
            m.d.comb += row_p.eq(prow + dy)
            update(p, p_stepped, row_p, p_cmd[a.name])
            update(prow, prow, row_p, p_cmd[a.name])
            update(dx, dx, dx, p_cmd[f"{a.name}_dx"])
            update(dy, dy, dy, p_cmd[f"{a.name}_dy"])
        with m.If(take):
            m.d.sync += active.eq(1)
        with m.Elif(adv & ~stay & last_row):
            m.d.sync += active.eq(0)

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
