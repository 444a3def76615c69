"""Accumulation blender benchmark: simulated pixels per second (pysim) and cycles per
pass against memory latency and bandwidth; then the accumulation unit of the top
(hdl.accum_unit.AccumUnit, passes through memory): cycles per command, one- and two-word
sums, scale 1 and 2.

Run: .venv/bin/python bench/bench_accum.py
"""

from __future__ import annotations

import time

import numpy as np

from hdl.accum import AccumBlender
from model.errors import AkcelError
from sim.memory import MemoryConfig
from sim.rtl_accum import accumulate, load, model_run, resolve, run_blender

W, H = 32, 16
PASSES = 3


def one(latency, rate, outstanding=16, stall=0.0, engine="pysim", w=W, h=H, passes=PASSES):
    rng = np.random.default_rng(0)
    dut = AccumBlender(w, h, max_weight=16, outstanding=outstanding)
    frames = [rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for _ in range(passes)]
    cmds = [load()] + [accumulate() for _ in range(passes - 1)] + [resolve(passes)]
    mem = MemoryConfig(latency=latency, words_per_clock=rate, stall_prob=stall, seed=1)
    t0 = time.perf_counter()
    run = run_blender(dut, cmds, frames, memory=mem, engine=engine)
    dt = time.perf_counter() - t0
    want, words = model_run(dut.config, cmds, frames)
    assert np.array_equal(run.resolved[0], want[0]) and np.array_equal(run.memory, words)
    per = np.diff(run.cmd_cycles + [run.cycles])
    return per, run, dt


def main():
    px = W * H
    print(
        f"AccumBlender {W}x{H} ({px} pixels), {PASSES} passes + resolve, pysim; "
        "every run checked bit-exact against model.accum_int"
    )
    print(
        f"{'latency':>8} {'words/clk':>9} {'outst.':>6} {'stall':>5} | {'load':>6} "
        f"{'accum':>6} {'resolve':>7} cycles | {'px/clk':>6} | {'sim px/s':>8}"
    )
    cases = [
        (1, 2.0, 16),
        (4, 2.0, 16),
        (8, 2.0, 16),
        (13, 2.0, 16),
        (16, 2.0, 16),
        (32, 2.0, 16),
        (32, 2.0, 64),
        ((1, 16), 2.0, 16),
        (8, 1.0, 16),
        (8, 0.5, 16),
    ]
    for lat, rate, outst in cases:
        per, run, dt = one(lat, rate, outst)
        rate_px = px / per[1]
        sim_pps = (run.pixels_in + px) / dt
        print(
            f"{str(lat):>8} {rate:>9} {outst:>6} {0.0:>5} | {per[0]:>6} {per[1]:>6} "
            f"{per[-1]:>7}        | {rate_px:>6.3f} | {sim_pps:>8.0f}"
        )
    per, run, dt = one(8, 2.0, 16, stall=0.1)
    print(
        f"{8:>8} {2.0:>9} {16:>6} {0.1:>5} | {per[0]:>6} {per[1]:>6} {per[-1]:>7}        | "
        f"{px / per[1]:>6.3f} | {(run.pixels_in + px) / dt:>8.0f}"
    )
    # the compiled engine (sim.compiled, Verilator) on a 320x240 buffer, 4 passes
    try:
        one(8, 2.0, engine="compiled", w=320, h=240, passes=4)  # build (cached) once
        per, run, dt = one(8, 2.0, engine="compiled", w=320, h=240, passes=4)
    except AkcelError as exc:  # a missing toolchain only skips this line
        print(f"compiled engine: not measured ({exc})")
        return
    n = run.pixels_in + 320 * 240
    print(
        f"compiled engine, 320x240, 4 passes + resolve, latency 8: {run.cycles} cycles, "
        f"cycles per pass {per[:4].tolist()}, {n / dt:,.0f} pixels/s "
        f"({run.cycles / dt:,.0f} cycles/s, including Python packing and the check)"
    )


