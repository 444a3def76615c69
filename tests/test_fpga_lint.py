"""The ECP5 netlist's lint (``akcel export BLOCK --target ecp5-*``, quick): Verilator is
given Yosys's declarations of every primitive the vendor forms instantiate, MULT18X18D from
``cells_bb.v`` and DP16KD, which Yosys keeps in ``cells_sim.v``, so a netlist that uses
:class:`hdl.bram.BlockRAM` lints without errors, and a primitive with no declaration is
still an error (the check is not vacuous)."""

from __future__ import annotations

import pytest
from amaranth.back import verilog

from hdl.bram import BlockRAM
from hdl.dsp import ECP5Synthesis
from sim.fpga import ToolMissing, lint_verilog


def _lint(tmp_path, component, blackboxes=True):
    (tmp_path / "ram.v").write_text(
        verilog.convert(component, name="ram", platform=ECP5Synthesis())
    )
    try:
        return lint_verilog(tmp_path / "ram.v", "ram", blackboxes=blackboxes)
    except ToolMissing as exc:  # pragma: no cover - the venv ships Verilator and Yosys
        pytest.fail(str(exc))


def test_block_ram_netlist_lints_against_yosys_declarations(tmp_path):
    ram = BlockRAM(width=40, depth=128, granularity=20, read_ports=2)
    lint = _lint(tmp_path, ram)
    assert (tmp_path / "ram.v").read_text().count("DP16KD #(") == ram.blocks == 4
    assert lint["clean"] and not lint["errors"], lint


def test_undeclared_primitive_is_a_lint_error(tmp_path):
    lint = _lint(tmp_path, BlockRAM(width=8, depth=16), blackboxes=False)
    assert not lint["clean"] and any("DP16KD" in e for e in lint["errors"]), lint
