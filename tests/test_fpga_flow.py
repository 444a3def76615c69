"""sim.fpga.synth_block's plumbing with stand-in tools (quick): the nextpnr options given
with ``pnr_args`` reach nextpnr, ``reuse_netlist`` places an earlier netlist again without
running Yosys, and the wrapper's port-register figures are kept beside the netlist (Yosys-only
reports subtract them). The real tools run in tests/test_fpga_blocks.py (slow, synth)."""

from __future__ import annotations

import json
import sys

import pytest

import sim.fpga as fpga
from model.errors import AkcelError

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
    assert again["routed"] is True and again["placement_fmax_mhz"] is None

    # --no-route: nextpnr's figure is the estimate after placement, never reported as fmax
    placed = fpga.synth_block(
        "dxt1",
        None,
        "ecp5-25k",
        out,
        progress=False,
        pnr_args=("--no-route",),
        reuse_netlist=True,
    )
    assert placed["routed"] is False and placed["fmax_mhz"] is None
    assert placed["placement_fmax_mhz"] == 150.5 and placed["meets_constraint"] is False
    assert again["nextpnr_args"] == ["--no-tmdriv", "--router", "router2"]

    # a Yosys-only row loses exactly the wrapper's LUTs and port registers
    res = fpga.without_wrapper({"luts": 130, "ffs": 200}, out, "dxt1")
    assert res["block_luts"] == 130 - wrapper["overhead_luts"]
    assert res["block_ffs"] == 200 - 70 - wrapper["out_bits"] - wrapper["overhead_ffs"] - 1


def test_ecp5_reset_goes_through_a_global_buffer(monkeypatch, tmp_path):
    _fake_tools(monkeypatch, tmp_path)
    ecp5 = fpga.synth_block("combine", None, "ecp5-25k", tmp_path / "e", progress=False)
    il = (tmp_path / "e" / "top.il").read_text()
    # one DCCA, its input the registered reset pin, its output the block's reset
    assert il.count("cell \\DCCA ") == 1
    dcca = il[il.index("cell \\DCCA ") :].split("end", 1)[0]
    assert "connect \\CLKI \\rst_reg " in dcca and "connect \\CE 1'1" in dcca
    reset = dcca.split("connect \\CLKO ")[1].split()[0]
    # the DCCA's output drives the flip-flops' resets (as an $sdff's SRST or a reset mux)
    assert il.count(reset) > 3
    assert ecp5["wrapper"]["reset"] == "global" and "DCCA" in ecp5["wrapper"]["what"]
    assert json.loads((tmp_path / "e" / "wrapper.json").read_text())["reset"] == "global"
    ice40 = fpga.synth_block("combine", None, "ice40-hx8k", tmp_path / "i", progress=False)
    assert "DCCA" not in (tmp_path / "i" / "top.il").read_text()
    assert ice40["wrapper"]["reset"] == "fabric"


def test_global_reset_needs_ecp5():
    from amaranth.back import rtlil

    from hdl.registry import get_block

    w = fpga.RegisteredWrapper(get_block("combine").build(), reset="global")
    w.block._MustUse__silence = True  # refused before it is elaborated
    with pytest.raises(AkcelError, match="reset='global' needs an ECP5 platform"):
        rtlil.convert(w, name="top", ports=w.port_map(), platform=None)
    block = get_block("combine").build()
    block._MustUse__silence = True
    with pytest.raises(AkcelError, match="reset='board'"):
        fpga.RegisteredWrapper(block, reset="board")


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
    assert "fits the LFE5U-85F-6BG381C on Yosys's counts" in printed


