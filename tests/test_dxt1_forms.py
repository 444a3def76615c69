"""The RTL's divider-free linear forms equal the model's vendor formulas on every input."""

import numpy as np
import pytest

from hdl.dxt1 import FORMS, adder_count, plan_eval
from model import dxt1
from model.dxt1 import DXT1_MODES


@pytest.mark.parametrize("mode", DXT1_MODES)
@pytest.mark.parametrize("bits", [5, 6])
def test_linear_forms_equal_model_formulas(mode, bits):
    n = 1 << bits
    a, b = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    p0, p1, c2, c3, h = dxt1.channel_palette(a, b, bits, mode)
    endpoint, four, half = FORMS[mode][bits]
    ev = np.vectorize(lambda f, p, q: f(int(p), int(q), bits))
    assert np.array_equal(ev(endpoint, a, b), p0)
    assert np.array_equal(ev(endpoint, b, a), p1)
    assert np.array_equal(ev(four, a, b), c2)
    assert np.array_equal(ev(four, b, a), c3)  # colour 3 = colour 2 with endpoints swapped
    assert np.array_equal(ev(half, a, b), h)


@pytest.mark.parametrize(
    "k",
    [
        0,
        1,
        2,
        3,
        7,
        22,
        33,
        43,
        85,
        128,
        171,
        259,
        321,
        351,
        511,
        513,
        527,
        683,
        703,
        1053,
        2763,
        4145,
    ],
)
def test_adder_chains(k):
    for x in (0, 1, 5, 255, 1023):
        assert plan_eval(k, x) == k * x
    # a chain never needs more adders than the binary form's
    assert adder_count(k) <= max(0, bin(k).count("1") - 1)
