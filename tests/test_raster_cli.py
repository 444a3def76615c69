"""End to end: ``akcel render SCENE --backend rtl`` on hardware-level scenes."""

import json
from pathlib import Path

import numpy as np
import pytest

from model.hwscene import load_hw_scene
from model.raster_int import rasterize_commands
from model.setup import setup_hw_scene
from sim.cli import main
from sim.compare import load_rgb, to_u8
from sim.report import write_render
from sim.rtl_gouraud import render, resolve_fragments

DATA = Path(__file__).parent / "data"


def test_cli_render_rtl_writes_files_and_report(tmp_path, capsys):
    # whichever RTL path the dispatcher picks for a hardware-level scene (this block's, or
    # the full pipeline once it exists) writes the four files and the shared fields
    out = tmp_path / "tri"
    args = ["render", str(DATA / "hw_tri.json"), "--size", "24x18", "--backend", "rtl"]
    assert main([*args, "--out", str(out), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    for name in ("frame.png", "golden.png", "diff.png", "report.json"):
        assert (out / name).is_file(), name
    rep = json.loads((out / "report.json").read_text())
    assert rep["backend"] == "rtl" and rep["engine"] == "pysim"
    assert f"{rep['cycles']} cycles" in printed and "PSNR" in printed
    assert rep["max_abs_error"] <= 1 and rep["cycles"] > 0


def test_gouraud_path_report(tmp_path):
    scene = load_hw_scene(DATA / "hw_tri.json")
    res = render(scene, progress=False)
    rep = write_render(res, tmp_path)
    for name in ("frame.png", "golden.png", "diff.png", "report.json"):
        assert (tmp_path / name).is_file(), name
    assert json.loads((tmp_path / "report.json").read_text())["cycles"] == rep["cycles"]
    # one triangle, no overlap: the RTL frame is within 1 LSB of the golden everywhere
    assert rep["max_abs_error"] <= 1
    assert rep["psnr_db"] == float("inf") or rep["psnr_db"] > 45
    assert rep["triangles"] == 1 and rep["commands"] == 1
    frame = load_rgb(tmp_path / "frame.png")
    assert rep["fragments"] == int(np.count_nonzero(frame.any(axis=-1)))
    assert rep["fragments"] > 700 and rep["cycles"] >= rep["fragments"]
    assert rep["fragments_per_cycle"] == pytest.approx(rep["fragments"] / rep["cycles"], 1e-3)
    assert rep["fragments_per_cycle"] > 0.8
    assert rep["cycles_model"] == rep["cycles"]
    r = rep["busy"]["rasterizer"] + rep["stall"]["rasterizer"] + rep["idle"]["rasterizer"]
    assert r == rep["cycles"] and rep["stall"]["rasterizer"] == 0


@pytest.mark.parametrize("name", ["hw_layers", "hw_depth"])
def test_frame_within_one_lsb_of_golden(name):
    scene = load_hw_scene(DATA / f"{name}.json")
    res = render(scene, progress=False)
    d = np.abs(res.frame.astype(int) - to_u8(res.golden).astype(int))
    assert d.max() <= 1, d.max()
    # the overlaps really are resolved (not a vacuous scene): three or more distinct regions
    assert len(np.unique(res.frame.reshape(-1, 3) // 64, axis=0)) >= 3


def test_pixel_engine_depth_rules():
    # two fragments per pixel: the smaller z wins; equal z keeps the first; 65535 never drawn
    f = {
        "x": np.array([0, 0, 1, 1, 2]),
        "y": np.zeros(5, int),
        "r": np.array([10, 20, 30, 40, 50]),
        "g": np.zeros(5, int),
        "b": np.zeros(5, int),
        "z": np.array([500, 400, 300, 300, 65535]),
    }
    fr = resolve_fragments(f, 3, 1, [0, 0, 0], depth_test=True)
    assert fr[0, :, 0].tolist() == [20, 30, 0]
    fr = resolve_fragments(f, 3, 1, [0, 0, 0], depth_test=False)
    assert fr[0, :, 0].tolist() == [20, 40, 50]


def test_fragment_count_matches_integer_model():
    scene = load_hw_scene(DATA / "hw_depth.json")
    res = render(scene, progress=False)
    assert res.extra["fragments"] == len(rasterize_commands(setup_hw_scene(scene)))


def test_cli_refuses_out_of_range_scene(tmp_path, capsys):
    obj = json.loads((DATA / "hw_tri.json").read_text())
    obj["triangles"][0]["xy"][1] = [3000.0, 10.0]
    p = tmp_path / "far.json"
    p.write_text(json.dumps(obj))
    assert (
        main(["render", str(p), "--backend", "rtl", "--out", str(tmp_path / "o"), "--no-progress"])
        == 2
    )
    err = capsys.readouterr().err
    assert "vertex 1 x = 3000 px does not fit the signed 12.4 vertex format" in err


def test_offset_and_scale_pass_matches_golden_pass():
    # what the accumulation path does per AA pass: moved and supersampled vertices
    from model.raster import render_hw_pass

    scene = load_hw_scene(DATA / "hw_layers.json")
    for offset, scale in (((0.25, -0.125), 1), ((-0.375, 0.4375), 2)):
        cmds = setup_hw_scene(scene, offset=offset, scale=scale)
        frags = rasterize_commands(cmds)
        w, h = scene.width * scale, scene.height * scale
        frame = resolve_fragments(frags.fields(), w, h, scene.background, depth_test=False)
        golden = to_u8(render_hw_pass(scene, offset=offset, scale=scale))
        assert np.abs(frame.astype(int) - golden.astype(int)).max() <= 1


def test_render_refuses_what_this_path_cannot_do():
    from model.errors import AkcelError

    scene = load_hw_scene(DATA / "hw_tri.json")
    with pytest.raises(AkcelError, match="--pipes 2"):
        render(scene, pipes=2, progress=False)
    scene.aa = "rgss4"
    with pytest.raises(AkcelError, match="accumulation path"):
        render(scene, progress=False)
