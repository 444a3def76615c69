"""Texture unit throughput: fragments per clock and cache hit rate on textured quads.

Three screen-aligned quads of ``--size`` x ``--size`` pixels, scanned in raster order as
the rasterizer does, each through pysim (:func:`sim.rtl_tmu.run_tmu`) with the memory
model at latency 6 and full bandwidth (one read per clock is all the port can use) and
at half bandwidth (0.5 words per clock):

- magnified: a 256x256 texture, 4 pixels per texel (bilinear, mip off);
- 1:1: one texel per pixel (bilinear, mip off);
- minified: 4 texels per pixel, lod 2.3, trilinear (levels 2 and 3).

Every run is also checked against the integer model. Run:
``.venv/bin/python bench/bench_tmu.py [--size N] [--fmt rgba|dxt1|both]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hdl.tmu import TextureUnit  # noqa: E402
from model import dxt1, tmu_int  # noqa: E402
from model.tmu_int import TmuConfig  # noqa: E402
from sim.memory import MemoryConfig  # noqa: E402
from sim.rtl_tmu import run_tmu  # noqa: E402

LW = LH = 8  # 256 x 256 texture


def texture(fmt: int) -> np.ndarray:
    from skimage import data

    img = data.astronaut()[:256, :256]
    levels = []
    cur = img.astype(np.float64)
    for _ in range(LW + 1):
        u8 = np.clip(np.round(cur), 0, 255).astype(np.uint8)
        if fmt == 1:
            levels.append(np.concatenate([u8, np.full(u8.shape[:2] + (1,), 255, np.uint8)], -1))
        else:
            h, w = u8.shape[:2]
            pad = np.zeros((max(4, h), max(4, w), 3), np.uint8)
            pad[:h, :w] = u8
            pad[h:, :w] = u8[-1:]
            pad[:, w:] = pad[:, w - 1 : w]
            levels.append(dxt1.encode(pad, refine=0, search=0))
        if cur.shape[0] > 1:
            cur = 0.25 * (cur[0::2, 0::2] + cur[1::2, 0::2] + cur[0::2, 1::2] + cur[1::2, 1::2])
    return tmu_int.texture_words(levels, fmt)


def quad(size: int, texels_per_pixel: float, lod: float):
    """Raster-order pixel centres of a size x size quad starting at texel (8.25, 16.25)."""
    y, x = np.mgrid[0:size, 0:size]
    tx = 8.25 + (x.reshape(-1) + 0.5) * texels_per_pixel
    ty = 16.25 + (y.reshape(-1) + 0.5) * texels_per_pixel
    u = np.floor(tx / (1 << LW) * (1 << 24)).astype(np.int64)
    v = np.floor(ty / (1 << LH) * (1 << 24)).astype(np.int64)
    n = len(u)
    level = np.full(n, int(lod))
    frac = np.full(n, int(round((lod - int(lod)) * 256)))
    return u, v, level, frac


SCENES = (
    ("magnified 4:1", 0.25, 0.0, 0),
    ("1:1", 1.0, 0.0, 0),
    ("minified trilinear", 4.0, 2.3, 2),
)
MEMORIES = (
    ("latency 6", MemoryConfig(latency=6, words_per_clock=2.0)),
    ("latency 6, half bandwidth", MemoryConfig(latency=6, words_per_clock=0.5)),
)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=32, help="quad size in pixels (default 32)")
    ap.add_argument("--fmt", choices=("rgba", "dxt1", "both"), default="both")
    ap.add_argument("--queue", type=int, default=16, help="lookup queue depth (default 16)")
    ap.add_argument("--lines", type=int, default=64, help="cache lines (default 64)")
    args = ap.parse_args(argv)
    fmts = {"rgba": [1], "dxt1": [0], "both": [0, 1]}[args.fmt]
    print(
        f"texture unit, {args.size}x{args.size} pixel quads, 256x256 texture, "
        f"{args.lines}-line cache, {args.queue}-entry lookup queue"
    )
    print(
        f"{'format':7} {'scene':20} {'memory':26} {'frag/clk':>8} {'steady':>6} {'hit rate':>8} "
        f"{'reads/frag':>10} {'cycles':>7} {'sim s':>6}"
    )
    for fmt in fmts:
        words = texture(fmt)
        for name, tpp, lod, mip in SCENES:
            u, v, level, frac = quad(args.size, tpp, lod)
            cfg = TmuConfig(lw=LW, lh=LH, fmt=fmt, filter=1, mip=mip, max_level=LW)
            want = tmu_int.sample(words, cfg, u, v, level, frac)
            for mname, mcfg in MEMORIES:
                t0 = time.time()
                dut = TextureUnit(cache_lines=args.lines, queue_depth=args.queue)
                run = run_tmu(words, cfg, u, v, level, frac, memory=mcfg, dut=dut)
                dt = time.time() - t0
                assert np.array_equal(run.rgba, want), "RTL differs from the integer model"
                c = run.counters
                span = run.cycles
                n = len(u)
                # from the first output to the last: without the pipeline's fill and drain
                steady = (n - 1) / max(1, run.out_cycles[-1] - run.out_cycles[0])
                hits, misses = c["cache_hits"], c["cache_misses"]
                # cache hit rate: distinct footprint lines found present
                print(
                    f"{('DXT1', 'RGBA')[fmt]:7} {name:20} {mname:26} {n / span:8.3f} {steady:6.3f} "
                    f"{hits / max(1, hits + misses):8.3f} {c['mem_reads'] / n:10.3f} "
                    f"{span:7d} {dt:6.1f}"
                )


if __name__ == "__main__":
    main()
