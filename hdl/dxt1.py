"""DXT1 (BC1) texel decoder: one block word + texel position in, one RGBA8888 texel out.

Three datapaths, chosen by the decoder mode (all bit-exact with :mod:`model.dxt1`, no DSP):

- ``ideal``, ``round4`` (:func:`_decode_thirds`): the code selects two endpoint operands
  ``x``, ``y`` first (:func:`_select_operands`), so each channel has one interpolation
  datapath for all four palette entries: ``floor((2*E(x) + E(y) + c) / 3)`` (the
  endpoints are ``x = y``), a 10-bit sum and a radix-4 divide by 3 of LUT4 digit steps,
  or the halving for the 3-colour half-way colour. One lane: 241 LUTs on an ECP5.
- ``amd``, ``intel`` (:func:`_decode_weighted`): the same operand selection, then
  ``E(y) + ((w*(E(x) - E(y)) + W/2) >> sh)`` with a constant weight ``w`` (shift-and-add).
- ``exact``, ``nvidia``: three *linear forms* per channel width,
  ``((ka*p + kb*q) * km + kc) >> sh`` on the raw 5/6-bit channels or their 8-bit
  bit-replicated expansions (``src``): ``endpoint`` (codes 0 and 1), ``four`` (colour 2
  of a 4-colour block; colour 3 is the same form with ``p``, ``q`` swapped), ``half``
  (colour 2 of a 3-colour block). NVIDIA's green ``(256*ea + (eb-ea)/4 + 128 +
  80*(eb-ea)) / 256`` is ``(703*ea + 321*eb + 512) >> 10`` (``floor(floor(x/4)/256) ==
  floor(x/1024)``; truncating and flooring ``/4`` agree on all 4096 green pairs).
  ``tests/test_dxt1_forms.py`` checks every form (:data:`FORMS` lists them for all six
  modes) against the model's formulas over every input. Constant multiplies are chains
  of two-input adders (:meth:`_Schedule.mul`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from amaranth.hdl import Cat, Const, Module, Mux, Signal, signed
from amaranth.lib import data, stream, wiring
from amaranth.lib.wiring import In, Out

from model.dxt1 import DXT1_MODES, DXT1Error

from .pipe import PipeCtrl, delay

#: one texel request: the block word (little-endian 64-bit, ``c0`` in bits 0..15) and the
#: texel position inside the block
TexelRequest = data.StructLayout({"block": 64, "x": 2, "y": 2})
#: one decoded texel, red in the low byte
RGBA8888 = data.StructLayout({"r": 8, "g": 8, "b": 8, "a": 8})


@dataclass(frozen=True)
class LinearForm:
    """``((ka*p + kb*q) * km + kc) >> sh`` on raw (``src='raw'``) or expanded (``'E'``) values."""

    ka: int
    kb: int
    km: int
    kc: int
    sh: int
    src: str = "E"

    def __call__(self, p: int, q: int, bits: int) -> int:
        if self.src == "E":
            p, q = _expand_int(p, bits), _expand_int(q, bits)
        return ((self.ka * p + self.kb * q) * self.km + self.kc) >> self.sh


def _expand_int(v: int, bits: int) -> int:
    return (v << (8 - bits)) | (v >> (2 * bits - 8))


_REPLICATE = LinearForm(1, 0, 1, 0, 0)
_HALF = LinearForm(1, 1, 1, 0, 1)
_HALF_UP = LinearForm(1, 1, 1, 1, 1)

#: mode -> bits (5, 6) -> (endpoint, four, half)
FORMS: dict[str, dict[int, tuple[LinearForm, LinearForm, LinearForm]]] = {
    # floor(s / 3) == (341*s + 255) >> 10 for every s = 2*ea + eb <= 765 (one adder fewer
    # than s*683 >> 11); found by searching every multiplier for the numerators that occur
    "ideal": {b: (_REPLICATE, LinearForm(2, 1, 341, 255, 10), _HALF) for b in (5, 6)},
    "round4": {
        5: (_REPLICATE, LinearForm(2, 1, 341, 591, 10), _HALF),
        6: (_REPLICATE, LinearForm(2, 1, 341, 595, 10), _HALF),
    },
    "exact": {
        5: (
            LinearForm(1, 0, 527, 23, 6, "raw"),
            LinearForm(2, 1, 351, 61, 7, "raw"),
            LinearForm(1, 1, 1053, 125, 8, "raw"),
        ),
        6: (
            LinearForm(1, 0, 259, 33, 6, "raw"),
            LinearForm(2, 1, 2763, 1039, 11, "raw"),
            LinearForm(1, 1, 4145, 1019, 11, "raw"),
        ),
    },
    "nvidia": {
        # ((2a + b) * 22) >> 3 == ((2a + b) * 11) >> 2
        5: (_REPLICATE, LinearForm(2, 1, 11, 0, 2, "raw"), LinearForm(1, 1, 33, 0, 3, "raw")),
        6: (_REPLICATE, LinearForm(703, 321, 1, 512, 10), LinearForm(511, 513, 1, 512, 10)),
    },
    "amd": {b: (_REPLICATE, LinearForm(43, 21, 1, 32, 6), _HALF_UP) for b in (5, 6)},
    # intel's (128*ea + 128*eb + 128) >> 8 is the same function as (ea + eb + 1) >> 1
    "intel": {b: (_REPLICATE, LinearForm(171, 85, 1, 128, 8), _HALF_UP) for b in (5, 6)},
}


_PLAN_LIMIT = 1 << 14


def _adder_plans() -> dict[int, tuple]:
    """Shortest chains of two-input adders computing ``v * x`` for odd ``v`` (BFS).

    Steps from a computed ``y = v*x``: ``y + (y << i)``, ``(y << i) - y``,
    ``y +- (x << i)``, ``(x << i) - y``, ``(y << i) +- x``; shifts are free wiring.
    """
    plans = {1: ("x",)}
    frontier = [1]
    while frontier:
        nxt = []
        for v in frontier:
            cand = []
            for i in range(1, 15):
                p2 = 1 << i
                cand += [
                    (v * (p2 + 1), ("self+", v, i)),
                    (v * (p2 - 1), ("self-", v, i)),
                    (v + p2, ("+x", v, i)),
                    (v - p2, ("-x", v, i)),
                    (p2 - v, ("x-", v, i)),
                    (v * p2 + 1, ("sh+x", v, i)),
                    (v * p2 - 1, ("sh-x", v, i)),
                ]
            for k, op in cand:
                if k <= 0:
                    continue
                while k % 2 == 0:
                    k //= 2
                if k < _PLAN_LIMIT and k not in plans:
                    plans[k] = op
                    nxt.append(k)
        frontier = nxt
    return plans


_PLANS: dict[int, tuple] = {}


def adder_count(k: int) -> int:
    """Two-input adders :func:`const_mul` uses for the constant ``k``."""
    if not _PLANS:
        _PLANS.update(_adder_plans())
    while k and k % 2 == 0:
        k //= 2
    if k <= 1:
        return 0
    return 1 + adder_count(_PLANS[k][1])


#: two-input adders allowed between pipeline registers (the enable mux and the swap mux
#: count as one): a carry chain of ~20 bits plus routing is ~3.3 ns on an ECP5 -6
ADDERS_PER_STAGE = 2


@dataclass
class _Timed:
    """A value in the pipelined datapath: ``stage`` registers after stage 1, ``depth``
    adders (or multiplexer levels) of logic since its last register."""

    sig: object
    stage: int
    depth: int


class _Schedule:
    """Builds adder chains and inserts pipeline registers every ``ADDERS_PER_STAGE`` adders,
    delaying the other operand of an add to the same stage (a retimed datapath by
    construction: every register advances on ``ctl.en``)."""

    def __init__(self, m: Module, ctl, name: str):
        self.m, self.ctl, self.name = m, ctl, name
        self.count = 0

    def _sig(self, width: int, tag: str, keep: bool = False):
        self.count += 1
        attrs = {"keep": 1} if keep else {}
        return Signal(width, name=f"{self.name}_{tag}{self.count}", attrs=attrs)

    def at(self, t: _Timed, stage: int) -> _Timed:
        while t.stage < stage:
            r = self._sig(int(t.sig.shape().width), "r")
            with self.m.If(self.ctl.en):
                self.m.d.sync += r.eq(t.sig)
            t = _Timed(r, t.stage + 1, 0)
        return t

    def add(self, a: _Timed, b: _Timed, op, width: int) -> _Timed:
        s = max(a.stage, b.stage)
        a, b = self.at(a, s), self.at(b, s)
        if max(a.depth, b.depth) >= ADDERS_PER_STAGE:
            s += 1
            a, b = self.at(a, s), self.at(b, s)
        # every partial sum is its own `keep` signal: synthesis maps each adder onto a
        # carry chain instead of flattening the sum into a LUT carry-save tree (measured
        # 3x the LUTs on ECP5), and never infers a DSP multiplier
        sig = self._sig(width, "s", keep=True)
        self.m.d.comb += sig.eq(op(a.sig, b.sig))
        return _Timed(sig, s, max(a.depth, b.depth) + 1)

    def mul(self, t: _Timed, k: int) -> _Timed:
        """``t * k`` for a constant ``k >= 1``: the shortest adder chain found (BFS)."""
        if not _PLANS:
            _PLANS.update(_adder_plans())
        shift = 0
        while k % 2 == 0:
            k //= 2
            shift += 1
        width = int(t.sig.shape().width)
        memo = {1: t}

        def build(v):
            if v in memo:
                return memo[v]
            op, src, i = _PLANS[v]
            y = build(src)
            fn = {
                "self+": (y, y, lambda a, b: a + (b << i)),
                "self-": (y, y, lambda a, b: (a << i) - b),
                "+x": (y, t, lambda a, b: a + (b << i)),
                "-x": (y, t, lambda a, b: a - (b << i)),
                "x-": (y, t, lambda a, b: (b << i) - a),
                "sh+x": (y, t, lambda a, b: (a << i) + b),
                "sh-x": (y, t, lambda a, b: (a << i) - b),
            }[op]
            # the product v*x is never negative: the low bits of a difference are exact
            memo[v] = self.add(fn[0], fn[1], fn[2], width + v.bit_length())
            return memo[v]

        out = build(k)
        return _Timed(out.sig << shift, out.stage, out.depth) if shift else out


def plan_eval(k: int, x: int) -> int:
    """``k * x`` computed with the same adder chain as :func:`const_mul` (for tests)."""
    if not _PLANS:
        _PLANS.update(_adder_plans())
    if k == 0:
        return 0
    shift = 0
    while k % 2 == 0:
        k //= 2
        shift += 1

    def ev(v):
        if v == 1:
            return x
        op, src, i = _PLANS[v]
        y = ev(src)
        return {
            "self+": y + (y << i),
            "self-": (y << i) - y,
            "+x": y + (x << i),
            "-x": y - (x << i),
            "x-": (x << i) - y,
            "sh+x": (y << i) + x,
            "sh-x": (y << i) - x,
        }[op]

    return ev(k) << shift


class DXT1Decoder(wiring.Component):
    """DXT1 texel decoder, ``lanes`` texels per clock, one decoder ``mode``.

    Ports
    -----
    ``i``: stream of ``TexelRequest`` (``lanes == 1``) or ``ArrayLayout(TexelRequest, 4)``
      (``lanes == 4``, lane 0 in the low bits): ``block`` unsigned 64 (little-endian block
      word), ``x``, ``y`` unsigned 2 (texel in the block). The lanes are independent: the
      same or different blocks.
    ``o``: stream of ``RGBA8888`` (or 4 of them): ``r``, ``g``, ``b``, ``a`` unsigned 8.
      ``a`` is 0 on the transparent code (3-colour block, code 3) unless ``alpha=False``
      (opaque black), else 255.

    Latency :attr:`latency` clocks (:func:`decoder_latency`: 6 for ``ideal``, ``round4``;
    7 for ``amd``, ``intel``; 4 for ``nvidia``; 5 for ``exact``), throughput one request
    (``lanes`` texels) per clock, globally stalled by ``o.ready`` (:class:`hdl.pipe.PipeCtrl`).

    Stages: see :func:`_decode_thirds`, :func:`_decode_weighted` and, for ``exact`` and
    ``nvidia``, :func:`decode_texel`'s linear forms: (1) the texel's 2-bit code and
    ``c0 > c1`` (block mode); the endpoints swapped for codes 1 and 3; each channel's three
    forms as adder chains with a register after every ``ADDERS_PER_STAGE`` adders; (last)
    the shift (wiring) and the colour select (endpoint / four / half / black).
    """

    def __init__(self, mode: str = "ideal", lanes: int = 1, alpha: bool = True):
        if mode not in DXT1_MODES or lanes not in (1, 4):
            self._MustUse__silence = True  # a refused component is not "created but unused"
        if mode not in DXT1_MODES:
            raise DXT1Error(f"DXT1Decoder: mode {mode!r} unknown; valid: {', '.join(DXT1_MODES)}")
        if lanes not in (1, 4):
            raise DXT1Error(f"DXT1Decoder: lanes must be 1 or 4, not {lanes!r}")
        self.mode = mode
        self.lanes = lanes
        #: clocks from request to texel (:func:`decoder_latency`)
        self.latency = decoder_latency(mode)
        self.alpha = alpha
        if lanes == 1:
            req, out = TexelRequest, RGBA8888
        else:
            req, out = data.ArrayLayout(TexelRequest, lanes), data.ArrayLayout(RGBA8888, lanes)
        self.request_layout = req
        self.texel_layout = out
        super().__init__({"i": In(stream.Signature(req)), "o": Out(stream.Signature(out))})

    def elaborate(self, platform):
        m = Module()
        ctl = PipeCtrl(m, self.i, self.o, depth=self.latency, name="dxt1")
        if self.lanes == 1:
            self._lane(m, ctl, self.i.payload, self.o.payload, "l0")
        else:
            for k in range(self.lanes):
                self._lane(m, ctl, self.i.payload[k], self.o.payload[k], f"l{k}")
        return m

    def _lane(self, m: Module, ctl: PipeCtrl, req, texel, name: str):
        r, g, b, a = decode_texel(m, ctl, req.block, req.x, req.y, self.mode, self.alpha, name)
        m.d.comb += [texel.r.eq(r), texel.g.eq(g), texel.b.eq(b), texel.a.eq(a)]


@functools.cache
def decoder_latency(mode: str) -> int:
    """Clocks from a request to its texel for ``mode`` (the adder chains set the depth)."""

    class _Ctl:
        en = Signal()

    info: dict = {}
    probe = Module()
    probe._MustUse__silence = True  # built only to measure the schedule
    decode_texel(probe, _Ctl, Signal(64), Signal(2), Signal(2), mode, True, "probe", info)
    return info["latency"]


def decode_texel(
    m: Module, ctl, block, x, y, mode: str, alpha: bool, name: str, info: dict | None = None
):
    """The decoder datapath of one texel, for embedding in a larger globally-stalled pipeline.

    ``block`` (64 bits), ``x``, ``y`` (2 bits) are sampled on ``ctl.en``; the returned
    ``(r, g, b, a)`` 8-bit signals are valid :func:`decoder_latency` enabled clocks later
    (also stored in ``info["latency"]``). Only ``ctl.en`` is used (any object with an
    ``en`` signal works).

    ``ideal`` and ``round4`` use :func:`_decode_thirds`, ``amd`` and ``intel``
    :func:`_decode_weighted` (operands selected first, one interpolation per channel);
    ``exact`` and ``nvidia`` the linear-form datapath (three pipelined constant-multiply
    chains per channel).
    """
    code_now = _texel_code(block, x, y)
    if mode in THIRDS_MODES:
        return _decode_thirds(m, ctl, block, code_now, mode, alpha, name, info)
    if mode in WEIGHTED_MODES:
        return _decode_weighted(m, ctl, block, code_now, mode, alpha, name, info)
    c0, c1 = block[0:16], block[16:32]

    # stage 1: the code, the block mode, the raw endpoints
    code = Signal(2, name=f"{name}_code")
    four = Signal(name=f"{name}_four")
    e0 = Signal(16, name=f"{name}_c0")
    e1 = Signal(16, name=f"{name}_c1")
    with m.If(ctl.en):
        m.d.sync += [code.eq(code_now), four.eq(c0 > c1), e0.eq(c0), e1.eq(c1)]
    # stage 2 input: endpoints ordered so that codes 1 and 3 swap them (one datapath for
    # colours 0/1 and 2/3). The swap follows the code register, not the 16:1 code select:
    # otherwise synthesis copies the select tree into each of the 32 swap multiplexers.
    p = Signal(16, name=f"{name}_p")
    q = Signal(16, name=f"{name}_q")
    m.d.comb += [p.eq(Mux(code[0], e1, e0)), q.eq(Mux(code[0], e0, e1))]

    # stages 2..: each channel's three forms as pipelined adder chains
    sch = _Schedule(m, ctl, name)
    results = []
    for lo, bits in ((11, 5), (5, 6), (0, 5)):
        pt = _Timed(p[lo : lo + bits], 0, 1)  # one multiplexer level: the swap
        qt = _Timed(q[lo : lo + bits], 0, 1)
        results.append([(_form(sch, form, pt, qt, bits), form.sh) for form in FORMS[mode][bits]])
    last = max(t.stage for forms in results for t, _ in forms)
    if info is not None:
        info["latency"] = last + 2  # stage-1 register + `last` stages + the select register
    code_s = delay(m, ctl, code, last, f"{name}_code") if last else code
    four_s = delay(m, ctl, four, last, f"{name}_four") if last else four
    # last stage: the colour the code selects
    outs = []
    for ch, forms in zip("rgb", results):
        ep, fo, ha = (sch.at(t, last).sig >> sh for t, sh in forms)
        value = Signal(8, name=f"{name}_{ch}")
        with m.If(ctl.en):
            with m.If(~code_s[1]):
                m.d.sync += value.eq(ep)
            with m.Elif(four_s):
                m.d.sync += value.eq(fo)
            with m.Elif(~code_s[0]):
                m.d.sync += value.eq(ha)
            with m.Else():
                m.d.sync += value.eq(0)
        outs.append(value)
    a = Signal(8, name=f"{name}_a")
    with m.If(ctl.en):
        if alpha:
            m.d.sync += a.eq(Mux((code_s == 3) & ~four_s, 0, 255))
        else:
            m.d.sync += a.eq(255)
    return outs[0], outs[1], outs[2], a


def _texel_code(block, x, y):
    """Texel (x, y)'s 2-bit code: byte 4+y holds row y, x = 0 in its two low bits. Two
    levels of 4:1 multiplexers (a variable word_select would become a barrel shifter)."""
    rows = [block[32 + 8 * k : 40 + 8 * k] for k in range(4)]
    row = Mux(y[1], Mux(y[0], rows[3], rows[2]), Mux(y[0], rows[1], rows[0]))
    fields = [row[2 * k : 2 * k + 2] for k in range(4)]
    return Mux(x[1], Mux(x[0], fields[3], fields[2]), Mux(x[0], fields[1], fields[0]))


#: modes whose palette is ``floor((2*ea + eb + c) / 3)`` / ``(ea + eb) >> 1`` on the
#: bit-replicated endpoints: decoded by :func:`_decode_thirds`
THIRDS_MODES = ("ideal", "round4")

#: radix-4 digit step of a divide by 3: ``v = 4*r + d`` (r in 0..2, d in 0..3) ->
#: ``(v // 3, v % 3)``, as 16-entry truth tables per output bit (one LUT4 each)
_DIV3_Q = [sum(((v // 3) >> bit & 1) << v for v in range(12)) for bit in range(2)]
_DIV3_R = [sum(((v % 3) >> bit & 1) << v for v in range(12)) for bit in range(2)]


def div3_digits(s: int, width: int = 10) -> int:
    """``s // 3`` by the radix-4 digit recurrence the RTL uses (for tests): the remainder
    ripples from the top digit down, each step one 4-input function per output bit."""
    r, q = 0, 0
    for k in range(width // 2 - 1, -1, -1):
        v = 4 * r + ((s >> (2 * k)) & 3)
        q = (q << 2) | (v // 3)
        r = v % 3
    return q


#: modes whose palette is ``(w*ea + (W-w)*eb + W/2) >> log2(W)``: amd (W = 64, w = 43;
#: half-way colour w = 32) and intel (W = 256, w = 171; w = 128), decoded by
#: :func:`_decode_weighted`
WEIGHTED_MODES = {"amd": (6, 43), "intel": (8, 171)}


def _times_weight(m: Module, ctl, d, weight: int, name: str):
    """``d * weight`` (signed ``d``) for the two weights, as two registered stages of two
    adders each (no DSP): 43 = 4*11 - 1, 11 = 8 + 3; 171 = 9*19, 19 = 16 + 3."""
    t3 = d + (d << 1)
    mid = Signal(signed(16), name=f"{name}_wmid")
    with m.If(ctl.en):
        m.d.sync += mid.eq((d << 3) + t3 if weight == 43 else (d << 4) + t3)  # 11 d / 19 d
    d_s = delay(m, ctl, d, 1, f"{name}_wd")
    out = Signal(signed(18), name=f"{name}_wd")
    with m.If(ctl.en):
        m.d.sync += out.eq((mid << 2) - d_s if weight == 43 else (mid << 3) + mid)
    return out


def _decode_weighted(m: Module, ctl, block, code_now, mode: str, alpha: bool, name: str, info):
    """``amd`` / ``intel``: one weighted interpolation per channel, operands selected.

    Every palette entry is ``(w*E(x) + (W-w)*E(y) + W/2) >> sh`` = ``E(y) + ((w*d + W/2)
    >> sh)``, ``d = E(x) - E(y)``: the weights sum to ``W = 2**sh``, so the endpoints are
    ``x = y`` (``d = 0``); 4-colour codes 2, 3 take ``w = 43`` (171); the 3-colour half-way
    colour ``w = W/2`` (``(ea + eb + 1) >> 1``, a shift of ``d``); black is ``x = y = 0``.

    Stages 1-3: :func:`_select_operands`; (4) ``d``; (5, 6) ``w*d`` (:func:`_times_weight`);
    (7) the half-way multiplexer and one add of ``(E(y) << sh) + W/2``. Latency 7.
    """
    sh, weight = WEIGHTED_MODES[mode]
    xr, yr, half, transparent = _select_operands(m, ctl, block, code_now, alpha, name)
    half = delay(m, ctl, half, 3, f"{name}_whalf")
    transparent = delay(m, ctl, transparent, 3, f"{name}_wtransp")
    outs = []
    for ch, lo, bits in (("r", 11, 5), ("g", 5, 6), ("b", 0, 5)):
        ex = Cat(xr[lo + 2 * bits - 8 : lo + bits], xr[lo : lo + bits])  # E(v): wiring
        ey = Cat(yr[lo + 2 * bits - 8 : lo + bits], yr[lo : lo + bits])
        d = Signal(signed(9), name=f"{name}_d{ch}")
        with m.If(ctl.en):
            m.d.sync += d.eq(ex - ey)
        wd = _times_weight(m, ctl, d, weight, f"{name}_{ch}")
        d_3 = delay(m, ctl, d, 2, f"{name}_d{ch}")
        ey_3 = delay(m, ctl, ey, 3, f"{name}_ey{ch}")
        # (W/2) * d is a shift; E(y) << sh + W/2 is wiring (the low sh bits are W/2)
        term = Mux(half, d_3 << (sh - 1), wd)
        value = Signal(8, name=f"{name}_{ch}")
        with m.If(ctl.en):
            m.d.sync += value.eq((term + Cat(Const(1 << (sh - 1), sh), ey_3)) >> sh)
        outs.append(value)
    a = Signal(8, name=f"{name}_a")
    with m.If(ctl.en):
        m.d.sync += a.eq(Mux(transparent, 0, 255))
    if info is not None:
        info["latency"] = 7
    return outs[0], outs[1], outs[2], a


def _div3_step(r, d):
    """One radix-4 digit of ``s // 3``: ``(quotient digit, remainder)`` of ``4*r + d``."""
    v = Cat(d, r)
    q = Cat(*(Const(_DIV3_Q[b], 16).bit_select(v, 1) for b in range(2)))
    rn = Cat(*(Const(_DIV3_R[b], 16).bit_select(v, 1) for b in range(2)))
    return q, rn


