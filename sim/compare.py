"""Image comparison: PSNR, per-channel maximum error, differing pixels, diff heatmaps.

Used by ``akcel compare`` and by every ``akcel render --backend rtl`` run.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image


class ImageError(ValueError):
    """An image cannot be compared (missing, unreadable, mismatched size)."""


def load_rgb(path: str | Path) -> np.ndarray:
    """Read a PNG (or any Pillow image) as uint8 RGB, H x W x 3."""
    path = Path(path)
    if not path.exists():
        raise ImageError(f"{path}: no such file")
    try:
        with Image.open(path) as im:
            return np.asarray(im.convert("RGB"), dtype=np.uint8)
    except OSError as exc:
        raise ImageError(f"{path}: not an image Pillow can read ({exc})") from None


def to_u8(frame: np.ndarray) -> np.ndarray:
    """A float frame in [0, 1] to uint8 (round to nearest); uint8 frames pass through."""
    frame = np.asarray(frame)
    if frame.dtype == np.uint8:
        return frame
    return np.clip(np.floor(np.asarray(frame, dtype=np.float64) * 255.0 + 0.5), 0, 255).astype(
        np.uint8
    )


def compare_images(a: np.ndarray, b: np.ndarray) -> dict:
    """Compare two uint8 RGB frames of the same size.

    Returns ``psnr_db`` (``inf`` when identical), ``max_abs_error`` (over all channels),
    ``max_abs_error_rgb`` (per channel), ``mean_abs_error``, ``differing_pixels`` and
    ``pixels``.
    """
    a = to_u8(a)
    b = to_u8(b)
    if a.shape != b.shape:
        raise ImageError(f"sizes differ: {a.shape[1]}x{a.shape[0]} vs {b.shape[1]}x{b.shape[0]}")
    d = np.abs(a.astype(np.int16) - b.astype(np.int16))
    mse = float(np.mean(d.astype(np.float64) ** 2))
    psnr = float("inf") if mse == 0 else 10.0 * np.log10(255.0**2 / mse)
    per = d.reshape(-1, d.shape[-1]).max(axis=0) if d.size else np.zeros(3, int)
    return {
        "psnr_db": psnr,
        "max_abs_error": int(d.max()) if d.size else 0,
        "max_abs_error_rgb": [int(v) for v in per],
        "mean_abs_error": float(d.mean()) if d.size else 0.0,
        "differing_pixels": int(np.count_nonzero(d.max(axis=-1))),
        "pixels": int(a.shape[0] * a.shape[1]),
    }


def diff_heatmap(a: np.ndarray, b: np.ndarray, scale: float | None = None) -> np.ndarray:
    """A uint8 RGB heatmap of the per-pixel maximum channel error.

    Black: identical. The colour runs blue -> green -> yellow -> red up to ``scale``
    (default: the largest error, at least 4 LSB, so that 1-LSB noise stays visible but
    dim). A 1-pixel-high bar is not drawn: the scale is stated in the report instead.
    """
    d = np.abs(to_u8(a).astype(np.int16) - to_u8(b).astype(np.int16)).max(axis=-1)
    top = float(scale if scale is not None else max(4, int(d.max()) if d.size else 4))
    t = np.clip(d / top, 0.0, 1.0)
    # piecewise-linear colour map; zero stays black so identical regions read as "no error"
    stops = np.array([0.0, 0.25, 0.5, 0.75, 1.0])
    cols = np.array([[0, 0, 0], [0, 0, 255], [0, 200, 0], [255, 255, 0], [255, 0, 0]], float)
    rgb = np.stack([np.interp(t, stops, cols[:, c]) for c in range(3)], axis=-1)
    rgb[d == 0] = 0
    return rgb.astype(np.uint8)


def save_png(path: str | Path, frame: np.ndarray, compress_level: int = 3) -> None:
    """Write ``frame`` (uint8, or float in [0, 1]) as an RGB PNG. zlib level 3, not
    Pillow's 6: a 640x480 frame encodes ~3x faster for ~12% more bytes (same pixels)."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(to_u8(frame)).save(path, compress_level=compress_level)


def format_summary(stats: dict) -> str:
    psnr = stats["psnr_db"]
    ps = "inf (identical)" if psnr == float("inf") else f"{psnr:.2f} dB"
    r, g, b = stats["max_abs_error_rgb"]
    return (
        f"PSNR {ps}; max abs error {stats['max_abs_error']} (R {r}, G {g}, B {b}); "
        f"{stats['differing_pixels']} of {stats['pixels']} pixels differ"
    )
