"""Drive stream components in Amaranth's simulator (pysim) in bulk.

:func:`run_streams` feeds any number of input streams from lists of payloads and
collects any number of output streams, with seeded random ``valid`` gaps on the inputs
and random ``ready`` backpressure on the outputs. It stops when every output has
produced the number of items expected, or raises :class:`StreamTimeout` at a cycle
deadline, so a block that drops items fails instead of hanging; items beyond the
expected count are caught too (the run continues ``drain`` cycles after the last item).

Payloads are given and returned as packed integers (``Struct`` layout, first field at
the LSB). :func:`pack` and :func:`unpack` convert between NumPy field arrays and those
integers, vectorized over the items.
"""

from __future__ import annotations

import random
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from amaranth.hdl import Shape
from amaranth.lib import data
from amaranth.sim import Simulator


class StreamTimeout(RuntimeError):
    """A simulation did not produce the expected items before its cycle deadline."""


def _field_items(layout: data.Layout):
    for name, fld in layout:
        yield name, fld.offset, fld.width, fld.shape


def _is_signed(shape) -> bool:
    if isinstance(shape, data.Layout):
        return False
    try:
        return Shape.cast(shape).signed
    except TypeError:
        return False


def pack(layout: data.Layout, fields: Mapping[str, Sequence[int]]) -> list[int]:
    """Pack per-field integer arrays into one Python int per item.

    Signed fields take negative values (two's complement). Values that do not fit a
    field raise ``ValueError`` naming the field. Nested layouts are packed by giving
    their already-packed integer.
    """
    n = None
    acc = None
    for name, offset, width, shape in _field_items(layout):
        if name not in fields:
            raise ValueError(f"pack: field {name!r} missing (layout has {list(dict(layout))})")
        col = np.asarray(fields[name], dtype=object).reshape(-1)
        if n is None:
            n = len(col)
            acc = np.zeros(n, dtype=object)
        elif len(col) != n:
            raise ValueError(f"pack: field {name!r} has {len(col)} items, expected {n}")
        signed = _is_signed(shape)
        lo = -(1 << (width - 1)) if signed else 0
        hi = (1 << (width - 1)) - 1 if signed else (1 << width) - 1
        if n and (min(col) < lo or max(col) > hi):
            bad = min(col) if min(col) < lo else max(col)
            raise ValueError(f"pack: field {name!r} value {bad} outside [{lo}, {hi}]")
        mask = (1 << width) - 1
        acc = acc + ((col & mask) << offset) if n else acc
    extra = set(fields) - {name for name, *_ in _field_items(layout)}
    if extra:
        raise ValueError(f"pack: unknown fields {sorted(extra)}")
    return [int(v) for v in (acc if acc is not None else [])]


def unpack(layout: data.Layout, words: Sequence[int]) -> dict[str, np.ndarray]:
    """Split packed payload integers into one int64 array per field (signed fields sign-extended).

    Fields wider than 63 bits come back as object arrays of Python ints.
    """
    col = np.asarray(list(words), dtype=object)
    out = {}
    for name, offset, width, shape in _field_items(layout):
        signed = _is_signed(shape)
        v = (col >> offset) & ((1 << width) - 1)
        if signed:
            v = np.where(v >= (1 << (width - 1)), v - (1 << width), v)
        out[name] = v.astype(np.int64) if width <= 63 else v
    return out


@dataclass
class StreamRun:
    """What :func:`run_streams` observed."""

    outputs: dict[str, list[int]]
    cycles: int
    #: cycle index of every transfer, per output stream
    out_cycles: dict[str, list[int]] = field(default_factory=dict)
    in_cycles: dict[str, list[int]] = field(default_factory=dict)


