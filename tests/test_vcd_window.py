"""Waveform dumps of a cycle window (``--vcd-window``) on both engines.

The window filter keeps exactly the window's values (checked against the whole-run dump
at every time stamp), streams big files in little memory, and the two engines write the
same values for the same design and stimulus: on a toy pipeline under random valid gaps
and ready backpressure (quick) and on the Gouraud top, hdl/top.py AcceleratorTop (slow).
"""

from __future__ import annotations

import random
import tracemalloc

import numpy as np
import pytest
from test_streams import AddPipe, Item

from sim.compiled import compile_component, run_engine
from sim.streams import pack, run_streams
from sim.vcd import (
    CLOCK_PERIOD_FS,
    NO_END,
    VcdError,
    check_window,
    compare_vcd,
    cut_vcd,
    read_vcd,
    window_times,
)

P = CLOCK_PERIOD_FS


def _items(n, seed=1):
    rng = np.random.default_rng(seed)
    return pack(Item, {"a": rng.integers(0, 256, n), "b": rng.integers(-256, 256, n)})


STIM = dict(valid_prob=0.7, ready_prob=0.6, seed=5)


@pytest.fixture(scope="module")
def whole_dump(tmp_path_factory):
    path = tmp_path_factory.mktemp("vcd") / "whole.vcd"
    run = run_streams(AddPipe(), {"i": _items(120)}, {"o": 120}, vcd=str(path), **STIM)
    return path, run


def test_window_parsing():
    assert check_window("100:600") == (100, 600)
    assert check_window(" :50") == (0, 50)
    assert check_window("7:") == (7, NO_END)
    assert check_window((3, 4)) == (3, 4)
    assert check_window(None) == (0, NO_END)
    for bad in ("600:100", "5:5", "a:b", "12", "-3:9", "1:2:3"):
        with pytest.raises(VcdError, match="--vcd-window"):
            check_window(bad)
    with pytest.raises(VcdError, match="vcd_window"):
        check_window(17)


