"""MemoryArbiter's counters after the synthesis change that registers each counted event
(the counters' clock enables were the arbiter's critical path): every counter is exact,
wait cycles included, on the first clock ``idle`` is high, and equal to the counts a
monitor takes at the ports (random gaps, ready backpressure and memory latency)."""

from __future__ import annotations

import random

import numpy as np
from amaranth.sim import Simulator

from hdl.memsys import CLIENT_COUNTERS, MemoryArbiter
from sim.memory import MemoryConfig, MemoryModel
from sim.streams import gap_feeder, random_drain

CLIENTS = ("depth", "color", "tex")
WORDS = 32


def _write_word(r: random.Random) -> int:
    """A write request payload: addr (8 bits), data (32), mask (4, any bytes)."""
    return r.randrange(WORDS) | (r.getrandbits(32) << 8) | (r.randrange(16) << 40)


def test_counters_exact_when_idle_rises():
    rng = random.Random(11)
    dut = MemoryArbiter(CLIENTS, addr_width=8, data_width=32, max_outstanding=4)
    cfg = MemoryConfig(latency=(1, 6), words_per_clock=1.0, stall_prob=0.2, seed=3)
    init = np.array([rng.getrandbits(32) for _ in range(WORDS)], dtype=np.uint64)
    mem = MemoryModel(dut.ext, WORDS, cfg, init=init)
    sim = Simulator(dut)
    sim.add_clock(1e-8)
    n_ops = 25
    seen = {c: dict.fromkeys(CLIENT_COUNTERS, 0) for c in CLIENTS}
    result = {}

    async def monitor(ctx):
        probes = []
        for c in CLIENTS:
            p = getattr(dut, c)
            probes += [p.read_req.valid, p.read_req.ready, p.write_req.valid]
            probes += [p.write_req.ready, p.write_req.payload.mask]
        while True:
            vals = (await ctx.tick().sample(*probes))[-len(probes) :]
            for k, c in enumerate(CLIENTS):
                rv, rr, wv, wr, mask = vals[5 * k : 5 * k + 5]
                s = seen[c]
                s["reads"] += int(bool(rv and rr))
                s["read_wait_cycles"] += int(bool(rv and not rr))
                s["writes"] += int(bool(wv and wr))
                s["write_wait_cycles"] += int(bool(wv and not wr))
                s["bytes_written"] += bin(int(mask)).count("1") if wv and wr else 0

    for c in CLIENTS:
        p = getattr(dut, c)
        r = random.Random(rng.random())
        sim.add_testbench(gap_feeder(p.read_req, [r] * n_ops, lambda r: r.randrange(WORDS), r))
        w = random.Random(rng.random())
        sim.add_testbench(gap_feeder(p.write_req, [w] * n_ops, _write_word, w))
        sim.add_testbench(random_drain(p.read_resp, n_ops, random.Random(rng.random())))
    sim.add_testbench(monitor, background=True)
    sim.add_testbench(mem.process, background=True)

    async def finish(ctx):
        for _ in range(20000):
            await ctx.tick()
            if all(seen[c]["reads"] == seen[c]["writes"] == n_ops for c in CLIENTS):
                break
        # the first clock the arbiter says idle: every counter already final
        while not ctx.get(dut.idle):
            await ctx.tick()
        result["at_idle"] = {
            c: {k: ctx.get(getattr(dut, f"{c}_{k}")) for k in CLIENT_COUNTERS} for c in CLIENTS
        }

    sim.add_testbench(finish)
    sim.run()
    assert result["at_idle"] == seen
    assert sum(seen[c]["read_wait_cycles"] + seen[c]["write_wait_cycles"] for c in CLIENTS) > 20
