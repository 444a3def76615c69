"""Golden anti-aliasing: patterns, resolves, and coverage fractions computed analytically."""

from fractions import Fraction

import numpy as np
import pytest

from model.aa import (
    AA_MODES,
    AAError,
    aa_pattern,
    box_downsample,
    render_hw_scene,
    render_with_aa,
    resolve_passes,
)
from model.errors import AkcelError
from model.hwscene import HwScene
from model.raster import render_hw_pass


def white_polygon_scene(tris, width, height, aa):
    tris = np.asarray(tris, float)
    return HwScene(
        width=width,
        height=height,
        background=np.zeros(3),
        xy=tris,
        rgb=np.ones((len(tris), 3, 3)),
        z=None,
        aa=aa,
    )


def rect(x0, y0, x1, y1):
    return [[(x0, y0), (x1, y0), (x1, y1)], [(x0, y0), (x1, y1), (x0, y1)]]


def test_pattern_offsets_are_the_documented_ones():
    r4 = aa_pattern("rgss4")
    assert r4.kind == "accum" and r4.scale == 1 and r4.passes == 4
    assert r4.offsets.tolist() == [
        [-1 / 8, -3 / 8],
        [3 / 8, -1 / 8],
        [-3 / 8, 1 / 8],
        [1 / 8, 3 / 8],
    ]
    # a 4-rooks pattern: every sample has its own column and row
    assert len(set(r4.offsets[:, 0])) == 4 and len(set(r4.offsets[:, 1])) == 4
    assert aa_pattern("rgss2").offsets.tolist() == [[-0.25, -0.25], [0.25, 0.25]]
    g4 = aa_pattern("grid4").offsets
    assert sorted(map(tuple, g4)) == [(-0.25, -0.25), (-0.25, 0.25), (0.25, -0.25), (0.25, 0.25)]
    g16 = aa_pattern("grid16").offsets
    assert g16.shape == (16, 2) and sorted(set(g16[:, 0])) == [-0.375, -0.125, 0.125, 0.375]
    assert len(set(map(tuple, g16))) == 16
    og = aa_pattern("ogss2")
    assert og.kind == "ogss" and og.scale == 2 and og.offsets.tolist() == [[0.0, 0.0]]
    no = aa_pattern("none")
    assert no.kind == "none" and no.scale == 1 and no.offsets.tolist() == [[0.0, 0.0]]
    # every fixed pattern is centred and point-symmetric (moving the scene by +o or sampling
    # at +o gives the same set of samples)
    for mode in ("rgss2", "rgss4", "grid4", "grid16"):
        off = aa_pattern(mode).offsets
        assert np.allclose(off.mean(axis=0), 0)
        assert sorted(map(tuple, off)) == sorted(map(tuple, -off))


def test_jitter_patterns_are_seeded_quantized_and_in_range():
    a = aa_pattern("jitter64", seed=1).offsets
    b = aa_pattern("jitter64", seed=1).offsets
    c = aa_pattern("jitter64", seed=2).offsets
    assert a.shape == (64, 2) and np.array_equal(a, b) and not np.array_equal(a, c)
    assert a.min() >= -0.5 and a.max() < 0.5
    assert np.array_equal(a * 16, np.round(a * 16))  # 3.4 fixed point
    assert aa_pattern("jitter1").passes == 1 and aa_pattern("jitter256").passes == 256
    assert "jitterN" in AA_MODES


@pytest.mark.parametrize("mode", ["msaa4", "jitter0", "jitter257", "jitter", "RGSS4", "ogss3", ""])
def test_unknown_modes_list_the_valid_ones(mode):
    with pytest.raises(AAError, match="rgss4|1..256") as exc:
        aa_pattern(mode)
    assert isinstance(exc.value, AkcelError)


def test_box_downsample_and_resolve():
    big = np.arange(4 * 6 * 2, dtype=float).reshape(4, 6, 2)
    small = box_downsample(big, 2)
    assert small.shape == (2, 3, 2)
    assert small[1, 2, 1] == np.mean(big[2:4, 4:6, 1])
    with pytest.raises(AAError):
        box_downsample(big, 4)
    passes = [np.full((2, 2, 3), v) for v in (0.0, 0.25, 1.0)]
    assert np.allclose(resolve_passes(passes), 1.25 / 3)
    with pytest.raises(AAError):
        resolve_passes(np.zeros((0, 2, 2, 3)))


# t: where the edge passes relative to the pixel centre of the test column, on the 1/16 grid
# and never on a sample (no ties), so each fraction follows from the offsets alone
T_SIXTEENTHS = [-7, -5, -3, -1, 1, 3, 5, 7]


@pytest.mark.parametrize("mode", ["rgss4", "rgss2", "grid4", "grid16", "jitter8"])
@pytest.mark.parametrize("axis", ["x", "y"])
def test_half_plane_edge_gives_the_analytic_coverage_fractions(mode, axis):
    """A white half-plane whose edge crosses column (row) 8 at centre + t: that pixel's value
    is the fraction of passes whose moved edge lies beyond the centre, #(t + o > 0) / N."""
    offsets = aa_pattern(mode).offsets
    seen = set()
    for t16 in T_SIXTEENTHS:
        e = 8.5 + t16 / 16
        tris = rect(-20, -20, e, 40) if axis == "x" else rect(-20, -20, 40, e)
        scene = white_polygon_scene(np.array(tris), 16, 16, mode)
        frame = render_hw_scene(scene).frame[..., 0]
        line = frame[5, :] if axis == "x" else frame[:, 5]
        o = offsets[:, 0 if axis == "x" else 1]
        want = Fraction(int(np.sum(t16 / 16 + o > 0)), len(o))
        assert line[8] == float(want), (t16, line)
        assert np.all(line[:7] == 1.0) and np.all(line[10:] == 0.0)
        seen.add(want)
    if mode == "rgss4":
        assert seen == {Fraction(k, 4) for k in range(5)}


