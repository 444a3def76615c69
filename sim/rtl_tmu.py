"""Run :class:`hdl.tmu.TextureUnit` in pysim on a batch of requests against a memory image.

Used by the texture unit's tests and ``bench/bench_tmu.py``: requests go in through
:func:`sim.streams.run_streams` (random valid gaps and ready backpressure when asked), the
memory port is played by :class:`sim.memory.MemoryModel`, and the result is the filtered
texels, the tags, the counters and the cycle count.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hdl.tmu import TMU_COUNTERS, TextureUnit
from model.tmu_int import TmuConfig

from .memory import MemoryConfig, MemoryModel
from .streams import pack, run_streams, unpack


@dataclass
class TmuRun:
    rgba: np.ndarray  #: (n, 4) uint8
    tags: np.ndarray | None
    counters: dict
    cycles: int
    memory: dict  #: the memory model's traffic counters
    out_cycles: list


def run_tmu(
    mem_words,
    cfg: TmuConfig,
    u,
    v,
    level,
    frac,
    *,
    tags=None,
    memory: MemoryConfig | None = None,
    valid_prob: float = 1.0,
    ready_prob: float = 1.0,
    seed: int = 0,
    dut: TextureUnit | None = None,
    max_cycles: int | None = None,
) -> TmuRun:
    """Simulate ``dut`` (a default :class:`TextureUnit` when not given) on the requests."""
    if dut is None:
        width = max([int(t).bit_length() for t in tags] + [1]) if tags is not None else 0
        dut = TextureUnit(tag_width=width)
    cfg.check(dut.addr_bits)
    n = len(np.asarray(u).reshape(-1))
    fields = {"u": u, "v": v, "level": level, "frac": frac}
    if dut.tag_width:
        fields["tag"] = tags if tags is not None else np.zeros(n, dtype=np.int64)
    items = pack(dut.request_layout, fields)
    words = np.asarray(mem_words).astype(np.uint64)
    mem = MemoryModel(dut.mem, len(words), memory or MemoryConfig(seed=seed), init=words)
    cfg_value = dut.cfg_layout.const(cfg.fields()).as_value().value
    counters = {}

    async def setup(ctx):
        ctx.set(dut.cfg.as_value(), cfg_value)

    async def read_counters(ctx):
        # runs every clock; the counters' last values are what the run leaves behind
        async for _ in ctx.tick():
            for name in TMU_COUNTERS:
                counters[name] = ctx.get(getattr(dut, name))

    if max_cycles is None:
        slow = 1.0 / max(1e-3, min(valid_prob, ready_prob))
        max_cycles = int(400 + 40 * slow * n) + 2000
    run = run_streams(
        dut,
        {"i": items},
        {"o": n},
        seed=seed,
        valid_prob=valid_prob,
        ready_prob=ready_prob,
        setup=setup,
        max_cycles=max_cycles,
        extra_processes=[mem.process, read_counters],
    )
    out = unpack(dut.response_layout, run.outputs["o"])
    rgba = np.asarray(out["rgba"], dtype=np.uint64)
    texels = ((rgba[:, None] >> (8 * np.arange(4, dtype=np.uint64))) & np.uint64(0xFF)).astype(
        np.uint8
    )
    return TmuRun(
        texels,
        out.get("tag"),
        counters,
        run.cycles,
        dict(mem.counters),
        run.out_cycles["o"],
    )
