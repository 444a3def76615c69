"""Every built-in scene through the accelerator top: the full path (texture-coordinate
unit, two texture units reading DXT1 / RGBA8888 mip chains from the board memory, the
lighting unit, combine, pixel engine, accumulation unit) and the Gouraud path.

- The RTL frame (and the whole board memory) equals the top's integer model
  (:func:`sim.scene_driver.run_fixed_scene`) byte for byte: quick tests on tiny frames in
  pysim, slow tests on every built-in scene at its default size on the compiled engine.
- The integer model stays within 40 dB PSNR of the float golden model on every built-in
  scene (quick: it needs no simulation).
- Cycle counts respond to the memory and to the pipe count as hardware would (slow).
"""

from __future__ import annotations

import numpy as np
import pytest

from model.errors import AkcelError
from model.pipeline import render_golden
from model.scenes import list_scenes, load_scene
from sim import rtl_pipeline as rp
from sim.board_memory import BoardMemoryConfig
from sim.compare import compare_images, to_u8
from sim.memory import MemoryConfig
from sim.scene_driver import plan_any, run_fixed_scene

BUILTINS = [name for name, _ in list_scenes()]


def _assert_same(run, frame, memory):
    bad = np.argwhere(np.any(run.frame != frame, axis=-1))
    assert bad.size == 0, f"{len(bad)} pixels differ, first at (y, x) {bad[0].tolist()}"
    for store in run.memories:
        assert np.array_equal(store[: memory.size], memory)


@pytest.mark.parametrize("name", BUILTINS)
def test_fixed_model_psnr_against_golden(name):
    """The integer model of the whole top (= the RTL frame, tested below) against the
    float golden model at the scene's default size and AA mode: >= 40 dB."""
    scene = load_scene(name)
    frame, _, counters = run_fixed_scene(plan_any(scene))
    stats = compare_images(frame, to_u8(render_golden(scene).frame))
    assert counters["fragments"] > 0
    assert stats["psnr_db"] >= 40.0, stats


def test_full_top_pysim_tiny_demo_gaps_and_random_latency():
    """The full top (textures from memory, lighting, clears) on a tiny frame of the demo,
    command gaps and a memory with random latency and stalls."""
    scene = load_scene("demo", size=(8, 6), aa="none")
    plan = plan_any(scene)
    frame, memory, counters = run_fixed_scene(plan)
    mem = MemoryConfig(latency=(1, 9), words_per_clock=1.5, stall_prob=0.1, seed=3)
    run = rp.run_scene(plan, memory=mem, valid_prob=0.6, seed=1)
    _assert_same(run, frame, memory)
    c = run.counters
    assert c["fragments"] == counters["fragments"]
    assert c["pixel_written"] == counters["written"]
    assert c["tmu0_cache_misses"] > 0 and c["tmu1_cache_misses"] > 0
    assert c["mem_tex0_reads"] > 0 and c["mem_tex1_reads"] > 0


def test_gouraud_top_with_accumulation_pysim():
    """A triangle scene's rgss2 passes: clear, draw, accumulate, resolve, all in RTL."""
    scene = load_scene("gouraud_fan", size=(16, 12), aa="rgss2")
    plan = plan_any(scene)
    frame, memory, _ = run_fixed_scene(plan)
    run = rp.run_scene(plan, memory=BoardMemoryConfig(latency=4))
    _assert_same(run, frame, memory)
    assert run.counters["accum_busy"] > 0
    assert run.counters["mem_accum_writes"] > 16 * 12


def test_band_split_keeps_the_frame():
    """pipes 2 / 4: the model of each pipe's share (draws cut into bands, accumulation
    per band) gives the one-pipe frame bit for bit."""
    for name, size in (("gouraud_fan", (40, 30)), ("shading", (64, 24))):
        scene = load_scene(name, size=size)
        one, _, _ = run_fixed_scene(plan_any(scene))
        for pipes in (2, 4):
            plan = plan_any(scene, pipes=pipes)
            total = sum(
                len(it.cmds.tri) for items in plan.pipe_items for it in items if it.kind == "draw"
            )
            assert total >= sum(len(it.cmds.tri) for it in plan.items if it.kind == "draw")
            frame, _, _ = run_fixed_scene(plan)
            assert np.array_equal(frame, one)


