"""AA hardware-level scenes through the accumulation blender RTL (sim.rtl_accum.render)."""

import json

import numpy as np
import pytest

from model.accum_int import AccumConfigError
from model.errors import AkcelError
from model.hwscene import HwScene
from sim.compare import compare_images, load_rgb

pytestmark = pytest.mark.timeout(300)  # a stuck simulation fails instead of hanging


def _scene(aa, w=16, h=12):
    xy = np.array([[[1.3, 0.7], [15.2, 3.1], [6.1, 11.6]], [[14.9, 11.8], [3.3, 9.2], [12.5, 0.4]]])
    rgb = np.array([[[1, 1, 1]] * 3, [[1, 0.2, 0], [0, 1, 0.3], [0.1, 0.2, 1]]], dtype=float)
    return HwScene(w, h, np.array([0.0, 0.0, 0.1]), xy, rgb, None, aa=aa, name=f"two_{aa}")


def _blender_render(out, size=None):
    """``akcel render aa_lines --backend rtl`` as the blender path writes it (the render
    dispatcher now sends AA scenes to the full top, sim.rtl_pipeline)."""
    from model.scenes import load_scene
    from sim.report import write_render
    from sim.rtl_accum import render

    write_render(render(load_scene("aa_lines", size=size), progress=False), out)


def test_blender_rgss4_end_to_end(tmp_path):
    out = tmp_path / "aa"
    _blender_render(out, (32, 24))
    rep = json.loads((out / "report.json").read_text())
    for name in ("frame.png", "golden.png", "diff.png"):
        assert (out / name).exists()
    assert rep["path"] == "sim.rtl_accum" and rep["aa"] == "rgss4" and rep["passes"] == 4
    assert rep["bit_exact_vs_integer_model"] is True
    # the RTL frame against the float golden AA frame, recomputed from the written files
    stats = compare_images(load_rgb(out / "frame.png"), load_rgb(out / "golden.png"))
    assert stats["psnr_db"] >= 40 and rep["psnr_db"] == pytest.approx(stats["psnr_db"])
    assert stats["max_abs_error"] <= 1  # rounding of the passes and of the resolve
    assert rep["memory_bytes_read"] == 8 * 32 * 24 * 4  # 3 accumulates + 1 resolve
    assert rep["memory_bytes_written"] == 8 * 32 * 24 * 4
    assert len(rep["cycles_per_pass"]) == 4 and rep["cycles"] > 5 * 32 * 24


def test_ogss2_downsamples_through_the_accumulator():
    from sim.rtl_accum import render

    res = render(_scene("ogss2"), progress=False)
    assert res.extra["scale"] == 2 and res.extra["divisor"] == 4
    assert res.extra["bit_exact_vs_integer_model"]
    stats = compare_images(res.frame, res.golden)
    assert stats["psnr_db"] >= 40 and stats["max_abs_error"] <= 1


def test_rgb565_dithered_output():
    from sim.rtl_accum import render

    res = render(_scene("rgss2"), progress=False, rgb565=True, dither=True)
    assert res.extra["output_format"] == "rgb565+dither"
    assert res.extra["bit_exact_vs_integer_model"]
    assert compare_images(res.frame, res.golden)["psnr_db"] > 30  # 5/6-bit channels


def test_refusals_before_simulating():
    from sim.rtl_accum import render

    with pytest.raises(AccumConfigError, match="holds 1..128"):
        render(_scene("jitter200"), progress=False, max_weight=128)
    with pytest.raises(AkcelError, match="needs an AA mode"):
        render(_scene("none"), progress=False)
    with pytest.raises(AkcelError, match="pysim engine only"):
        render(_scene("rgss2"), engine="compiled", vcd="x.vcd", progress=False)
    with pytest.raises(AkcelError, match="one blender"):
        render(_scene("rgss2"), pipes=2, progress=False)


@pytest.mark.slow
def test_blender_full_aa_lines(tmp_path):
    out = tmp_path / "full"
    _blender_render(out)
    rep = json.loads((out / "report.json").read_text())
    assert rep["width"] == 96 and rep["psnr_db"] >= 40 and rep["bit_exact_vs_integer_model"]


@pytest.mark.slow
def test_jitter16_scene():
    from sim.rtl_accum import render

    res = render(_scene("jitter16", 12, 9), progress=False)
    assert res.extra["passes"] == 16 and res.extra["bit_exact_vs_integer_model"]
    assert compare_images(res.frame, res.golden)["psnr_db"] >= 40


def test_passes_from_the_gouraud_rtl():
    from sim.rtl_accum import render

    res = render(_scene("rgss2", 12, 8), progress=False, passes="gouraud-rtl")
    assert res.extra["passes_source"].startswith("Gouraud rasterizer RTL")
    assert res.extra["bit_exact_vs_integer_model"]
    stats = compare_images(res.frame, res.golden)
    assert stats["psnr_db"] >= 40 and stats["max_abs_error"] <= 2


@pytest.mark.slow
def test_compiled_engine_matches_pysim_cycle_for_cycle():
    from sim.rtl_accum import render

    scene = _scene("rgss4")
    a = render(scene, progress=False)
    b = render(scene, progress=False, engine="compiled")
    assert b.engine == "compiled" and np.array_equal(a.frame, b.frame)
    assert a.cycles == b.cycles and a.extra["cycles_per_pass"] == b.extra["cycles_per_pass"]
    assert a.extra["memory_bytes_read"] == b.extra["memory_bytes_read"]


@pytest.mark.slow
def test_vcd_dump(tmp_path):
    from sim.rtl_accum import render

    vcd = tmp_path / "accum.vcd"
    render(_scene("rgss2", 6, 4), progress=False, vcd=str(vcd))
    assert vcd.stat().st_size > 1000 and b"resolved" in vcd.read_bytes()[:200000]


def test_ogss15_frame_against_float_area_filter():
    """A 1.5x1.5 ordered-grid frame: the scene drawn at 1.5x the size (float model), one
    pass through the blender's 1.5 downsample, against the float area-weighted filter."""
    import dataclasses

    from hdl.accum import AccumBlender
    from model.raster import render_hw_pass
    from sim.memory import MemoryConfig
    from sim.rtl_accum import load, model_run, resolve, run_blender

    scene = _scene("none", 16, 12)
    big_scene = dataclasses.replace(scene, width=24, height=18, xy=scene.xy * 1.5)
    big = render_hw_pass(big_scene)
    big_u8 = np.clip(np.floor(big * 255 + 0.5), 0, 255).astype(np.uint8)
    dut = AccumBlender(16, 12, max_weight=16, ogss15=True)
    cmds = [load(1, 1.5), resolve(9)]
    run = run_blender(
        dut, cmds, [big_u8], memory=MemoryConfig(latency=(2, 6), seed=4), ready_prob=0.7
    )
    assert np.array_equal(run.resolved[0], model_run(dut.config, cmds, [big_u8])[0][0])
    # independent float reference: each output pixel is the mean of the big frame over
    # its 1.5 x 1.5 square (big pixels split in half-pixels, 3x3 half-pixels averaged)
    half = np.repeat(np.repeat(big, 2, axis=0), 2, axis=1)
    area = half.reshape(12, 3, 16, 3, 3).mean(axis=(1, 3))
    err = run.resolved[0] - 255 * area
    assert np.abs(err).max() <= 1.0
    assert compare_images(run.resolved[0], area)["psnr_db"] >= 40
