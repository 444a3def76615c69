"""The texture unit: texel addresses, a texture cache filled over a memory port, DXT1
decode and nearest / bilinear / trilinear filtering, bit-exact to :mod:`model.tmu_int`.

Data flow::

    i --> P1 level --> P2 level size --> P3 u*w, v*h (shifts), level offset --> P4a texel
      indices --> P4b wrap/clamp --> P5 line offsets, sets --> T1 tag read --> TC tag
      compare --> T2 misses; per missing line: tag written, fill queued (fills: reads back
      to back on ``mem``, words into the line store) --> lookup queue (waits for its fills)
      --> D0 line read --> D1 --> D2 --> DXT1 decode (4 lanes) / RGBA unpack --> 9 filter
      stages (bilinear, then the trilinear lerp) --> output queue --> o

The front (P1..T2) stalls only when a miss cannot be queued or the queue is full; the
back (D0..filter) never stalls: the lookup queue's head leaves only with room for it in
the output queue, which alone waits on ``o.ready``; the lookup queue between them hides
memory latency.
"""

from __future__ import annotations

from amaranth.hdl import Array, Cat, Const, Module, Mux, Signal, signed, unsigned
from amaranth.lib import data, stream, wiring
from amaranth.lib.memory import Memory
from amaranth.lib.wiring import In, Out

from model.dxt1 import DXT1_MODES
from model.tmu_int import COORD_BITS, COORD_FRAC, MAX_LOG2, WEIGHT_BITS, TmuConfigError

from .bram import BlockRAM
from .dsp import multiply
from .dxt1 import RGBA8888, decode_texel, decoder_latency
from .memport import MemPortSignature
from .pipe import CreditQueue, delay

#: the counters, each an ``Out(32)`` port (wrap at 2**32)
TMU_COUNTERS = (
    "busy_cycles",  # clocks with a lookup anywhere inside or a line fill outstanding
    "stall_cycles",  # clocks ``o`` waited for ``ready`` or the queue head waited for memory
    "idle_cycles",  # clocks with nothing inside
    "cache_hits",  # distinct lines of a footprint found in the cache when it looked
    "cache_misses",  # line fills
    "mem_reads",  # read requests accepted by the memory
    "miss_stall_cycles",  # clocks the lookup queue's head waited for its line fills
)

TAPS = ((0, 0), (1, 0), (0, 1), (1, 1))  # (x index, y index) of taps 00, 10, 01, 11


def cfg_layout(addr_bits: int = 24) -> data.StructLayout:
    """The per-draw registers; meanings in :class:`model.tmu_int.TmuConfig`."""
    return data.StructLayout(
        {
            "base": addr_bits,
            "lw": 4,
            "lh": 4,
            "fmt": 1,
            "filter": 1,
            "mip": 2,
            "wrap_u": 1,
            "wrap_v": 1,
            "max_level": 4,
        }
    )


def request_layout(tag_width: int = 0) -> data.StructLayout:
    """``u``, ``v`` signed 8.24 (normalized), ``level`` u4, ``frac`` u8, optional ``tag``."""
    fields = {
        "u": signed(COORD_BITS),
        "v": signed(COORD_BITS),
        "level": unsigned(4),
        "frac": unsigned(8),
    }
    if tag_width:
        fields["tag"] = unsigned(tag_width)
    return data.StructLayout(fields)


def response_layout(tag_width: int = 0) -> data.StructLayout:
    """``rgba`` (:data:`hdl.dxt1.RGBA8888`), optional ``tag``."""
    fields = {"rgba": RGBA8888}
    if tag_width:
        fields["tag"] = unsigned(tag_width)
    return data.StructLayout(fields)


class _LevelOffset:
    """Word offset of level ``k`` (:func:`model.tmu_int.level_offsets`) without an adder
    chain, as logic in ``m`` split into a cfg-only part and three short per-lookup steps.

    The level sizes are powers of two: while both sides shrink, level ``j`` has
    ``2**(n - 2j)`` words (``n = a + b``, the sides' log2), once one side is 1 it has
    ``2**(M - j)`` (``M = max``, ``m = min``), so the sum of the first ``k`` is a bit
    pattern: every other bit from ``n`` down to ``n - 2*min(k, m) + 2``, and the run of bits
    ``M - k + 1 .. M - m``. DXT1 counts blocks the same way on ``max(l - 2, 0)``, adds one
    block per level of a single block, and doubles (2 words per block).

    Both bit sets are written as masks, so no stage holds more than one short adder:
    ``alt = ALT(n) & ~ALT(n - 2*min(k, m))`` with ``ALT(x)`` the bits ``p <= x`` of ``x``'s
    parity, and ``run = LE(M - m) & GE(M + 1 - k)``. ``ALT(n)``, ``LE(M - m)`` and the
    sides' sums, minima and maxima depend only on ``cfg``: :meth:`cfg_terms_x`,
    :meth:`cfg_terms_a` and :meth:`cfg_terms_b` (registered by the caller, one after the
    other: each is a few LUT levels); :meth:`prepare`
    (one subtract per term, the level clamps in parallel), :meth:`patterns` (two table
    look-ups of a 5-bit value per format) and :meth:`finish` are one pipeline stage each.
    """

    def __init__(self, m: Module, width: int, name: str = "off"):
        self.m = m
        self.width = width
        self.name = name

    def _sig(self, value, width, tag):
        sig = Signal(width, name=f"{self.name}_{tag}")
        self.m.d.comb += sig.eq(value)
        return sig

    def _table(self, index, fn, tag):
        """``fn(x)`` for the ``index`` value x, a constant table (LUTs, no carry chain)."""
        rows = [Const(fn(x) & ((1 << self.width) - 1), self.width) for x in range(32)]
        return self._sig(Array(rows)[index], self.width, tag)

    @staticmethod
    def _alt(x):  # bits p <= x with p = x (mod 2)
        return sum(1 << p for p in range(x % 2, x + 1, 2))

    def cfg_terms_x(self, lw, lh) -> dict:
        """The first step of the cfg-only terms: per format the sides' sum ``n``, ``min``,
        ``max`` and ``diff = max - min`` for RGBA (compares and subtracts side by side), the
        DXT1 sides ``max(l - 2, 0)``; a dict of values for the caller to register."""
        t = {"bw": Mux(lw > 2, lw - 2, 0), "bh": Mux(lh > 2, lh - 2, 0)}
        t.update(self._min_max(lw, lh, "rgba"))
        return {k: self._sig(v, 5 if k.endswith("_n") else 4, k) for k, v in t.items()}

    @staticmethod
    def _min_max(a, b, tag):
        lt = a < b
        return {
            f"{tag}_n": a + b,
            f"{tag}_min": Mux(lt, a, b),
            f"{tag}_max": Mux(lt, b, a),
            f"{tag}_diff": Mux(lt, b - a, a - b),
        }

    def cfg_terms_a(self, tx) -> dict:
        """The terms :meth:`prepare` uses (both formats), from registered
        :meth:`cfg_terms_x`: RGBA's passed on, DXT1's from its sides."""
        t = {k: v for k, v in tx.items() if k.startswith("rgba")}
        t.update(self._min_max(tx["bw"], tx["bh"], "dxt1"))
        return {k: self._sig(v, 5 if k.endswith("_n") else 4, k) for k, v in t.items()}

    def cfg_terms_b(self, ta) -> dict:
        """The terms :meth:`patterns` uses, from registered :meth:`cfg_terms_a`:
        ``ALT(n)`` and ``LE(diff)``, 32-entry tables."""
        t = {}
        for tag in ("rgba", "dxt1"):
            t[f"{tag}_alt_n"] = self._table(ta[f"{tag}_n"], self._alt, f"{tag}_alt_n")
            t[f"{tag}_le"] = self._table(ta[f"{tag}_diff"], lambda x: (2 << x) - 1, f"{tag}_le")
        return t

    def cfg_terms(self, lw, lh) -> dict:
        """Every cfg-only term, combinationally."""
        ta = self.cfg_terms_a(self.cfg_terms_x(lw, lh))
        return {**ta, **self.cfg_terms_b(ta)}

    def prepare(self, k, t) -> list:
        """Step 1 from level ``k`` and the registered terms: per format ``e = n - 2*min(k, m)``
        and ``lo = max(M + 1 - k, 0)`` (DXT1 on ``min(k, M)``), and the single-block levels
        before ``k``."""
        out = []
        for tag in ("rgba", "dxt1"):
            n, mn, mx = t[f"{tag}_n"], t[f"{tag}_min"], t[f"{tag}_max"]
            # compare and subtract side by side, then pick (no adder after a compare)
            e = Mux(k < mn, n - (k << 1), t[f"{tag}_diff"])
            if tag == "rgba":
                lo = Mux(k > mx, 0, mx + 1 - k)
            else:  # DXT1's k is min(k, M): M + 1 - min(k, M) >= 1
                lo = Mux(k > mx, 1, mx + 1 - k)
            out += [self._sig(e, 5, f"{tag}_e"), self._sig(lo, 4, f"{tag}_lo")]
        mx2 = t["dxt1_max"]
        out.append(self._sig(Mux(k > mx2, k - mx2, 0), 2, "single"))
        return out

    def patterns(self, e_rgba, lo_rgba, e_dxt1, lo_dxt1, single, t) -> list:
        """Step 2: the two bit patterns (RGBA words, DXT1 blocks)."""
        pats = []
        for tag, e, lo in (("rgba", e_rgba, lo_rgba), ("dxt1", e_dxt1, lo_dxt1)):
            alt = t[f"{tag}_alt_n"] & ~self._table(e, self._alt, f"{tag}_alt_e")
            ge = self._table(lo, lambda x: -(1 << x), f"{tag}_ge")  # bits p >= lo
            pats.append(self._sig(alt | (t[f"{tag}_le"] & ge), self.width, f"{tag}_pat"))
        return [*pats, single]

    def finish(self, fmt, rgba, blocks, single):
        """Step 3: the offset in words."""
        return self._sig(Mux(fmt, rgba, (blocks + single) << 1), self.width, "words")

    def __call__(self, lw, lh, k, fmt):
        """All steps combinationally."""
        t = self.cfg_terms(lw, lh)
        return self.finish(fmt, *self.patterns(*self.prepare(k, t), t))


