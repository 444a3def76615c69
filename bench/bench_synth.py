"""Compiled-engine speed against pysim, and the FPGA synthesis table.

    .venv/bin/python bench/bench_synth.py              # engine figures + full table (minutes)
    .venv/bin/python bench/bench_synth.py --engine     # engine figures only
    .venv/bin/python bench/bench_synth.py --synth --targets ecp5-25k

Engine: the same seeded stream (random valid gaps and ready backpressure) through
Amaranth's pysim and through the Verilated build (``sim.compiled``); both must agree
item for item and cycle for cycle; prints cycles per second of each, and the build
time cold (fresh build folder, Verilator runtime included) and cached.
Synthesis: ``scripts/fpga_table.py`` (every block on every target, docs/fpga.md).
"""

from __future__ import annotations

import argparse
import os
import random
import resource
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))


def _child_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _cpu() -> float:
    return time.process_time() + _child_cpu()


def _engine_case(label, factory, name, width, n_pysim, n_compiled, vp=0.9, rp=0.8):
    from sim.compiled import compile_component
    from sim.streams import run_streams

    rng = random.Random(1)
    items = [rng.getrandbits(width) for _ in range(max(n_pysim, n_compiled))]
    kw = dict(seed=3, valid_prob=vp, ready_prob=rp)
    # CPU seconds as well as wall seconds: the figures stay meaningful on a busy machine
    t0, c0 = time.perf_counter(), time.process_time()
    ref = run_streams(factory(), {"i": items[:n_pysim]}, {"o": n_pysim}, **kw)
    t_py, c_py = time.perf_counter() - t0, time.process_time() - c0
    with tempfile.TemporaryDirectory() as tmp:
        old = os.environ.get("AKCEL_BUILD_DIR")
        os.environ["AKCEL_BUILD_DIR"] = tmp
        t0, c0 = time.perf_counter(), _cpu()
        compile_component(factory(), name)
        t_cold, c_cold = time.perf_counter() - t0, _cpu() - c0
        if old is None:
            del os.environ["AKCEL_BUILD_DIR"]
        else:
            os.environ["AKCEL_BUILD_DIR"] = old
    t0, c0 = time.perf_counter(), _cpu()
    model = compile_component(factory(), name)
    t_build, c_build = time.perf_counter() - t0, _cpu() - c0
    t0 = time.perf_counter()
    model = compile_component(factory(), name)
    t_warm = time.perf_counter() - t0
    small = model.run({"i": items[:n_pysim]}, {"o": n_pysim}, **kw)
    same = (
        small.outputs == ref.outputs
        and small.cycles == ref.cycles
        and small.out_cycles == ref.out_cycles
    )
    t0, c0 = time.perf_counter(), _cpu()
    big = model.run({"i": items[:n_compiled]}, {"o": n_compiled}, **kw)
    t_big, c_big = time.perf_counter() - t0, _cpu() - c0
    h0 = _child_cpu()
    model.run({"i": items[:n_compiled]}, {"o": n_compiled}, **kw)
    c_harness = _child_cpu() - h0
    print(f"{label}:")
    print(
        f"  pysim     {n_pysim:8d} items {ref.cycles:9d} cycles {t_py:7.2f} s wall "
        f"{c_py:7.2f} s CPU {ref.cycles / c_py:12,.0f} cycles per CPU second"
    )
    print(
        f"  compiled  {n_pysim:8d} items {small.cycles:9d} cycles, identical to pysim "
        f"(outputs, transfer cycles, cycle count): {same}"
    )
    print(
        f"  compiled  {n_compiled:8d} items {big.cycles:9d} cycles {t_big:7.2f} s wall "
        f"{c_big:7.2f} s CPU {big.cycles / c_big:12,.0f} cycles per CPU second end to end "
        f"(file I/O, packing); harness alone {big.cycles / max(c_harness, 1e-6):12,.0f}"
    )
    print(
        f"  build: cold {t_cold:.1f} s wall / {c_cold:.1f} s CPU (incl. the Verilator "
        f"runtime), with the runtime cached {t_build:.1f} s / {c_build:.1f} s CPU, "
        f"cache hit {t_warm:.2f} s"
    )
    return same


def engine() -> bool:
    from amaranth.hdl import Module, Shape, Signal, signed
    from amaranth.lib import data, stream, wiring
    from amaranth.lib.wiring import In, Out

    from hdl.pipe import PipeCtrl, delay
    from hdl.registry import RegistryError, get_block

    item = data.StructLayout({"a": 8, "b": signed(9)})
    total = data.StructLayout({"s": signed(11), "a": 8})

    class Toy(wiring.Component):
        def __init__(self):
            super().__init__({"i": In(stream.Signature(item)), "o": Out(stream.Signature(total))})

        def elaborate(self, platform):
            m = Module()
            ctl = PipeCtrl(m, self.i, self.o, depth=3)
            s1 = Signal(signed(10))
            with m.If(ctl.en):
                m.d.sync += s1.eq(self.i.payload.a + self.i.payload.b)
            m.d.comb += [
                self.o.payload.s.eq(
                    delay(m, ctl, s1, 2, "s") + delay(m, ctl, self.i.payload.b, 3, "b")
                ),
                self.o.payload.a.eq(delay(m, ctl, self.i.payload.a, 3, "a")),
            ]
            return m

    ok = _engine_case(
        "toy 3-stage pipeline (17-bit in, 19-bit out)", Toy, "bench_toy", 17, 5000, 1_000_000
    )
    for name, n_py in (("dxt1", 3000), ("combine", 3000), ("bump", 300)):
        try:
            block = get_block(name)
            comp = block.build()
        except RegistryError as exc:
            print(f"{name}: skipped ({exc})")
            continue
        width = Shape.cast(comp.signature.members["i"].signature.members["payload"].shape).width
        ok &= _engine_case(
            f"{name} ({block.summary})", block.build, f"bench_{name}", width, n_py, 200_000
        )
    return ok


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--engine", action="store_true", help="engine figures only")
    ap.add_argument("--synth", action="store_true", help="synthesis table only")
    ap.add_argument("--targets", help="comma-separated targets for the table")
    ap.add_argument("--blocks", help="comma-separated blocks for the table")
    args = ap.parse_args(argv)
    both = not args.engine and not args.synth
    ok = True
    if args.engine or both:
        ok = engine()
    if args.synth or both:
        import fpga_table

        extra = []
        if args.targets:
            extra += ["--targets", args.targets]
        if args.blocks:
            extra += ["--blocks", args.blocks]
        fpga_table.main(extra)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
