"""The compiled (Verilator) engine against Amaranth's pysim, on toy stream blocks.

The engine promises the semantics of ``sim.streams.run_streams``: for the same seed the
same random valid gaps and ready backpressure, hence the same outputs, the same transfer
cycles and the same cycle count. These tests hold it to that, cycle for cycle.
"""

import random

import numpy as np
import pytest
from amaranth.hdl import Module, Mux, Signal
from amaranth.lib import data, stream, wiring
from amaranth.lib.wiring import In, Out
from test_streams import AddPipe, Item, Sum

from hdl.pipe import PipeCtrl, delay
from model.errors import AkcelError
from sim.compiled import compile_component, ready_bits, valid_gaps
from sim.streams import StreamTimeout, pack, run_streams, unpack

WideIn = data.StructLayout({"a": 70, "b": 80})
WideOut = data.StructLayout({"x": 80, "s": 81, "k": 12})
Tagged = data.StructLayout({"tag": 1, "v": 15})


class WideMix(wiring.Component):
    """Toy with >64-bit payloads, a config input and a status output (2 stages):
    x = b ^ a ^ k, s = a + b, k echoed; ``count`` counts the items sent."""

    def __init__(self):
        super().__init__(
            {
                "k": In(12),
                "i": In(stream.Signature(WideIn)),
                "o": Out(stream.Signature(WideOut)),
                "count": Out(16),
            }
        )

    def elaborate(self, platform):
        m = Module()
        ctl = PipeCtrl(m, self.i, self.o, depth=2)
        x = Signal(80)
        s = Signal(81)
        with m.If(ctl.en):
            m.d.sync += [
                x.eq(self.i.payload.b ^ self.i.payload.a ^ self.k),
                s.eq(self.i.payload.a + self.i.payload.b),
            ]
        m.d.comb += [
            self.o.payload.x.eq(delay(m, ctl, x, 1, "x")),
            self.o.payload.s.eq(delay(m, ctl, s, 1, "s")),
            self.o.payload.k.eq(self.k),
        ]
        with m.If(self.o.valid & self.o.ready):
            m.d.sync += self.count.eq(self.count + 1)
        return m


class Split(wiring.Component):
    """Toy with two outputs: items with tag 0 go to ``o0``, tag 1 to ``o1`` (one
    register per output; an item waits while its output is full)."""

    def __init__(self):
        super().__init__(
            {
                "i": In(stream.Signature(Tagged)),
                "o0": Out(stream.Signature(15)),
                "o1": Out(stream.Signature(15)),
            }
        )

    def elaborate(self, platform):
        m = Module()
        outs = (self.o0, self.o1)
        free = [~o.valid | o.ready for o in outs]
        tag = self.i.payload.tag
        m.d.comb += self.i.ready.eq(Mux(tag, free[1], free[0]))
        for k, o in enumerate(outs):
            with m.If(o.ready):
                m.d.sync += o.valid.eq(0)
            with m.If(self.i.valid & self.i.ready & (tag == k)):
                m.d.sync += [o.valid.eq(1), o.payload.eq(self.i.payload.v)]
        return m


def _same(a, b):
    assert a.outputs == b.outputs
    assert a.out_cycles == b.out_cycles
    assert a.in_cycles == b.in_cycles
    assert a.cycles == b.cycles


@pytest.fixture(scope="module")
def addpipe():
    return compile_component(AddPipe(), "toy_addpipe")


def test_random_patterns_are_run_streams_own():
    # the vectorized draws must be random.Random(seed).random() exactly
    r = random.Random(123)
    want = []
    for _ in range(200):
        gap = 0
        while r.random() >= 0.3:
            gap += 1
        want.append(gap)
    assert valid_gaps(123, 200, 0.3).tolist() == want
    r = random.Random(9)
    assert ready_bits(9, 500, 0.6).tolist() == [r.random() < 0.6 for _ in range(500)]


