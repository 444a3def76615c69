"""The board's external memory for pysim: latency, bandwidth and SDRAM row (page) behaviour.

:class:`BoardMemory` plays the memory side of the accelerator's external port
(:class:`hdl.memsys.MemoryArbiter` ``ext``), cycle by cycle, as an async testbench
(``extra_processes=[mem.process]``), like :class:`sim.memory.MemoryModel`, whose store,
bounds checks and traffic counters it reuses. What it adds:

- **bandwidth in bytes**: ``bytes_per_clock`` (default 16: a 128-bit SDR bus at the core
  clock, like the Voodoo3's) divided by the port's word size gives the words accepted
  per clock, through the same token bucket as ``MemoryModel`` (a read and a write per
  clock at most: the port has one channel of each). With 32-bit words 16 B/clock is
  more than the port can use (8 B/clock); 4 B/clock allows one access per clock, 2 B/clock
  one every other clock.
- **rows (pages)**: ``banks`` banks, each with one open row of ``row_bytes`` bytes; byte
  address ``a`` lies in bank ``(a // row_bytes) % banks``, row ``a // (row_bytes*banks)``.
  An access to the open row is a hit; any other opens its row (a miss, precharge +
  activate): the memory then accepts no request for ``row_miss_cycles`` clocks, and a
  read that missed answers ``row_miss_cycles`` later. Responses keep flowing meanwhile.
- **latency**: a read that hits answers ``latency`` clocks after it was accepted;
  responses leave strictly in request order.

Counters (``mem.counters``): MemoryModel's (reads, writes, bytes_read, bytes_written, the
wait cycles) plus ``row_hits``, ``row_misses``, ``row_busy_cycles``.

With ``row_miss_cycles = 0`` the model accepts and answers exactly like
``MemoryModel(config=cfg.memory_config(word_bytes))``, which is what the compiled engine's
harness plays (it has no row model): both engines then give the same cycle counts.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from model.errors import ConfigError

from .memory import MemoryConfig, MemoryModel


class BoardMemoryError(ConfigError):
    """A board-memory parameter is outside its allowed range."""


@dataclass
class BoardMemoryConfig:
    """Timing of :class:`BoardMemory`; see the module docstring."""

    latency: int = 6
    bytes_per_clock: float = 16.0
    banks: int = 4
    row_bytes: int = 4096
    row_miss_cycles: int = 4
    max_outstanding: int = 64

    def __post_init__(self):
        checks = (
            ("latency", self.latency, 1, 1000),
            ("bytes_per_clock", self.bytes_per_clock, 0.125, 1024),
            ("banks", self.banks, 1, 64),
            ("row_bytes", self.row_bytes, 4, 1 << 20),
            ("row_miss_cycles", self.row_miss_cycles, 0, 1000),
            ("max_outstanding", self.max_outstanding, 1, 4096),
        )
        for name, v, lo, hi in checks:
            if not lo <= v <= hi:
                raise BoardMemoryError(f"board memory: {name}={v} outside {lo}..{hi}")
        if self.row_bytes & (self.row_bytes - 1):
            raise BoardMemoryError(f"board memory: row_bytes={self.row_bytes} not a power of two")

    def words_per_clock(self, word_bytes: int) -> float:
        """Accesses per clock the bus allows, capped at the port's one read + one write."""
        return min(2.0, self.bytes_per_clock / word_bytes)

    def memory_config(self, word_bytes: int) -> MemoryConfig:
        """The ``MemoryModel`` timing with the same latency and bandwidth (no rows)."""
        return MemoryConfig(
            latency=self.latency,
            words_per_clock=self.words_per_clock(word_bytes),
            max_outstanding=self.max_outstanding,
        )


