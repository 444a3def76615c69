"""MemoryArbiter: every client's reads answered in order with the right data, writes
applied in acceptance order, counters exact, under random gaps, backpressure and memory
latency (sim.memory.MemoryModel with a random latency range and stalls, and BoardMemory
with row misses)."""

from __future__ import annotations

import random

import numpy as np
import pytest
from amaranth.sim import Simulator

from hdl.memsys import MemoryArbiter
from model.errors import ConfigError
from sim.board_memory import BoardMemory, BoardMemoryConfig, BoardMemoryError
from sim.memory import MemoryConfig, MemoryModel
from sim.streams import gap_feeder, random_drain

WORDS = 64
CLIENTS = ("depth", "color", "tex")


def _scripts(rng: random.Random, n_ops: int, words: int):
    """Per client: reads (addresses) and writes (addr, data, mask), in a shared small
    address range so that clients hit each other's words."""
    out = {}
    for c in CLIENTS:
        reads = [rng.randrange(words) for _ in range(n_ops)]
        writes = [
            (rng.randrange(words), rng.getrandbits(32), rng.choice([0xF, 0x3, 0xC, 0x7, 0x1]))
            for _ in range(n_ops)
        ]
        out[c] = (reads, writes)
    return out


def _run(
    mem_factory,
    seed: int,
    n_ops: int = 60,
    valid_prob=0.6,
    ready_prob=0.6,
    words=WORDS,
    background=(),
    read_valid_prob=None,
):
    rng = random.Random(seed)
    scripts = _scripts(rng, n_ops, words)
    dut = MemoryArbiter(
        CLIENTS, addr_width=8, data_width=32, max_outstanding=8, background=background
    )
    init = np.array([rng.getrandbits(32) for _ in range(WORDS)], dtype=np.uint64)
    mem = mem_factory(dut.ext, init)
    sim = Simulator(dut)
    sim.add_clock(1e-8)
    log = {
        "w": [],
        "wc": {c: [] for c in CLIENTS},
        "ext_w": [],
        "r": {c: [] for c in CLIENTS},
        "resp": {c: [] for c in CLIENTS},
    }
    state = {"cycle": 0}

    async def monitor(ctx):
        ports = [getattr(dut, c) for c in CLIENTS]
        probes = []
        for p in ports:
            probes += [p.read_req.valid, p.read_req.ready, p.read_req.payload.addr]
            probes += [p.write_req.valid, p.write_req.ready, p.write_req.payload.as_value()]
            probes += [p.read_resp.valid, p.read_resp.ready, p.read_resp.payload.data]
        ew = dut.ext.write_req
        probes += [ew.valid, ew.ready, ew.payload.as_value()]
        while True:
            vals = (await ctx.tick().sample(*probes))[-len(probes) :]
            cyc = state["cycle"]
            state["cycle"] += 1
            for k, c in enumerate(CLIENTS):
                rv, rr, ra, wv, wr, wp, sv, sr, sd = vals[9 * k : 9 * k + 9]
                if rv and rr:
                    log["r"][c].append((cyc, int(ra)))
                if wv and wr:
                    wp = int(wp)
                    log["w"].append((cyc, wp & 0xFF, (wp >> 8) & 0xFFFFFFFF, wp >> 40))
                    log["wc"][c].append((wp & 0xFF, (wp >> 8) & 0xFFFFFFFF, wp >> 40))
                if sv and sr:
                    log["resp"][c].append(int(sd))
            ev, er, ep = vals[-3:]
            if ev and er:
                ep = int(ep)
                log["ext_w"].append((ep & 0xFF, (ep >> 8) & 0xFFFFFFFF, ep >> 40))

    for c in CLIENTS:
        p = getattr(dut, c)
        reads, writes = scripts[c]
        r_reads, r_writes, r_resp = (random.Random(rng.random()) for _ in range(3))
        rv = valid_prob if read_valid_prob is None else read_valid_prob
        sim.add_testbench(gap_feeder(p.read_req, reads, lambda a: a, r_reads, rv))
        sim.add_testbench(
            gap_feeder(
                p.write_req,
                writes,
                lambda w: w[0] | (w[1] << 8) | (w[2] << 40),
                r_writes,
                valid_prob,
            )
        )
        sim.add_testbench(random_drain(p.read_resp, len(reads), r_resp, ready_prob))
    sim.add_testbench(monitor, background=True)
    sim.add_testbench(mem.process, background=True)

    async def finish(ctx):
        while True:
            await ctx.tick()
            done = all(len(log["resp"][c]) == n_ops for c in CLIENTS)
            if done and len(log["w"]) == n_ops * len(CLIENTS) and ctx.get(dut.idle):
                break
            assert state["cycle"] < 40000, "arbiter run did not finish"
        for _ in range(8):
            await ctx.tick()
        state["counters"] = {
            c: {k: ctx.get(getattr(dut, f"{c}_{k}")) for k in ("reads", "writes", "bytes_written")}
            for c in CLIENTS
        }

    sim.add_testbench(finish)
    sim.run()
    return scripts, init, mem, log, state


