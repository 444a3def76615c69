"""Waveform dumps of a chosen cycle window, the same on both engines.

Time axis (both engines): the clock period is :data:`CLOCK_PERIOD_FS` (10 ns, what
:func:`sim.streams.run_streams` gives Amaranth's simulator), the time unit 1 fs (what
Amaranth's ``write_vcd`` writes). Rising edge ``k`` (k = 1, 2, ...) is at ``(k - 1/2)``
periods; **cycle** ``c`` is the interval from edge ``c`` to edge ``c + 1`` (cycle 0 starts
at time 0), the cycle numbering of ``run_streams`` and of the compiled engine (a transfer
recorded at cycle ``c`` happens on edge ``c``). A window ``(start, end)`` holds the
cycles ``start <= c < end``: times ``[(start - 1/2) P, (end - 1/2) P)`` (from 0 when
``start`` is 0), with the value of every signal at the window's first time stamp as the
initial ``$dumpvars`` and a closing time stamp at the window's end.

- :func:`cut_vcd`: a streaming filter that cuts such a window out of a whole-run VCD
  (what the pysim path does: Amaranth dumps the whole run to a temporary file). It holds
  one value per signal, never the file, so it works on files of any size.
- :func:`read_vcd`, :func:`compare_vcd`: read a (small) VCD into per-signal waveforms and
  compare two dumps signal by signal (used to hold the two engines to the same values).
- :func:`check_window`: parse and check a ``--vcd-window START:END`` value.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass, field

from model.errors import ConfigError

#: the clock period of both engines' dumps, in femtoseconds (10 ns)
CLOCK_PERIOD_FS = 10_000_000
#: ``end`` of a window without one
NO_END = 1 << 62

_UNITS_FS = {"s": 10**15, "ms": 10**12, "us": 10**9, "ns": 10**6, "ps": 10**3, "fs": 1}


class VcdError(ConfigError):
    """A bad waveform request (window, file) or a VCD file this module cannot read."""


def check_window(window) -> tuple[int, int]:
    """``None`` (whole run), ``(start, end)`` or ``"START:END"`` (either side may be empty:
    ``"100:"``, ``":500"``) -> ``(start, end)`` with ``0 <= start < end``."""
    if window is None:
        return 0, NO_END
    if isinstance(window, str):
        text = window.strip()
        parts = text.split(":")
        if len(parts) != 2:
            raise VcdError(f"--vcd-window {window!r}: expected START:END in cycles, e.g. 100:600")
        try:
            start = int(parts[0]) if parts[0].strip() else 0
            end = int(parts[1]) if parts[1].strip() else NO_END
        except ValueError:
            raise VcdError(
                f"--vcd-window {window!r}: START and END must be whole cycle numbers"
            ) from None
    else:
        try:
            start, end = (int(v) for v in window)
        except (TypeError, ValueError):
            raise VcdError(
                f"vcd_window {window!r}: expected (start, end) in cycles or 'START:END'"
            ) from None
    if not 0 <= start < end:
        raise VcdError(
            f"--vcd-window {start}:{end}: need 0 <= START < END (cycles; END is exclusive)"
        )
    return start, min(end, NO_END)


def window_times(start: int, end: int, period_fs: int = CLOCK_PERIOD_FS) -> tuple[int, int]:
    """The time span ``[t0, t1)`` in fs of the cycles ``start <= c < end``."""
    t0 = 0 if start == 0 else start * period_fs - period_fs // 2
    t1 = end * period_fs - period_fs // 2
    return t0, t1


# ---------------------------------------------------------------------------------------
# the streaming window filter


def _timescale_fs(header: str) -> int:
    """Femtoseconds per time unit, from a VCD header's ``$timescale`` (default 1 fs)."""
    pos = header.find("$timescale")
    if pos < 0:
        return 1
    end = header.find("$end", pos)
    text = header[pos + len("$timescale") : end].split()
    spec = "".join(text)
    digits = "".join(ch for ch in spec if ch.isdigit())
    unit = spec[len(digits) :]
    if digits not in ("1", "10", "100") or unit not in _UNITS_FS:
        raise VcdError(f"VCD $timescale {spec!r}: expected 1/10/100 s|ms|us|ns|ps|fs")
    return int(digits) * _UNITS_FS[unit]


def _split_header(fh) -> tuple[str, list[str]]:
    """Read up to ``$enddefinitions $end``: (header text, the rest of its last line)."""
    lines = []
    for line in fh:
        lines.append(line)
        if "$enddefinitions" in line:
            text = "".join(lines)
            tail = text[text.index("$enddefinitions") + len("$enddefinitions") :]
            tail = tail.split("$end", 1)[1] if "$end" in tail else ""
            return text[: text.index("$enddefinitions")] + "$enddefinitions $end\n", [tail]
    raise VcdError(f"{getattr(fh, 'name', 'VCD')}: no $enddefinitions (not a VCD file?)")