def _thermometer(m, n, up, down, name):
    """A count 0..n as a thermometer code (bit k = count > k), changed by one-bit ``up`` /
    ``down`` (both high: unchanged). Each bit is one LUT of the events and its neighbours:
    no adder after the late events (Yosys's ``opt_share`` merges ``+1`` / ``-1`` behind a
    select into one adder fed by the select, which put the carry chain last)."""
    th = Signal(n, name=name)
    lower = Cat(Const(1, 1), th[:-1])  # th shifted up: count + 1
    upper = Cat(th[1:], Const(0, 1))  # th shifted down: count - 1
    m.d.sync += th.eq(Mux(up & ~down, lower, Mux(down & ~up, upper, th)))
    return th


class TextureUnit(wiring.Component):
    """Texture lookups through a memory port and a texture cache.

    Parameters: ``addr_bits`` (word address width, 8..32), ``tag_width`` (pass-through tag,
    0 = none), ``dxt1_mode`` (decoder variant of :mod:`hdl.dxt1`), ``cache_lines`` (lines
    of 4 words, a power of two 4..256), ``alpha`` (DXT1 transparent code gives a = 0).

    Ports
    -----
    ``i``: stream of :func:`request_layout`: ``u``, ``v`` signed 8.24 (normalized: 1.0 =
    one texture width/height), ``level`` unsigned 4, ``frac`` unsigned 8 (lod = level +
    frac/256), ``tag`` (opaque). ``o``: stream of :func:`response_layout`: ``rgba`` 4 x
    unsigned 8, ``tag``. One output per input, in order.

    ``cfg``: ``In(cfg_layout(addr_bits))``: ``base`` word address, ``lw``, ``lh`` u4 (log2
    size, 0..10), ``fmt`` (0 DXT1, 1 RGBA8888), ``filter`` (0 nearest, 1 bilinear), ``mip``
    u2 (0 level 0, 1 nearest level, 2 trilinear), ``wrap_u``, ``wrap_v`` (0 repeat, 1
    clamp), ``max_level`` u4. Read live by every stage: hold it while lookups are inside.

    ``mem``: ``Out(MemPortSignature(addr_bits, 32))``, read-only (``write_req.valid`` = 0);
    responses in request order. Memory layout as in :mod:`model.tmu_int`.

    Counters ``Out(32)``: :data:`TMU_COUNTERS`.

    Arithmetic: :mod:`model.tmu_int` (bit-exact). Latency with every line present:
    :attr:`latency` = 25 + ``decoder_latency(dxt1_mode)`` clocks (P1 level, P2 level size,
    P3 scale + offset clamps, P4a texel indices + offset patterns, P4b wrap/clamp +
    offset, P5 line offsets + sets, T1 tag read, TC tag compare, T2 misses, the lookup
    queue, D0 line read and D1 line (the block RAM's read and output registers), D2
    block register, the DXT1 decode (4 lanes, one per tap;
    RGBA8888 words wait alongside), 9 filter stages, and the output queue's 3 clocks).
    The back (D0 on) runs on every clock, without a clock enable: the lookup queue's head
    leaves only while the output queue (:class:`hdl.pipe.CreditQueue`, a block RAM of
    32 entries) has room for every lookup in the back, so nothing in the back waits on
    ``o.ready``. Throughput
    one lookup per clock (nearest / bilinear: one fragment per clock; trilinear: two
    lookups, one fragment per two clocks) while the cache hits.

    Misses do not block the lookups behind them (a prefetching texture cache): the tag
    stage spends one extra clock per missing line of a footprint (1..4 distinct lines),
    writing the new tag (on the next clock: the lookups behind see it at once) and queueing
    a line fill (up to :attr:`FILL_QUEUE`); the
    fills' reads (``min(4, row words)`` per line) go out back to back and their words are
    written into the line store as they return, in order. The lookup waits in the lookup
    queue (``queue_depth`` entries) until every fill queued up to and including its own
    has been written (seen one clock after the last word is written: each entry keeps a
    count of the fills it still waits for and a registered "ready" bit), then reads its 4
    lines. A miss whose set is still needed by a lookup in the queue waits in the tag
    stage (so no line is replaced under a reader). Counters run one clock behind (their
    increments are registered).

    Cache: direct-mapped, ``cache_lines`` lines of 4 words (128 bits) in a 4-read-port
    memory (one synchronous port per tap: block RAM), tags (the line's start word address
    + valid) in a 4-read-port asynchronous memory (LUT RAM); placement
    :func:`model.tmu_int.cache_set`, under which the distinct lines of one footprint
    never share a set. Counters: ``cache_hits`` counts the distinct lines of each lookup
    present when it reaches the tag stage,
    ``cache_misses`` the line fills, ``miss_stall_cycles`` the clocks the queue head
    waited for its fills, ``stall_cycles`` those plus the clocks ``o`` was not ready.
    The cache is only valid while texture memory does not change: reset the unit after
    rewriting a texture.
    """

    FRONT_STAGES = 10  # P1, P2, P3, P4a, P4b, P5, T1, TC, T2, the lookup queue
    FILL_QUEUE = 8  # line fills queued at most
    FILTER_STAGES = 9

    def __init__(
        self,
        addr_bits: int = 24,
        tag_width: int = 0,
        dxt1_mode: str = "ideal",
        cache_lines: int = 64,
        queue_depth: int = 16,
        alpha: bool = True,
    ):
        try:
            if not 8 <= addr_bits <= 32:
                raise TmuConfigError(f"TextureUnit: addr_bits={addr_bits} outside 8..32")
            if tag_width < 0:
                raise TmuConfigError(f"TextureUnit: tag_width={tag_width} must be >= 0")
            if dxt1_mode not in DXT1_MODES:
                raise TmuConfigError(
                    f"TextureUnit: dxt1_mode={dxt1_mode!r}; allowed {', '.join(DXT1_MODES)}"
                )
            if not 4 <= cache_lines <= 256 or cache_lines & (cache_lines - 1):
                raise TmuConfigError(
                    f"TextureUnit: cache_lines={cache_lines} must be a power of two in 4..256"
                )
            if not 2 <= queue_depth <= 64:
                raise TmuConfigError(f"TextureUnit: queue_depth={queue_depth} outside 2..64")
        except TmuConfigError:
            self._MustUse__silence = True
            raise
        self.addr_bits = addr_bits
        self.tag_width = tag_width
        self.dxt1_mode = dxt1_mode
        self.cache_lines = cache_lines
        self.queue_depth = queue_depth
        self.set_bits = cache_lines.bit_length() - 1
        self.alpha = alpha
        self.decode_latency = decoder_latency(dxt1_mode)
        self.back_stages = 3 + self.decode_latency + self.FILTER_STAGES
        #: clocks from input to output when every line is present
        self.latency = self.FRONT_STAGES + self.back_stages + CreditQueue.LATENCY
        self.cfg_layout = cfg_layout(addr_bits)
        self.request_layout = request_layout(tag_width)
        self.response_layout = response_layout(tag_width)
        ports = {
            "i": In(stream.Signature(self.request_layout)),
            "o": Out(stream.Signature(self.response_layout)),
            "cfg": In(self.cfg_layout),
            "mem": Out(MemPortSignature(addr_bits, 32)),
        }
        ports.update({name: Out(32) for name in TMU_COUNTERS})
        super().__init__(ports)

    def elaborate(self, platform):
        m = Module()
        cfg = self.cfg
        ab = self.addr_bits
        sb = self.set_bits
        wb = WEIGHT_BITS
        tw = self.tag_width
        tri = cfg.mip == 2
        i_p = self.i.payload

        # cfg delayed by 1..4 clocks (registers loaded every clock). A lookup in stage
        # P(k+1) or later entered k or more clocks ago, with cfg already set, and cfg is held
        # while lookups are inside: cfg_d[k] is that lookup's cfg. The copies split cfg's
        # fan-out (P1 alone reads cfg itself); each is a different register, so Yosys keeps
        # them apart.
        cfg_d = [cfg]
        for k in range(1, 5):
            r = Signal(self.cfg_layout, name=f"cfg_d{k}")
            m.d.sync += r.eq(cfg_d[-1])
            cfg_d.append(r)

        # ---------------------------------------------------------------- front control
        front_en = Signal()
        back_en = Const(1, 1)  # the back has no clock enable (see the output queue)
        back_room = Signal()  # the output queue has room for one more lookup (a register)
        all_hit = Signal()
        v1, v2, v3, v4, v4b, v5, vt, vtc, vt2 = (
            Signal(name=f"front_valid{k}") for k in range(1, 10)
        )
        second = Signal()  # the input fragment's second (level + 1) trilinear lookup is next
        m.d.comb += [
            front_en.eq(~vt2 | all_hit),
            self.i.ready.eq(front_en & (~tri | second)),
        ]
        with m.If(front_en):
            m.d.sync += [
                v1.eq(self.i.valid),
                v2.eq(v1),
                v3.eq(v2),
                v4.eq(v3),
                v4b.eq(v4),
                v5.eq(v4b),
                vt.eq(v5),
                vtc.eq(vt),
                vt2.eq(vtc),
            ]
            with m.If(self.i.valid & tri):
                m.d.sync += second.eq(~second)

        def reg(value, name, shape=None):
            r = Signal(shape if shape is not None else value.shape(), name=name)
            with m.If(front_en):
                m.d.sync += r.eq(value)
            return r

        # ---------------------------------------------------------------- P1: the level
        # min(level + inc, max_level) with the compares on `level` itself, side by side
        # with the increment (level + 1 > max_level is level >= max_level), not after it
        inc = Mux(cfg.mip == 1, i_p.frac[7], second)
        lvl_inc = Mux(i_p.level >= cfg.max_level, cfg.max_level, i_p.level + 1)
        lvl_same = Mux(i_p.level > cfg.max_level, cfg.max_level, i_p.level)
        lvl_now = Mux(cfg.mip == 0, 0, Mux(inc, lvl_inc, lvl_same))
        lvl1 = reg(lvl_now, "lvl1", 4)
        first1 = reg(~tri | ~second, "first1", 1)
        last1 = reg(~tri | second, "last1", 1)
        # the rest of the request only travels (one list, one register per stage)
        carry = {"u": i_p.u, "v": i_p.v, "frac": i_p.frac, "first": first1, "last": last1}
        if tw:
            carry["tag"] = i_p.tag
        c1 = {k: (v if k in ("first", "last") else reg(v, f"{k}1")) for k, v in carry.items()}

        def step(cur, n):
            return {k: reg(v, f"{k}{n}") for k, v in cur.items()}

        # ---------------------------------------------------------------- P2: level size
        cfg2 = cfg_d[1]
        offs = _LevelOffset(m, ab, "off")
        lwk2 = reg(Mux(cfg2.lw > lvl1, cfg2.lw - lvl1, 0), "lwk2", 4)
        lhk2 = reg(Mux(cfg2.lh > lvl1, cfg2.lh - lvl1, 0), "lhk2", 4)
        # the offsets' cfg-only terms in three register stages loaded every clock, each one
        # clock after the one before: x (from cfg), a (used by P3, which a lookup reaches two
        # clocks or more after it entered with cfg set) and b (used by P4a, three clocks)
        off_x = {}
        for key, value in offs.cfg_terms_x(cfg.lw, cfg.lh).items():
            off_x[key] = Signal(value.shape(), name=f"off_cfg_{key}")
            m.d.sync += off_x[key].eq(value)
        off_cfg = {}
        for key, value in offs.cfg_terms_a(off_x).items():
            off_cfg[key] = Signal(value.shape(), name=f"off_cfg_{key}_a")
            m.d.sync += off_cfg[key].eq(value)
        for key, value in offs.cfg_terms_b(off_cfg).items():
            off_cfg[key] = Signal(value.shape(), name=f"off_cfg_{key}")
            m.d.sync += off_cfg[key].eq(value)
        lvl2 = reg(lvl1, "lvl2")
        c2 = step(c1, 2)

        # ---------------------------------------------------------------- P3: scale, offset
        cfg3 = cfg_d[2]
        bil3 = cfg3.filter
        sw = COORD_BITS + MAX_LOG2 + 2
        # u * w: a shift; the bilinear - 1/2 is folded into P4a (bit 23 and the integer part)
        su3 = reg(c2["u"] << lwk2, "su3", signed(sw))
        sv3 = reg(c2["v"] << lhk2, "sv3", signed(sw))
        lvl3 = reg(lvl2, "lvl3")
        # the level size as a mask of its index bits, for P4b's wrap and clamp
        mask3 = [
            reg(Cat(*[lk > b for b in range(MAX_LOG2)]), f"mask{a}_3")
            for a, lk in (("x", lwk2), ("y", lhk2))
        ]
        lrw3 = Signal(4)  # log2 of the words in one texel (or block) row
        m.d.comb += lrw3.eq(Mux(cfg3.fmt == 0, 1 + Mux(lwk2 > 2, lwk2 - 2, 0), lwk2))
        lrw3 = reg(lrw3, "lrw3")
        prep3 = [reg(x, f"off_k{j}_3") for j, x in enumerate(offs.prepare(lvl2, off_cfg))]
        c3 = step(c2, 3)

        # ---------------------------------------------------------------- P4a: texel indices
        def axis_a(s, name):
            # s - 2**23 (bilinear): floor is hi - 1 + s[23], the fraction s[13:23] with
            # bit 23 inverted; x1 = x0 + 1. Only the adds here; wrap/clamp in P4b.
            hi = s[COORD_FRAC:].as_signed()
            half_bit = s[COORD_FRAC - 1]
            x0 = reg(hi + Mux(bil3 & ~half_bit, -1, 0), f"{name}0_raw", signed(len(hi) + 1))
            x1 = reg(hi + (bil3 & half_bit), f"{name}1_raw", signed(len(hi) + 1))
            weight = Cat(s[COORD_FRAC - wb : COORD_FRAC - 1], ~half_bit)
            frac = reg(Mux(bil3, weight, 0), f"{name}_w4", wb)
            return [x0, x1], frac

        xr4, fu4 = axis_a(su3, "x")
        yr4, fv4 = axis_a(sv3, "y")
        mask4 = [reg(x, f"mask{a}_4") for a, x in zip("xy", mask3)]
        pats4 = [reg(x, f"off_pat{j}_4") for j, x in enumerate(offs.patterns(*prep3, off_cfg))]
        lrw4 = reg(lrw3, "lrw4")
        lvl4 = reg(lvl3, "lvl4")
        c4 = step(c3, 4)

        # ---------------------------------------------------------------- P4b: wrap, clamp
        cfg4 = cfg_d[3]

        def axis_b(xr, mask, clamp, name):
            outs = []
            for x, tag in zip(xr, "01"):
                wrapped = x[:MAX_LOG2] & mask
                # x > w - 1 for x >= 0 is "a bit at or above lk is set": LUTs, not a second
                # carry chain after the one that made x
                over = (x[:MAX_LOG2] & ~mask).any() | x[MAX_LOG2:-1].any()
                clamped = Mux(x[-1], 0, Mux(over, mask, x[:MAX_LOG2]))
                outs.append(reg(Mux(clamp, clamped, wrapped), f"{name}{tag}_4", MAX_LOG2))
            return outs

        xs4 = axis_b(xr4, mask4[0], cfg4.wrap_u, "x")
        ys4 = axis_b(yr4, mask4[1], cfg4.wrap_v, "y")
        fu4, fv4 = reg(fu4, "fu4b"), reg(fv4, "fv4b")
        off4 = reg(offs.finish(cfg4.fmt, *pats4), "off4b")
        lrw4 = reg(lrw4, "lrw4b")
        lvl4 = reg(lvl4, "lvl4b")
        c4 = step(c4, "4b")

        # ---------------------------------------------------------------- P5: lines
        dxt = cfg4.fmt == 0
        row5 = reg((cfg4.base + off4)[:ab], "rowbase5", ab)
        xl = [Mux(dxt, x[3:], x[2:]) for x in xs4]  # line column in its row
        sel = [Mux(dxt, x[2], x[:2]) for x in xs4]  # word (RGBA) / block (DXT1) in the line
        yr = [Mux(dxt, y[2:], y) for y in ys4]  # row (texel or block row)

        def set_index(col, row, lvl):
            bits = [(col if b % 2 == 0 else row)[b // 2] for b in range(sb)]
            return Cat(*bits) ^ (lvl << 2)[:sb]

        rel5, set5 = [], []
        for k, (a, b) in enumerate(TAPS):
            rel5.append(reg((yr[b] << lrw4) | (xl[a] << 2), f"rel{k}_5", ab))
            set5.append(reg(set_index(xl[a], yr[b], lvl4), f"set{k}_5", sb))
        nwords5 = reg(Mux(lrw4 == 0, 1, Mux(lrw4 == 1, 2, 4)), "nwords5", 3)
        same_x5 = reg(xl[0] == xl[1], "same_x5", 1)
        same_y5 = reg(yr[0] == yr[1], "same_y5", 1)
        sel5 = [reg(x, f"sel{k}_5", 2) for k, x in enumerate(sel)]
        tx5 = [reg(x[:2], f"tx{k}_5") for k, x in enumerate(xs4)]
        ty5 = [reg(y[:2], f"ty{k}_5") for k, y in enumerate(ys4)]
        fu5, fv5 = reg(fu4, "fu5"), reg(fv4, "fv5")
        c5 = step(c4, 5)

        # ---------------------------------------------------------------- T1: tag read
        m.submodules.tags = tags = Memory(shape=ab + 1, depth=self.cache_lines, init=[])
        # the line store: hdl.bram (DP16KD blocks with their output register under ECP5
        # synthesis, no collision logic). A read whose line is used never collides with a
        # write of its set (a lookup reads only after its fills are written, and a miss
        # never refills a set a queued lookup still needs); reads of the waiting queue head
        # may collide, but their data is dropped (the back's valid bit is 0 for them)
        m.submodules.lines = lines = BlockRAM(
            width=128, depth=self.cache_lines, granularity=32, read_ports=4
        )
        # tags in LUT RAM read asynchronously by T1 (one copy per tap); the value read is
        # registered into TC, which compares it
        tp = tags.write_port()
        addr_t, set_t, tag_rd = [], [], []
        for k in range(4):
            addr_t.append(reg((row5 + rel5[k])[:ab], f"line_addr{k}", ab))
            set_t.append(reg(set5[k], f"set{k}"))
            rp = tags.read_port(domain="comb")
            m.d.comb += rp.addr.eq(set_t[-1])
            tag_rd.append(rp.data)
        # what only travels from T1 to the lookup queue: a dict, one register per stage
        ride = {
            "nwords": nwords5,
            "same_x": same_x5,
            "same_y": same_y5,
            "fu": fu5,
            "fv": fv5,
            **{f"sel{k}": x for k, x in enumerate(sel5)},
            **{f"tx{k}": x for k, x in enumerate(tx5)},
            **{f"ty{k}": x for k, x in enumerate(ty5)},
            **c5,
        }
        ride = step(ride, "_t")

        # ---------------------------------------------------------------- TC: tag compare
        # The LUT RAM read and its depth select end at a register (T1), the 25-bit compare
        # has a clock of its own (TC). T2's misses write tags a clock after their decision
        # (from the registers wr_*: the tag write port and the fill queue see flip-flops, not
        # the miss logic). While a lookup waits in TC, TC snoops those writes and keeps its
        # copy of each tap's tag equal to the memory's; a lookup moves from T1 to TC only on
        # a clock without a new miss decision, and takes the write still in wr_* (landing on
        # that edge) in place of what T1 read, so its copy starts current too.
        wr_en_r = Signal(name="tag_wr_en_r")
        wr_set_r = Signal(sb, name="tag_wr_set_r")
        wr_tag_r = Signal(ab + 1, name="tag_wr_data_r")
        wr_addr_p1 = Signal(ab, name="fill_addr_p1_r")  # wr_tag_r's address + 1
        wr_last_r = Signal(2, name="fill_wr_last_r")
        set_1 = set_t  # the sets of the lookup in T1
        addr_c, set_c, hit_c = [], [], []
        for k in range(4):
            addr_c.append(reg(addr_t[k], f"line_addr{k}_c"))
            set_c.append(reg(set_t[k], f"set{k}_c"))
            tag_c = Signal(ab + 1, name=f"tag{k}_c")
            snoop = Signal(name=f"tag{k}_snoop")
            m.d.comb += snoop.eq(wr_en_r & (wr_set_r == set_c[k]))
            bypass = wr_en_r & (wr_set_r == set_1[k])
            with m.If(front_en):
                m.d.sync += tag_c.eq(Mux(bypass, wr_tag_r, tag_rd[k]))
            with m.Elif(snoop):
                m.d.sync += tag_c.eq(wr_tag_r)
            want = Cat(addr_c[k], Const(1, 1))
            # both compares side by side; the snoop only picks one
            hit_c.append(Mux(snoop, wr_tag_r == want, tag_c == want))
        tag_hit_c = Signal(4)
        m.d.comb += tag_hit_c.eq(Cat(*hit_c))
        ride = step(ride, "_c")

        # ---------------------------------------------------------------- TC -> T2
        # T2 acts on TC's registered result. A lookup leaves T2 only in a clock without a
        # miss of its own, so no tag is written on the edge where TC's result moves into
        # T2: it is never stale.
        hit2 = reg(tag_hit_c, "hit_t2", 4)
        addr_t = [reg(x, f"line_addr{k}_t2") for k, x in enumerate(addr_c)]
        set_t = [reg(x, f"set{k}_t2") for k, x in enumerate(set_c)]
        ride = step(ride, "_t2")
        nwords, same_x, same_y = ride["nwords"], ride["same_x"], ride["same_y"]
        sel_t = [ride[f"sel{k}"] for k in range(len(sel5))]
        tx_t = [ride[f"tx{k}"] for k in range(len(tx5))]
        ty_t = [ride[f"ty{k}"] for k in range(len(ty5))]
        fu_t, fv_t, frac_t = ride["fu"], ride["fv"], ride["frac"]
        first_t, last_t = ride["first"], ride["last"]
        tag_t = ride["tag"] if tw else None

        # ---------------------------------------------------------------- T2: misses
        # A lookup stays in the tag stage one clock, plus one per missing line: each miss
        # writes its tag at once and queues a line fill; the lookup then waits in the
        # lookup queue (not here) until every fill queued before it has been written.
        tag_hit = hit2

        def shares(k, j):  # taps k and j of one footprint read the same line
            ka, kb = TAPS[k]
            ja, jb = TAPS[j]
            return (Const(ka == ja) | same_x) & (Const(kb == jb) | same_y)

        qd = self.queue_depth
        fd = self.FILL_QUEUE
        # lookup queue bookkeeping
        q_valid = Signal(qd)
        q_sets = [Signal(4 * sb, name=f"q_sets{e}") for e in range(qd)]
        # per entry: the fills still to be written before it may read its lines (fills
        # complete in order), and that count == 0 as a register, so the head's readiness
        # is a 1-bit select and not a compare after a 16-way select
        q_wait = [Signal(range(fd + 1), name=f"q_wait{e}") for e in range(qd)]
        q_ready = Signal(qd)
        q_sets_a = Array(q_sets)
        q_wr = Signal(range(qd))
        # q_wr one-hot as well: "push into entry e" is then one AND of two flip-flops
        wr_oh = Signal(qd, init=1)
        q_rd = Signal(range(qd))
        # fills: queued (tag stage), requested (read side), written (response side)
        fills_queued = Signal(8)
        fills_done = Signal(8)
        outstanding = Signal(range(fd + 1))  # fills queued and not yet written
        f_addr = Array([Signal(ab, name=f"fill_addr{e}") for e in range(fd)])
        f_set = Array([Signal(sb, name=f"fill_set{e}") for e in range(fd)])
        # the index of each fill's last word (0, 1 or 3: rows of 1, 2 or >= 4 words)
        f_last = Array([Signal(2, name=f"fill_last{e}") for e in range(fd)])
        f_issue = Signal(8)  # fills whose reads have all been requested
        fq_bits = (fd - 1).bit_length()

        # taps whose line is neither present nor queued for a fill: a register (loaded with
        # TC's misses as a lookup enters, cleared line by line as fills are queued), so the
        # miss decision below starts from flip-flops
        todo = Signal(4)
        pick = Signal(2)  # the first tap still missing
        for k in reversed(range(4)):
            with m.If(todo[k]):
                m.d.comb += pick.eq(k)
        pick_set = Signal(sb)
        m.d.comb += pick_set.eq(Array(set_t)[pick])
        q_room = Signal()
        q_full = Signal()  # the lookup queue is full (a flip-flop: q_level's top bit)
        push = Signal()
        set_now = Cat(*set_t)  # the sets of the lookup T2 pushes

        # hazard[k]: a queued lookup still needs the line in tap k's set. Which queue entries
        # hold each tap's set is searched once, while the lookup is in T1, and kept as a
        # register for the lookup in TC (match_c) and then in T2 (match_2); an entry pushed
        # on the edge a lookup moves is compared with the pushing lookup itself. hazards is
        # then an OR over the valid entries, registered (at worst a clock late in seeing a
        # pop; no entry is pushed while a lookup stays in TC or T2).
        def holds(sets, st):  # a lookup's 4 sets (4 * sb bits) include set st
            return Cat(*[sets[sb * t : sb * (t + 1)] == st for t in range(4)]).any()

        # The write slot (wr_oh) takes the pushing lookup's sets whenever the queue is not
        # full, pushed or not: without a push that entry stays empty (q_valid masks it) until
        # a later push, which overwrites the bit again (a lookup moves on each push), so the
        # match registers' selects are flip-flops (q_full), not the late push
        slot = wr_oh & ~Cat(*[q_full] * qd)
        hazards = Signal(4)
        for k in range(4):
            match_c = Signal(qd, name=f"match{k}_c")
            match_2 = Signal(qd, name=f"match{k}_t2")
            new_c = Cat(
                *[
                    Mux(slot[e], holds(set_now, set_1[k]), holds(q_sets[e], set_1[k]))
                    for e in range(qd)
                ]
            )
            by_push = holds(set_now, set_c[k])  # the lookup T2 pushes holds TC's set k
            new_2 = Cat(*[Mux(slot[e], by_push, match_c[e]) for e in range(qd)])
            with m.If(front_en):
                m.d.sync += [match_c.eq(new_c), match_2.eq(new_2)]
            # both candidates side by side: front_en (late) only picks one; with front_en
            # high a valid lookup in T2 is pushing (front_en = ~vt2 | push)
            entering = (match_c & q_valid).any() | (vt2 & by_push)
            staying = (match_2 & q_valid).any()
            m.d.sync += hazards[k].eq(Mux(front_en, entering, staying))
        hazard = Signal()
        m.d.comb += hazard.eq(hazards.bit_select(pick, 1))
        # room for one more fill: counting the one decided on the last clock (wr_en_r), which
        # `outstanding` takes in only now
        fill_room = Signal()
        m.d.comb += fill_room.eq(~((outstanding == fd) | ((outstanding == fd - 1) & wr_en_r)))
        issue = Signal()
        m.d.comb += issue.eq(vt2 & todo.any() & ~hazard & fill_room)
        share_pick = Signal(4)
        m.d.comb += share_pick.eq(
            Array([Cat(*[shares(k, j) for k in range(4)]) for j in range(4)])[pick]
        )
        m.d.comb += [
            push.eq(vt2 & (todo == 0) & q_room),
            all_hit.eq(push),  # the tag stage hands its lookup on
        ]
        with m.If(front_en):
            m.d.sync += todo.eq(~tag_hit_c)
        with m.Elif(issue):
            m.d.sync += todo.eq(todo & ~share_pick)
        # the miss decision registered; the tag write and the fill queue write a clock later
        m.d.sync += [
            wr_en_r.eq(issue),
            wr_set_r.eq(pick_set),
            wr_tag_r.eq(Cat(Array(addr_t)[pick], Const(1, 1))),
            wr_addr_p1.eq(Array(addr_t)[pick] + 1),
            wr_last_r.eq(nwords - 1),
        ]
        m.d.comb += [tp.addr.eq(wr_set_r), tp.data.eq(wr_tag_r), tp.en.eq(wr_en_r)]
        with m.If(wr_en_r):
            fw = fills_queued[:fq_bits]
            m.d.sync += [
                f_addr[fw].eq(wr_tag_r[:ab]),
                f_set[fw].eq(wr_set_r),
                f_last[fw].eq(wr_last_r),
                fills_queued.eq(fills_queued + 1),
            ]

        # fill reads: every word of each queued line, back to back, in queue order
        rq, rs = self.mem.read_req, self.mem.read_resp
        req_cnt = Signal(3)
        fi = f_issue[:fq_bits]
        # a fill decided on the last clock (wr_*) enters the fill queue on this clock's edge;
        # with the queue empty its first read goes out now, from wr_*, so reads start on the
        # clock after the decision (as early as a fill queue written by the decision itself)
        fq_empty = Signal()
        fill_sent_s = Signal()  # a fill's last read goes out (below)
        # fills queued whose reads are not all requested (fills_queued - f_issue) as a
        # thermometer code: "fill queue empty" is a flip-flop, not an 8-bit compare
        fills_pending = _thermometer(m, fd, wr_en_r, fill_sent_s, "fills_pending")
        fresh_fill = Signal()
        cur_last = Signal(2)  # index of the last word of the fill being requested
        # req_addr: the address of the next word of fill fi, as a register (it was the
        # 8-way select of f_addr and an adder in front of mem.read_req): counted up word
        # by word, loaded with the next fill's address as a fill's last word goes out (from
        # wr_tag_r when that fill enters the queue on this very edge), and with wr_tag_r's
        # address (+ 1 if its first read went out) when a fresh fill arrives
        req_addr = Signal(ab)
        fi1 = Signal(fq_bits, init=1)  # fi + 1 (mod fd)
        fw = fills_queued[:fq_bits]
        m.d.comb += [
            fq_empty.eq(~fills_pending[0]),
            fresh_fill.eq(fq_empty & wr_en_r),
            cur_last.eq(Mux(fresh_fill, wr_last_r, f_last[fi])),
            rq.valid.eq(~fq_empty | wr_en_r),
            rq.payload.addr.eq(Mux(fresh_fill, wr_tag_r[:ab], req_addr)),
            self.mem.write_req.valid.eq(0),
        ]
        accepted = rq.valid & rq.ready
        fill_sent = accepted & (req_cnt == cur_last)
        m.d.comb += fill_sent_s.eq(fill_sent)
        next_fill_addr = Mux(wr_en_r & (fw == fi1), wr_tag_r[:ab], f_addr[fi1])
        with m.If(fresh_fill):
            m.d.sync += req_addr.eq(Mux(accepted, wr_addr_p1, wr_tag_r[:ab]))
        with m.Elif(fill_sent):
            m.d.sync += req_addr.eq(next_fill_addr)
        with m.Elif(accepted):
            m.d.sync += req_addr.eq(req_addr + 1)
        with m.If(accepted):
            with m.If(req_cnt == cur_last):
                m.d.sync += [req_cnt.eq(0), f_issue.eq(f_issue + 1), fi1.eq(fi1 + 1)]
            with m.Else():
                m.d.sync += req_cnt.eq(req_cnt + 1)
        # fill responses: into the line of the oldest fill not yet written
        resp_cnt = Signal(2)
        got = Signal()
        # the set and last-word index of the fill being written (f_set[fr], f_last[fr]) as
        # registers: loaded with the next fill's as a line is done, or with the registered
        # decision's when that fill enters an empty fill queue (then fr is its entry), so
        # the line store's write address and line_done start from flip-flops
        resp_set = Signal(sb, name="resp_set")
        resp_last = Signal(2, name="resp_last")
        fr1 = Signal(fq_bits, init=1)  # fr + 1 (mod fd)
        resp_empty = fills_queued == fills_done
        m.d.comb += [
            got.eq(rs.valid & rs.ready),
            lines.w_addr.eq(resp_set),
            lines.w_data.eq(Cat(*[rs.payload.data] * 4)),
        ]
        for lane in range(4):
            m.d.comb += lines.w_en[lane].eq(got & (resp_cnt == lane))
        line_done = Signal()
        m.d.comb += line_done.eq(got & (resp_cnt == resp_last))
        with m.If(line_done):
            fresh_next = wr_en_r & (fw == fr1)
            m.d.sync += [
                resp_set.eq(Mux(fresh_next, wr_set_r, f_set[fr1])),
                resp_last.eq(Mux(fresh_next, wr_last_r, f_last[fr1])),
                fr1.eq(fr1 + 1),
            ]
        with m.Elif(wr_en_r & resp_empty):
            m.d.sync += [resp_set.eq(wr_set_r), resp_last.eq(wr_last_r)]
        # fills whose reads are all requested and whose line is not yet written
        # (= f_issue - fills_done) as a thermometer code: rs.ready is one of its flip-flops
        lines_requested = _thermometer(m, fd, fill_sent_s, line_done, "lines_requested")
        m.d.comb += rs.ready.eq(lines_requested[0])
        with m.If(got):
            m.d.sync += resp_cnt.eq(Mux(line_done, 0, resp_cnt + 1))
        with m.If(line_done):
            m.d.sync += fills_done.eq(fills_done + 1)
        # the lookup side sees a line written one clock late (line_written): the readiness
        # below then starts from a register, not from the response's compare chain
        line_written = Signal()
        m.d.sync += line_written.eq(line_done)
        # fills queued (wr_en_r: the decision of the last clock) and not yet written
        out_next = Signal.like(outstanding, name="outstanding_next")
        m.d.comb += out_next.eq(outstanding + wr_en_r - line_written)
        m.d.sync += outstanding.eq(out_next)
        out_none = Signal()  # out_next == 0, without the adder
        m.d.comb += out_none.eq(
            Mux(
                line_written,
                ((outstanding == 1) & ~wr_en_r) | ((outstanding == 0) & wr_en_r),
                (outstanding == 0) & ~wr_en_r,
            )
        )
        fill_busy = Signal()
        m.d.comb += fill_busy.eq(outstanding != 0)

        # ---------------------------------------------------------------- lookup queue
        pay = [*sel_t, *tx_t, *ty_t, fu_t, fv_t, frac_t, first_t, last_t]
        if tw:
            pay.append(tag_t)
        widths = [len(x) for x in pay]
        # the queue's payload in LUT RAM at the pointers kept here (q_wr, q_rd), read
        # asynchronously at the head; "not empty" and "full" are registers (a SyncFIFO
        # kept a second level counter of its own, whose enable was pop: 16-way select of
        # q_ready, then the counter's clock enables)
        m.submodules.lookup_queue = lq = Memory(shape=sum(widths), depth=qd, init=[])
        lq_w = lq.write_port()
        lq_r = lq.read_port(domain="comb")
        m.d.comb += [lq_w.addr.eq(q_wr), lq_w.data.eq(Cat(*pay)), lq_w.en.eq(push)]
        m.d.comb += lq_r.addr.eq(q_rd)
        head_ready = Signal()
        m.d.comb += head_ready.eq(q_ready.bit_select(q_rd, 1))
        pop = Signal()
        # the queue's fill level as a thermometer code: "not empty" and "full" are two of its
        # flip-flops, so push (hence front_en) is two LUT levels from flip-flops
        q_level = _thermometer(m, qd, push, pop, "q_level")
        q_nonempty = q_level[0]
        m.d.comb += pop.eq(q_nonempty & head_ready & back_room)
        m.d.comb += [q_full.eq(q_level[qd - 1]), q_room.eq(~q_full)]
        q_rd1 = Signal(range(qd), init=1)  # q_rd + 1 (mod qd)
        with m.If(push):
            m.d.sync += [
                q_wr.eq(Mux(q_wr == qd - 1, 0, q_wr + 1)),
                wr_oh.eq(wr_oh.rotate_left(1)),
            ]
        with m.If(pop):
            m.d.sync += [q_rd.eq(q_rd1), q_rd1.eq(Mux(q_rd1 == qd - 1, 0, q_rd1 + 1))]
        # the head's sets (the line store's read addresses) as a register: what q_sets[q_rd]
        # holds after this clock's pop and push
        head_sets = Signal(4 * sb, name="head_sets")
        # (an empty queue's head_sets may take the sets of a lookup not pushed: its reads
        # are dropped, and the push that fills the queue loads them again; so only pop,
        # not push, is late here: "one entry" and "empty" are q_level flip-flops)
        one_entry = q_level[0] & ~q_level[1]
        after_pop = Mux(one_entry, set_now, q_sets_a[q_rd1])
        no_pop = Mux(~q_nonempty, set_now, head_sets)
        m.d.sync += head_sets.eq(Mux(pop, after_pop, no_pop))
        for e in range(qd):
            with m.If(slot[e]):  # the write slot, pushed or not (see slot above)
                m.d.sync += q_sets[e].eq(set_now)
            with m.If(push & wr_oh[e]):
                m.d.sync += q_valid[e].eq(1)
            with m.Elif(pop & (q_rd == e)):
                m.d.sync += q_valid[e].eq(0)
            # a lookup pushed now waits for the fills outstanding after this clock (its own
            # were decided on earlier clocks: none is decided on a push). The write slot
            # loads these "pushed now" values whether or not the push happens (an empty
            # entry's count is unused until the push that fills it loads it again), so the
            # late push is not in these paths
            pushed_here = slot[e]
            waited = q_wait[e] - (line_written & (q_wait[e] != 0))
            m.d.sync += [
                q_wait[e].eq(Mux(pushed_here, out_next, waited)),
                q_ready[e].eq(
                    Mux(
                        pushed_here,
                        out_none,
                        (q_wait[e] == 0) | ((q_wait[e] == 1) & line_written),
                    )
                ),
            ]
        fields = []
        pos = 0
        for w in widths:
            fields.append(lq_r.data[pos : pos + w])
            pos += w
        sel_q, tx_q, ty_q = fields[0:2], fields[2:4], fields[4:6]
        fu_q, fv_q, frac_q, first_q, last_q = fields[6:11]
        tag_q = fields[11] if tw else None

        # ---------------------------------------------------------------- back control
        nb = self.back_stages
        dl = self.decode_latency
        bvalid = [Signal(name=f"back_valid{k}") for k in range(nb)]
        tex = 2 + dl  # the stage where the 4 texels are valid
        a_stage = tex + 6  # the stage holding the bilinear value A

        class _Ctl:  # the back runs on every clock: no clock enable (see the output queue)
            en = back_en

        bctl = _Ctl

        def breg(value, name, shape=None):
            r = Signal(shape if shape is not None else value.shape(), name=name)
            m.d.sync += r.eq(value)
            return r

        # D0: the line reads (ports addressed by the queue head's sets); the line store's
        # data is the D1 value (read register D0, output register D1, on every clock)
        rd = []
        for k, p in enumerate(lines.read):
            m.d.comb += [p.addr.eq(head_sets[sb * k : sb * (k + 1)]), p.en.eq(back_en)]
            rd.append(p.data)
        sel0 = [breg(s, f"sel{k}_d0") for k, s in enumerate(sel_q)]
        tx0 = [breg(s, f"tx{k}_d0") for k, s in enumerate(tx_q)]
        ty0 = [breg(s, f"ty{k}_d0") for k, s in enumerate(ty_q)]
        fu0, fv0, frac0 = breg(fu_q, "fu_d0"), breg(fv_q, "fv_d0"), breg(frac_q, "frac_d0")
        first0, last0 = breg(first_q, "first_d0"), breg(last_q, "last_d0")
        tag0 = breg(tag_q, "tag_d0") if tw else None

        # D1: the lines (the block RAM's output register); then per tap the block (DXT1)
        # or word (RGBA) of its line, into the decode
        dxt_b = cfg_d[4].fmt == 0  # the back's own copy of cfg
        texels = []
        for k, (a, b) in enumerate(TAPS):
            line = rd[k]
            sel1 = breg(sel0[a], f"sel{k}_d1")
            # D2: the DXT1 block registered after its select, so that the decoder's first
            # stage (the 16-bit c0 > c1 compare) does not start at the block RAM's output
            # (9.0 ns on the 25F with the select in front of it)
            block = breg(Mux(sel1[0], line[64:128], line[0:64]), f"block{k}_d2", 64)
            word = line.word_select(sel1, 32)
            tx2 = breg(breg(tx0[a], f"tx{k}_d1"), f"tx{k}_d2")
            ty2 = breg(breg(ty0[b], f"ty{k}_d1"), f"ty{k}_d2")
            dec = decode_texel(m, bctl, block, tx2, ty2, self.dxt1_mode, self.alpha, f"tap{k}")
            word_d = delay(m, bctl, word, 1 + dl, f"word{k}")
            texels.append([Mux(dxt_b, dec[c], word_d[8 * c : 8 * c + 8]) for c in range(4)])

        def bdelay(sig, stages, name):
            return delay(m, bctl, sig, stages, name) if stages else sig

        # the weights at the stages whose values feed a multiplier's operand registers
        fu_0 = bdelay(fu0, tex, "fu")
        fv_3 = bdelay(fv0, tex + 3, "fv")
        frac_6 = bdelay(frac0, tex + 6, "frac")
        first_6 = bdelay(first0, tex + 6, "first")
        last_6 = bdelay(last0, tex + 6, "last")
        outs = []
        for c in range(4):
            t00, t10, t01, t11 = (texels[k][c] for k in range(4))
            # F1 + F2: the row differences times fu (hdl.dsp multipliers: operand registers
            # F1 and product registers F2 inside the DSP block under ECP5 synthesis)
            p0 = multiply(m, t10 - t00, fu_0, en=back_en, name=f"mul_top{c}")
            p1 = multiply(m, t11 - t01, fu_0, en=back_en, name=f"mul_bot{c}")
            a0 = breg(t00, f"t00_{c}_f1", 8)
            a1 = breg(t01, f"t01_{c}_f1", 8)
            a0_2 = breg(a0, f"t00_{c}_f2")
            a1_2 = breg(a1, f"t01_{c}_f2")
            # F3: the rows, rounded to 8.8
            rnd = 1 << (wb - 9)
            h0 = breg((((a0_2 << wb) + p0 + rnd) >> (wb - 8))[:16], f"h0_{c}", 16)
            h1 = breg((((a1_2 << wb) + p1 + rnd) >> (wb - 8))[:16], f"h1_{c}", 16)
            # F4 + F5: the column difference times fv
            pv = multiply(m, h1 - h0, fv_3, en=back_en, name=f"mul_col{c}")
            h0_4 = breg(h0, f"h0_{c}_f4")
            h0_5 = breg(h0_4, f"h0_{c}_f5")
            # F6: the bilinear value A (8.8)
            av = breg((((h0_5 << wb) + pv + (1 << (wb - 1))) >> wb)[:16], f"a{c}", 16)
            # F7: trilinear: P = the first level's A (kept in acc), Q = this A
            acc = Signal(16, name=f"acc{c}")
            with m.If(bvalid[a_stage] & first_6 & ~last_6):
                m.d.sync += acc.eq(av)
            pp = Mux(first_6, av, acc)
            p7 = breg(pp, f"p{c}_f7", 16)
            # F7 + F8: the level difference times frac
            pq = multiply(m, av - pp, frac_6, en=back_en, name=f"mul_lvl{c}")
            p8 = breg(p7, f"p{c}_f8")
            # F9: the output
            out = breg((((p8 << 8) + pq + (1 << 15)) >> 16)[:8], f"out{c}", 8)
            outs.append(out)
        result = Signal(self.response_layout, name="result")
        m.d.comb += result.rgba.as_value().eq(Cat(*outs))
        if tw:
            m.d.comb += result.tag.eq(bdelay(tag0, nb - 1, "tag"))
        m.d.sync += bvalid[0].eq(pop)
        for k in range(1, nb):
            if k == a_stage + 1:  # a trilinear first lookup ends here (kept in acc)
                m.d.sync += bvalid[k].eq(bvalid[k - 1] & last_6)
            else:
                m.d.sync += bvalid[k].eq(bvalid[k - 1])
        # the output queue: the head pops only with room for it (back_room, a register),
        # so the back never stalls (a stalled back's enable reached every register, DSP
        # and line-store port of the back, across the die's DSP and block RAM rows)
        out_q = CreditQueue(
            m,
            self.o,
            result,
            bvalid[-1],
            pop,
            stages=nb,
            drop=bvalid[a_stage] & ~last_6,
            name="out_queue",
        )
        m.d.comb += back_room.eq(out_q.ready)

        # ---------------------------------------------------------------- counters
        busy = Signal()
        front_busy = Cat(v1, v2, v3, v4, v5, vt, vtc, vt2).any()
        busy_now = front_busy | fill_busy | q_nonempty | out_q.busy
        m.d.comb += busy.eq(busy_now)
        waiting = Signal()  # the queue head waits for its line fills
        m.d.comb += waiting.eq(q_nonempty & ~head_ready)
        fresh = Signal()  # the tag stage's lookup arrived this clock
        m.d.sync += fresh.eq(front_en & vtc)
        distinct = Cat(Const(1, 1), ~same_x, ~same_y, ~same_x & ~same_y)
        hits_now = Signal(3)
        dh = distinct & tag_hit
        m.d.comb += hits_now.eq(dh[0] + dh[1] + dh[2] + dh[3])
        incs = {
            "busy_cycles": busy,
            "stall_cycles": (self.o.valid & ~self.o.ready) | waiting,
            "idle_cycles": ~busy,
            "cache_hits": Mux(fresh, hits_now, 0),
            "cache_misses": issue,
            "mem_reads": rq.valid & rq.ready,
            "miss_stall_cycles": waiting,
        }
        for name, inc in incs.items():
            # the increment registered first: the counter's adder is not the end of the
            # control paths (counters run one clock behind)
            inc_r = Signal(3 if name == "cache_hits" else 1, name=f"{name}_inc")
            cnt = getattr(self, name)
            m.d.sync += [inc_r.eq(inc), cnt.eq(cnt + inc_r)]
        return m
