"""The accelerator's register map, built from the blocks' configuration layouts.

Every block takes its per-draw configuration as one ``In(layout)`` port (a
:class:`~amaranth.lib.data.StructLayout` of plain fields). The top gives every scalar
field of every such layout its own 32-bit register address, in a fixed order, so the
register file, the driver that writes it and the documentation come from one list and
cannot disagree.
"""

from __future__ import annotations

from amaranth.hdl import Shape
from amaranth.lib import data

from model.errors import ConfigError

#: register data width
REG_DATA_BITS = 32


def layout_leaves(layout, offset: int = 0, path: tuple = ()):
    """``(path, offset, width, signed)`` of every scalar field of a nested layout, LSB
    first (struct fields by name, array elements by index)."""
    if isinstance(layout, data.StructLayout | data.UnionLayout):
        for name, fld in layout:
            yield from layout_leaves(fld.shape, offset + fld.offset, path + (name,))
    elif isinstance(layout, data.ArrayLayout):
        for idx, fld in layout:
            yield from layout_leaves(fld.shape, offset + fld.offset, path + (idx,))
    else:
        shape = Shape.cast(layout)
        yield path, offset, shape.width, shape.signed


def register_entries(blocks) -> list[tuple[str, tuple, int]]:
    """``[(block, path, width)]`` in address order for ``blocks``: a sequence of
    ``(block name, layout)``. Fields wider than a register are refused."""
    out = []
    for block, layout in blocks:
        for path, _, width, _ in layout_leaves(layout):
            if width > REG_DATA_BITS:
                raise ConfigError(
                    f"register {block}.{'.'.join(map(str, path))}: {width} bits do not fit "
                    f"a {REG_DATA_BITS}-bit register"
                )
            out.append((block, path, width))
    return out


def register_name(block: str, path: tuple) -> str:
    return ".".join([block, *map(str, path)])