def _tokens(lines) -> Iterator[tuple[str, str | None]]:
    """The body's events: ("#", time), ("v", "<value> <id>")-style pairs as
    (value, id), keywords as ("$", keyword); comments are skipped."""
    in_comment = False
    for line in lines:
        toks = line.split()
        i = 0
        while i < len(toks):
            tok = toks[i]
            i += 1
            if in_comment:
                in_comment = tok != "$end"
                continue
            c = tok[0]
            if c == "#":
                yield "#", tok[1:]
            elif c in "01xXzZ":
                yield tok[0], tok[1:]
            elif c in "bBrRsS":
                if i >= len(toks):
                    raise VcdError(f"VCD value {tok!r} without an identifier")
                yield tok, toks[i]
                i += 1
            elif c == "$":
                if tok == "$comment":
                    in_comment = True
                else:
                    yield "$", tok
            else:
                raise VcdError(f"VCD body: unexpected token {tok!r}")


@dataclass
class CutStats:
    """What :func:`cut_vcd` wrote."""

    signals: int  #: value slots in the initial dump
    times: int  #: time stamps written
    changes: int  #: value changes written after the initial dump
    #: False when the run ended before the window began (the dump then shows the final state)
    reached: bool = True


def cut_vcd(
    src: str | os.PathLike,
    dst: str | os.PathLike,
    start: int,
    end: int,
    period_fs: int = CLOCK_PERIOD_FS,
) -> CutStats:
    """Copy the cycles ``start <= c < end`` of the VCD ``src`` to ``dst`` (see the module
    doc for the time axis): the header, every signal's value at the window's first time
    stamp as ``$dumpvars``, the changes inside the window and a closing time stamp.
    Streams through ``src`` holding only one value per signal."""
    start, end = check_window((start, end))
    with open(src) as fin:
        header, tail = _split_header(fin)
        unit = _timescale_fs(header)
        t0_fs, t1_fs = window_times(start, end, period_fs)
        t0, t1 = t0_fs // unit, t1_fs // unit
        state: dict[str, str] = {}
        emitted = False
        times = changes = 0
        with open(dst, "w") as out:
            w = out.write

            def emit_initial():
                w(header)
                w(f"#{t0}\n$dumpvars\n")
                for ident, val in state.items():
                    w(f"{val}{ident}\n" if len(val) == 1 else f"{val} {ident}\n")
                w("$end\n")

            def body():
                yield from tail
                yield from fin

            for kind, arg in _tokens(body()):
                if kind == "#":
                    t = int(arg)
                    if not emitted:
                        if t <= t0:
                            continue
                        emit_initial()
                        emitted = True
                        times += 1
                    if t >= t1:
                        w(f"#{t1}\n")
                        times += 1
                        break
                    w(f"#{t}\n")
                    times += 1
                elif kind == "$":
                    continue  # $dumpvars/$end/$dumpall...: their values are plain changes
                elif not emitted:
                    state[arg] = kind
                else:
                    w(f"{kind}{arg}\n" if len(kind) == 1 else f"{kind} {arg}\n")
                    changes += 1
            reached = emitted
            if not emitted:
                emit_initial()
                times += 1
    return CutStats(len(state), times, changes, reached)


# ---------------------------------------------------------------------------------------
# reading and comparing (small files: tests, debugging)


@dataclass
class Waveform:
    """One signal of a VCD: its changes (time in fs, integer value; None for x/z)."""

    name: str
    width: int
    times: list[int] = field(default_factory=list)
    values: list[int | None] = field(default_factory=list)

    def value_at(self, t_fs: int) -> int | None:
        """The value at time ``t_fs`` (after every change at ``t_fs``)."""
        import bisect

        k = bisect.bisect_right(self.times, t_fs) - 1
        return self.values[k] if k >= 0 else None


@dataclass
class VcdDump:
    """A whole VCD file: ``signals`` by dotted hierarchical name, ``times`` (fs) of its
    time stamps."""

    signals: dict[str, Waveform]
    times: list[int]
    timescale_fs: int


def _value(tok: str) -> int | None:
    if tok[0] in "bB":
        bits = tok[1:]
        return None if any(c in "xXzZ" for c in bits) else int(bits, 2)
    if tok[0] in "01":
        return int(tok[0])
    if tok[0] in "rR":
        return int(float(tok[1:]))
    return None


