"""The bump-mapping dot-product unit: DOT3 / height-map normals and per-pixel Phong lighting.

Bit-exact integer model: :mod:`model.lighting_int` (formats and the arithmetic of every
stage are documented there; this file mirrors it one register at a time).
"""

from __future__ import annotations

from amaranth.hdl import Cat, Const, Module, Mux, Signal, signed, unsigned
from amaranth.lib import data, stream, wiring
from amaranth.lib.memory import Memory
from amaranth.lib.wiring import In, Out

from model import lighting_int as li

from .dsp import Multiplier, multiply
from .pipe import CreditQueue, FreeRunningPipe

#: an interpolated vector as the iterator delivers it, signed 2.16 per component
Vec = data.StructLayout({"x": signed(18), "y": signed(18), "z": signed(18)})
#: unsigned 8-bit colour per channel
Rgb8 = data.StructLayout({"r": 8, "g": 8, "b": 8})
#: a DOT3 normal-map texel, unsigned 8 bits per channel (x, y, z of the normal)
NormalTexel = data.StructLayout({"x": 8, "y": 8, "z": 8})
#: the four height-map texels around the sample: h[x-1], h[x+1], h[y-1], h[y+1]
HeightTexels = data.StructLayout({"left": 8, "right": 8, "up": 8, "down": 8})

CHANNELS = ("r", "g", "b")


def fragment_layout(n_lights: int, normal_source: str, tag_width: int = 0):
    """Input payload: ``normal`` (:data:`NormalTexel` or :data:`HeightTexels`),
    ``light`` (n_lights x :data:`Vec`), ``view`` (:data:`Vec`), optional ``tag``."""
    fields = {
        "normal": NormalTexel if normal_source == "map" else HeightTexels,
        "light": data.ArrayLayout(Vec, n_lights),
        "view": Vec,
    }
    if tag_width:
        fields["tag"] = unsigned(tag_width)
    return data.StructLayout(fields)


def output_layout(tag_width: int = 0):
    """Output payload: ``color`` (total), ``diffuse`` (rA*Iamb + diffuse) and
    ``specular`` (specular sum), each :data:`Rgb8` saturated; optional ``tag``."""
    fields = {"color": Rgb8, "diffuse": Rgb8, "specular": Rgb8}
    if tag_width:
        fields["tag"] = unsigned(tag_width)
    return data.StructLayout(fields)


def config_layout(n_lights: int):
    """Configuration registers (raw, see :class:`model.lighting_int.LightingConfig`)."""
    rgb_light = data.ArrayLayout(unsigned(li.LIGHT.width), 3)
    rgb_mat = data.ArrayLayout(unsigned(li.MATERIAL.width), 3)
    return data.StructLayout(
        {
            "ambient": rgb_light,
            "light_rgb": data.ArrayLayout(rgb_light, n_lights),
            "mat_ambient": rgb_mat,
            "mat_diffuse": rgb_mat,
            "mat_specular": rgb_mat,
            "shininess": unsigned(8),
            "strength": unsigned(li.STRENGTH.width),
        }
    )


class _Staged:
    """A value and the pipeline stage it belongs to (0 = the input payload)."""

    __slots__ = ("value", "stage")

    def __init__(self, value, stage: int):
        self.value = value
        self.stage = stage


