"""The bump path (:func:`sim.rtl_bump.render`: the lighting unit alone, fed the model
pipeline's fragments) end to end: files, report fields, PSNR >= 40 dB; and one-line CLI
errors for bump scenes the accelerator top cannot run (`akcel render` now takes every
scene through the whole top, sim.rtl_pipeline)."""

import json
from pathlib import Path

import pytest

from model.scenes import SCENES_DIR, list_scenes
from sim.cli import main


def render_rtl(tmp_path, *args):
    out = tmp_path / "out"
    code = main(["render", *args, "--backend", "rtl", "--no-progress", "--out", str(out)])
    return code, out


def render_block(tmp_path, name, size=None, aa=None, engine="pysim"):
    """The lighting-unit block path, written like ``akcel render`` writes a frame."""
    from model.scenes import load_scene
    from sim.report import write_render
    from sim.rtl_bump import render

    out = tmp_path / "out"
    res = render(load_scene(name, size=size, aa=aa), engine=engine, progress=False)
    write_render(res, out)
    return 0, out


def check_report(out: Path, min_fragments: int):
    for name in ("frame.png", "golden.png", "diff.png", "report.json"):
        assert (out / name).exists(), name
    rep = json.loads((out / "report.json").read_text())
    assert rep["backend"] == "rtl" and rep["block"] == "hdl.lighting.LightingUnit"
    psnr = float("inf") if rep["psnr_db"] == "inf" else rep["psnr_db"]
    assert psnr >= 40.0, rep
    assert rep["max_abs_error"] <= 2, rep
    assert rep["fragments"] >= min_fragments
    assert rep["cycles"] >= rep["fragments"] + rep["latency"]
    assert rep["busy_cycles"] == rep["fragments"] and rep["idle_cycles"] > 0
    return rep


def test_bump_scene_is_listed():
    names = [n for n, _ in list_scenes()]
    assert any("bump" in n for n in names)


def test_cli_render_bump_scene_small(tmp_path):
    code, out = render_block(tmp_path, "bump_sphere", size=(32, 24))
    assert code == 0
    rep = check_report(out, min_fragments=300)
    assert rep["width"] == 32 and rep["height"] == 24


def bad_scene(tmp_path, edit):
    obj = json.loads((SCENES_DIR / "bump_sphere.json").read_text())
    edit(obj)
    path = tmp_path / "bump_bad.json"
    path.write_text(json.dumps(obj))
    return str(path)


@pytest.mark.parametrize(
    "edit,message",
    [
        (lambda o: o["lights"][0].update(attenuation=[1, 0, 0.1]), "attenuation"),
        (lambda o: o["materials"]["stone"].update(diffuse=[3, 3, 3]), "mat_diffuse"),
        (lambda o: o["lights"].extend([o["lights"][0]] * 3), "5 lights"),
    ],
)
def test_cli_errors_are_one_line(tmp_path, capsys, edit, message):
    code, _ = render_rtl(tmp_path, bad_scene(tmp_path, edit), "--size", "16x12")
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("akcel: error:") and message in err and "Traceback" not in err


@pytest.mark.slow
def test_cli_render_bump_scene_full_size_compiled(tmp_path):
    code, out = render_block(tmp_path, "bump_sphere", engine="compiled")
    assert code == 0
    rep = check_report(out, min_fragments=8000)
    assert rep["width"] == 160 and rep["engine"] == "compiled"


@pytest.mark.slow
def test_pysim_and_compiled_frames_are_identical():
    from model.scenes import load_scene
    from sim.rtl_bump import render

    scene = load_scene("bump_sphere", size=(48, 36))
    a = render(scene, engine="pysim", progress=False)
    b = render(scene, engine="compiled", progress=False)
    assert (a.frame == b.frame).all()
    assert abs(a.cycles - b.cycles) <= 2 * 64  # the same stream, per-draw overheads aside


def test_cli_render_bump_scene_with_aa_passes(tmp_path):
    code, out = render_block(tmp_path, "bump_sphere", size=(20, 15), aa="rgss2")
    assert code == 0
    rep = check_report(out, min_fragments=2 * 100)
    assert rep["passes"] == 2 and rep["draws"] == 4  # 2 passes x 2 materials
