"""DDS files holding DXT1 (BC1) textures: read, validate, write, with mip levels.

Accepted on reading: the classic 128-byte header (``"DDS "`` + 124-byte ``DDS_HEADER``)
with pixel-format FourCC ``DXT1``, or FourCC ``DX10`` followed by the 20-byte
``DDS_HEADER_DXT10`` with DXGI format 70 (BC1_TYPELESS), 71 (BC1_UNORM) or 72
(BC1_UNORM_SRGB) and a single 2D texture. The data is every mip level's blocks in order,
level ``k`` being ``max(1, W >> k) x max(1, H >> k)`` texels, i.e.
``ceil(w/4) * ceil(h/4) * 8`` bytes (sizes that are not a multiple of 4 are padded to whole
blocks, as the format defines).

Every check happens on the header and the file length before any data is read or
allocated, so hostile files (absurd sizes, foreign FourCCs, missing data) are refused at
once with a :class:`DDSError` naming the file and the problem.
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import dxt1
from .errors import AkcelError

MAGIC = b"DDS "
HEADER_SIZE = 124
DX10_SIZE = 20
#: the largest 2D texture Direct3D 11 allows; anything bigger is refused as absurd
MAX_SIZE = 16384
DXGI_BC1 = {70: "BC1_TYPELESS", 71: "BC1_UNORM", 72: "BC1_UNORM_SRGB"}

# header flags and caps (DDS_HEADER documentation)
DDSD_CAPS, DDSD_HEIGHT, DDSD_WIDTH, DDSD_PIXELFORMAT = 0x1, 0x2, 0x4, 0x1000
DDSD_MIPMAPCOUNT, DDSD_LINEARSIZE, DDSD_DEPTH = 0x20000, 0x80000, 0x800000
DDPF_ALPHAPIXELS, DDPF_FOURCC = 0x1, 0x4
DDSCAPS_COMPLEX, DDSCAPS_TEXTURE, DDSCAPS_MIPMAP = 0x8, 0x1000, 0x400000
DDSCAPS2_CUBEMAP, DDSCAPS2_VOLUME = 0x200, 0x200000
D3D10_RESOURCE_DIMENSION_TEXTURE2D = 3


class DDSError(AkcelError):
    """A DDS file cannot be read as a DXT1 texture (names the file and the problem)."""


@dataclass
class DDSTexture:
    """A DXT1 texture with its mip chain: ``levels[k]`` are level k's block words."""

    width: int
    height: int
    levels: list[np.ndarray] = field(default_factory=list)
    #: DXGI format of a DX10 header (70, 71, 72), or None for a classic FourCC DXT1 file
    dxgi_format: int | None = None
    source: str = ""

    def level_size(self, k: int) -> tuple[int, int]:
        return mip_size(self.width, self.height, k)

    def decode(self, level: int = 0, mode: str = "ideal", alpha: bool = True) -> np.ndarray:
        w, h = self.level_size(level)
        return dxt1.decode(self.levels[level], w, h, mode, alpha)


def mip_size(width: int, height: int, level: int) -> tuple[int, int]:
    return max(1, width >> level), max(1, height >> level)


def max_mip_levels(width: int, height: int) -> int:
    return max(int(width), int(height)).bit_length()


def level_bytes(width: int, height: int) -> int:
    bh, bw = dxt1.blocks_shape(width, height)
    return bh * bw * 8


def _fourcc_text(raw: bytes) -> str:
    if all(32 <= c < 127 for c in raw):
        return repr(raw.decode("ascii"))
    return "0x" + raw[::-1].hex()