def test_driver_refuses_what_the_top_cannot_do():
    scene = load_scene("demo", size=(16, 12))
    scene.lights = scene.lights * 3  # 6 lights
    with pytest.raises(AkcelError, match="lights"):
        plan_any(scene)
    scene = load_scene("gouraud_fan", size=(8, 6), aa="jitter32")
    plan = plan_any(scene)  # 32 passes: a bigger accumulation build, two-word sums
    assert plan.config.accum_max_weight == 32
    with pytest.raises(AkcelError, match="pipes"):
        plan_any(load_scene("gouraud_tri"), pipes=3)


@pytest.mark.slow
@pytest.mark.parametrize("name", BUILTINS)
def test_builtin_scene_compiled_equals_fixed(name):
    """Every built-in scene at its default size and AA mode on the compiled engine: the
    RTL frame and the board memory equal the integer model byte for byte."""
    scene = load_scene(name)
    plan = plan_any(scene)
    frame, memory, counters = run_fixed_scene(plan)
    run = rp.run_scene(plan, engine="compiled")
    _assert_same(run, frame, memory)
    assert run.counters["fragments"] == counters["fragments"]


@pytest.mark.slow
@pytest.mark.parametrize("name", BUILTINS)
def test_builtin_scene_pysim_equals_fixed(name):
    """Every built-in scene with its own AA mode on Amaranth's simulator, at a tiny size
    (pysim runs the full top at some tens of clocks per second)."""
    scene = load_scene(name, size=(8, 6))
    plan = plan_any(scene)
    frame, memory, _ = run_fixed_scene(plan)
    _assert_same(rp.run_scene(plan, engine="pysim"), frame, memory)


@pytest.mark.slow
def test_pysim_equals_compiled_on_the_full_top():
    """Both engines: the same frame, memory and every counter on a small full scene."""
    scene = load_scene("bump_sphere", size=(12, 9))
    plan = plan_any(scene)
    # the compiled harness plays latency and bandwidth without the board memory's rows
    mem = BoardMemoryConfig(row_miss_cycles=0)
    a = rp.run_scene(plan, engine="pysim", memory=mem)
    b = rp.run_scene(plan, engine="compiled", memory=mem)
    assert np.array_equal(a.frame, b.frame)
    for k, v in a.counters.items():
        if k.endswith("_idle"):
            # free-running while idle: pysim reads the counters one clock after the
            # compiled harness stops (the same offset as its run.cycles)
            assert abs(b.counters[k] - v) <= 1, k
        else:
            assert b.counters[k] == v, k


@pytest.mark.slow
def test_bandwidth_slows_textures_not_gouraud():
    """Halving the memory's bandwidth (a 64-bit bus, 8 bytes a clock, to 4: below that
    the port's one read and one write a clock bind first) slows a texture-heavy scene and
    leaves an untextured Gouraud scene without depth test nearly unchanged."""
    tex = load_scene("demo", size=(48, 36), aa="none")
    gouraud = load_scene("gouraud_tri", size=(64, 48))
    gouraud.z = None  # no depth buffer: one colour write per fragment
    cycles = {}
    for label, scene in (("tex", tex), ("gouraud", gouraud)):
        plan = plan_any(scene)
        for bpc in (8, 4):
            run = rp.run_scene(
                plan, engine="compiled", memory=BoardMemoryConfig(bytes_per_clock=bpc)
            )
            cycles[label, bpc] = run.counters["active_cycles"]
    slow_tex = cycles["tex", 4] / cycles["tex", 8]
    slow_gouraud = cycles["gouraud", 4] / cycles["gouraud", 8]
    assert slow_tex > 1.15, cycles
    assert slow_gouraud < 1.05, cycles


