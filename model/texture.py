"""Textures, float golden: sources (PNG, scikit-image photos, procedural, DXT1) and sampling.

Texture space: ``(u, v)`` with (0, 0) at the top-left corner of the image, u along the
columns, v down the rows; texel ``(i, j)`` has its centre at ``((i + 0.5)/W, (j + 0.5)/H)``.

Sampling (:func:`sample`), vectorized over any number of points:

- ``nearest``: texel ``floor(u*W), floor(v*H)``;
- ``bilinear``: the four texels around ``(u*W - 0.5, v*H - 0.5)``, weighted by the
  fractional parts;
- addressing ``wrap`` (repeat, ``i mod W``) or ``clamp`` (to the edge texel);
- optional mipmaps (box-filtered chain, trilinear between levels from a per-point LOD).

Texture colour modulates the lit colour (see :mod:`model.shading`).

A scene names a texture by a source string or a dict (see :func:`load_texture`):
``"skimage:brick"``, ``"checker"``, ``"noise"``, ``"path/to/file.png"``, a DXT1
``"file.dds"`` (its blocks used as stored, its mip levels as the chain), or
``{"source": ..., "size": [W, H], "tint": [r, g, b], "dxt1": "ideal", "filter":
"bilinear", "wrap": "wrap", "mipmap": true}``. With ``dxt1`` the texels are what the
hardware would see: encoded by :func:`model.dxt1.encode` and decoded with the real-
arithmetic palette (:func:`model.dxt1.decode_float`); the blocks are kept for the RTL.
"""

from __future__ import annotations

import functools
import hashlib
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import SceneError

FILTERS = ("nearest", "bilinear")
WRAPS = ("wrap", "clamp")
PROCEDURAL = ("checker", "noise", "gradient", "flat")
MAX_TEXTURE_SIZE = 4096


class TextureError(SceneError):
    """A texture source or sampling parameter is invalid."""


@dataclass
class Texture:
    """A texture: ``texels`` (H, W, C) float64 in [0, 1], C = 1, 3 or 4.

    ``u8`` holds the 8-bit texels the hardware would read (None for float-only sources);
    ``blocks`` the DXT1 blocks ((H/4, W/4) uint64) when the texture is DXT1-compressed.
    ``mips`` is the mip chain (level 0 = ``texels``) when mipmapping is on.

    What the hardware stores, level by level (:func:`stored_levels`): ``mip_u8`` the 8-bit
    texels of each level (uncompressed textures), ``mip_blocks`` the DXT1 blocks of each
    level (compressed ones). The float ``mips`` are exactly those stored levels expanded
    (uncompressed: ``u8/255``; DXT1: the real-arithmetic decode of each level's blocks), so
    the golden model samples the data the texture unit reads, as a DDS file holds it.
    """

    texels: np.ndarray
    name: str = ""
    filter: str = "bilinear"
    wrap: str = "wrap"
    u8: np.ndarray | None = None
    blocks: np.ndarray | None = None
    dxt1_mode: str | None = None
    mips: list | None = None
    mip_u8: list | None = None
    mip_blocks: list | None = None
    _atlas: tuple | None = field(default=None, repr=False, compare=False)

    @property
    def width(self) -> int:
        return self.texels.shape[1]

    @property
    def height(self) -> int:
        return self.texels.shape[0]

    def sample(self, uv, lod=None, filter: str | None = None) -> np.ndarray:
        """Sample at (n, 2) texture coordinates; (n, C). ``lod`` (n,) selects mip levels."""
        flt = filter or self.filter
        if self.mips is None or lod is None:
            return sample(self.texels, uv, flt, self.wrap)
        if self._atlas is None or self._atlas[0].shape[0] != sum(
            m.shape[0] * m.shape[1] for m in self.mips
        ):
            self._atlas = mip_atlas(self.mips)
        return sample_mipmapped(self.mips, uv, lod, flt, self.wrap, atlas=self._atlas)


def _check_choice(value, allowed, what):
    if value not in allowed:
        raise TextureError(f"{what}: {value!r} is not one of {', '.join(allowed)}")
    return value


def _indices(i, size, wrap):
    if wrap == "wrap":
        return np.mod(i, size)
    return np.clip(i, 0, size - 1)


