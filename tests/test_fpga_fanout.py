"""sim.fpga.largest_nets: the nets with the most sinks in a Yosys JSON netlist, with a
public name, the driver's type and the sinks per pin (a hand-made netlist)."""

from __future__ import annotations

from sim.fpga import largest_nets


def _netlist():
    cells = {
        "ff_en": {
            "type": "TRELLIS_FF",
            "port_directions": {"Q": "output", "DI": "input"},
            "connections": {"Q": [10], "DI": [2]},
        },
        "lut": {
            "type": "LUT4",
            "port_directions": {"Z": "output", "A": "input", "B": "input"},
            "connections": {"Z": [11], "A": [10], "B": [3]},
        },
    }
    for k in range(5):  # five flip-flops enabled by net 11, three of them also read net 10
        cells[f"ff{k}"] = {
            "type": "TRELLIS_FF",
            "port_directions": {"Q": "output", "CE": "input", "DI": "input"},
            "connections": {"Q": [20 + k], "CE": [11], "DI": [10 if k < 3 else 3]},
        }
    return {
        "modules": {
            "sub": {"cells": {}, "netnames": {}},
            "top": {
                "attributes": {"top": "00000000000000000000000000000001"},
                "ports": {
                    "clk": {"direction": "input", "bits": [2]},
                    "a": {"direction": "input", "bits": [3]},
                },
                "cells": cells,
                "netnames": {
                    "$auto$11": {"bits": [11]},
                    "dut.stage_en": {"bits": [11]},
                    "dut.valid": {"bits": [10]},
                    "dut.valid_copy_long_name": {"bits": [10]},
                    "a": {"bits": [3]},
                },
            },
        }
    }


def test_largest_nets_ranks_names_and_counts():
    rows = largest_nets(_netlist(), 3)
    assert [r["net"] for r in rows] == ["dut.stage_en", "dut.valid", "a"]
    assert rows[0] == {
        "net": "dut.stage_en",
        "driver": "LUT4",
        "sinks": 5,
        "by_pin": {"TRELLIS_FF.CE": 5},
    }
    assert rows[1]["sinks"] == 4 and rows[1]["driver"] == "TRELLIS_FF"
    assert rows[1]["by_pin"] == {"TRELLIS_FF.DI": 3, "LUT4.A": 1}
    assert rows[2]["driver"] == "port" and rows[2]["sinks"] == 3


def test_largest_nets_of_an_empty_netlist():
    assert largest_nets({"modules": {}}) == []