@pytest.mark.parametrize(
    "valid_prob,ready_prob,seed", [(1.0, 1.0, 0), (0.5, 0.7, 3), (0.9, 0.3, 4), (0.2, 0.95, 5)]
)
def test_toy_pipeline_cycle_for_cycle(addpipe, valid_prob, ready_prob, seed):
    rng = np.random.default_rng(seed)
    a = rng.integers(0, 256, 400)
    b = rng.integers(-256, 256, 400)
    items = pack(Item, {"a": a, "b": b})
    kw = dict(seed=seed, valid_prob=valid_prob, ready_prob=ready_prob)
    ref = run_streams(AddPipe(), {"i": items}, {"o": 400}, **kw)
    got = addpipe.run({"i": items}, {"o": 400}, **kw)
    _same(ref, got)
    out = unpack(Sum, got.outputs["o"])
    assert np.array_equal(out["s"], a + 2 * b) and np.array_equal(out["a"], a)


def test_lost_and_extra_items_are_caught():
    broken = compile_component(AddPipe(drop_every=7), "toy_addpipe_drop")
    items = pack(Item, {"a": range(100), "b": [0] * 100})
    with pytest.raises(StreamTimeout, match="of 100 items"):
        broken.run({"i": items}, {"o": 100}, max_cycles=2000)
    good = compile_component(AddPipe(), "toy_addpipe")
    with pytest.raises(StreamTimeout, match="more than the 90 expected"):
        good.run({"i": items}, {"o": 90}, valid_prob=0.7, seed=2)


def test_wide_payloads_config_and_status_ports():
    dut = WideMix()
    model = compile_component(WideMix(), "toy_widemix")
    assert [p.name for p in model.layout.config] == ["k"]
    assert [p.name for p in model.layout.observed] == ["count"]
    rng = random.Random(7)
    n = 300
    a = [rng.getrandbits(70) for _ in range(n)]
    b = [rng.getrandbits(80) for _ in range(n)]
    a[0], b[0] = (1 << 70) - 1, (1 << 80) - 1  # all ones: every word boundary carries
    items = pack(WideIn, {"a": a, "b": b})
    k = 0xA5C
    kw = dict(seed=11, valid_prob=0.6, ready_prob=0.6)
    got = model.run({"i": items}, {"o": n}, config={"k": k}, **kw)
    out = unpack(WideOut, got.outputs["o"])
    assert [int(v) for v in out["x"]] == [bb ^ aa ^ k for aa, bb in zip(a, b)]
    assert [int(v) for v in out["s"]] == [aa + bb for aa, bb in zip(a, b)]
    assert set(out["k"].tolist()) == {k}
    assert got.signals["count"] == n

    async def setup(ctx):
        ctx.set(dut.k, k)

    ref = run_streams(dut, {"i": items[:120]}, {"o": 120}, setup=setup, **kw)
    _same(ref, model.run({"i": items[:120]}, {"o": 120}, config={"k": k}, **kw))


def test_two_outputs_with_independent_backpressure():
    rng = np.random.default_rng(8)
    tag = rng.integers(0, 2, 400)
    v = rng.integers(0, 1 << 15, 400)
    items = pack(Tagged, {"tag": tag, "v": v})
    counts = {"o0": int((tag == 0).sum()), "o1": int((tag == 1).sum())}
    kw = dict(seed=21, valid_prob=0.8, ready_prob=0.5)
    ref = run_streams(Split(), {"i": items}, counts, **kw)
    got = compile_component(Split(), "toy_split").run({"i": items}, counts, **kw)
    _same(ref, got)
    assert got.outputs["o0"] == v[tag == 0].tolist()
    assert got.outputs["o1"] == v[tag == 1].tolist()


def test_build_is_cached(addpipe):
    again = compile_component(AddPipe(), "toy_addpipe")
    assert not again.built and again.exe == addpipe.exe
    other = compile_component(AddPipe(drop_every=3), "toy_addpipe")
    assert other.exe != addpipe.exe  # different RTL, different build


def test_bad_inputs_are_named(addpipe):
    with pytest.raises(AkcelError, match="config names \\['nope'\\]"):
        addpipe.run({"i": []}, {"o": 0}, config={"nope": 1})
    with pytest.raises(AkcelError, match="no input port named \\['x'\\]"):
        addpipe.run({"x": [1]}, {"o": 1})
    with pytest.raises(AkcelError, match="payload 131072 is not a 17-bit"):
        addpipe.run({"i": [1 << 17]}, {"o": 1})
    with pytest.raises(AkcelError, match="not a usable Verilog module name"):
        unused = AddPipe()
        unused._MustUse__silence = True  # refused before elaboration
        compile_component(unused, "bad name")
