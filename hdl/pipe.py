"""Stream and pipeline helpers shared by every RTL block.

Every akcel block is a fixed-depth pipeline between an input and an output
``amaranth.lib.stream`` port. :class:`PipeCtrl` is the control every block uses: the
whole pipeline advances together when its last stage can hand its item on
(``en = ~o.valid | o.ready``); ``i.ready`` is that same enable, so the block takes one
item per clock when the consumer keeps up, holds everything when it does not, and
never loses, duplicates or reorders an item. ``o.valid`` comes from a register, so it
never depends on ``o.ready`` (the stream rule).

:class:`SkidBuffer` cuts a ``ready`` path between blocks: its ``i.ready`` is a register, so
a block's shared enable never waits on the blocks downstream of it; :class:`SkidRegister`
is the same register inside a block, on a dict of values. :func:`late_count` counts an
event one clock late (registered first) so a ``ready`` does not reach a counter's enables.
"""

from __future__ import annotations

from amaranth.hdl import Module, Mux, Signal
from amaranth.lib import data, stream, wiring
from amaranth.lib.wiring import In, Out


class PipeCtrl:
    """Valid bits and the shared enable of an N-stage, globally stalled pipeline.

    Create it inside ``elaborate()``::

        ctl = PipeCtrl(m, self.i, self.o, depth=3)
        with m.If(ctl.en):
            m.d.sync += stage1.eq(f(self.i.payload))   # stage k registers load on ctl.en
        m.d.comb += self.o.payload.eq(last_stage)

    ``ctl.valid[k]`` is the valid bit of stage ``k+1``; ``ctl.valid[-1]`` drives ``o.valid``.
    Latency is ``depth`` clocks; throughput one item per clock.
    """

    def __init__(self, m: Module, i_stream, o_stream, depth: int, name: str = "pipe"):
        if depth < 1:
            raise ValueError(f"pipeline depth must be at least 1, not {depth}")
        self.depth = depth
        self.en = Signal(name=f"{name}_en")
        self.valid = [Signal(name=f"{name}_valid{k + 1}") for k in range(depth)]
        m.d.comb += [
            self.en.eq(~o_stream.valid | o_stream.ready),
            i_stream.ready.eq(self.en),
            o_stream.valid.eq(self.valid[-1]),
        ]
        with m.If(self.en):
            m.d.sync += self.valid[0].eq(i_stream.valid)
            for k in range(1, depth):
                m.d.sync += self.valid[k].eq(self.valid[k - 1])


def delay(m: Module, ctl: PipeCtrl, value, stages: int, name: str):
    """Carry ``value`` down ``stages`` registers that advance on ``ctl.en``; return the last.

    Works for plain values and for ``data.View`` payload fields (the shape is kept).
    """
    shape = value.shape() if isinstance(value, data.View) else value.shape()
    cur = value
    for k in range(stages):
        reg = Signal(shape, name=f"{name}_d{k + 1}")
        with m.If(ctl.en):
            m.d.sync += reg.eq(cur)
        cur = reg
    return cur


def _pick(sel, a, b):
    """``Mux(sel, a, b)`` that keeps a ``data.View``'s layout."""
    if isinstance(a, data.View):
        return a.shape()(Mux(sel, a.as_value(), b.as_value()))
    return Mux(sel, a, b)


class SkidRegister:
    """A one-entry skid register (mux form) in front of a stage that decides late: the
    mechanism of :class:`SkidBuffer`, on a dict of values inside one module.

    Create it inside ``elaborate()`` with ``src`` (name -> value, the upstream output) and
    ``src_valid``. The upstream sees ``src_ready = ~held``, a register, so its shared enable
    (and the fan-out of its register loads) never waits for the consumer's decision. The
    consumer sees ``valid`` and ``cand`` (name -> the held value if there is one, else the
    upstream's), and drives ``take`` when it consumes the candidate. ``regs`` are the
    holding registers (a consumer may compare them, registers to registers). No latency
    is added: with nothing held, the upstream output is the candidate directly, and one
    item per clock still passes; nothing is lost, duplicated or reordered.
    """

    def __init__(self, m: Module, name: str, src: dict, src_valid):
        self.held = Signal(name=f"{name}_held")
        self.take = Signal(name=f"{name}_take")
        self.valid = Signal(name=f"{name}_cand_valid")
        self.regs = {k: Signal(v.shape(), name=f"{name}_skid_{k}") for k, v in src.items()}
        self.cand = {k: _pick(self.held, self.regs[k], v) for k, v in src.items()}
        self.src_ready = ~self.held
        m.d.comb += self.valid.eq(self.held | src_valid)
        with m.If(~self.held):  # load while empty: a value taken at once is simply unused
            m.d.sync += [self.regs[k].eq(v) for k, v in src.items()]
        m.d.sync += self.held.eq(self.valid & ~self.take)


class SkidBuffer(wiring.Component):
    """A one-entry skid register on a stream: ``i.ready`` is a flip-flop.

    Parameters: ``layout``, the payload's shape.

    Ports: ``i`` (``In(stream.Signature(layout))``), ``o`` (``Out(stream.Signature(layout))``),
    payloads unchanged.

    Latency 0 (an item that is not held passes through combinationally: ``o.valid`` and
    ``o.payload`` follow ``i``), throughput one item per clock. When ``o`` refuses an item
    the buffer holds it and lowers ``i.ready`` from the next clock until the held item has
    gone, so the producer stalls one clock later than it would on ``o.ready`` itself, and
    its enable (which may fan out to thousands of clock enables) depends on this register
    only, not on a chain of ``ready`` through the blocks downstream. Nothing is lost,
    duplicated or reordered; one item at most is held.
    """

    def __init__(self, layout):
        self.layout = layout
        super().__init__({"i": In(stream.Signature(layout)), "o": Out(stream.Signature(layout))})

    def elaborate(self, platform):
        m = Module()
        sk = SkidRegister(m, "held", {"item": self.i.payload}, self.i.valid)
        m.d.comb += [
            self.i.ready.eq(sk.src_ready),
            self.o.valid.eq(sk.valid),
            self.o.payload.eq(sk.cand["item"]),
            sk.take.eq(self.o.ready),
        ]
        return m


def late_count(m: Module, cond, counter, *, name: str, exact: bool = False, amount=None):
    """Count into ``counter`` (a ``Signal``, wrapping) one clock late: ``cond`` (and
    ``amount``, the value to add, default 1) is registered first and added on the next
    edge, so the logic behind ``cond`` (often a stream's ``ready``) ends at one flip-flop
    instead of the clock enables of every counter bit.

    Returns ``(value, event)``: ``event`` is the registered ``cond`` (an addition still
    pending); ``value`` is ``counter + event * amount`` with ``exact`` (in every clock the
    count as if it were counted at once), else ``counter`` itself (one clock late: a
    count is final once ``event`` is low, which a block's ``idle`` can wait for)."""
    event = Signal(name=f"{name}_event")
    m.d.sync += event.eq(cond)
    if amount is None:
        step = 1
    else:
        step = Signal(amount.shape(), name=f"{name}_amount")
        m.d.sync += step.eq(amount)
    with m.If(event):
        m.d.sync += counter.eq(counter + step)
    if not exact:
        return counter, event
    return counter + Mux(event, step, 0), event
