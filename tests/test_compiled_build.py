"""The compiled engine's build: the quick cache key and the merging of identical modules.

- quick key: a cached build is found without generating RTLIL (seconds for the top), and
  only when the component's class, parameters and the package's sources are the same;
  anything it cannot fingerprint falls back to the RTLIL key.
- merging: modules that differ only in their names (one per instance in Amaranth's
  Verilog, e.g. the pipes of a MultiPipeTop) are compiled once, and the merged build runs
  cycle for cycle like pysim.
"""

from __future__ import annotations

import re

import numpy as np
import pytest
from amaranth.back import verilog
from amaranth.hdl import Module
from amaranth.lib import stream, wiring
from amaranth.lib.wiring import In, Out
from test_streams import AddPipe, Item, Sum

import sim.compiled as compiled
from sim.compiled import compile_component, merge_identical_modules
from sim.streams import pack, run_streams


class TwoPipes(wiring.Component):
    """Two independent copies of the toy pipeline (i0 -> o0, i1 -> o1)."""

    def __init__(self):
        super().__init__(
            {
                "i0": In(stream.Signature(Item)),
                "o0": Out(stream.Signature(Sum)),
                "i1": In(stream.Signature(Item)),
                "o1": Out(stream.Signature(Sum)),
            }
        )

    def elaborate(self, platform):
        m = Module()
        for k in range(2):
            m.submodules[f"pipe{k}"] = pipe = AddPipe()
            wiring.connect(m, wiring.flipped(getattr(self, f"i{k}")), pipe.i)
            wiring.connect(m, pipe.o, wiring.flipped(getattr(self, f"o{k}")))
        return m


def _modules(text):
    return re.findall(r"^module\s+(\S+)", text, re.M)


def test_identical_modules_are_merged_and_instances_kept():
    text = verilog.convert(TwoPipes(), name="two")
    merged, removed = merge_identical_modules(text, "two")
    assert removed == 1
    assert len(_modules(merged)) == len(_modules(text)) - 1
    # both instances remain, now of one module
    inst = re.findall(r"^\s+(\\\S+)\s+(pipe\d)\s*\(", merged, re.M)
    assert sorted(i for _m, i in inst) == ["pipe0", "pipe1"]
    assert len({m for m, _i in inst}) == 1
    # a design without copies is left as it is
    single = verilog.convert(AddPipe(), name="one")
    assert merge_identical_modules(single, "one") == (single, 0)


def test_merged_build_runs_like_pysim():
    rng = np.random.default_rng(7)
    ins = {
        f"i{k}": pack(Item, {"a": rng.integers(0, 256, 200), "b": rng.integers(-256, 256, 200)})
        for k in range(2)
    }
    kw = dict(seed=3, valid_prob=0.6, ready_prob=0.7)
    model = compile_component(TwoPipes(), "two_pipes")
    assert len(_modules((model.build_dir / "two_pipes.v").read_text())) == 2  # top + one pipe
    got = model.run(ins, {"o0": 200, "o1": 200}, **kw)
    ref = run_streams(TwoPipes(), ins, {"o0": 200, "o1": 200}, **kw)
    assert got.outputs == ref.outputs
    assert got.out_cycles == ref.out_cycles and got.cycles == ref.cycles


def test_quick_key_finds_the_build_without_rtlil(monkeypatch):
    first = compile_component(AddPipe(), "addpipe_quick")

    def no_rtlil(*a, **k):
        raise AssertionError("RTLIL generated for a cached build")

    monkeypatch.setattr(compiled, "_rtlil", no_rtlil)
    again = compile_component(AddPipe(), "addpipe_quick")
    assert again.build_dir == first.build_dir and not again.built
    assert again.layout.streams == first.layout.streams
    # another parameter is another design: not found by the quick key
    with pytest.raises(AssertionError, match="RTLIL"):
        compile_component(AddPipe(drop_every=3), "addpipe_quick")


def _pipe(**kw):
    pipe = AddPipe(**kw)
    pipe._MustUse__silence = True  # only fingerprinted, never elaborated
    return pipe


def test_quick_key_depends_on_what_the_rtl_is_made_of(monkeypatch):
    key = compiled._quick_key
    base = key(_pipe(), "a", "-O2", False)
    assert base == key(_pipe(), "a", "-O2", False)
    assert base != key(_pipe(drop_every=2), "a", "-O2", False)
    assert base != key(_pipe(), "b", "-O2", False)
    assert base != key(_pipe(), "a", "-O1", False)
    assert base != key(_pipe(), "a", "-O2", True)
    # private parameters count too
    odd = _pipe()
    odd._width = 9
    assert key(odd, "a", "-O2", False) != base
    # a parameter it cannot fingerprint: no quick key, the RTLIL key decides
    odd._hook = lambda: 1
    assert key(odd, "a", "-O2", False) is None
    # the files of the design's classes are in the key (here a test module)
    assert compiled._sources_digest({AddPipe}) != compiled._sources_digest(set())
    monkeypatch.setenv("AKCEL_QUICK_KEY", "0")
    assert key(_pipe(), "a", "-O2", False) is None
