"""Texture sampler: RTL == integer model; integer bilinear within 0.5 LSB of float bilinear."""

import numpy as np
import pytest

from hdl.dxt1 import decoder_latency, texels_from_words
from hdl.sampler import TextureSampler, sample_request_layout
from model import dxt1, sampler_int
from model.sampler_int import SamplerError
from sim.streams import pack, run_streams


@pytest.fixture(scope="module")
def texture():
    from skimage import data

    img = data.coffee()[100:132, 300:316]  # 16 wide, 32 high: not square
    return dxt1.encode(img), 16, 32


def coords(n, frac_bits, seed, lo=-40, hi=60):
    rng = np.random.default_rng(seed)
    return (
        rng.integers(lo << frac_bits, hi << frac_bits, n),
        rng.integers(lo << frac_bits, hi << frac_bits, n),
    )


def check_rtl(texture, filter, address, frac_bits, n, mode="ideal"):
    blocks, w, h = texture
    u, v = coords(n, frac_bits, seed=frac_bits + len(filter) + len(address))
    dut = TextureSampler(
        blocks, w, h, filter=filter, address=address, frac_bits=frac_bits, mode=mode
    )
    run = run_streams(
        dut,
        {"i": pack(sample_request_layout(frac_bits), {"u": u, "v": v})},
        {"o": n},
        seed=3,
        valid_prob=0.7,
        ready_prob=0.6,
    )
    want = sampler_int.sample(
        blocks, w, h, u, v, filter=filter, address_mode=address, frac_bits=frac_bits, mode=mode
    )
    assert np.array_equal(texels_from_words(run.outputs["o"]), want)


@pytest.mark.parametrize(
    "filter,address,frac_bits",
    [
        ("nearest", "wrap", 4),
        ("nearest", "clamp", 4),
        ("bilinear", "wrap", 4),
        ("bilinear", "clamp", 4),
        ("bilinear", "clamp", 8),
    ],
)
def test_rtl_equals_integer_model_under_backpressure(texture, filter, address, frac_bits):
    check_rtl(texture, filter, address, frac_bits, 100)


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["exact", "nvidia"])
@pytest.mark.parametrize("frac_bits", [1, 8])
@pytest.mark.parametrize("address", ["wrap", "clamp"])
@pytest.mark.parametrize("filter", ["nearest", "bilinear"])
def test_rtl_equals_integer_model_more(texture, filter, address, frac_bits, mode):
    check_rtl(texture, filter, address, frac_bits, 400, mode)


def test_rtl_full_rate_and_latency(texture):
    blocks, w, h = texture
    u, v = coords(50, 4, seed=1)
    dut = TextureSampler(
        blocks, w, h, filter="bilinear", address="wrap", frac_bits=4, mode="nvidia"
    )
    run = run_streams(dut, {"i": pack(sample_request_layout(4), {"u": u, "v": v})}, {"o": 50})
    oc, ic = run.out_cycles["o"], run.in_cycles["i"]
    # coordinates, block read, decode, the blend's two 3-level adder trees (F = 4)
    assert oc[-1] - oc[0] == 49
    assert oc[0] - ic[0] == dut.latency == 2 + decoder_latency("nvidia") + 3 + 3
    want = sampler_int.sample(blocks, w, h, u, v, mode="nvidia")
    assert np.array_equal(texels_from_words(run.outputs["o"]), want)


def test_nearest_addresses_match_the_texture(texture):
    blocks, w, h = texture
    tex = dxt1.decode(blocks, w, h)
    x = np.arange(-20, 40)
    y = (x * 7) % 50 - 10
    for mode, fx, fy in (
        ("wrap", x % w, y % h),
        ("clamp", np.clip(x, 0, w - 1), np.clip(y, 0, h - 1)),
    ):
        # a point anywhere inside texel (x, y) samples that texel
        got = sampler_int.sample(
            blocks, w, h, (x << 4) + 15, (y << 4) + 3, filter="nearest", address_mode=mode
        )
        assert np.array_equal(got, tex[fy, fx])


def test_bilinear_at_texel_centres_is_the_texel(texture):
    blocks, w, h = texture
    tex = dxt1.decode(blocks, w, h)
    x, y = np.meshgrid(np.arange(w), np.arange(h))
    got = sampler_int.sample(
        blocks, w, h, (x.ravel() << 8) + 128, (y.ravel() << 8) + 128, frac_bits=8
    )
    assert np.array_equal(got, tex.reshape(-1, 4))


@pytest.mark.parametrize("frac_bits", [1, 4, 8])
@pytest.mark.parametrize("address", ["wrap", "clamp"])
def test_integer_bilinear_within_half_lsb_of_float(texture, address, frac_bits):
    blocks, w, h = texture
    u, v = coords(20000, frac_bits, seed=frac_bits, lo=-2, hi=18)
    got = sampler_int.sample(blocks, w, h, u, v, address_mode=address, frac_bits=frac_bits)
    ref = sampler_int.sample_float(
        dxt1.decode(blocks, w, h), u, v, address_mode=address, frac_bits=frac_bits
    )
    err = np.abs(got - ref)
    assert err.max() <= 0.5
    # and it is a real blend, not a nearest lookup in disguise
    near = sampler_int.sample(
        blocks, w, h, u, v, filter="nearest", address_mode=address, frac_bits=frac_bits
    )
    assert (got != near).any(-1).mean() > 0.2


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"width": 12}, "power of two"),
        ({"height": 2}, "power of two"),
        ({"filter": "trilinear"}, "filter 'trilinear'"),
        ({"address": "mirror"}, "address mode 'mirror'"),
        ({"frac_bits": 9}, "frac_bits 9"),
    ],
)
def test_bad_configuration_is_named(texture, kwargs, match):
    blocks, w, h = texture
    args = {"width": w, "height": h, "filter": "bilinear", "address": "wrap", "frac_bits": 4}
    args.update(kwargs)
    with pytest.raises(SamplerError, match=match):
        sampler_int.check_config(
            args["width"], args["height"], args["filter"], args["address"], args["frac_bits"]
        )
    with pytest.raises(SamplerError, match=match):
        TextureSampler(blocks, **args)


def test_coordinate_out_of_range_is_named(texture):
    blocks, w, h = texture
    with pytest.raises(SamplerError, match=r"coordinate u = 524288 .* signed 16.4"):
        sampler_int.sample(blocks, w, h, [1 << 19], [0])
