"""Bit-exact integer model of :class:`hdl.raster.Rasterizer`.

For every command (see :mod:`model.setup`) the fragments the RTL emits, in the order it
emits them: every pixel of the command's box whose three edge values are all >= 0, row
by row (y, then x), command after command. A fragment carries x, y and per channel
either ``clamp((P + 2**(F-1)) >> F, 0, 2**out_bits - 1)`` (rounded and clamped) or the
raw iterated value ``P``, where ``P = start + i*dx + j*dy`` modulo ``2**width`` at box
offset ``(i, j)``: exactly what the RTL's adders produce (the order in which the RTL
adds the steps does not change an integer sum). Vectorized over all pixels of all
boxes of a batch.

:func:`walk_cycles` models the RTL traversal's clock count (busy cycles) per command.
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
