"""Texture sampler: texel addresses from fixed-point coordinates, DXT1 block fetch from a
memory, decode, and nearest or bilinear filtering, bit-exact to :mod:`model.sampler_int`.

The block fetch sits behind :class:`BlockMemory`, a plain synchronous read interface
(``addr``/``en`` in, ``data`` one clock later), so that the on-chip ``Memory`` can later be
replaced by a port to the system memory model without touching the sampler's datapath.
"""

from __future__ import annotations

from amaranth.hdl import Cat, Const, Module, Mux, Signal, signed, unsigned
from amaranth.lib import data, stream, wiring
from amaranth.lib.memory import Memory
from amaranth.lib.wiring import In, Out

from model import dxt1
from model.sampler_int import COORD_INT_BITS, check_config

from .dxt1 import RGBA8888, decode_texel, decoder_latency
from .pipe import PipeCtrl, delay


def sample_request_layout(frac_bits: int) -> data.StructLayout:
    """``u``, ``v``: texel-unit coordinates, ``signed 16.F``."""
    return data.StructLayout(
        {"u": signed(COORD_INT_BITS + frac_bits), "v": signed(COORD_INT_BITS + frac_bits)}
    )


class BlockMemory(wiring.Component):
    """DXT1 blocks of one texture in an on-chip ``Memory``, ``ports`` read ports.

    Ports: ``addr[k]`` unsigned ``addr_bits`` (block index), ``en`` (1: load a new read;
    0: hold ``data``), ``data[k]`` unsigned 64 (block word), valid one clock after the
    ``addr`` it belongs to was presented with ``en`` high. Read-only: the texture is the
    memory's ``init``.
    """

    def __init__(self, blocks, ports: int):
        words = [int(w) for w in blocks.reshape(-1).tolist()]
        self.depth = len(words)
        self.addr_bits = max(1, (self.depth - 1).bit_length())
        self.ports = ports
        self._words = words
        super().__init__(
            {
                "addr": In(data.ArrayLayout(unsigned(self.addr_bits), ports)),
                "en": In(1),
                "data": Out(data.ArrayLayout(64, ports)),
            }
        )

    def elaborate(self, platform):
        m = Module()
        m.submodules.mem = mem = Memory(shape=64, depth=self.depth, init=self._words)
        for k in range(self.ports):
            port = mem.read_port(domain="sync")
            m.d.comb += [
                port.addr.eq(self.addr[k]),
                port.en.eq(self.en),
                self.data[k].eq(port.data),
            ]
        return m


def _tree_levels(terms: int) -> int:
    """Levels of a pairwise adder tree over ``terms`` values."""
    return max(1, (terms - 1).bit_length())


def _sum_tree(m: Module, ctl: PipeCtrl, terms, width: int, name: str):
    """The sum of unsigned ``terms`` mod ``2**width`` through a pairwise adder tree, a
    register (advancing on ``ctl.en``) after each of its :func:`_tree_levels` levels."""
    level = 0
    cur = list(terms)
    while True:
        nxt = []
        for k in range(0, len(cur), 2):
            r = Signal(width, name=f"{name}_s{level}_{k // 2}")
            with m.If(ctl.en):
                m.d.sync += r.eq(sum(cur[k : k + 2]))
            nxt.append(r)
        cur, level = nxt, level + 1
        if len(cur) == 1:
            return cur[0]


