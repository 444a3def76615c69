"""Texture golden model: sampling on tiny known textures, sources, DXT1 round trips."""

import numpy as np
import pytest
import skimage.data

from model.texture import (
    TextureError,
    build_mips,
    checker,
    dxt1_roundtrip,
    load_texture,
    sample,
    sample_mipmapped,
    value_noise,
)

# 2x2 RGB texture: texel (x, y) -> distinct colours
TEX = np.array([[[1.0, 0, 0], [0, 1.0, 0]], [[0, 0, 1.0], [1.0, 1.0, 1.0]]])


def psnr(a, b):
    return 10 * np.log10(1.0 / np.mean((np.asarray(a, float) - np.asarray(b, float)) ** 2))


def test_nearest_hits_texel_centres_and_wraps_or_clamps():
    centres = np.array([[0.25, 0.25], [0.75, 0.25], [0.25, 0.75], [0.75, 0.75]])
    np.testing.assert_array_equal(sample(TEX, centres, "nearest"), TEX.reshape(-1, 3))
    # wrap: one period further is the same texel; clamp: beyond the edge is the edge texel
    np.testing.assert_array_equal(
        sample(TEX, centres + [1, -2], "nearest", "wrap"), TEX.reshape(-1, 3)
    )
    out = sample(TEX, np.array([[1.7, 0.25], [-0.4, 0.75], [0.25, 5.0]]), "nearest", "clamp")
    np.testing.assert_array_equal(out, [TEX[0, 1], TEX[1, 0], TEX[1, 0]])


def test_bilinear_weights():
    # at a texel centre: that texel exactly
    np.testing.assert_allclose(sample(TEX, [[0.25, 0.25]], "bilinear"), [TEX[0, 0]])
    # halfway between the two top texels: their mean
    np.testing.assert_allclose(
        sample(TEX, [[0.5, 0.25]], "bilinear"), [(TEX[0, 0] + TEX[0, 1]) / 2]
    )
    # the centre of all four: the mean of all four
    np.testing.assert_allclose(sample(TEX, [[0.5, 0.5]], "bilinear"), [TEX.mean(axis=(0, 1))])
    # a quarter of the way from texel (0,0) to (1,0) in x
    np.testing.assert_allclose(
        sample(TEX, [[0.375, 0.25]], "bilinear"), [0.75 * TEX[0, 0] + 0.25 * TEX[0, 1]]
    )


def test_bilinear_at_the_border_wrap_vs_clamp():
    # u = 0 lies halfway between texel 0 and (wrapped) texel 1 of the 2-wide texture
    at_edge = [[0.0, 0.25]]
    np.testing.assert_allclose(
        sample(TEX, at_edge, "bilinear", "wrap"), [(TEX[0, 0] + TEX[0, 1]) / 2]
    )
    np.testing.assert_allclose(sample(TEX, at_edge, "bilinear", "clamp"), [TEX[0, 0]])
    # a 1-D ramp: wrap blends the last texel with the first
    ramp = np.array([[[0.0], [0.25], [0.5], [1.0]]])
    np.testing.assert_allclose(sample(ramp, [[0.0, 0.5]], "bilinear", "wrap"), [[0.5]])
    np.testing.assert_allclose(sample(ramp, [[1.0, 0.5]], "bilinear", "clamp"), [[1.0]])


def test_sampling_is_vectorized_and_checks_inputs():
    uv = np.random.default_rng(0).random((10000, 2)) * 4 - 2
    out = sample(TEX, uv, "bilinear", "wrap")
    assert out.shape == (10000, 3) and np.all((out >= 0) & (out <= 1))
    with pytest.raises(TextureError, match="filter"):
        sample(TEX, uv, "trilinear")
    with pytest.raises(TextureError, match="wrap"):
        sample(TEX, uv, "nearest", "mirror")
    with pytest.raises(TextureError, match="NaN"):
        sample(TEX, [[np.nan, 0]])


def test_mip_chain_and_trilinear():
    tex = np.random.default_rng(2).random((8, 8, 3))
    mips = build_mips(tex)
    assert [m.shape[:2] for m in mips] == [(8, 8), (4, 4), (2, 2), (1, 1)]
    for m in mips:
        np.testing.assert_allclose(m.mean(axis=(0, 1)), tex.mean(axis=(0, 1)))
    uv = np.array([[0.3, 0.6], [0.1, 0.9]])
    np.testing.assert_allclose(sample_mipmapped(mips, uv, [0, 0]), sample(tex, uv))
    np.testing.assert_allclose(sample_mipmapped(mips, uv, [3, 3]), np.tile(mips[3][0, 0], (2, 1)))
    half = sample_mipmapped(mips, uv, [0.5, 0.5])
    np.testing.assert_allclose(half, 0.5 * sample(mips[0], uv) + 0.5 * sample(mips[1], uv))


