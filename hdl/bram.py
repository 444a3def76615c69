"""Block RAM with a registered output that maps to ECP5 ``DP16KD`` blocks, no fabric logic.

Yosys's ``synth_ecp5`` maps an Amaranth ``Memory`` with synchronous read ports onto
``DP16KD`` blocks with the output register off (``REGMODE = NOREG``): the data then comes
5.8 ns after the clock on the 25F, and ``memory_libmap`` adds a LUT after each output bit
to emulate read-first behaviour (even with ``no_rw_check``), so block RAM -> fabric
register paths take 8-9 ns. :class:`BlockRAM` instantiates the ``DP16KD`` blocks itself
when it is elaborated for ECP5 synthesis, in the 512 x 36 pseudo-dual-port mode with the
output register on, and is plain Amaranth everywhere else (pysim, the compiled engine,
``akcel export``) with the same read latency and enable semantics.

Primitive facts used here (Yosys ``share/lattice/cells_bb_ecp5.v`` declares the ports and
parameters; ``share/lattice/brams_map_16kd.v`` is how Yosys itself wires the 36-bit
pseudo-dual-port mode ``$__PDPW16KD_``; nextpnr ``ecp5/arch.cc`` times it; Lattice TN1264
"ECP5 and ECP5-5G Memory Usage Guide"):

- ``DATA_WIDTH_A = DATA_WIDTH_B = 36``: port A writes, port B reads one 36-bit word of
  512. Write word = ``{DIB0..17, DIA0..17}`` (bits 0..17 on ``DIA``), read word =
  ``{DOB0..17, DOA0..17}``; write address ``ADA5..ADA13``, ``ADA0..ADA3`` the enables of
  the four 9-bit bytes (bits 0-8, 9-17, 18-26, 27-35); read address ``ADB5..ADB13``.
  A write happens on a ``CLKA`` edge with ``CEA`` and ``WEA`` high, per byte enabled.
- ``REGMODE_A = REGMODE_B = "OUTREG"``: the read is registered twice: on a ``CLKB`` edge
  with ``CEB`` high the addressed word is read into the block's read latch; on a ``CLKB``
  edge with ``OCEB`` high the output register loads the latch. (A Lattice-generated 36-bit
  ``PDPW16KD`` sets both ``REGMODE_A`` and ``REGMODE_B``: in this mode half of the read
  word leaves on the ``DOA`` pins, and nextpnr times ``DOA`` with ``REGMODE_A``'s entry
  and ``DOB`` with ``REGMODE_B``'s.) In PDP mode every read signal (``CEB``, ``OCEB``,
  ``ADB5..13``, the outputs) belongs to ``CLKB``; ``OCEA`` is driven like ``OCEB`` so the
  output register's enable does not depend on which of the two the silicon uses.
- Read during write: a read of the word written on the same edge returns an undefined
  value (TN1264 specifies no result for a collision of the two ports); it corrupts only
  that read, not the stored word nor later reads.
- ``RSTA``/``RSTB`` low, chip selects ``CSx0..2`` low with ``CSDECODE = "0b000"``,
  ``INITVAL_*`` left at 0 (the RAM starts all zero, as the plain form does), ``GSR``
  ``"AUTO"`` as Yosys sets it.
"""

from __future__ import annotations

from amaranth.hdl import ClockSignal, Const, Instance, Module, Signal
from amaranth.lib import wiring
from amaranth.lib.memory import Memory
from amaranth.lib.wiring import In, Out

from model.errors import ConfigError

from .dsp import dsp_family

#: words of one DP16KD in its 36-bit pseudo-dual-port mode
DP16KD_DEPTH = 512
#: bits of one DP16KD word in that mode
DP16KD_WIDTH = 36


class BlockRamError(ConfigError):
    """A block RAM shape that :class:`BlockRAM` cannot map."""


def _check_int(name, value, lo, hi, extra=""):
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise BlockRamError(f"BlockRAM: {name}={value!r} must be an integer in {lo}..{hi}{extra}")