@pytest.mark.slow
def test_four_pipes_take_fewer_cycles():
    """The same frame on one and on four pipes (scan-line bands, accumulation per band):
    identical, and four pipes take well under 60 % of the clocks. On the Gouraud top
    with the accumulation unit (a four-pipe full top is a 4x bigger Verilator build; its
    band split is checked on the integer model above)."""
    scene = load_scene("gouraud_fan", size=(96, 64), aa="rgss2")
    one = rp.run_scene(plan_any(scene), engine="compiled")
    four = rp.run_scene(plan_any(scene, pipes=4), engine="compiled")
    assert np.array_equal(one.frame, four.frame)
    assert four.counters["active_cycles"] < 0.6 * one.counters["active_cycles"]


def _overlap_run(buffers: int, size=(8, 6)):
    from sim.scene_driver import plan_hw_scene

    scene = load_scene("gouraud_fan", size=size, aa="rgss4")
    mem = MemoryConfig(latency=(1, 6), words_per_clock=1.5, stall_prob=0.1, seed=2)
    plan = plan_hw_scene(scene, color_buffers=buffers)
    assert plan.layout.accum_wpp == 1 and plan.config.accum_max_weight == 16
    assert (plan.layout.color_base2 is not None) == (buffers == 2)
    frame, memory, counters = run_fixed_scene(plan)
    run = rp.run_scene(plan, memory=mem, valid_prob=0.7, seed=buffers)
    _assert_same(run, frame, memory)
    return plan, frame, counters, run.counters


def test_passes_overlap_the_accumulation_fills_clear_pysim():
    """rgss4 on the Gouraud top (weight 16 build): fills clear each pass (Z16 two pixels a
    word, the background), pass k+1 draws into the other colour buffer while the
    accumulation unit reads pass k, sums are one packed word a pixel; RTL == model (frame
    and memory) under command gaps and a memory with random latency and stalls."""
    plan, _, fixed, c = _overlap_run(2)
    px = 8 * 6
    assert c["mem_fill_writes"] == 4 * (px // 2 + px)  # the clears: fills only
    # no clear quads: the draws hold the scene's triangles only (some cut in two)
    assert sum(len(it.cmds) for it in plan.items if it.kind == "draw") == plan.triangles
    assert c["fragments"] == fixed["fragments"]
    assert c["mem_accum_writes"] == 4 * px + px  # LOAD / 3 ACCUMULATE one word, RESOLVE
    assert c["accum_overlap_cycles"] > 0  # it ran beside the next pass's draws


@pytest.mark.slow
def test_one_colour_buffer_waits_for_the_accumulation_pysim():
    """With one colour buffer the top holds the draws and the colour fill of pass k+1
    until the accumulation of pass k has read it: the same frame and memory as the
    model, and the same frame as with two buffers."""
    _, frame1, _, c = _overlap_run(1)
    _, frame2, _, _ = _overlap_run(2)
    assert np.array_equal(frame1, frame2)
    assert c["draw_wait_cycles"] > 0  # the interlock held the draws
    assert c["accum_overlap_cycles"] == 0


@pytest.mark.slow
def test_two_pipes_fills_and_overlap_pysim():
    """pipes=2 with fills cut into each pipe's bands, two buffers and packed sums: every
    pipe's whole memory equals the model of that pipe's items, the frame the one-pipe
    frame."""
    from sim.scene_driver import _run_fixed_items, plan_hw_scene

    scene = load_scene("gouraud_fan", size=(12, 16), aa="rgss4")
    one, _, _ = run_fixed_scene(plan_hw_scene(scene))
    plan = plan_hw_scene(scene, pipes=2)
    run = rp.run_scene(plan, memory=BoardMemoryConfig(latency=5))
    assert np.array_equal(run.frame, one)
    for k, items in enumerate(plan.pipe_items):
        _, memory, _ = _run_fixed_items(plan, items)
        assert np.array_equal(run.memories[k][: memory.size], memory), k
