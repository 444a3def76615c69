"""The files every ``akcel render --backend rtl`` run writes, in one place.

``DIR/frame.png`` (the RTL's frame), ``DIR/golden.png`` (the float golden model),
``DIR/diff.png`` (heatmap) and ``DIR/report.json`` with at least ``psnr_db``,
``max_abs_error`` and ``cycles`` at its top level (and the same fields flattened into
``DIR/report.csv``). Each RTL path returns a
:class:`RenderResult`; :func:`write_render` turns it into those files.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .compare import compare_images, diff_heatmap, save_png, to_u8


@dataclass
class RenderResult:
    frame: np.ndarray  #: uint8 H x W x 3, what the RTL (or fixed model) produced
    golden: np.ndarray  #: float or uint8 H x W x 3, the float golden model
    cycles: int  #: total simulated clock cycles
    backend: str = "rtl"
    engine: str = "pysim"
    scene: str = ""
    #: anything else the path measured: per-block busy/stall counts, fragments, passes...
    extra: dict = field(default_factory=dict)
    #: optional extra images to write, name -> uint8 frame (e.g. "pass0.png")
    images: dict = field(default_factory=dict)


def _jsonable(v):
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.floating):
        v = float(v)
    if isinstance(v, float) and math.isinf(v):
        return "inf"
    if isinstance(v, np.ndarray):
        return v.tolist()
    return v


def write_render(result: RenderResult, out_dir: str | Path) -> dict:
    """Write frame, golden, diff and report; return the report dict."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    frame = to_u8(result.frame)
    golden = to_u8(result.golden)
    stats = compare_images(frame, golden)
    save_png(out / "frame.png", frame)
    save_png(out / "golden.png", golden)
    save_png(out / "diff.png", diff_heatmap(frame, golden))
    for name, img in result.images.items():
        save_png(out / name, img)
    report = {
        "scene": result.scene,
        "backend": result.backend,
        "engine": result.engine,
        "width": int(frame.shape[1]),
        "height": int(frame.shape[0]),
        "psnr_db": stats["psnr_db"],
        "max_abs_error": stats["max_abs_error"],
        "max_abs_error_rgb": stats["max_abs_error_rgb"],
        "differing_pixels": stats["differing_pixels"],
        "cycles": int(result.cycles),
        **result.extra,
    }
    (out / "report.json").write_text(json.dumps(_jsonable(report), indent=2) + "\n")
    (out / "report.csv").write_text(report_csv(_jsonable(report)))
    return report


def report_csv(report: dict) -> str:
    """The report as ``key,value`` CSV rows, nested keys joined with dots
    (``memory.clients.depth.reads``), lists as ``key.0``, ``key.1``..."""
    rows = ["key,value"]

    def walk(prefix, v):
        if isinstance(v, dict):
            for k, x in v.items():
                walk(f"{prefix}.{k}" if prefix else str(k), x)
        elif isinstance(v, list):
            for k, x in enumerate(v):
                walk(f"{prefix}.{k}", x)
        else:
            text = "" if v is None else str(v)
            if any(c in text for c in ',"\n'):
                text = '"' + text.replace('"', '""') + '"'
            rows.append(f"{prefix},{text}")

    walk("", report)
    return "\n".join(rows) + "\n"
