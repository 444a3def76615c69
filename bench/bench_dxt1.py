"""DXT1 figures: RTL decoder simulation speed (pysim, lanes 1 and 4; compiled engine if it
builds), integer-model decode and encoder speed, and the encoder's PSNR against Pillow's
own DXT1 encoder on real photographs.

Run: ``.venv/bin/python bench/bench_dxt1.py [--quick]``
"""

from __future__ import annotations

import argparse
import io
import sys
import time
from pathlib import Path

import numpy as np
from PIL import Image

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hdl.dxt1 import DXT1Decoder, request_words, texels_from_words  # noqa: E402
from model import dxt1  # noqa: E402
from sim.streams import run_streams  # noqa: E402

PHOTOS = ["astronaut", "chelsea", "coffee", "rocket", "brick", "grass", "gravel"]


def photo(name):
    from skimage import data

    img = getattr(data, name)()
    if img.ndim == 2:
        img = np.stack([img] * 3, axis=-1)
    return np.ascontiguousarray(img[..., :3])


def pillow_psnr(img):
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, "DDS", pixel_format="DXT1")
    buf.seek(0)
    with Image.open(buf) as im:
        return dxt1.psnr(np.asarray(im.convert("RGB")), img)


def requests(n, seed=0):
    rng = np.random.default_rng(seed)
    blocks = rng.integers(0, 1 << 63, n, dtype=np.uint64) * np.uint64(2)
    return blocks, rng.integers(0, 4, n), rng.integers(0, 4, n)


def bench_rtl(texels: int):
    print("RTL decoder simulation speed (random blocks, no gaps, all texels checked)")
    print(
        f"{'engine':10s} {'mode':7s} {'lanes':>5s} {'texels':>8s} {'cycles':>8s} "
        f"{'seconds':>8s} {'texels/s':>10s}"
    )
    for lanes in (1, 4):
        blocks, x, y = requests(texels)
        want = dxt1.palette(*dxt1.block_fields(blocks)[:2], "ideal")[
            np.arange(texels), dxt1.block_fields(blocks)[2][np.arange(texels), 4 * y + x]
        ]
        words = request_words(blocks, x, y, lanes)
        t0 = time.perf_counter()
        run = run_streams(DXT1Decoder("ideal", lanes), {"i": words}, {"o": len(words)})
        dt = time.perf_counter() - t0
        assert np.array_equal(texels_from_words(run.outputs["o"], lanes), want)
        print(
            f"{'pysim':10s} {'ideal':7s} {lanes:5d} {texels:8d} {run.cycles:8d} {dt:8.2f} "
            f"{texels / dt:10.0f}"
        )
    try:
        from sim.compiled import compile_component

        n = 1 << 20
        for lanes in (1, 4):
            blocks, x, y = requests(n, seed=1)
            words = request_words(blocks, x, y, lanes)
            t0 = time.perf_counter()
            model = compile_component(DXT1Decoder("ideal", lanes), f"dxt1_ideal_x{lanes}")
            build = time.perf_counter() - t0
            t0 = time.perf_counter()
            run = model.run({"i": words}, {"o": len(words)})
            dt = time.perf_counter() - t0
            got = texels_from_words(run.outputs["o"], lanes)
            c0, c1, codes = dxt1.block_fields(blocks)
            want = dxt1.palette(c0, c1, "ideal")[np.arange(n), codes[np.arange(n), 4 * y + x]]
            assert np.array_equal(got, want)
            print(
                f"{'compiled':10s} {'ideal':7s} {lanes:5d} {n:8d} {run.cycles:8d} {dt:8.2f} "
                f"{n / dt:10.0f}  (build/cache {build:.1f} s; run incl. file I/O)"
            )
    except Exception as exc:  # the compiled engine is optional here
        print(f"compiled engine: not measured ({type(exc).__name__}: {exc})")


def bench_model_and_encoder(names):
    img = photo("astronaut")
    h, w = img.shape[:2]
    blocks = dxt1.encode(img)
    t0 = time.perf_counter()
    reps = 5
    for _ in range(reps):
        dxt1.decode(blocks, w, h, "nvidia")
    dt = (time.perf_counter() - t0) / reps
    print(f"\ninteger model decode (nvidia): {w * h / dt / 1e6:.1f} MP/s")
    print("\nencoder (mode ideal) vs Pillow's DXT1 encoder, PSNR of the RGB decode")
    print(
        f"{'image':10s} {'size':>9s} {'akcel dB':>9s} {'Pillow dB':>9s} {'gain':>6s} "
        f"{'MP/s':>6s} {'3-col %':>7s}"
    )
    for name in names:
        img = photo(name)
        h, w = img.shape[:2]
        t0 = time.perf_counter()
        blocks = dxt1.encode(img)
        dt = time.perf_counter() - t0
        ours = dxt1.psnr(dxt1.decode(blocks, w, h), img)
        theirs = pillow_psnr(img)
        c0, c1, _ = dxt1.block_fields(blocks)
        three = 100 * np.count_nonzero(c0 <= c1) / c0.size
        print(
            f"{name:10s} {w:4d}x{h:<4d} {ours:9.2f} {theirs:9.2f} {ours - theirs:6.2f} "
            f"{w * h / dt / 1e6:6.2f} {three:7.1f}"
        )
    print("\nencoder optimizing for each decoder mode (coffee), PSNR decoded by that mode")
    img = photo("coffee")
    h, w = img.shape[:2]
    for mode in dxt1.DXT1_MODES:
        own = dxt1.psnr(dxt1.decode(dxt1.encode(img, mode), w, h, mode), img)
        print(f"  {mode:7s} {own:6.2f} dB")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer texels and photos")
    args = ap.parse_args()
    bench_rtl(4000 if args.quick else 40000)
    bench_model_and_encoder(PHOTOS[:2] if args.quick else PHOTOS)


if __name__ == "__main__":
    main()
