"""Fixed-point helpers shared by every integer model (and the RTL generators' constants).

A format is written ``signed I.F`` or ``unsigned I.F``: ``I`` integer bits (sign included
for signed formats) and ``F`` fraction bits, stored as a plain integer ``v`` meaning
``v / 2**F``. Every conversion that could lose range checks it and raises
:class:`FixedRangeError` naming the quantity, the offending value and the allowed range;
nothing wraps silently.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import AkcelError


class FixedRangeError(AkcelError):
    """A value does not fit the fixed-point format it must be stored in."""


@dataclass(frozen=True)
class FixedFormat:
    """``signed``/``unsigned`` ``int_bits.frac_bits``; ``width`` = int_bits + frac_bits."""

    int_bits: int
    frac_bits: int
    signed: bool = False

    @property
    def width(self) -> int:
        return self.int_bits + self.frac_bits

    @property
    def scale(self) -> int:
        return 1 << self.frac_bits

    @property
    def min_int(self) -> int:
        """Smallest raw integer the format holds."""
        return -(1 << (self.width - 1)) if self.signed else 0

    @property
    def max_int(self) -> int:
        """Largest raw integer the format holds."""
        return (1 << (self.width - 1)) - 1 if self.signed else (1 << self.width) - 1

    @property
    def min_value(self) -> float:
        return self.min_int / self.scale

    @property
    def max_value(self) -> float:
        return self.max_int / self.scale

    def __str__(self) -> str:
        return f"{'signed' if self.signed else 'unsigned'} {self.int_bits}.{self.frac_bits}"

    def check(self, raw, what: str = "value"):
        """Raise :class:`FixedRangeError` unless every raw integer in ``raw`` fits."""
        arr = np.asarray(raw)
        if arr.size == 0:
            return raw
        lo, hi = int(arr.min()), int(arr.max())
        if lo < self.min_int or hi > self.max_int:
            bad = lo if lo < self.min_int else hi
            raise FixedRangeError(
                f"{what}: {bad / self.scale:g} (raw {bad}) does not fit {self}; "
                f"allowed range [{self.min_value:g}, {self.max_value:g}]"
            )
        return raw

    def to_raw(self, x, what: str = "value", rounding: str = "nearest") -> np.ndarray:
        """Convert real values to raw integers (int64), checking the range.

        ``rounding``: ``nearest`` (half away from zero is not used: half up, i.e.
        ``floor(x*2**F + 0.5)``, which is what an adder with a +1/2 constant does),
        ``floor`` or ``trunc``.
        """
        scaled = np.asarray(x, dtype=np.float64) * self.scale
        if not np.all(np.isfinite(scaled)):
            raise FixedRangeError(f"{what}: non-finite value cannot be stored in {self}")
        if rounding == "nearest":
            raw = np.floor(scaled + 0.5)
        elif rounding == "floor":
            raw = np.floor(scaled)
        elif rounding == "trunc":
            raw = np.trunc(scaled)
        else:
            raise ValueError(f"rounding must be nearest, floor or trunc, not {rounding!r}")
        self.check(raw, what)
        return raw.astype(np.int64)

    def to_real(self, raw) -> np.ndarray:
        return np.asarray(raw, dtype=np.float64) / self.scale


def round_shift(x, n: int):
    """``x / 2**n`` rounded to nearest, ties up: ``(x + 2**(n-1)) >> n`` (arithmetic shift)."""
    x = np.asarray(x, dtype=np.int64)
    if n <= 0:
        return x << (-n)
    return (x + (1 << (n - 1))) >> n


def saturate(x, lo: int, hi: int):
    """Clamp integers to ``[lo, hi]``, as a hardware saturating stage does."""
    return np.clip(np.asarray(x, dtype=np.int64), lo, hi)


def clamp_u8(x):
    """Clamp integers to 0..255 and return uint8."""
    return saturate(x, 0, 255).astype(np.uint8)


def bits_needed(max_value: int) -> int:
    """Unsigned bits needed to hold every integer in ``0..max_value``."""
    return max(1, int(max_value).bit_length())