class _Stages:
    """Builds a pipeline as a data-flow graph: every :meth:`reg` is one register stage
    after the latest of its operands (loading on ``en``, or on every clock when ``en``
    is None: the lighting unit's pipeline always runs), and operands from earlier stages
    are delayed automatically (shared delay chains), so the model's arithmetic can be
    written once per operation without counting stages by hand."""

    def __init__(self, m: Module, en: Signal | None, built: list):
        self.m = m
        self.en = en  # None: the stages load on every clock (a free-running pipeline)
        self._chains: dict[int, tuple[_Staged, list]] = {}
        self._late: dict[tuple[int, int], tuple[_Staged, _Staged]] = {}
        self._built = built

    def at(self, x, stage: int):
        if not isinstance(x, _Staged):
            return x  # configuration or a constant: the same at every stage
        if stage < x.stage:
            raise AssertionError("operand from a later stage")
        _, chain = self._chains.setdefault(id(x), (x, [x.value]))
        while len(chain) <= stage - x.stage:
            prev = chain[-1]
            name = getattr(prev, "name", "v").split("_d")[0]
            r = Signal(prev.shape(), name=f"{name}_d{len(chain)}")
            self.load(r, prev)
            chain.append(r)
        return chain[stage - x.stage]

    def reg(self, shape, fn, *args, name: str) -> _Staged:
        """``fn(*args)`` registered one stage after its latest operand; ``shape=None``
        keeps the expression's own (exact) shape, for intermediate results that split a
        long computation over several stages without changing its value."""
        stage = max((a.stage for a in args if isinstance(a, _Staged)), default=0)
        value = fn(*(self.at(a, stage) for a in args))
        sig = Signal(value.shape() if shape is None else shape, name=name)
        self.load(sig, value)
        return _Staged(sig, stage + 1)

    def load(self, sig, value):
        """``sig`` loads ``value`` when the pipeline advances (every clock if free-running)."""
        if self.en is None:
            self.m.d.sync += sig.eq(value)
        else:
            with self.m.If(self.en):
                self.m.d.sync += sig.eq(value)

    @property
    def advance(self):
        """The pipeline's advance condition as a value (1 when free-running)."""
        return Const(1) if self.en is None else self.en

    def sum(self, terms, name: str) -> _Staged:
        """Exact sum of ``terms`` as a tree of two-input adds, one level per stage."""
        level = 0
        while len(terms) > 1:
            nxt = [
                self.reg(
                    None, lambda a, b: a + b, terms[k], terms[k + 1], name=f"{name}_t{level}_{k}"
                )
                for k in range(0, len(terms) - 1, 2)
            ]
            if len(terms) % 2:
                nxt.append(terms[-1])
            terms, level = nxt, level + 1
        return terms[0]

    #: delays from which :meth:`later` keeps a value in a memory instead of a register chain
    MEMORY_DELAY = 8

    def later(self, x, stage: int, name: str) -> _Staged:
        """``x`` delayed to ``stage``, for operands that wait long (an input vector while
        its length is measured, N.L while the specular term is formed): from
        :attr:`MEMORY_DELAY` clocks on, a circular buffer in a small memory (written and
        read on every pipeline advance, read ``d - 1`` entries behind the write, so it
        delays, and stalls, exactly like the register chain it replaces) and one register
        after it;
        a chain of flip-flops below that. Also schedules an operation as late as its
        consumer allows, so that one narrow operand waits instead of several wide results."""
        if not isinstance(x, _Staged):
            return x
        key = (id(x), stage)
        if key in self._late:
            return self._late[key][1]
        d = stage - x.stage
        if d < self.MEMORY_DELAY:
            out = _Staged(self.at(x, stage), stage)
        else:
            lag = d - 1  # the memory's delay; the register after it makes d
            depth = 1 << (lag - 1).bit_length()
            width = len(x.value)
            mem = Memory(shape=unsigned(width), depth=depth, init=[])  # LUT RAM on ECP5
            self.m.submodules[name] = mem
            self._built.append(mem)
            wp = Signal(range(depth), name=f"{name}_wp")
            self.load(wp, wp + 1)
            wr = mem.write_port()
            rd = mem.read_port(domain="sync")  # not transparent: reads the old entry
            self.m.d.comb += [
                wr.addr.eq(wp),
                wr.data.eq(x.value),
                wr.en.eq(self.advance),
                rd.addr.eq(wp - (lag - 1)),
                rd.en.eq(self.advance),
            ]
            data = rd.data.as_signed() if x.value.shape().signed else rd.data
            out = _Staged(self.at(_Staged(data, x.stage + lag), stage), stage)
        self._late[key] = (x, out)  # x kept alive: its id stays unique
        return out

    def rom(self, name: str, init, width: int, addr: _Staged) -> _Staged:
        """A registered table read (one block RAM): data one stage after ``addr``."""
        mem = Memory(shape=unsigned(width), depth=len(init), init=[int(v) for v in init])
        self.m.submodules[name] = mem
        self._built.append(mem)
        port = mem.read_port(domain="sync")
        self.m.d.comb += [port.addr.eq(addr.value), port.en.eq(self.advance)]
        return _Staged(port.data, addr.stage + 1)


def _at(x: _Staged, value) -> _Staged:
    """``value`` (a slice of ``x``'s register) at ``x``'s stage."""
    return _Staged(value, x.stage)


def _shift_left(x, sel, step: int, top: int, width: int):
    """``x << (step * sel)`` for sel in 0..top, truncated to ``width`` bits (signedness
    kept): a mux of constant shifts written as concatenations, so no wider-than-needed
    intermediate appears (``x << (8 * sel)`` is a 99-bit value in the netlist, and even a
    constant ``<<`` becomes a wide shift cell; both are slow in Verilator)."""
    signed_ = x.shape().signed

    def shifted(c):
        bits = width - c
        src = x
        if bits > len(x):  # widen first (sign-extend a signed x)
            fill = x[-1].replicate(bits - len(x)) if signed_ else Const(0, bits - len(x))
            src = Cat(x, fill)
        v = Cat(Const(0, c), src[:bits]) if c else src[:bits]
        return v.as_signed() if signed_ else v

    out = shifted(step * top)
    for j in reversed(range(top)):
        out = Mux(sel == j, shifted(step * j), out)
    return out


def _clip(x, lo: int, hi: int):
    """``min(hi, max(lo, x))``. For the unit's bounds (``hi = 2**n - 1``, ``lo`` 0 or
    ``-hi``) by bit tests, not two compares: the value is in range when its bits from
    ``n`` up are all equal (and, negative, not ``-2**n``), so the out-of-range flags are
    shallow AND/OR trees instead of two carry chains in a row (the 85F's critical path,
    a 36-bit renormalizer output clamp, was such a pair)."""
    n = hi.bit_length()
    signed_ = x.shape().signed
    if hi != (1 << n) - 1 or lo not in (0, -hi) or (lo and not signed_):
        return Mux(x > hi, hi, Mux(x < lo, lo, x))
    width = len(x)
    if not signed_:
        if width <= n:
            return x
        return Mux(x[n:].any(), hi, x[:n])
    sign = x[-1]
    upper = x[n : width - 1]  # between the in-range bits and the sign bit
    upper_any = upper.any() if len(upper) else Const(0)
    upper_all = upper.all() if len(upper) else Const(1)
    over = ~sign & upper_any  # x > hi
    if lo == 0:
        return Mux(sign, 0, Mux(over, hi, x[:n]))
    under = sign & (~upper_all | (x[:n] == 0))  # x < -hi
    return Mux(over, hi, Mux(under, lo, x[: n + 1].as_signed()))


def _width(x) -> int:
    return len(x.value if isinstance(x, _Staged) else x)


