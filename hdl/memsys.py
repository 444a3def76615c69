"""The memory system: several clients' memory ports joined onto one external memory port.

Every block that touches external memory (the pixel engine's depth and colour ports, the
texture fetch, the accumulation blender) has an :class:`hdl.memport.MemPortSignature`
initiator port. :class:`MemoryArbiter` is the memory side of ``n`` such ports and the
initiator of one external port (the board's memory, :class:`sim.board_memory.BoardMemory`
in simulation), as the memory controller of a 2000-era accelerator was.
"""

from __future__ import annotations

from collections.abc import Sequence

from amaranth.hdl import Array, Cat, Module, Mux, Signal
from amaranth.lib import fifo, wiring
from amaranth.lib.wiring import In, Out

from model.errors import ConfigError

from .memport import MemPortSignature
from .pipe import late_count

#: per-client event counters (``Out(32)`` ports named ``<client>_<counter>``, wrap at 2**32)
CLIENT_COUNTERS = ("reads", "writes", "bytes_written", "read_wait_cycles", "write_wait_cycles")

#: entries of each client channel's input slice
SLICE_DEPTH = 2


class _Slice:
    """A two-entry register slice on one client channel (a read or a write request
    stream), inside the arbiter: the client's ``ready`` is a flip-flop (``~full``), the
    arbiter sees a registered head (``valid``, ``payload``). ``pop`` (from the arbiter's
    grant) takes the head; ``push`` is the client's transfer. One item per clock passes
    while the arbiter takes it (the second entry absorbs the clock the ``ready``
    flip-flop lags); nothing is lost, duplicated or reordered.

    Each entry keeps the write-group stamp ``stamp_now`` had when it was accepted (see
    :class:`MemoryArbiter`). ``ok`` (a register) says whether the head may go: a write
    only while its own group is the oldest still held (``stamp == cur``); a read
    (``sticky``) once ``cur`` has reached its stamp (every write accepted before it has
    gone), which it remembers as ``cur`` moves on past it. ``ok`` is loaded for the head
    of the next clock against the oldest group of the next clock (``cur + adv``; ``cur1``
    is ``cur + 1``, ``now_ok`` the incoming stamp's compare), so the grant behind it
    waits on no compare."""

    def __init__(
        self, m: Module, name: str, port, stamp_now, cur, cur1, adv, now_ok, sticky, accept_ok=1
    ):
        shape = port.payload.shape()
        bits = len(stamp_now)
        self.valid = Signal(name=f"{name}_v0")  # head valid
        self.full = Signal(name=f"{name}_v1")  # second entry valid
        self.payload = Signal(shape, name=f"{name}_e0")
        self.ok = Signal(name=f"{name}_ok")
        stamp = Signal(bits, name=f"{name}_s0")
        tail = Signal(shape, name=f"{name}_e1")
        tail_stamp = Signal(bits, name=f"{name}_s1")
        self.pop = Signal(name=f"{name}_pop")
        self.push = Signal(name=f"{name}_push")
        # ``accept_ok``: registers only (a background client's yield), never a grant
        m.d.comb += [
            port.ready.eq(~self.full & accept_ok),
            self.push.eq(port.valid & port.ready),
        ]
        v0, v1, pop, push = self.valid, self.full, self.pop, self.push
        m.d.sync += [
            v0.eq(v1 | push | (v0 & ~pop)),
            v1.eq(~pop & (v1 | (v0 & push))),
        ]

        def at_next(x):  # the stamp ``x`` is the oldest group of the next clock
            return Mux(adv, x == cur1, x == cur)

        if sticky:
            tail_ok = Signal(name=f"{name}_ok1")
            head_stays = self.ok | at_next(stamp)
            tail_next = tail_ok | at_next(tail_stamp)
        else:
            head_stays = at_next(stamp)
            tail_next = at_next(tail_stamp)
        # payload registers load unconditionally where a push would land (a load without
        # a push is simply unused): their enables wait only for ``pop``
        with m.If(pop & v1):
            m.d.sync += [self.payload.eq(tail), stamp.eq(tail_stamp), self.ok.eq(tail_next)]
        with m.Elif(~v0 | pop):
            m.d.sync += [self.payload.eq(port.payload), stamp.eq(stamp_now), self.ok.eq(now_ok)]
        with m.Else():
            m.d.sync += self.ok.eq(head_stays)
        with m.If(~v1):
            m.d.sync += [tail.eq(port.payload), tail_stamp.eq(stamp_now)]
            if sticky:
                m.d.sync += tail_ok.eq(now_ok)
        if sticky:
            with m.Else():
                m.d.sync += tail_ok.eq(tail_next)


