"""What makes the compiled engine fast, and that none of it changes a run.

- The engine Verilates an optimised Verilog form (``sim.compiled.ENGINE_VERILOG_PASSES``:
  Yosys ``opt_dff`` turns Amaranth's next-value muxes into enable flip-flops, so a stalled
  pipeline's datapath is no longer logic "that depends on an input", which Verilator
  re-runs on every ``eval()``). Both forms must run cycle for cycle alike, and like pysim.
- The harness evaluates the model twice a clock (the clock falls with the next inputs).
- The C++ is compiled in size-limited units, several at a time.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_streams import AddPipe, Item

import sim.compiled as compiled
from model.errors import AkcelError
from sim.compiled import compile_component
from sim.streams import pack, run_streams


def test_both_verilog_forms_and_pysim_run_alike(monkeypatch):
    rng = np.random.default_rng(11)
    items = pack(Item, {"a": rng.integers(0, 256, 120), "b": rng.integers(-256, 256, 120)})
    kw = dict(seed=5, valid_prob=0.55, ready_prob=0.6)
    ref = run_streams(AddPipe(), {"i": items}, {"o": 120}, **kw)
    runs = {}
    for form in ("opt", "amaranth"):
        monkeypatch.setenv("AKCEL_ENGINE_VERILOG", form)
        model = compile_component(AddPipe(), "addpipe_form")
        text = next(model.build_dir.glob("addpipe_form.v")).read_text()
        runs[form] = (model.run({"i": items}, {"o": 120}, **kw), text, model.build_dir)
    (opt, opt_v, opt_dir), (ama, ama_v, ama_dir) = runs["opt"], runs["amaranth"]
    assert opt_dir != ama_dir  # the form is part of the cache key
    # the optimised form writes enable flip-flops, Amaranth's none (its muxes are comb)
    assert "always @*" in ama_v and "always @*" not in opt_v
    assert "else if (" in opt_v
    for run in (opt, ama):
        assert run.outputs == ref.outputs
        assert run.out_cycles == ref.out_cycles
        assert run.in_cycles == ref.in_cycles
        assert run.cycles == ref.cycles


def test_function_inputs_are_not_ports():
    # Yosys writes $pmux cells as Verilog functions with "input" lines of their own
    text = """module top(a, y);
  input [3:0] a;
  output [1:0] y;
  function [1:0] pick;
    input [1:0] a;
    input [3:0] b;
    input [1:0] s;
    pick = s[0] ? b[1:0] : a;
  endfunction
  assign y = pick(a[1:0], a, a[3:2]);
endmodule
"""
    ports = compiled.verilog_ports(text, "top")
    assert {n: (p.direction, p.width) for n, p in ports.items()} == {
        "a": ("input", 4),
        "y": ("output", 2),
    }


def test_bad_verilog_form_is_named(monkeypatch):
    monkeypatch.setenv("AKCEL_ENGINE_VERILOG", "fast")
    pipe = AddPipe()
    pipe._MustUse__silence = True  # refused before it is elaborated
    with pytest.raises(AkcelError, match="AKCEL_ENGINE_VERILOG='fast'.*'opt' or 'amaranth'"):
        compile_component(pipe, "addpipe_form")
    monkeypatch.setenv("AKCEL_ENGINE_VERILOG", "opt")
    # waveform builds keep Amaranth's export (every signal under its own name)
    assert compiled._engine_verilog_form(trace=True) == "amaranth"


def test_units_cover_every_file_within_the_limit():
    sizes = {f"f{k}.cpp": s for k, s in enumerate([900, 700, 650, 400, 300, 120, 80, 2500])}
    files = sorted(sizes)
    groups = compiled._pack(files, sizes, 1000)
    assert sorted(f for g in groups for f in g) == files
    assert len(groups) == -(-sum(sizes.values()) // 1000)
    big = [g for g in groups if "f7.cpp" in g]
    assert big == [["f7.cpp"]] or sum(sizes[f] for f in big[0]) <= 2500 + 1000
    loads = sorted(sum(sizes[f] for f in g) for g in groups)
    assert loads[-1] <= max(2500, 1000) + 1000
    assert compiled._pack([], sizes, 1000) == []
    assert compiled._pack(["f5.cpp"], sizes, 1000) == [["f5.cpp"]]


def test_build_jobs(monkeypatch):
    monkeypatch.setenv("AKCEL_BUILD_JOBS", "3")
    assert compiled._build_jobs() == 3
    monkeypatch.setenv("AKCEL_BUILD_JOBS", "0")
    with pytest.raises(AkcelError, match="AKCEL_BUILD_JOBS='0'"):
        compiled._build_jobs()
    monkeypatch.delenv("AKCEL_BUILD_JOBS")
    assert compiled._build_jobs() >= 1


def test_harness_evaluates_twice_a_clock():
    # the generated harness: one eval() with the clock high, one with the clock low and
    # the next inputs (a tracing build keeps its own clock handling for the VCD time axis)
    model = compile_component(AddPipe(), "toy_addpipe")
    text = (model.build_dir / "harness.cc").read_text()
    loop = text[text.index("for (;;) {") :]
    body = loop[: loop.index("cycle++;")]
    assert body.count("top->eval();") == 2 + 1  # + the wait_for check at the loop's top
    assert "= 1; top->eval();" in body and "= 0; top->eval();" not in body
