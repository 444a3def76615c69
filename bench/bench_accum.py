"""Accumulation blender benchmark: simulated pixels per second (pysim) and cycles per
pass against memory latency and bandwidth.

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


if __name__ == "__main__":
    main()