def test_procedural_sources():
    c = checker((8, 8), 2, ((1, 1, 1), (0, 0, 0)))
    assert c[0, 0].tolist() == [1, 1, 1] and c[0, 4].tolist() == [0, 0, 0]
    assert c[4, 4].tolist() == [1, 1, 1]
    n = value_noise((32, 16), seed=1)
    assert n.shape == (16, 32) and n.min() == 0 and n.max() == 1
    np.testing.assert_array_equal(n, value_noise((32, 16), seed=1))  # seeded
    t = load_texture(
        {
            "source": "checker",
            "size": [16, 16],
            "squares": 4,
            "colors": [[1, 0, 0], [0, 0, 1]],
            "filter": "nearest",
        }
    )
    assert t.texels.shape == (16, 16, 3)
    np.testing.assert_array_equal(t.sample([[0.01, 0.01]]), [[1, 0, 0]])
    np.testing.assert_array_equal(t.sample([[0.3, 0.01]]), [[0, 0, 1]])


def test_skimage_and_png_sources(tmp_path):
    from PIL import Image

    t = load_texture({"source": "skimage:brick", "size": [64, 32], "tint": [1, 0.5, 0.25]})
    assert t.texels.shape == (32, 64, 3)
    assert np.all(t.texels[..., 1] <= t.texels[..., 0] + 1e-9)  # tinted
    img = (np.arange(48).reshape(4, 4, 3) * 5).astype(np.uint8)
    Image.fromarray(img).save(tmp_path / "t.png")
    p = load_texture("t.png", base_dir=tmp_path)
    np.testing.assert_array_equal(p.u8, img)
    np.testing.assert_allclose(p.texels, img / 255.0)


@pytest.mark.parametrize(
    "spec, match",
    [
        ({"source": "skimage:nosuchimage"}, "skimage has no image"),
        ({"source": "missing.png"}, "does not exist"),
        ({"source": "checker", "filter": "cubic"}, r"floor\.filter"),
        ({"source": "checker", "size": [0, 4]}, r"floor\.size"),
        ({"source": "checker", "squaers": 3}, "unknown field 'squaers'"),
        ({"source": "checker", "dxt1": "s3"}, r"floor\.dxt1"),
        ({"source": "checker", "tint": [2, 0, 0]}, r"floor\.tint"),
    ],
)
def test_texture_errors_name_the_field(spec, match, tmp_path):
    with pytest.raises(TextureError, match=match):
        load_texture(spec, base_dir=tmp_path, where="textures.floor")


def test_dxt1_smooth_gradient_psnr():
    # a smooth 64x64 gradient through red, green and a constant blue: DXT1 keeps > 36 dB
    x = np.linspace(0, 1, 64)
    g = np.stack([x[None, :].repeat(64, 0), x[:, None].repeat(64, 1), np.full((64, 64), 0.5)], -1)
    g8 = np.floor(g * 255 + 0.5).astype(np.uint8)
    golden, blocks, decoded = dxt1_roundtrip(g8, "ideal")
    assert blocks.shape == (16, 16)
    assert psnr(golden, g8 / 255.0) > 36.0
    # the integer decode (what the TMU RTL gives: bit-replicated endpoints, truncating
    # divide) stays within 1.5 LSB of the real-arithmetic palette
    assert np.max(np.abs(decoded / 255.0 - golden)) <= 1.5 / 255


def test_dxt1_photograph_psnr():
    photo = skimage.data.astronaut()[192:320, 192:320]  # 128x128 of the face and suit
    golden, _, _ = dxt1_roundtrip(photo, "ideal")
    assert psnr(golden, photo / 255.0) > 32.0  # measured 34.2 dB
    # the texture loader's DXT1 texels are exactly the float decode of its blocks
    from model import dxt1

    t = load_texture({"source": "skimage:astronaut", "size": [64, 64], "dxt1": True})
    assert t.blocks is not None and t.blocks.shape == (16, 16) and t.dxt1_mode == "ideal"
    np.testing.assert_array_equal(t.texels, dxt1.decode_float(t.blocks, 64, 64)[..., :3])
    plain = load_texture({"source": "skimage:astronaut", "size": [64, 64]})
    assert psnr(t.texels, plain.texels) > 26.0  # measured 27.7 dB (downscaled: busy blocks)


