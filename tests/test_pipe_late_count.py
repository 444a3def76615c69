"""hdl.pipe.late_count: the registered-event counter the pixel engine and the memory
arbiter share. Exact: equal in every clock to counting at once; not exact: one clock
late, final once the event is low; ``amount`` adds a registered value."""

from __future__ import annotations

import random

from amaranth.hdl import Module, Signal
from amaranth.sim import Simulator

from hdl.pipe import late_count


def test_late_count_exact_and_late():
    m = Module()
    cond = Signal()
    amount = Signal(3)
    exact_c, late_c, sum_c = Signal(8), Signal(8), Signal(8)
    exact_v, _ = late_count(m, cond, exact_c, name="exact", exact=True)
    late_v, late_ev = late_count(m, cond, late_c, name="late")
    sum_v, _ = late_count(m, cond, sum_c, name="sum", exact=True, amount=amount)
    rng = random.Random(1)
    seen = {"n": 0, "sum": 0, "prev": 0}

    async def bench(ctx):
        for _ in range(600):  # wraps the 8-bit counters
            c, a = rng.random() < 0.6, rng.randrange(8)
            ctx.set(cond, c)
            ctx.set(amount, a)
            assert ctx.get(exact_v) % 256 == seen["n"] % 256
            assert ctx.get(sum_v) % 256 == seen["sum"] % 256  # wider: the caller truncates
            assert ctx.get(late_v) == seen["prev"] % 256
            assert ctx.get(late_ev) == (seen["n"] != seen["prev"])
            seen["prev"] = seen["n"]
            seen["n"] += c
            seen["sum"] += a if c else 0
            await ctx.tick()

    sim = Simulator(m)
    sim.add_clock(1e-8)
    sim.add_testbench(bench)
    sim.run()
