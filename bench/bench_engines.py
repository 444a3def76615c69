"""The two simulation engines on the accelerator top: speed, build time, waveform cost.

Prints, for the Gouraud top (hdl/top.py through sim.rtl_pipeline.run_top):
- cycles per second of Amaranth's pysim and of the compiled engine (Verilator) on the
  same small frame (gouraud_fan 24x18 by default), their ratio, and a check that both
  give the same frame and cycle count;
- cycles per second of the compiled engine on bigger frames (320x240 and 640x480);
- the compiled engine's build time: cold (empty cache: Verilator's runtime plus the
  model), after an RTL change (runtime cached, model rebuilt) and cached (hash lookup),
  for the plain build and, with ``--trace``, for the tracing build ``--vcd`` uses;
- with ``--trace``: the cost of a windowed waveform on both engines.

- with ``--full [WxH ...]``: only the full top (the demo scene's configuration): its
  clocks per second (wall and per CPU second) and, with ``--full-build``, a cold build.

Run: .venv/bin/python bench/bench_engines.py [--small WxH] [--no-build] [--trace] [--pipes N]
     .venv/bin/python bench/bench_engines.py --full 320x240 640x480 [--aa rgss4] [--full-build]
Cold builds go to a temporary AKCEL_BUILD_DIR, never touching build/compiled.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from model.scenes import load_scene  # noqa: E402
from sim import rtl_pipeline as rp  # noqa: E402
from sim.board_memory import BoardMemoryConfig  # noqa: E402
from sim.driver import plan_pass  # noqa: E402

# row misses are not modelled by the compiled harness: both engines run the same timing
MEMORY = BoardMemoryConfig(row_miss_cycles=0)


def _size(text: str) -> tuple[int, int]:
    w, h = text.lower().split("x")
    return int(w), int(h)


def run_frame(size, engine, pipes=1, vcd=None):
    plan = plan_pass(load_scene("gouraud_fan", size=size), pipes=pipes)
    t0 = time.perf_counter()
    run = rp.run_top(plan, engine=engine, memory=MEMORY, vcd=vcd)
    wall = time.perf_counter() - t0
    return run, wall


def speed(args):
    print(f"== engine speed, Gouraud top (gouraud_fan), pipes={args.pipes}")
    # warm the compiled build first, so its time is not in the run figures
    run_frame((8, 6), "compiled", args.pipes)
    size = _size(args.small)
    runs = {}
    for engine in ("pysim", "compiled"):
        run, wall = run_frame(size, engine, args.pipes)
        cyc = run.counters["active_cycles"]
        runs[engine] = run
        print(
            f"{engine:>9} {size[0]}x{size[1]}: {cyc} cycles in {run.seconds:.3f} s "
            f"(call {wall:.2f} s) = {cyc / run.seconds:,.0f} cycles/s"
        )
    p, c = runs["pysim"], runs["compiled"]
    same = np.array_equal(p.frame, c.frame)
    ratio = (c.counters["active_cycles"] / c.seconds) / (p.counters["active_cycles"] / p.seconds)
    print(
        f"  compiled/pysim speed ratio {ratio:,.0f}x; same frame: {same}; cycles "
        f"{p.counters['active_cycles']} vs {c.counters['active_cycles']}"
    )
    for big in args.big:
        size = _size(big)
        run, wall = run_frame(size, "compiled", args.pipes)
        cyc = run.counters["active_cycles"]
        print(
            f" compiled {size[0]}x{size[1]}: {cyc} cycles in {run.seconds:.2f} s "
            f"(call {wall:.2f} s, with driver and readback) = {cyc / run.seconds:,.0f} cycles/s"
        )


def _child_cpu() -> float:
    import resource

    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


@contextlib.contextmanager
def _empty_build_dir():
    """A temporary, empty AKCEL_BUILD_DIR for a cold build (removed afterwards); yields it."""
    old = os.environ.get("AKCEL_BUILD_DIR")
    tmp = tempfile.mkdtemp(prefix="akcel_bench_build_")
    os.environ["AKCEL_BUILD_DIR"] = tmp
    try:
        yield Path(tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
        if old is None:
            os.environ.pop("AKCEL_BUILD_DIR", None)
        else:
            os.environ["AKCEL_BUILD_DIR"] = old


def build_times(args, trace: bool):
    from hdl.top import AcceleratorTop, MultiPipeTop
    from sim.compiled import compile_component

    kind = "tracing" if trace else "plain"
    name = f"akcel_top{args.pipes}"

    def dut():
        return AcceleratorTop() if args.pipes == 1 else MultiPipeTop(pipes=args.pipes)

    with _empty_build_dir() as tmp:
        t0, c0 = time.perf_counter(), _child_cpu()
        model = compile_component(dut(), name, trace=trace)
        cold, cold_cpu = time.perf_counter() - t0, _child_cpu() - c0
        shutil.rmtree(model.build_dir)  # an RTL change: the runtime stays, the model goes
        for f in (tmp / "compiled" / "_quick").glob("*"):
            f.unlink()
        t0, c0 = time.perf_counter(), _child_cpu()
        model = compile_component(dut(), name, trace=trace)
        rebuild, rebuild_cpu = time.perf_counter() - t0, _child_cpu() - c0
        t0 = time.perf_counter()
        compile_component(dut(), name, trace=trace)
        cached = time.perf_counter() - t0
    print(
        f"== {kind} build of {name}: cold {cold:.1f} s ({cold_cpu:.1f} s CPU of Verilator "
        f"and g++), after an RTL change {rebuild:.1f} s ({rebuild_cpu:.1f} s CPU), "
        f"cached {cached:.2f} s (quick key)"
    )


def full_top(args):
    """The full accelerator top (the demo scene's TopConfig) on the compiled engine:
    clocks per second of wall time and per CPU second of the harness (the machine is
    shared: CPU seconds are the figure that does not move with the load)."""
    from sim.scene_driver import plan_any

    print(f"== full top on the compiled engine: demo, --aa {args.aa}")
    warm = plan_any(load_scene("demo", size=(16, 12), aa=args.aa))
    t0, c0 = time.perf_counter(), _child_cpu()
    from sim.compiled import compile_component

    model = compile_component(rp.build_top(warm), rp.top_name(warm), progress=True)
    print(
        f"  build of {rp.top_name(warm)}: {time.perf_counter() - t0:.1f} s "
        f"({_child_cpu() - c0:.1f} s CPU), {'built now' if model.built else 'cached'}"
        + (f"; it took {model.build_seconds:.1f} s when built" if model.build_seconds else "")
    )
    for text in args.full:
        size = _size(text)
        plan = plan_any(load_scene("demo", size=size, aa=args.aa))
        c0 = _child_cpu()
        run = rp.run_scene(plan, engine="compiled")
        cpu = _child_cpu() - c0
        cyc = run.counters["active_cycles"]
        print(
            f"  {size[0]}x{size[1]}: {cyc} clocks in {run.seconds:.2f} s = "
            f"{cyc / run.seconds:,.0f} clocks/s ({cpu:.2f} s CPU = {cyc / cpu:,.0f} clocks "
            f"per CPU second; load average {os.getloadavg()[0]:.1f})"
        )


def full_build(args):
    """A cold build of the full top (empty AKCEL_BUILD_DIR: Verilator's runtime too)."""
    from sim.compiled import compile_component
    from sim.scene_driver import plan_any

    plan = plan_any(load_scene("demo", size=(16, 12), aa=args.aa))
    with _empty_build_dir():
        t0, c0 = time.perf_counter(), _child_cpu()
        model = compile_component(rp.build_top(plan), rp.top_name(plan))
        wall, cpu = time.perf_counter() - t0, _child_cpu() - c0
    print(
        f"== cold build of the full top {rp.top_name(plan)}: {wall:.1f} s "
        f"(Verilator, yosys and g++ in it: {model.build_seconds or 0:.1f} s; {cpu:.1f} s CPU "
        f"of child processes; load average {os.getloadavg()[0]:.1f})"
    )


def waveform_cost(args):
    """Seconds of a run without and with a dump of cycles 100:600, both engines."""
    from hdl.top import AcceleratorTop
    from sim.compiled import run_engine
    from sim.memory import MemoryModel

    size = _size(args.small)
    plan = plan_pass(load_scene("gouraud_fan", size=size))
    print(f"== windowed waveform (cycles 100:600), Gouraud top {size[0]}x{size[1]}")
    with tempfile.TemporaryDirectory() as tmp:
        for engine in ("pysim", "compiled"):
            times = []
            for vcd in (None, str(Path(tmp) / f"{engine}.vcd")):
                dut = AcceleratorTop(plan.fmt)
                init = plan.memory_init.astype(np.uint64)
                mem = MemoryModel(dut.ext, plan.layout.words, MEMORY.memory_config(4), init=init)
                extra = {"vcd": vcd, "vcd_window": (100, 600)} if vcd else {}
                if engine == "compiled":  # build both variants first: time runs only
                    run_engine(
                        engine,
                        dut,
                        {"cmd": plan.pipe_words[0]},
                        {},
                        name="akcel_top1",
                        memories=[mem],
                        wait_for={"idle": 1},
                        max_cycles=10**7,
                        **extra,
                    )
                    dut = AcceleratorTop(plan.fmt)
                    mem = MemoryModel(
                        dut.ext, plan.layout.words, MEMORY.memory_config(4), init=init
                    )
                t0 = time.perf_counter()
                run = run_engine(
                    engine,
                    dut,
                    {"cmd": plan.pipe_words[0]},
                    {},
                    name="akcel_top1",
                    memories=[mem],
                    wait_for={"idle": 1},
                    max_cycles=10**7,
                    **extra,
                )
                wall = time.perf_counter() - t0
                times.append(getattr(run, "seconds", 0.0) or wall)
            mb = (Path(tmp) / f"{engine}.vcd").stat().st_size / 1e6
            print(
                f"{engine:>9}: {run.cycles} cycles, {times[0]:.3f} s without a dump, "
                f"{times[1]:.3f} s with the window ({mb:.2f} MB)"
            )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--small", default="24x18", help="the frame both engines run (WxH)")
    ap.add_argument("--big", nargs="*", default=["320x240", "640x480"], help="compiled-only frames")
    ap.add_argument("--pipes", type=int, default=1, choices=(1, 2, 4))
    ap.add_argument("--no-build", action="store_true", help="skip the build-time figures")
    ap.add_argument("--trace", action="store_true", help="also the tracing build and dumps")
    ap.add_argument(
        "--full",
        nargs="*",
        metavar="WxH",
        help="only the full top on the demo scene at these sizes (default 320x240)",
    )
    ap.add_argument("--aa", default="rgss4", help="AA mode of the --full runs")
    ap.add_argument(
        "--full-build", action="store_true", help="with --full: also a cold build of the full top"
    )
    args = ap.parse_args(argv)
    if args.full is not None:
        args.full = args.full or ["320x240"]
        full_top(args)
        if args.full_build:
            full_build(args)
        return
    speed(args)
    if not args.no_build:
        build_times(args, trace=False)
        if args.trace:
            build_times(args, trace=True)
    if args.trace:
        waveform_cost(args)


if __name__ == "__main__":
    main()