def _select_operands(m: Module, ctl, block, code_now, alpha: bool, name: str):
    """Stages 1-3 shared by the operand-selected datapaths: the two raw RGB565 operands
    ``x``, ``y`` of the palette entry the code picks (codes 0, 1: ``x = y`` = that
    endpoint; 2: ``c0, c1``; 3: ``c1, c0``; 3-colour code 3: both 0), the 3-colour code 2
    flag ``half`` and the alpha-0 flag, all three stages after the request.

    (1) the code and ``c0 > c1``, endpoints registered; (2) the selects, from registers
    (computed next to the 16:1 code select, synthesis copies that select tree into each of
    them: measured +20 LUTs); (3) the operand multiplexers, registered (else synthesis
    merges them with the next stage's multiplexers into wide duplicated trees: measured
    304 vs 236 LUT slots for ideal)."""
    c0, c1 = block[0:16], block[16:32]
    # stage 1: the texel's code, the block mode, the endpoints
    code = Signal(2, name=f"{name}_code")
    four = Signal(name=f"{name}_four")
    e0 = Signal(16, name=f"{name}_c0")
    e1 = Signal(16, name=f"{name}_c1")
    with m.If(ctl.en):
        m.d.sync += [code.eq(code_now), four.eq(c0 > c1), e0.eq(c0), e1.eq(c1)]
    # stage 2: the operand selects
    sel_x = Signal(name=f"{name}_sel_x")  # x = c1 (else c0)
    sel_y = Signal(name=f"{name}_sel_y")  # y = c1 (else c0)
    zero = Signal(name=f"{name}_zero")  # 3-colour code 3: black
    half = Signal(name=f"{name}_half")  # 3-colour code 2: (E(c0) + E(c1)) >> 1
    transparent = Signal(name=f"{name}_transp")
    with m.If(ctl.en):
        m.d.sync += [
            sel_x.eq(code[0]),
            sel_y.eq(code[0] ^ code[1]),
            zero.eq(~four & (code == 3)),
            half.eq(~four & (code == 2)),
            transparent.eq(~four & (code == 3) if alpha else 0),
        ]
    e0 = delay(m, ctl, e0, 1, f"{name}_c0")
    e1 = delay(m, ctl, e1, 1, f"{name}_c1")
    # stage 3: the operands, raw 5/6-bit channels gated to 0 for black (one LUT4 per bit)
    xr = Signal(16, name=f"{name}_xr")
    yr = Signal(16, name=f"{name}_yr")
    with m.If(ctl.en):
        m.d.sync += [
            xr.eq(Mux(zero, 0, Mux(sel_x, e1, e0))),
            yr.eq(Mux(zero, 0, Mux(sel_y, e1, e0))),
        ]
    half = delay(m, ctl, half, 1, f"{name}_half")
    transparent = delay(m, ctl, transparent, 1, f"{name}_transp")
    return xr, yr, half, transparent


