"""model.accum_int: exact division, dither, downsample, rounding error bounds, config checks."""

import numpy as np
import pytest

from model.aa import box_downsample
from model.accum_int import (
    DITHER_MATRIX,
    AccumBuffer,
    AccumConfig,
    AccumConfigError,
    check_sequence,
    divide_round,
    division_table,
    reciprocal,
    rgb565_from_rgb888,
    rgb888_from_rgb565,
)
from model.errors import ConfigError


def _round_half_up(s, d):
    return (2 * s + d) // (2 * d)


def test_division_is_exact_for_every_sum_up_to_256_passes():
    """Exhaustive: every divisor 1..256, every sum 0..255*D that N passes can produce."""
    for d in range(1, 257):
        s = np.arange(255 * d + 1, dtype=np.int64)
        got = divide_round(s, d)
        assert np.array_equal(got, _round_half_up(s, d)), d


def test_reciprocal_shape_fits_one_dsp_at_256_and_pow2_is_a_shift():
    mult, shift, pow2 = division_table(256)
    # t = s + D//2 < 2**16 and M < 2**17: one 18x18 multiplier per channel
    assert int(mult.max()) < (1 << 17)
    assert (255 * 256 + 128) < (1 << 16)
    for k in range(9):
        assert reciprocal(1 << k) == (1, k) and pow2[1 << k]
    assert not pow2[3] and mult[3] > 1


@pytest.mark.slow
def test_division_is_exact_for_sampled_large_divisors():
    """Divisors up to max_weight 4096 (the largest instance): the hardest ones (largest M,
    smallest slack) and a random sample, each over every sum 0..255*D."""
    mult, shift, _ = division_table(4096)
    rng = np.random.default_rng(0)
    ds = set(rng.integers(257, 4097, 40).tolist())
    ds |= set(np.argsort(mult)[-10:].tolist()) | {4095, 4093, 3000, 257}
    for d in sorted(ds):
        s = np.arange(255 * d + 1, dtype=np.int64)
        assert np.array_equal(divide_round(s, d), _round_half_up(s, d)), d


def test_saturates_above_the_range():
    assert divide_round(np.array([255 * 3 + 2, 10**6]), 3).tolist() == [255, 255]


def _passes(n, shape, seed):
    """n jittered-looking float passes: a smooth image plus per-pass sub-pixel noise."""
    rng = np.random.default_rng(seed)
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w]
    base = 0.5 + 0.45 * np.sin(xx[..., None] * 0.7 + yy[..., None] * 0.3 + np.arange(3))
    return [np.clip(base + rng.normal(0, 0.1, (h, w, 3)), 0, 1) for _ in range(n)]


