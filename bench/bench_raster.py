"""Golden rasterizer speed: fragments per second for meshes of many small triangles, with
and without the depth test, and whole hardware-level frames with AA.

Run: .venv/bin/python bench/bench_raster.py
Target (G2's demo budget): ~2-5k triangles x 4 AA passes at 640x480 well under 1 s.
"""

from __future__ import annotations

import time

import numpy as np

from model.aa import render_hw_scene
from model.hwscene import HwScene
from model.raster import rasterize_triangles, snap, visible_fragments


def mesh(rng, width, height, step):
    """A jittered grid triangulation covering the frame (every pixel covered once)."""
    xs = np.arange(-step, width + 2 * step, step, dtype=float)
    ys = np.arange(-step, height + 2 * step, step, dtype=float)
    gx, gy = np.meshgrid(xs, ys)
    gx += rng.uniform(-step / 5, step / 5, gx.shape)
    gy += rng.uniform(-step / 5, step / 5, gy.shape)
    a = np.stack([gx[:-1, :-1], gy[:-1, :-1]], -1).reshape(-1, 2)
    b = np.stack([gx[:-1, 1:], gy[:-1, 1:]], -1).reshape(-1, 2)
    c = np.stack([gx[1:, 1:], gy[1:, 1:]], -1).reshape(-1, 2)
    d = np.stack([gx[1:, :-1], gy[1:, :-1]], -1).reshape(-1, 2)
    return np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])


def best(fn, repeat=3):
    """Best-of CPU time of this process (the 2-core CI machines are shared: wall time
    measures the neighbours too); the wall time of the same run is printed beside it."""
    times = []
    for _ in range(repeat):
        w0, t0 = time.perf_counter(), time.process_time()
        out = fn()
        times.append((time.process_time() - t0, time.perf_counter() - w0))
    return min(times), out


def main():
    rng = np.random.default_rng(0)
    w, h = 640, 480
    print(f"golden rasterizer, {w}x{h}, best of 3 (CPU ms; wall ms in brackets)")
    print(f"{'case':44s} {'tris':>7s} {'frags in':>9s} {'cpu ms':>8s} {'wall':>8s} {'Mfrag/s':>8s}")
    cases = []
    for step in (24, 15, 8, 4):
        cases.append((f"mesh step {step} px, coverage only", mesh(rng, w, h, step), False))
    for step in (15, 8):
        cases.append((f"mesh step {step} px + 3 overlapping layers, depth", None, step))
    for name, tris, depth in cases:
        if tris is None:
            layers = [mesh(rng, w, h, depth) for _ in range(3)]
            tris = np.concatenate(layers)
            z = np.repeat(rng.uniform(0, 1, (3, 1, 1)), [len(x) for x in layers], axis=0)
            z = np.broadcast_to(z[:, :, 0], (len(tris), 3)).copy()
            xy = snap(tris)
            t, vis = best(lambda xy=xy, z=z: visible_fragments(xy, w, h, z=z))
            n = len(rasterize_triangles(xy, w, h))  # fragments through the depth test
        else:
            xy = snap(tris)
            t, f = best(lambda xy=xy: rasterize_triangles(xy, w, h))
            n = len(f)
        cpu, wall = t
        print(
            f"{name:44s} {len(tris):7d} {n:9d} {cpu * 1e3:8.1f} ({wall * 1e3:6.1f})"
            f" {n / cpu / 1e6:7.2f}"
        )

    print()
    print("render_hw_scene (Gouraud, depth test, AA passes), best of 3")
    import os

    print(f"  (load average now {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs)")
    for size in ((320, 240), (640, 480)):
        tris = mesh(rng, size[0], size[1], 12)
        n = len(tris)
        for aa in ("none", "rgss4", "ogss2", "grid16"):
            scene = HwScene(
                width=size[0],
                height=size[1],
                background=np.zeros(3),
                xy=tris,
                rgb=rng.uniform(0, 1, (n, 3, 3)),
                z=rng.uniform(0, 1, (n, 3)),
                aa=aa,
            )
            (cpu, wall), _ = best(lambda scene=scene: render_hw_scene(scene))
            print(
                f"  {size[0]}x{size[1]} {n:5d} tris aa={aa:7s} {cpu * 1e3:8.1f} ms CPU"
                f" ({wall * 1e3:.1f} ms wall)"
            )


if __name__ == "__main__":
    main()