def test_dds_texture_is_the_float_decode_of_its_blocks(tmp_path):
    from model import dds, dxt1

    img = skimage.data.coffee()[:64, :64]
    dds.encode_dds(tmp_path / "c.dds", img, mips=True)
    t = load_texture({"source": "c.dds", "mipmap": True, "filter": "nearest"}, tmp_path)
    stored = dds.read_dds(tmp_path / "c.dds")
    np.testing.assert_array_equal(t.blocks, stored.levels[0])
    np.testing.assert_array_equal(t.texels, dxt1.decode_float(stored.levels[0], 64, 64)[..., :3])
    assert len(t.mips) == len(stored.levels) == 7
    assert psnr(t.texels, img / 255.0) > 30
    with pytest.raises(TextureError, match=r"tex\.tint: not allowed for a \.dds"):
        load_texture({"source": "c.dds", "tint": [1, 1, 1]}, tmp_path, where="tex")
    (tmp_path / "bad.dds").write_bytes(b"DDS nonsense")
    with pytest.raises(TextureError, match=r"tex\.source"):
        load_texture({"source": "bad.dds"}, tmp_path, where="tex")


def test_texture_lod_from_uv_derivatives():
    from model.shading import texture_lod
    from model.texture import Texture

    tex = Texture(texels=np.zeros((64, 128, 3)))
    # 2 texels per pixel along x (128 * 1/64), 0.5 along y: the larger footprint decides
    dx = np.array([[1 / 64, 0.0], [1 / 512, 0.0], [0.0, 0.0]])
    dy = np.array([[0.0, 1 / 128], [0.0, 1 / 256], [0.0, 1 / 16]])
    np.testing.assert_allclose(texture_lod(tex, dx, dy), [1.0, 0.0, 2.0])
    # magnification clamps at level 0
    assert texture_lod(tex, np.array([[1e-4, 0]]), np.array([[0, 1e-4]]))[0] == 0.0


def test_dxt1_cache_returns_the_encoders_blocks_and_keys_on_pixels_and_version(
    tmp_path, monkeypatch
):
    from model import dxt1
    from model import texture as tx

    monkeypatch.setenv("AKCEL_BUILD_DIR", str(tmp_path))
    img = np.random.default_rng(3).integers(0, 256, (8, 12, 3), dtype=np.uint8)
    fresh = dxt1.encode(img, mode="ideal")
    first = tx.dxt1_encode(img, "ideal")
    np.testing.assert_array_equal(first, fresh)
    files = sorted((tmp_path / "texture_cache").glob("dxt1-*.npy"))
    assert len(files) == 1
    calls = []
    real = dxt1.encode
    monkeypatch.setattr(dxt1, "encode", lambda *a, **k: calls.append(1) or real(*a, **k))
    # a hit: the stored blocks, no encoder run
    np.testing.assert_array_equal(tx.dxt1_encode(img, "ideal"), fresh)
    assert calls == []
    # one texel different, another decoder mode or another encoder version: a miss
    other = img.copy()
    other[0, 0, 0] ^= 1
    np.testing.assert_array_equal(tx.dxt1_encode(other, "ideal"), real(other, mode="ideal"))
    assert len(calls) == 1
    tx.dxt1_encode(img, dxt1.DXT1_MODES[-1])
    version = tx._encoder_version
    monkeypatch.setattr(tx, "_encoder_version", lambda: "edited")
    tx.dxt1_encode(img, "ideal")
    assert len(calls) == 3
    # a torn file is recomputed, not trusted
    files[0].write_bytes(b"\x93NUMPY garbage")
    monkeypatch.setattr(tx, "_encoder_version", version)
    np.testing.assert_array_equal(tx.dxt1_encode(img, "ideal"), fresh)
    assert len(calls) == 4


def test_cached_mip_chain_texture_equals_an_uncached_load(tmp_path, monkeypatch):
    from model import texture as tx

    spec = {"source": "noise", "size": [16, 8], "seed": 5, "dxt1": True, "mipmap": True}
    monkeypatch.setenv("AKCEL_TEXTURE_CACHE", "0")
    plain = tx._load_texture(spec)
    monkeypatch.setenv("AKCEL_TEXTURE_CACHE", "1")
    monkeypatch.setenv("AKCEL_BUILD_DIR", str(tmp_path))
    for _ in range(2):  # the second load reads every level from the cache
        got = tx._load_texture(spec)
        assert len(got.mip_blocks) == len(plain.mip_blocks) == 5
        for a, b in zip(got.mip_blocks, plain.mip_blocks):
            np.testing.assert_array_equal(a, b)
        for a, b in zip(got.mips, plain.mips):
            np.testing.assert_array_equal(a, b)
    assert len(list((tmp_path / "texture_cache").glob("dxt1-*.npy"))) == 5


def test_skimage_photo_cache_equals_skimage(tmp_path, monkeypatch):
    from model import texture as tx

    monkeypatch.setenv("AKCEL_BUILD_DIR", str(tmp_path))
    first = tx._skimage("brick", "t")
    (path,) = (tmp_path / "texture_cache").glob("skimage-*-brick.npy")
    monkeypatch.setattr(tx, "_skimage_load", lambda *a: pytest.fail("cache not used"))
    again = tx._skimage("brick", "t")
    np.testing.assert_array_equal(again, skimage.data.brick())
    assert again.dtype == first.dtype == skimage.data.brick().dtype
