"""The RTL's divider-free linear forms equal the model's vendor formulas on every input."""

import numpy as np
import pytest

from hdl.dxt1 import FORMS, csd_digits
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
    "k", [0, 1, 3, 7, 22, 33, 43, 85, 171, 259, 321, 351, 527, 683, 703, 1053, 2763, 4145]
)
def test_csd_digits(k):
    digits = csd_digits(k)
    assert sum(d << s for s, d in digits) == k
    shifts = [s for s, _ in digits]
    assert all(b - a >= 2 for a, b in zip(shifts, shifts[1:]))  # no two adjacent non-zeros