def _decode_thirds(m: Module, ctl, block, code_now, mode: str, alpha: bool, name: str, info):
    """``ideal`` / ``round4``: one interpolation datapath per channel, operands selected.

    Every palette entry is ``floor(s / 3)`` of ``s = 2*E(x) + E(y) + c`` with the two
    operands ``x``, ``y`` picked from the endpoints by the code (code 0: ``x = y = c0``,
    so ``floor((3*e0 + c) / 3) = e0``; code 1: ``c1, c1``; code 2: ``c0, c1``; code 3:
    ``c1, c0``), except the 3-colour half-way colour ``(E(c0) + E(c1)) >> 1`` (same adder,
    ``x`` not doubled, the divider bypassed) and the 3-colour code 3 (both operands 0).
    ``c`` = 1 for ``round4``'s 4-colour entries (a carry-in), else 0.

    Stages 1-3: :func:`_select_operands`; (4) the doubling multiplexer and the 10-bit sum;
    (5, 6) the radix-4 divide by 3, two digits per stage, or the halving. Latency 6.
    """
    xr, yr, half, transparent = _select_operands(m, ctl, block, code_now, alpha, name)
    # stage 4: the sum per channel
    sums = []
    for ch, lo, bits in (("r", 11, 5), ("g", 5, 6), ("b", 0, 5)):
        ex = Cat(xr[lo + 2 * bits - 8 : lo + bits], xr[lo : lo + bits])  # E(v): wiring
        ey = Cat(yr[lo + 2 * bits - 8 : lo + bits], yr[lo : lo + bits])
        a = Mux(half, ex, Cat(Const(0, 1), ex))  # x, or 2x
        s = Signal(10, name=f"{name}_s{ch}")
        with m.If(ctl.en):
            if mode == "round4":
                # + 1 as the carry-in of one adder: (2a+1 + 2b+1) >> 1 = a + b + 1
                cin = ~half
                m.d.sync += s.eq((Cat(cin, a) + Cat(cin, ey))[1:])
            else:
                m.d.sync += s.eq(a + ey)
        sums.append(s)
    half_s = Signal(name=f"{name}_half2")
    transp_s = Signal(name=f"{name}_transp2")
    with m.If(ctl.en):
        m.d.sync += [half_s.eq(half), transp_s.eq(transparent)]
    # stages 5, 6: divide by 3 (radix-4 digits, two per stage: the register between them
    # keeps synthesis from flattening the remainder ripple into wide duplicated trees),
    # or halve
    half_3 = delay(m, ctl, half_s, 1, f"{name}_half3")
    transp_3 = delay(m, ctl, transp_s, 1, f"{name}_transp3")
    outs = []
    for ch, s in zip("rgb", sums):
        q3, r3 = _div3_step(s[8:10], s[6:8])  # s < 768: the top digit is the first remainder
        q2, r2 = _div3_step(r3, s[4:6])
        hi = Signal(4, name=f"{name}_{ch}_qhi")
        rem = Signal(2, name=f"{name}_{ch}_rem")
        low = Signal(5, name=f"{name}_{ch}_low")  # s[0:4] for the divider, s[1:5] halved
        sh = Signal(4, name=f"{name}_{ch}_shi")  # s[5:9]: the halved value's high bits
        with m.If(ctl.en):
            m.d.sync += [hi.eq(Cat(q2, q3)), rem.eq(r2), low.eq(s[0:5]), sh.eq(s[5:9])]
        q1, r1 = _div3_step(rem, low[2:4])
        q0, _ = _div3_step(r1, low[0:2])
        value = Signal(8, name=f"{name}_{ch}")
        with m.If(ctl.en):
            m.d.sync += value.eq(Mux(half_3, Cat(low[1:5], sh), Cat(q0, q1, hi)))
        outs.append(value)
    a = Signal(8, name=f"{name}_a")
    with m.If(ctl.en):
        m.d.sync += a.eq(Mux(transp_3, 0, 255))
    if info is not None:
        info["latency"] = 6
    return outs[0], outs[1], outs[2], a


