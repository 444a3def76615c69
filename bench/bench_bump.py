"""Bump/lighting unit figures: simulation speed (fragments per second: integer model,
pysim RTL, compiled RTL when available), latency and multiplier count per configuration,
and the measured error against the float golden model per term.

Run: .venv/bin/python bench/bench_bump.py [--quick]
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hdl.lighting import LightingUnit  # noqa: E402
from hdl.registry import get_block  # noqa: E402
from model import lighting_int as li  # noqa: E402
from model.lighting import Material, phong_terms  # noqa: E402
from sim.rtl_bump import config_setup, pack_config, pack_fragments, unpack_outputs  # noqa: E402
from sim.streams import run_streams  # noqa: E402

LSB17 = 2.0**-17


def vectors(rng, shape, lo=0.3, hi=1.99):
    v = rng.normal(size=(*shape, 3))
    v /= np.abs(v).max(axis=-1, keepdims=True)
    return li.VEC_IN.to_raw(v * rng.uniform(lo, hi, (*shape, 1)))


def unit_texels(rng, n):
    """A realistic normal map: unit normals within 60 degrees of +z, as 8-bit texels."""
    from model.bump import encode_normal_u8

    v = rng.normal(size=(n, 3))
    v[:, 2] = np.abs(v[:, 2]) + 1.2
    return encode_normal_u8(v / np.linalg.norm(v, axis=1, keepdims=True))


def config(rng, k, h):
    return li.LightingConfig.from_float(
        ambient=rng.uniform(0, 0.3, 3),
        light_rgb=rng.uniform(0, 1, (k, 3)),
        mat_ambient=rng.uniform(0, 1, 3),
        mat_diffuse=rng.uniform(0, 1, 3),
        mat_specular=rng.uniform(0, 1, 3),
        shininess=h,
    )


def errors(n=100_000):
    print(
        "error against the float golden model (model.lighting), random inputs, "
        f"{n} fragments x 2 lights per row, reflectances and light colours in [0, 1]"
    )
    print(
        f"{'model':6s} {'h':>4s} {'N.L LSB17':>10s} {'spec LSB8':>10s} {'colour max':>10s} "
        f"{'colour != golden':>17s}"
    )
    rng = np.random.default_rng(0)
    for specular in li.SPECULAR_MODELS:
        for h in (1, 16, 64, 128, 255):
            cfg = config(rng, 2, h)
            L, V = vectors(rng, (n, 2)), vectors(rng, (n,))
            tex = rng.integers(0, 256, (n, 3))
            r = li.light_fragments(cfg, L, V, texel=tex, specular=specular)
            f = cfg.to_float()
            N = li.expand_texel(tex) / 65536.0
            mat = Material(f["mat_ambient"], f["mat_diffuse"], f["mat_specular"], 1.0)
            ndotl, spec1 = phong_terms(N, L / 65536.0, V / 65536.0, specular, 1.0)
            spec = np.where(spec1 > 0, spec1**h, 0.0)
            base = mat.ambient * f["ambient"] + (ndotl @ f["light_rgb"]) * mat.diffuse
            col = np.clip(base + (spec @ f["light_rgb"]) * mat.specular, 0, 1)
            gold = np.floor(col * 255 + 0.5)
            d = np.abs(r.color - gold)
            print(
                f"{specular:6s} {h:4d} {np.abs(r.ndotl * LSB17 - ndotl).max() / LSB17:10.2f} "
                f"{np.abs(r.spec * LSB17 - spec).max() * 255:10.3f} {int(d.max()):10d} "
                f"{100 * np.mean(d.max(axis=1) > 0):16.2f}%"
            )
    # what not renormalizing costs: the iterator interpolates unit vertex vectors, so a
    # fragment halfway between two vertices whose vectors are theta apart sees a vector
    # of length cos(theta/2); the normal-map texel is not unit either (8-bit rounding)
    cfg = li.LightingConfig.from_float(
        ambient=0,
        light_rgb=[[1, 1, 1]],
        mat_ambient=0,
        mat_diffuse=1,
        mat_specular=0.5,
        shininess=16,
    )
    print(
        "no renormalization (model what-if), L and V halfway between two unit vectors "
        "theta apart, blinn h=16:"
    )
    for theta in (0, 10, 30, 60, 90):
        a = rng.normal(size=(n, 3))
        a /= np.linalg.norm(a, axis=1, keepdims=True)
        # a second unit vector theta away from a, in a random direction
        p = np.cross(a, rng.normal(size=(n, 3)))
        p /= np.linalg.norm(p, axis=1, keepdims=True)
        t = np.radians(theta)
        b = a * np.cos(t) + p * np.sin(t)
        vecs = [(a + b) / 2]
        a2 = np.tile([0.0, 0.0, 1.0], (n, 1))
        p2 = np.cross(a2, rng.normal(size=(n, 3)))
        p2 /= np.linalg.norm(p2, axis=1, keepdims=True)
        vecs.append((a2 + a2 * np.cos(t) + p2 * np.sin(t)) / 2)
        L = li.VEC_IN.to_raw(vecs[0][:, None, :])
        V = li.VEC_IN.to_raw(vecs[1])
        tex = unit_texels(rng, n)
        good = li.light_fragments(cfg, L, V, texel=tex, specular="blinn")
        bad = li.light_fragments(cfg, L, V, texel=tex, specular="blinn", renormalize_inputs=False)
        diff = np.abs(good.color.astype(int) - bad.color)
        mse = max(np.mean(diff.astype(float) ** 2), 1e-12)
        print(
            f"  theta {theta:3d} deg (|v| = {np.cos(t / 2):.3f}): colour error max "
            f"{diff.max():3d} LSB, mean {diff.mean():5.2f} LSB, PSNR "
            f"{10 * np.log10(255**2 / mse):5.1f} dB against the renormalizing unit"
        )


def speed(quick: bool):
    rng = np.random.default_rng(1)
    n_model = 200_000
    cfg = config(rng, 2, 32)
    L, V = vectors(rng, (n_model, 2)), vectors(rng, (n_model,))
    tex = rng.integers(0, 256, (n_model, 3))
    t = time.perf_counter()
    li.light_fragments(cfg, L, V, texel=tex, specular="phong")
    dt = time.perf_counter() - t
    print(f"integer model: {n_model / dt:,.0f} fragments/s (phong, 2 lights, vectorized NumPy)")
    n = 200 if quick else 1000
    print(
        f"{'unit':34s} {'latency':>7s} {'DSPs':>4s} {'LUT x':>5s} {'pysim frag/s':>12s} "
        f"{'compiled frag/s':>15s}"
    )
    forms = [(2, sp, so, None) for sp in li.SPECULAR_MODELS for so in li.NORMAL_SOURCES]
    reg = get_block("bump").params  # the registry's LFE5U-25F form
    forms.append((reg["n_lights"], "phong", "map", reg["dsp_budget"]))
    cfgs = {2: cfg, 1: config(rng, 1, 32)}
    for k, specular, source, budget in forms:
        unit = LightingUnit(k, specular, source, dsp_budget=budget)
        kw = {"texel": tex[:n]} if source == "map" else {"heights": rng.integers(0, 256, (n, 4))}
        Lk = L[:n, :k]
        words = pack_fragments(unit, Lk, V[:n], **kw)
        ref = li.light_fragments(cfgs[k], Lk, V[:n], specular=specular, **kw)
        t = time.perf_counter()
        run = run_streams(unit, {"i": words}, {"o": n}, setup=config_setup(unit, cfgs[k]))
        dt = time.perf_counter() - t
        assert np.array_equal(unpack_outputs(unit, run.outputs["o"])["color"], ref.color)
        comp = "n/a"
        try:
            from sim.compiled import compile_component

            model = compile_component(unit, f"lighting_{specular}_{source}_{k}_{budget}")
            nc = 200_000
            idx = np.arange(nc) % n
            t = time.perf_counter()
            crun = model.run(
                {"i": [words[i] for i in idx]},
                {"o": nc},
                config={"regs": pack_config(unit, cfgs[k])},
            )
            cdt = time.perf_counter() - t
            got = unpack_outputs(unit, crun.outputs["o"])["color"]
            assert np.array_equal(got, ref.color[idx])
            comp = f"{nc / cdt:,.0f}"
        except Exception as exc:  # the compiled engine is optional here
            comp = f"n/a ({type(exc).__name__})"
        name = f"{specular} {source} x{k} light{'s' if k > 1 else ''}"
        if budget is not None:
            name += f" dsp_budget={budget}"
        print(
            f"{name:34s} {unit.latency:7d} {unit.multipliers:4d} "
            f"{len(unit.fabric_multipliers):5d} {n / dt:12,.0f} {comp:>15s}"
        )


if __name__ == "__main__":
    quick = "--quick" in sys.argv
    speed(quick)
    errors(20_000 if quick else 100_000)
