"""Golden-model speed: the demo scene at 320x240 and 640x480 with its 4x rotated-grid AA.

Run: .venv/bin/python bench/bench_golden.py [--repeat N]
Prints the scene load time (textures decoded, DXT1-encoded, normal maps built) and the
render time (geometry, raster, shading, texture, 4 AA passes) separately, as wall-clock
and as CPU time of this process (the figure that does not depend on what else runs on the
machine: the model is single-threaded NumPy); the issue's target is under 2 s for
640x480 4x AA on the project's 2-core machine.
"""

from __future__ import annotations

import argparse
import time

from model.pipeline import fragments, prepare, render_golden
from model.scenes import load_scene
from model.shading import shade_fragments


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="renders per size (best is kept)")
    args = ap.parse_args()
    print("golden model, scene 'demo', AA rgss4 (4 accumulation passes)")
    for size in ((320, 240), (640, 480)):
        t0 = time.perf_counter()
        scene = load_scene("demo", size=size, aa="rgss4")
        load = time.perf_counter() - t0
        best = best_cpu = float("inf")
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            c0 = time.process_time()
            golden = render_golden(scene)
            best_cpu = min(best_cpu, time.process_time() - c0)
            best = min(best, time.perf_counter() - t0)
        # one pass split by stage, to see where the time goes
        t0 = time.perf_counter()
        prep = prepare(scene)
        t1 = time.perf_counter()
        fr = fragments(scene, (0.125, 0.375), 1, prep)
        t2 = time.perf_counter()
        shade_fragments(scene, fr)
        t3 = time.perf_counter()
        w, h = size
        mpix = w * h * 4 / best / 1e6
        print(
            f"{w}x{h}: load {load:.2f} s, render {best:.3f} s wall, {best_cpu:.3f} s CPU "
            f"(best of {args.repeat}), "
            f"{mpix:.2f} M samples/s; {scene.num_triangles} triangles, "
            f"{len(fr)} fragments/pass; one pass: prepare {t1 - t0:.3f} s, "
            f"fragments {t2 - t1:.3f} s, shading {t3 - t2:.3f} s; "
            f"target < 2 s: {'met' if best < 2.0 else 'NOT met'} (wall)"
        )
        assert golden.frame.shape == (h, w, 3)


if __name__ == "__main__":
    main()
