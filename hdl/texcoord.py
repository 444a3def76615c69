"""The texture-coordinate unit: perspective divide and per-pixel mip level of detail.

Bit-exact integer model: :mod:`model.texcoord_int` (formats, tables and the arithmetic of
every stage are documented there; this file mirrors it one register at a time).
"""

from __future__ import annotations

from amaranth.hdl import Cat, Const, Module, Mux, Signal, signed, unsigned
from amaranth.lib import data, stream, wiring
from amaranth.lib.memory import Memory
from amaranth.lib.wiring import In, Out

from model import texcoord_int as ti

from .dsp import multiply
from .pipe import CreditQueue, FreeRunningPipe, delay

#: one TMU's per-draw LOD registers (see :class:`model.texcoord_int.TmuLodConfig`)
TmuCfgLayout = data.StructLayout({"lw": 4, "lh": 4, "max_level": 4, "mip": 1})
#: a level of detail: ``level`` + ``frac``/256
LodLayout = data.StructLayout({"level": 4, "frac": 8})


def cfg_layout(n_tmus: int = 2) -> data.ArrayLayout:
    """The cfg port: ``n_tmus`` x :data:`TmuCfgLayout` (TMU 0 at the LSBs; the raw value
    is :func:`model.texcoord_int.pack_cfg`)."""
    return data.ArrayLayout(TmuCfgLayout, ti.check_n_tmus(n_tmus))


def input_layout(tag_width: int = 0) -> data.StructLayout:
    """``q`` signed 2.38, ``uq``, ``vq`` signed 8.32, ``nux``, ``nvx``, ``nuy``, ``nvy``
    signed 4.44, optional ``tag``."""
    fields = {
        "q": signed(ti.Q_FMT.width),
        "uq": signed(ti.UQ_FMT.width),
        "vq": signed(ti.UQ_FMT.width),
        "nux": signed(ti.DERIV_FMT.width),
        "nvx": signed(ti.DERIV_FMT.width),
        "nuy": signed(ti.DERIV_FMT.width),
        "nvy": signed(ti.DERIV_FMT.width),
    }
    if tag_width:
        fields["tag"] = unsigned(tag_width)
    return data.StructLayout(fields)


def output_layout(n_tmus: int = 2, tag_width: int = 0) -> data.StructLayout:
    """``u``, ``v`` signed 8.24 (shared by the TMUs), ``lod``: ``n_tmus`` x
    :data:`LodLayout`, optional ``tag``."""
    fields = {
        "u": signed(ti.UV_FMT.width),
        "v": signed(ti.UV_FMT.width),
        "lod": data.ArrayLayout(LodLayout, ti.check_n_tmus(n_tmus)),
    }
    if tag_width:
        fields["tag"] = unsigned(tag_width)
    return data.StructLayout(fields)


def _leading_zeros(m: Module, bits, name: str):
    """Leading-zero count of ``bits`` (MSB = the last bit) as a log-depth mux tree; the
    count of an all-zero value is its width. Every node is a signal, so the simulator and
    the netlist share the sub-trees."""
    n = len(bits)
    if n == 1:
        return ~bits[0], ~bits[0]
    half = 1 << ((n - 1).bit_length() - 1)  # the upper part is a power of two >= n/2
    lo, hi = bits[: n - half], bits[n - half :]
    z_hi, c_hi = _leading_zeros(m, hi, name + "h")
    z_lo, c_lo = _leading_zeros(m, lo, name + "l")
    zero, count = Signal(name=f"{name}_z"), Signal(n.bit_length(), name=f"{name}_n")
    # half + c_lo without an adder: c_lo < half unless the lower part is all zero
    lower = Mux(z_lo, n, Const(half, n.bit_length()) | c_lo)
    m.d.comb += [zero.eq(z_hi & z_lo), count.eq(Mux(z_hi, lower, c_hi))]
    return zero, count