def parse_dds(data: bytes, source: str = "<dds>") -> DDSTexture:
    """Parse the bytes of a DDS file (see :func:`read_dds`)."""
    n = len(data)
    if n < 4:
        raise DDSError(f"{source}: truncated file ({n} bytes; a DDS file starts with 'DDS ')")
    if data[:4] != MAGIC:
        raise DDSError(f"{source}: wrong magic {data[:4]!r}, not a DDS file (expected b'DDS ')")
    if n < 4 + HEADER_SIZE:
        raise DDSError(f"{source}: truncated file ({n} bytes, the DDS header needs 128)")
    (size, flags, height, width, _pitch, depth, mips) = struct.unpack_from("<7I", data, 4)
    pf_size, pf_flags, fourcc = struct.unpack_from("<II4s", data, 76)
    caps, caps2 = struct.unpack_from("<II", data, 108)
    if size != HEADER_SIZE:
        raise DDSError(f"{source}: header size field is {size}, must be {HEADER_SIZE}")
    for what, v in (("width", width), ("height", height)):
        if not 1 <= v <= MAX_SIZE:
            raise DDSError(f"{source}: {what} {v} outside the allowed range 1..{MAX_SIZE}")
    if pf_size != 32:
        raise DDSError(f"{source}: pixel-format size field is {pf_size}, must be 32")
    if not pf_flags & DDPF_FOURCC:
        raise DDSError(
            f"{source}: uncompressed pixel format (no FourCC, flags 0x{pf_flags:x}); "
            "only DXT1 (BC1) is supported"
        )
    offset = 4 + HEADER_SIZE
    dxgi = None
    if fourcc == b"DX10":
        if n < offset + DX10_SIZE:
            raise DDSError(f"{source}: truncated file ({n} bytes, the DX10 header needs 148)")
        dxgi, dim, misc, array_size, _misc2 = struct.unpack_from("<5I", data, offset)
        offset += DX10_SIZE
        if dxgi not in DXGI_BC1:
            raise DDSError(
                f"{source}: DX10 DXGI format {dxgi} is not BC1; supported: "
                + ", ".join(f"{k} ({v})" for k, v in DXGI_BC1.items())
            )
        # 0 (unset) is what some writers leave; Pillow's own BC1 test files have it
        if dim not in (0, D3D10_RESOURCE_DIMENSION_TEXTURE2D):
            raise DDSError(f"{source}: DX10 resource dimension {dim}; only 2D textures (3)")
        if misc & 0x4:
            raise DDSError(f"{source}: cube maps are not supported")
        if array_size > 1:
            raise DDSError(f"{source}: texture arrays (array size {array_size}) not supported")
    elif fourcc != b"DXT1":
        raise DDSError(
            f"{source}: FourCC {_fourcc_text(fourcc)} is not DXT1; only DXT1 / DX10 BC1 "
            "textures are supported"
        )
    if caps2 & DDSCAPS2_CUBEMAP:
        raise DDSError(f"{source}: cube maps are not supported")
    if caps2 & DDSCAPS2_VOLUME or (flags & DDSD_DEPTH and depth > 1):
        raise DDSError(f"{source}: volume textures (depth {depth}) are not supported")
    levels = mips if (flags & DDSD_MIPMAPCOUNT and mips > 0) else 1
    top = max_mip_levels(width, height)
    if levels > top:
        raise DDSError(
            f"{source}: mip count {levels} too large for {width}x{height} (at most {top})"
        )
    sizes = [level_bytes(*mip_size(width, height, k)) for k in range(levels)]
    need = offset + sum(sizes)
    if n < need:
        raise DDSError(
            f"{source}: truncated file: {n} bytes, a {width}x{height} DXT1 texture with "
            f"{levels} mip level(s) needs {need}"
        )
    if n > need:
        raise DDSError(
            f"{source}: {n - need} bytes after the data of a {width}x{height} DXT1 texture "
            f"with {levels} mip level(s) ({need} bytes); sizes disagree with the data"
        )
    out = []
    for k, nbytes in enumerate(sizes):
        w, h = mip_size(width, height, k)
        words = np.frombuffer(data, dtype="<u8", count=nbytes // 8, offset=offset)
        out.append(words.astype(np.uint64).reshape(dxt1.blocks_shape(w, h)))
        offset += nbytes
    return DDSTexture(int(width), int(height), out, dxgi, source)


def read_dds(path: str | os.PathLike) -> DDSTexture:
    """Read a DXT1 DDS file with all its mip levels; :class:`DDSError` if it is not one."""
    path = Path(path)
    try:
        fsize = path.stat().st_size
    except FileNotFoundError:
        raise DDSError(f"{path}: no such file") from None
    # header-sized read first: a bad header is refused before the data is read
    with path.open("rb") as f:
        head = f.read(4 + HEADER_SIZE + DX10_SIZE)
        if fsize <= len(head):
            return parse_dds(head, str(path))
        _precheck(head, str(path))
        return parse_dds(head + f.read(), str(path))


def _precheck(head: bytes, source: str) -> None:
    """Header checks without the data (so a huge file with a bad header is not read)."""
    try:
        parse_dds(head, source)
    except DDSError as exc:
        msg = str(exc)
        # only the data-size verdicts depend on the bytes we have not read yet
        if "truncated file:" in msg or "bytes after the data" in msg:
            return
        raise


def write_dds(
    path: str | os.PathLike,
    levels,
    width: int,
    height: int,
    *,
    dx10: bool = False,
    srgb: bool = False,
) -> None:
    """Write DXT1 block arrays (one per mip level, level 0 first) as a DDS file.

    Classic header with FourCC ``DXT1`` by default; ``dx10=True`` writes the DX10 header
    with DXGI format 71 (BC1_UNORM) or 72 (BC1_UNORM_SRGB with ``srgb=True``).
    """
    path = Path(path)
    path.write_bytes(dds_bytes(levels, width, height, dx10=dx10, srgb=srgb, source=str(path)))


def dds_bytes(
    levels,
    width: int,
    height: int,
    *,
    dx10: bool = False,
    srgb: bool = False,
    source: str = "<dds>",
) -> bytes:
    if isinstance(levels, np.ndarray):
        levels = [levels]
    levels = list(levels)
    if not 1 <= width <= MAX_SIZE or not 1 <= height <= MAX_SIZE:
        raise DDSError(f"{source}: size {width}x{height} outside 1..{MAX_SIZE}")
    if not 1 <= len(levels) <= max_mip_levels(width, height):
        raise DDSError(
            f"{source}: {len(levels)} mip levels for {width}x{height} "
            f"(1..{max_mip_levels(width, height)} allowed)"
        )
    for k, lv in enumerate(levels):
        want = dxt1.blocks_shape(*mip_size(width, height, k))
        if np.asarray(lv).shape != want or np.asarray(lv).dtype != np.uint64:
            raise DDSError(
                f"{source}: mip level {k} must be uint64 blocks of shape {want}, "
                f"not {np.asarray(lv).dtype} {np.asarray(lv).shape}"
            )
    mips = len(levels)
    flags = DDSD_CAPS | DDSD_HEIGHT | DDSD_WIDTH | DDSD_PIXELFORMAT | DDSD_LINEARSIZE
    caps = DDSCAPS_TEXTURE
    if mips > 1:
        flags |= DDSD_MIPMAPCOUNT
        caps |= DDSCAPS_COMPLEX | DDSCAPS_MIPMAP
    header = struct.pack(
        "<7I", HEADER_SIZE, flags, height, width, level_bytes(width, height), 0, mips
    )
    header += b"\0" * 44
    header += struct.pack("<II4s5I", 32, DDPF_FOURCC, b"DX10" if dx10 else b"DXT1", 0, 0, 0, 0, 0)
    header += struct.pack("<5I", caps, 0, 0, 0, 0)
    assert len(header) == HEADER_SIZE
    out = [MAGIC, header]
    if dx10:
        out.append(
            struct.pack("<5I", 72 if srgb else 71, D3D10_RESOURCE_DIMENSION_TEXTURE2D, 0, 1, 0)
        )
    out += [np.asarray(lv, dtype="<u8").tobytes() for lv in levels]
    return b"".join(out)


def mip_chain(rgba: np.ndarray, levels: int | None = None) -> list[np.ndarray]:
    """Box-filtered mip chain of a uint8 image (level 0 first); odd sizes round down.

    Colour is averaged weighted by alpha so transparent texels do not darken edges.
    """
    img = np.asarray(rgba)
    h, w = img.shape[:2]
    n = max_mip_levels(w, h) if levels is None else levels
    out = [img]
    cur = img.astype(np.float64)
    for k in range(1, n):
        nw, nh = mip_size(w, h, k)
        ph, pw = cur.shape[:2]
        # sample pairs; a dimension already at 1 is repeated
        ys = np.minimum(np.arange(nh * 2), ph - 1).reshape(nh, 2)
        xs = np.minimum(np.arange(nw * 2), pw - 1).reshape(nw, 2)
        quad = cur[ys[:, :, None, None], xs[None, None, :, :]]  # (nh, 2, nw, 2, C)
        cur = quad.mean(axis=(1, 3))
        out.append(np.clip(np.floor(cur + 0.5), 0, 255).astype(np.uint8))
    return out


def encode_dds(
    path, image: np.ndarray, *, mode: str = "ideal", mips: bool = False, dx10: bool = False
) -> DDSTexture:
    """Encode a uint8 RGB/RGBA image (optionally with its full mip chain) to a DDS file."""
    h, w = image.shape[:2]
    chain = mip_chain(image) if mips else [image]
    levels = [dxt1.encode(lv, mode) for lv in chain]
    write_dds(path, levels, w, h, dx10=dx10)
    return DDSTexture(w, h, levels, 71 if dx10 else None, str(path))


def load_dds_texture(path, mode: str | None = None, level: int = 0) -> np.ndarray:
    """A DDS texture as ``(H, W, 4)`` float64 RGBA in [0, 1] (for scene textures).

    ``mode=None``: the real-arithmetic golden palette (:func:`model.dxt1.decode_float`);
    a DXT1 mode name: that bit-exact decoder's output divided by 255.
    """
    tex = read_dds(path)
    if not 0 <= level < len(tex.levels):
        raise DDSError(f"{path}: mip level {level} requested, the file has {len(tex.levels)}")
    w, h = tex.level_size(level)
    if mode is None:
        return dxt1.decode_float(tex.levels[level], w, h)
    return dxt1.decode(tex.levels[level], w, h, mode).astype(np.float64) / 255.0