#: a nextpnr stand-in that prints a real run's phases (lines taken from an LFE5U-85F log),
#: pauses inside HeAP and routing, and checks from inside that its log lines are already
#: on disk while it runs (the log was empty until nextpnr ended, before)
FAKE_PROGRESS = """
import json, sys, time
from pathlib import Path
def say(line, pause=0.0):
    print(line, file=sys.stderr)
    time.sleep(pause)
def on_disk(text):
    for _ in range(100):
        if text in Path("nextpnr.log").read_text():
            return True
        time.sleep(0.05)
    return False
if "yosys" in sys.argv[0]:
    log = Path("yosys.log").open("w", buffering=1)
    log.write("2.45. Executing TECHMAP pass (map to technology primitives).\\n")
    log.write("2.46. Executing ABC9 pass.\\n2.46.20.5. Executing ABC9.\\n")
    time.sleep(1.0)
    Path("top.json").write_text("{}")
    Path("stat.json").write_text(json.dumps({"design": {"num_cells_by_type": {"LUT4": 9}}}))
    sys.exit(0)
say("Info: Logic utilisation before packing:")
say("Info: Packing IOs..")
say("Info: Creating initial analytic placement for 13976 cells, random placement wirelen = 1.")
say("Info: Running main analytical placer, max placement attempts per cell = 92412012.")
for it, solved, legal in ((1, 4762, 410299), (2, 17841, 218919), (3, 27740, 230000)):
    say(f"Info:     at iteration #{it}, type ALL: wirelen solved = {solved}, spread = 1, "
        f"legal = {legal}; time = 7.79s")
Path("streamed.txt").write_text(str(on_disk("at iteration #3, type ALL")))
time.sleep(0.6)
say("Info: HeAP Placer Time: 166.34s")
say("Info: Running simulated annealing placer for refinement.")
say("Info:   at iteration #5: temp = 0.000000, timing cost = 3518, wirelen = 94465")
say("Info: SA placement time 632.08s")
say("Info: Max frequency for clock '$glbnet$clk': 67.07 MHz (FAIL at 125.00 MHz)")
say("Info: Routing 74272 arcs.")
say("Info:      40000 |     4073      35926 |  161   839 |     48115|       4.62     127.73|", 0.6)
say("Info: Routing complete.")
say("Info: Max frequency for clock '$glbnet$clk': 93.15 MHz (FAIL at 125.00 MHz)")
Path("report_nextpnr.json").write_text(json.dumps({
    "fmax": {"$glbnet$clk": {"achieved": 93.15, "constraint": 125.0}},
    "utilization": {"TRELLIS_COMB": {"used": 101, "available": 83640}}, "critical_paths": []}))
"""


def test_progress_names_the_phase_and_streams_the_log(monkeypatch, tmp_path, capsys):
    script = tmp_path / "fake_tool.py"
    script.write_text(FAKE_PROGRESS)
    bins = {
        t: [
            sys.executable,
            "-c",
            f"import sys; sys.argv[0] = {t!r}; exec(open({str(script)!r}).read())",
        ]
        for t in ("yosys", "nextpnr")
    }
    monkeypatch.setattr(fpga, "_tool", lambda name: bins["yosys" if "yosys" in name else "nextpnr"])
    monkeypatch.setattr(fpga, "PROGRESS_SECONDS", 0.25)
    out = tmp_path / "run"
    rep = fpga.synth_block("dxt1", None, "ecp5-85k", out, progress=True)
    assert rep["fmax_mhz"] == 93.15
    # nextpnr's lines reached nextpnr.log while nextpnr was still running
    assert (out / "streamed.txt").read_text() == "True"
    printed = capsys.readouterr().out
    # Yosys: the step of synth_ecp5 it is in, read from its -l log
    assert "step 46 of ~53: ABC9 pass" in printed and "2.46.20.5 ABC9" in printed
    # nextpnr: every phase, HeAP's progress towards its stopping rule, routing arcs left,
    # and the fmax estimates after placement and after routing
    for phase in ("packing", "HeAP placer", "SA refinement", "routing (router1)"):
        assert f"LFE5U-85F-6BG381C: {phase}" in printed, phase
    assert "iteration 3 (type ALL), wirelength solved/legal 0.12 (stops at 0.80), 1/5" in printed
    assert "48115 of 74272 arcs left (35 % routed)" in printed
    assert "fmax estimate 67.07 MHz after placement" in printed
    assert "fmax estimate 93.15 MHz after routing" in printed


def test_progress_of_router2_and_errors():
    tr = fpga.ToolProgress("nextpnr")
    assert tr.feed("Info: Running router2...") == "routing (router2)"
    assert tr.feed("Info:     iter=4 wires=5727 overused=66 overuse=67 archfail=NA") is None
    assert tr.status() == "routing (router2): iteration 4, 66 overused wires of 5727 used"
    assert tr.feed("ERROR: Unable to place cell 'dut.x', no BELs remaining").startswith("ERROR")
