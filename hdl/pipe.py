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
:class:`CreditQueue` is the output of a free-running pipeline (no clock enable at all): a
credit-counted block RAM queue that always has room for what the last stage delivers.
"""

from __future__ import annotations

from amaranth.hdl import Const, Module, Mux, Signal, Value
from amaranth.lib import data, stream, wiring
from amaranth.lib.wiring import In, Out

from .bram import BlockRAM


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


class FreeRunningPipe:
    """:class:`PipeCtrl`'s free-running form: the same ``en`` / ``valid`` interface for an
    N-stage pipeline whose stages load on every clock, and a :class:`CreditQueue` at the
    output, so the only clock enable left is the queue's own two-register read pipeline.

    Create it inside ``elaborate()`` in place of :class:`PipeCtrl`; drive :attr:`result`
    (``o``'s payload shape) from the last stage instead of ``o.payload``. ``en`` is a
    constant 1 (``with m.If(ctl.en)`` and ``delay()`` work unchanged and synthesize to no
    enable); ``i.ready`` is the queue's credit flag, a register. Latency ``depth`` +
    :attr:`CreditQueue.LATENCY` clocks, throughput one item per clock; the pipeline holds
    at most :attr:`capacity` items.
    """

    def __init__(self, m: Module, i_stream, o_stream, depth: int, name: str = "pipe"):
        if depth < 1:
            raise ValueError(f"pipeline depth must be at least 1, not {depth}")
        self.depth = depth
        self.en = Const(1, 1)
        self.valid = [Signal(name=f"{name}_valid{k + 1}") for k in range(depth)]
        #: the last stage's value (the block drives it; the queue carries it to ``o``)
        self.result = Signal(o_stream.payload.shape(), name=f"{name}_result")
        accept = Signal(name=f"{name}_accept")
        self.queue = CreditQueue(
            m, o_stream, self.result, self.valid[-1], accept, stages=depth, name=f"{name}_queue"
        )
        self.capacity = self.queue.depth
        m.d.comb += [
            i_stream.ready.eq(self.queue.ready),
            accept.eq(i_stream.valid & self.queue.ready),
        ]
        m.d.sync += self.valid[0].eq(accept)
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


class CreditQueue:
    """The output queue of a free-running pipeline, built inside ``elaborate()``.

    A pipeline whose stages load on every clock (no clock enable: a stalled pipeline's
    shared enable, ``~o.valid | o.ready``, reaches every register, DSP and block RAM of
    the pipeline, and on a large die that one net spans the unit's block RAM and DSP
    columns) delivers its results into this queue. The producer starts an item only when
    :attr:`ready` (a flip-flop) is high: at most :attr:`depth` items are in flight
    (started and not yet delivered on ``o`` nor dropped), so every item the last stage
    delivers finds room, whatever ``o.ready`` did meanwhile.

    Parameters: ``o`` (the stream the queue drives; its payload is ``result``'s shape),
    ``result`` (the last stage's value), ``result_valid`` (it holds an item), ``start``
    (an item enters the pipeline this clock: the producer's ``valid & ready``), ``drop``
    (an item started earlier leaves the pipeline without reaching the queue this clock;
    default none), ``stages`` (clocks from ``start`` to ``result_valid``).

    The queue is a :class:`hdl.bram.BlockRAM` (on ECP5 DP16KD blocks with their output
    register on: a block RAM read without it, 5.8 ns clock-to-out, was a critical path);
    its read register and output register form a two-stage stalled pipeline on
    ``~o.valid | o.ready``, the only enable left, and the output register drives
    ``o.payload``. Latency :attr:`LATENCY` clocks from ``result_valid`` to ``o.valid``;
    one item per clock; nothing lost, duplicated or reordered.
    """

    #: clocks from the pipeline's last stage to ``o``: the queue's write, its read
    #: register and its output register
    LATENCY = 3

    @staticmethod
    def depth_for(stages: int) -> int:
        """Entries for a ``stages``-deep pipeline: a power of two above the items in flight
        at full throughput (``stages + LATENCY``)."""
        need = stages + CreditQueue.LATENCY + 1
        return 1 << (need - 1).bit_length()

    def __init__(
        self,
        m: Module,
        o,
        result,
        result_valid,
        start,
        *,
        stages: int,
        drop=None,
        name: str = "queue",
    ):
        self.depth = n_queue = self.depth_for(stages)
        abits = n_queue.bit_length() - 1
        #: high while fewer than ``depth`` items are in flight (a register)
        self.ready = ready = Signal(init=1, name=f"{name}_ready")
        inflight = Signal(range(n_queue + 1), name=f"{name}_inflight")
        deliver = Signal(name=f"{name}_deliver")
        m.d.comb += deliver.eq(o.valid & o.ready)
        nxt = Signal(range(n_queue + 1), name=f"{name}_inflight_next")
        left = deliver if drop is None else deliver + drop
        m.d.comb += nxt.eq(inflight + start - left)
        m.d.sync += [inflight.eq(nxt), ready.eq(nxt < n_queue)]
        #: an item is in the pipeline, the queue or ``o`` (a compare of a register)
        self.busy = Signal(name=f"{name}_busy")
        m.d.comb += self.busy.eq(inflight != 0)
        # at most n_queue items in flight and the one being written is not yet in the
        # queue, so it never overflows, and a read (only of a written entry: wp != rp)
        # never hits the entry written on the same edge; pointers one bit wider than the
        # address tell a full queue from an empty one
        width = len(Value.cast(result))
        #: the BlockRAM (a submodule named ``name``)
        self.ram = queue = BlockRAM(width=width, depth=n_queue)
        m.submodules[name] = queue
        wp = Signal(abits + 1, name=f"{name}_wp")
        rp = Signal(abits + 1, name=f"{name}_rp")
        m.d.comb += [
            queue.w_addr.eq(wp[:abits]),
            queue.w_data.eq(result),
            queue.w_en.eq(result_valid),
        ]
        m.d.sync += wp.eq(wp + result_valid)
        queued = Signal(name=f"{name}_queued")
        read_valid = Signal(name=f"{name}_read_valid")  # the read register holds an entry
        take = Signal(name=f"{name}_take")
        port = queue.read[0]
        m.d.comb += [
            queued.eq(wp != rp),
            take.eq(~o.valid | o.ready),
            port.addr.eq(rp[:abits]),
            port.en.eq(take),
            o.payload.eq(port.data),
        ]
        with m.If(take):
            m.d.sync += [read_valid.eq(queued), o.valid.eq(read_valid), rp.eq(rp + queued)]