def unit_one(max_weight, scale, latency=8, rate=2.0, engine="pysim", w=W, h=H, passes=None):
    """Cycles per command of an AccumUnit: CLEAR, LOAD, ACCUMULATE x (passes-1), RESOLVE."""
    from hdl.accum_unit import AccumUnit
    from model.accum_int import (
        OP_ACCUMULATE,
        OP_CLEAR,
        OP_LOAD,
        OP_RESOLVE,
        AccumCommand,
        AccumRegs,
        unit_run,
    )
    from sim.rtl_accum import run_unit

    rng = np.random.default_rng(0)
    passes = passes or max(1, min(3, max_weight // (scale * scale)))
    dut = AccumUnit(20, max_weight=max_weight, max_scale=2)
    src = scale * scale * w * h
    regs = AccumRegs(w, h, scale=scale, accum_base=src + 16, dst_base=src + 3 * w * h + 32)
    k2 = scale * scale
    cmds = [AccumCommand(OP_CLEAR), AccumCommand(OP_LOAD)]
    cmds += [AccumCommand(OP_ACCUMULATE)] * (passes - 1)
    cmds += [AccumCommand(OP_RESOLVE, divisor=passes * k2)]
    image = rng.integers(0, 1 << 32, src + 4 * w * h + 64, dtype=np.uint64).astype(np.uint32)
    t0 = time.perf_counter()
    run = run_unit(
        dut,
        regs,
        cmds,
        image,
        memory=MemoryConfig(latency=latency, words_per_clock=rate),
        engine=engine,
    )
    dt = time.perf_counter() - t0
    assert np.array_equal(run.memory, unit_run(image.copy(), dut.params, regs, cmds))
    per = np.diff(run.cmd_cycles + [run.cycles])
    if passes == 1:  # no ACCUMULATE: report the LOAD in its column too
        per = np.concatenate([per[:2], [0], per[2:]])
    return per, run, dt, dut.params.words_per_pixel


def unit_main():
    px = W * H
    print()
    print(
        f"AccumUnit (passes through memory), {W}x{H} output pixels, CLEAR + LOAD + ACCUMULATE "
        "(up to 2) + RESOLVE, pysim, every run bit-exact on the whole memory image"
    )
    print(
        f"{'max_w':>5} {'w/px':>4} {'scale':>5} {'lat':>3} {'words/clk':>9} | {'clear':>6} "
        f"{'load':>6} {'accum':>6} {'resolve':>7} | {'accum clk/px':>12} | {'sim cyc/s':>9}"
    )
    for mw, scale, lat, rate in [
        (4, 1, 8, 2.0),
        (16, 1, 8, 2.0),
        (16, 2, 8, 2.0),
        (4, 1, 1, 2.0),
        (4, 1, 24, 2.0),
        (4, 1, 8, 1.0),
        (16, 1, 8, 1.0),
        (16, 2, 8, 1.0),
    ]:
        per, run, dt, wpp = unit_one(mw, scale, lat, rate)
        print(
            f"{mw:>5} {wpp:>4} {scale:>5} {lat:>3} {rate:>9} | {per[0]:>6} {per[1]:>6} "
            f"{per[2]:>6} {per[-1]:>7} | {per[2] / px:>12.2f} | {run.cycles / dt:>9.0f}"
        )
    try:
        unit_one(16, 1, engine="compiled", w=320, h=240, passes=4)  # build (cached) once
        per, run, dt, wpp = unit_one(16, 1, engine="compiled", w=320, h=240, passes=4)
    except AkcelError as exc:
        print(f"compiled engine: not measured ({exc})")
        return
    print(
        f"AccumUnit compiled engine, 320x240, max_weight 16 (2 words/px), CLEAR + LOAD + 3 ACC + "
        f"RESOLVE, latency 8: {run.cycles} cycles, per command {per.tolist()}, "
        f"{run.cycles / dt:,.0f} cycles/s (including Python packing and the model check)"
    )


if __name__ == "__main__":
    main()
    unit_main()
