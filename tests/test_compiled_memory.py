"""The compiled engine's memory model against sim.memory.MemoryModel in pysim.

The harness plays a block's memory port itself (C++), with Python's own random sequence
(MT19937 seeded like ``random.Random``), so one seed gives the same latencies, stalls
and token-bucket decisions as the pysim model: the same outputs, cycles, final memory
and traffic counters. Checked on the accumulation blender (a read-modify-write client).
"""

import numpy as np
import pytest

from hdl.accum import RGB888, AccumBlender
from sim.compiled import MemoryImage, compile_component, run_engine
from sim.memory import MemoryAccessError, MemoryConfig, MemoryModel
from sim.rtl_accum import accumulate, clear, load, resolve
from sim.streams import pack, run_streams

W, H = 6, 4


def _stimulus(dut, rng, passes=3):
    cmds = [clear(), load()] + [accumulate() for _ in range(passes - 1)] + [resolve(passes)]
    frames = rng.integers(0, 256, (passes, H, W, 3))
    cmd_words = pack(
        dut.cmd_layout,
        {
            "op": [c.op for c in cmds],
            "weight": [c.weight for c in cmds],
            "scale": [c.scale for c in cmds],
            "divisor": [c.divisor for c in cmds],
            "rgb565": [int(c.rgb565) for c in cmds],
            "dither": [int(c.dither) for c in cmds],
        },
    )
    pix = frames.reshape(-1, 3)
    pixels = pack(RGB888, {"r": pix[:, 0], "g": pix[:, 1], "b": pix[:, 2]})
    return {"cmd": cmd_words, "pixels": pixels}, {"resolved": W * H}


def _factory():
    return AccumBlender(W, H, addr_width=8, data_width=64, outstanding=8)


@pytest.fixture(scope="module")
def blender():
    return compile_component(_factory(), "accum_small")


@pytest.mark.parametrize(
    "cfg",
    [
        MemoryConfig(latency=1),
        MemoryConfig(latency=(2, 9), seed=5),
        MemoryConfig(latency=3, words_per_clock=1.0, stall_prob=0.15, seed=7),
        MemoryConfig(latency=(1, 4), words_per_clock=0.5, max_outstanding=3, seed=(1 << 40) + 3),
    ],
    ids=["sync-ram", "random-latency", "one-word-stalls", "slow-big-seed"],
)
def test_accum_blender_memory_cycle_for_cycle(blender, cfg):
    rng = np.random.default_rng(1)
    dut = _factory()
    inputs, outputs = _stimulus(dut, rng)
    init = rng.integers(0, 1 << 62, 64).astype(np.uint64)
    mem = MemoryModel(dut.mem, 64, cfg, init=init)
    kw = dict(seed=2, valid_prob=0.8, ready_prob=0.7)
    ref = run_streams(dut, inputs, outputs, extra_processes=[mem.process], **kw)
    got = blender.run(inputs, outputs, memories={"mem": MemoryImage(64, cfg, init)}, **kw)
    assert got.outputs == ref.outputs
    assert got.out_cycles == ref.out_cycles and got.in_cycles == ref.in_cycles
    assert got.cycles == ref.cycles
    assert np.array_equal(got.memories["mem"].store, mem.store)
    # pysim's background memory process sees one more clock edge at the end of the run
    ref_counters = dict(mem.counters)
    assert ref_counters.pop("cycles") - got.memories["mem"].counters.pop("cycles") in (0, 1)
    assert got.memories["mem"].counters == ref_counters
    assert ref_counters["reads"] > 0 and ref_counters["writes"] > 0


def test_run_engine_gives_both_engines_one_interface(blender):
    rng = np.random.default_rng(4)
    cfg = MemoryConfig(latency=(1, 6), stall_prob=0.05, seed=9)
    init = rng.integers(0, 1 << 40, 64).astype(np.uint64)
    runs, mems = [], []
    for engine in ("pysim", "compiled"):
        dut = _factory()
        inputs, outputs = _stimulus(dut, np.random.default_rng(4))
        mem = MemoryModel(dut.mem, 64, cfg, init=init)
        runs.append(
            run_engine(
                engine,
                dut,
                inputs,
                outputs,
                name="accum_small",
                memories=[mem],
                seed=5,
                valid_prob=0.9,
                ready_prob=0.8,
            )
        )
        mems.append(mem)
    assert runs[0].outputs == runs[1].outputs and runs[0].cycles == runs[1].cycles
    assert np.array_equal(mems[0].store, mems[1].store)
    assert mems[0].counters["writes"] == mems[1].counters["writes"] > 0


def test_out_of_range_address_is_reported(blender):
    rng = np.random.default_rng(3)
    layout_only = _factory()
    layout_only._MustUse__silence = True  # built for its command layout, never simulated
    inputs, outputs = _stimulus(layout_only, rng, passes=2)
    with pytest.raises(MemoryAccessError, match="the memory holds words 0..9"):
        blender.run(inputs, outputs, memories={"mem": MemoryImage(10)})


# --- two memory ports and a block without output streams: the pixel engine ------------

PW, PH = 16, 8