def sample(texels, uv, filter: str = "bilinear", wrap: str = "wrap") -> np.ndarray:
    """Sample ``texels`` (H, W, C) at ``uv`` (n, 2); returns (n, C) float64."""
    _check_choice(filter, FILTERS, "texture filter")
    _check_choice(wrap, WRAPS, "texture wrap")
    tex = np.asarray(texels, dtype=np.float64)
    if tex.ndim == 2:
        tex = tex[..., None]
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    if not np.all(np.isfinite(uv)):
        raise TextureError("texture coordinates contain NaN or infinite values")
    # one gather for every filter: a single-level atlas sampled at level 0
    level = np.zeros(len(uv), dtype=np.int64)
    return _sample_levels(mip_atlas([tex]), uv, level, filter, wrap)


def build_mips(texels) -> list:
    """The box-filtered mip chain down to 1x1 (odd sizes drop the last row/column)."""
    levels = [np.asarray(texels, dtype=np.float64)]
    while max(levels[-1].shape[:2]) > 1:
        t = levels[-1]
        h, w = t.shape[:2]
        if h > 1:
            t = 0.5 * (t[0 : h - h % 2 : 2] + t[1 : h - h % 2 : 2])
        if w > 1:
            t = 0.5 * (t[:, 0 : w - w % 2 : 2] + t[:, 1 : w - w % 2 : 2])
        levels.append(t)
    return levels


def quantized_mips(u8) -> list:
    """The stored mip chain of an uncompressed 8-bit texture: the box-filtered float chain of
    ``u8/255`` (:func:`build_mips`), each level rounded to 8 bits on its own (no rounding
    carried from level to level). Level 0 is ``u8`` itself."""
    levels = build_mips(np.asarray(u8, dtype=np.float64) / 255.0)
    return [np.asarray(u8, dtype=np.uint8)] + [
        np.floor(lv * 255.0 + 0.5).astype(np.uint8) for lv in levels[1:]
    ]


def _pad4(img: np.ndarray) -> np.ndarray:
    """A level smaller than one DXT1 block on a side, padded to 4 by edge replication."""
    h, w = img.shape[:2]
    if h >= 4 and w >= 4:
        return img
    return np.pad(img, ((0, max(0, 4 - h)), (0, max(0, 4 - w)), (0, 0)), mode="edge")


#: bump when what the texture cache stores changes; the DXT1 encoder's own version is the
#: hash of model/dxt1.py (any edit of the encoder or its palettes misses the cache)
CACHE_FORMAT = 1


def cache_dir() -> Path | None:
    """``build/texture_cache`` beside the package (or ``$AKCEL_BUILD_DIR/texture_cache``):
    encoded DXT1 levels and sample photos, so that loading a scene twice costs no encoder
    time. ``AKCEL_TEXTURE_CACHE=0`` turns it off (None)."""
    if os.environ.get("AKCEL_TEXTURE_CACHE", "1") == "0":
        return None
    base = os.environ.get("AKCEL_BUILD_DIR")
    root = Path(base) if base else Path(__file__).resolve().parents[1] / "build"
    return root / "texture_cache"


@functools.cache
def _encoder_version() -> str:
    from . import dxt1

    return hashlib.sha256(Path(dxt1.__file__).read_bytes()).hexdigest()[:16]


def _cache_read(path: Path) -> np.ndarray | None:
    try:
        return np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError):
        return None  # absent, or a torn/foreign file: recompute (and overwrite)


def _cache_write(path: Path, arr: np.ndarray) -> None:
    # write-then-rename: a reader in another process never sees half a file
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.npy")
        np.save(tmp, arr, allow_pickle=False)
        os.replace(tmp, path)
    except (OSError, ValueError):
        pass  # a read-only tree (or an object array) still renders, only slower