def _form(sch: _Schedule, form: LinearForm, p: _Timed, q: _Timed, bits: int) -> _Timed:
    """``(ka*p + kb*q) * km + kc``, sharing the ``2p + q`` / ``p + q`` sums of the forms."""
    if form.src == "E":  # E(v) = v << (8-bits) | v >> (2*bits-8): wiring
        p = _Timed(Cat(p.sig[2 * bits - 8 : bits], p.sig), p.stage, p.depth)
        q = _Timed(Cat(q.sig[2 * bits - 8 : bits], q.sig), q.stage, q.depth)
    w = int(p.sig.shape().width) + 2
    ka, kb = form.ka, form.kb
    if kb == 0:
        total = sch.mul(p, ka)
    else:
        if ka >= 2 * kb:  # kb*(2p + q) + (ka-2kb)*p
            base = sch.add(p, q, lambda a, b: (a << 1) + b, w)
            rest, k_rest = p, ka - 2 * kb
        elif ka >= kb:  # kb*(p + q) + (ka-kb)*p
            base = sch.add(p, q, lambda a, b: a + b, w)
            rest, k_rest = p, ka - kb
        else:  # ka*(p + q) + (kb-ka)*q
            base = sch.add(p, q, lambda a, b: a + b, w)
            rest, k_rest, kb = q, kb - ka, ka
        total = sch.mul(base, kb)
        if k_rest:
            extra = sch.mul(rest, k_rest)
            total = sch.add(total, extra, lambda a, b: a + b, _sum_width(form, bits))
    if form.km != 1:
        total = sch.mul(total, form.km)
    if form.kc:
        kc = form.kc
        total = sch.add(total, total, lambda a, _b: a + kc, _numer_width(form, bits))
    return total


