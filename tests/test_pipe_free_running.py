"""hdl.pipe.FreeRunningPipe and CreditQueue: a pipeline without a clock enable and its
credit-counted output queue. Under random valid gaps and ready backpressure nothing is
lost, duplicated or reordered (dropped items free their credit); ``i.ready`` is a
register (it does not follow ``o.ready`` within a clock); exactly ``capacity`` items enter
while the output is blocked; the texture-coordinate unit's ``i.ready`` is that register."""

from __future__ import annotations

import random

import pytest
from amaranth.hdl import Module, Signal
from amaranth.lib import stream, wiring
from amaranth.lib.wiring import In, Out
from amaranth.sim import Simulator

from hdl.pipe import CreditQueue, FreeRunningPipe
from sim.streams import run_streams


class _Affine(wiring.Component):
    """x -> 3x + 1 (mod 2**16) over ``depth`` free-running stages; the 1 is added in the
    first stage, the rest rides through plain registers on ``ctl.en``."""

    def __init__(self, depth):
        self.depth = depth
        super().__init__({"i": In(stream.Signature(16)), "o": Out(stream.Signature(16))})

    def elaborate(self, platform):
        m = Module()
        ctl = FreeRunningPipe(m, self.i, self.o, depth=self.depth, name="affine")
        self.capacity = ctl.capacity
        cur = Signal(16, name="s1")
        with m.If(ctl.en):
            m.d.sync += cur.eq(self.i.payload * 3 + 1)
        for k in range(1, self.depth):
            nxt = Signal(16, name=f"s{k + 1}")
            with m.If(ctl.en):
                m.d.sync += nxt.eq(cur)
            cur = nxt
        m.d.comb += ctl.result.eq(cur)
        return m


class _DropOdd(wiring.Component):
    """Items pass ``depth`` stages; odd ones leave the pipeline at stage 2 (``drop``), as a
    trilinear lookup's first level does in the texture unit."""

    def __init__(self, depth):
        self.depth = depth
        super().__init__({"i": In(stream.Signature(16)), "o": Out(stream.Signature(16))})

    def elaborate(self, platform):
        m = Module()
        vals = [Signal(16, name=f"v{k}") for k in range(self.depth)]
        valid = [Signal(name=f"ok{k}") for k in range(self.depth)]
        start = Signal()
        queue = CreditQueue(
            m, self.o, vals[-1], valid[-1], start, stages=self.depth, drop=valid[1] & vals[1][0]
        )
        m.d.comb += [self.i.ready.eq(queue.ready), start.eq(self.i.valid & queue.ready)]
        m.d.sync += [vals[0].eq(self.i.payload), valid[0].eq(start)]
        for k in range(1, self.depth):
            m.d.sync += vals[k].eq(vals[k - 1])
            m.d.sync += valid[k].eq(valid[k - 1] & ~(vals[k - 1][0] if k == 2 else 0))
        return m


@pytest.mark.parametrize("depth, seed", [(1, 1), (5, 2), (13, 3)])
def test_free_running_pipe_under_gaps_and_backpressure(depth, seed):
    rng = random.Random(seed)
    xs = [rng.randrange(1 << 16) for _ in range(300)]
    run = run_streams(
        _Affine(depth), {"i": xs}, {"o": len(xs)}, seed=seed, valid_prob=0.7, ready_prob=0.4
    )
    assert run.outputs["o"] == [(3 * x + 1) % (1 << 16) for x in xs]


def test_full_rate_and_latency():
    xs = list(range(100))
    run = run_streams(_Affine(6), {"i": xs}, {"o": 100})
    oc, ic = run.out_cycles["o"], run.in_cycles["i"]
    assert oc[-1] - oc[0] == 99  # one item per clock
    assert oc[0] - ic[0] == 6 + CreditQueue.LATENCY


@pytest.mark.parametrize("seed", [4, 5])
def test_dropped_items_free_their_credit(seed):
    rng = random.Random(seed)
    xs = [rng.randrange(1 << 16) for _ in range(400)]
    kept = [x for x in xs if x % 2 == 0]
    run = run_streams(
        _DropOdd(7), {"i": xs}, {"o": len(kept)}, seed=seed, valid_prob=0.8, ready_prob=0.3
    )
    assert run.outputs["o"] == kept


def test_ready_is_a_register_and_capacity_holds():
    dut = _Affine(9)
    seen = {"taken": 0}

    async def bench(ctx):
        ctx.set(dut.i.valid, 1)
        for n in range(80):  # output blocked: the queue fills, then i.ready falls
            ctx.set(dut.i.payload, n)
            ready = ctx.get(dut.i.ready)
            ctx.set(dut.o.ready, 1)
            assert ctx.get(dut.i.ready) == ready  # no path from o.ready to i.ready
            ctx.set(dut.o.ready, 0)
            seen["taken"] += ready
            await ctx.tick()

    sim = Simulator(dut)
    sim.add_clock(1e-8)
    sim.add_testbench(bench)
    sim.run()
    assert dut.capacity == CreditQueue.depth_for(9) == 16
    assert seen["taken"] == dut.capacity


def test_texcoord_ready_does_not_follow_o_ready():
    from hdl.texcoord import TexCoordUnit

    dut = TexCoordUnit(1)
    flips = {"n": 0}

    async def bench(ctx):
        ctx.set(dut.i.valid, 1)
        for _ in range(60):
            ready = ctx.get(dut.i.ready)
            for o_ready in (1, 0):
                ctx.set(dut.o.ready, o_ready)
                assert ctx.get(dut.i.ready) == ready
            flips["n"] += 1
            await ctx.tick()

    sim = Simulator(dut)
    sim.add_clock(1e-8)
    sim.add_testbench(bench)
    sim.run()
    assert flips["n"] == 60


def test_depth_is_checked():
    m = Module()
    m._MustUse__silence = True  # a module only built to be refused
    with pytest.raises(ValueError, match="depth must be at least 1"):
        FreeRunningPipe(m, None, None, depth=0)
