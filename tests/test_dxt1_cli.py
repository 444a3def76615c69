"""``akcel texture encode|decode``: round trip of a photograph; RTL PNG == model PNG."""

import numpy as np
import pytest
from PIL import Image

from model import dds, dxt1
from sim.cli import main


def write_photo(path, name, box):
    from skimage import data

    x0, y0, x1, y1 = box
    img = getattr(data, name)()[y0:y1, x0:x1, :3]
    Image.fromarray(np.ascontiguousarray(img)).save(path)
    return img


def test_round_trip_reconstructs_a_photograph(tmp_path, capsys):
    img = write_photo(tmp_path / "in.png", "coffee", (150, 80, 301, 181))  # 151 x 101
    assert (
        main(["texture", "encode", str(tmp_path / "in.png"), str(tmp_path / "t.dds"), "--mips"])
        == 0
    )
    assert main(["texture", "decode", str(tmp_path / "t.dds"), str(tmp_path / "out.png")]) == 0
    out = np.asarray(Image.open(tmp_path / "out.png").convert("RGB"))
    assert out.shape == img.shape
    assert dxt1.psnr(out, img) > 32
    tex = dds.read_dds(tmp_path / "t.dds")
    assert len(tex.levels) == 8 and tex.level_size(7) == (1, 1)
    # another reader agrees with the file we wrote
    with Image.open(tmp_path / "t.dds") as im:
        assert np.array_equal(np.asarray(im.convert("RGB")), out)
    assert "PSNR" in capsys.readouterr().out


@pytest.mark.parametrize("mode", ["ideal", "nvidia"])
def test_rtl_backend_png_is_byte_identical_to_model(tmp_path, mode):
    write_photo(tmp_path / "in.png", "astronaut", (180, 60, 210, 83))  # 30 x 23
    assert (
        main(
            ["texture", "encode", str(tmp_path / "in.png"), str(tmp_path / "t.dds"), "--mode", mode]
        )
        == 0
    )
    for backend in ("model", "rtl"):
        assert (
            main(
                [
                    "texture",
                    "decode",
                    str(tmp_path / "t.dds"),
                    str(tmp_path / f"{backend}.png"),
                    "--mode",
                    mode,
                    "--backend",
                    backend,
                    "--no-progress",
                ]
            )
            == 0
        )
    model_png = (tmp_path / "model.png").read_bytes()
    assert model_png == (tmp_path / "rtl.png").read_bytes()
    assert len(model_png) > 1000


def test_rtl_backend_keeps_transparency(tmp_path):
    rgba = np.zeros((9, 10, 4), np.uint8)
    rgba[..., 0] = np.arange(10) * 25
    rgba[..., 3] = 255
    rgba[2:5, 3:7, 3] = 0
    Image.fromarray(rgba).save(tmp_path / "a.png")
    assert main(["texture", "encode", str(tmp_path / "a.png"), str(tmp_path / "a.dds")]) == 0
    for backend in ("model", "rtl"):
        assert (
            main(
                [
                    "texture",
                    "decode",
                    str(tmp_path / "a.dds"),
                    str(tmp_path / f"{backend}.png"),
                    "--backend",
                    backend,
                    "--no-progress",
                ]
            )
            == 0
        )
    assert (tmp_path / "model.png").read_bytes() == (tmp_path / "rtl.png").read_bytes()
    back = np.asarray(Image.open(tmp_path / "rtl.png"))
    assert back.shape == (9, 10, 4) and np.array_equal(back[..., 3] == 0, rgba[..., 3] == 0)


@pytest.mark.slow
@pytest.mark.parametrize("mode", dxt1.DXT1_MODES)
def test_rtl_backend_byte_identical_every_mode_larger_photo(tmp_path, mode):
    write_photo(tmp_path / "in.png", "chelsea", (100, 50, 197, 130))  # 97 x 80
    main(["texture", "encode", str(tmp_path / "in.png"), str(tmp_path / "t.dds"), "--mode", mode])
    for backend in ("model", "rtl"):
        main(
            [
                "texture",
                "decode",
                str(tmp_path / "t.dds"),
                str(tmp_path / f"{backend}.png"),
                "--mode",
                mode,
                "--backend",
                backend,
                "--no-progress",
            ]
        )
    assert (tmp_path / "model.png").read_bytes() == (tmp_path / "rtl.png").read_bytes()


def test_errors_are_one_line(tmp_path, capsys):
    (tmp_path / "bad.dds").write_bytes(b"DDS " + bytes(10))
    assert main(["texture", "decode", str(tmp_path / "bad.dds"), str(tmp_path / "o.png")]) == 2
    err = capsys.readouterr().err
    assert "bad.dds: truncated file" in err and "Traceback" not in err
    assert main(["texture", "encode", str(tmp_path / "nope.png"), str(tmp_path / "o.dds")]) == 2
    assert "nope.png: no such file" in capsys.readouterr().err
    (tmp_path / "junk.png").write_bytes(b"not an image")
    assert main(["texture", "encode", str(tmp_path / "junk.png"), str(tmp_path / "o.dds")]) == 2
    assert "not an image" in capsys.readouterr().err
