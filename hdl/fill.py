"""The fill unit: the top's clears (a pass's depth and colour buffers) as runs of whole words.

The period's drivers cleared with a rectangle fill; this block writes the words directly
through its own memory client (Z16 far is two pixels a word), so a clear does not send
every pixel through the fragment path. Used by :class:`hdl.top.AcceleratorTop` (command
op 3); its model is the fill step of ``sim/scene_driver.py run_fixed_scene``.
"""

from __future__ import annotations

from amaranth.hdl import Cat, Module, Signal
from amaranth.lib import data, stream, wiring
from amaranth.lib.wiring import In, Out

from .memport import MemPortSignature
from .pixel import WORD_BITS

#: runs of one fill command (a pass's clear: the depth buffer and the colour buffer)
FILL_RUNS = 2


def fill_command_layout(addr_bits: int = 24) -> data.StructLayout:
    """A fill: :data:`FILL_RUNS` runs in order, run ``k``: ``words<k>`` 32-bit words of
    ``value<k>`` from word address ``base<k>`` (byte mask 0b1111); ``words`` 0 writes
    nothing. ``ahead`` (1 bit): the fill is for buffers of a later pass (the driver's
    promise: no draw before the next accumulation command uses them), so it runs beside
    the draws; the next accumulation command waits for it."""
    fields = {}
    for k in range(FILL_RUNS):
        fields.update({f"base{k}": addr_bits, f"words{k}": addr_bits, f"value{k}": 32})
    fields["ahead"] = 1
    return data.StructLayout(fields)


class FillUnit(wiring.Component):
    """Writes runs of words of one value each: the top's clears (Z16 far: two pixels a
    word; the background colour) without sending every pixel through the fragment path.

    Parameters: ``addr_bits`` (word address width). Ports: ``cmd``
    (``In(stream.Signature(fill_command_layout(addr_bits)))``: :data:`FILL_RUNS` runs,
    written in order; accepted when idle), ``mem`` (``Out(MemPortSignature(addr_bits,
    32))``: writes only, byte mask 0b1111), ``busy`` (``Out(1)``: a fill has writes not yet
    accepted by the memory port). Throughput: one word a clock while the memory takes it
    (no gap between runs); latency: the first write is offered the clock after the
    command is accepted.
    """

    def __init__(self, addr_bits: int = 24):
        self.addr_bits = addr_bits
        super().__init__(
            {
                "cmd": In(stream.Signature(fill_command_layout(addr_bits))),
                "mem": Out(MemPortSignature(addr_bits, WORD_BITS)),
                "busy": Out(1),
            }
        )

    def elaborate(self, platform):
        m = Module()
        A = self.addr_bits
        R = FILL_RUNS
        # the runs still to do: run 0 is the current one, the rest shift down
        ptr = [Signal(A, name=f"ptr{k}") for k in range(R)]
        left = [Signal(A, name=f"left{k}") for k in range(R)]  # words still to write
        value = [Signal(WORD_BITS, name=f"value{k}") for k in range(R)]
        # ``left == 0`` and ``left == 1`` of every run as registers of their own, updated
        # with the counts: the write's valid and the end-of-run decision (the clock
        # enables of every pointer and count) are then one or two LUTs behind registers
        # and the memory's ready, not behind 24-bit compares (the Gouraud top's critical
        # path on seed 2: left0 -> compares -> CE of left0, 8.54 ns, 6 levels)
        empty = [Signal(name=f"empty{k}", init=1) for k in range(R)]
        one = [Signal(name=f"one{k}") for k in range(R)]
        busy = Signal()
        wr = self.mem.write_req
        p = self.cmd.payload
        m.d.comb += [
            self.cmd.ready.eq(~busy),
            self.busy.eq(busy),
            wr.valid.eq(busy & ~empty[0]),
            wr.payload.addr.eq(ptr[0]),
            wr.payload.data.eq(value[0]),
            wr.payload.mask.eq(0b1111),
            self.mem.read_req.valid.eq(0),
            self.mem.read_resp.ready.eq(1),
        ]
        any_words = Cat(*[p[f"words{k}"] != 0 for k in range(R)]).any()
        later = ~Cat(*empty[1:]).all()
        with m.If(self.cmd.valid & ~busy):
            for k in range(R):
                words = p[f"words{k}"]
                m.d.sync += [
                    ptr[k].eq(p[f"base{k}"]),
                    left[k].eq(words),
                    value[k].eq(p[f"value{k}"]),
                    empty[k].eq(words == 0),
                    one[k].eq(words == 1),
                ]
            m.d.sync += busy.eq(any_words)
        with m.Elif(busy & ((wr.valid & wr.ready & one[0]) | empty[0])):
            # the current run ends (or is empty): the next one moves up
            for k in range(R - 1):
                m.d.sync += [ptr[k].eq(ptr[k + 1]), left[k].eq(left[k + 1])]
                m.d.sync += [value[k].eq(value[k + 1]), empty[k].eq(empty[k + 1])]
                m.d.sync += one[k].eq(one[k + 1])
            m.d.sync += [left[R - 1].eq(0), empty[R - 1].eq(1), one[R - 1].eq(0)]
            with m.If(~later):
                m.d.sync += busy.eq(0)
        with m.Elif(wr.valid & wr.ready):
            m.d.sync += [ptr[0].eq(ptr[0] + 1), left[0].eq(left[0] - 1)]
            m.d.sync += [empty[0].eq(one[0]), one[0].eq(left[0] == 2)]
        return m
