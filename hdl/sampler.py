"""Texture sampler: texel addresses from fixed-point coordinates, DXT1 block fetch from a
memory, decode, and nearest or bilinear filtering, bit-exact to :mod:`model.sampler_int`.

The block fetch sits behind :class:`BlockMemory`, a plain synchronous read interface
(``addr``/``en`` in, ``data`` one clock later), so that the on-chip ``Memory`` can later be
replaced by a port to the system memory model without touching the sampler's datapath.
"""

from __future__ import annotations

from amaranth.hdl import Cat, Module, Mux, Signal, signed, unsigned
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


class TextureSampler(wiring.Component):
    """Samples a power-of-two DXT1 texture at ``(u, v)``, one sample per clock.

    Parameters: ``blocks`` (the texture, ``(H/4, W/4)`` uint64), ``width``, ``height``
    (powers of two, 4..4096), ``filter`` ``nearest``/``bilinear``, ``address``
    ``wrap``/``clamp``, ``frac_bits`` F (1..8), ``mode`` (DXT1 decoder variant).

    Ports
    -----
    ``i``: stream of ``{u, v}``, each ``signed 16.F`` in texel units (texel centres at +0.5).
    ``o``: stream of ``RGBA8888`` (``r``, ``g``, ``b``, ``a`` unsigned 8).

    Latency :attr:`latency`: bilinear 10 clocks = 1 (coordinates, wrap/clamp) + 1 (block
    read) + 4 (DXT1 decode, 4 lanes for the 4 taps; 5 in ``exact`` mode) + 4 (blend: the
    horizontal products, their sums, the vertical products, the rounded sum); nearest 6
    (one lane, no blend). Throughput one sample per clock, globally stalled by
    ``o.ready``. Blend: ``top = t00*(2^F-fu) + t10*fu`` (unsigned 8+F), then
    ``(top*(2^F-fv) + bot*fv + 2^(2F-1)) >> 2F``: 8 small variable multiplies per channel.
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
        self.latency = 2 + decoder_latency(mode) + (4 if filter == "bilinear" else 0)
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
            # the weights and their complements 2^F - w, registered so that the blend's
            # multipliers start from flip-flops
            fu, fv = Signal(f, name="fu"), Signal(f, name="fv")
            gu, gv = Signal(f + 1, name="gu"), Signal(f + 1, name="gv")
            with m.If(ctl.en):
                m.d.sync += [fu.eq(su[:f]), fv.eq(sv[:f]), gu.eq(one - su[:f]), gv.eq(one - sv[:f])]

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

        # stages 7-10: blend, a register after every multiply and every add
        dl = decoder_latency(self.mode)
        fu_d = delay(m, ctl, fu, 1 + dl, "fu")
        gu_d = delay(m, ctl, gu, 1 + dl, "gu")
        fv_d = delay(m, ctl, fv, 3 + dl, "fv")
        gv_d = delay(m, ctl, gv, 3 + dl, "gv")
        for ch in range(4):
            t00, t10, t01, t11 = (t[ch] for t in texels)
            prods = [Signal(8 + f, name=f"h{k}_{ch}") for k in range(4)]
            top = Signal(8 + f, name=f"top{ch}")
            bot = Signal(8 + f, name=f"bot{ch}")
            vert = [Signal(8 + 2 * f, name=f"v{k}_{ch}") for k in range(2)]
            out = Signal(8, name=f"out{ch}")
            with m.If(ctl.en):
                m.d.sync += [
                    prods[0].eq(t00 * gu_d),
                    prods[1].eq(t10 * fu_d),
                    prods[2].eq(t01 * gu_d),
                    prods[3].eq(t11 * fu_d),
                    top.eq(prods[0] + prods[1]),
                    bot.eq(prods[2] + prods[3]),
                    vert[0].eq(top * gv_d),
                    vert[1].eq(bot * fv_d),
                    out.eq((vert[0] + vert[1] + (1 << (2 * f - 1))) >> (2 * f)),
                ]
            m.d.comb += self.o.payload.as_value()[8 * ch : 8 * ch + 8].eq(out)
        return m