class MemoryArbiter(wiring.Component):
    """Round-robin arbiter of ``clients`` memory ports onto one external port.

    Parameters: ``clients`` (client names, 1..8; each becomes a port), ``addr_width``,
    ``data_width`` (every port has the same words), ``max_outstanding`` (reads in flight
    at the external memory, a power of two 2..256), ``background`` (names among
    ``clients`` that yield: see below).

    Ports
    -----
    ``<client>``: ``In(MemPortSignature(addr_width, data_width))``, the memory side of a
    client's port (``read_req {addr}``, ``read_resp {data}``, ``write_req {addr, data,
    mask}``; unsigned word addresses, ``mask`` one bit per byte).

    ``ext``: ``Out(MemPortSignature(addr_width, data_width))``, the external memory.

    ``<client>_reads``, ``<client>_writes``, ``<client>_bytes_written`` (mask bits set),
    ``<client>_read_wait_cycles``, ``<client>_write_wait_cycles`` (clocks the client
    offered a request that was not accepted): ``Out(32)`` counters, each updated one
    clock after its event (final whenever ``idle`` is high). Bytes read are
    ``reads * data_width / 8``. ``idle``: ``Out(1)``, no request held and no read in flight.

    Behaviour: every client channel (its read requests, its write requests) enters a
    two-entry register slice (:data:`SLICE_DEPTH`): the client's ``read_req.ready`` /
    ``write_req.ready`` is a flip-flop (the slice is not full), so no client's state waits
    on the arbitration in the same clock, and the arbitration looks only at the slices'
    registered heads, never at a client's logic. Reads and writes are then arbitrated
    separately, each round-robin (the channel after the last one granted goes first),
    into a one-entry output register per channel that loads when it is empty or its
    request is taken (``ext`` valids are registers). Latency: a request accepted on edge
    ``t`` is in the output register at the earliest on edge ``t + 1`` and offered to
    ``ext`` from the clock after it (two clocks in all; one before the slices).
    Throughput one read and one write per clock in total, and each client channel keeps
    one request a clock while the arbiter serves it. The client of every read sent is
    queued (``max_outstanding`` entries); responses, which the memory returns in request
    order, are routed back to their clients in that order, and ``ext.read_resp.ready`` is
    the addressed client's ``ready``.

    ``background`` clients (the top's accumulation and fill units) yield to the others: a
    background write slice accepts a write only in clocks no other client's write slice
    holds one (registers), and a background read is granted only in clocks no other
    client's read is eligible, so the fragment path keeps the full rate of both channels
    and the background units use the idle slots.

    Ordering: the edges on which any write slice accepts a write are numbered (write
    groups); every request keeps the number of its edge. A write may be granted only
    while its group is the oldest still held, a read only once every write group before
    its edge has left the slices; the read output register loads only when no write is
    held in the write register (or it leaves on this edge). So, across all clients:

    - a read accepted on a later edge than a write to the same word returns that write's
      data (the port contract of :mod:`hdl.memport`);
    - writes reach the memory in acceptance order (writes accepted on one edge, by
      several clients, in any order among themselves);
    - each client's reads, and each client's writes, keep their order;
    - a write may reach the memory before a read of the same word accepted on an earlier
      edge (the read may return the newer data). akcel's clients never depend on it:
      each writes a word it read only after that read's response (the pixel engine's
      and the accumulation unit's read-modify-writes), and the top starts a unit that
      writes a buffer only after the units reading it have their responses (their
      ``busy`` / ``idle``).
    A read and a write accepted on the same edge are unordered.
    """

    def __init__(
        self,
        clients: Sequence[str],
        addr_width: int = 24,
        data_width: int = 32,
        max_outstanding: int = 32,
        background: Sequence[str] = (),
    ):
        clients = tuple(clients)
        background = tuple(background)
        self._MustUse__silence = True  # a refused component is not "created but unused"
        if not 1 <= len(clients) <= 8 or len(set(clients)) != len(clients):
            raise ConfigError(f"memory arbiter: clients {clients!r} must be 1..8 distinct names")
        for c in clients:
            if not c.isidentifier() or c in ("ext", "idle"):
                raise ConfigError(f"memory arbiter: client name {c!r} must be an identifier")
        if not 2 <= max_outstanding <= 256 or max_outstanding & (max_outstanding - 1):
            raise ConfigError(
                f"memory arbiter: max_outstanding={max_outstanding} must be a power of two "
                "in 2..256"
            )
        if not set(background) <= set(clients):
            raise ConfigError(
                f"memory arbiter: background {background!r} must name clients of {clients!r}"
            )
        self._MustUse__silence = False
        self.clients = clients
        self.background = background
        self.addr_width, self.data_width = addr_width, data_width
        self.max_outstanding = max_outstanding
        sig = MemPortSignature(addr_width, data_width)
        ports = {c: In(sig) for c in clients}
        ports["ext"] = Out(sig)
        ports["idle"] = Out(1)
        for c in clients:
            for k in CLIENT_COUNTERS:
                ports[f"{c}_{k}"] = Out(32)
        super().__init__(ports)

    def _round_robin(self, m: Module, enable, valids, last, name: str):
        """Grant the first valid slice head after ``last``; return (any valid, one-hot
        grant, binary grant). ``valids``: the eligible heads; the grant pops a head only
        under ``enable`` (the caller loads its output register then).

        The grant is one-hot so that the pops and the payload select are one AND (and an
        OR tree) behind it, with no binary encode/decode in between."""
        n = len(valids)
        onehot = Signal(n, name=f"{name}_onehot")
        with m.Switch(last):
            for p in range(n):
                with m.Case(p):
                    order = [(p + 1 + k) % n for k in range(n)]
                    for pos, k in enumerate(order):
                        earlier = [valids[j] for j in order[:pos]]
                        none_before = ~Cat(*earlier).any() if earlier else 1
                        m.d.comb += onehot[k].eq(valids[k] & none_before)
        anyv = Signal(name=f"{name}_any")
        m.d.comb += anyv.eq(Cat(*valids).any())
        grant = Signal(range(max(2, n)), name=f"{name}_grant")
        for b in range(len(grant)):
            bits = [onehot[k] for k in range(n) if (k >> b) & 1]
            m.d.comb += grant[b].eq(Cat(*bits).any() if bits else 0)
        pops = [Signal(name=f"{name}_pop{k}") for k in range(n)]
        for k in range(n):
            m.d.comb += pops[k].eq(enable & onehot[k])
        return anyv, onehot, grant, pops

    @staticmethod
    def _select(onehot, values):
        """AND-OR multiplexer: the value whose one-hot bit is set (0 if none)."""
        acc = 0
        for k, v in enumerate(values):
            acc = acc | Mux(onehot[k], v, 0)
        return acc

    def elaborate(self, platform):
        m = Module()
        n = len(self.clients)
        ports = [getattr(self, c) for c in self.clients]
        ext = self.ext

        # ---- write groups: the edges on which any write slice accepts a write, numbered
        # (``wgen`` is the next group's stamp, ``wcur`` the oldest group still held).
        # Write groups leave strictly in turn and each held one has a write in some
        # slice, so at most SLICE_DEPTH * n stamps are live: one more bit tells them
        # apart. A read takes the ``wgen`` of its edge: the groups before it are the
        # writes accepted on earlier edges.
        stamp_bits = (SLICE_DEPTH * n).bit_length() + 1
        wgen = Signal(stamp_bits)
        wcur = Signal(stamp_bits)
        wcur1 = Signal(stamp_bits, init=1)  # wcur + 1, a register
        w_adv = Signal()  # the oldest write group leaves on this edge
        now_ok = Signal()  # a request accepted on this edge is in the next clock's oldest
        m.d.comb += now_ok.eq(Mux(w_adv, wgen == wcur1, wgen == wcur))
        bg = [c in self.background for c in self.clients]
        slices = {"read_req": [], "write_req": []}
        # the background writes yield at acceptance: a background write slice takes a
        # write only while no foreground write slice holds one (registers)
        fg_writes = [Signal(name=f"{c}_w_held") for c in self.clients]
        fg_holds_write = Signal()
        m.d.comb += fg_holds_write.eq(Cat(*(v for v, b in zip(fg_writes, bg) if not b)).any())
        for kind in slices:
            for c, p, b in zip(self.clients, ports, bg):
                ok = ~fg_holds_write if b and kind == "write_req" else 1
                sl = _Slice(
                    m,
                    f"{c}_{kind[0]}",
                    getattr(p, kind),
                    wgen,
                    wcur,
                    wcur1,
                    w_adv,
                    now_ok,
                    kind == "read_req",
                    ok,
                )
                slices[kind].append(sl)
        for v, sl in zip(fg_writes, slices["write_req"]):
            m.d.comb += v.eq(sl.valid)
        every = slices["read_req"] + slices["write_req"]
        with m.If(Cat(*(sl.push for sl in slices["write_req"])).any()):
            m.d.sync += wgen.eq(wgen + 1)
        eligible = {
            kind: [Signal(name=f"{c}_{kind[0]}_eligible") for c in self.clients] for kind in slices
        }
        for kind in slices:
            for sl, e in zip(slices[kind], eligible[kind]):
                m.d.comb += e.eq(sl.valid & sl.ok)
        # the background reads yield at the grant: eligible only in clocks no foreground
        # read is (reads keep no order among themselves, so this holds nothing up)
        fg_read = Cat(*(e for e, b in zip(eligible["read_req"], bg) if not b)).any()
        read_cand = [e & ~fg_read if b else e for e, b in zip(eligible["read_req"], bg)]

        # ---- write channel: round-robin into the output register
        wq = ext.write_req
        rq = ext.read_req
        w_load = Signal()
        m.d.comb += w_load.eq(~wq.valid | wq.ready)
        w_last = Signal(range(max(2, n)))
        w_any, w_onehot, w_grant, w_pops = self._round_robin(
            m, w_load, eligible["write_req"], w_last, "w"
        )
        w_pay = self._select(w_onehot, [sl.payload.as_value() for sl in slices["write_req"]])
        with m.If(w_load):
            m.d.sync += wq.valid.eq(w_any)
            with m.If(w_any):
                m.d.sync += [wq.payload.eq(w_pay), w_last.eq(w_grant)]
        with m.Elif(wq.ready):
            m.d.sync += wq.valid.eq(0)  # taken while a new load was held back

        # ---- read channel: same, gated by the ordering rule and the tag queue
        tags = m.submodules.tags = fifo.SyncFIFO(
            width=max(1, (n - 1).bit_length()), depth=self.max_outstanding
        )
        r_load = Signal()
        no_older_write = ~wq.valid | wq.ready  # the held write (if any) leaves on this edge
        m.d.comb += r_load.eq((~rq.valid | rq.ready) & no_older_write & tags.w_rdy)
        r_last = Signal(range(max(2, n)))
        r_any, r_onehot, r_grant, r_pops = self._round_robin(m, r_load, read_cand, r_last, "r")
        r_pay = self._select(r_onehot, [sl.payload.as_value() for sl in slices["read_req"]])
        with m.If(r_load):
            m.d.sync += rq.valid.eq(r_any)
            with m.If(r_any):
                m.d.sync += [rq.payload.eq(r_pay), r_last.eq(r_grant)]
        with m.Elif(rq.ready):
            m.d.sync += rq.valid.eq(0)  # taken while a new load was held back
        m.d.comb += [tags.w_data.eq(r_grant), tags.w_en.eq(r_load & r_any)]

        for kind, pops in (("read_req", r_pops), ("write_req", w_pops)):
            for sl, pop in zip(slices[kind], pops):
                m.d.comb += sl.pop.eq(pop)
        # the oldest write group is done when every write of it leaves on this edge (each
        # is an eligible head: older groups are gone and slices keep their order). One
        # write leaves a clock, so: exactly one eligible and the output register loads
        # (the grant itself is not needed, which keeps the ``ok`` loads off it)
        ew = eligible["write_req"]
        one_w = Cat(*(e & ~Cat(*(f for f in ew if f is not e)).any() for e in ew)).any()
        m.d.comb += w_adv.eq((wcur != wgen) & one_w & w_load)
        with m.If(w_adv):
            m.d.sync += [wcur.eq(wcur1), wcur1.eq(wcur1 + 1)]

        # ---- responses, in request order, to the client at the head of the tag queue
        rs = ext.read_resp
        tag = tags.r_data
        resp_ready = Array(p.read_resp.ready for p in ports)
        for k, p in enumerate(ports):
            m.d.comb += [
                p.read_resp.valid.eq(rs.valid & tags.r_rdy & (tag == k)),
                p.read_resp.payload.eq(rs.payload),
            ]
        m.d.comb += [
            rs.ready.eq(tags.r_rdy & resp_ready[tag]),
            tags.r_en.eq(rs.valid & rs.ready),
        ]

        # ---- per-client counters
        # Each event is registered first and counted on the next edge, so a client's
        # transfer drives five flip-flops instead of the clock enables of 160 counter bits
        # (the arbiter's critical path once). A counter reads one clock late; ``idle``
        # waits for the pending events, so counters are final when it is high.
        mask_bits = self.data_width // 8
        pending = []
        for c, p in zip(self.clients, ports):
            mask = p.write_req.payload.mask
            popcount = sum(mask[i] for i in range(mask_bits))
            rd, wr = p.read_req, p.write_req
            for counter, cond, amount in (
                ("reads", rd.valid & rd.ready, None),
                ("read_wait_cycles", rd.valid & ~rd.ready, None),
                ("writes", wr.valid & wr.ready, None),
                ("write_wait_cycles", wr.valid & ~wr.ready, None),
                ("bytes_written", wr.valid & wr.ready, popcount),
            ):
                _, ev = late_count(
                    m, cond, getattr(self, f"{c}_{counter}"), name=f"{c}_{counter}", amount=amount
                )
                if counter in ("reads", "writes"):
                    pending.append(ev)
        # (an accepted request sits in its slice for at least a clock, so ``pending``
        # never delays ``idle`` in practice; it makes "counters final when idle" hold by
        # construction)
        held = Cat(*(sl.valid for sl in every)).any()
        m.d.comb += self.idle.eq(~held & ~rq.valid & ~wq.valid & ~tags.r_rdy & ~Cat(*pending).any())
        return m