class TextureSampler(wiring.Component):
    """Samples a power-of-two DXT1 texture at ``(u, v)``, one sample per clock.

    Parameters: ``blocks`` (the texture, ``(H/4, W/4)`` uint64), ``width``, ``height``
    (powers of two, 4..4096), ``filter`` ``nearest``/``bilinear``, ``address``
    ``wrap``/``clamp``, ``frac_bits`` F (1..8), ``mode`` (DXT1 decoder variant).

    Ports
    -----
    ``i``: stream of ``{u, v}``, each ``signed 16.F`` in texel units (texel centres at +0.5).
    ``o``: stream of ``RGBA8888`` (``r``, ``g``, ``b``, ``a`` unsigned 8).

    Latency :attr:`latency`: bilinear ``2 + D + Lh + Lv`` clocks = 1 (coordinates,
    wrap/clamp) + 1 (block read) + D (DXT1 decode, 4 lanes for the 4 taps,
    ``decoder_latency(mode)``) + Lh + Lv (the blend's adder-tree levels,
    :attr:`blend_levels`: ``ceil(log2(F + 1))`` and ``ceil(log2(F + 2))``, 3 + 3 at F = 4);
    nearest ``2 + D`` (one lane, no blend). Throughput one sample per clock, globally
    stalled by ``o.ready``. Blend (exactly :mod:`model.sampler_int`): ``top = t00*(2^F-fu)
    + t10*fu`` (unsigned 8+F), ``out = (top*(2^F-fv) + bot*fv + 2^(2F-1)) >> 2F``, each
    product as shift-and-add: ``top = t00 + sum_i (fu_i ? t10 : t00) << i``, likewise
    the vertical blend; no DSPs.
    """

    def __init__(
        self,
        blocks,
        width: int,
        height: int,
        *,
        filter: str = "bilinear",
        address: str = "wrap",
        frac_bits: int = 4,
        mode: str = "ideal",
        alpha: bool = True,
    ):
        try:
            check_config(width, height, filter, address, frac_bits)
            dxt1.check_mode(mode)
            want = dxt1.blocks_shape(width, height)
            if tuple(blocks.shape) != want:
                raise dxt1.DXT1Error(
                    f"sampler: blocks have shape {blocks.shape}, a {width}x"
                    f"{height} texture needs {want}"
                )
        except dxt1.AkcelError:
            self._MustUse__silence = True  # a refused component is not "created but unused"
            raise
        self.blocks = blocks
        self.width, self.height = width, height
        self.filter, self.address, self.frac_bits = filter, address, frac_bits
        self.mode, self.alpha = mode, alpha
        self.taps = 4 if filter == "bilinear" else 1
        #: adder-tree levels of the horizontal and the vertical blend (bilinear)
        self.blend_levels = (_tree_levels(frac_bits + 1), _tree_levels(frac_bits + 2))
        blend = sum(self.blend_levels) if filter == "bilinear" else 0
        self.latency = 2 + decoder_latency(mode) + blend
        super().__init__(
            {
                "i": In(stream.Signature(sample_request_layout(frac_bits))),
                "o": Out(stream.Signature(RGBA8888)),
            }
        )

    def _texel_index(self, m, c, size: int, name: str):
        """Wrap or clamp a signed texel index to ``0..size-1``."""
        bits = (size - 1).bit_length()
        out = Signal(bits, name=name)
        if self.address == "wrap":
            m.d.comb += out.eq(c[:bits])
        else:
            m.d.comb += out.eq(Mux(c < 0, 0, Mux(c > size - 1, size - 1, c[:bits])))
        return out

    def elaborate(self, platform):
        m = Module()
        ctl = PipeCtrl(m, self.i, self.o, depth=self.latency, name="smp")
        f = self.frac_bits
        one = 1 << f
        u, v = self.i.payload.u, self.i.payload.v

        # stage 1: texel coordinates of the taps and the weights
        if self.filter == "bilinear":
            su = Signal(signed(u.shape().width + 1))
            sv = Signal(signed(v.shape().width + 1))
            m.d.comb += [su.eq(u - one // 2), sv.eq(v - one // 2)]
            x0, y0 = su[f:].as_signed(), sv[f:].as_signed()  # floor(s): arithmetic shift
            xs, ys = (x0, x0 + 1), (y0, y0 + 1)
        else:
            xs, ys = (u[f:].as_signed(),), (v[f:].as_signed(),)
        wb, hb = (self.width - 1).bit_length(), (self.height - 1).bit_length()
        tx = [Signal(wb, name=f"tx{k}") for k in range(len(xs))]
        ty = [Signal(hb, name=f"ty{k}") for k in range(len(ys))]
        tx_now = [self._texel_index(m, c, self.width, f"tx{k}_now") for k, c in enumerate(xs)]
        ty_now = [self._texel_index(m, c, self.height, f"ty{k}_now") for k, c in enumerate(ys)]
        with m.If(ctl.en):
            m.d.sync += [r.eq(c) for r, c in zip(tx + ty, tx_now + ty_now)]
        if self.filter == "bilinear":
            fu, fv = Signal(f, name="fu"), Signal(f, name="fv")
            with m.If(ctl.en):
                m.d.sync += [fu.eq(su[:f]), fv.eq(sv[:f])]

        # stage 2: block fetch, tap order 00, 10, 01, 11
        taps = [(0, 0), (1, 0), (0, 1), (1, 1)][: self.taps]
        m.submodules.blocks = bm = BlockMemory(self.blocks, self.taps)
        m.d.comb += bm.en.eq(ctl.en)
        texels = []
        for k, (a, b) in enumerate(taps):
            x, y = tx[min(a, len(tx) - 1)], ty[min(b, len(ty) - 1)]
            # block index (ty >> 2) * (W / 4) + (tx >> 2): a concatenation for power-of-two W
            m.d.comb += bm.addr[k].eq(Cat(x[2:], y[2:]))
            inx = delay(m, ctl, x[:2], 1, f"inx{k}")
            iny = delay(m, ctl, y[:2], 1, f"iny{k}")
            # stages 3-6: decode
            texels.append(
                decode_texel(m, ctl, bm.data[k], inx, iny, self.mode, self.alpha, f"tap{k}")
            )
        if self.filter == "nearest":
            r, g, b, a = texels[0]
            m.d.comb += [
                self.o.payload.r.eq(r),
                self.o.payload.g.eq(g),
                self.o.payload.b.eq(b),
                self.o.payload.a.eq(a),
            ]
            return m

        # the blend: top = t00 + sum_i (fu_i ? t10 : t00) << i (= t00*(2^F - fu) + t10*fu),
        # then out = (top + sum_i (fv_i ? bot : top) << i + 2^(2F-1)) >> 2F: shift-and-add
        # in LUTs, one adder per term pair and a register after each level (no DSP: a
        # multiplier's routing alone took 9.6 ns on the ECP5)
        dl = decoder_latency(self.mode)
        lh, lv = self.blend_levels
        fu_d = delay(m, ctl, fu, 1 + dl, "fu")
        fv_d = delay(m, ctl, fv, 1 + dl + lh, "fv")
        for ch in range(4):
            t00, t10, t01, t11 = (t[ch] for t in texels)
            rows = []
            for name, lo, hi in (("top", t00, t10), ("bot", t01, t11)):
                terms = [lo] + [Mux(fu_d[i], hi, lo) << i for i in range(f)]
                rows.append(_sum_tree(m, ctl, terms, 8 + f, f"{name}{ch}"))
            top, bot = rows
            terms = [top, Const(1 << (2 * f - 1))]
            terms += [Mux(fv_d[i], bot, top) << i for i in range(f)]
            out = _sum_tree(m, ctl, terms, 8 + 2 * f, f"vert{ch}")
            m.d.comb += self.o.payload.as_value()[8 * ch : 8 * ch + 8].eq(out[2 * f :])
        return m