class BoardMemory(MemoryModel):
    """The memory side of ``port`` (an ``hdl.memport.MemPortSignature`` member), ``words``
    words, timing ``config`` (:class:`BoardMemoryConfig`), contents ``init``."""

    def __init__(self, port, words: int, config: BoardMemoryConfig | None = None, init=None):
        self.board = config or BoardMemoryConfig()
        word_bytes = port.signature.data_width // 8
        super().__init__(port, words, self.board.memory_config(word_bytes), init)
        self.word_bytes = word_bytes
        self.counters.update({"row_hits": 0, "row_misses": 0, "row_busy_cycles": 0})

    def _row_penalty(self, addr: int, open_rows: list) -> int:
        b = self.board
        byte = addr * self.word_bytes
        bank = (byte // b.row_bytes) % b.banks
        row = byte // (b.row_bytes * b.banks)
        if open_rows[bank] == row:
            self.counters["row_hits"] += 1
            return 0
        open_rows[bank] = row
        self.counters["row_misses"] += 1
        return b.row_miss_cycles

    async def process(self, ctx):
        """The testbench body: runs forever (add it as a background testbench)."""
        b = self.board
        lat = b.latency
        rate = b.words_per_clock(self.word_bytes)
        cap = max(1.0, rate)
        tokens = cap
        pending: deque[tuple[int, int]] = deque()
        last_time = 0
        last_rv = last_wv = False
        prefer_read = True
        open_rows = [None] * b.banks
        busy_until = 0  # no request accepted before this cycle (a row being opened)
        c = self.counters
        rq, rs, wq = self.port.read_req, self.port.read_resp, self.port.write_req
        a_bits, d_bits = self.addr_width, self.data_width
        d_mask = (1 << d_bits) - 1
        full_mask = (1 << (d_bits // 8)) - 1
        cycle = 0
        while True:
            tokens = min(cap, tokens + rate) if cycle else tokens
            rd_ok = wr_ok = False
            if cycle >= busy_until:
                n = int(tokens + 1e-9)
                if n >= 2:
                    rd_ok = wr_ok = True
                elif n == 1:
                    if last_rv and last_wv:
                        rd_ok, wr_ok = prefer_read, not prefer_read
                        prefer_read = not prefer_read
                    elif last_wv:
                        wr_ok = True
                    else:
                        rd_ok = True
                rd_ok = rd_ok and len(pending) < b.max_outstanding
            else:
                c["row_busy_cycles"] += 1
            head = pending[0] if (pending and pending[0][0] <= cycle) else None
            ctx.set(rq.ready, rd_ok)
            ctx.set(wq.ready, wr_ok)
            ctx.set(rs.valid, head is not None)
            if head is not None:
                ctx.set(rs.payload.as_value(), head[1])
            *_, rv, raddr, wv, wpay, rsr = await ctx.tick().sample(
                rq.valid, rq.payload.as_value(), wq.valid, wq.payload.as_value(), rs.ready
            )
            c["cycles"] += 1
            last_rv, last_wv = bool(rv), bool(wv)
            penalty = 0
            if wv:
                if wr_ok:
                    wpay = int(wpay)
                    addr = wpay & ((1 << a_bits) - 1)
                    wdata = (wpay >> a_bits) & d_mask
                    mask = wpay >> (a_bits + d_bits)
                    self._check(addr, "write")
                    if mask == full_mask:
                        self.store[addr] = wdata
                    elif mask:
                        keep = self._mask_bits(mask)
                        self.store[addr] = (int(self.store[addr]) & ~keep) | (wdata & keep)
                    c["writes"] += 1
                    c["bytes_written"] += bin(mask).count("1")
                    tokens -= 1
                    penalty += self._row_penalty(addr, open_rows)
                else:
                    c["write_wait_cycles"] += 1
            if rv:
                if rd_ok:
                    addr = int(raddr)
                    self._check(addr, "read")
                    miss = self._row_penalty(addr, open_rows)
                    penalty += miss
                    last_time = max(cycle + lat + penalty, last_time)
                    pending.append((last_time, int(self.store[addr])))
                    c["reads"] += 1
                    c["bytes_read"] += d_bits // 8
                    tokens -= 1
                else:
                    c["read_wait_cycles"] += 1
            if penalty:
                busy_until = cycle + 1 + penalty
            if head is not None:
                if rsr:
                    pending.popleft()
                else:
                    c["response_wait_cycles"] += 1
            cycle += 1
