"""DDS read/write for DXT1: the peer (Pillow) test files, mip chains, and hostile files."""

import struct
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from model import dds, dxt1
from model.dds import DDSError

ROOT = Path(__file__).resolve().parent.parent
PEER = ROOT.parent / "shared" / "testdata" / "peer-dds"
REFERENCE_PNG = "dxt1-rgb-4bbp-noalpha_MipMaps-1.png"


def peer(name):
    path = PEER / name
    # the peer cases are part of the test suite: a missing folder is a failure, not a skip
    assert path.exists(), f"peer DDS test data missing: {path} (expected shared/ beside the repo)"
    return path


@pytest.mark.parametrize(
    "name", ["dxt1-rgb-4bbp-noalpha_MipMaps-1.dds", "bc1.dds", "bc1_typeless.dds"]
)
def test_peer_files_decode_equal_to_png(name):
    tex = dds.read_dds(peer(name))
    want = np.asarray(Image.open(peer(REFERENCE_PNG)).convert("RGBA"))
    assert (tex.width, tex.height) == (256, 256)
    assert np.array_equal(tex.decode(0, "ideal"), want)
    assert tex.dxgi_format == {"bc1.dds": 71, "bc1_typeless.dds": 70}.get(name)


def test_peer_fuzzer_files_are_refused_fast():
    files = sorted(PEER.glob("timeout-*.dds"))
    assert len(files) == 4, f"expected the 4 fuzzer files in {PEER}"
    for f in files:
        t0 = time.perf_counter()
        with pytest.raises(DDSError) as exc:
            dds.read_dds(f)
        assert time.perf_counter() - t0 < 0.5
        assert str(f) in str(exc.value)


def test_write_read_round_trip_with_mips(tmp_path):
    rng = np.random.default_rng(0)
    w, h = 37, 20  # not a multiple of 4, not square: mips 37x20, 18x10, ... 1x1
    img = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    path = tmp_path / "t.dds"
    tex = dds.encode_dds(path, img, mips=True)
    assert len(tex.levels) == 6 == dds.max_mip_levels(w, h)
    back = dds.read_dds(path)
    assert [lv.shape for lv in back.levels] == [(5, 10), (3, 5), (2, 3), (1, 1), (1, 1), (1, 1)]
    for a, b in zip(tex.levels, back.levels):
        assert np.array_equal(a, b)
    size = 128 + sum(lv.size * 8 for lv in tex.levels)
    assert path.stat().st_size == size
    # Pillow reads our file and decodes level 0 the same
    with Image.open(path) as im:
        assert im.size == (w, h)
        assert np.array_equal(np.asarray(im.convert("RGBA")), back.decode(0))


def test_dx10_header_round_trip(tmp_path):
    blocks = dxt1.encode(np.full((8, 8, 3), 77, np.uint8))
    for srgb, fmt in ((False, 71), (True, 72)):
        path = tmp_path / f"x{fmt}.dds"
        dds.write_dds(path, [blocks], 8, 8, dx10=True, srgb=srgb)
        tex = dds.read_dds(path)
        assert tex.dxgi_format == fmt and np.array_equal(tex.levels[0], blocks)
        assert path.stat().st_size == 148 + 32


def test_load_dds_texture_float(tmp_path):
    img = np.zeros((8, 12, 4), np.uint8)
    img[..., :3] = 200
    img[..., 3] = 255
    img[:4, :4, 3] = 0  # one transparent block
    path = tmp_path / "a.dds"
    dds.encode_dds(path, img)
    t = dds.load_dds_texture(path)
    assert t.shape == (8, 12, 4) and t.dtype == np.float64
    assert np.all(t[:4, :4, 3] == 0) and np.all(t[4:, :, 3] == 1.0)
    assert np.abs(t[4:, :, :3] - 200 / 255).max() < 4 / 255
    t8 = dds.load_dds_texture(path, mode="ideal")
    assert np.abs(t8 - t).max() <= 1 / 255


def good_file():
    blocks = dxt1.encode(np.full((8, 8, 3), 30, np.uint8))
    return bytearray(dds.dds_bytes([blocks], 8, 8))


def with_mips(count):
    b = good_file()
    struct.pack_into("<I", b, 8, struct.unpack_from("<I", b, 8)[0] | dds.DDSD_MIPMAPCOUNT)
    struct.pack_into("<I", b, 28, count)
    return bytes(b)


def patched(offset, fmt, value):
    b = good_file()
    struct.pack_into(fmt, b, offset, value)
    return bytes(b)


@pytest.mark.parametrize(
    "data,match",
    [
        (b"", r"truncated file \(0 bytes"),
        (b"DDS", "truncated file"),
        (b"PNG " + bytes(200), "wrong magic"),
        (bytes(good_file()[:100]), r"truncated file \(100 bytes, the DDS header needs 128"),
        (bytes(good_file()[:-1]), "truncated file: 159 bytes.* needs 160"),
        (bytes(good_file()) + b"\0" * 8, "8 bytes after the data"),
        (patched(84, "4s", b"DXT5"), "FourCC 'DXT5' is not DXT1"),
        (patched(84, "4s", b"\x01\x02\x03\x04"), "FourCC 0x04030201"),
        (patched(80, "<I", 0x40), "uncompressed pixel format"),
        (patched(4, "<I", 100), "header size field is 100"),
        (patched(12, "<I", 0), "height 0 outside"),
        (patched(16, "<I", 1 << 30), "width 1073741824 outside"),
        (with_mips(9), "mip count 9 too large for 8x8"),
        (with_mips(2), "truncated file: 160 bytes, a 8x8 DXT1 texture with 2 mip"),
        (patched(12, "<I", 16), "truncated file: 160 bytes, a 8x16"),
    ],
)
def test_bad_files_are_named(tmp_path, data, match):
    path = tmp_path / "bad.dds"
    path.write_bytes(data)
    with pytest.raises(DDSError, match=match) as exc:
        dds.read_dds(path)
    assert str(path) in str(exc.value)


def test_mip_count_flag_is_honoured(tmp_path):
    # count 3 without DDSD_MIPMAPCOUNT: one level (and then the data size disagrees)
    b = good_file()
    struct.pack_into("<I", b, 28, 3)
    assert len(dds.parse_dds(bytes(b)).levels) == 1


def test_dx10_other_formats_refused():
    b = bytearray(dds.dds_bytes([dxt1.encode(np.zeros((4, 4, 3), np.uint8))], 4, 4, dx10=True))
    struct.pack_into("<I", b, 128, 98)  # BC7
    with pytest.raises(DDSError, match="DXGI format 98 is not BC1"):
        dds.parse_dds(bytes(b), "x.dds")
    with pytest.raises(DDSError, match="no such file"):
        dds.read_dds("/nonexistent/x.dds")


def test_huge_header_is_refused_without_reading_the_data(tmp_path):
    # a file claiming 16384x16384 with a little data: refused by sizes, instantly
    b = bytearray(dds.dds_bytes([dxt1.encode(np.zeros((4, 4, 3), np.uint8))], 4, 4))
    struct.pack_into("<II", b, 12, 16384, 16384)
    path = tmp_path / "huge.dds"
    path.write_bytes(bytes(b))
    t0 = time.perf_counter()
    with pytest.raises(DDSError, match="truncated file"):
        dds.read_dds(path)
    assert time.perf_counter() - t0 < 0.2
