"""scripts/fpga_table.py: docs/fpga.md from run folders (no synthesis here: the reports are
made up, the rules that turn them into rows, fit checks, targets and the pipes=4 estimate
are what is tested)."""

from __future__ import annotations

import importlib.util
import json
import os
from pathlib import Path

import pytest

from sim.fpga import ECP5_PARTS, ecp5_fit, multi_pipe_estimate, yosys_resources

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture()
def table(tmp_path, monkeypatch):
    spec = importlib.util.spec_from_file_location("fpga_table", ROOT / "scripts" / "fpga_table.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    build, synth = tmp_path / "build", tmp_path / "synth"
    build.mkdir()
    synth.mkdir()
    monkeypatch.setattr(mod, "BUILD", build)
    monkeypatch.setattr(mod, "RESULTS", build / "results.json")
    monkeypatch.setattr(mod, "LINT", build / "lint.json")
    monkeypatch.setattr(mod, "RUN_DIRS", (build, synth))
    monkeypatch.setattr(mod, "PAGE", tmp_path / "fpga.md")
    return mod, build, synth


def _report(block, target, fmax, luts, dsps=0, brams=0, part="LFE5U-25F-6BG381C", **kw):
    return {
        "block": block,
        "target": target,
        "part": part,
        "fmax_mhz": fmax,
        "luts": luts,
        "ffs": luts,
        "dsps": dsps,
        "brams": brams,
        "block_luts": luts - 10,
        "block_ffs": luts - 20,
        "wrapper": {"overhead_luts": 10},
        "critical_path": {
            "start_signal": "dut.a[0]",
            "end_signal": "dut.b[3]",
            "delay_ns": round(1000 / fmax, 3),
            "logic_levels": 7,
        },
        **kw,
    }


def _stat(cells):
    return {"design": {"num_cells_by_type": cells}}


def test_yosys_counts_fit_and_pipes4():
    res = yosys_resources(
        _stat({"LUT4": 100, "CCU2C": 10, "TRELLIS_DPR16X4": 2, "TRELLIS_FF": 7, "MULT18X18D": 3})
    )
    assert (res["luts"], res["ffs"], res["dsps"], res["brams"]) == (132, 7, 3, 0)
    assert ecp5_fit({"luts": 1, "dsps": 157}, "LFE5U-85F") == ["dsps 157/156"]
    assert ecp5_fit({"luts": 24_289, "dsps": 0}, "LFE5U-25F") == ["luts 24289/24288"]
    est = multi_pipe_estimate({"luts": 1000, "block_luts": 900, "ffs": 500, "dsps": 40, "brams": 3})
    assert est["per_pipe"]["luts"] == 900 and est["luts"] == 4 * 900 + 34
    assert est["dsps"] == 160 and est["brams"] == 12
    # 160 DSPs: over the 85F's 156, so no ECP5 holds it
    assert all(est["fits"][p] for p in ECP5_PARTS)
    assert not multi_pipe_estimate({"luts": 100, "ffs": 100, "dsps": 1, "brams": 0})["fits"][
        "LFE5U-25F"
    ]


def test_page_rows_targets_pipes4_and_lint(table):
    mod, build, synth = table
    # blocks: one meets 125 MHz on the 25F, one misses; the DXT1 lane LUT limit
    for rep in (
        _report("dxt1", "ecp5-25k", 200.0, 260),  # block_luts 250: exactly at the limit
        _report("gouraud", "ecp5-25k", 90.0, 9000),
    ):
        folder = build / f"{rep['block']}-{rep['target']}"
        folder.mkdir()
        (folder / "report.json").write_text(json.dumps(rep))
    # the Gouraud top placed and routed at 105 MHz on the 85F (a top bench folder)
    top_g = _report("top_gouraud", "ecp5-85k", 105.0, 16000, dsps=11, part="LFE5U-85F-6BG381C")
    (synth / "top_gouraud-ecp5-85k").mkdir()
    (synth / "top_gouraud-ecp5-85k" / "report.json").write_text(json.dumps(top_g))
    # the full top: Yosys only, and nextpnr found too many multipliers
    full = synth / "top-ecp5-85k"
    full.mkdir()
    cells = {"LUT4": 40000, "CCU2C": 9000, "TRELLIS_FF": 68000, "MULT18X18D": 183, "DP16KD": 61}
    (full / "stat.json").write_text(json.dumps(_stat(cells)))
    (full / "nextpnr.log").write_text("Info:          MULT18X18D:     183/    156   117%\n")
    os.utime(full / "nextpnr.log", (1, 1))  # an old log: not "running"
    (build / "lint.json").write_text(
        json.dumps({"dxt1": {"warnings": {"WIDTHEXPAND": 12}, "defects": [], "errors": []}})
    )
    results = mod.collect_results()
    assert results["top/ecp5-85k"]["source"] == "yosys"
    assert results["top/ecp5-85k"]["luts"] == 40000 + 2 * 9000
    assert "MULT18X18D 183/156" in results["top/ecp5-85k"]["state"]
    text = mod.write_page(results, {}, json.loads((build / "lint.json").read_text()))
    assert (mod.PAGE).read_text() == text
    assert "| dxt1 | ecp5-25k | 200.0 | 260 | 10 |" in text
    assert "- dxt1 on LFE5U-25F-6BG381C: 200.0 MHz, target >= 125 MHz: **met**" in text
    assert "- dxt1 lane: 250 LUTs without the wrapper, 0 DSPs" in text
    assert "<= 250 LUTs and no DSP: **met**" in text
    assert "gouraud on LFE5U-25F-6BG381C: 90.0 MHz, target >= 125 MHz: **MISSED**" in text
    assert "dut.a[0] -> dut.b[3]" in text
    # the top table: the routed Gouraud top meets 100 MHz and fits; the full top does not fit
    top_rows = [ln for ln in text.splitlines() if ln.startswith("| top")]
    assert any(ln.startswith("| top_gouraud | ecp5-85k | nextpnr | 105.0 (met)") for ln in top_rows)
    full_row = next(ln for ln in top_rows if ln.startswith("| top | ecp5-85k"))
    assert "yosys" in full_row and "**no**: dsps 183/156" in full_row
    assert "top_gouraud (pipes=1) on LFE5U-85F: 105.0 MHz, fits" in text
    assert "fitting: **met**" in text.split("top_gouraud (pipes=1)")[1].splitlines()[0]
    assert "top (pipes=1) on LFE5U-85F: no fmax" in text
    # pipes=4 from each one-pipe top: 4 x (pipe without port registers) + 34 LUT4
    g4 = 4 * top_g["block_luts"] + 34
    assert f"**{g4} LUT4," in text and "fits an LFE5U-85F" in text
    full4 = text.split("`top` x 4")[1].splitlines()[0]
    assert "no ECP5 holds it" in full4 and f">= {4 * 183} multipliers" in full4
    assert "once one pipe fits the 85F (today it does not: dsps 183/156)" in full4
    assert "block | WIDTHEXPAND | defects | errors" in text and "| dxt1 | 12 | 0 | 0 |" in text
    # blocks without a result on the 25F are listed as not measured, not skipped silently
    assert "- accum on ecp5-25k: not measured" in text


def test_ice40_and_yosys_only_rows_and_top_seeds(table):
    from sim.fpga import target_fit

    mod, build, synth = table
    ice = {"SB_LUT4": 6000, "SB_CARRY": 900, "SB_DFFE": 2500, "SB_MAC16": 2, "SB_RAM40_4K": 3}
    res = yosys_resources(_stat(ice), "ice40")
    assert (res["luts"], res["ffs"], res["lcs_min"], res["dsps"], res["brams"]) == (
        6000,
        2500,
        6000,
        2,
        3,
    )
    assert target_fit(res, "ice40-up5k") == ["lcs 6000/5280"]
    assert target_fit(res, "ice40-hx8k") == ["dsps 2/0"]  # the HX8K has no multipliers
    # Yosys-only runs (no nextpnr log): one too big for the UP5K, one that fits the 85F
    for name, cells in (
        ("sampler-ice40-up5k", ice),
        ("pixel-ecp5-85k", {"LUT4": 2000, "CCU2C": 100, "TRELLIS_FF": 3000, "MULT18X18D": 7}),
    ):
        (build / name).mkdir()
        (build / name / "stat.json").write_text(json.dumps(_stat(cells)))
    # a routed iCE40 row, and the Gouraud top placed with seeds 1 and 2
    hx = _report("dxt1", "ice40-hx8k", 120.0, 425, part="iCE40HX8K-CT256")
    (build / "dxt1-ice40-hx8k").mkdir()
    (build / "dxt1-ice40-hx8k" / "report.json").write_text(json.dumps(hx))
    for folder, fmax in (("top_gouraud-ecp5-85k", 93.2), ("top_gouraud-ecp5-85k-s2", 97.5)):
        rep = _report("top_gouraud", "ecp5-85k", fmax, 16000, dsps=11, part="LFE5U-85F-6BG381C")
        (synth / folder).mkdir()
        (synth / folder / "report.json").write_text(json.dumps(rep))
    text = mod.write_page(mod.collect_results(), {})
    row = next(ln for ln in text.splitlines() if ln.startswith("| sampler | ice40-up5k"))
    assert "(6000)" in row and "(2500)" in row
    assert "does not fit the iCE40UP5K on Yosys's counts: lcs 6000/5280" in row
    row = next(ln for ln in text.splitlines() if ln.startswith("| pixel | ecp5-85k"))
    assert "(2200)" in row and "Yosys only (fits the LFE5U-85F on its counts)" in row
    assert "| dxt1 | ice40-hx8k | 120.0 | 425 |" in text
    seeds = text.split("## Other placement seeds")[1].split("##")[0]
    assert "| top_gouraud | ecp5-85k | 2 | 97.5 | 93.2 |" in seeds
    top_row = next(ln for ln in text.splitlines() if ln.startswith("| top_gouraud | ecp5-85k | n"))
    assert "93.2 (MISSED)" in top_row and "| yes (smallest: LFE5U-25F) |" in top_row


def test_stopped_top_shows_the_estimate_after_placement(table):
    """A top whose place-and-route was stopped while routing: its row says so, with
    nextpnr's estimate after placement (the only timing figure such a run has)."""
    mod, build, synth = table
    folder = synth / "top-ecp5-85k"
    folder.mkdir()
    cells = {"LUT4": 30000, "CCU2C": 7000, "TRELLIS_FF": 50000, "MULT18X18D": 137}
    (folder / "stat.json").write_text(json.dumps(_stat(cells)))
    log = folder / "nextpnr.log"
    log.write_text(
        "Info: Max frequency for clock '$glbnet$clk': 35.36 MHz (FAIL at 125.00 MHz)\n"
        "Info: Routing 325244 arcs.\n"
    )
    old = log.stat().st_mtime - 3600
    os.utime(log, (old, old))  # not a running run
    text = mod.write_page(mod.collect_results(), {})
    row = next(ln for ln in text.splitlines() if ln.startswith("| top | ecp5-85k"))
    assert "place and route stopped while routing (estimate after placement: 35.36 MHz)" in row


def test_placed_only_run_is_not_an_fmax(table):
    """A ``--no-route`` run (report.json with ``routed`` false): its row shows Yosys's
    counts and the estimate after placement, and the block gets no fmax."""
    mod, build, synth = table
    folder = build / "tmu-ecp5-25k"
    folder.mkdir()
    rep = _report("tmu", "ecp5-25k", 140.0, 7000, dsps=16, brams=16)
    rep.update(fmax_mhz=None, routed=False, placement_fmax_mhz=97.4)
    (folder / "report.json").write_text(json.dumps(rep))
    cells = {"LUT4": 5000, "CCU2C": 900, "TRELLIS_FF": 6000, "MULT18X18D": 16, "DP16KD": 16}
    (folder / "stat.json").write_text(json.dumps(_stat(cells)))
    (folder / "nextpnr.log").write_text(
        "Info: Max frequency for clock '$glbnet$clk': 97.40 MHz (FAIL at 125.00 MHz)\n"
    )
    text = mod.write_page(mod.collect_results(), {})
    row = next(ln for ln in text.splitlines() if ln.startswith("| tmu | ecp5-25k"))
    assert "placed only (nextpnr --no-route) (estimate after placement: 97.40 MHz)" in row
    assert "| - |" in row and "140.0" not in row
