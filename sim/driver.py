"""The driver: scene -> triangle setup -> the accelerator top's command stream and memory.

What the host software of a 2000-era board did, for :class:`hdl.top.AcceleratorTop`:

1. geometry: a :class:`model.hwscene.HwScene` is already screen-space triangles (the
   golden rasterizer's :func:`model.raster.snap` grid is the one setup uses), moved by
   the AA pass offset;
2. triangle setup (:func:`model.setup.setup_hw_scene`): start values and gradients in
   the rasterizer's fixed-point formats, one command per drawable triangle;
3. the command stream: register writes (CONTROL, DEPTH_BASE, COLOR_BASE, STRIDE), then
   the draw commands, packed as :func:`hdl.top.top_command_layout` words;
4. the board memory image: the depth buffer cleared to the far value (Z16 65535, i.e.
   1.0, the golden's depth clear) and the colour buffer to the background (the host's
   fast clear), laid out as :data:`FrameLayout` says.

Everything here is vectorized NumPy; nothing depends on the simulation engine.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from model.combine_int import CombineMode
from model.errors import SceneError
from model.pixel_int import PixelConfig, clear_buffers
from model.setup import RasterCommands, RasterFormat, _wrap, setup_hw_scene

#: the colour buffer starts on a 4 KiB boundary (an SDRAM row of the default board memory)
ROW_WORDS = 1024
Z_BITS = 16
Z_FAR = (1 << Z_BITS) - 1


@dataclass(frozen=True)
class FrameLayout:
    """Where the frame's buffers live in the board memory (32-bit word addresses)."""

    width: int
    height: int
    stride: int  #: pixels per row
    depth_base: int  #: Z16, two pixels per word
    color_base: int  #: RGB888, one pixel per word
    words: int  #: memory size in words

    @classmethod
    def for_frame(cls, width: int, height: int) -> FrameLayout:
        depth_words = (width * height + 1) // 2
        color_base = -(-depth_words // ROW_WORDS) * ROW_WORDS
        return cls(width, height, width, 0, color_base, color_base + width * height)


@dataclass
class DrawPlan:
    """One pass of a scene, ready for the top: commands, registers, memory image."""

    fmt: RasterFormat
    layout: FrameLayout
    cmds: RasterCommands
    mode: CombineMode
    pixel: PixelConfig
    background_u8: np.ndarray  #: (3,) the colour the buffer is cleared to
    words: list  #: the packed command stream (register writes, then draws)
    memory_init: np.ndarray  #: (layout.words,) uint32, the cleared buffers
    pipes: int = 1
    band_rows: int = 8
    #: with pipes > 1: one command stream per pipe (its bands), else [words]
    pipe_words: list = None

    @property
    def draws(self) -> int:
        return len(self.cmds)


def background_u8(background) -> np.ndarray:
    bg = np.asarray(background, np.float64).reshape(3)
    return np.clip(np.floor(bg * 255 + 0.5), 0, 255).astype(np.int64)


def pass_registers(scene, layout: FrameLayout) -> tuple[CombineMode, PixelConfig]:
    """Combine mode and pixel-engine registers of a HwScene pass: Gouraud colour, no
    texture; depth test less-than with depth write when the scene has Z (the golden's
    rule), else every fragment written in draw order."""
    mode = CombineMode.named("gouraud")
    depth = scene.z is not None
    pixel = PixelConfig.named(
        "less" if depth else "always",
        "rgb888",
        depth_write=depth,
        color_write=True,
        depth_base=layout.depth_base,
        color_base=layout.color_base,
        stride=layout.stride,
    )
    return mode, pixel


def command_words(fmt: RasterFormat, cmds: RasterCommands, registers: dict) -> list[int]:
    """Register writes ``{address: value}`` (in that order), then one draw per command."""
    words = register_words(registers)
    words += draw_words(fmt, cmds)
    return words


def register_words(registers: dict) -> list[int]:
    """Command words of register writes ``{address: value}`` (in that order)."""
    from hdl.top import OP_BITS, OP_REG, REG_ADDR_BITS

    for addr, v in registers.items():
        if not 0 <= int(v) < (1 << 32):
            raise SceneError(f"register {addr}: value {int(v)} does not fit 32 bits")
    return [
        OP_REG | ((addr | (int(v) << REG_ADDR_BITS)) << OP_BITS) for addr, v in registers.items()
    ]


def draw_words(fmt: RasterFormat, cmds: RasterCommands) -> list[int]:
    """Command words of the draws ``cmds`` (one per rasterizer command)."""
    from hdl.raster import command_layout
    from hdl.top import OP_BITS, OP_DRAW

    from .streams import pack

    if not len(cmds):
        return []
    return [OP_DRAW | (w << OP_BITS) for w in pack(command_layout(fmt), cmds.fields())]


def split_bands(cmds: RasterCommands, band_rows: int, pipes: int) -> list[RasterCommands]:
    """Cut every command into bands of ``band_rows`` pixel rows (band ``b`` = rows
    ``b*band_rows ..``) and give band ``b`` to pipe ``b % pipes``; per pipe the commands
    keep draw order. Exact: a band's box starts ``j0`` rows lower, so its edge and
    attribute start values advance by ``j0`` whole row steps (modulo the iterator width,
    the rasterizer's own arithmetic): every fragment keeps its value bit for bit."""
    if band_rows < 1 or pipes < 1:
        raise SceneError(f"band split: band_rows={band_rows}, pipes={pipes} must be >= 1")
    n = len(cmds)
    if n == 0:
        return [cmds.select(slice(0, 0)) for _ in range(pipes)]
    y0, y1 = cmds.bbox[:, 1], cmds.bbox[:, 3]
    b0, b1 = y0 // band_rows, (y1 - 1) // band_rows
    count = b1 - b0 + 1
    src = np.repeat(np.arange(n), count)
    first = np.concatenate([[0], np.cumsum(count)[:-1]])
    band = b0[src] + np.arange(src.size) - first[src]
    ny0 = np.maximum(y0[src], band * band_rows)
    ny1 = np.minimum(y1[src], (band + 1) * band_rows)
    part = cmds.select(src)
    j0 = ny0 - y0[src]
    part.bbox = part.bbox.copy()
    part.bbox[:, 1], part.bbox[:, 3] = ny0, ny1
    part.edge = part.edge.copy()
    part.edge[:, :, 0] += j0[:, None] * part.edge[:, :, 2]
    part.attr = part.attr.copy()
    for c, a in enumerate(cmds.fmt.attrs):
        part.attr[:, c, 0] = _wrap(part.attr[:, c, 0] + j0 * part.attr[:, c, 2], a.fmt.width)
    pipe = band % pipes
    return [part.select(np.nonzero(pipe == k)[0]) for k in range(pipes)]


def plan_pass(
    scene, fmt: RasterFormat | None = None, offset=(0.0, 0.0), pipes: int = 1, band_rows: int = 8
) -> DrawPlan:
    """The command stream(s) and memory image of one pass of ``scene`` (a HwScene);
    ``pipes`` > 1: one stream per pipe, bands of ``band_rows`` rows interleaved."""
    from hdl.top import REG_COLOR_BASE, REG_CONTROL, REG_DEPTH_BASE, REG_STRIDE, control_word
    from model.hwscene import HwScene

    if not isinstance(scene, HwScene):
        raise SceneError(
            f"scene {getattr(scene, 'name', '')!r}: the accelerator top's driver takes "
            "hardware-level triangle scenes (JSON with 'triangles')"
        )
    fmt = fmt or RasterFormat()
    if scene.width > 4095 or scene.height > fmt.max_pixel:
        raise SceneError(
            f"scene {scene.name!r}: frame {scene.width}x{scene.height} exceeds the "
            f"top's {fmt.max_pixel}-pixel frame limit"
        )
    layout = FrameLayout.for_frame(scene.width, scene.height)
    cmds = setup_hw_scene(scene, fmt, offset=offset)
    mode, pixel = pass_registers(scene, layout)
    regs = {
        REG_CONTROL: control_word(mode, pixel),
        REG_DEPTH_BASE: layout.depth_base,
        REG_COLOR_BASE: layout.color_base,
        REG_STRIDE: layout.stride,
    }
    bg = background_u8(scene.background)
    memory = np.zeros(layout.words, dtype=np.uint32)
    clear_buffers(memory, pixel, layout.width, layout.height, z_bits=Z_BITS, depth=Z_FAR, color=bg)
    words = command_words(fmt, cmds, regs)
    if pipes == 1:
        pipe_words = [words]
    else:
        pipe_words = [command_words(fmt, c, regs) for c in split_bands(cmds, band_rows, pipes)]
    return DrawPlan(fmt, layout, cmds, mode, pixel, bg, words, memory, pipes, band_rows, pipe_words)