def _pixel_case(func, fmt, z_bits, blend, seed, n=300):
    from hdl.combine import Rgba8
    from hdl.pixel import PixelEngine
    from model.pixel_int import PixelConfig, clear_buffers, process_fragments

    zw = PW * PH if z_bits == 24 else PW * PH // 2
    words = zw + (PW * PH if fmt == 1 else PW * PH // 2)
    cfg = PixelConfig(
        depth_func=func, color_format=fmt, blend=blend, depth_base=0, color_base=zw, stride=PW
    )
    mem = np.zeros(words, np.uint32)
    clear_buffers(mem, cfg, PW, PH, z_bits=z_bits, depth=(1 << z_bits) - 1, color=(30, 60, 90))
    init = mem.copy()
    rng = np.random.default_rng(seed)
    frags = {
        "x": rng.integers(0, PW, n),
        "y": rng.integers(0, PH, n),
        "z": rng.choice([0, 100, 200, (1 << z_bits) - 1], n),
        **{c: rng.integers(0, 256, n) for c in "rgba"},
    }
    want = process_fragments(frags, cfg, mem, z_bits=z_bits)
    dut = PixelEngine(z_bits=z_bits)
    items = pack(
        dut.frag_layout,
        {
            "x": frags["x"],
            "y": frags["y"],
            "z": frags["z"],
            "color": pack(Rgba8, {c: frags[c] for c in "rgba"}),
        },
    )
    cfg_word = dut.cfg_layout.const(cfg.fields()).as_value().value
    model = compile_component(dut, f"pixel_z{z_bits}")
    run = model.run(
        {"i": items},
        {},
        seed=seed,
        valid_prob=0.7,
        config={"cfg": cfg_word},
        memories={
            "depth_mem": MemoryImage(
                words,
                MemoryConfig(latency=(1, 9), words_per_clock=1.5, stall_prob=0.1, seed=3),
                init,
            ),
            "color_mem": MemoryImage(
                words, MemoryConfig(latency=(2, 12), stall_prob=0.15, seed=4), init
            ),
        },
        wait_for={"idle": 1},
        max_cycles=40 * n + 2000,  # slow memory, same-pixel hazards: far below one per clock
    )
    depth = run.memories["depth_mem"].store.astype(np.uint32)
    color = run.memories["color_mem"].store.astype(np.uint32)
    assert np.array_equal(depth[:zw], mem[:zw]), "depth buffer differs from the model"
    assert np.array_equal(color[zw:], mem[zw:]), "colour buffer differs from the model"
    assert run.in_cycles["i"] and len(run.in_cycles["i"]) == n
    return run, want


def test_pixel_engine_compiled_matches_integer_model():
    run, want = _pixel_case(func=1, fmt=1, z_bits=24, blend=True, seed=1)
    assert run.memories["depth_mem"].counters["writes"] > 0
    assert want.written > 0


@pytest.mark.slow
@pytest.mark.parametrize(
    "case", [(3, 0, 16, True), (4, 0, 24, False), (7, 1, 24, True), (6, 0, 16, False)], ids=str
)
def test_pixel_engine_compiled_matches_integer_model_more(case):
    func, fmt, z_bits, blend = case
    _pixel_case(func, fmt, z_bits, blend, seed=func + 10 * fmt, n=2000)


@pytest.mark.slow
def test_run_engine_pixel_engine_pysim_equals_compiled():
    from hdl.combine import Rgba8
    from hdl.pixel import PixelEngine
    from model.pixel_int import PixelConfig

    rng = np.random.default_rng(6)
    n, words = 200, 2 * PW * PH
    cfg = PixelConfig(depth_func=1, blend=True, depth_base=0, color_base=PW * PH, stride=PW)
    init = rng.integers(0, 1 << 32, words).astype(np.uint64)
    frags = {
        "x": rng.integers(0, PW, n),
        "y": rng.integers(0, PH, n),
        "z": rng.integers(0, 1 << 24, n),
        **{c: rng.integers(0, 256, n) for c in "rgba"},
    }
    stores = []
    for engine in ("pysim", "compiled"):
        dut = PixelEngine()
        items = pack(
            dut.frag_layout,
            {
                "x": frags["x"],
                "y": frags["y"],
                "z": frags["z"],
                "color": pack(Rgba8, {c: frags[c] for c in "rgba"}),
            },
        )
        mems = [
            MemoryModel(dut.depth_mem, words, MemoryConfig(latency=(1, 5), seed=1), init),
            MemoryModel(dut.color_mem, words, MemoryConfig(latency=3, seed=2), init),
        ]
        run_engine(
            engine,
            dut,
            {"i": items},
            {},
            name="pixel_z24",
            config={"cfg": dut.cfg_layout.const(cfg.fields()).as_value().value},
            memories=mems,
            wait_for={"idle": 1},
            seed=3,
            valid_prob=0.6,
        )
        stores.append([m.store.copy() for m in mems])
    assert np.array_equal(stores[0][0], stores[1][0]) and np.array_equal(stores[0][1], stores[1][1])
    assert not np.array_equal(stores[0][1], init)


@pytest.mark.slow
def test_accelerator_top_pysim_equals_compiled():
    # the whole top (rasterizer, combine, pixel engine, memory arbiter) on a small scene:
    # the frame in memory, the counters and the cycle count agree between the engines
    from hdl.top import AcceleratorTop
    from model.scenes import load_scene
    from sim.driver import plan_pass

    plan = plan_pass(load_scene("gouraud_tri", size=(24, 16)))
    results = []
    for engine in ("pysim", "compiled"):
        dut = AcceleratorTop(plan.fmt)
        mem = MemoryModel(
            dut.ext,
            plan.layout.words,
            MemoryConfig(latency=(2, 6), stall_prob=0.05, seed=8),
            init=plan.memory_init.astype(np.uint64),
        )
        run = run_engine(
            engine,
            dut,
            {"cmd": plan.words},
            {},
            name="akcel_top",
            memories=[mem],
            wait_for={"idle": 1},
            seed=1,
            valid_prob=0.8,
            max_cycles=200000,
        )
        results.append((mem.store.copy(), run.cycles))
    assert np.array_equal(results[0][0], results[1][0])
    assert not np.array_equal(results[0][0], plan.memory_init)  # something was drawn
    assert abs(results[0][1] - results[1][1]) <= 2  # pysim's finish bench adds its own clocks
