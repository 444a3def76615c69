"""The board's external memory for pysim: latency, bandwidth and SDRAM row (page) behaviour.

:class:`BoardMemory` plays the memory side of the accelerator's external port
(:class:`hdl.memsys.MemoryArbiter` ``ext``), cycle by cycle, as an async testbench
(``extra_processes=[mem.process]``): a :class:`sim.memory.MemoryModel` whose access loop,
store, bounds checks and counters it reuses (rows come in through its access-penalty
hook). What it adds:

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
        self.open_rows: list = [None] * self.board.banks

    busy_counter = "row_busy_cycles"

    def _access_penalty(self, addr: int) -> int:
        """Row hit: 0; miss: open the row, ``row_miss_cycles`` (MemoryModel's hook)."""
        b = self.board
        byte = addr * self.word_bytes
        bank = (byte // b.row_bytes) % b.banks
        row = byte // (b.row_bytes * b.banks)
        if self.open_rows[bank] == row:
            self.counters["row_hits"] += 1
            return 0
        self.open_rows[bank] = row
        self.counters["row_misses"] += 1
        return b.row_miss_cycles
