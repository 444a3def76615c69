"""sim.fpga.synth_block's plumbing with stand-in tools (quick): the nextpnr options given
with ``pnr_args`` reach nextpnr, ``reuse_netlist`` places an earlier netlist again without
running Yosys, and the wrapper's port-register figures are kept beside the netlist (Yosys-only
reports subtract them). The real tools run in tests/test_fpga_blocks.py (slow, synth)."""

from __future__ import annotations

import json
import sys

import sim.fpga as fpga

FAKE = """
import json, sys
from pathlib import Path
args = sys.argv[1:]
Path("calls.log").open("a").write(json.dumps([{tool!r}] + args) + "\\n")
if {tool!r} == "yosys":
    Path("top.json").write_text("{{}}")
    Path("stat.json").write_text(json.dumps(
        {{"design": {{"num_cells_by_type": {{"LUT4": 90, "CCU2C": 5, "TRELLIS_FF": 200}}}}}}))
else:
    Path("report_nextpnr.json").write_text(json.dumps({{
        "fmax": {{"$glbnet$clk": {{"achieved": 150.5, "constraint": 125.0}}}},
        "utilization": {{"TRELLIS_COMB": {{"used": 101, "available": 24288}},
                         "TRELLIS_FF": {{"used": 200, "available": 24288}},
                         "MULT18X18D": {{"used": 0, "available": 28}},
                         "DP16KD": {{"used": 0, "available": 56}}}},
        "critical_paths": []}}))
"""


def _fake_tools(monkeypatch, tmp_path):
    bins = {}
    for tool in ("yosys", "nextpnr"):
        script = tmp_path / f"fake_{tool}.py"
        script.write_text(FAKE.format(tool=tool))
        bins[tool] = [sys.executable, str(script)]
    monkeypatch.setattr(fpga, "_tool", lambda name: bins["yosys" if "yosys" in name else "nextpnr"])


def _calls(out):
    return [json.loads(ln) for ln in (out / "calls.log").read_text().splitlines()]


def test_pnr_args_and_reused_netlist(monkeypatch, tmp_path):
    _fake_tools(monkeypatch, tmp_path)
    out = tmp_path / "run"
    rep = fpga.synth_block("dxt1", None, "ecp5-25k", out, progress=False)
    assert [c[0] for c in _calls(out)] == ["yosys", "nextpnr"]
    assert rep["fmax_mhz"] == 150.5 and rep["luts"] == 101 and rep["netlist_reused"] is False
    wrapper = json.loads((out / "wrapper.json").read_text())
    assert wrapper["in_bits"] == rep["wrapper"]["in_bits"] == 70
    assert wrapper["overhead_luts"] == rep["wrapper"]["overhead_luts"]

    (out / "calls.log").unlink()
    again = fpga.synth_block(
        "dxt1",
        None,
        "ecp5-25k",
        out,
        progress=False,
        pnr_args=("--no-tmdriv", "--router", "router2"),
        reuse_netlist=True,
    )
    calls = _calls(out)
    assert [c[0] for c in calls] == ["nextpnr"]  # no Yosys run
    pnr = calls[0]
    assert pnr[pnr.index("--router") + 1] == "router2" and "--no-tmdriv" in pnr
    assert again["netlist_reused"] is True and again["seconds"]["yosys"] == 0.0
    assert again["nextpnr_args"] == ["--no-tmdriv", "--router", "router2"]

    # a Yosys-only row loses exactly the wrapper's LUTs and port registers
    res = fpga.without_wrapper({"luts": 130, "ffs": 200}, out, "dxt1")
    assert res["block_luts"] == 130 - wrapper["overhead_luts"]
    assert res["block_ffs"] == 200 - 70 - wrapper["out_bits"] - wrapper["overhead_ffs"] - 1


def test_reuse_without_an_earlier_netlist_runs_yosys(monkeypatch, tmp_path):
    _fake_tools(monkeypatch, tmp_path)
    out = tmp_path / "fresh"
    rep = fpga.synth_block("dxt1", None, "ecp5-25k", out, progress=False, reuse_netlist=True)
    assert [c[0] for c in _calls(out)] == ["yosys", "nextpnr"]
    assert rep["netlist_reused"] is False


def test_yosys_only_stops_after_yosys(monkeypatch, tmp_path, capsys):
    from sim.cli import main

    _fake_tools(monkeypatch, tmp_path)
    out = tmp_path / "big"
    argv = ["synth", "dxt1", "--target", "ecp5-85k", "--out", str(out), "--yosys-only"]
    assert main([*argv, "--no-progress"]) == 0
    assert [c[0] for c in _calls(out)] == ["yosys"]
    assert not (out / "report.json").exists() and (out / "stat.json").exists()
    printed = capsys.readouterr().out
    # 90 LUT4 + 2 x 5 CCU2C = 100 LUT4-equivalents; the wrapper's XOR tree taken out
    overhead = json.loads((out / "wrapper.json").read_text())["overhead_luts"]
    assert "100 LUT4-equivalents, 200 FFs, 0 DSPs" in printed
    assert f"without the wrapper: {100 - overhead} LUT4" in printed
