"""FPGA synthesis of the accelerator top (issue 8's top targets): prints the table.

    .venv/bin/python bench/bench_synth_top.py                       # top + top_gouraud, ecp5-85k
    .venv/bin/python bench/bench_synth_top.py --blocks top --targets ecp5-85k
    .venv/bin/python bench/bench_synth_top.py --reports-only        # table from earlier runs

Each block is synthesized with ``sim.fpga.synth_block`` (every port registered, Yosys
``synth_ecp5`` then nextpnr) into ``out/synth/<block>-<target>/``, one at a time (the
tops take tens of minutes on a shared 2-core machine). A run whose place-and-route fails
(or that is skipped with ``--reports-only`` and has only the Yosys step) is reported from
Yosys's cell counts (``stat.json``) instead, marked ``yosys``.

The table: fmax (nextpnr's estimate, speed grade 6), LUT4s (nextpnr TRELLIS_COMB; from
Yosys: ``sim.fpga.yosys_resources``, a CCU2C carry cell counts as 2, a 16x4 distributed
RAM as its 6 LUTs), FFs, DSPs
(MULT18X18D), BRAMs (DP16KD), whether it fits the device and meets the issue's 100 MHz
for the top, and the critical path. The last lines estimate ``pipes=4``
(:class:`hdl.top.MultiPipeTop`): four copies of one pipe (each with its own memory
arbiter and memory channel, so no shared arbiter is added) plus the multi-pipe top's
idle AND and 32-bit active-cycle counter, against the ECP5 parts.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: the issue's target for the top with pipes=1
TOP_FMAX_MHZ = 100.0


def load_result(out: Path, block: str, target: str) -> dict | None:
    """The report of an earlier run, or Yosys's counts if only synthesis finished."""
    from sim.fpga import overused_resources, without_wrapper, yosys_resources

    rep = out / "report.json"
    if rep.exists():
        r = json.loads(rep.read_text())
        r["source"] = "nextpnr"
        return r
    stat = out / "stat.json"
    if stat.exists() and stat.stat().st_size:
        r = {"block": block, "target": target, "fmax_mhz": None, "critical_path": None}
        r.update(yosys_resources(json.loads(stat.read_text())))
        # the wrapper's port registers and XOR tree, as synth_block subtracts them
        r = without_wrapper(r, out, block)
        r["source"] = "yosys"
        r["note"] = "place-and-route did not finish: Yosys cell counts"
        log = out / "nextpnr.log"
        if log.exists():
            over = overused_resources(log.read_text())
            if over:
                r["note"] = "nextpnr: does not fit the device: " + ", ".join(over)
        return r
    return None


def fits(r: dict, part: str) -> str:
    from sim.fpga import ecp5_fit

    over = ecp5_fit(r, part)
    return "yes" if not over else "no (" + ", ".join(over) + ")"


def part_of(target: str) -> str:
    return {"ecp5-25k": "LFE5U-25F", "ecp5-85k": "LFE5U-85F"}.get(target, "LFE5U-85F")


def print_table(rows: list[dict]) -> None:
    head = (
        f"{'block':14s} {'target':9s} {'fmax MHz':>9s} {'LUT4':>7s} {'FF':>7s} {'DSP':>4s} "
        f"{'BRAM':>4s}  {'from':7s} {'fits':>4s}  {'>=100':5s} critical path"
    )
    print(head)
    print("-" * len(head))
    for r in rows:
        fmax = r.get("fmax_mhz")
        cp = r.get("critical_path") or {}
        path = (
            f"{cp['delay_ns']} ns, {cp['logic_levels']} levels: "
            f"{cp['start_signal']} -> {cp['end_signal']}"
            if cp
            else r.get("note", "")
        )
        meets = "-" if fmax is None else ("yes" if fmax >= TOP_FMAX_MHZ else "NO")
        print(
            f"{r['block']:14s} {r['target']:9s} {fmax if fmax is not None else '-':>9} "
            f"{r['luts']:>7} {r['ffs']:>7} {r['dsps']:>4} {r['brams']:>4}  "
            f"{r['source']:7s} {fits(r, part_of(r['target'])):>4s}  {meets:5s} {path}"
        )


def print_pipes4(one: dict) -> None:
    """pipes=4 from one pipe's figures (the wrapper's port registers taken out)."""
    from sim.fpga import ECP5_PARTS, multi_pipe_estimate

    est = multi_pipe_estimate(one, 4)
    per = est["per_pipe"]
    print(
        f"\npipes=4 estimate from {one['block']} on {one['target']} ({one['source']}, port "
        f"registers taken out): 4 x ({per['luts']} LUT4, {per['ffs']} FF, "
        f"{per['dsps']} DSP, {per['brams']} BRAM) + multi-pipe logic = {est['luts']} LUT4, "
        f"{est['ffs']} FF, {est['dsps']} DSP, {est['brams']} BRAM; four memory channels"
    )
    for part in ECP5_PARTS:
        over = est["fits"][part]
        print(f"  {part}: fits {'yes' if not over else 'no (' + ', '.join(over) + ')'}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--blocks", default="top,top_gouraud", help="registry names, comma-separated")
    ap.add_argument("--targets", default="ecp5-85k", help="comma-separated")
    ap.add_argument("--out", default=str(ROOT / "out" / "synth"), help="parent folder")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--reports-only", action="store_true", help="no synthesis: earlier runs")
    ap.add_argument("--nextpnr-args", default="", help="extra nextpnr options, e.g. --no-tmdriv")
    ap.add_argument(
        "--reuse-netlist", action="store_true", help="place and route an earlier top.json again"
    )
    args = ap.parse_args(argv)

    from model.errors import AkcelError
    from sim.fpga import synth_block

    rows = []
    for target in args.targets.split(","):
        for block in args.blocks.split(","):
            out = Path(args.out) / f"{block}-{target}"
            if not args.reports_only:
                t0 = time.perf_counter()
                try:
                    synth_block(
                        block,
                        None,
                        target,
                        out,
                        seed=args.seed,
                        progress=True,
                        pnr_args=tuple(shlex.split(args.nextpnr_args)),
                        reuse_netlist=args.reuse_netlist,
                    )
                except AkcelError as exc:
                    print(f"{block} on {target}: {exc}", flush=True)
                print(f"{block} on {target}: {time.perf_counter() - t0:.0f} s", flush=True)
            r = load_result(out, block, target)
            if r is None:
                print(f"{block} on {target}: no result in {out}")
                continue
            rows.append(r)
    if not rows:
        return 1
    print()
    print_table(rows)
    for r in rows:
        if r["block"] in ("top", "top_gouraud"):
            print_pipes4(r)
    return 0


if __name__ == "__main__":
    sys.exit(main())
