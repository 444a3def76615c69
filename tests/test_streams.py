"""The shared pysim stream harness and the shared pipeline control, on a toy block."""

import numpy as np
import pytest
from amaranth.hdl import Module, Signal, signed
from amaranth.lib import data, stream, wiring
from amaranth.lib.wiring import In, Out
from amaranth.sim import Simulator

from hdl.pipe import PipeCtrl, SkidBuffer, delay
from sim.streams import StreamTimeout, pack, run_streams, unpack

Item = data.StructLayout({"a": 8, "b": signed(9)})
Sum = data.StructLayout({"s": signed(11), "a": 8})


class AddPipe(wiring.Component):
    """Toy 3-stage pipeline: s = a + b + b (signed), a passed along."""

    def __init__(self, drop_every=0):
        self.drop_every = drop_every
        super().__init__({"i": In(stream.Signature(Item)), "o": Out(stream.Signature(Sum))})

    def elaborate(self, platform):
        m = Module()
        ctl = PipeCtrl(m, self.i, self.o, depth=3)
        s1 = Signal(signed(10))
        s2 = Signal(signed(11))
        s3 = Signal(signed(11))
        with m.If(ctl.en):
            m.d.sync += [s1.eq(self.i.payload.a + self.i.payload.b), s2.eq(s1 + 0), s3.eq(s2)]
        b2 = delay(m, ctl, self.i.payload.b, 3, "b")
        a3 = delay(m, ctl, self.i.payload.a, 3, "a")
        m.d.comb += [self.o.payload.s.eq(s3 + b2), self.o.payload.a.eq(a3)]
        if self.drop_every:
            # a deliberately broken variant: loses an item now and then
            cnt = Signal(8)
            with m.If(self.o.valid & self.o.ready):
                m.d.sync += cnt.eq(cnt + 1)
            with m.If((cnt == self.drop_every) & ctl.en):
                m.d.sync += ctl.valid[0].eq(0), cnt.eq(cnt + 1)
        return m


def test_pack_unpack_roundtrip():
    rng = np.random.default_rng(1)
    a = rng.integers(0, 256, 100)
    b = rng.integers(-256, 256, 100)
    f = unpack(Item, pack(Item, {"a": a, "b": b}))
    assert np.array_equal(f["a"], a) and np.array_equal(f["b"], b)


def test_pack_rejects_out_of_range():
    with pytest.raises(ValueError, match="'b' value 300"):
        pack(Item, {"a": [0], "b": [300]})


@pytest.mark.parametrize("valid_prob,ready_prob", [(1.0, 1.0), (0.5, 0.7), (0.9, 0.3)])
def test_pipeline_under_gaps_and_backpressure(valid_prob, ready_prob):
    rng = np.random.default_rng(2)
    a = rng.integers(0, 256, 300)
    b = rng.integers(-256, 256, 300)
    run = run_streams(
        AddPipe(),
        {"i": pack(Item, {"a": a, "b": b})},
        {"o": 300},
        seed=3,
        valid_prob=valid_prob,
        ready_prob=ready_prob,
    )
    got = unpack(Sum, run.outputs["o"])
    assert np.array_equal(got["s"], a + 2 * b)
    assert np.array_equal(got["a"], a)


def test_full_throughput_without_gaps():
    run = run_streams(AddPipe(), {"i": pack(Item, {"a": range(200), "b": [1] * 200})}, {"o": 200})
    oc = run.out_cycles["o"]
    assert oc[-1] - oc[0] == 199  # one item per clock once the pipeline is full


def test_lost_items_are_caught():
    with pytest.raises(StreamTimeout, match="of 100 items"):
        run_streams(
            AddPipe(drop_every=7),
            {"i": pack(Item, {"a": range(100), "b": [0] * 100})},
            {"o": 100},
            max_cycles=2000,
        )


class NeverReady(wiring.Component):
    """A broken block that never accepts input."""

    def __init__(self):
        super().__init__({"i": In(stream.Signature(Item)), "o": Out(stream.Signature(Sum))})

    def elaborate(self, platform):
        m = Module()
        dummy = Signal()
        m.d.sync += dummy.eq(~dummy)
        return m


def test_stalled_input_fails_instead_of_hanging():
    with pytest.raises(StreamTimeout, match="0 of 5 items"):
        run_streams(
            NeverReady(), {"i": pack(Item, {"a": range(5), "b": [0] * 5})}, {"o": 5}, max_cycles=300
        )


@pytest.mark.parametrize("valid_prob, ready_prob", [(1.0, 1.0), (0.5, 0.6), (0.9, 0.3)])
def test_skid_buffer_keeps_every_item_in_order(valid_prob, ready_prob):
    """SkidBuffer: nothing lost, duplicated or reordered under gaps and backpressure."""
    layout = data.StructLayout({"a": 7, "b": signed(9)})
    rng = np.random.default_rng(5)
    items = pack(layout, {"a": rng.integers(0, 128, 300), "b": rng.integers(-256, 256, 300)})
    run = run_streams(
        SkidBuffer(layout),
        {"i": items},
        {"o": len(items)},
        seed=3,
        valid_prob=valid_prob,
        ready_prob=ready_prob,
    )
    assert run.outputs["o"] == items
    if valid_prob == ready_prob == 1.0:  # latency 0, one item a clock
        assert run.out_cycles["o"] == run.in_cycles["i"]


def test_skid_buffer_ready_waits_one_clock_for_the_consumer():
    """A refused item is held and ``i.ready`` drops on the next clock, not in the same one:
    the producer never sees the consumer's ``ready`` combinationally."""
    dut = SkidBuffer(8)
    seen = []

    async def bench(ctx):
        ctx.set(dut.i.valid, 1)
        item = 0
        for o_ready in [1, 0, 0, 1, 1, 1]:
            ctx.set(dut.i.payload, item)
            ctx.set(dut.o.ready, o_ready)
            seen.append((ctx.get(dut.i.ready), ctx.get(dut.o.payload)))
            item += ctx.get(dut.i.ready)  # the producer moves on when its item is taken
            await ctx.tick()

    sim = Simulator(dut)
    sim.add_clock(1e-8)
    sim.add_testbench(bench)
    sim.run()
    # clock 1 refuses item 1, which is taken in (ready 1) and held: ready 0 until it left
    assert seen == [(1, 0), (1, 1), (0, 1), (0, 1), (1, 2), (1, 3)]