def _mask_bits(mask):
    return sum(0xFF << (8 * i) for i in range(4) if (mask >> i) & 1)


def _check(scripts, init, mem, log, state):
    # The writes as the memory received them, each matched to its acceptance edge: their
    # acceptance edges never decrease (writes accepted on one edge, by several clients,
    # may go in any order). A read returns the contents after every write accepted on
    # an earlier edge (the port contract), possibly with later writes applied too.
    accepted = {}
    for cyc, addr, data, mask in log["w"]:
        accepted.setdefault((addr, data, mask), []).append(cyc)
    w_cycles = []
    for w in log["ext_w"]:
        w_cycles.append(accepted[w].pop(0))
    assert len(w_cycles) == len(log["w"])
    assert w_cycles == sorted(w_cycles)
    for c in CLIENTS:
        assert log["wc"][c] == scripts[c][1]  # each client's writes in program order
    store = [int(v) for v in init]
    history = {a: [(-1, store[a])] for a in range(WORDS)}
    for cyc, (addr, data, mask) in zip(w_cycles, log["ext_w"]):
        keep = _mask_bits(mask)
        store[addr] = (store[addr] & ~keep) | (data & keep)
        history[addr].append((cyc, store[addr]))
    for c in CLIENTS:
        reads, writes = scripts[c]
        assert [a for _, a in log["r"][c]] == reads  # accepted in program order
        assert len(log["resp"][c]) == len(reads)
        for (cyc, addr), got in zip(log["r"][c], log["resp"][c]):
            # the word after every write accepted before the read, or after later ones
            # (the arbiter keeps reads behind older writes, not writes behind older reads)
            first = max(k for k, (t, _) in enumerate(history[addr]) if t < cyc)
            allowed = [v for _, v in history[addr][first:]]
            assert got in allowed, (c, cyc, addr, got, allowed[0])
        cnt = state["counters"][c]
        assert cnt["reads"] == len(reads)
        assert cnt["writes"] == len(writes)
        assert cnt["bytes_written"] == sum(bin(m).count("1") for _, _, m in writes)
    assert [int(v) for v in mem.store] == store  # final contents = writes in order


@pytest.mark.parametrize("seed", [1, 2])
def test_arbiter_random_latency(seed):
    def factory(port, init):
        cfg = MemoryConfig(latency=(1, 9), words_per_clock=1.5, stall_prob=0.1, seed=seed)
        return MemoryModel(port, WORDS, cfg, init=init)

    _check(*_run(factory, seed))


@pytest.mark.parametrize("seed", [4, 5])
def test_arbiter_read_after_write_hazards(seed):
    """Four hot words and a memory taking one request per clock: reads of a word just
    written are common; each must return the write accepted before it."""

    def factory(port, init):
        cfg = MemoryConfig(latency=(1, 4), words_per_clock=1.0, stall_prob=0.2, seed=seed)
        return MemoryModel(port, WORDS, cfg, init=init)

    _check(*_run(factory, seed, n_ops=80, valid_prob=0.8, ready_prob=0.9, words=4))


def test_arbiter_board_memory_rows():
    def factory(port, init):
        cfg = BoardMemoryConfig(latency=3, bytes_per_clock=6, banks=2, row_bytes=16)
        return BoardMemory(port, WORDS, cfg, init=init)

    scripts, init, mem, log, state = _run(factory, 7, valid_prob=0.9, ready_prob=0.9)
    _check(scripts, init, mem, log, state)
    c = mem.counters
    assert c["row_misses"] > 10 and c["row_hits"] > 10
    assert c["row_hits"] + c["row_misses"] == c["reads"] + c["writes"]
    assert c["row_busy_cycles"] > 0


def test_arbiter_full_rate_no_gaps():
    """With no gaps and a memory taking a read and a write per clock, the arbiter moves
    one read and one write per clock (3 clients x 60 of each in about 180 clocks)."""

    def factory(port, init):
        return MemoryModel(port, WORDS, MemoryConfig(latency=2, words_per_clock=2.0), init=init)

    scripts, init, mem, log, state = _run(factory, 3, valid_prob=1.0, ready_prob=1.0)
    _check(scripts, init, mem, log, state)
    w = [c for c, *_ in log["w"]]
    assert w[-1] - w[0] < 3 * 60 + 10


def test_arbiter_bad_config():
    with pytest.raises(ConfigError, match="max_outstanding"):
        MemoryArbiter(("a", "b"), max_outstanding=3)
    with pytest.raises(ConfigError, match="distinct"):
        MemoryArbiter(("a", "a"))
    with pytest.raises(BoardMemoryError, match="bytes_per_clock"):
        BoardMemoryConfig(bytes_per_clock=0)