def dxt1_encode(img: np.ndarray, mode: str = "ideal") -> np.ndarray:
    """:func:`model.dxt1.encode` (default effort) through the on-disk cache of
    :func:`cache_dir`, keyed by the texels' bytes and shape, ``mode``, the encoder's
    version and :data:`CACHE_FORMAT`: the blocks are those the encoder returns."""
    from . import dxt1

    folder = cache_dir()
    if folder is None:
        return dxt1.encode(img, mode=mode)
    arr = np.ascontiguousarray(img)
    h = hashlib.sha256()
    h.update(f"{CACHE_FORMAT}|{_encoder_version()}|{mode}|{arr.dtype.str}|{arr.shape}|".encode())
    h.update(arr.tobytes())
    path = folder / f"dxt1-{h.hexdigest()[:32]}.npy"
    hit = _cache_read(path)
    shape = dxt1.blocks_shape(arr.shape[1], arr.shape[0]) if arr.ndim == 3 else None
    if hit is not None and hit.shape == shape and hit.dtype.kind == "u":
        return hit
    blocks = dxt1.encode(arr, mode=mode)
    _cache_write(path, blocks)
    return blocks


def dxt1_mips(source_u8: np.ndarray, mode: str = "ideal"):
    """The stored DXT1 mip chain of a source image: each level box-filtered from the
    *uncompressed* source (:func:`quantized_mips`) and then compressed on its own, as
    texture tools write DDS files. Returns ``(float levels, blocks per level, u8 decode
    per level in mode)``; levels below 4 texels use the top-left texels of one block."""
    from . import dxt1

    floats, blocks, decoded = [], [], []
    for lv in quantized_mips(source_u8):
        h, w = lv.shape[:2]
        b = dxt1_encode(_pad4(lv), mode)
        floats.append(dxt1.decode_float(b, max(w, 4), max(h, 4))[:h, :w, :3])
        decoded.append(dxt1.decode(b, max(w, 4), max(h, 4), mode=mode, alpha=False)[:h, :w, :3])
        blocks.append(b)
    return floats, blocks, decoded