def read_vcd(path: str | os.PathLike) -> VcdDump:
    """Read a VCD into per-signal waveforms, canonical: one value per time stamp (the
    last one written there) and only real changes, so that two writers that record the
    same values give equal waveforms."""
    with open(path) as fh:
        header, tail = _split_header(fh)
        unit = _timescale_fs(header)
        by_id: dict[str, list[Waveform]] = {}
        scope: list[str] = []
        signals: dict[str, Waveform] = {}
        toks = header.replace("\n", " ").split()
        i = 0
        while i < len(toks):
            tok = toks[i]
            if tok == "$scope":
                scope.append(toks[i + 2])
                i += 4
            elif tok == "$upscope":
                scope.pop()
                i += 2
            elif tok == "$var":
                end = toks.index("$end", i)
                width, ident = int(toks[i + 2]), toks[i + 3]
                ref = " ".join(toks[i + 4 : end]).lstrip("\\")
                if " [" in ref:  # "name [7:0]": the range is the width
                    ref = ref.split(" [")[0]
                name = ".".join([*scope, ref])
                wf = Waveform(name, width)
                signals[name] = wf
                by_id.setdefault(ident, []).append(wf)
                i = end + 1
            else:
                i += 1
        times: list[int] = []
        now = 0

        def body():
            yield from tail
            yield from fh

        for kind, arg in _tokens(body()):
            if kind == "#":
                now = int(arg) * unit
                times.append(now)
                continue
            if kind == "$":
                continue
            val = _value(kind)
            for wf in by_id.get(arg, ()):
                if wf.times and wf.times[-1] == now:
                    wf.values[-1] = val
                else:
                    wf.times.append(now)
                    wf.values.append(val)
    for wf in signals.values():  # drop writes that did not change the value
        keep_t, keep_v = [], []
        for t, v in zip(wf.times, wf.values):
            if keep_v and keep_v[-1] == v:
                continue
            keep_t.append(t)
            keep_v.append(v)
        wf.times, wf.values = keep_t, keep_v
    return VcdDump(signals, times, unit)


#: leading scopes that name the harness rather than the design: pysim's ``bench.top``,
#: the compiled engine's ``TOP.akcel_sim_top.dut`` (Verilator's root and the shell)
DESIGN_PREFIXES = ("bench.top.", "TOP.akcel_sim_top.dut.", "akcel_sim_top.dut.", "TOP.")


def design_name(name: str) -> str:
    """A signal's name inside the design, without the harness's scopes."""
    for prefix in DESIGN_PREFIXES:
        if name.startswith(prefix):
            return name[len(prefix) :]
    return name


@dataclass
class VcdComparison:
    """:func:`compare_vcd`'s answer: signals both dumps hold (by design name), those only
    one holds, and for each common signal that differs the first difference
    ``(time_fs, value_a, value_b)``."""

    common: list[str]
    only_a: list[str]
    only_b: list[str]
    mismatches: dict[str, tuple[int, int | None, int | None]]
    start_fs: int
    end_fs: int

    @property
    def equal(self) -> bool:
        return not self.mismatches


def compare_vcd(a: str | os.PathLike | VcdDump, b: str | os.PathLike | VcdDump) -> VcdComparison:
    """Compare two dumps of one design signal by signal over the time span both cover:
    the value at the first common time stamp and every change up to the last one."""
    da = a if isinstance(a, VcdDump) else read_vcd(a)
    db = b if isinstance(b, VcdDump) else read_vcd(b)
    sa = {design_name(n): w for n, w in da.signals.items()}
    sb = {design_name(n): w for n, w in db.signals.items()}
    common = sorted(set(sa) & set(sb))
    if not da.times or not db.times:
        raise VcdError("compare_vcd: a dump holds no time stamps")
    t0 = max(da.times[0], db.times[0])
    t1 = min(da.times[-1], db.times[-1])
    mismatches = {}
    for name in common:
        wa, wb = sa[name], sb[name]
        ca = [(t, v) for t, v in zip(wa.times, wa.values) if t0 < t <= t1]
        cb = [(t, v) for t, v in zip(wb.times, wb.values) if t0 < t <= t1]
        first = (t0, wa.value_at(t0), wb.value_at(t0))
        if first[1] != first[2]:
            mismatches[name] = first
            continue
        if ca != cb:
            for (ta, va), (tb, vb) in zip(ca + [(t1 + 1, None)], cb + [(t1 + 1, None)]):
                if (ta, va) != (tb, vb):
                    t = min(ta, tb)
                    mismatches[name] = (t, wa.value_at(t), wb.value_at(t))
                    break
    return VcdComparison(
        common, sorted(set(sa) - set(sb)), sorted(set(sb) - set(sa)), mismatches, t0, t1
    )