def _fabric_product(st: _Stages, shape, a, b, name: str) -> _Staged:
    """``a * b`` in LUTs, exact, truncated to ``shape``: one partial product per bit of
    the narrower operand y (``y_i ? x : 0``, weight ``2**i``; the sign bit of a signed y
    weighs ``-2**(n-1)``), summed by a pairwise adder tree with a register after each of
    its ``ceil(log2 n)`` levels (one carry chain per stage, like the sampler's blend).
    Each partial sum keeps its own weight: the bits below its partner's weight pass
    through, so every adder is only as wide as the overlap needs."""
    x, y = (a, b) if _width(a) >= _width(b) else (b, a)
    if _width(x) == _width(y) and (y.value if isinstance(y, _Staged) else y).shape().signed:
        x, y = y, x  # an unsigned y (if any) has no negative partial product
    yv = y.value if isinstance(y, _Staged) else y
    n = len(yv)
    neg_msb = yv.shape().signed

    def term(i):
        return lambda xv, yv_: Mux(yv_[i], xv, 0)

    if n == 1:
        sign = -1 if neg_msb else 1
        return st.reg(shape, lambda xv, yv_: sign * term(0)(xv, yv_), x, y, name=f"{name}_f")

    def combine(p, ps, q, qs, q_neg):
        # p * 2**ps +- q * 2**qs (ps < qs) at weight 2**ps: p's low bits pass through
        d = qs - ps
        hi = (p >> d) - q if q_neg else (p >> d) + q
        v = Cat(p[:d], hi)
        return v.as_signed() if hi.shape().signed else v

    # (staged partial sum, weight, negative); the sign bit's product is the only negative
    # one and the heaviest, so it is always the right partner of a pair
    items = []
    for k in range(0, n - 1, 2):
        neg = neg_msb and k + 1 == n - 1

        def fn(xv, yv_, k=k, neg=neg):
            return combine(term(k)(xv, yv_), k, term(k + 1)(xv, yv_), k + 1, neg)

        last = n == 2
        items.append(
            (st.reg(shape if last else None, fn, x, y, name=f"{name}_f0_{k // 2}"), k, False)
        )
    if n % 2:  # the unpaired heaviest partial product, registered as it is
        items.append((st.reg(None, term(n - 1), x, y, name=f"{name}_f0_{n // 2}"), n - 1, neg_msb))
    level = 1
    while len(items) > 1:
        nxt = []
        for k in range(0, len(items) - 1, 2):
            (p, ps, p_neg), (q, qs, q_neg) = items[k], items[k + 1]
            assert not p_neg
            r = st.reg(
                shape if len(items) == 2 else None,
                lambda pv, qv, ps=ps, qs=qs, q_neg=q_neg: combine(pv, ps, qv, qs, q_neg),
                p,
                q,
                name=f"{name}_f{level}_{k // 2}",
            )
            nxt.append((r, ps, False))
        if len(items) % 2:
            nxt.append(items[-1])
        items, level = nxt, level + 1
    ((p, ps, p_neg),) = items
    assert ps == 0 and not p_neg
    return p