@pytest.mark.parametrize("n", [1, 2, 3, 4, 8, 16, 64, 256])
def test_resolved_within_one_lsb_of_float_average_and_no_drift(n):
    h, w = 12, 16
    passes = _passes(n, (h, w), seed=n)
    buf = AccumBuffer(AccumConfig(w, h, max_weight=256))
    for k, p in enumerate(passes):
        q = np.clip(np.floor(p * 255 + 0.5), 0, 255).astype(np.uint8)
        (buf.load if k == 0 else buf.accumulate)(q)
    got = buf.resolve().astype(np.float64)
    ideal = 255.0 * np.mean(passes, axis=0)
    err = got - ideal
    assert np.abs(err).max() <= 1.0
    # round to nearest: no drift with N. Ties (sum = odd multiple of N/2, one sum in N for
    # even N) round up, a bias of 1/(2N) LSB that shrinks as N grows; nothing else
    tie_bias = 0.5 / n if n % 2 == 0 else 0.0
    assert abs(err.mean() - tie_bias) < 0.05
    # the test can tell: a truncating divide drifts by -(N-1)/(2N) LSB, towards -0.5
    trunc = (buf.sums // n).astype(np.float64)
    if n > 1:
        assert (trunc - ideal).mean() < -(n - 1) / (2 * n) + 0.1


def test_downsample_matches_float_box_filter():
    rng = np.random.default_rng(3)
    for k in (2, 3, 4):
        big = rng.integers(0, 256, (5 * k, 7 * k, 3), dtype=np.uint8)
        buf = AccumBuffer(AccumConfig(7, 5, max_scale=4))
        buf.load(big, scale=k)
        got = buf.resolve()
        ideal = box_downsample(big.astype(np.float64), k)
        assert np.abs(got - ideal).max() <= 0.5 + 1e-9  # round to nearest of an exact sum


def test_weighted_passes():
    rng = np.random.default_rng(5)
    a, b = (rng.integers(0, 256, (4, 6, 3), dtype=np.uint8) for _ in range(2))
    buf = AccumBuffer(AccumConfig(6, 4))
    buf.load(a, weight=3)
    buf.accumulate(b, weight=5)
    assert buf.weight == 8
    ideal = (3 * a.astype(float) + 5 * b.astype(float)) / 8
    assert np.abs(buf.resolve() - ideal).max() <= 0.5


def test_rgb565_rounding_and_dither_average():
    v = np.arange(256)
    img = np.repeat(np.repeat(v[None, :, None], 4, axis=0), 3, axis=2).astype(np.uint8)
    out = rgb565_from_rgb888(img, dither=False).astype(float)
    # undithered: nearest level (within 0.5 level + the formula's own slack of ~0.04)
    assert np.abs(out[..., 0] - v * 31 / 255).max() < 0.55
    assert np.abs(out[..., 1] - v * 63 / 255).max() < 0.55
    assert out[..., 0].max() == 31 and out[..., 1].max() == 63 and out.min() == 0
    # dithered: the 4x4 tile average tracks the 8-bit value far better than one level
    tile = np.repeat(np.repeat(v[:, None, None], 4, 1), 3, 2)[:, None].repeat(4, 1)
    tile = tile.transpose(0, 2, 1, 3).reshape(256 * 4, 4, 3)  # 256 tiles of 4x4, stacked
    d = rgb565_from_rgb888(tile.astype(np.uint8), dither=True).astype(float)
    mean_r = d[..., 0].reshape(256, 4, 4).mean(axis=(1, 2))
    assert np.abs(mean_r - v * 31 / 255).max() < 0.1
    assert sorted(DITHER_MATRIX.reshape(-1).tolist()) == list(range(16))


def test_rgb565_expand_endpoints():
    assert rgb888_from_rgb565(np.array([[[31, 63, 31]]])).tolist() == [[[255, 255, 255]]]
    assert rgb888_from_rgb565(np.array([[[0, 0, 0]]])).tolist() == [[[0, 0, 0]]]


def test_words_roundtrip():
    rng = np.random.default_rng(6)
    buf = AccumBuffer(AccumConfig(5, 3, max_weight=16))
    buf.load(rng.integers(0, 256, (3, 5, 3), dtype=np.uint8), weight=7)
    other = AccumBuffer(buf.config)
    other.set_words(buf.words(), buf.weight)
    assert np.array_equal(other.sums, buf.sums)
    assert buf.config.channel_bits == 12  # 255 * 16 = 4080


def test_too_many_passes_are_refused():
    cfg = AccumConfig(4, 4, max_weight=8)
    buf = AccumBuffer(cfg)
    px = np.zeros((4, 4, 3), np.uint8)
    buf.load(px)
    for _ in range(7):
        buf.accumulate(px)
    with pytest.raises(AccumConfigError, match="total weight to 9, more than .* max_weight 8"):
        buf.accumulate(px)
    with pytest.raises(ConfigError, match="need total weight 16"):
        check_sequence(cfg, 4, 1, scale=2)


def test_bad_configs_are_refused():
    with pytest.raises(AccumConfigError, match="three do not fit the 48-bit memory word"):
        AccumConfig(4, 4, max_weight=4096, data_width=48)
    with pytest.raises(AccumConfigError, match="needs 307200 words .* reaches 262144"):
        AccumConfig(640, 480, addr_width=18)
    with pytest.raises(AccumConfigError, match="max_weight 5000"):
        AccumConfig(4, 4, max_weight=5000)
    buf = AccumBuffer(AccumConfig(4, 4))
    with pytest.raises(AccumConfigError, match=r"expected uint8 RGB of shape \(8, 8, 3\)"):
        buf.load(np.zeros((4, 4, 3), np.uint8), scale=2)
    with pytest.raises(AccumConfigError, match="pass weight 0"):
        buf.load(np.zeros((4, 4, 3), np.uint8), weight=0)
    with pytest.raises(AccumConfigError, match="downsample scale 3"):
        buf.load(np.zeros((12, 12, 3), np.uint8), scale=3)
    with pytest.raises(AccumConfigError, match="resolve divisor 0"):
        buf.resolve()


def test_one_and_a_half_downsample_is_the_area_filter():
    rng = np.random.default_rng(7)
    big = rng.integers(0, 256, (9, 12, 3), dtype=np.uint8)
    buf = AccumBuffer(AccumConfig(8, 6, ogss15=True))
    buf.load(big, scale=1.5)
    assert buf.weight == 9
    half = np.repeat(np.repeat(big.astype(float), 2, axis=0), 2, axis=1)
    area = half.reshape(6, 3, 8, 3, 3).mean(axis=(1, 3))
    assert np.array_equal(buf.sums, 9 * area)  # exact: taps 4/2/1, 9 per output
    assert np.abs(buf.resolve() - area).max() <= 0.5 + 1e-9
    with pytest.raises(AccumConfigError, match="weight 1 only"):
        buf.accumulate(big, weight=2, scale=1.5)
    with pytest.raises(AccumConfigError, match="without ogss15"):
        AccumBuffer(AccumConfig(8, 6)).load(big, scale=1.5)
    with pytest.raises(AccumConfigError, match="even buffer size"):
        AccumConfig(7, 6, ogss15=True)
