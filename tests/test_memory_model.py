"""sim.memory.MemoryModel behind an hdl.memport port: latency, order, bandwidth, masks."""

import numpy as np
import pytest
from amaranth.hdl import Module, Signal
from amaranth.lib import data, stream, wiring
from amaranth.lib.wiring import In, Out

from hdl.memport import MemPortSignature, write_request_layout
from sim.memory import MemoryAccessError, MemoryConfig, MemoryModel
from sim.streams import pack, run_streams, unpack

AW, DW = 10, 32

pytestmark = pytest.mark.timeout(120)  # a stuck simulation fails instead of hanging


class PortBridge(wiring.Component):
    """Test fixture: exposes a memory port's channels as plain streams (no logic)."""

    def __init__(self):
        super().__init__(
            {
                "rd_addr": In(stream.Signature(data.StructLayout({"addr": AW}))),
                "rd_data": Out(stream.Signature(data.StructLayout({"data": DW}))),
                "wr": In(stream.Signature(write_request_layout(AW, DW))),
                "mem": Out(MemPortSignature(AW, DW)),
            }
        )

    def elaborate(self, platform):
        m = Module()
        toggle = Signal()  # gives the design its clock domain
        m.d.sync += toggle.eq(~toggle)
        for src, dst in (
            (self.rd_addr, self.mem.read_req),
            (self.wr, self.mem.write_req),
            (self.mem.read_resp, self.rd_data),
        ):
            m.d.comb += [
                dst.valid.eq(src.valid),
                dst.payload.eq(src.payload),
                src.ready.eq(dst.ready),
            ]
        return m


def _reads(dut, addrs, cfg, init, **kw):
    mem = MemoryModel(dut.mem, 1 << AW, cfg, init=init)
    run = run_streams(
        dut,
        {"rd_addr": [int(a) for a in addrs]},
        {"rd_data": len(addrs)},
        extra_processes=[mem.process],
        **kw,
    )
    return mem, run, unpack(data.StructLayout({"data": DW}), run.outputs["rd_data"])["data"]


def test_reads_return_store_in_order_with_random_latency():
    rng = np.random.default_rng(1)
    init = rng.integers(0, 1 << 32, 1 << AW, dtype=np.uint64)
    addrs = rng.integers(0, 1 << AW, 300)
    dut = PortBridge()
    mem, run, got = _reads(
        dut, addrs, MemoryConfig(latency=(1, 12), seed=5), init, seed=2, ready_prob=0.6
    )
    assert np.array_equal(got, init[addrs].astype(np.int64))
    assert mem.counters["reads"] == 300 and mem.counters["bytes_read"] == 300 * 4
    assert mem.counters["response_wait_cycles"] > 0  # the ready backpressure was felt


@pytest.mark.parametrize("latency", [1, 3, 9])
def test_fixed_latency_is_exact(latency):
    dut = PortBridge()
    _, run, _ = _reads(dut, range(50), MemoryConfig(latency=latency), None)
    # a read accepted on the edge ending cycle c is answered on the edge ending c + latency
    lat = np.array(run.out_cycles["rd_data"]) - np.array(run.in_cycles["rd_addr"])
    assert np.all(lat == latency)


@pytest.mark.parametrize("rate", [0.5, 1.0, 2.0])
def test_bandwidth_limits_reads_per_clock(rate):
    dut = PortBridge()
    _, run, _ = _reads(dut, range(400), MemoryConfig(latency=2, words_per_clock=rate), None)
    ic = run.in_cycles["rd_addr"]
    per_clock = (len(ic) - 1) / (ic[-1] - ic[0])
    assert per_clock == pytest.approx(min(rate, 1.0), rel=0.02)


def test_stalls_and_outstanding_limit():
    dut = PortBridge()
    mem, run, got = _reads(
        dut,
        range(200),
        MemoryConfig(latency=6, stall_prob=0.3, max_outstanding=2, seed=3),
        np.arange(1 << AW, dtype=np.uint64) * 3,
    )
    assert np.array_equal(got, np.arange(200) * 3)
    ic = run.in_cycles["rd_addr"]
    # two reads in flight at most and a latency of 6: no more than 2 reads per 6 clocks
    assert (ic[-1] - ic[0]) >= (200 - 2) * 6 / 2
    assert mem.counters["stall_cycles"] > 0 and mem.counters["read_wait_cycles"] > 0


def test_writes_with_byte_mask_then_read_back():
    rng = np.random.default_rng(4)
    n = 120
    waddr = rng.integers(0, 64, n)
    wdata = rng.integers(0, 1 << 32, n)
    wmask = rng.integers(0, 16, n)
    init = rng.integers(0, 1 << 32, 1 << AW, dtype=np.uint64)
    expect = init.copy()
    for a, d, k in zip(waddr, wdata, wmask):  # reference: byte by byte
        for b in range(4):
            if (k >> b) & 1:
                byte = 0xFF << (8 * b)
                expect[a] = (int(expect[a]) & ~byte) | (int(d) & byte)
    dut = PortBridge()
    mem = MemoryModel(dut.mem, 1 << AW, MemoryConfig(words_per_clock=1.0), init=init)
    wr = pack(write_request_layout(AW, DW), {"addr": waddr, "data": wdata, "mask": wmask})
    run_streams(dut, {"wr": wr}, {}, extra_processes=[mem.process], valid_prob=0.7)
    assert np.array_equal(mem.store, expect)
    assert mem.counters["writes"] == n
    assert mem.counters["bytes_written"] == sum(bin(int(k)).count("1") for k in wmask)


def test_out_of_range_address_is_reported():
    dut = PortBridge()
    mem = MemoryModel(dut.mem, 100, MemoryConfig(latency=1))
    with pytest.raises(MemoryAccessError, match="word 100: the memory holds words 0..99"):
        run_streams(dut, {"rd_addr": [5, 100]}, {"rd_data": 2}, extra_processes=[mem.process])


def test_bad_timing_parameters_are_refused():
    with pytest.raises(ValueError, match="latency"):
        MemoryConfig(latency=0)
    with pytest.raises(ValueError, match="words_per_clock"):
        MemoryConfig(words_per_clock=3.0)
    with pytest.raises(ValueError, match="stall_prob"):
        MemoryConfig(stall_prob=1.0)
