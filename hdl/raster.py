"""The Gouraud rasterizer/interpolator: setup commands in, one fragment per clock out."""

from __future__ import annotations

from types import SimpleNamespace

from amaranth.hdl import Module, Mux, Signal, signed, unsigned
from amaranth.lib import data, stream, wiring
from amaranth.lib.wiring import In, Out

from model.setup import RasterFormat

#: Look-ahead offsets of the decision: the edge values at x + c tell whether pixels
#: x .. x+c all lie left of the span, so the walker may jump by c + 1 (1, 2 or 4). Jumps
#: of up to 8 ((0, 1, 3, 7): 11 kept offsets per edge instead of 7) took 1.8 times the
#: LUTs and 20 % of the fmax for 2-3 % fewer clocks on large triangles.
LOOKAHEAD = (0, 1, 3)
#: Offsets at which the walker keeps every edge's value: the look-ahead of the current
#: pixel and of every pixel a step can reach (x + 2**s + c), so that the decision of the
#: next state reads (left/right) bits of registers, never an adder.
OFFSETS = tuple(
    sorted(set(LOOKAHEAD) | {c + (1 << s) for c in LOOKAHEAD for s in range(len(LOOKAHEAD))})
)


def _times(value, d: int):
    """``value * d`` by shifts and adds (non-adjacent form: 15 = 16 - 1); 0 for d = 0."""
    acc, bit = 0, 0
    while d:
        if d & 1:
            digit = 2 - (d & 3)  # +1 or -1
            acc = acc + (value << bit) if digit > 0 else acc - (value << bit)
            d -= digit
        d >>= 1
        bit += 1
    return acc


def _greater(value, const: int):
    """``value > const`` (unsigned ``value``, small ``const``) without a carry chain: the
    bits above those of ``const`` OR-ed, and a compare of the low bits (one LUT)."""
    low = max(1, (const + 1).bit_length())
    if low >= len(value):
        return value > const
    return (value[low:] != 0) | (value[:low] > const)


#: Offsets past x that a step reaches but the walker does not keep: the value there is
#: one add from a kept offset.
BEYOND = tuple(
    sorted({d + (1 << s) for d in OFFSETS for s in range(len(LOOKAHEAD))} - set(OFFSETS))
)
#: Register groups with their own copy of the walker's decision registers and selects:
#: the walker's position and flags, each edge's values, the attribute iterators' increments
#: (fan-out / 5 per select). Formats whose attributes exceed :data:`ATTR_GROUP_BITS` have
#: one attribute copy per group of :func:`attr_groups` (``attr0``, ``attr1``, ...).
COPIES = ("walk", "e0", "e1", "e2", "attr")
#: Iterator bits per attribute group. Each group beyond the first has its own copies of the
#: control flip-flops its registers load on (the input register's and the buffer's valid
#: bits, the skid register's valid bit, the iterators' move flags): the full top's 24
#: channels (764 bits) put ~3.3k clock enables on the buffer's valid bit and ~2.8k on
#: ``cmd.ready`` with a single set, nets that spanned the rasterizer's whole area.
ATTR_GROUP_BITS = 200


def attr_groups(attrs, limit: int = ATTR_GROUP_BITS) -> list[list]:
    """``attrs`` in order, split into runs of at most ``limit`` iterator bits (a channel
    wider than ``limit`` is a group of its own)."""
    groups, cur, bits = [], [], 0
    for a in attrs:
        w = a.fmt.width
        if cur and bits + w > limit:
            groups.append(cur)
            cur, bits = [], 0
        cur.append(a)
        bits += w
    if cur:
        groups.append(cur)
    return groups


#: Thresholds t of the registered flags ``remain > t``: a candidate step by 2**s asks
#: whether x + 2**s + 2**k lies in the box, i.e. remain > 2**k + 2**s.
THRESHOLDS = tuple(
    sorted({(1 << k) + (1 << s) for k in range(len(LOOKAHEAD)) for s in range(len(LOOKAHEAD))})
)


def _naf_digits(d: int) -> int:
    """Non-zero digits of ``d`` in non-adjacent form: the adds/subtracts of :func:`_times`
    plus one."""
    n = 0
    while d:
        if d & 1:
            d -= 2 - (d & 3)
            n += 1
        d >>= 1
    return n


