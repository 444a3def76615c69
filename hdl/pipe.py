"""Stream and pipeline helpers shared by every RTL block.

Every akcel block is a fixed-depth pipeline between an input and an output
``amaranth.lib.stream`` port. :class:`PipeCtrl` is the control every block uses: the
whole pipeline advances together when its last stage can hand its item on
(``en = ~o.valid | o.ready``); ``i.ready`` is that same enable, so the block takes one
item per clock when the consumer keeps up, holds everything when it does not, and
never loses, duplicates or reorders an item. ``o.valid`` comes from a register, so it
never depends on ``o.ready`` (the stream rule).

:class:`SkidBuffer` cuts a ``ready`` path between blocks: its ``i.ready`` is a register, so
a block's shared enable never waits on the blocks downstream of it.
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
        held = Signal()
        held_item = Signal(self.layout)
        m.d.comb += [
            self.i.ready.eq(~held),
            self.o.valid.eq(held | self.i.valid),
            self.o.payload.eq(Mux(held, held_item, self.i.payload)),
        ]
        with m.If(~held):  # load while empty: an item that passes at once is simply unused
            m.d.sync += held_item.eq(self.i.payload)
        m.d.sync += held.eq(self.o.valid & ~self.o.ready)
        return m
