"""The full accelerator top on the demo scene: compiled-engine speed and the pysim ratio.

Prints, for the compiled engine (Verilator; the build is cached by the RTL's hash, its
time is printed separately): the demo at 640x480 with rgss4 (the issue's target: under
60 s on this 2-core machine once the build is cached), cycles, fragments, cycles per
second; and on one small frame both engines, their cycles per second and the ratio.

    .venv/bin/python bench/bench_demo.py [--size 640x480] [--aa rgss4] [--small 16x12]
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--aa", default="rgss4")
    ap.add_argument("--small", default="16x12", help="frame both engines render")
    ap.add_argument("--skip-big", action="store_true")
    args = ap.parse_args()

    from model.scenes import load_scene
    from sim import rtl_pipeline as rp
    from sim.compiled import compile_component
    from sim.scene_driver import plan_any, run_fixed_scene

    def size(text):
        w, h = text.split("x")
        return int(w), int(h)

    small = load_scene("demo", size=size(args.small), aa="none")
    plan = plan_any(small)
    t0 = time.perf_counter()
    compile_component(rp.build_top(plan), rp.top_name(plan), progress=False)
    print(
        f"compiled build of the full top (cached after the first run): "
        f"{time.perf_counter() - t0:.1f} s"
    )
    fixed, _, _ = run_fixed_scene(plan)
    speeds = {}
    for engine in ("compiled", "pysim"):
        run = rp.run_scene(plan, engine=engine)
        assert np.array_equal(run.frame, fixed), engine
        cyc = run.counters["active_cycles"]
        speeds[engine] = cyc / run.seconds
        print(
            f"demo {args.small} {engine:8s}: {cyc} cycles in {run.seconds:.2f} s = "
            f"{speeds[engine]:,.0f} cycles/s (frame == integer model)"
        )
    print(f"compiled / pysim: {speeds['compiled'] / speeds['pysim']:,.0f}x")

    if args.skip_big:
        return
    scene = load_scene("demo", size=size(args.size), aa=args.aa)
    t0 = time.perf_counter()
    plan = plan_any(scene)
    t_plan = time.perf_counter() - t0
    run = rp.run_scene(plan, engine="compiled")
    wall = time.perf_counter() - t0
    c = run.counters
    cyc = c["active_cycles"]
    print(
        f"demo {args.size} {args.aa} compiled: {wall:.1f} s wall (driver {t_plan:.1f} s, "
        f"simulation {run.seconds:.1f} s), {cyc:,} cycles, {c['fragments']:,} fragments, "
        f"{c['pixel_written']:,} written, {cyc / run.seconds:,.0f} cycles/s, "
        f"{c['pixel_written'] / cyc:.3f} pixels/clock"
    )
    print(
        f"  per pass {run.pass_cycles}; target <= 6,000,000 clocks at 640x480 rgss4; "
        f"flush {c['flush_cycles']:,}, draws waiting {c['draw_wait_cycles']:,}, "
        f"accumulation {c['accum_busy']:,} ({c['accum_overlap_cycles']:,} beside fragments), "
        f"fills {c['fill_busy']:,}"
    )


if __name__ == "__main__":
    main()