class TexCoordUnit(wiring.Component):
    """Perspective divide ``u = uq/q``, ``v = vq/q`` and, per TMU, the mip LOD
    ``log2(rho) = 0.5*log2(max(rho_x**2, rho_y**2)) - 2*log2(q)``.

    Ports
    -----
    ``i``: ``In(stream.Signature(input_layout(tag_width)))``: ``q`` signed 2.38 (> 0;
    q <= 0 gives u = v = 0, lod 0), ``uq``, ``vq`` signed 8.32, ``nux``, ``nvx``, ``nuy``,
    ``nvy`` signed 4.44 (du/dx * q**2, ...), ``tag`` passed through.

    ``o``: ``Out(stream.Signature(output_layout(n_tmus, tag_width)))``: ``u``, ``v``
    signed 8.24 (saturated to the format when uq/q leaves it), ``lod[k]``: ``level``
    unsigned 4, ``frac`` unsigned 8 (clamped to ``[0, max_level]``; 0 when ``mip`` is 0
    or all derivatives are zero), ``tag``.

    ``cfg``: ``In(cfg_layout(n_tmus))``, per TMU ``lw``, ``lh`` (log2 of the level-0
    width / height, 0..10), ``max_level`` (0..max(lw, lh)), ``mip`` (1: compute the LOD).
    Held constant while fragments flow (changed only between draws when the unit is
    empty); the values are checked by :func:`model.texcoord_int.check_cfg`.

    ``busy_cycles``, ``stall_cycles``, ``idle_cycles`` (``Out(32)``): clocks with items
    inside and moving, with ``o.valid`` high and ``o.ready`` low, with no item inside.

    Latency 14 clocks, throughput one fragment per clock: 11 stages that run on every clock
    without a clock enable (:class:`hdl.pipe.FreeRunningPipe`; ``i.ready`` is the credit
    flag of the 16-entry block RAM output queue, :class:`hdl.pipe.CreditQueue`, whose 3
    clocks follow stage 11). Stages: 1 leading-zero counts (q, the redundant sign bits of uq /
    vq, the four derivative magnitudes); 2 normalizing shifts (q's mantissa, the
    ``(uq << s) >> 8`` windows, 12-bit derivative mantissas); 3 the coefficient ROM
    (512 x 77 bits) and log2(m) ROM (1024 x 12) reads from stage 2's registers, the
    operand registers of ``d**2`` and the four mantissa squares, per-TMU exponents; 4 the
    ROM outputs registered (a block RAM's clock-to-output delay leaves no time for logic),
    the squares; 5 the reciprocal's multiplier operands (fed from the ROM output
    registers), the q LOD term, per pair the larger square and the shift amount; 6 the
    reciprocal's four products, the per-pair alignment shifts; 7 reciprocal partial sums,
    per-pair sums normalized to (key, index); 8 the reciprocal, clamped into the operand
    registers of the ``U*r`` multipliers, per-TMU max of the pairs and its log2 ROM
    (256 x 12) read; 9 the four partial products of ``U*r`` per coordinate, the log2 ROM
    output registered; 10 the middle products summed, the LOD sum; 11 the final add with
    rounding and saturation, the LOD rounding and clamp. 17 multipliers, each an
    :class:`hdl.dsp.Multiplier` (operands of at most 18 bits): under ECP5 synthesis one
    MULT18X18D with its operand and product registers inside the DSP block.
    """

    #: pipeline stages (the arithmetic; the output queue adds CreditQueue.LATENCY)
    STAGES = 11
    #: clocks from a fragment accepted on ``i`` to its result offered on ``o``
    LATENCY = STAGES + CreditQueue.LATENCY

    def __init__(self, n_tmus: int = 2, tag_width: int = 0):
        try:
            ti.check_n_tmus(n_tmus)
            if not isinstance(tag_width, int) or isinstance(tag_width, bool) or tag_width < 0:
                raise ti.TexCoordConfigError(f"TexCoordUnit: tag_width={tag_width!r} must be >= 0")
        except ti.TexCoordConfigError:
            self._MustUse__silence = True  # a rejected block is not an unused one
            raise
        self.n_tmus = n_tmus
        self.tag_width = tag_width
        super().__init__(
            {
                "cfg": In(cfg_layout(n_tmus)),
                "i": In(stream.Signature(input_layout(tag_width))),
                "o": Out(stream.Signature(output_layout(n_tmus, tag_width))),
                "busy_cycles": Out(32),
                "stall_cycles": Out(32),
                "idle_cycles": Out(32),
            }
        )

    def elaborate(self, platform):
        m = Module()
        ctl = FreeRunningPipe(m, self.i, self.o, depth=self.STAGES, name="texcoord")
        p = self.i.payload

        class _Load:
            """``load += stmts``: registers that advance with the pipeline enable."""

            def __iadd__(self, stmts):
                with m.If(ctl.en):
                    m.d.sync += stmts
                return self

        load = _Load()
        names = ("nux", "nvx", "nuy", "nvy")

        def reg(shape, name):
            return Signal(shape, name=name)

        # ---- ROMs (synchronous reads that advance with the pipeline)
        c0_t, a1_t, c2_t = ti.recip_tables()
        recip_words = [
            int(c0) | int(a1) << 34 | int(c2) << 60 for c0, a1, c2 in zip(c0_t, a1_t, c2_t)
        ]
        m.submodules.recip_rom = recip_rom = Memory(
            shape=unsigned(77), depth=len(recip_words), init=recip_words
        )
        m.submodules.log_q_rom = log_q_rom = Memory(
            shape=unsigned(ti.LOG_FRAC), depth=1 << ti.LOG_Q_BITS, init=ti.log_q_table().tolist()
        )
        recip_rd = recip_rom.read_port(domain="sync")
        log_q_rd = log_q_rom.read_port(domain="sync")
        m.d.comb += [recip_rd.en.eq(ctl.en), log_q_rd.en.eq(ctl.en)]

        # ---- stage 1: leading-zero counts
        s1_q = reg(39, "s1_q")
        s1_s = reg(6, "s1_s")
        s1_ok = reg(1, "s1_ok")
        s1_c = {c: reg(signed(40), f"s1_{c}q") for c in "uv"}
        s1_rs = {c: reg(6, f"s1_rs_{c}") for c in "uv"}
        s1_a = {n: reg(47, f"s1_a_{n}") for n in names}
        s1_z = {n: reg(6, f"s1_z_{n}") for n in names}
        load += [
            s1_q.eq(p.q[:39]),
            s1_s.eq(_leading_zeros(m, p.q[:39], "lz_q")[1]),
            s1_ok.eq(~p.q[39] & (p.q[:39] != 0)),
        ]
        for c in "uv":
            x = p[f"{c}q"]
            # leading copies of the sign bit become leading zeros
            unsigned_x = Signal(39, name=f"{c}q_nosign")
            m.d.comb += unsigned_x.eq(x[:39] ^ x[39].replicate(39))
            load += [
                s1_c[c].eq(x),
                s1_rs[c].eq(_leading_zeros(m, unsigned_x, f"lz_{c}q")[1]),
            ]
        for n in names:
            mag = Signal(47, name=f"{n}_mag")  # ones' complement magnitude
            m.d.comb += mag.eq(p[n][:47] ^ p[n][47].replicate(47))
            load += [s1_a[n].eq(mag), s1_z[n].eq(_leading_zeros(m, mag, f"lz_{n}")[1])]

        # ---- stage 2: normalizing shifts
        s2_mfrac = reg(38, "s2_mfrac")
        s2_s = reg(6, "s2_s")
        s2_ut = {c: reg(signed(33), f"s2_{c}t") for c in "uv"}
        s2_ovf = {c: reg(1, f"s2_ovf_{c}") for c in "uv"}
        s2_neg = {c: reg(1, f"s2_neg_{c}") for c in "uv"}
        s2_mant = {n: reg(ti.MANT_BITS, f"s2_mant_{n}") for n in names}
        s2_p = {n: reg(6, f"s2_p_{n}") for n in names}
        s2_zero = {n: reg(1, f"s2_zero_{n}") for n in names}
        normalized = Signal(39, name="q_normalized")  # leading one at bit 38
        m.d.comb += normalized.eq((s1_q << s1_s)[:39])
        load += [s2_mfrac.eq(normalized[:38]), s2_s.eq(s1_s)]
        for c in "uv":
            load += [
                # U = (uq << s) >> 8, signed 9.24 (U = u*m needs a bit more than u)
                s2_ut[c].eq((s1_c[c] << s1_s)[8:41]),
                s2_ovf[c].eq(s1_s > s1_rs[c] + 1),
                s2_neg[c].eq(s1_c[c][39]),
            ]
        for n in names:
            load += [
                s2_mant[n].eq((s1_a[n] << s1_z[n])[47 - ti.MANT_BITS : 47]),
                s2_p[n].eq(46 - s1_z[n]),
                s2_zero[n].eq(s1_z[n] == 47),
            ]
        s2_ok = delay(m, ctl, s1_ok, 1, "ok1")

        # ---- stage 3: ROM reads, the operand registers of d**2 and of the mantissa squares
        # (inside their DSPs), per-TMU exponents
        m.d.comb += [
            # the ROMs read here, addressed from registers (the normalizing shifter in front
            # of the block RAM's address setup was a critical path)
            recip_rd.addr.eq(s2_mfrac[38 - ti.RECIP_SEG_BITS : 38]),
            log_q_rd.addr.eq(s2_mfrac[38 - ti.LOG_Q_BITS : 38]),
        ]
        s3_dh = reg(17, "s3_dh")
        s3_dl = reg(8, "s3_dl")
        pairs = (("nux", "nvx"), ("nuy", "nvy"))
        tmus = range(self.n_tmus)
        s3_g = {}  # (tmu, name) -> exponent + log2 size
        s3_diff = {}  # (tmu, pair) -> (g_a - g_b, g_b - g_a)
        dh = s2_mfrac[12:29]
        load += [s3_dh.eq(dh), s3_dl.eq(s2_mfrac[4:12])]
        # registered DSP multipliers (hdl/dsp.py): operands registered at stage 3, products
        # at stage 4
        s4_dsq = multiply(m, dh, dh, en=ctl.en, name="mul_dsq")
        s4_sq = {
            n: multiply(m, s2_mant[n], s2_mant[n], en=ctl.en, name=f"mul_sq_{n}") for n in names
        }
        for t in tmus:
            cfg = self.cfg[t]
            for k, (na, nb) in enumerate(pairs):
                ga, gb = reg(7, f"s3_g_{na}_{t}"), reg(7, f"s3_g_{nb}_{t}")
                dab, dba = reg(signed(8), f"s3_d{k}_{t}"), reg(signed(8), f"s3_nd{k}_{t}")
                load += [ga.eq(s2_p[na] + cfg.lw), gb.eq(s2_p[nb] + cfg.lh)]
                dp = s2_p[na] - s2_p[nb]
                dl = cfg.lw - cfg.lh
                load += [dab.eq(dp + dl), dba.eq(-dp - dl)]
                s3_g[t, na], s3_g[t, nb] = ga, gb
                s3_diff[t, k] = (dab, dba)
        s3_s = delay(m, ctl, s2_s, 1, "s2")
        # the LOD terms wait a clock for the squares
        s4_zero = {n: delay(m, ctl, s2_zero[n], 2, f"zero2_{n}") for n in names}
        s4_g = {key: delay(m, ctl, g, 1, f"g4_{key[1]}_{key[0]}") for key, g in s3_g.items()}
        s4_diff = {
            key: tuple(delay(m, ctl, d, 1, f"d4_{key[1]}_{key[0]}_{j}") for j, d in enumerate(ab))
            for key, ab in s3_diff.items()
        }

        # ---- stage 4: the coefficient and log2(m) ROM outputs registered (a block RAM's
        # clock-to-output delay leaves no room for logic behind it); the squares' products
        s4_rom_c0, s4_rom_a1 = reg(34, "s4_rom_c0"), reg(26, "s4_rom_a1")
        s4_rom_c2, s4_tq = reg(17, "s4_rom_c2"), reg(ti.LOG_FRAC, "s4_tq")
        load += [
            s4_rom_c0.eq(recip_rd.data[:34]),
            s4_rom_a1.eq(recip_rd.data[34:60]),
            s4_rom_c2.eq(recip_rd.data[60:77]),
            s4_tq.eq(log_q_rd.data),
        ]
        s4_s = delay(m, ctl, s3_s, 1, "s3")

        # ---- stage 5: the reciprocal's multiplier operands, registered inside their DSPs
        # (the coefficient block RAM's output registers feed them directly); q's LOD term;
        # per pair the larger square, the smaller one and its shift amount
        s4_dh = delay(m, ctl, s3_dh, 1, "dh")
        s4_dl = delay(m, ctl, s3_dl, 1, "dl")
        # a1's bits 17..25 * d_hi, bits 0..16 * d_hi, bits 15..25 * d_lo; c2 * (d**2)'s top
        s6_p1 = multiply(m, s4_rom_a1[17:26], s4_dh, en=ctl.en, name="mul_p1")
        s6_p2 = multiply(m, s4_rom_a1[:17], s4_dh, en=ctl.en, name="mul_p2")
        s6_p3 = multiply(m, s4_rom_a1[15:26], s4_dl, en=ctl.en, name="mul_p3")
        s6_p4 = multiply(m, s4_rom_c2, s4_dsq[17:34], en=ctl.en, name="mul_p4")
        s5_qy = reg(signed(22), "s5_qy")
        load += [
            s5_qy.eq(
                (s4_s << (ti.LOG_FRAC + 2))
                - (s4_tq << 2)
                - (ti.LOD_KEY_BIAS << ti.LOG_FRAC)
                + (1 << (ti.LOD_SHIFT - 1))
            ),
        ]
        s5_pair = {}  # (tmu, pair) -> (big, small, shift, out of range, g_big, zero)
        for t in tmus:
            for k, (na, nb) in enumerate(pairs):
                dab, dba = s4_diff[t, k]
                za, zb = s4_zero[na], s4_zero[nb]
                a_big = ~za & (zb | ~dab[7])
                absd = Mux(dab[7], dba, dab)[:7]
                big = reg(2 * ti.MANT_BITS, f"s5_big{k}_{t}")
                small = reg(2 * ti.MANT_BITS, f"s5_small{k}_{t}")
                sh_by = reg(4, f"s5_shift{k}_{t}")  # the smaller square moves right 2*sh_by
                far = reg(1, f"s5_far{k}_{t}")  # ... or out of range entirely
                gbig = reg(7, f"s5_g{k}_{t}")
                zp = reg(1, f"s5_z{k}_{t}")
                load += [
                    big.eq(Mux(a_big, s4_sq[na], s4_sq[nb])),
                    small.eq(Mux(a_big, s4_sq[nb], s4_sq[na])),
                    sh_by.eq(absd[:4]),
                    far.eq(absd >= ti.MANT_BITS),
                    gbig.eq(Mux(a_big, s4_g[t, na], s4_g[t, nb])),
                    zp.eq(za & zb),
                ]
                s5_pair[t, k] = (big, small, sh_by, far, gbig, zp)

        # ---- stage 6: the reciprocal's products (out of the DSPs); per pair the alignment
        # shift
        s6_c0 = delay(m, ctl, s4_rom_c0, 2, "c0")
        s6_pair = {}  # (tmu, pair) -> (big, small_shifted, g_big, zero)
        for t in tmus:
            for k in range(2):
                big, small, sh_by, far, gbig, zp = s5_pair[t, k]
                sh = reg(2 * ti.MANT_BITS, f"s6_sh{k}_{t}")
                load += sh.eq(Mux(far, 0, small >> Cat(Const(0, 1), sh_by)))
                s6_pair[t, k] = (
                    delay(m, ctl, big, 1, f"big6_{k}_{t}"),
                    sh,
                    delay(m, ctl, gbig, 1, f"g6_{k}_{t}"),
                    delay(m, ctl, zp, 1, f"z6_{k}_{t}"),
                )

        # ---- stage 7 (LOD): pair sums normalized to (key, index)
        s7_pair = {}  # (tmu, pair) -> (key, idx, zero)
        for t in tmus:
            for k in range(2):
                big, sh, gbig, zp = s6_pair[t, k]
                total = Signal(2 * ti.MANT_BITS + 1, name=f"s6_total{k}_{t}")
                m.d.comb += total.eq(big + sh)
                nb = ti.LOG_RHO_BITS
                top = 2 * ti.MANT_BITS  # bit 24: k = 2, bit 23: k = 1
                kk = Mux(total[top], 2, Mux(total[top - 1], 1, 0))
                idx = Mux(
                    total[top],
                    total[top - nb : top],
                    Mux(
                        total[top - 1],
                        total[top - 1 - nb : top - 1],
                        total[top - 2 - nb : top - 2],
                    ),
                )
                key, ix, z = (
                    reg(8, f"s7_key{k}_{t}"),
                    reg(nb, f"s7_idx{k}_{t}"),
                    reg(1, f"s7_z{k}_{t}"),
                )
                load += [key.eq((gbig << 1) + kk), ix.eq(idx), z.eq(zp)]
                s7_pair[t, k] = (key, ix, z)

        # ---- stage 7: reciprocal partial sums; stage 8 (LOD): per TMU the larger footprint,
        # log2 ROM read
        s7_sa = reg(signed(36), "s7_sa")
        s7_sb = reg(27, "s7_sb")
        load += [
            s7_sa.eq(s6_c0 + (s6_p4 >> 17) - (s6_p3 >> 10)),
            s7_sb.eq(s6_p1 + (s6_p2 >> 17)),
        ]
        s8_lod = {}  # tmu -> (key, zero, log2 ROM data)
        for t in tmus:
            rom = Memory(
                shape=unsigned(ti.LOG_FRAC),
                depth=1 << ti.LOG_RHO_BITS,
                init=ti.log_rho_table().tolist(),
            )
            m.submodules[f"log_rho_rom{t}"] = rom
            rd = rom.read_port(domain="sync")
            (kx, ix, zx), (ky, iy, zy) = s7_pair[t, 0], s7_pair[t, 1]
            sel_x = ~zx & (zy | (Cat(ix, kx) >= Cat(iy, ky)))
            key, z = reg(8, f"s8_key_{t}"), reg(1, f"s8_z_{t}")
            m.d.comb += [rd.en.eq(ctl.en), rd.addr.eq(Mux(sel_x, ix, iy))]
            load += [key.eq(Mux(sel_x, kx, ky)), z.eq(zx & zy)]
            s8_lod[t] = (key, z, rd.data)

        # ---- stage 8: the reciprocal, clamped straight into the U*r multipliers' operand
        # registers (inside their DSPs: each multiplier has its own copy of U and r);
        # stage 9: the U*r partial products
        r = Signal(signed(37), name="s7_r")
        m.d.comb += r.eq(s7_sa - s7_sb)
        # clamp to [0, 2**34 - 1] from the top bits alone (no comparator behind the adder)
        r_high = ~r[36] & (r[34] | r[35])
        r_clamped = Signal(34, name="s7_r_clamped")
        m.d.comb += r_clamped.eq(Mux(r[36], 0, Mux(r_high, (1 << 34) - 1, r[:34])))
        s7_ut = {c: delay(m, ctl, s2_ut[c], 5, f"{c}t") for c in "uv"}
        s9_prod = {}
        for c in "uv":
            u_hi, u_lo = s7_ut[c][17:33].as_signed(), s7_ut[c][:17]
            r_hi, r_lo = r_clamped[17:34], r_clamped[:17]
            s9_prod[c] = (
                multiply(m, u_hi, r_hi, en=ctl.en, name=f"mul_{c}_a"),
                multiply(m, u_hi, r_lo, en=ctl.en, name=f"mul_{c}_b1"),
                multiply(m, u_lo, r_hi, en=ctl.en, name=f"mul_{c}_b2"),
                multiply(m, u_lo, r_lo, en=ctl.en, name=f"mul_{c}_c"),
            )

        # ---- LOD: stage 9 the log2 ROM output registered, stage 10 the sum, stage 11
        # rounding shift and clamp
        s9_lod = {}
        for t in tmus:
            key, z, tlog = s8_lod[t]
            s9_t = reg(ti.LOG_FRAC, f"s9_log_{t}")
            load += s9_t.eq(tlog)
            s9_lod[t] = (delay(m, ctl, key, 1, f"key9_{t}"), delay(m, ctl, z, 1, f"z9_{t}"), s9_t)
        s9_qy = delay(m, ctl, s5_qy, 4, "qy")
        s10_ok = delay(m, ctl, s2_ok, 8, "ok10")
        s11_lod = {}
        for t in tmus:
            key, z, tlog = s9_lod[t]
            cfg = self.cfg[t]
            y = reg(signed(23), f"s10_y_{t}")
            load += y.eq(s9_qy + Cat(tlog, key))
            z10 = delay(m, ctl, z, 1, f"z10_{t}")
            l10 = y >> ti.LOD_SHIFT
            top = Cat(Const(0, 8), cfg.max_level)
            clamped = Mux(l10 < 0, 0, Mux(l10 > top, top, l10[:12]))
            lod = reg(12, f"s11_lod_{t}")
            load += lod.eq(Mux(z10 | ~s10_ok | ~cfg.mip, 0, clamped))
            s11_lod[t] = lod

        # ---- u, v: stage 10 middle partial products summed; stage 11 rounding, saturation
        out_uv = {}
        for c in "uv":
            a, b1, b2, cc = s9_prod[c]
            s10_a, s10_mid = reg(signed(34), f"s10_a_{c}"), reg(signed(37), f"s10_mid_{c}")
            load += [s10_a.eq(a), s10_mid.eq(b1 + b2 + (cc >> 17))]
            s10_ovf = delay(m, ctl, s2_ovf[c], 8, f"ovf_{c}")
            s10_neg = delay(m, ctl, s2_neg[c], 8, f"neg_{c}")
            total = Signal(signed(52), name=f"s10_total_{c}")
            # (a << 17) + 2**16 is a concatenation: the rounding half costs no adder
            m.d.comb += total.eq(Cat(Const(1 << 16, 17), s10_a).as_signed() + s10_mid)
            out = reg(signed(32), f"s11_{c}")
            # |u| < 256: clamp to signed 8.24 when bits 32 and 31 differ (no comparator)
            u9 = total[17:50]
            lo, hi = ti.UV_FMT.min_int, ti.UV_FMT.max_int
            clamp = Mux(u9[32], lo, hi)
            sat = Mux(s10_ovf, Mux(s10_neg, lo, hi), Mux(u9[32] ^ u9[31], clamp, u9[:32]))
            load += out.eq(Mux(~s10_ok, 0, sat))
            out_uv[c] = out

        o = ctl.result
        m.d.comb += [o.u.eq(out_uv["u"]), o.v.eq(out_uv["v"])]
        for t in tmus:
            lod = s11_lod[t]
            m.d.comb += [o.lod[t].level.eq(lod[8:12]), o.lod[t].frac.eq(lod[:8])]
        if self.tag_width:
            m.d.comb += o.tag.eq(delay(m, ctl, p.tag, self.STAGES, "tag"))

        # ---- counters
        occupied = ctl.queue.busy
        stalled = self.o.valid & ~self.o.ready
        with m.If(occupied & ~stalled):
            m.d.sync += self.busy_cycles.eq(self.busy_cycles + 1)
        with m.If(stalled):
            m.d.sync += self.stall_cycles.eq(self.stall_cycles + 1)
        with m.If(~occupied):
            m.d.sync += self.idle_cycles.eq(self.idle_cycles + 1)
        return m