def test_window_times_follow_the_clock():
    # edge k at (k - 1/2) periods; cycle c runs from edge c to edge c + 1
    assert window_times(0, 1) == (0, P // 2)
    assert window_times(10, 12) == (10 * P - P // 2, 12 * P - P // 2)


@pytest.mark.parametrize("start,end", [(0, 30), (40, 90), (57, 58), (200, 100000)])
def test_cut_keeps_exactly_the_window(whole_dump, tmp_path, start, end):
    path, run = whole_dump
    cut = tmp_path / "cut.vcd"
    stats = cut_vcd(path, cut, start, end)
    whole, part = read_vcd(path), read_vcd(cut)
    t0, t1 = window_times(start, end)
    last = whole.times[-1]
    assert stats.reached
    assert part.times[0] == t0
    assert all(t0 <= t <= t1 for t in part.times)
    if end < run.cycles:
        assert part.times[-1] == t1  # the closing time stamp
    assert set(part.signals) == set(whole.signals)
    # every signal holds the whole run's value at every time stamp inside the window,
    # including the initial state at the window's start
    probe = sorted({t for t in whole.times if t0 <= t < min(t1, last + 1)} | {t0})
    for name, wf in whole.signals.items():
        got = part.signals[name]
        for t in probe:
            assert got.value_at(t) == wf.value_at(t), (name, t)
    # and every change inside it, nothing from outside it
    changes_part = sum(len([t for t in wf.times if t > t0]) for wf in part.signals.values())
    changes_whole = sum(len([t for t in wf.times if t0 < t < t1]) for wf in whole.signals.values())
    assert changes_part == changes_whole


def test_cut_after_the_run_shows_the_final_state(whole_dump, tmp_path):
    path, run = whole_dump
    stats = cut_vcd(path, tmp_path / "late.vcd", run.cycles + 100, run.cycles + 200)
    assert not stats.reached
    whole, part = read_vcd(path), read_vcd(tmp_path / "late.vcd")
    for name, wf in whole.signals.items():
        assert part.signals[name].values == [wf.values[-1]]


def test_run_streams_window_equals_cut_of_whole_run(whole_dump, tmp_path):
    path, _run = whole_dump
    direct = tmp_path / "direct.vcd"
    run_streams(
        AddPipe(), {"i": _items(120)}, {"o": 120}, vcd=str(direct), vcd_window="30:70", **STIM
    )
    cut_vcd(path, tmp_path / "cut.vcd", 30, 70)
    assert compare_vcd(direct, tmp_path / "cut.vcd").equal
    # the whole-run temporary beside the dump is gone
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cut.vcd", "direct.vcd"]


def test_cut_streams_big_files_in_little_memory(tmp_path):
    # a synthetic 40-signal dump of 25k cycles (~2.2 MB): the filter must not hold it
    src = tmp_path / "big.vcd"
    ids = [chr(33 + k) for k in range(40)]
    with open(src, "w") as fh:
        fh.write("$timescale 1 fs $end\n$scope module bench $end\n$scope module top $end\n")
        for k, ident in enumerate(ids):
            fh.write(f"$var wire 16 {ident} s{k} $end\n")
        fh.write("$upscope $end\n$upscope $end\n$enddefinitions $end\n#0\n$dumpvars\n")
        fh.writelines(f"b0 {ident}\n" for ident in ids)
        fh.write("$end\n")
        rng = random.Random(3)
        for c in range(1, 25_000):
            fh.write(f"#{c * P - P // 2}\n")
            for ident in rng.sample(ids, 4):
                fh.write(f"b{rng.randrange(1 << 16):b} {ident}\n")
    assert src.stat().st_size > 2_000_000
    tracemalloc.start()
    stats = cut_vcd(src, tmp_path / "cut.vcd", 24_000, 24_100)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 1_000_000, f"cut_vcd peaked at {peak} bytes"
    assert stats.times == 101 and stats.changes == 99 * 4  # first + 99 edges + the end
    part = read_vcd(tmp_path / "cut.vcd")
    assert part.times[0] == 24_000 * P - P // 2 and part.times[-1] == 24_100 * P - P // 2


def test_bad_files_are_named(tmp_path):
    bad = tmp_path / "x.vcd"
    bad.write_text("not a waveform\n")
    with pytest.raises(VcdError, match="enddefinitions"):
        cut_vcd(bad, tmp_path / "y.vcd", 0, 10)


# ---------------------------------------------------------------------------------------
# both engines


@pytest.fixture(scope="module")
def addpipe_model():
    return compile_component(AddPipe(), "addpipe_vcd")


@pytest.mark.parametrize("window", [(0, 40), (35, 160)])
def test_engines_write_the_same_window(addpipe_model, tmp_path, window):
    items = _items(150, seed=4)
    pv, cv = tmp_path / "pysim.vcd", tmp_path / "compiled.vcd"
    rp = run_streams(AddPipe(), {"i": items}, {"o": 150}, vcd=str(pv), vcd_window=window, **STIM)
    rc = addpipe_model.run({"i": items}, {"o": 150}, vcd=str(cv), vcd_window=window, **STIM)
    assert rp.outputs == rc.outputs and rp.cycles == rc.cycles
    cmp = compare_vcd(pv, cv)
    t0, t1 = window_times(*window)
    assert (cmp.start_fs, cmp.end_fs) == (t0, t1)
    ports = {"clk", "i__valid", "i__ready", "i__payload", "o__valid", "o__ready", "o__payload"}
    inner = {"s1", "s2", "s3", "pipe_valid1", "pipe_valid2", "pipe_valid3", "b_d3", "a_d3"}
    assert ports | inner <= set(cmp.common)
    assert cmp.equal, cmp.mismatches
    # the window really shows traffic: stalls and transfers on the output
    o_ready = read_vcd(cv).signals["TOP.akcel_sim_top.dut.o__ready"]
    assert len(o_ready.times) > 5


def test_comparison_catches_a_different_run(addpipe_model, tmp_path):
    items = _items(150, seed=4)
    pv, cv = tmp_path / "pysim.vcd", tmp_path / "compiled.vcd"
    run_streams(AddPipe(), {"i": items}, {"o": 150}, vcd=str(pv), vcd_window=(20, 80), **STIM)
    other = {**STIM, "seed": 6}
    addpipe_model.run({"i": items}, {"o": 150}, vcd=str(cv), vcd_window=(20, 80), **other)
    cmp = compare_vcd(pv, cv)
    assert not cmp.equal and "o__ready" in cmp.mismatches


def test_tracing_is_a_separate_build(addpipe_model, tmp_path):
    traced = addpipe_model.traced()
    assert traced.trace and not addpipe_model.trace
    assert traced.exe != addpipe_model.exe
    items = _items(20)
    # the plain build refuses to trace; the traced one runs as the plain one does
    import subprocess

    proc = subprocess.run(
        [str(addpipe_model.exe), "x", "y", str(tmp_path / "w.vcd"), "0", "9"],
        capture_output=True,
        text=True,
    )
    assert proc.returncode != 0
    plain = addpipe_model.run({"i": items}, {"o": 20}, **STIM)
    traced_run = traced.run({"i": items}, {"o": 20}, **STIM)
    assert plain.outputs == traced_run.outputs and plain.cycles == traced_run.cycles
    assert not (tmp_path / "w.vcd").exists()


def test_bad_requests_are_named(addpipe_model, tmp_path):
    with pytest.raises(VcdError, match="--vcd-window"):
        addpipe_model.run({"i": _items(5)}, {"o": 5}, vcd=str(tmp_path / "a.vcd"), vcd_window="9:2")
    with pytest.raises(VcdError, match=".vcd"):
        addpipe_model.run({"i": _items(5)}, {"o": 5}, vcd=str(tmp_path / "a.fst"))
    dut = AddPipe()
    dut._MustUse__silence = True  # refused before it is simulated
    with pytest.raises(VcdError, match="--vcd-window"):
        run_streams(dut, {"i": _items(5)}, {"o": 5}, vcd=str(tmp_path / "b.vcd"), vcd_window="x")


# ---------------------------------------------------------------------------------------
# the Gouraud top


@pytest.mark.slow
def test_engines_write_the_same_window_of_the_gouraud_top(tmp_path):
    from hdl.top import AcceleratorTop
    from model.scenes import load_scene
    from sim.board_memory import BoardMemoryConfig
    from sim.driver import plan_pass
    from sim.memory import MemoryModel

    plan = plan_pass(load_scene("gouraud_fan", size=(12, 9)))
    cfg = BoardMemoryConfig().memory_config(4)
    window = (60, 200)
    stores, runs = {}, {}
    for engine in ("pysim", "compiled"):
        dut = AcceleratorTop(plan.fmt)
        mem = MemoryModel(dut.ext, plan.layout.words, cfg, init=plan.memory_init.astype(np.uint64))
        runs[engine] = run_engine(
            engine,
            dut,
            {"cmd": plan.pipe_words[0]},
            {},
            name="akcel_top1",
            memories=[mem],
            wait_for={"idle": 1},
            max_cycles=100_000,
            valid_prob=0.8,
            vcd=str(tmp_path / f"{engine}.vcd"),
            vcd_window=window,
        )
        stores[engine] = mem.store.copy()
    assert np.array_equal(stores["pysim"], stores["compiled"])
    assert min(r.cycles for r in runs.values()) > window[1]
    cmp = compare_vcd(tmp_path / "pysim.vcd", tmp_path / "compiled.vcd")
    assert (cmp.start_fs, cmp.end_fs) == window_times(*window)
    assert len(cmp.common) > 500
    for port in ("cmd__valid", "cmd__ready", "ext__read_req__valid", "ext__write_req__payload"):
        assert port in cmp.common
    assert cmp.equal, dict(list(cmp.mismatches.items())[:5])


def test_window_after_the_run_shows_the_final_state_on_both_engines(addpipe_model, tmp_path):
    items = _items(30)
    pv, cv = tmp_path / "pysim.vcd", tmp_path / "compiled.vcd"
    run_streams(AddPipe(), {"i": items}, {"o": 30}, vcd=str(pv), vcd_window=(5000, 6000), **STIM)
    addpipe_model.run({"i": items}, {"o": 30}, vcd=str(cv), vcd_window=(5000, 6000), **STIM)
    dp, dc = read_vcd(pv), read_vcd(cv)
    assert dp.times == dc.times == [window_times(5000, 6000)[0]]
    cmp = compare_vcd(dp, dc)
    assert cmp.equal and "o__valid" in cmp.common