class BlockRAM(wiring.Component):
    """Simple dual-port RAM: one write port with lane enables, ``read_ports`` read ports of
    latency 2 (read register and output register, both on the port's ``en``).

    Parameters
    ----------
    ``width``: bits per word, 1..1024. ``depth``: words, 1..512 (one DP16KD column in its
    512 x 36 mode; deeper memories are not mapped by this class). ``granularity``: bits per
    write lane, a divisor of ``width`` (default ``width``: one enable). ``read_ports``:
    1..8; each read port has its own copy of the data (``DP16KD`` blocks are two-port: one
    port writes, one reads). ``domain``: the clock domain.

    Ports
    -----
    ``w_addr``: ``In(range(depth))`` as unsigned, ``w_data``: ``In(width)``, ``w_en``:
    ``In(width // granularity)``: on a clock edge, lane ``k`` (bits ``k*granularity ..``)
    of word ``w_addr`` is written with ``w_data``'s lane ``k`` when ``w_en[k]`` is high.

    ``read[k].addr``: ``In(range(depth))``, ``read[k].en``: ``In(1, init=1)``,
    ``read[k].data``: ``Out(width)``. Latency 2 enabled clocks, one read per clock: on an
    edge with ``en`` high the port reads word ``addr`` into its read register and its
    output register loads the read register's previous value; with ``en`` low both hold.
    So ``data`` after the m-th enabled edge is the word the (m-1)-th enabled edge read,
    exactly like a synchronous read port followed by one register on the same enable.
    A read sees every write of an earlier edge. Read during write: a read of word ``a`` on
    the edge that writes word ``a`` (any lane) returns an undefined value in the ECP5 form
    and the word's old value in the plain form; only that read is affected. Users must not
    use such reads (the texture unit never uses one: see docs/arch/tmu.md). Addresses
    ``>= depth`` are not allowed. The RAM and both registers start at 0.

    Elaboration: with an ECP5 platform (:func:`hdl.dsp.dsp_family` is ``"ecp5"``, e.g.
    :class:`hdl.dsp.ECP5Synthesis`), ``read_ports * lanes * ceil(granularity / 36)``
    ``DP16KD`` instances (:attr:`blocks`) and no other cells: each write lane occupies
    ``ceil(granularity / 36)`` blocks of its own (lanes are not packed into one block, so
    a lane's enable is the block's four byte enables together), unused data bits tie to 0.
    Otherwise (pysim, the compiled engine, ``akcel export``, any other platform) an
    Amaranth ``Memory`` with ``read_ports`` synchronous, non-transparent read ports and a
    register after each.
    """

    LATENCY = 2

    def __init__(
        self,
        *,
        width: int,
        depth: int,
        granularity: int | None = None,
        read_ports: int = 1,
        domain: str = "sync",
    ):
        try:
            _check_int("width", width, 1, 1024)
            _check_int(
                "depth",
                depth,
                1,
                DP16KD_DEPTH,
                f" (one DP16KD column in its {DP16KD_DEPTH} x {DP16KD_WIDTH} mode)",
            )
            if granularity is None:
                granularity = width
            _check_int("granularity", granularity, 1, width)
            if width % granularity:
                raise BlockRamError(
                    f"BlockRAM: granularity={granularity} must divide width={width}"
                )
            _check_int("read_ports", read_ports, 1, 8)
            if not isinstance(domain, str) or not domain:
                raise BlockRamError(f"BlockRAM: domain={domain!r} must be a clock domain name")
        except BlockRamError:
            self._MustUse__silence = True  # a rejected block is not an unused one
            raise
        self.width, self.depth, self.granularity = width, depth, granularity
        self.lanes = width // granularity
        self.read_ports, self.domain = read_ports, domain
        self.addr_bits = max(1, (depth - 1).bit_length())
        #: DP16KD blocks per lane and in all (ECP5 form)
        self.blocks_per_lane = -(-granularity // DP16KD_WIDTH)
        self.blocks = read_ports * self.lanes * self.blocks_per_lane
        read_sig = wiring.Signature(
            {"addr": In(self.addr_bits), "en": In(1, init=1), "data": Out(width)}
        )
        super().__init__(
            {
                "w_addr": In(self.addr_bits),
                "w_data": In(width),
                "w_en": In(self.lanes),
                "read": Out(read_sig).array(read_ports),
            }
        )

    def elaborate(self, platform):
        m = Module()
        if dsp_family(platform) == "ecp5":
            self._elaborate_ecp5(m)
            return m
        m.submodules.mem = mem = Memory(shape=self.width, depth=self.depth, init=[])
        wp = mem.write_port(granularity=self.granularity)
        m.d.comb += [wp.addr.eq(self.w_addr), wp.data.eq(self.w_data), wp.en.eq(self.w_en)]
        for k, port in enumerate(self.read):
            rp = mem.read_port(domain=self.domain)  # non-transparent: old data on a collision
            out = Signal(self.width, name=f"out{k}", reset_less=True)
            m.d.comb += [rp.addr.eq(port.addr), rp.en.eq(port.en), port.data.eq(out)]
            with m.If(port.en):
                m.d[self.domain] += out.eq(rp.data)
        return m

    def _elaborate_ecp5(self, m: Module):
        clk = ClockSignal(self.domain)
        g = self.granularity
        zero = Const(0, 1)
        # the write data of each block, shared by every read port's copy
        di = {}
        for lane in range(self.lanes):
            for b in range(self.blocks_per_lane):
                lo = lane * g + b * DP16KD_WIDTH
                hi = min(lo + DP16KD_WIDTH, (lane + 1) * g)
                di[lane, b] = Signal(DP16KD_WIDTH, name=f"di_l{lane}_b{b}")
                m.d.comb += di[lane, b].eq(self.w_data[lo:hi])  # unused bits 0
        for k, port in enumerate(self.read):
            for lane in range(self.lanes):
                for b in range(self.blocks_per_lane):
                    lo = lane * g + b * DP16KD_WIDTH
                    hi = min(lo + DP16KD_WIDTH, (lane + 1) * g)
                    n = hi - lo
                    do = Signal(DP16KD_WIDTH, name=f"do_r{k}_l{lane}_b{b}")
                    m.d.comb += port.data[lo:hi].eq(do[:n])
                    wen = self.w_en[lane]
                    ports = {
                        "i_CLKA": clk,
                        "i_CLKB": clk,
                        "i_CEA": wen,
                        "i_WEA": Const(1, 1),
                        "i_OCEA": port.en,
                        "i_RSTA": zero,
                        "i_CEB": port.en,
                        "i_WEB": zero,
                        "i_OCEB": port.en,
                        "i_RSTB": zero,
                    }
                    for c in range(3):
                        ports[f"i_CSA{c}"] = zero
                        ports[f"i_CSB{c}"] = zero
                    # byte enables: the bytes that hold lane bits, all on the lane's enable
                    for byte in range(4):
                        ports[f"i_ADA{byte}"] = wen if 9 * byte < n else zero
                    ports["i_ADA4"] = zero
                    for bit in range(5):
                        ports[f"i_ADB{bit}"] = zero
                    for bit in range(9):
                        a = bit < self.addr_bits
                        ports[f"i_ADA{5 + bit}"] = self.w_addr[bit] if a else zero
                        ports[f"i_ADB{5 + bit}"] = port.addr[bit] if a else zero
                    for bit in range(18):
                        ports[f"i_DIA{bit}"] = di[lane, b][bit]
                        ports[f"i_DIB{bit}"] = di[lane, b][18 + bit]
                        ports[f"o_DOA{bit}"] = do[bit]
                        ports[f"o_DOB{bit}"] = do[18 + bit]
                    params = {
                        "p_DATA_WIDTH_A": DP16KD_WIDTH,
                        "p_DATA_WIDTH_B": DP16KD_WIDTH,
                        "p_REGMODE_A": "OUTREG",
                        "p_REGMODE_B": "OUTREG",
                        "p_RESETMODE": "SYNC",
                        "p_ASYNC_RESET_RELEASE": "SYNC",
                        "p_CSDECODE_A": "0b000",
                        "p_CSDECODE_B": "0b000",
                        "p_WRITEMODE_A": "NORMAL",
                        "p_WRITEMODE_B": "NORMAL",
                        "p_GSR": "AUTO",
                    }
                    m.submodules[f"dp16kd_r{k}_l{lane}_b{b}"] = Instance(
                        "DP16KD", **params, **ports
                    )