def gap_feeder(
    stream, items: Sequence, pack: Callable, rng: random.Random, valid_prob: float = 0.6
) -> Callable:
    """A testbench that offers ``pack(item)`` for each of ``items`` on ``stream`` in turn,
    with a seeded random gap (chance ``1 - valid_prob`` per clock) before each, for
    hand-built simulations that :func:`run_streams` does not fit (several ports of one
    sub-interface, a memory model, a custom finish). ``pack`` may take ``rng`` as the item
    source: pass ``items=[rng] * n``."""

    async def run(ctx):
        for item in items:
            while rng.random() >= valid_prob:
                await ctx.tick()
            ctx.set(stream.payload.as_value(), pack(item))
            ctx.set(stream.valid, 1)
            await ctx.tick().until(stream.ready)
            ctx.set(stream.valid, 0)

    return run


def random_drain(stream, count: int, rng: random.Random, ready_prob: float = 0.7) -> Callable:
    """A testbench that takes ``count`` items off ``stream`` with seeded random ``ready``
    backpressure (ready with chance ``ready_prob`` per clock), then drops ``ready``; the
    payloads are left to a monitor (the companion of :func:`gap_feeder`)."""

    async def run(ctx):
        got = 0
        while got < count:
            ready = rng.random() < ready_prob
            ctx.set(stream.ready, ready)
            *_, valid = await ctx.tick().sample(stream.valid)
            got += int(bool(valid) and ready)
        ctx.set(stream.ready, 0)

    return run