def test_slanted_half_plane_under_rgss4_matches_exact_sample_counting():
    """A slanted edge: count, with exact rational arithmetic, the samples (pixel centre minus
    the pass offset) strictly left of the line; compare with the rendered fractions."""
    p = np.array([5.0 + 3 / 16, -8.0])  # the edge runs from p to q
    q = np.array([11.0 + 5 / 16, 40.0])
    tris = [[p, q, (-30.0, 40.0)], [p, (-30.0, 40.0), (-30.0, -8.0)]]
    scene = white_polygon_scene(np.array(tris), 16, 16, "rgss4")
    frame = render_hw_scene(scene).frame[..., 0]
    P = [Fraction(v).limit_denominator(16) for v in p]
    Q = [Fraction(v).limit_denominator(16) for v in q]
    want = np.zeros((16, 16))
    fractions = set()
    for y in range(16):
        for x in range(16):
            n = 0
            for ox, oy in aa_pattern("rgss4").offsets:
                sx = Fraction(x) + Fraction(1, 2) - Fraction(ox)
                sy = Fraction(y) + Fraction(1, 2) - Fraction(oy)
                side = (Q[0] - P[0]) * (sy - P[1]) - (Q[1] - P[1]) * (sx - P[0])
                assert side != 0  # no sample exactly on the edge
                n += side > 0  # the interior (x -> -inf) side
            want[y, x] = n / 4
            fractions.add(n)
    assert np.array_equal(frame, want)
    assert fractions == {0, 1, 2, 3, 4}


def test_ogss2_samples_a_2x2_ordered_grid():
    for t16 in T_SIXTEENTHS:
        e = 8.5 + t16 / 16
        scene = white_polygon_scene(np.array(rect(-20, -20, e, 40)), 16, 8, "ogss2")
        g = render_hw_scene(scene, keep_passes=True)
        assert g.passes[0].shape == (16, 32, 3)
        line = g.frame[3, :, 0]
        want = sum(8 + s < e for s in (0.25, 0.75)) / 2
        assert line[8] == want and np.all(line[:8] == 1) and np.all(line[9:] == 0)


def test_accumulation_frame_is_the_mean_of_its_passes():
    rng = np.random.default_rng(4)
    scene = HwScene(
        width=24,
        height=16,
        background=np.array([0.1, 0.2, 0.3]),
        xy=rng.uniform(-4, 28, (6, 3, 2)),
        rgb=rng.uniform(0, 1, (6, 3, 3)),
        z=rng.uniform(0, 1, (6, 3)),
        aa="jitter8",
    )
    g = render_hw_scene(scene, keep_passes=True)
    offsets = aa_pattern("jitter8").offsets
    assert len(g.passes) == 8
    for off, p in zip(offsets, g.passes, strict=True):
        assert np.array_equal(p, render_hw_pass(scene, offset=off))
    assert np.allclose(g.frame, np.mean(g.passes, axis=0))
    assert g.frame.min() >= 0 and g.frame.max() <= 1
    assert render_hw_scene(scene).passes is None


def test_supersampled_coverage_converges_to_the_triangle_area():
    """White triangle on black: the frame's total intensity approaches the exact area as the
    sample count grows; 16 samples get within a small fraction of the perimeter."""
    xy = np.array([[[3.3, 2.1], [29.7, 9.4], [11.2, 22.9]]])
    v = np.round(xy[0] * 16) / 16
    area = 0.5 * abs(
        (v[1, 0] - v[0, 0]) * (v[2, 1] - v[0, 1]) - (v[1, 1] - v[0, 1]) * (v[2, 0] - v[0, 0])
    )
    perim = sum(np.hypot(*(v[i] - v[(i + 1) % 3])) for i in range(3))
    err = {}
    for mode in ("none", "rgss4", "grid16", "jitter64"):
        scene = white_polygon_scene(xy, 32, 24, mode)
        err[mode] = abs(render_hw_scene(scene).frame[..., 0].sum() - area)
    # measured: none 0.026, rgss4 0.0047, jitter64 0.0011, grid16 0.0004 x perimeter
    assert err["grid16"] < 0.005 * perim and err["jitter64"] < 0.005 * perim
    assert err["rgss4"] < 0.02 * perim
    assert err["grid16"] < err["rgss4"] < err["none"]


def test_generic_pass_loop_calls_the_renderer_per_pass():
    calls = []

    def render_pass(offset, scale):
        calls.append((tuple(offset), scale))
        return np.full((2 * scale, 3 * scale, 3), offset[0] + 0.5)

    g = render_with_aa(render_pass, "rgss4", keep_passes=True)
    assert calls == [(tuple(o), 1) for o in aa_pattern("rgss4").offsets]
    assert np.allclose(g.frame, 0.5) and len(g.passes) == 4
    calls.clear()
    g = render_with_aa(render_pass, aa_pattern("ogss2"))
    assert calls == [((0.0, 0.0), 2)] and g.frame.shape == (2, 3, 3) and g.passes is None
    calls.clear()
    g = render_with_aa(render_pass, "none")
    assert calls == [((0.0, 0.0), 1)] and np.allclose(g.frame, 0.5)
