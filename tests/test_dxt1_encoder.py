"""The DXT1 encoder: beats Pillow's own encoder on real photographs, honours alpha and mode."""

import io

import numpy as np
import pytest
from PIL import Image

from model import dxt1

PHOTOS = ["astronaut", "chelsea", "coffee", "rocket", "brick"]


def photo(name):
    from skimage import data

    img = getattr(data, name)()
    if img.ndim == 2:
        img = np.stack([img] * 3, axis=-1)
    return np.ascontiguousarray(img[..., :3])


def pillow_dxt1(img):
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, "DDS", pixel_format="DXT1")
    buf.seek(0)
    with Image.open(buf) as im:
        return np.asarray(im.convert("RGB"))


@pytest.mark.parametrize("name", PHOTOS)
def test_beats_pillow_psnr_on_photographs(name):
    img = photo(name)
    h, w = img.shape[:2]
    ours = dxt1.psnr(dxt1.decode(dxt1.encode(img), w, h), img)
    theirs = dxt1.psnr(pillow_dxt1(img), img)
    assert ours > theirs + 1.0, f"{name}: ours {ours:.2f} dB, Pillow {theirs:.2f} dB"


def test_uses_both_block_modes_on_a_photograph():
    img = photo("chelsea")[:128, :128]
    c0, c1, _ = dxt1.block_fields(dxt1.encode(img))
    three = np.count_nonzero(c0 <= c1)
    assert 0 < three < c0.size


@pytest.mark.parametrize("mode", ["nvidia", "amd", "exact"])
def test_encoding_for_a_mode_is_better_for_that_decoder(mode):
    img = photo("coffee")[100:228, 200:328]
    for_mode = dxt1.decode(dxt1.encode(img, mode), 128, 128, mode)
    for_ideal = dxt1.decode(dxt1.encode(img, "ideal"), 128, 128, mode)
    assert dxt1.psnr(for_mode, img) > dxt1.psnr(for_ideal, img)


def test_transparent_texels_get_the_transparent_code():
    img = photo("astronaut")[:64, :64]
    rgba = np.dstack([img, np.full((64, 64), 255, np.uint8)])
    yy, xx = np.mgrid[0:64, 0:64]
    hole = (xx - 30) ** 2 + (yy - 30) ** 2 < 200
    rgba[hole, 3] = 0
    rgba[0, 0, 3] = 100  # alpha < 128 counts as transparent
    hole[0, 0] = True
    dec = dxt1.decode(dxt1.encode(rgba), 64, 64)
    assert np.array_equal(dec[..., 3] == 0, hole)
    # the opaque texels of those blocks are still reproduced
    assert dxt1.psnr(dec[~hole][None], img[~hole][None]) > 28


def test_flat_colours_are_hit_exactly_through_interpolation():
    # a flat colour that RGB565 endpoints alone cannot represent, e.g. (100, 150, 200)
    img = np.zeros((4, 4 * 6, 3), np.uint8)
    cols = [
        (100, 150, 200),
        (1, 2, 3),
        (254, 253, 252),
        (128, 128, 128),
        (77, 3, 250),
        (10, 200, 30),
    ]
    for k, c in enumerate(cols):
        img[:, 4 * k : 4 * k + 4] = c
    dec = dxt1.decode(dxt1.encode(img), 24, 4)[..., :3].astype(int)
    assert np.abs(dec - img).max() <= 2