def _offset_plan(d: int) -> tuple[int, int]:
    """(b, k) with ``d = b + k``, ``b`` in {0, 1} and ``k * e_dx`` one shift and at most one
    add, so ``E + d e_dx`` is one add of two registers (``E`` or ``E + e_dx``, ``k e_dx``)."""
    if _naf_digits(d) <= 2:
        return 0, d
    if _naf_digits(d - 1) <= 2:
        return 1, d - 1
    raise ValueError(f"look-ahead offset {d} needs more than two adds")


def _side_bits(prefix: str, offsets, what: str = "at"):
    """Per edge and offset, the registers "left of the span" and "right of the span"."""

    def bits(side):
        return [
            {d: Signal(name=f"{prefix}{e}_{what}{d}_{side}") for d in offsets} for e in range(3)
        ]

    return bits("left"), bits("right")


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
    - ``idle``: ``Out(1)``: no command held or buffered, the walker inactive and no fragment
      offered at ``frag`` (a function of registers only). A command offered at ``cmd``
      is not seen: the caller adds ``~cmd.valid`` if it needs to.
    - ``busy_cycles``, ``stall_cycles``, ``idle_cycles`` (``Out(32)``, when ``counters``):
      clocks the walker worked, was stalled (a fragment in the skid register, i.e.
      ``frag.ready`` was low), had no command;
      ``finish_cycle``: clocks since reset at the end of the walker's last active clock.

    Coverage: a pixel is emitted when all three edge values are >= 0 (the sign bits), the
    top-left rule having been folded into the start values by setup. Traversal: each row
    starts at ``x0``; while the pixel is left of the span (an edge that grows with x is
    negative) the walker jumps by the largest of 1, 2, 4 pixels that its look-ahead
    values prove empty; it emits covered pixels one per clock and leaves the row at the
    span's end (an edge that falls with x is negative at the next pixel) in the same clock
    as the last fragment. The next command is loaded in the clock the current one
    finishes, from a one-command buffer that computes its edge values meanwhile, fed by a
    command input register that computes the multiples of the edge steps.

    Latency: 5 clocks from command to first fragment (input register, buffer, walker,
    attribute iterators, output register). Throughput: one fragment per clock inside a
    span; per row about ``log2`` of the empty left part in skip clocks; no clock between
    rows or between commands, except one bubble after a command that takes a single
    walker clock (``cmd.ready`` is ``~a_valid | ~p_valid``, registered bits). The cycle
    count is modelled exactly by :func:`model.raster_int.stream_cycles`.

    Timing (pipelined for >= 125 MHz on an ECP5): the walker's decision for the pixel it
    is at (emit?, stay in the row?, which step) is itself a register, computed one clock
    earlier for every state the walker can move to (a step by 1, 2 or 4, the next row,
    the buffered command) and selected by the move it makes. Every input of those
    candidate decisions is a register: the walker keeps each edge's value at all
    :data:`OFFSETS` from x (the look-ahead of x and of every pixel a step reaches), the
    next row's start values, the buffer's, and the flags ``x1 - x > t`` for every
    threshold a candidate asks about (:data:`THRESHOLDS`; the next flags compare the
    register ``x1 - x`` with constants, no carry chain). So the decision loop is
    flip-flops -> one LUT of one-hot move select -> fan-out -> AND-OR of candidates ->
    flip-flops, and the candidate logic is registered left/right bits (beside every edge
    value: its sign AND-ed with "the edge grows with x" / "falls") and flags -> a few
    LUTs -> the same AND-OR; adders (the edge values a step cannot take from another
    offset) only feed registers, and every edge value of the buffer is one add of two
    registers. The next row's values take two adders of registers (next row + ``e_dy``,
    buffer + ``e_dy``) and the move selects between their sums, so no decision reaches a
    carry chain. The
    decision registers and their selects exist once per register group (:data:`COPIES`),
    so a select drives a fifth of the walker, not all of it. The attribute iterators run
    one clock behind the walker (one adder per channel: ``P`` or ``P_row`` plus an
    increment register, ``P_dx << s``, ``P_dy`` or 0, which the ``attr`` copy of the
    decision loads with the walker's move; the base select is a flip-flop), so however
    many channels a format has, the walker's decision loop never fans out to them.
    Attribute iterators are modulo ``2**width`` (see :mod:`model.setup`).

    Stream rules: ``frag.valid`` is a register; ``cmd.ready`` is a function of registers.
    The output register has a skid register behind it (a 2-entry output buffer): the whole
    block advances on the registered ``~skid_valid``, and ``frag.ready`` only steers the
    output and skid registers, so a downstream ``ready`` never reaches a clock enable of
    the walker, the iterators or the command stages. With ``frag.ready`` high the skid
    register stays empty and the timing is that of a plain output register.
    """

    def __init__(self, fmt: RasterFormat | None = None, counters: bool = True):
        self.fmt = fmt or RasterFormat()
        self.counters = counters
        ports = {
            "cmd": In(stream.Signature(command_layout(self.fmt))),
            "frag": Out(stream.Signature(fragment_layout(self.fmt))),
            "idle": Out(1),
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

        # the whole block advances together (one global stall) while the output's skid
        # register is empty: a register, so frag.ready reaches no clock enable
        en = Signal()
        skid_valid = Signal()
        m.d.comb += en.eq(~skid_valid)
        groups = attr_groups(fmt.attrs) if fmt.attrs else [[]]
        copies = (
            COPIES
            if len(groups) == 1
            else COPIES[:-1] + tuple(f"attr{g}" for g in range(len(groups)))
        )
        n_walk = len(COPIES) - 1  # the walker's and the edges' copies come first
        # fields loaded under group g's own control copies (group 0: the originals)
        cmd_fields = {
            g: [n for a in grp for n in (a.name, f"{a.name}_dx", f"{a.name}_dy")]
            for g, grp in enumerate(groups)
        }
        own_cmd = [n for g in range(1, len(groups)) for n in cmd_fields[g]]
        base_cmd = [n for n, _s, _w in fmt.command_fields() if n not in own_cmd]

        # ---- command input register: the command, its box width and last-row flag, and
        # per edge the multiples d*e_dx that take one add (3 = 4 - 1, 5, 7 = 8 - 1; with
        # jumps of up to 8 also 9, 15 and 10 for 11 = (E + e_dx) + 10 e_dx), so that every
        # edge value of the buffer below takes a single add. It loads whenever the buffer
        # is empty or it is: cmd.ready is ~a_valid | ~p_valid, registered bits only.
        a_valid = Signal()
        a_cmd = Signal(command_layout(fmt))
        a_width = Signal(pb + 1)
        a_last_row = Signal()
        plan = {d: _offset_plan(d) for d in OFFSETS}
        mults = sorted({k for _b, k in plan.values() if _naf_digits(k) > 1})
        a_mul = [{k: Signal(signed(sw + 5), name=f"a_e{e}_x{k}") for k in mults} for e in range(3)]
        a_start1 = [Signal(signed(ew), name=f"a_e{e}_plus_dx") for e in range(3)]

        # ---- command buffer: the next command, its first row's edge values at every
        # offset, which edges grow with x, its box width and the flags "width > t", its
        # last-row flag. It loads when empty (p_valid is a register), so no walker decision
        # reaches a load enable; a one-clock bubble follows commands that take a single
        # walker clock.
        p_valid = Signal()
        p_cmd = Signal(command_layout(fmt))
        p_look = [{d: Signal(signed(ew), name=f"p_e{e}_at{d}") for d in OFFSETS} for e in range(3)]
        p_grows = [Signal(name=f"p_e{e}_grows") for e in range(3)]
        # per edge and offset: the value is < 0 and the edge grows with x (the pixel is left
        # of the span) / falls (right of it), registered beside each value (see below)
        p_left, p_right = _side_bits("p_e", OFFSETS)
        p_width = Signal(pb + 1)
        p_fits = [Signal(name=f"p_fits{1 << k}") for k in range(nk)]
        p_gt = {t: Signal(name=f"p_width_gt{t}") for t in THRESHOLDS}  # width > t
        p_last_row = Signal()
        take = Signal()
        m.d.comb += self.cmd.ready.eq(~a_valid | ~p_valid)
        with m.If(self.cmd.ready):
            m.d.sync += [
                a_valid.eq(self.cmd.valid),
                *[a_cmd[n].eq(cmd[n]) for n in base_cmd],
                a_width.eq(cmd.x1 - cmd.x0),
                a_last_row.eq(cmd.y0 + 1 == cmd.y1),
            ]
            for e in range(3):
                start, step_x = cmd[f"e{e}"], cmd[f"e{e}_dx"]
                m.d.sync += a_start1[e].eq(start + step_x)
                m.d.sync += [a_mul[e][k].eq(_times(step_x, k)) for k in mults]
        with m.If(~p_valid):
            m.d.sync += [
                p_valid.eq(a_valid),
                *[p_cmd[n].eq(a_cmd[n]) for n in base_cmd],
                p_width.eq(a_width),
                p_last_row.eq(a_last_row),
            ]
            m.d.sync += [p_fits[k].eq(a_width > (1 << k)) for k in range(nk)]
            m.d.sync += [p_gt[t].eq(a_width > t) for t in THRESHOLDS]
            for e in range(3):
                start, step_x = a_cmd[f"e{e}"], a_cmd[f"e{e}_dx"]
                m.d.sync += p_grows[e].eq(step_x > 0)
                for d in OFFSETS:
                    base, k = plan[d]
                    inc = a_mul[e][k] if k in a_mul[e] else _times(step_x, k)  # a shift
                    total = Signal(signed(ew), name=f"p_e{e}_sum{d}")
                    m.d.comb += total.eq((a_start1[e] if base else start) + inc)
                    m.d.sync += p_look[e][d].eq(total)
                    m.d.sync += p_left[e][d].eq(total[-1] & (step_x > 0))
                    m.d.sync += p_right[e][d].eq(total[-1] & ~(step_x > 0))
        with m.Elif(take):
            m.d.sync += p_valid.eq(0)
        # groups 1..: their own input-register and buffer valid bits and skid valid bit,
        # equal to the originals in every clock (same start, same updates), each updated
        # from its own value so that no two are identical cells for Yosys to merge
        grp_ctl = [SimpleNamespace(p_valid=p_valid, skid_valid=skid_valid, en=en)]
        for g in range(1, len(groups)):
            a_valid_g = Signal(name=f"a_valid_g{g}")
            ready_g = Signal(name=f"cmd_ready_g{g}")
            p_valid_g = Signal(name=f"p_valid_g{g}")
            skid_valid_g = Signal(name=f"skid_valid_g{g}")
            en_g = Signal(name=f"en_g{g}")
            m.d.comb += [ready_g.eq(~a_valid_g | ~p_valid_g), en_g.eq(~skid_valid_g)]
            with m.If(ready_g):
                m.d.sync += [a_valid_g.eq(self.cmd.valid)]
                m.d.sync += [a_cmd[n].eq(cmd[n]) for n in cmd_fields[g]]
            with m.If(~p_valid_g):
                m.d.sync += [p_valid_g.eq(a_valid_g)]
                m.d.sync += [p_cmd[n].eq(a_cmd[n]) for n in cmd_fields[g]]
            with m.Elif(take):
                m.d.sync += p_valid_g.eq(0)
            grp_ctl.append(SimpleNamespace(p_valid=p_valid_g, skid_valid=skid_valid_g, en=en_g))

        # ---- walker state
        active = Signal()
        x = Signal(pb + 1)
        y = Signal(pb)
        x0 = Signal(pb)
        y1 = Signal(pb)
        width = Signal(pb + 1)  # x1 - x0
        wfits = [Signal(name=f"width_fits{1 << k}") for k in range(nk)]  # width > 2**k
        remain = Signal(pb + 1)  # x1 - x: pixels of the box row from x on
        # remain > t as registers, so that no comparator feeds a decision
        rgt = {t: Signal(name=f"remain_gt{t}") for t in THRESHOLDS}
        wgt = {t: Signal(name=f"width_gt{t}") for t in THRESHOLDS}  # width > t
        last_row = Signal()  # y + 1 == y1
        ea = [Signal(signed(sw), name=f"e{e}_dx") for e in range(3)]
        eb = [Signal(signed(sw), name=f"e{e}_dy") for e in range(3)]
        grows = [Signal(name=f"e{e}_grows") for e in range(3)]  # e_dx > 0: a left edge
        # edge values at x + d, and at x0 + d of the next row
        val = [{d: Signal(signed(ew), name=f"e{e}_at{d}") for d in OFFSETS} for e in range(3)]
        nrow = [{d: Signal(signed(ew), name=f"e{e}_nrow{d}") for d in OFFSETS} for e in range(3)]
        # their sign bits gated with grows / ~grows, as registers: a decision ORs three bits
        # per look-ahead (left: a growing edge < 0, right: a falling edge < 0) instead of
        # combining sign and grows bits of three edges (half the LUTs, two levels fewer)
        v_left, v_right = _side_bits("e", OFFSETS, "at")
        n_left, n_right = _side_bits("e", OFFSETS, "nrow")
        # the decision for the current pixel, registered: computed in the previous clock
        # for every state the walker could move to, then selected by the move it made.
        # d_stay and d_step exist once per register group (COPIES: the walker's own
        # registers, then each edge's values): the same bits, each copy's selects driving
        # only its group, so no select fans out to the whole walker.
        d_inside = Signal()  # the pixel at x is covered: emit it
        d_stay = [Signal(name=f"d_stay_{g}") for g in copies]  # the next pixel is in this row
        d_step = [[Signal(name=f"d_step{1 << k}_{g}") for k in range(nk)] for g in copies]

        def decide(lbits, rbits, fits):
            """(inside, stay, one-hot step) of a walker state from its edges' left/right
            bits at x + c (``lbits[e][k]``: edge e grows with x and is < 0 there; ``rbits``:
            it falls and is < 0) and the flags x + 2**k < x1."""
            left, right = [], []  # per look-ahead: a growing edge < 0, another edge < 0
            for k in range(nk):
                left.append(lbits[0][k] | lbits[1][k] | lbits[2][k])
                right.append(rbits[0][k] | rbits[1][k] | rbits[2][k])
            # growing edges only grow: left[k] implies left[j] for j < k (a thermometer),
            # so the farthest jump proven empty is the last set left flag; falling edges
            # only fall: right[j] implies right[k], so "right at the last skipped pixel"
            # covers every skipped pixel
            step = [~left[1]] + [left[k] & ~left[k + 1] for k in range(1, nk - 1)]
            step.append(left[nk - 1])
            jump_ok = 0
            for k in range(nk):
                jump_ok = jump_ok | (step[k] & ~right[k] & fits[k])
            inside = ~left[0] & ~right[0]
            stay = Mux(inside, ~right[1] & fits[0], left[0] & jump_ok)
            return inside, stay, step

        # candidate decisions: after a step by 2**s (the look-ahead of x + 2**s is kept),
        # after a move to the next row, and for the buffered command
        cand_step = []

        def at(bits, shift):
            return [[bits[e][shift + c] for c in LOOKAHEAD] for e in range(3)]

        for s in range(nk):
            fits = [rgt[(1 << k) + (1 << s)] for k in range(nk)]
            cand_step.append(decide(at(v_left, 1 << s), at(v_right, 1 << s), fits))
        cand_row = decide(at(n_left, 0), at(n_right, 0), wfits)
        cand_load = decide(at(p_left, 0), at(p_right, 0), p_fits)

        # ---- the walker's move this clock, from registered bits only. The selects are
        # one-hot without the enable (which goes to the flip-flops' clock enable), and each
        # next value is an AND-OR of its candidates: two LUT levels, not a priority chain.
        # One set of selects and enables per copy of the decision registers.
        sel_step = [[Signal(name=f"sel_step{1 << k}_{g}") for k in range(nk)] for g in copies]
        sel_row = [Signal(name=f"sel_row_{g}") for g in copies]
        # inactive, or the command's last clock: load the next one
        sel_load = [Signal(name=f"sel_load_{g}") for g in copies]
        move = [Signal(name=f"move_{g}") for g in copies]  # the group's registers load
        row_move = [Signal(name=f"row_move_{g}") for g in copies]  # next row or next command
        for c in range(len(copies)):
            m.d.comb += [sel_step[c][k].eq(active & d_stay[c] & d_step[c][k]) for k in range(nk)]
            m.d.comb += [
                sel_row[c].eq(active & ~d_stay[c] & ~last_row),
                sel_load[c].eq(~active | (~d_stay[c] & last_row)),
                move[c].eq(en & ((active & (d_stay[c] | ~last_row)) | (p_valid & sel_load[c]))),
                row_move[c].eq(en & ((active & ~d_stay[c] & ~last_row) | (p_valid & sel_load[c]))),
            ]
        go = Signal()  # step along the row
        next_row = Signal()
        m.d.comb += [
            go.eq(en & active & d_stay[0]),
            next_row.eq(en & sel_row[0]),
            take.eq(p_valid & en & sel_load[0]),
        ]

        def pick(terms):
            """One-hot select: OR of the candidates whose select is set."""
            acc = 0
            for sel, value in terms:
                v = value.as_value() if hasattr(value, "as_value") else value
                # Mux(sel, v, 0) is an AND gate per bit for Yosys, and cheap for pysim
                acc = acc | Mux(sel, v.as_unsigned(), 0)
            return acc

        # the next decision, picked once by the walker copy's selects (they drive only the
        # walker's position and flags, so the decision loop stays local); every copy loads
        # it under its own clock enable (so the copies are no identical cells to merge),
        # and only the datapath of its group sees that copy's selects
        dec = [(sl, cand_step[s]) for s, sl in enumerate(sel_step[0])]
        dec += [(sel_row[0], cand_row), (sel_load[0], cand_load)]
        next_inside = Signal()
        next_stay = Signal()
        next_step = [Signal(name=f"next_step{1 << k}") for k in range(nk)]
        m.d.comb += [
            next_inside.eq(pick([(sl, x[0]) for sl, x in dec])),
            next_stay.eq(pick([(sl, x[1]) for sl, x in dec])),
        ]
        m.d.comb += [next_step[k].eq(pick([(sl, x[2][k]) for sl, x in dec])) for k in range(nk)]

        def decisions(c):
            """Copy c of the decision registers (and d_inside with copy 0) loads the next."""
            out = [d_stay[c].eq(next_stay)]
            out += [d_step[c][k].eq(next_step[k]) for k in range(nk)]
            if c == 0:
                out.append(d_inside.eq(next_inside))
            return out

        steps = list(zip(sel_step[0], range(nk)))
        with m.If(move[0]):
            m.d.sync += [
                x.eq(
                    pick(
                        [(sl, x + (1 << s)) for sl, s in steps]
                        + [(sel_row[0], x0), (sel_load[0], p_cmd.x0)]
                    )
                ),
                remain.eq(
                    pick(
                        [(sl, remain - (1 << s)) for sl, s in steps]
                        + [(sel_row[0], width), (sel_load[0], p_width)]
                    )
                ),
            ]
            # the flags of the next remain: after a step by 2**s, remain - 2**s > t is
            # remain > t + 2**s (a compare of a register with a constant, no carry chain)
            for t in THRESHOLDS:
                m.d.sync += rgt[t].eq(
                    pick(
                        [(sl, _greater(remain, t + (1 << s))) for sl, s in steps]
                        + [(sel_row[0], wgt[t]), (sel_load[0], p_gt[t])]
                    )
                )
            m.d.sync += decisions(0)
        for e in range(3):
            c = 1 + e
            # the values past the kept offsets that a step reaches (x + 6, 8, 9, 11), one
            # adder each from the nearest kept offset below, shared by
            # every step that needs it (modulo 2**ew, any kept offset gives the same bits)
            beyond = {}
            for p in sorted(BEYOND):
                below = max(d for d in OFFSETS if d < p and (p - d) & (p - d - 1) == 0)
                far = Signal(signed(ew), name=f"e{e}_past{p}")
                m.d.comb += far.eq(val[e][below] + (ea[e] << (p - below).bit_length() - 1))
                beyond[p] = far
            with m.If(move[c]):
                for d in OFFSETS:
                    cands, lc, rc = [], [], []
                    for s, sl in enumerate(sel_step[c]):
                        # a step by 2**s: the value at x + 2**s + d is kept, or one add
                        there = d + (1 << s)
                        if there in val[e]:
                            cands.append((sl, val[e][there]))
                            lc.append((sl, v_left[e][there]))
                            rc.append((sl, v_right[e][there]))
                        else:
                            cands.append((sl, beyond[there]))
                            lc.append((sl, beyond[there][-1] & grows[e]))
                            rc.append((sl, beyond[there][-1] & ~grows[e]))
                    cands += [(sel_row[c], nrow[e][d]), (sel_load[c], p_look[e][d])]
                    lc += [(sel_row[c], n_left[e][d]), (sel_load[c], p_left[e][d])]
                    rc += [(sel_row[c], n_right[e][d]), (sel_load[c], p_right[e][d])]
                    m.d.sync += [
                        val[e][d].eq(pick(cands)),
                        v_left[e][d].eq(pick(lc)),
                        v_right[e][d].eq(pick(rc)),
                    ]
                m.d.sync += decisions(c)
            with m.If(row_move[c]):
                # sel_load here means a take (a row move needs ~last_row or ~active else).
                # Two adders of registers and a select after them: the decision reaches
                # only the select, not a carry chain. The left/right bits of a take use the
                # buffered command's grows flags.
                for d in OFFSETS:
                    from_buffer = Signal(signed(ew), name=f"e{e}_nrow{d}_load")
                    from_row = Signal(signed(ew), name=f"e{e}_nrow{d}_next")
                    m.d.comb += [
                        from_buffer.eq(p_look[e][d] + p_cmd[f"e{e}_dy"]),
                        from_row.eq(nrow[e][d] + eb[e]),
                    ]
                    sign = Mux(sel_load[c], from_buffer[-1], from_row[-1])
                    grow = Mux(sel_load[c], p_grows[e], grows[e])
                    m.d.sync += [
                        nrow[e][d].eq(Mux(sel_load[c], from_buffer, from_row)),
                        n_left[e][d].eq(sign & grow),
                        n_right[e][d].eq(sign & ~grow),
                    ]
        for c in range(n_walk, len(copies)):  # the attribute groups' copies
            with m.If(move[c]):
                m.d.sync += decisions(c)
        with m.If(next_row | take):
            # sel_load here means take (a row move needs ~last_row or ~active otherwise)
            m.d.sync += [
                y.eq(Mux(sel_load[0], p_cmd.y0, y + 1)),
                last_row.eq(Mux(sel_load[0], p_last_row, y + 2 == y1)),
            ]
        with m.If(en & active & ~d_stay[0] & last_row):
            m.d.sync += active.eq(0)
        with m.If(take):
            m.d.sync += [
                active.eq(1),
                x0.eq(p_cmd.x0),
                y1.eq(p_cmd.y1),
                width.eq(p_width),
            ]
            m.d.sync += [wfits[k].eq(p_fits[k]) for k in range(nk)]
            m.d.sync += [wgt[t].eq(p_gt[t]) for t in THRESHOLDS]
            for e in range(3):
                m.d.sync += [
                    ea[e].eq(p_cmd[f"e{e}_dx"]),
                    eb[e].eq(p_cmd[f"e{e}_dy"]),
                    grows[e].eq(p_grows[e]),
                ]

        # ---- attribute iterators, one clock behind the walker: they apply the move the
        # walker made in the previous clock (registered), so the wide attribute datapath
        # never sees the walker's decision logic. P holds the value at the pixel the walker
        # was at one clock ago, i.e. the pixel of the fragment in the emit register.
        e_valid = Signal()  # emit register: the walker's pixel of one clock ago
        e_x = Signal(pb)
        e_y = Signal(pb)
        with m.If(en):
            m.d.sync += [e_valid.eq(active & d_inside), e_x.eq(x), e_y.eq(y)]
        chans = []
        for g, grp in enumerate(groups):
            sfx = "" if g == 0 else f"_g{g}"
            ctl = grp_ctl[g]
            c = n_walk + g  # the group's copy of the decision registers and selects
            op_row = Signal(name=f"op_row{sfx}")
            op_from_row = Signal(name=f"op_from_row{sfx}")  # a row move or a load: from P_row
            op_any = Signal(name=f"op_any{sfx}")  # any move
            # the walker took a command in the last clock (whatever the enable is now): the
            # iterators load its start values and steps then, from a flip-flop, not from the
            # take (a decision) fanning out to every channel's clock enables
            take_q = Signal(name=f"take_q{sfx}")
            if g == 0:
                g_take, g_next_row, g_move = take, next_row, move[0]
            else:  # the group's own copies (equal values, distinct cells)
                g_take = ctl.p_valid & ctl.en & sel_load[c]
                g_next_row, g_move = ctl.en & sel_row[c], move[c]
            m.d.sync += take_q.eq(g_take)
            with m.If(ctl.en):
                # op_from_row is its own register (not op_row | op_load): the base select
                # of every channel's adder is then a flip-flop, no LUT before the fan-out
                m.d.sync += [
                    op_row.eq(g_next_row),
                    op_from_row.eq(g_next_row | g_take),
                    op_any.eq(g_move),
                ]
            for a in grp:
                w = a.fmt.width
                p = Signal(signed(w), name=f"{a.name}_p")
                prow = Signal(signed(w), name=f"{a.name}_row")
                dx = Signal(signed(w), name=f"{a.name}_dx")
                dy = Signal(signed(w), name=f"{a.name}_dy")
                chans.append((a, p))
                # one adder per channel: base + increment, both registers. The increment of the
                # walker's move is registered with the move (its own copy of the selects, so the
                # walker's decision loop does not drive it); in the clock after a take the steps
                # come from the buffer, the step registers loading only then.
                inc = Signal(signed(w), name=f"{a.name}_inc")
                dx_now = Mux(take_q, p_cmd[f"{a.name}_dx"], dx)
                dy_now = Mux(take_q, p_cmd[f"{a.name}_dy"], dy)
                steps_inc = [(sel_step[c][k], (dx_now << k)[:w]) for k in range(nk)]
                with m.If(ctl.en):
                    m.d.sync += inc.eq(pick(steps_inc + [(sel_row[c], dy_now)]))
                total = Signal(signed(w), name=f"{a.name}_sum")
                m.d.comb += total.eq(Mux(op_from_row, prow, p) + inc)
                with m.If(ctl.en & op_any):
                    m.d.sync += p.eq(total)
                with m.If(ctl.en):
                    with m.If(op_row):
                        m.d.sync += prow.eq(total)
                # a command's start values go from the buffer (which refills only at the end of
                # this clock) to the row and step registers in the clock after the take, and
                # to P if the iterators' load move applies in that clock (this wins over its
                # sum). If the enable is low then, P still belongs to the fragment waiting in
                # the emit register; the load move applies later and takes P = P_row.
                with m.If(take_q):
                    m.d.sync += [
                        prow.eq(p_cmd[a.name]),
                        dx.eq(p_cmd[f"{a.name}_dx"]),
                        dy.eq(p_cmd[f"{a.name}_dy"]),
                    ]
                    with m.If(ctl.en):
                        m.d.sync += p.eq(p_cmd[a.name])

        # ---- output register: round and clamp the iterated values of the emitted pixel,
        # with a skid register behind it: a fragment that arrives while the output is held
        # waits there, and the block stalls (en) from the next clock until it has left.
        # frag.ready only steers the output and skid registers.
        result = Signal(fragment_layout(fmt))
        m.d.comb += [result.x.eq(e_x), result.y.eq(e_y)]
        for a, p in chans:
            if a.out_bits is None:
                m.d.comb += result[a.name].eq(p)
                continue
            f = a.fmt.frac_bits
            half = (1 << (f - 1)) if f else 0
            top = (1 << a.out_bits) - 1
            # round(P) = (P + half) >> f, clamped to 0 .. top. The clamp compares P itself
            # with constants, beside the rounding add rather than after it (one carry chain
            # deep): round(P) < 0 <=> P < -half, round(P) > top <=> P >= (top+1) 2**f - half
            rounded = Signal(a.out_bits, name=f"{a.name}_round")
            m.d.comb += rounded.eq(((p + half) >> f)[: a.out_bits])
            below = p < -half
            above = p >= ((top + 1) << f) - half
            m.d.comb += result[a.name].eq(Mux(below, 0, Mux(above, top, rounded)))
        skid = Signal(fragment_layout(fmt))
        out = self.frag
        # the output and skid registers of group g's channels load under group g's copy of
        # skid_valid (group 0: x, y and its channels, with the original and out.valid)
        own_frag = {g: [a.name for a in groups[g]] for g in range(1, len(groups))}
        taken = {n for names in own_frag.values() for n in names}
        own_frag[0] = [n for n, _s, _w in fmt.fragment_fields() if n not in taken]
        for g in range(len(groups)):
            sv = grp_ctl[g].skid_valid
            names = own_frag[g]
            with m.If(sv):
                with m.If(out.ready):
                    m.d.sync += [out.payload[n].eq(skid[n]) for n in names]
                    m.d.sync += sv.eq(0)
            with m.Elif(~out.valid | out.ready):
                m.d.sync += [out.payload[n].eq(result[n]) for n in names]
                if g == 0:
                    m.d.sync += out.valid.eq(e_valid)
            with m.Else():
                m.d.sync += [skid[n].eq(result[n]) for n in names]
                m.d.sync += sv.eq(e_valid)

        # idle: nothing buffered, walked or offered (registers only)
        m.d.comb += self.idle.eq(
            ~a_valid & ~p_valid & ~active & ~e_valid & ~self.frag.valid & ~skid_valid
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
