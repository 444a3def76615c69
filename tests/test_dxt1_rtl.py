"""The Amaranth DXT1 decoder equals the integer model bit for bit, under gaps and backpressure."""

import numpy as np
import pytest

from hdl.dxt1 import DXT1Decoder, decoder_latency, request_words, texels_from_words
from model import dxt1
from model.dxt1 import DXT1_MODES, DXT1Error
from sim.streams import run_streams


def expected_texels(blocks, x, y, mode, alpha=True):
    c0, c1, codes = dxt1.block_fields(np.asarray(blocks, dtype=np.uint64))
    pal = dxt1.palette(c0, c1, mode, alpha)
    code = codes[np.arange(len(c0)), 4 * np.asarray(y) + np.asarray(x)]
    return pal[np.arange(len(c0)), code]


def random_requests(n, seed):
    rng = np.random.default_rng(seed)
    blocks = rng.integers(0, 1 << 63, n, dtype=np.uint64) * np.uint64(2)
    blocks |= rng.integers(0, 2, n).astype(np.uint64)
    # some blocks with c0 == c1 (3-colour by the <= rule)
    same = rng.random(n) < 0.1
    c0 = blocks & np.uint64(0xFFFF)
    blocks = np.where(same, (blocks & ~np.uint64(0xFFFF0000)) | (c0 << np.uint64(16)), blocks)
    return blocks, rng.integers(0, 4, n), rng.integers(0, 4, n)


def run_decoder(
    mode, lanes, blocks, x, y, *, seed=0, valid_prob=1.0, ready_prob=1.0, alpha=True, engine="pysim"
):
    dut = DXT1Decoder(mode, lanes, alpha=alpha)
    words = request_words(blocks, x, y, lanes)
    if engine == "compiled":
        from sim.compiled import compile_component

        model = compile_component(dut, f"dxt1_{mode}_x{lanes}")
        run = model.run(
            {"i": words}, {"o": len(words)}, seed=seed, valid_prob=valid_prob, ready_prob=ready_prob
        )
    else:
        run = run_streams(
            dut,
            {"i": words},
            {"o": len(words)},
            seed=seed,
            valid_prob=valid_prob,
            ready_prob=ready_prob,
        )
    return texels_from_words(run.outputs["o"], lanes), run


@pytest.mark.parametrize("lanes", [1, 4])
@pytest.mark.parametrize("mode", DXT1_MODES)
def test_random_blocks_under_gaps_and_backpressure(mode, lanes):
    n = 160 if lanes == 1 else 192
    blocks, x, y = random_requests(n, seed=hash((mode, lanes)) % 1000)
    got, run = run_decoder(mode, lanes, blocks, x, y, seed=lanes, valid_prob=0.6, ready_prob=0.6)
    assert got.shape == (n, 4)  # every texel accounted for, in order
    assert np.array_equal(got, expected_texels(blocks, x, y, mode))


def test_every_texel_position_and_code_of_one_block_set():
    # all 16 texels of a few blocks in both block modes, opaque-black variant too
    rng = np.random.default_rng(5)
    c0 = rng.integers(0, 1 << 16, 8)
    c1 = rng.integers(0, 1 << 16, 8)
    codes = rng.integers(0, 4, (8, 16))
    codes[:, :4] = [0, 1, 2, 3]
    blocks = np.repeat(dxt1.make_blocks(c0, c1, codes), 16)
    x = np.tile(np.arange(16) % 4, 8)
    y = np.tile(np.arange(16) // 4, 8)
    for alpha in (True, False):
        got, _ = run_decoder(
            "ideal", 4, blocks, x, y, alpha=alpha, valid_prob=0.8, ready_prob=0.5, seed=7
        )
        assert np.array_equal(got, expected_texels(blocks, x, y, "ideal", alpha))
    assert ((c0 > c1).any()) and ((c0 <= c1).any())


@pytest.mark.parametrize("lanes", [1, 4])
def test_one_request_per_clock_and_latency(lanes):
    n = 64
    blocks, x, y = random_requests(n * lanes, seed=9)
    got, run = run_decoder("nvidia", lanes, blocks, x, y)
    oc, ic = run.out_cycles["o"], run.in_cycles["i"]
    assert oc[-1] - oc[0] == n - 1  # sustained: one payload (lanes texels) per clock
    assert ic[-1] - ic[0] == n - 1
    assert oc[0] - ic[0] == decoder_latency("nvidia") == 4
    assert np.array_equal(got, expected_texels(blocks, x, y, "nvidia"))


def test_bad_parameters_are_named():
    with pytest.raises(DXT1Error, match="mode 'geforce'"):
        DXT1Decoder("geforce")
    with pytest.raises(DXT1Error, match="lanes must be 1 or 4"):
        DXT1Decoder("ideal", lanes=2)


def sweep_requests():
    """The exhaustive sweep: every block of :func:`model.dxt1.sweep_blocks`, all 16 texels."""
    blocks = dxt1.sweep_blocks()
    t = np.arange(16)
    return np.repeat(blocks, 16), np.tile(t % 4, len(blocks)), np.tile(t // 4, len(blocks))


@pytest.mark.slow
@pytest.mark.parametrize("mode", DXT1_MODES)
def test_exhaustive_endpoint_pairs_pysim(mode):
    """All 64x64 green and 32x32 red/blue endpoint pairs, both block modes, every code, every
    texel position: 132,096 texels per mode through pysim, lanes=4, with random gaps and
    backpressure."""
    blocks, x, y = sweep_requests()
    got, run = run_decoder(mode, 4, blocks, x, y, seed=11, valid_prob=0.9, ready_prob=0.9)
    assert got.shape == (len(blocks), 4)
    assert np.array_equal(got, expected_texels(blocks, x, y, mode))


@pytest.mark.slow
def test_exhaustive_sweep_compiled_engine_nvidia():
    """The same sweep through the compiled (Verilator) engine for the most unusual mode
    (one build, cached under build/compiled/), under its own gaps and backpressure."""
    blocks, x, y = sweep_requests()
    got, _ = run_decoder(
        "nvidia", 4, blocks, x, y, seed=12, valid_prob=0.7, ready_prob=0.7, engine="compiled"
    )
    assert np.array_equal(got, expected_texels(blocks, x, y, "nvidia"))
