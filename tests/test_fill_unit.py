"""FillUnit alone: every run's words written in order, each once, with random command
gaps and random ready backpressure on the write port; empty runs skipped; ``busy`` high
from the command until its last write is accepted."""

from __future__ import annotations

import random

from amaranth.sim import Simulator

from hdl.fill import FILL_RUNS, FillUnit


def test_fill_runs_in_order_under_backpressure():
    rng = random.Random(7)
    dut = FillUnit(addr_bits=12)
    cmds = []
    for _ in range(25):
        runs = []
        for _ in range(FILL_RUNS):
            words = rng.choice([0, 1, 2, 3, rng.randrange(1, 20)])
            runs.append((rng.randrange(4000), words, rng.getrandbits(32)))
        cmds.append(runs)
    expected = [(b + i, v) for runs in cmds for b, w, v in runs for i in range(w)]
    got = []
    state = {"done": False}

    async def feeder(ctx):
        for runs in cmds:
            while rng.random() < 0.4:
                await ctx.tick()
            for k, (b, w, v) in enumerate(runs):
                ctx.set(dut.cmd.payload[f"base{k}"], b)
                ctx.set(dut.cmd.payload[f"words{k}"], w)
                ctx.set(dut.cmd.payload[f"value{k}"], v)
            ctx.set(dut.cmd.valid, 1)
            await ctx.tick().until(dut.cmd.ready)
            ctx.set(dut.cmd.valid, 0)
        while ctx.get(dut.busy):
            await ctx.tick()
        state["done"] = True

    async def drain(ctx):
        wr = dut.mem.write_req
        while not state["done"]:
            ctx.set(wr.ready, rng.random() < 0.6)
            valid, ready, busy = ctx.get(wr.valid), ctx.get(wr.ready), ctx.get(dut.busy)
            assert not valid or busy
            if valid and ready:
                assert ctx.get(wr.payload.mask) == 0b1111
                got.append((ctx.get(wr.payload.addr), ctx.get(wr.payload.data)))
            await ctx.tick()

    sim = Simulator(dut)
    sim.add_clock(1e-8)
    sim.add_testbench(feeder)
    sim.add_testbench(drain)
    sim.run()
    assert got == [(a % 4096, v) for a, v in expected]
