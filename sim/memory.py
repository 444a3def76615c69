"""A memory for pysim behind an :class:`hdl.memport.MemPortSignature` port.

:class:`MemoryModel` is an async testbench (attach it with
``run_streams(..., extra_processes=[mem.process])``) that plays the memory side of a
block's memory port, cycle by cycle:

- **latency**: a read accepted on the edge ending cycle ``c`` is answered from cycle
  ``c + latency`` on (``latency >= 1``; 1 behaves like a synchronous RAM). Latency is
  fixed, or drawn per read from a seeded uniform range ``(lo, hi)``; responses always
  leave strictly in request order (a fast read waits behind a slow one).
- **bandwidth**: ``words_per_clock`` requests (reads + writes) accepted per clock on
  average, from a token bucket holding at most ``max(1, words_per_clock)`` tokens: 2.0
  lets a read-modify-write client move a read and a write every clock, 1.0 one of the
  two, 0.5 one every other clock. With one token and both channels asking, the channels
  alternate.
- **stalls**: with ``stall_prob`` per clock the memory accepts and returns nothing
  (refresh, bank conflicts); ``max_outstanding`` unanswered reads at most.
- **traffic counters**: reads, writes, bytes read and written (written bytes follow the
  byte mask), and the cycles each channel waited.

The backing store is a NumPy array of words (``uint64`` for words up to 64 bits, Python
ints beyond), readable and writable in bulk as ``mem.store``. Writes accepted on the same
edge as a read are applied first (see the port's ordering contract).

``ready`` decisions never look at the current cycle's ``valid`` (only at the previous
cycle's, to share one token sensibly), so the model's outputs depend on its own state
only, like a registered memory controller.
"""

from __future__ import annotations

import random
from collections import deque
from dataclasses import dataclass

import numpy as np


class MemoryAccessError(RuntimeError):
    """The block under test addressed a word outside the memory (a bug in the block)."""


@dataclass
class MemoryConfig:
    """Timing of :class:`MemoryModel`; see the module docstring."""

    latency: int | tuple[int, int] = 4
    words_per_clock: float = 2.0
    stall_prob: float = 0.0
    max_outstanding: int = 64
    seed: int = 0

    def __post_init__(self):
        lo, hi = self.latency_range
        if not (1 <= lo <= hi):
            raise ValueError(f"memory latency {self.latency!r}: need 1 <= lo <= hi")
        if not (0.0 < self.words_per_clock <= 2.0):
            raise ValueError(f"memory words_per_clock {self.words_per_clock}: allowed (0, 2]")
        if not (0.0 <= self.stall_prob < 1.0):
            raise ValueError(f"memory stall_prob {self.stall_prob}: allowed [0, 1)")
        if self.max_outstanding < 1:
            raise ValueError(f"memory max_outstanding {self.max_outstanding}: must be >= 1")

    @property
    def latency_range(self) -> tuple[int, int]:
        if isinstance(self.latency, int):
            return self.latency, self.latency
        lo, hi = self.latency
        return int(lo), int(hi)


class MemoryModel:
    """The memory side of ``port`` (a block's ``MemPortSignature`` member), ``words`` words.

    ``init``: optional initial contents (array of ``words`` integers).
    """

    def __init__(self, port, words: int, config: MemoryConfig | None = None, init=None):
        sig = port.signature
        self.port = port
        self.words = int(words)
        self.data_width = sig.data_width
        self.addr_width = sig.addr_width
        if self.words < 1 or self.words > (1 << self.addr_width):
            raise ValueError(
                f"memory of {words} words does not match a {self.addr_width}-bit address"
            )
        self.config = config or MemoryConfig()
        wide = self.data_width > 64
        self.store = np.zeros(self.words, dtype=object if wide else np.uint64)
        if init is not None:
            init = np.asarray(init)
            if init.shape != (self.words,):
                raise ValueError(f"memory init has shape {init.shape}, expected ({self.words},)")
            self.store[:] = init
        self._byte_mask = [0xFF << (8 * i) for i in range(self.data_width // 8)]
        #: optional ``progress(cycles)``, called every :attr:`progress_every` cycles (a cheap
        #: place for a progress bar: this process runs every cycle anyway)
        self.progress = None
        self.progress_every = 1024
        self.counters = {
            "reads": 0,
            "writes": 0,
            "bytes_read": 0,
            "bytes_written": 0,
            "read_wait_cycles": 0,
            "write_wait_cycles": 0,
            "response_wait_cycles": 0,
            "stall_cycles": 0,
            "cycles": 0,
        }

    def _mask_bits(self, mask: int) -> int:
        m = 0
        for i, bm in enumerate(self._byte_mask):
            if (mask >> i) & 1:
                m |= bm
        return m

    # Hooks for timing models built on this one (sim.board_memory adds SDRAM rows): the
    # extra delay an accepted access costs, during which no further request is accepted
    # (a read's response comes that much later too), and the counter those cycles go to.
    busy_counter = "stall_cycles"

    def _access_penalty(self, addr: int) -> int:
        return 0

    async def process(self, ctx):
        """The testbench body: runs forever (add it as a background testbench)."""
        cfg = self.config
        rng = random.Random(cfg.seed)
        lo, hi = cfg.latency_range
        rate = cfg.words_per_clock
        cap = max(1.0, rate)
        tokens = cap
        pending: deque[tuple[int, int]] = deque()
        last_time = 0
        last_rv = last_wv = False
        prefer_read = True
        busy_until = 0  # no request is accepted before this cycle (an access penalty)
        c = self.counters
        rq, rs, wq = self.port.read_req, self.port.read_resp, self.port.write_req
        a_bits = self.addr_width
        d_bits = self.data_width
        d_mask = (1 << d_bits) - 1
        full_mask = (1 << (d_bits // 8)) - 1
        cycle = 0
        while True:
            stalled = cfg.stall_prob > 0.0 and rng.random() < cfg.stall_prob
            tokens = min(cap, tokens + rate) if cycle else tokens
            rd_ok = wr_ok = False
            if stalled:
                c["stall_cycles"] += 1
            elif cycle < busy_until:
                c[self.busy_counter] += 1
            else:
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
                rd_ok = rd_ok and len(pending) < cfg.max_outstanding
            head = pending[0] if (pending and pending[0][0] <= cycle and not stalled) else None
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
                    penalty += self._access_penalty(addr)
                else:
                    c["write_wait_cycles"] += 1
            if rv:
                if rd_ok:
                    addr = int(raddr)
                    self._check(addr, "read")
                    penalty += self._access_penalty(addr)
                    lat = lo if lo == hi else rng.randint(lo, hi)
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
            if self.progress is not None and cycle % self.progress_every == 0:
                self.progress(cycle)

    def _check(self, addr: int, what: str):
        if addr >= self.words:
            raise MemoryAccessError(
                f"{what} of word {addr}: the memory holds words 0..{self.words - 1}"
            )