def mip_atlas(mips):
    """Every level of a mip chain in one flat texel array: ``(flat (N, C), offsets, widths,
    heights)``, so that a per-point level can be sampled in one vectorized gather."""
    levels = [m if m.ndim == 3 else m[..., None] for m in mips]
    sizes = np.array([m.shape[0] * m.shape[1] for m in levels], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
    flat = np.concatenate([m.reshape(-1, m.shape[2]) for m in levels])
    widths = np.array([m.shape[1] for m in levels], dtype=np.int64)
    heights = np.array([m.shape[0] for m in levels], dtype=np.int64)
    return flat, offsets, widths, heights


def _sample_levels(atlas, uv, level, filter, wrap):
    """:func:`sample` with a per-point mip level (same rules, level sizes per point)."""
    flat, offsets, widths, heights = atlas
    w = widths[level]
    h = heights[level]
    off = offsets[level]
    if filter == "nearest":
        x = _indices(np.floor(uv[:, 0] * w).astype(np.int64), w, wrap)
        y = _indices(np.floor(uv[:, 1] * h).astype(np.int64), h, wrap)
        return np.take(flat, off + y * w + x, axis=0)
    fx = uv[:, 0] * w - 0.5
    fy = uv[:, 1] * h - 0.5
    x0f = np.floor(fx)
    y0f = np.floor(fy)
    ax = (fx - x0f)[:, None]
    ay = (fy - y0f)[:, None]
    x0 = x0f.astype(np.int64)
    y0 = y0f.astype(np.int64)
    xa = _indices(x0, w, wrap)
    xb = _indices(x0 + 1, w, wrap)
    ya = _indices(y0, h, wrap) * w + off
    yb = _indices(y0 + 1, h, wrap) * w + off
    top = np.take(flat, ya + xa, axis=0)
    top += (np.take(flat, ya + xb, axis=0) - top) * ax
    bot = np.take(flat, yb + xa, axis=0)
    bot += (np.take(flat, yb + xb, axis=0) - bot) * ax
    top += (bot - top) * ay
    return top


def sample_mipmapped(mips, uv, lod, filter="bilinear", wrap="wrap", atlas=None) -> np.ndarray:
    """Trilinear: bilinear (or nearest) in the two levels around ``lod``, then lerp.
    ``atlas``: a precomputed :func:`mip_atlas` of ``mips`` (built here when not given)."""
    _check_choice(filter, FILTERS, "texture filter")
    _check_choice(wrap, WRAPS, "texture wrap")
    atlas = atlas if atlas is not None else mip_atlas(mips)
    top_level = len(atlas[1]) - 1
    lod = np.clip(np.asarray(lod, dtype=np.float64).reshape(-1), 0.0, float(top_level))
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    if not np.all(np.isfinite(uv)):
        raise TextureError("texture coordinates contain NaN or infinite values")
    lo = np.floor(lod).astype(np.int64)
    frac = (lod - lo)[:, None]
    a = _sample_levels(atlas, uv, lo, filter, wrap)
    b = _sample_levels(atlas, uv, np.minimum(lo + 1, top_level), filter, wrap)
    a += (b - a) * frac
    return a


# ----------------------------------------------------------------------------- sources


def checker(size=(64, 64), squares=8, colors=((1.0, 1.0, 1.0), (0.0, 0.0, 0.0))) -> np.ndarray:
    """A checkerboard (H, W, 3) float: ``squares`` squares along each side."""
    w, h = size
    ca, cb = (np.asarray(c, dtype=np.float64) for c in colors)
    x = np.arange(w) * squares // w
    y = np.arange(h) * squares // h
    odd = ((x[None, :] + y[:, None]) & 1).astype(bool)
    return np.where(odd[..., None], cb, ca)


def value_noise(size=(128, 128), seed=0, octaves=5, falloff=0.55) -> np.ndarray:
    """Seeded tiling fractal noise (H, W) in [0, 1]: octaves of bilinear-upsampled random
    lattices, each tiling (periodic), so the result tiles too."""
    w, h = size
    rng = np.random.default_rng(seed)
    total = np.zeros((h, w))
    amp, norm = 1.0, 0.0
    for o in range(octaves):
        cells = 4 << o
        lattice = rng.random((cells, cells))
        uv = np.stack(np.meshgrid((np.arange(w) + 0.5) / w, (np.arange(h) + 0.5) / h), -1)
        total += amp * sample(lattice, uv.reshape(-1, 2), "bilinear", "wrap").reshape(h, w)
        norm += amp
        amp *= falloff
    total /= norm
    lo, hi = total.min(), total.max()
    return (total - lo) / (hi - lo) if hi > lo else np.zeros_like(total)


def _skimage(name: str, where: str) -> np.ndarray:
    """A scikit-image sample photo, kept on disk after its first load (see
    :func:`cache_dir`): skimage's loader imports skimage.io and SciPy, ~3 s a process."""
    from importlib import metadata

    folder = cache_dir()
    path = None
    if folder is not None and name.isidentifier() and not name.startswith("_"):
        try:
            version = metadata.version("scikit-image")
        except metadata.PackageNotFoundError:
            version = None  # the loader below says what is missing
        if version is not None:
            path = folder / f"skimage-{version}-{name}.npy"
            hit = _cache_read(path)
            if hit is not None:
                return hit
    img = _skimage_load(name, where)
    if path is not None:
        _cache_write(path, img)
    return img


def _skimage_load(name: str, where: str) -> np.ndarray:
    import skimage.data

    fn = getattr(skimage.data, name, None)
    if fn is None or name.startswith("_") or not callable(fn):
        raise TextureError(
            f"{where}: skimage has no image {name!r} (e.g. brick, grass, "
            "gravel, astronaut, chelsea, coffee, rocket)"
        )
    try:
        img = fn()
    except Exception as exc:  # pragma: no cover - depends on skimage's data cache
        raise TextureError(f"{where}: cannot load skimage image {name!r}: {exc}") from None
    return np.asarray(img)


def _read_png(path: Path, where: str) -> np.ndarray:
    from PIL import Image

    if not path.exists():
        raise TextureError(f"{where}: texture file {str(path)!r} does not exist")
    try:
        with Image.open(path) as im:
            if path.suffix.lower() == ".dds":
                return np.asarray(im.convert("RGBA"))
            return np.asarray(im.convert("RGBA" if im.mode in ("RGBA", "LA", "P") else "RGB"))
    except OSError as exc:
        raise TextureError(
            f"{where}: {str(path)!r} is not an image Pillow can read ({exc})"
        ) from None


def to_u8(img) -> np.ndarray:
    """Any image array (bool, uint8, uint16, float) to uint8 (H, W, C), C in 1, 3, 4."""
    a = np.asarray(img)
    if a.dtype == np.bool_:
        a = a.astype(np.uint8) * 255
    elif a.dtype == np.uint16:
        a = (a >> 8).astype(np.uint8)
    elif a.dtype != np.uint8:
        a = np.floor(np.clip(a.astype(np.float64), 0, 1) * 255 + 0.5).astype(np.uint8)
    if a.ndim == 2:
        a = a[..., None]
    return a


def resize_u8(img_u8: np.ndarray, size) -> np.ndarray:
    from PIL import Image

    w, h = size
    c = img_u8.shape[2]
    mode = {1: "L", 3: "RGB", 4: "RGBA"}[c]
    im = Image.fromarray(img_u8[..., 0] if c == 1 else img_u8, mode)
    out = np.asarray(im.resize((w, h), Image.Resampling.LANCZOS))
    return out[..., None] if c == 1 else out


def _size(value, where) -> tuple[int, int]:
    if isinstance(value, int):
        value = [value, value]
    if (
        not isinstance(value, list | tuple)
        or len(value) != 2
        or not all(isinstance(v, int) and not isinstance(v, bool) for v in value)
        or not all(1 <= v <= MAX_TEXTURE_SIZE for v in value)
    ):
        raise TextureError(
            f"{where}.size: {value!r} must be [W, H], integers in 1..{MAX_TEXTURE_SIZE}"
        )
    return int(value[0]), int(value[1])


def _colour(value, where) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.shape != (3,) or not np.all((arr >= 0) & (arr <= 1)):
        raise TextureError(f"{where}: {value!r} must be [r, g, b] with each in [0, 1]")
    return arr


def dxt1_roundtrip(rgb_u8: np.ndarray, mode: str = "ideal"):
    """Encode RGB(A) uint8 texels as DXT1 and decode with the real-arithmetic palette.

    Returns ``(texels_float (H, W, 3), blocks, decoded_u8 (H, W, 3))``: the float golden
    texels, the blocks, and the integer decode in ``mode`` (what the RTL TMU produces).
    """
    from . import dxt1

    h, w = rgb_u8.shape[:2]
    rgb = rgb_u8[..., :3] if rgb_u8.shape[2] >= 3 else np.repeat(rgb_u8, 3, axis=2)
    blocks = dxt1_encode(rgb, mode)
    golden = dxt1.decode_float(blocks, w, h)[..., :3]
    decoded = dxt1.decode(blocks, w, h, mode=mode, alpha=False)[..., :3]
    return golden, blocks, decoded


_CACHE: dict = {}
_CACHE_MAX = 32


def load_texture(
    spec,
    base_dir: str | Path = ".",
    where: str = "texture",
    name: str = "",
    default_size=(256, 256),
) -> Texture:
    """Build a :class:`Texture` from a scene's texture spec; see :func:`_load_texture`.

    Results are cached per process by (spec, folder, file modification time): scene files
    that share a texture, and repeated loads of a scene, decode and DXT1-encode it once.
    The returned object is a shallow copy; its arrays are shared and must not be modified."""
    import copy
    import json

    try:
        key_spec = json.dumps(spec, sort_keys=True)
    except (TypeError, ValueError):
        key_spec = None
    if key_spec is None:
        return _load_texture(spec, base_dir, where, name, default_size)
    src = spec if isinstance(spec, str) else spec.get("source") if isinstance(spec, dict) else None
    stamp = None
    if isinstance(src, str) and ":" not in src and src.split(":")[0] not in PROCEDURAL:
        p = Path(src) if Path(src).is_absolute() else Path(base_dir) / src
        stamp = p.stat().st_mtime_ns if p.exists() else None
    key = (key_spec, str(Path(base_dir).resolve()), stamp, tuple(default_size))
    hit = _CACHE.get(key)
    if hit is None:
        hit = _load_texture(spec, base_dir, where, name, default_size)
        if len(_CACHE) >= _CACHE_MAX:
            _CACHE.pop(next(iter(_CACHE)))
        _CACHE[key] = hit
    tex = copy.copy(hit)
    tex.name = name or hit.name
    return tex


def _load_texture(
    spec,
    base_dir: str | Path = ".",
    where: str = "texture",
    name: str = "",
    default_size=(256, 256),
) -> Texture:
    """Build a :class:`Texture` from a scene's texture spec (a string or a dict).

    Dict keys: ``source`` (required), ``size`` [W, H] (resize; procedural default
    256x256), ``tint`` [r, g, b] (multiplies; grey photos become coloured), ``squares``
    and ``colors`` (checker), ``seed``/``octaves`` (noise), ``dxt1`` (false, true or a
    decoder mode name), ``filter``, ``wrap``, ``mipmap``. Errors name ``where``.
    """
    if isinstance(spec, str):
        spec = {"source": spec}
    if not isinstance(spec, dict):
        raise TextureError(f"{where}: must be a source string or an object, not {spec!r}")
    allowed = {
        "source",
        "size",
        "tint",
        "squares",
        "colors",
        "seed",
        "octaves",
        "dxt1",
        "filter",
        "wrap",
        "mipmap",
        "channels",
        "description",
        "invert",
        "contrast",
    }
    unknown = sorted(set(spec) - allowed)
    if unknown:
        raise TextureError(
            f"{where}: unknown field {unknown[0]!r}; allowed: {', '.join(sorted(allowed))}"
        )
    source = spec.get("source")
    if not isinstance(source, str) or not source:
        raise TextureError(f"{where}.source: must be a non-empty string, got {source!r}")
    size = _size(spec["size"], where) if "size" in spec else None
    flt = _check_choice(spec.get("filter", "bilinear"), FILTERS, f"{where}.filter")
    wrap = _check_choice(spec.get("wrap", "wrap"), WRAPS, f"{where}.wrap")

    kind, _, arg = source.partition(":")
    if kind == "skimage":
        img = to_u8(_skimage(arg, f"{where}.source"))
    elif kind in PROCEDURAL:
        w, h = size or default_size
        if kind == "checker":
            squares = spec.get("squares", int(arg) if arg.isdigit() else 8)
            if not isinstance(squares, int) or not (1 <= squares <= min(w, h)):
                raise TextureError(
                    f"{where}.squares: {squares!r} must be an integer in 1..{min(w, h)}"
                )
            colors = spec.get("colors", [[1, 1, 1], [0, 0, 0]])
            if not isinstance(colors, list) or len(colors) != 2:
                raise TextureError(f"{where}.colors: must be two [r, g, b] colours")
            cols = [_colour(c, f"{where}.colors[{k}]") for k, c in enumerate(colors)]
            img = to_u8(checker((w, h), squares, cols))
        elif kind == "noise":
            seed = spec.get("seed", 0)
            octaves = spec.get("octaves", 5)
            if not isinstance(seed, int) or not isinstance(octaves, int) or not (1 <= octaves <= 8):
                raise TextureError(f"{where}: seed must be an integer and octaves in 1..8")
            img = to_u8(value_noise((w, h), seed, octaves))
        elif kind == "gradient":
            g = np.linspace(0.0, 1.0, w)[None, :].repeat(h, 0)
            img = to_u8(np.stack([g, np.linspace(0, 1, h)[:, None].repeat(w, 1), 1 - g], -1))
        else:  # flat
            img = to_u8(np.ones((h, w, 3)))
        size = None  # already the requested size
    else:
        path = Path(source)
        if not path.is_absolute():
            path = Path(base_dir) / path
        if path.suffix.lower() == ".dds":
            return _load_dds(path, spec, where, name or source, flt, wrap)
        img = to_u8(_read_png(path, f"{where}.source"))
    if size is not None and (img.shape[1], img.shape[0]) != size:
        img = resize_u8(img, size)
    if spec.get("invert"):
        img = 255 - img
    if "contrast" in spec:
        k = spec["contrast"]
        if not isinstance(k, int | float) or not (0 < k <= 8):
            raise TextureError(f"{where}.contrast: {k!r} must be a number in (0, 8]")
        f = img.astype(np.float64) / 255.0
        img = to_u8(np.clip((f - f.mean()) * k + 0.5, 0, 1))
    if "tint" in spec:
        tint = _colour(spec["tint"], f"{where}.tint")
        if img.shape[2] == 1:
            img = np.repeat(img, 3, axis=2)
        f = img[..., :3].astype(np.float64) / 255.0 * tint
        img = to_u8(f)
    if img.shape[2] == 4:
        img = img[..., :3]  # alpha is not used by this pipeline (opaque surfaces)
    u8 = img
    texels = img.astype(np.float64) / 255.0
    blocks = None
    mode = None
    dx = spec.get("dxt1", False)
    if dx:
        from . import dxt1 as _dxt1  # noqa: F401  (import error surfaces here, named)

        mode = "ideal" if dx is True else dx
        modes = getattr(_dxt1, "DXT1_MODES", ())
        if mode not in modes:
            raise TextureError(f"{where}.dxt1: {dx!r} must be true or one of {', '.join(modes)}")
        rgb = u8 if u8.shape[2] == 3 else np.repeat(u8, 3, axis=2)
        if spec.get("mipmap", False):
            mips, mip_blocks, mip_u8 = dxt1_mips(rgb, mode)
            return Texture(
                texels=mips[0],
                name=name or source,
                filter=flt,
                wrap=wrap,
                u8=mip_u8[0],
                blocks=mip_blocks[0],
                dxt1_mode=mode,
                mips=mips,
                mip_u8=mip_u8,
                mip_blocks=mip_blocks,
            )
        texels, blocks, u8 = dxt1_roundtrip(rgb, mode)
        return Texture(
            texels=texels,
            name=name or source,
            filter=flt,
            wrap=wrap,
            u8=u8,
            blocks=blocks,
            dxt1_mode=mode,
            mip_u8=[u8],
            mip_blocks=[blocks],
        )
    mip_u8 = quantized_mips(u8) if spec.get("mipmap", False) else [u8]
    return Texture(
        texels=texels,
        name=name or source,
        filter=flt,
        wrap=wrap,
        u8=u8,
        mips=[lv.astype(np.float64) / 255.0 for lv in mip_u8] if len(mip_u8) > 1 else None,
        mip_u8=mip_u8,
    )


def _load_dds(path: Path, spec: dict, where: str, name: str, flt: str, wrap: str) -> Texture:
    """A DXT1 .dds file (TX's :mod:`model.dds`): the blocks are what the hardware reads, so
    the texels are their float decode and no option that would change them is allowed; the
    file's own mip levels become the mip chain when ``mipmap`` is set."""
    from . import dds, dxt1

    bad = sorted(
        set(spec)
        & {"size", "tint", "invert", "contrast", "dxt1", "squares", "colors", "seed", "octaves"}
    )
    if bad:
        raise TextureError(
            f"{where}.{bad[0]}: not allowed for a .dds texture (its DXT1 blocks are used as stored)"
        )
    if not path.exists():
        raise TextureError(f"{where}.source: texture file {str(path)!r} does not exist")
    try:
        tex = dds.read_dds(path)
    except dds.DDSError as exc:
        raise TextureError(f"{where}.source: {exc}") from None
    w, h = tex.width, tex.height
    texels = dxt1.decode_float(tex.levels[0], w, h)[..., :3]
    u8 = dxt1.decode(tex.levels[0], w, h, "ideal", alpha=False)[..., :3]
    mips = mip_u8 = None
    mip_blocks = [tex.levels[0]]
    if spec.get("mipmap", False):
        if len(tex.levels) > 1:
            mips = [
                dxt1.decode_float(lv, *tex.level_size(k))[..., :3]
                for k, lv in enumerate(tex.levels)
            ]
            mip_blocks = list(tex.levels)
            mip_u8 = [
                dxt1.decode(lv, *tex.level_size(k), "ideal", alpha=False)[..., :3]
                for k, lv in enumerate(tex.levels)
            ]
        else:
            # a file without mip levels: the chain is built and compressed as for sources
            mips, mip_blocks, mip_u8 = dxt1_mips(u8, "ideal")
            mips[0], mip_blocks[0], mip_u8[0] = texels, tex.levels[0], u8
    return Texture(
        texels=texels,
        name=name,
        filter=flt,
        wrap=wrap,
        u8=u8,
        blocks=tex.levels[0],
        dxt1_mode="ideal",
        mips=mips,
        mip_u8=mip_u8 if mip_u8 is not None else [u8],
        mip_blocks=mip_blocks,
    )


def grey(texels: np.ndarray) -> np.ndarray:
    """(H, W) luminance of a texture's texels (Rec. 601 weights), for height maps."""
    t = np.asarray(texels, dtype=np.float64)
    if t.ndim == 2:
        return t
    if t.shape[2] == 1:
        return t[..., 0]
    return t[..., :3] @ np.array([0.299, 0.587, 0.114])
