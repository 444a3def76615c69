"""The DXT1 integer models: formulas, references (Pillow, texture2ddecoder), conformance."""

from fractions import Fraction

import numpy as np
import pytest
import texture2ddecoder
from PIL import Image

from model import dxt1
from model.dxt1 import DXT1_MODES, DXT1Error

PAIRS5 = np.meshgrid(np.arange(32), np.arange(32), indexing="ij")
PAIRS6 = np.meshgrid(np.arange(64), np.arange(64), indexing="ij")


def random_blocks(n, seed):
    rng = np.random.default_rng(seed)
    b = rng.integers(0, 1 << 63, n, dtype=np.uint64) * np.uint64(2)
    b |= rng.integers(0, 2, n).astype(np.uint64)
    # a share of blocks with equal endpoints (3-colour, the c0 == c1 corner)
    same = rng.random(n) < 0.05
    c0 = b & np.uint64(0xFFFF)
    b = np.where(same, (b & ~np.uint64(0xFFFF0000)) | (c0 << np.uint64(16)), b)
    return b


def photo(name, size=None):
    from skimage import data

    img = getattr(data, name)()
    if img.ndim == 2:
        img = np.stack([img] * 3, axis=-1)
    img = img[..., :3]
    if size:
        img = img[: size[1], : size[0]]
    return np.ascontiguousarray(img)


def test_expansion_is_bit_replication_not_rounding():
    v5, v6 = np.arange(32), np.arange(64)
    assert np.array_equal(dxt1.expand(v5, 5), (v5 << 3) | (v5 >> 2))
    diff5 = v5[dxt1.expand(v5, 5) != np.floor(v5 * 255 / 31 + 0.5)]
    diff6 = v6[dxt1.expand(v6, 6) != np.floor(v6 * 255 / 63 + 0.5)]
    assert diff5.tolist() == [3, 7, 24, 28]
    assert diff6.tolist() == [11, 12, 13, 14, 15, 48, 49, 50, 51, 52]