class LightingUnit(wiring.Component):
    """Per-pixel bump-mapped lighting, one fragment per clock.

    Elaboration parameters: ``n_lights`` 1..4, ``specular`` ``phong`` (X = R.V),
    ``blinn`` (X = N.H) or ``seed`` (X = V.L), ``normal_source`` ``map`` (DOT3 texel) or
    ``height`` (four height texels and the ``strength`` register), ``tag_width`` bits
    of a pass-through tag (0: none), ``dsp_budget`` (None: every product on a DSP; B:
    at most B DSP products, the smallest others built in LUTs as pipelined
    partial-product adder trees, :attr:`fabric_multipliers`; the same integer
    arithmetic, so bit-exact either way, and a longer :attr:`latency`).

    Ports
    -----
    ``i``: stream of :func:`fragment_layout`: ``normal`` unsigned 8-bit texel channels
    (map: x, y, z; height: left, right, up, down texels, height h8/255), ``light[k]`` and
    ``view`` tangent-space vectors signed 2.16 per component (any non-zero length below
    2 per component; a zero vector switches off that specular term), ``tag``.

    ``o``: stream of :func:`output_layout`: ``color``, ``diffuse``, ``specular`` unsigned
    8-bit per channel (saturated), ``tag`` unchanged. In order, nothing dropped.

    ``regs``: :func:`config_layout`, held constant while fragments flow: ``ambient``
    Iamb and ``light_rgb[k]`` IL_k unsigned 2.12; ``mat_ambient`` rA, ``mat_diffuse``
    rd, ``mat_specular`` rs unsigned 1.12; ``shininess`` h 1..255; ``strength`` unsigned
    8.8. The per-draw products rA*Iamb, rd*IL_k, rs*IL_k are formed in turn on one
    free-running, time-shared multiplier and are fresh :attr:`coefficient_refresh`
    clocks (3 + 6K + 6 on a DSP) after a change, before the first fragment accepted at
    the change needs them; ``shininess`` and ``strength`` travel with each fragment. So
    the registers need only be stable from a draw's first fragment to its last.

    Latency :attr:`latency` clocks, all products on DSPs, 2 lights: ``phong`` 73 (height
    source 78), ``blinn`` 91, ``seed`` 67 (1 light: 72 / 90 / 66; 4 lights: 74 / 92 /
    68); 1 light phong with ``dsp_budget=28``: 81 (24: 84). Throughput one fragment per
    clock. The pipeline (:attr:`pipeline_depth` stages) never stalls and has no clock
    enable: a valid bit per stage, then an output queue of :attr:`capacity` entries (a
    power of two above the fragments in flight: 128 for every form up to 124 stages;
    two DP16KD) and its two read registers; ``i.ready`` is a register, high while fewer
    than :attr:`capacity` fragments are in flight, so the queue cannot overflow and a
    held ``o`` stops ``i`` once the queue is full. A DSP product is an
    :class:`hdl.dsp.Multiplier` (on ECP5 one MULT18X18D with its operand and product
    registers inside), at most 18x18 (signed x signed or unsigned x unsigned, an
    unsigned operand against a signed one at most 17 bits); every other stage holds at
    most one carry chain (one add, or one compare-and-clamp); no internal signal is
    wider than 64 bits; operands that wait 8 clocks or more do so in small memories
    (LUT RAM on ECP5). Tables (block RAMs, 1024 x 36 bits each: two DP16KD): one per
    renormalizer (rsqrt base and slope), two per light's power (log2, exp2). DSP
    multipliers :attr:`multipliers`, 2 lights: phong 66, blinn 75, seed 61.
    """

    def __init__(
        self,
        n_lights: int = 2,
        specular: str = "phong",
        normal_source: str = "map",
        tag_width: int = 0,
        dsp_budget: int | None = None,
    ):
        try:
            li.check_params(n_lights, specular, normal_source)
            if not isinstance(tag_width, int) or not 0 <= tag_width <= 64:
                raise li.LightingConfigError(f"tag_width={tag_width!r} outside 0..64")
            if dsp_budget is not None and (
                not isinstance(dsp_budget, int) or isinstance(dsp_budget, bool) or dsp_budget < 0
            ):
                raise li.LightingConfigError(
                    f"dsp_budget={dsp_budget!r}: a number of DSP multipliers >= 0, or None"
                )
        except li.LightingConfigError:
            self._MustUse__used = True  # a rejected unit is not an unused one
            raise
        self.n_lights = n_lights
        self.specular = specular
        self.normal_source = normal_source
        self.tag_width = tag_width
        self.dsp_budget = dsp_budget
        super().__init__(
            {
                "i": In(stream.Signature(fragment_layout(n_lights, normal_source, tag_width))),
                "o": Out(stream.Signature(output_layout(tag_width))),
                "regs": In(config_layout(n_lights)),
            }
        )
        # a dry elaboration measures the latency and counts the multipliers; its netlist is
        # thrown away (and marked used, so Amaranth does not warn about it). With a DSP
        # budget, a second one moves the smallest products (by operand bits) into LUTs.
        self._fabric = frozenset()
        self._dry_elaborate()
        excess = len(self._products) - (len(self._products) if dsp_budget is None else dsp_budget)
        if excess > 0:
            by_size = sorted(self._products, key=lambda p: (p[1], p[0]))
            self._fabric = frozenset(name for name, _ in by_size[:excess])
            self._dry_elaborate()
        #: clocks from a fragment accepted on ``i`` to its colour offered on ``o``
        self.latency = self._depth + self.QUEUE_LATENCY
        #: pipeline stages (the unit's arithmetic; the output queue adds QUEUE_LATENCY)
        self.pipeline_depth = self._depth
        #: fragments the unit holds at most (its output queue's entries)
        self.capacity = self.queue_depth(self._depth)
        #: products on 18x18 DSP multipliers (MULT18X18D on ECP5), the per-draw
        #: coefficient products' shared one included: at most ``dsp_budget``
        self.multipliers = self._mults
        #: products formed in LUTs instead (pipelined partial-product adder trees)
        self.fabric_multipliers = tuple(sorted(self._fabric))
        #: clocks after a ``regs`` change until the per-draw products are fresh; they are
        #: first used later than this after a fragment is accepted, so ``regs`` need only
        #: be stable from the draw's first fragment on
        self.coefficient_refresh = self._refresh

    def _dry_elaborate(self):
        self._built = []
        self.elaborate(None)
        for obj in self._built:
            obj._MustUse__used = True
        self._built = []

    # -- building blocks (each mirrors one function of model.lighting_int) ---------------

    #: first stage whose values may feed a DSP multiplier's operand registers
    MIN_DSP_STAGE = 1

    def _mul(self, st: _Stages, shape, a, b, name):
        """``a * b``, truncated to ``shape``, two stages after its latest operand: a
        :class:`hdl.dsp.Multiplier` (on ECP5 one MULT18X18D with its operand and product
        registers inside the block, so no fabric path enters or leaves the DSP column
        unregistered; each multiplier has operand registers of its own), or, when the
        DSP budget moved it, :func:`_fabric_product` (deeper, in LUTs)."""
        self._products.append((name, _width(a) * _width(b)))
        if name in self._fabric:
            return _fabric_product(st, shape, a, b, name)
        self._mults += 1
        # not straight from the input payload (stage 0): a DSP input register fed by the
        # upstream block's output register made Yosys' abc9 fail an assertion (measured
        # with every port registered)
        stage = max((x.stage for x in (a, b) if isinstance(x, _Staged)), default=0)
        stage = max(stage, self.MIN_DSP_STAGE)
        p = multiply(st.m, st.at(a, stage), st.at(b, stage), en=st.advance, name=name)
        self._built.append(st.m.submodules[name])
        out = Signal(shape, name=f"{name}_p")
        st.m.d.comb += out.eq(p)
        return _Staged(out, stage + Multiplier.LATENCY)

    def _renormalize(self, st: _Stages, v, name: str):
        """:func:`model.lighting_int.renormalize`: 7 multipliers, one table (rsqrt base and
        step, two block RAMs)."""
        sq = [self._mul(st, unsigned(35), c, c, f"{name}_sq{i}") for i, c in enumerate(v)]
        s = st.sum(sq, f"{name}_s")  # < 3 * 2**34: 36 bits
        # k = the smallest j with s >= 2**(34 - 2j), capped at 17: a thermometer code
        # (registered), then summed (a shallow adder tree, not a 17-deep priority chain)
        therm = st.reg(
            unsigned(17),
            lambda s_: Cat(*((s_[34 - 2 * j :] == 0) for j in range(17))),
            s,
            name=f"{name}_therm",
        )
        k = st.reg(unsigned(5), lambda t: sum(t[j] for j in range(17)), therm, name=f"{name}_k")
        # s << 2k as two registered barrel-shifter halves: 2*(k & 3), then 8*(k >> 2)
        sn1 = st.reg(
            unsigned(36),
            lambda s_, k_: (s_ << Cat(Const(0, 1), k_[:2]))[:36],
            s,
            k,
            name=f"{name}_sn1",
        )
        sn = st.reg(
            unsigned(36),
            lambda x, k_: _shift_left(x, k_[2:], 8, 4, 36),
            sn1,
            k,
            name=f"{name}_sn",
        )
        ib, rb = li.RSQRT_INDEX_BITS, li.RSQRT_INTERP_BITS
        base, step = li.rsqrt_table()
        # base and step side by side in one 36-bit table (two block RAMs)
        grom = st.rom(
            f"{name}_rsqrt",
            base | (step << li.RSQRT_FRAC),
            li.RSQRT_FRAC + 14,
            _at(sn, sn.value[36 - ib : 36]),
        )
        # the block RAM's clock-to-out is slow: register its data before the multiplier
        grom = st.reg(None, lambda d: d, grom, name=f"{name}_rsqd")
        gs = self._mul(
            st,
            unsigned(14 + rb),
            _at(grom, grom.value[li.RSQRT_FRAC :]),
            _at(sn, sn.value[36 - ib - rb : 36 - ib]),
            f"{name}_gs",
        )
        gd = st.reg(unsigned(14), lambda p: (p + (1 << (rb - 1))) >> rb, gs, name=f"{name}_gd")
        gbase = _at(grom, grom.value[: li.RSQRT_FRAC])
        gq = st.reg(None, lambda b_, d: b_ - d, gbase, gd, name=f"{name}_gq")
        # g - 1/2 rounded to 0.18, then clipped: two stages
        sh = li.RSQRT_FRAC - 18
        gr = st.reg(None, lambda x: (x + (1 << (sh - 1))) >> sh, gq, name=f"{name}_gr")
        gm = st.reg(unsigned(17), lambda x: _clip(x, 0, li.UNIT_MAX), gr, name=f"{name}_gm")
        out = []
        # the components wait for their scale in memories, not in ~20 registers each
        v = [st.later(c, gm.stage, f"{name}_c{i}") for i, c in enumerate(v)]
        ps = []
        for i, comp in enumerate(v):
            pv = self._mul(st, signed(36), comp, gm, f"{name}_pv{i}")
            ps.append(st.reg(signed(36), lambda x, y: (x << 17) + y, comp, pv, name=f"{name}_p{i}"))
        k = st.later(k, min(p.stage for p in ps), f"{name}_k_late")  # k waits in a memory
        for i, p in enumerate(ps):
            # p << k as two registered halves (k & 3, then 4*(k >> 2)); p << 3 is exact in
            # 39 bits, and the final truncation to 53 bits is the same as before the split
            q1 = st.reg(signed(39), lambda p_, k_: p_ << k_[:2], p, k, name=f"{name}_q1{i}")
            q = st.reg(
                signed(53),
                lambda x, k_: _shift_left(x, k_[2:], 4, 4, 53),
                q1,
                k,
                name=f"{name}_q{i}",
            )
            qr = st.reg(None, lambda q_: (q_ + (1 << 17)) >> 18, q, name=f"{name}_qr{i}")
            out.append(
                st.reg(
                    signed(18),
                    lambda x: _clip(x, -li.UNIT_MAX, li.UNIT_MAX),
                    qr,
                    name=f"{name}_u{i}",
                )
            )
        return out

    def _dot(self, st: _Stages, a, b, name: str):
        """:func:`model.lighting_int.dot`: 5 stages (multiply, two adds, round, clip), 3
        multipliers."""
        prods = [
            self._mul(st, signed(36), x, y, f"{name}_m{i}") for i, (x, y) in enumerate(zip(a, b))
        ]
        total = st.sum(prods, f"{name}_sum")  # exact: 38 bits
        rounded = st.reg(None, lambda t: (t + (1 << 16)) >> 17, total, name=f"{name}_rnd")
        return st.reg(signed(18), lambda t: _clip(t, -li.UNIT_MAX, li.UNIT_MAX), rounded, name=name)

    def _power(self, st: _Stages, x, h, name: str):
        """:func:`model.lighting_int.power`: ``2**-(h * -log2 x)``, 4 multipliers, two
        tables (log2 and exp2 base and step side by side: two block RAMs each)."""
        # leading zeros e of the 17-bit x: a registered thermometer code, then its sum
        therm = st.reg(
            unsigned(17),
            lambda x_: Cat(*((x_[16 - j :] == 0) for j in range(17))),
            x,
            name=f"{name}_therm",
        )
        e = st.reg(unsigned(5), lambda t: sum(t[j] for j in range(17)), therm, name=f"{name}_e")
        e1 = st.reg(unsigned(5), lambda e_: e_ + 1, e, name=f"{name}_e1")
        # the mantissa m - 1 = (x << e) mod 2**16, as two registered barrel-shifter halves
        m1 = st.reg(unsigned(17), lambda x_, e_: (x_ << e_[:2])[:17], x, e, name=f"{name}_m1")
        mant = st.reg(
            unsigned(16),
            lambda v, e_: (v << Cat(Const(0, 2), e_[2:]))[:16],
            m1,
            e,
            name=f"{name}_mant",
        )
        lb, ls = li.log2_table()
        lrom = st.rom(
            f"{name}_log2", lb | (ls << li.LOG_FRAC), li.LOG_FRAC + 13, _at(mant, mant.value[6:16])
        )
        lrom = st.reg(None, lambda d: d, lrom, name=f"{name}_logd")  # block RAM out register
        lstep = self._mul(
            st,
            unsigned(19),
            _at(lrom, lrom.value[li.LOG_FRAC :]),
            _at(mant, mant.value[:6]),
            f"{name}_lstep",
        )
        lfrac = st.reg(unsigned(13), lambda p: (p + 32) >> 6, lstep, name=f"{name}_lfrac")
        lg = st.reg(
            unsigned(li.LOG_FRAC + 1),
            lambda base, d: base + d,
            _at(lrom, lrom.value[: li.LOG_FRAC]),
            lfrac,
            name=f"{name}_lg",
        )
        # L = -log2 x = (1 + e) - log2 m, unsigned 5.22 (at most 18 * 2**22: 27 bits)
        L = st.reg(
            unsigned(27),
            lambda e_, g: Cat(Const(0, li.LOG_FRAC), e_) - g,
            e1,
            lg,
            name=f"{name}_L",
        )
        # y = h * L exactly: L's top 18 and low 9 bits on one multiplier each
        h = st.later(h, L.stage, f"{name}_h")
        yh = self._mul(st, unsigned(26), h, _at(L, L.value[9:27]), f"{name}_yh")
        yl = self._mul(st, unsigned(17), h, _at(L, L.value[:9]), f"{name}_yl")
        y = st.reg(unsigned(35), lambda a_, b_: (a_ << 9) + b_, yh, yl, name=f"{name}_y")
        big = st.reg(1, lambda y_: y_[li.LOG_FRAC :] >= 18, y, name=f"{name}_big")
        eb, es = li.exp2_table()
        one = 1 << li.EXP_FRAC
        # the exp2 base is stored as 2**23 - base (22 bits) so base and step fit 36 bits
        erom = st.rom(
            f"{name}_exp2", (one - eb) | (es << 22), 22 + 13, _at(y, y.value[12 : li.LOG_FRAC])
        )
        erom = st.reg(None, lambda d: d, erom, name=f"{name}_expd")
        ebase = st.reg(
            unsigned(li.EXP_FRAC + 1), lambda d: one - d[:22], erom, name=f"{name}_ebase"
        )
        estep = self._mul(
            st, unsigned(25), _at(erom, erom.value[22:]), _at(y, y.value[:12]), f"{name}_estep"
        )
        efrac = st.reg(unsigned(13), lambda p: (p + 2048) >> 12, estep, name=f"{name}_efrac")
        E = st.reg(
            unsigned(li.EXP_FRAC + 1), lambda a_, b_: a_ - b_, ebase, efrac, name=f"{name}_E"
        )
        # round(E / 2**(6 + int(y))): E >> (5 + int(y)) in two registered halves, + 1, >> 1
        yi = _at(y, y.value[li.LOG_FRAC : li.LOG_FRAC + 5])
        sh1 = st.reg(unsigned(19), lambda v, s_: (v >> 5) >> s_[:2], E, yi, name=f"{name}_sh1")
        sh = st.reg(
            unsigned(19), lambda v, s_: v >> Cat(Const(0, 2), s_[2:]), sh1, yi, name=f"{name}_sh"
        )
        rnd = st.reg(unsigned(18), lambda v: (v + 1) >> 1, sh, name=f"{name}_rnd")
        xz = st.reg(1, lambda x_: x_ == 0, x, name=f"{name}_xz")
        hz = st.reg(1, lambda h_: h_ == 0, h, name=f"{name}_hz")  # one bit waits, not h
        return st.reg(
            unsigned(18),
            lambda v, big_, xz_, hz_: Mux(
                hz_, li.ONE, Mux(big_ | xz_, 0, _clip(v, 0, li.UNIT_MAX))
            ),
            rnd,
            big,
            xz,
            hz,
            name=f"{name}_out",
        )

    def _coefficients(self, m: Module):
        """rA*Iamb, rd*IL_k, rs*IL_k, unsigned 3.15, on one time-shared multiplier.

        The 3 + 6K per-draw products are formed in turn by a free-running sequencer
        (operand select, product, rounding: one register each), one product per clock,
        and written into their coefficient registers; every coefficient is fresh at most
        :attr:`coefficient_refresh` clocks after a register change. Returns the
        coefficient registers and that bound."""
        cfg = self.regs
        shift = li.MATERIAL.frac_bits + li.LIGHT.frac_bits - li.COEF.frac_bits
        pairs = [(cfg.mat_ambient[c], cfg.ambient[c], f"ka_{ch}") for c, ch in enumerate(CHANNELS)]
        for rho, tag in ((cfg.mat_diffuse, "kd"), (cfg.mat_specular, "ks")):
            pairs += [
                (rho[c], cfg.light_rgb[k][c], f"{tag}{k}_{ch}")
                for k in range(self.n_lights)
                for c, ch in enumerate(CHANNELS)
            ]
        n = len(pairs)
        outs = [Signal(unsigned(li.COEF.width), name=name) for _, _, name in pairs]
        op_rho = Signal(unsigned(li.MATERIAL.width), name="coef_rho")
        op_light = Signal(unsigned(li.LIGHT.width), name="coef_light")
        pshape = unsigned(li.MATERIAL.width + li.LIGHT.width)
        self._products.append(("coef_p", len(op_rho) * len(op_light)))
        if "coef_p" in self._fabric:  # a free-running adder tree (never stalls)
            free = _Stages(m, None, self._built)
            tree = _fabric_product(free, pshape, _Staged(op_rho, 0), _Staged(op_light, 0), "coef_p")
            prod, plat = tree.value, tree.stage
        else:  # the operand registers above, then the DSP's own two
            prod = multiply(m, op_rho, op_light, en=Const(1), name="coef_p")
            self._built.append(m.submodules["coef_p"])
            plat = Multiplier.LATENCY
            self._mults += 1
        # select, operands, product (plat clocks), rounding, write
        sel = [Signal(range(n), name=f"coef_sel{j}") for j in range(plat + 3)]
        rounded = Signal(unsigned(li.COEF.width), name="coef_r")
        m.d.sync += [
            sel[0].eq(Mux(sel[0] == n - 1, 0, sel[0] + 1)),
            *(sel[j + 1].eq(sel[j]) for j in range(plat + 2)),
            rounded.eq((prod + (1 << (shift - 1))) >> shift),
        ]
        with m.Switch(sel[0]):
            for j, (rho, light, _) in enumerate(pairs):
                with m.Case(j):
                    m.d.sync += [op_rho.eq(rho), op_light.eq(light)]
        with m.Switch(sel[-1]):
            for j, out in enumerate(outs):
                with m.Case(j):
                    m.d.sync += out.eq(rounded)
        # a product whose operands were sampled just before a change is redone n clocks
        # later; select, product, rounding and the write take plat + 4 more
        refresh = n + plat + 4
        K = self.n_lights
        ka, kd, ks = outs[:3], outs[3 : 3 + 3 * K], outs[3 + 3 * K :]
        return (
            ka,
            [kd[3 * k : 3 * k + 3] for k in range(K)],
            [ks[3 * k : 3 * k + 3] for k in range(K)],
            refresh,
        )

    # -- the unit --------------------------------------------------------------------------

    def elaborate(self, platform):
        m = Module()
        self._built.append(m)
        # the pipeline never stalls: no clock enable anywhere (see _output_queue)
        st = _Stages(m, None, self._built)
        self._mults = 0
        self._products = []  # (name, operand bits a * b) of every product, in order
        frag = self.i.payload
        K = self.n_lights
        # the shininess travels with the fragment: its delayed copies feed the power's
        # multipliers (each its own register), not one register fanned out to all
        shininess = _Staged(self.regs.shininess, 0)

        def vec(view):
            return [_Staged(view.x, 0), _Staged(view.y, 0), _Staged(view.z, 0)]

        # the normal, signed 2.16 (unnormalized)
        if self.normal_source == "map":
            texel = [frag.normal.x, frag.normal.y, frag.normal.z]

            # (2x - 255) * 65793 / 256, rounded: one adder per stage
            raw_n = []
            for i, t in enumerate(texel):
                d = st.reg(None, lambda t_: (t_ << 1) - 255, _Staged(t, 0), name=f"nexp_d{i}")
                hi = st.reg(None, lambda d_: (d_ << 16) + (d_ << 8), d, name=f"nexp_h{i}")
                lo = st.reg(None, lambda d_: d_ + 128, d, name=f"nexp_l{i}")
                raw_n.append(st.reg(signed(18), lambda a, b: (a + b) >> 8, hi, lo, name=f"nexp{i}"))
        else:
            hts = frag.normal
            strength = self.regs.strength
            dx = st.reg(
                signed(9),
                lambda a, b: a - b,
                _Staged(hts.right, 0),
                _Staged(hts.left, 0),
                name="hdx",
            )
            dy = st.reg(
                signed(9), lambda a, b: a - b, _Staged(hts.down, 0), _Staged(hts.up, 0), name="hdy"
            )
            px = self._mul(st, signed(25), dx, strength, "hpx")
            py = self._mul(st, signed(25), dy, strength, "hpy")

            # m - 1, with m = bit_length(|px| | |py| | NZ) - 16 in 1..8: the magnitudes,
            # a thermometer code, its sum, one stage each
            ax = st.reg(None, lambda a: abs(a), px, name="hax")
            ay = st.reg(None, lambda a: abs(a), py, name="hay")

            def therm(a, b):
                mag = a | b | li.HEIGHT_NZ
                return Cat(*(mag[15 + j :].any() for j in range(2, 9)))

            t7 = st.reg(unsigned(7), therm, ax, ay, name="htherm")
            m1 = st.reg(unsigned(3), lambda t: sum(t[j] for j in range(7)), t7, name="hm1")

            def rshift(c, m1_, tag):
                # round(c / 2**m) = ((c >> (m-1)) + 1) >> 1: the shift, then the add
                sh = st.reg(None, lambda c_, m_: c_ >> m_, c, m1_, name=f"{tag}_sh")
                return st.reg(signed(18), lambda x: (x + 1) >> 1, sh, name=tag)

            nx = st.reg(None, lambda c: -c, px, name="hnegx")
            ny = st.reg(None, lambda c: -c, py, name="hnegy")
            raw_n = [
                rshift(nx, m1, "hnx"),
                rshift(ny, m1, "hny"),
                st.reg(
                    signed(18),
                    lambda m1_: ((Const(li.HEIGHT_NZ, 18) >> m1_) + 1) >> 1,
                    m1,
                    name="hnz",
                ),
            ]

        N = self._renormalize(st, raw_n, "nrm_n")
        V = self._renormalize(st, vec(frag.view), "nrm_v")
        v_live = st.reg(
            1, lambda x, y, z: (x != 0) | (y != 0) | (z != 0), *vec(frag.view), name="v_live"
        )
        ndotl, spec = [], []
        nv = self._dot(st, N, V, "nv") if self.specular == "phong" else None
        for k in range(K):
            Lraw = vec(frag.light[k])
            live = st.reg(
                1,
                lambda x, y, z, vl: ((x != 0) | (y != 0) | (z != 0)) & vl,
                *Lraw,
                v_live,
                name=f"live{k}",
            )
            L = self._renormalize(st, Lraw, f"nrm_l{k}")
            nl = self._dot(st, N, L, f"nl{k}")
            ndotl.append(st.reg(unsigned(17), lambda d: Mux(d < 0, 0, d), nl, name=f"ndotl{k}"))
            if self.specular == "phong":
                lv = self._dot(st, L, V, f"lv{k}")
                nlnv = self._mul(st, signed(36), nl, nv, f"nlnv{k}")
                # 2(N.L)(N.V) - L.V, rounded, clipped: one stage each
                xd = st.reg(None, lambda p, q: (p << 1) - (q << 17), nlnv, lv, name=f"xd{k}")
                xr = st.reg(None, lambda d_: (d_ + (1 << 16)) >> 17, xd, name=f"xr{k}")
                x = st.reg(unsigned(17), lambda v_: _clip(v_, 0, li.UNIT_MAX), xr, name=f"x{k}")
            else:
                if self.specular == "blinn":
                    hin = [
                        st.reg(
                            signed(18), lambda a, b: (a + b + 1) >> 1, lc, vc, name=f"hin{k}_{i}"
                        )
                        for i, (lc, vc) in enumerate(zip(L, V))
                    ]
                    other, partner = self._renormalize(st, hin, f"nrm_h{k}"), N
                else:
                    other, partner = L, V
                d = self._dot(st, partner, other, f"xd{k}")
                x = st.reg(unsigned(17), lambda d_: Mux(d_ < 0, 0, d_), d, name=f"x{k}")
            pw = self._power(st, x, shininess, f"pow{k}")
            spec.append(
                st.reg(unsigned(18), lambda a, lv_: Mux(lv_, a, 0), pw, live, name=f"spec{k}")
            )

        ka, kd, ks, refresh = self._coefficients(m)
        # the coefficients are first used here (the diffuse products wait for the
        # specular ones, below): later than they can go stale
        first_use = min(x.stage for x in spec)
        if first_use <= refresh:
            raise AssertionError(f"coefficients used at stage {first_use} <= {refresh}")
        self._refresh = refresh
        sh = li.UNIT_FRAC + li.COEF.frac_bits - li.TERM_FRAC
        colours = {"color": [], "diffuse": [], "specular": []}
        # the diffuse products wait for the specular ones as one 17-bit N.L per light,
        # rather than as three wide sums (as soon as possible, they cost ~4k flip-flops)
        late = max(x.stage for x in spec)
        ndotl_late = [st.later(x, late, f"ndotl{k}_late") for k, x in enumerate(ndotl)]
        for c, ch in enumerate(CHANNELS):
            pd = [
                self._mul(st, unsigned(35), ndotl_late[k], kd[k][c], f"pd{k}_{ch}")
                for k in range(K)
            ]
            ps = [self._mul(st, unsigned(36), spec[k], ks[k][c], f"ps{k}_{ch}") for k in range(K)]

            def rounded(p, tag, base=None):
                # (p + 2**(sh-1)) >> sh, plus base if given: base * 2**sh + 2**(sh-1) is
                # one addend (a register and a constant side by side), so one add
                half = Const(1 << (sh - 1), sh)
                add = half if base is None else Cat(half, base)
                return st.reg(None, lambda p_: (p_ + add) >> sh, p, name=tag)

            # every term rounded in its own stage (the ambient term rides on the first
            # diffuse one's rounding), then exact adder trees (< 2**30)
            base = ka[c] << (li.TERM_FRAC - li.COEF.frac_bits)
            t_d = [rounded(p, f"td{k}_{ch}", base if k == 0 else None) for k, p in enumerate(pd)]
            t_s = [rounded(p, f"ts{k}_{ch}") for k, p in enumerate(ps)]
            acc_d = st.sum(t_d, f"accd_{ch}")
            acc_s = st.sum(t_s, f"accs_{ch}")
            acc = st.reg(unsigned(33), lambda a, b: a + b, acc_d, acc_s, name=f"acc_{ch}")

            def colour(a, tag):
                # min(255, (255 a + 2**23) >> 24): a*255, the rounding add, the clamp
                m255 = st.reg(None, lambda a_: (a_ << 8) - a_, a, name=f"{tag}_m")
                v = st.reg(
                    None,
                    lambda x: (x + (1 << (li.TERM_FRAC - 1))) >> li.TERM_FRAC,
                    m255,
                    name=f"{tag}_v",
                )
                return st.reg(unsigned(8), lambda x: _clip(x, 0, 255), v, name=tag)

            for key, src in (("color", acc), ("diffuse", acc_d), ("specular", acc_s)):
                colours[key].append(colour(src, f"{key}_{ch}"))

        outs = [v for vals in colours.values() for v in vals]
        if self.tag_width:
            outs.append(_Staged(frag.tag, 0))
        depth = max(o.stage for o in outs)
        self._depth = depth
        result = Signal(output_layout(self.tag_width), name="result")
        for key, vals in colours.items():
            for ch, val in zip(CHANNELS, vals):
                m.d.comb += result[key][ch].eq(st.at(val, depth))
        if self.tag_width:
            m.d.comb += result.tag.eq(st.at(outs[-1], depth))
        self._output_queue(m, result, depth)
        return m

    #: clocks from the pipeline's last stage to ``o`` (:attr:`hdl.pipe.CreditQueue.LATENCY`)
    QUEUE_LATENCY = CreditQueue.LATENCY

    @staticmethod
    def queue_depth(depth: int) -> int:
        """Entries of the output queue for a ``depth``-stage pipeline (see
        :meth:`hdl.pipe.CreditQueue.depth_for`)."""
        return CreditQueue.depth_for(depth)

    def _output_queue(self, m: Module, result, depth: int):
        """A pipeline that always runs, a valid bit per stage, and a credit-counted queue at
        the output (:class:`hdl.pipe.FreeRunningPipe`): the unit accepts a fragment only
        while fewer than ``queue_depth`` fragments are in flight. Nothing in the pipeline
        has a clock enable (the stalled form's enable, ``~o.valid | o.ready``, reached
        ~13.5k flip-flops, every DSP and LUT RAM, and its route congested the LFE5U-25F);
        ``i.ready`` is a register."""
        ctl = FreeRunningPipe(m, self.i, self.o, depth=depth, name="out")
        self._built.append(ctl.queue.ram)
        m.d.comb += ctl.result.eq(result)
