"""MemoryArbiter's input slices: each client channel's ``ready`` is a flip-flop (no
client's valid, in the same clock, changes any client's ready), background clients
yield to the others, and the ordering contract holds across clients under contention
(a slow memory holding writes in the slices while other clients' reads arrive)."""

from __future__ import annotations

import random

import pytest
from amaranth.sim import Simulator
from test_memsys_arbiter import _check, _run

from hdl.memsys import MemoryArbiter
from model.errors import ConfigError
from sim.memory import MemoryConfig, MemoryModel

CLIENTS = ("depth", "color", "tex")


def test_ready_does_not_depend_on_any_valid():
    """Random valids and payloads every clock; in each clock, flipping any one client's
    valid (read or write) leaves every client's readies unchanged."""
    rng = random.Random(5)
    dut = MemoryArbiter(CLIENTS, addr_width=8, data_width=32, max_outstanding=4)
    mem = MemoryModel(dut.ext, 256, MemoryConfig(latency=(1, 5), stall_prob=0.3, seed=2))
    sim = Simulator(dut)
    sim.add_clock(1e-8)
    reqs = [getattr(getattr(dut, c), k) for c in CLIENTS for k in ("read_req", "write_req")]
    checked = {"flips": 0}

    async def bench(ctx):
        for c in CLIENTS:
            ctx.set(getattr(dut, c).read_resp.ready, 1)
        for _ in range(400):
            for r in reqs:
                ctx.set(r.valid, rng.random() < 0.7)
                ctx.set(r.payload.as_value(), rng.getrandbits(len(r.payload.as_value())))
            readies = [ctx.get(r.ready) for r in reqs]
            for r in reqs:
                v = ctx.get(r.valid)
                ctx.set(r.valid, not v)
                assert [ctx.get(q.ready) for q in reqs] == readies
                ctx.set(r.valid, v)
                checked["flips"] += 1
            await ctx.tick()

    sim.add_testbench(bench)
    sim.add_testbench(mem.process, background=True)
    sim.run()
    assert checked["flips"] == 400 * len(reqs)


@pytest.mark.parametrize("seed", [11, 12, 13])
def test_ordering_with_writes_held_in_slices(seed):
    """A memory that stalls half the clocks: writes wait in the slices while other
    clients' reads of the same four words arrive; every read returns the writes accepted
    before it, none accepted after, and the writes land in acceptance order."""

    def factory(port, init):
        cfg = MemoryConfig(latency=(1, 6), words_per_clock=1.0, stall_prob=0.5, seed=seed)
        return MemoryModel(port, 64, cfg, init=init)

    _check(*_run(factory, seed, n_ops=70, valid_prob=0.9, ready_prob=0.8, words=4))


@pytest.mark.parametrize("seed", [21, 22])
def test_background_client_ordering(seed):
    """The same with one client in the background (it yields to the others' requests):
    nothing lost, duplicated or reordered, the contract across all three."""

    def factory(port, init):
        cfg = MemoryConfig(latency=(1, 6), words_per_clock=1.5, stall_prob=0.2, seed=seed)
        return MemoryModel(port, 64, cfg, init=init)

    _check(*_run(factory, seed, n_ops=60, words=4, background=("tex",)))


def test_background_client_yields():
    """A foreground client writing one word a clock keeps the write channel to itself:
    the background client's writes are accepted only once the foreground stream ends."""
    dut = MemoryArbiter(("fg", "bg"), addr_width=8, data_width=32, background=("bg",))
    mem = MemoryModel(dut.ext, 256, MemoryConfig(latency=2, words_per_clock=2.0))
    sim = Simulator(dut)
    sim.add_clock(1e-8)
    accepted = {"fg": [], "bg": []}

    async def bench(ctx):
        fg, bg = dut.fg.write_req, dut.bg.write_req
        ctx.set(bg.valid, 1)
        ctx.set(bg.payload.as_value(), 200 | (0xB0 << 8) | (0xF << 40))
        n_fg = 0
        for cyc in range(60):
            ctx.set(fg.valid, n_fg < 30)
            ctx.set(fg.payload.as_value(), n_fg | (n_fg << 8) | (0xF << 40))
            fv, fr, bv, br = (
                ctx.get(fg.valid),
                ctx.get(fg.ready),
                ctx.get(bg.valid),
                ctx.get(bg.ready),
            )
            await ctx.tick()
            if fv and fr:
                accepted["fg"].append(cyc)
                n_fg += 1
            if bv and br:
                accepted["bg"].append(cyc)
                ctx.set(bg.valid, 0)
        while not ctx.get(dut.idle):
            await ctx.tick()

    sim.add_testbench(bench)
    sim.add_testbench(mem.process, background=True)
    sim.run()
    fg_cycles = accepted["fg"]
    assert len(accepted["bg"]) == 1
    # the background write may share the first edge (both slices empty: the two writes of
    # that edge then cost the stream one clock) or it follows the stream
    first = accepted["bg"][0] <= fg_cycles[0]
    assert first or accepted["bg"][0] > fg_cycles[-1]
    assert len(fg_cycles) == 30 and fg_cycles[-1] - fg_cycles[0] == 29 + first
    assert int(mem.store[200]) == 0xB0
    assert [int(mem.store[k]) for k in range(30)] == list(range(30))


def test_background_must_name_clients():
    with pytest.raises(ConfigError, match="background"):
        MemoryArbiter(("a", "b"), background=("c",))


@pytest.mark.parametrize("seed", [31, 32])
def test_reads_wait_for_writes_queued_in_slices(seed):
    """Every client offers a write each clock and a read now and then, on four words:
    the write channel falls behind (three writes offered a clock, one taken), so writes
    queue in the slices while later reads of the same words find the read channel free;
    each read must wait for them."""

    def factory(port, init):
        cfg = MemoryConfig(latency=(1, 3), words_per_clock=2.0, seed=seed)
        return MemoryModel(port, 64, cfg, init=init)

    run = _run(
        factory, seed, n_ops=80, valid_prob=1.0, ready_prob=1.0, words=4, read_valid_prob=0.3
    )
    _check(*run)
