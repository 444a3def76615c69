"""The compiled engine's quick cache key: a cached build is found without generating
RTLIL (seconds for the top), and only when the component's class, parameters and the
package's sources are the same; anything it cannot fingerprint falls back to the RTLIL
key, and a quick hit runs exactly like the build it found.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_streams import AddPipe, Item

import sim.compiled as compiled
from sim.compiled import compile_component
from sim.streams import pack, run_streams


def test_quick_key_finds_the_build_without_rtlil(monkeypatch):
    # the shared checkout's sources change under a running test: hold them still here
    monkeypatch.setattr(compiled, "_sources_digest", lambda classes: "fixed")
    first = compile_component(AddPipe(), "addpipe_quick")

    def no_rtlil(*a, **k):
        raise AssertionError("RTLIL generated for a cached build")

    monkeypatch.setattr(compiled, "_rtlil", no_rtlil)
    again = compile_component(AddPipe(), "addpipe_quick")
    assert again.build_dir == first.build_dir and not again.built
    assert again.layout.streams == first.layout.streams
    rng = np.random.default_rng(3)
    items = pack(Item, {"a": rng.integers(0, 256, 80), "b": rng.integers(-256, 256, 80)})
    kw = dict(seed=2, valid_prob=0.6, ready_prob=0.7)
    got = again.run({"i": items}, {"o": 80}, **kw)
    ref = run_streams(AddPipe(), {"i": items}, {"o": 80}, **kw)
    assert got.outputs == ref.outputs and got.out_cycles == ref.out_cycles
    # another parameter is another design: not found by the quick key
    with pytest.raises(AssertionError, match="RTLIL"):
        compile_component(_pipe(drop_every=3), "addpipe_quick")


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
