"""Bit-exact integer model of :class:`hdl.raster.Rasterizer`.

For every command (see :mod:`model.setup`) the fragments the RTL emits, in the order it
emits them: every pixel of the command's box whose three edge values are all >= 0, row
by row (y, then x), command after command. A fragment carries x, y and per channel
either ``clamp((P + 2**(F-1)) >> F, 0, 2**out_bits - 1)`` (rounded and clamped) or the
raw iterated value ``P``, where ``P = start + i*dx + j*dy`` modulo ``2**width`` at box
offset ``(i, j)``: exactly what the RTL's adders produce (the order in which the RTL
adds the steps does not change an integer sum). Vectorized over all pixels of all
boxes of a batch.

:func:`walk_cycles` gives the RTL walker's clock count per command (its ``busy_cycles``
without backpressure), in closed form per row: the left-of-span jumps (``MAX_JUMP`` = 4
while at least 4 empty pixels remain, then the binary digits of the rest), one clock per
covered pixel, the early exits. :func:`stream_cycles` adds the pipeline latency: the
clocks of a whole command stream offered at full rate with the consumer always ready.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .setup import RasterCommands, RasterFormat, _wrap

#: Pixels per batch of the vectorized evaluation (bounds the memory use).
_BATCH_PIXELS = 1 << 21


@dataclass
class RasterFragments:
    """Fragments of a command batch, in emission order."""

    fmt: RasterFormat
    cmd: np.ndarray  #: (n,) command index (not in the RTL payload; for the model's users)
    x: np.ndarray  #: (n,) int64
    y: np.ndarray  #: (n,) int64
    values: dict  #: channel name -> (n,) int64 fragment value (clamped or raw)

    def __len__(self) -> int:
        return int(self.x.shape[0])

    def fields(self) -> dict[str, np.ndarray]:
        """The RTL payload fields (x, y and every channel) for comparing with the RTL."""
        return {"x": self.x, "y": self.y, **self.values}


def _box_cells(bbox: np.ndarray):
    """Flattened (command, i, j) of every pixel of every box, in raster order per box."""
    w = bbox[:, 2] - bbox[:, 0]
    h = bbox[:, 3] - bbox[:, 1]
    cells = w * h
    cmd = np.repeat(np.arange(bbox.shape[0]), cells)
    first = np.concatenate([[0], np.cumsum(cells)[:-1]])
    k = np.arange(cmd.size, dtype=np.int64) - first[cmd]
    return cmd, k % w[cmd], k // w[cmd]


def _fragments(cmds: RasterCommands, base: int):
    cmd, i, j = _box_cells(cmds.bbox)
    inside = np.ones(cmd.size, dtype=bool)
    for e in range(3):
        ev = cmds.edge[cmd, e, 0] + i * cmds.edge[cmd, e, 1] + j * cmds.edge[cmd, e, 2]
        inside &= ev >= 0
    cmd, i, j = cmd[inside], i[inside], j[inside]
    values = {}
    for c, a in enumerate(cmds.fmt.attrs):
        p = cmds.attr[cmd, c, 0] + i * cmds.attr[cmd, c, 1] + j * cmds.attr[cmd, c, 2]
        p = _wrap(p, a.fmt.width)
        if a.out_bits is None:
            values[a.name] = p
        else:
            f = a.fmt.frac_bits
            r = (p + (1 << (f - 1))) >> f if f else p
            values[a.name] = np.clip(r, 0, (1 << a.out_bits) - 1)
    return cmd + base, cmds.bbox[cmd, 0] + i, cmds.bbox[cmd, 1] + j, values


def rasterize_commands(cmds: RasterCommands) -> RasterFragments:
    """The fragment stream of ``cmds``, bit for bit what the RTL emits."""
    n = len(cmds)
    cells = (cmds.bbox[:, 2] - cmds.bbox[:, 0]) * (cmds.bbox[:, 3] - cmds.bbox[:, 1])
    parts = []
    s = 0
    while s < n:
        # batch consecutive commands up to the pixel budget (at least one command)
        e = s + 1
        total = cells[s]
        while e < n and total + cells[e] <= _BATCH_PIXELS:
            total += cells[e]
            e += 1
        parts.append(_fragments(cmds.select(slice(s, e)), s))
        s = e
    names = [a.name for a in cmds.fmt.attrs]
    if not parts:
        z = np.zeros(0, dtype=np.int64)
        return RasterFragments(cmds.fmt, z, z, z, {k: z for k in names})
    return RasterFragments(
        cmds.fmt,
        np.concatenate([p[0] for p in parts]),
        np.concatenate([p[1] for p in parts]),
        np.concatenate([p[2] for p in parts]),
        {k: np.concatenate([p[3][k] for p in parts]) for k in names},
    )


#: Clocks from a command offered to its first fragment taken: command input register,
#: command buffer, walker, attribute iterators (one clock behind the walker), output
#: register.
LATENCY = 5
#: Clocks from the walker's clock that emits a fragment to that fragment taken at ``frag``
#: (attribute iterators, output register).
_EMIT_TO_OUT = 2
_INF = np.int64(1) << np.int64(62)
#: The walker's largest jump (pixels) while left of a row's span (``hdl.raster.LOOKAHEAD``).
MAX_JUMP = 4


def _row_cycles(cmds: RasterCommands):
    """Every row of every command in walk order: (command index, clocks, emits)."""
    h = cmds.bbox[:, 3] - cmds.bbox[:, 1]
    w = cmds.bbox[:, 2] - cmds.bbox[:, 0]
    cmd = np.repeat(np.arange(len(cmds)), h)
    first = np.concatenate([[0], np.cumsum(h)[:-1]]).astype(np.int64)
    j = np.arange(cmd.size, dtype=np.int64) - first[cmd]
    w = w[cmd]
    s = np.zeros(cmd.size, dtype=np.int64)  # first pixel not left of the span
    rs = np.full(cmd.size, _INF)  # first pixel right of the span (an edge falling < 0)
    for e in range(3):
        a = cmds.edge[cmd, e, 1]
        ev = cmds.edge[cmd, e, 0] + j * cmds.edge[cmd, e, 2]
        grow = a > 0
        ag = np.where(grow, a, 1)
        s = np.maximum(s, np.where(grow & (ev < 0), (-ev + ag - 1) // ag, 0))
        af = np.where(a < 0, -a, 1)
        fall_at = np.where(ev < 0, 0, np.where(a < 0, ev // af + 1, _INF))
        rs = np.minimum(rs, np.where(grow, _INF, fall_at))
    # the left phase visits q_t = last pixel skipped by jump t; it stops at the first jump
    # with q_t >= m (past the box or reaching a pixel right of the span)
    big = MAX_JUMP
    m = np.minimum(rs, w - 1)
    nbig = s // big
    stop_left = s > m  # the row ends during the left phase
    cycles = np.zeros(cmd.size, dtype=np.int64)
    # stopped among the largest jumps: q_t = big t + big - 1
    inbig = stop_left & (m < big * nbig)
    cycles[inbig] = m[inbig] // big + 1
    # stopped among the jumps of the remainder (big/2, ..., 2, 1 as its bits say)
    t = nbig.copy()
    pos = big * nbig
    rest = s - pos
    open_ = stop_left & ~inbig
    k = big >> 1
    while k:
        take = open_ & (rest >= k)
        hit = take & (pos + k - 1 >= m)
        cycles[hit] = t[hit] + 1
        open_ &= ~hit
        t = t + take
        pos = pos + np.where(take, k, 0)
        rest = rest - np.where(take, k, 0)
        k >>= 1
    # reached pixel s: right of the span (1 clock) or the span itself (1 clock per pixel)
    reached = ~stop_left
    jumps = nbig + np.array([bin(v).count("1") for v in range(big)])[s % big]
    span = np.minimum(rs, w) - s
    cycles[reached] = jumps[reached] + np.where(span[reached] > 0, span[reached], 1)
    return cmd, cycles, reached & (span > 0)


def walk_cycles(cmds: RasterCommands) -> np.ndarray:
    """(n,) walker clocks per command (the RTL's ``busy_cycles`` with no backpressure)."""
    cmd, cycles, _ = _row_cycles(cmds)
    return np.bincount(cmd, weights=cycles, minlength=len(cmds)).astype(np.int64)


def stream_cycles(cmds: RasterCommands) -> int:
    """Clocks from the first command offered until the last fragment is taken and the
    walker is idle, for a command stream offered at full rate and a consumer that is always
    ready (0 for no command). The walker loads the next command in the clock the current
    one ends, except after a command of a single clock (the buffer refills one clock after
    it is emptied); plus the pipeline fill, plus the clocks the last fragment still needs
    to reach the output when fewer than two walker clocks follow the one that emitted it."""
    if not len(cmds):
        return 0
    cmd, cycles, emits = _row_cycles(cmds)
    per_cmd = np.bincount(cmd, weights=cycles, minlength=len(cmds)).astype(np.int64)
    single = per_cmd[:-1] == 1
    bubbles = int(np.count_nonzero(single))
    tail = 0
    if emits.any():
        # walker clocks after the last emitting one (it is the last clock of its row): the
        # rows after it (empty rows, commands without fragments) and the bubbles after
        # commands from its own on
        last = np.nonzero(emits)[0][-1]
        after = int(cycles[last + 1 :].sum()) + int(np.count_nonzero(single[cmd[last] :]))
        tail = max(0, _EMIT_TO_OUT - after)
    return int(per_cmd.sum()) + bubbles + LATENCY - 2 + tail