def _nearest(num, den):
    """Nearest integer to num/den (real arithmetic), ties up, as exact rationals."""
    return np.vectorize(lambda n, d: int(Fraction(int(n), int(d)) + Fraction(1, 2)) // 1)(num, den)


@pytest.mark.parametrize("bits", [5, 6])
def test_exact_mode_divider_free_form_equals_real_arithmetic(bits):
    a, b = PAIRS5 if bits == 5 else PAIRS6
    m = (1 << bits) - 1
    p0, p1, c2, c3, h = dxt1.channel_palette(a, b, bits, "exact")
    assert np.array_equal(p0, _nearest(255 * a, m))
    assert np.array_equal(p1, _nearest(255 * b, m))
    assert np.array_equal(c2, _nearest(255 * (2 * a + b), 3 * m))
    assert np.array_equal(c3, _nearest(255 * (a + 2 * b), 3 * m))
    assert np.array_equal(h, _nearest(255 * (a + b), 2 * m))


def test_exact_ties_only_where_documented():
    for bits, want in ((5, [31]), (6, [21, 63, 105])):
        m = (1 << bits) - 1
        s = np.arange(2 * m + 1)
        ties = s[(255 * s) % (2 * m) == m]  # 255*s/(2M) has fraction exactly 1/2
        assert ties.tolist() == want


def test_nvidia_green_trunc_equals_floor():
    a, b = PAIRS6
    ea, eb = dxt1.expand(a, 6), dxt1.expand(b, 6)
    d = eb - ea
    floor = (256 * ea + (d >> 2) + 128 + 80 * d) >> 8
    assert np.array_equal(dxt1.channel_palette(a, b, 6, "nvidia")[2], floor)


def test_nvidia_red_blue_skip_expansion():
    a, b = PAIRS5
    _, _, c2, _, h = dxt1.channel_palette(a, b, 5, "nvidia")
    assert np.array_equal(c2, (2 * a + b) * 22 // 8)
    assert np.array_equal(h, (a + b) * 33 // 8)
    # and this differs from the ideal interpolation of the expanded values
    assert not np.array_equal(c2, dxt1.channel_palette(a, b, 5, "ideal")[2])


@pytest.mark.parametrize("mode", DXT1_MODES)
def test_palette_stays_in_range_and_swaps(mode):
    for bits, (a, b) in ((5, PAIRS5), (6, PAIRS6)):
        p0, p1, c2, c3, h = dxt1.channel_palette(a, b, bits, mode)
        for v in (p0, p1, c2, c3, h):
            assert v.min() >= 0 and v.max() <= 255
        # colour 3 is colour 2 with the endpoints swapped
        assert np.array_equal(c3, dxt1.channel_palette(b, a, bits, mode)[2])
        # interpolated colours lie between the endpoints (monotone interpolation)
        lo, hi = np.minimum(p0, p1), np.maximum(p0, p1)
        assert np.all((c2 >= lo) & (c2 <= hi)) and np.all((h >= lo) & (h <= hi))


def test_ideal_equals_pillow_bcn_on_random_blocks():
    b = random_blocks(64 * 64, seed=1).reshape(64, 64)
    raw = b.astype("<u8").tobytes()
    pil = np.asarray(Image.frombytes("RGBA", (256, 256), raw, "bcn", 1))
    assert np.array_equal(dxt1.decode(b, 256, 256, "ideal"), pil)


def pillow_encoded_blocks(img):
    """Blocks from Pillow's own DXT1 encoder (another tool's blocks), whole blocks only."""
    import io

    buf = io.BytesIO()
    Image.fromarray(img).save(buf, "DDS", pixel_format="DXT1")
    raw = buf.getvalue()[128:]
    h, w = img.shape[:2]
    return np.frombuffer(raw, "<u8").astype(np.uint64).reshape(h // 4, w // 4)


@pytest.mark.parametrize(
    "name,encoder",
    [("astronaut", "pillow"), ("coffee", "pillow"), ("chelsea", "akcel"), ("rocket", "akcel")],
)
def test_ideal_equals_pillow_and_texture2ddecoder_on_photographs(name, encoder):
    img = photo(name)
    h, w = img.shape[:2]
    w4, h4 = w - w % 4, h - h % 4  # Pillow's raw bcn decoder wants whole blocks
    img = np.ascontiguousarray(img[:h4, :w4])
    if encoder == "pillow":
        blocks = pillow_encoded_blocks(img)
    else:  # ours, quick settings: it uses 3-colour blocks too
        blocks = dxt1.encode(img, refine=1, search=0)
    raw = blocks.astype("<u8").tobytes()
    pil = np.asarray(Image.frombytes("RGBA", (w4, h4), raw, "bcn", 1))
    ours = dxt1.decode(blocks, w4, h4, "ideal")
    assert np.array_equal(ours, pil)
    t2d = np.frombuffer(texture2ddecoder.decode_bc1(raw, w4, h4), np.uint8).reshape(h4, w4, 4)
    assert np.array_equal(t2d[..., [2, 1, 0]], ours[..., :3])
    # texture2ddecoder decodes the transparent code as opaque black: our alpha=False
    assert np.array_equal(t2d[..., [2, 1, 0, 3]], dxt1.decode(blocks, w4, h4, alpha=False))


def test_texture2ddecoder_on_random_blocks_opaque_black():
    b = random_blocks(32 * 32, seed=2).reshape(32, 32)
    raw = b.astype("<u8").tobytes()
    t2d = np.frombuffer(texture2ddecoder.decode_bc1(raw, 128, 128), np.uint8).reshape(128, 128, 4)
    assert np.array_equal(t2d[..., [2, 1, 0, 3]], dxt1.decode(b, 128, 128, alpha=False))


def test_all_pair_blocks_cover_every_pair_mode_and_code():
    b = dxt1.sweep_blocks()
    c0, c1, codes = dxt1.block_fields(b)
    four = c0 > c1
    (r0, g0, b0), (r1, g1, b1) = dxt1.split565(c0), dxt1.split565(c1)
    for v0, v1, n in ((g0, g1, 64), (b0, b1, 32)):
        for f in (True, False):
            sel = four == f
            assert len(set(zip(v0[sel].tolist(), v1[sel].tolist()))) == n * n
    assert len(set(zip(r0.tolist(), r1.tolist()))) == 32 * 32
    assert all(set(row) == {0, 1, 2, 3} for row in codes[:50].tolist())


def _d3d_reference(c0, c1):
    """D3D11.3's exact value: real interpolation of the MSB-replicated 8-bit endpoints."""
    four = (c0 > c1)[:, None]
    e0, e1 = (
        np.stack([dxt1.expand(v, n) for v, n in zip(dxt1.split565(c), (5, 6, 5))], -1) / 255.0
        for c in (c0, c1)
    )
    mid = np.where(four, (2 * e0 + e1) / 3, (e0 + e1) / 2)
    last = np.where(four, (e0 + 2 * e1) / 3, 0.0)
    return np.stack([e0, e1, mid, last], axis=1), np.abs(e0 - e1)[:, None, :]


@pytest.mark.parametrize("mode", [m for m in DXT1_MODES if m != "exact"])
def test_d3d11_conformance_bound(mode):
    """|decoded - exact| < 1/255 + 0.03 * |e0 - e1| on every pair, mode and code."""
    b = dxt1.sweep_blocks()
    c0, c1, _ = dxt1.block_fields(b)
    pal = dxt1.palette(c0, c1, mode)[..., :3].astype(np.float64) / 255
    ref, span = _d3d_reference(c0, c1)
    assert np.all(np.abs(pal - ref) < 1 / 255 + 0.03 * span)
    # 0.0 and 1.0 are exact
    assert np.all(pal[ref == 0.0] == 0.0) and np.all(pal[ref == 1.0] == 1.0)


def test_exact_mode_is_the_nearest_8bit_value_and_within_1lsb_of_every_mode():
    b = dxt1.sweep_blocks()
    c0, c1, _ = dxt1.block_fields(b)
    ex = dxt1.palette(c0, c1, "exact")[..., :3].astype(np.float64)
    real = dxt1.float_palette(c0, c1)[..., :3] * 255
    assert np.abs(ex - real).max() <= 0.5 + 1e-9
    span = np.abs(ex[:, 0] - ex[:, 1])[:, None, :]
    for mode in DXT1_MODES:
        pal = dxt1.palette(c0, c1, mode)[..., :3].astype(np.float64)
        # against the 8-bit exact decode the bound holds with <= (1 LSB at span 0 is the
        # E5/E6 vs round(255 q / M) endpoint difference) except NVIDIA's green, whose
        # worst case is 2 LSB at a 32-LSB span (bound 1.96): documented in docs/arch/dxt1.md
        slack = 0.05 if mode == "nvidia" else 1e-9
        assert np.all(np.abs(pal - ex) <= 1 + 0.03 * span + slack)


def test_modes_disagree_by_the_documented_amounts():
    b = random_blocks(10000, seed=3)
    c0, c1, _ = dxt1.block_fields(b)
    ref = dxt1.palette(c0, c1, "ideal").astype(int)
    worst = {
        m: np.abs(dxt1.palette(c0, c1, m).astype(int) - ref).max(axis=(0, 1)) for m in DXT1_MODES
    }
    assert worst["round4"].max() == 1
    assert worst["exact"].max() == 1
    assert worst["amd"].max() == 2
    assert worst["nvidia"][1] == 6 and max(worst["nvidia"][0], worst["nvidia"][2]) == 1
    same = np.all(dxt1.palette(c0, c1, "nvidia") == dxt1.palette(c0, c1, "ideal"), axis=(1, 2))
    assert 0.2 < same.mean() < 0.35  # "about a quarter of random blocks decode identically"


def test_transparent_code_and_opaque_black():
    # 3-colour block (c0 <= c1), every texel code 3
    blk = dxt1.make_blocks(0x1234, 0x5678, np.full(16, 3))
    t = dxt1.decode(np.array([[blk]]), 4, 4)
    assert np.all(t == 0)
    o = dxt1.decode(np.array([[blk]]), 4, 4, alpha=False)
    assert np.all(o[..., :3] == 0) and np.all(o[..., 3] == 255)
    # equal endpoints are the 3-colour mode too
    eq = dxt1.make_blocks(0xFFFF, 0xFFFF, np.array([0, 1, 2, 3] * 4))
    t = dxt1.decode(np.array([[eq]]), 4, 4)
    assert t[0, 3].tolist() == [0, 0, 0, 0] and t[0, 2].tolist() == [255, 255, 255, 255]
    # 4-colour block: code 3 opaque
    four = dxt1.make_blocks(0xFFFF, 0x0000, np.full(16, 3))
    assert np.all(dxt1.decode(np.array([[four]]), 4, 4)[..., 3] == 255)


def test_texel_layout_in_block():
    # code of texel (x, y) = bits >> 2*(4y+x): put code 1 only at (x=3, y=1)
    codes = np.zeros(16, int)
    codes[4 * 1 + 3] = 1
    blk = dxt1.make_blocks(0xF800, 0x001F, codes)  # c0 red, c1 blue, 4-colour
    t = dxt1.decode(np.array([[blk]]), 4, 4)
    assert t[1, 3, :3].tolist() == [0, 0, 255]
    assert (t[..., 2] == 255).sum() == 1
    # byte 4 + y holds row y, x = 0 in its two low bits
    raw = np.array([blk], dtype="<u8").tobytes()
    assert raw[5] == 1 << 6


@pytest.mark.parametrize("w,h", [(1, 1), (5, 3), (13, 7), (4, 9)])
def test_sizes_not_a_multiple_of_4(w, h):
    yy, xx = np.mgrid[0:h, 0:w]
    t = (xx + 2 * yy) / 20  # colours along one line: DXT1 fits them well
    img = np.floor(np.array([20, 200, 90]) + t[..., None] * np.array([100, -80, 30]))
    img = img.astype(np.uint8)
    blocks = dxt1.encode(img)
    assert blocks.shape == (-(-h // 4), -(-w // 4))
    out = dxt1.decode(blocks, w, h)
    assert out.shape == (h, w, 4)
    # the decode is the crop of the padded decode
    full = dxt1.decode(blocks, blocks.shape[1] * 4, blocks.shape[0] * 4)
    assert np.array_equal(out, full[:h, :w])
    err = np.abs(out[..., :3].astype(int) - img)
    assert err.mean() < 4
    assert err[-1, -1].max() < 12  # the last texel sits in a partial block


def test_decode_float_is_the_real_arithmetic_palette():
    b = random_blocks(16 * 16, seed=4).reshape(16, 16)
    f = dxt1.decode_float(b, 64, 64)
    e = dxt1.decode(b, 64, 64, "exact").astype(np.float64) / 255
    assert f.dtype == np.float64 and f.min() >= 0 and f.max() <= 1
    # exact mode is the nearest 8-bit value of the real palette
    assert np.abs(f - e).max() <= 0.5 / 255 + 1e-12
    assert np.array_equal(f[..., 3] == 0, e[..., 3] == 0)


@pytest.mark.parametrize(
    "call,match",
    [
        (lambda: dxt1.decode(np.zeros((2, 2), np.uint64), 8, 8, "s3tc"), "mode 's3tc'"),
        (lambda: dxt1.decode(np.zeros((2, 3), np.uint64), 8, 8), r"needs \(2, 2\)"),
        (lambda: dxt1.decode(np.zeros((2, 2), np.int32), 8, 8), "uint64"),
        (lambda: dxt1.decode(np.zeros((1, 1), np.uint64), 0, 4), "must be >= 1"),
        (lambda: dxt1.encode(np.zeros((4, 4), np.uint8)), r"\(H, W, 3\)"),
        (lambda: dxt1.encode(np.zeros((4, 4, 3)) + 0.5), "uint8"),
        (lambda: dxt1.encode(np.zeros((4, 4, 3), np.uint8), mode="x"), "valid modes"),
    ],
)
def test_bad_input_is_named(call, match):
    with pytest.raises(DXT1Error, match=match):
        call()


@pytest.mark.parametrize("mode", DXT1_MODES)
def test_fast_palette_table_equals_palette(mode):
    b = dxt1.sweep_blocks()
    c0, c1, _ = dxt1.block_fields(b)
    assert np.array_equal(dxt1.rgb_palette_fast(c0, c1, mode), dxt1.palette(c0, c1, mode)[..., :3])