def _sum_width(form: LinearForm, bits: int) -> int:
    vmax = 255 if form.src == "E" else (1 << bits) - 1
    return ((form.ka + form.kb) * vmax).bit_length()


def _numer_width(form: LinearForm, bits: int) -> int:
    vmax = 255 if form.src == "E" else (1 << bits) - 1
    return ((form.ka + form.kb) * vmax * form.km + form.kc).bit_length()


# --------------------------------------------------------------------------------------
# Stream payloads <-> NumPy (for tests, the command line and benchmarks)


def request_words(blocks, x, y, lanes: int = 1) -> list[int]:
    """Packed ``i`` payloads for texel requests (``n`` blocks words and texel positions).

    With ``lanes == 4`` every 4 consecutive requests form one payload (lane 0 first);
    ``n`` must then be a multiple of 4.
    """
    blocks = np.asarray(blocks, dtype=np.uint64).reshape(-1)
    x = np.asarray(x, dtype=np.uint64).reshape(-1)
    y = np.asarray(y, dtype=np.uint64).reshape(-1)
    if len(blocks) % lanes:
        raise DXT1Error(f"{len(blocks)} requests do not fill whole {lanes}-lane payloads")
    lo = blocks  # bits 0..63
    hi = x | (y << np.uint64(2))  # bits 64..67
    req_bits = TexelRequest.size
    items = [int(h) << 64 | int(v) for v, h in zip(lo.tolist(), hi.tolist())]
    if lanes == 1:
        return items
    return [
        sum(items[i + k] << (req_bits * k) for k in range(lanes))
        for i in range(0, len(items), lanes)
    ]


def texels_from_words(words, lanes: int = 1) -> np.ndarray:
    """``o`` payloads -> ``(n * lanes, 4)`` uint8 RGBA texels in request order."""
    per = []
    for w in words:
        for k in range(lanes):
            per.append((int(w) >> (32 * k)) & 0xFFFFFFFF)
    arr = np.asarray(per, dtype=np.uint32)
    return (
        arr.view(np.uint8).reshape(-1, 4)
        if arr.dtype.byteorder in "<="
        else (arr.astype("<u4").view(np.uint8).reshape(-1, 4))
    )