def run_streams(
    dut,
    inputs: Mapping[str, Sequence[int]],
    outputs: Mapping[str, int],
    *,
    seed: int = 0,
    valid_prob: float = 1.0,
    ready_prob: float = 1.0,
    max_cycles: int | None = None,
    drain: int = 16,
    setup: Callable | None = None,
    vcd: str | None = None,
    progress: Callable[[int, int], None] | None = None,
    extra_processes: Sequence[Callable] = (),
    finish: Callable | None = None,
    vcd_window: tuple[int, int] | str | None = None,
    scramble_gaps: bool = False,
) -> StreamRun:
    """Simulate ``dut`` with streams ``inputs`` (port name -> payload ints) and collect
    ``outputs`` (port name -> expected item count).

    ``valid_prob``: chance per cycle that an input offers its next item (1.0: no gaps).
    ``ready_prob``: chance per cycle that an output is ready (1.0: no backpressure).
    ``setup(ctx)``: optional async function run first, e.g. to write configuration
    registers; it must leave the design ready to stream.
    ``progress(items_done, items_total)``: called now and then.
    ``extra_processes``: async testbench functions run alongside as *background*
    testbenches (they may loop forever), e.g. :meth:`sim.memory.MemoryModel.process`
    playing a memory port, or a progress-bar updater.
    ``finish(ctx)``: optional async testbench run as a *foreground* testbench: the run
    lasts until it returns too (e.g. to wait until a block without output streams, such
    as the pixel engine, has gone idle after its last input).
    ``vcd``: write a waveform (VCD) of the run there; ``vcd_window=(start, end)`` (or
    ``"START:END"``) keeps only the cycles ``start <= c < end`` (:mod:`sim.vcd`: Amaranth
    dumps the whole run to a temporary file beside ``vcd``, then it is cut).
    ``scramble_gaps``: drive random payload bits on an input while its ``valid`` is low
    (as a real producer may), so a block that looks at the payload of an invalid item fails
    (default: the last item is held; the timing of valid and ready is the same either way).
    """
    window = None
    if vcd_window is not None:
        from .vcd import check_window

        window = check_window(vcd_window)  # before anything runs: a bad window costs nothing
    rng = random.Random(seed)
    total_in = sum(len(v) for v in inputs.values())
    total_out = sum(outputs.values())
    if max_cycles is None and finish is not None:
        # the finish testbench decides when the run is over and keeps its own deadline
        max_cycles = float("inf")
    elif max_cycles is None:
        slow = 1.0 / max(1e-3, min(valid_prob, ready_prob))
        max_cycles = int(200 + 4 * slow * (total_in + total_out)) + 1000
    result = StreamRun(
        {k: [] for k in outputs}, 0, {k: [] for k in outputs}, {k: [] for k in inputs}
    )
    state = {"setup_done": setup is None, "cycle": 0, "inputs_done": 0}
    seeds = {name: rng.randrange(1 << 30) for name in list(inputs) + list(outputs)}

    sim = Simulator(dut)
    sim.add_clock(1e-8)

    async def clock_counter(ctx):
        async for _ in ctx.tick():
            state["cycle"] += 1

    sim.add_process(clock_counter)

    async def wait_setup(ctx):
        while not state["setup_done"]:
            await ctx.tick()

    if setup is not None:

        async def setup_bench(ctx):
            await setup(ctx)
            state["setup_done"] = True

        sim.add_testbench(setup_bench)

    def make_feeder(name, items):
        port = getattr(dut, name)
        r = random.Random(seeds[name])

        payload = port.payload.as_value() if hasattr(port.payload, "as_value") else port.payload
        junk = random.Random(seeds[name] + 1)  # its own generator: the gap timing is unchanged

        async def feeder(ctx):
            await wait_setup(ctx)
            for item in items:
                while valid_prob < 1.0 and r.random() >= valid_prob:
                    if scramble_gaps:
                        ctx.set(payload, junk.getrandbits(len(payload)))
                    await ctx.tick()
                ctx.set(payload, item)
                ctx.set(port.valid, 1)
                # wait for the transfer edge, but give up at the deadline so that a block
                # that stops accepting input fails the run instead of hanging it
                while True:
                    *_, ready = await ctx.tick().sample(port.ready)
                    if ready:
                        break
                    if state["cycle"] > max_cycles:
                        ctx.set(port.valid, 0)
                        return
                result.in_cycles[name].append(state["cycle"])
                ctx.set(port.valid, 0)
                if scramble_gaps:
                    ctx.set(payload, junk.getrandbits(len(payload)))
            state["inputs_done"] += 1

        return feeder

    def make_collector(name, count):
        port = getattr(dut, name)
        r = random.Random(seeds[name])
        got = result.outputs[name]
        payload = port.payload.as_value() if hasattr(port.payload, "as_value") else port.payload

        async def collector(ctx):
            await wait_setup(ctx)
            idle_after = 0
            while True:
                ready = 1 if ready_prob >= 1.0 or r.random() < ready_prob else 0
                ctx.set(port.ready, ready)
                *_, valid, value = await ctx.tick().sample(port.valid, payload)
                if valid and ready:
                    got.append(int(value))
                    result.out_cycles[name].append(state["cycle"])
                    if progress is not None and len(got) % 4096 == 0:
                        progress(len(got), count)
                if len(got) >= count:
                    idle_after += 1
                    if idle_after > drain:
                        return
                if state["cycle"] > max_cycles:
                    return

        return collector

    for name, items in inputs.items():
        sim.add_testbench(make_feeder(name, list(items)))
    for name, count in outputs.items():
        sim.add_testbench(make_collector(name, count))
    for proc in extra_processes:
        sim.add_testbench(proc, background=True)
    if finish is not None:
        sim.add_testbench(finish)

    if vcd and window is not None:
        import os
        import tempfile

        from .vcd import cut_vcd

        fd, whole = tempfile.mkstemp(
            suffix=".vcd", prefix=".whole-", dir=os.path.dirname(os.path.abspath(vcd))
        )
        os.close(fd)
        try:
            with sim.write_vcd(whole):
                sim.run()
            cut_vcd(whole, vcd, *window)
        finally:
            os.unlink(whole)
    elif vcd:
        with sim.write_vcd(vcd):
            sim.run()
    else:
        sim.run()
    result.cycles = state["cycle"]
    for name, count in outputs.items():
        got = len(result.outputs[name])
        if got < count:
            raise StreamTimeout(
                f"{type(dut).__name__}.{name}: {got} of {count} items after "
                f"{result.cycles} cycles (deadline {max_cycles})"
            )
        if got > count:
            raise StreamTimeout(
                f"{type(dut).__name__}.{name}: {got} items, {got - count} more than the "
                f"{count} expected"
            )
    return result
