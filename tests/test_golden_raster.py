"""Golden rasterizer: snapping, coverage rules, barycentrics, depth buffer, interpolation,
hardware-level scene parsing."""

import json

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from model.errors import AkcelError, SceneError
from model.hwscene import hw_scene_to_json, is_hw_scene, load_hw_scene, parse_hw_scene
from model.raster import (
    DEPTH_COMPARES,
    DepthBuffer,
    interpolate,
    rasterize_triangle,
    rasterize_triangles,
    render_hw_pass,
    snap,
    visible_fragments,
)

EXAMPLE = {
    "width": 64,
    "height": 48,
    "background": [0, 0, 0],
    "triangles": [
        {
            "xy": [[1.5, 2.25], [60.0, 10.0], [20.0, 44.75]],
            "rgb": [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
            "z": [0.5, 0.5, 0.5],
        }
    ],
}


def coverage_count(tris_xy, width, height, bits=4, method="spans"):
    """How many of the triangles cover each pixel (H, W)."""
    xy = snap(np.asarray(tris_xy, float), bits)
    f = rasterize_triangles(xy, width, height, bits, method=method)
    count = np.zeros((height, width), np.int64)
    np.add.at(count, (f.y, f.x), 1)
    return count


def jittered_mesh(rng, width, height, step, jitter, quantum, margin=3):
    """A triangulated jittered grid covering the frame plus a margin; random diagonals and
    random windings. Vertices are rounded to ``quantum`` pixels (0.5 puts them on pixel
    centres and pixel corners)."""
    xs = np.arange(-margin, width + margin + step, step, dtype=float)
    ys = np.arange(-margin, height + margin + step, step, dtype=float)
    gx, gy = np.meshgrid(xs, ys)
    inner = np.ones(gx.shape, bool)
    inner[[0, -1], :] = False
    inner[:, [0, -1]] = False
    gx = gx + inner * rng.uniform(-jitter, jitter, gx.shape)
    gy = gy + inner * rng.uniform(-jitter, jitter, gy.shape)
    gx = np.round(gx / quantum) * quantum
    gy = np.round(gy / quantum) * quantum
    tris = []
    for j in range(len(ys) - 1):
        for i in range(len(xs) - 1):
            a = (gx[j, i], gy[j, i])
            b = (gx[j, i + 1], gy[j, i + 1])
            c = (gx[j + 1, i + 1], gy[j + 1, i + 1])
            d = (gx[j + 1, i], gy[j + 1, i])
            pair = [(a, b, c), (a, c, d)] if rng.random() < 0.5 else [(a, b, d), (b, c, d)]
            for t in pair:
                tris.append(t if rng.random() < 0.5 else t[::-1])
    return np.array(tris, float)


# --- snapping and single-triangle coverage -------------------------------------------------


def test_snap_rounds_half_up_on_the_subpixel_grid():
    v = np.array([0.0, 1 / 32, -1 / 32, 0.0624, 0.0626, 2.5, -2.53])
    assert snap(v).tolist() == [0, 1, 0, 1, 1, 40, -40]
    assert snap(v, 0).tolist() == [0, 0, 0, 0, 0, 3, -3]
    assert snap(np.array([1.5, 2.25]), 8).tolist() == [384, 576]


def test_snap_rejects_bad_input():
    with pytest.raises(AkcelError, match="non-finite"):
        snap([np.nan, 0.0])
    with pytest.raises(AkcelError, match="too large"):
        snap([1e30, 0.0])
    with pytest.raises(AkcelError, match="subpixel_bits"):
        snap([0.0], 40)


@pytest.mark.parametrize("bits", [0, 2, 4, 8])
def test_rectangle_covers_the_half_open_pixel_centre_set(bits):
    """An axis-aligned rectangle split in two (either diagonal, either winding) covers the
    pixels whose centre c has x0 <= c.x < x1 and y0 <= c.y < y1 (top-left rule), including
    rectangles whose sides pass exactly through pixel centres."""
    rng = np.random.default_rng(bits)
    q = 1.0 / (1 << bits)
    w, h = 24, 20
    for _ in range(40):
        x0, x1 = np.sort(rng.integers(-4, (w + 4) / q, 2) * q)
        y0, y1 = np.sort(rng.integers(-4, (h + 4) / q, 2) * q)
        if rng.random() < 0.4:  # sides through pixel centres
            x0, x1, y0, y1 = (np.floor(v) + 0.5 for v in (x0, x1, y0, y1))
        a, b, c, d = (x0, y0), (x1, y0), (x1, y1), (x0, y1)
        tris = [(a, b, c), (a, c, d)] if rng.random() < 0.5 else [(a, b, d), (b, c, d)]
        tris = [t if rng.random() < 0.5 else t[::-1] for t in tris]
        count = coverage_count(tris, w, h, bits)
        # the rectangle the rasterizer sees: corners snapped (x.5 moves with 0 bits)
        x0, y0, x1, y1 = snap(np.array([x0, y0, x1, y1]), bits) * q
        cx = np.arange(w) + 0.5
        cy = np.arange(h) + 0.5
        want = ((cy >= y0) & (cy < y1))[:, None] & ((cx >= x0) & (cx < x1))[None, :]
        assert np.array_equal(count, want.astype(int)), (x0, y0, x1, y1)


def test_top_left_rule_on_a_single_triangle():
    # right triangle with legs through pixel centres: top edge y=0.5, left edge x=0.5,
    # hypotenuse from (8.5, 0.5) to (0.5, 8.5) (pixel centres on it are excluded: a right edge)
    xy = snap(np.array([[0.5, 0.5], [8.5, 0.5], [0.5, 8.5]]))
    for verts in (xy, xy[::-1]):
        cov = rasterize_triangle(verts, 16, 16)
        got = set(zip(cov.x.tolist(), cov.y.tolist(), strict=True))
        want = {(x, y) for y in range(16) for x in range(16) if x + y < 8}
        assert got == want
    # flipped vertically: the horizontal edge is now a bottom edge and is excluded
    xy2 = snap(np.array([[0.5, 8.5], [8.5, 8.5], [0.5, 0.5]]))
    cov = rasterize_triangle(xy2, 16, 16)
    got = set(zip(cov.x.tolist(), cov.y.tolist(), strict=True))
    assert got == {(x, y) for y in range(16) for x in range(16) if x < 8 and y < 8 and y > x}


@pytest.mark.parametrize("quantum", [0.5, 1 / 16])
def test_jittered_mesh_covers_every_pixel_exactly_once(quantum):
    rng = np.random.default_rng(7)
    for step in (3, 5, 9):
        tris = jittered_mesh(rng, 40, 30, step, step / 5, quantum)
        count = coverage_count(tris, 40, 30)
        assert count.min() == 1 and count.max() == 1, step


def _convex(q):
    cross = [
        (q[(i + 1) % 4][0] - q[i][0]) * (q[(i + 2) % 4][1] - q[(i + 1) % 4][1])
        - (q[(i + 1) % 4][1] - q[i][1]) * (q[(i + 2) % 4][0] - q[(i + 1) % 4][0])
        for i in range(4)
    ]
    return all(c > 0 for c in cross) or all(c < 0 for c in cross)


@st.composite
def convex_quads(draw):
    """4 points in angular order on an ellipse (always convex), on the 1/16 pixel grid."""
    c = draw(st.tuples(st.floats(-2, 26), st.floats(-2, 26)))
    r = draw(st.tuples(st.floats(0.5, 20), st.floats(0.5, 20)))
    ang = sorted(draw(st.lists(st.floats(0, 2 * np.pi), min_size=4, max_size=4)))
    rot = draw(st.floats(0, np.pi))
    q = []
    for t in ang:
        x, y = r[0] * np.cos(t), r[1] * np.sin(t)
        x, y = x * np.cos(rot) - y * np.sin(rot), x * np.sin(rot) + y * np.cos(rot)
        q.append((round((c[0] + x) * 16) / 16, round((c[1] + y) * 16) / 16))
    return q


@settings(max_examples=150, deadline=None)
@given(convex_quads(), st.booleans())
def test_both_diagonals_of_a_convex_quad_cover_the_same_pixels_once(quad, flip):
    """A convex quad split along either diagonal (any winding) covers the same pixel set,
    each pixel exactly once: the shared edge is neither dropped nor drawn twice."""
    assume(_convex(quad))  # grid rounding can flatten a nearly straight corner
    a, b, c, d = quad
    one = [(a, b, c), (a, c, d)]
    two = [(a, b, d), (b, c, d)]
    if flip:
        one = [t[::-1] for t in one]
    c1 = coverage_count(one, 24, 24)
    c2 = coverage_count(two, 24, 24)
    assert c1.max() <= 1 and c2.max() <= 1
    assert np.array_equal(c1, c2)


def _exhaustive_convex_quads(n, spacing, frame, seed):
    """Every set of 4 points of an n x n lattice (spacing px: 0.5 puts them on pixel centres
    and pixel corners) in strictly convex position, split along both diagonals with random
    windings: both splits must cover the same pixels, each exactly once."""
    from itertools import combinations

    g = np.arange(n) * spacing
    pts = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    q = pts[np.array(list(combinations(range(len(pts)), 4)))]  # (Q, 4, 2)
    ctr = q.mean(axis=1, keepdims=True)
    ang = np.arctan2(q[..., 1] - ctr[..., 1], q[..., 0] - ctr[..., 0])
    q = np.take_along_axis(q, np.argsort(ang, axis=1)[..., None], axis=1)
    e = np.roll(q, -1, axis=1) - q
    cross = (
        e[:, :, 0] * np.roll(e, -1, axis=1)[:, :, 1] - e[:, :, 1] * np.roll(e, -1, axis=1)[:, :, 0]
    )
    q = q[np.all(cross > 0, axis=1)]
    rng = np.random.default_rng(seed)
    a, b, c, d = (q[:, i] for i in range(4))
    splits = [
        np.stack([np.stack([a, b, c], 1), np.stack([a, c, d], 1)], 1),
        np.stack([np.stack([a, b, d], 1), np.stack([b, c, d], 1)], 1),
    ]
    keys = []
    for tris in splits:  # (Q, 2, 3, 2)
        tris = tris.reshape(-1, 3, 2)
        rev = rng.random(len(tris)) < 0.5
        tris[rev] = tris[rev][:, ::-1]
        f = rasterize_triangles(snap(tris), frame, frame)
        k = (f.tri // 2) * frame * frame + f.y * frame + f.x
        k.sort()
        assert np.all(np.diff(k) > 0)  # no pixel twice within one quad
        keys.append(k)
    assert np.array_equal(keys[0], keys[1])
    return len(q), len(keys[0])


def test_exhaustive_convex_quads_on_centres_and_corners():
    quads, frags = _exhaustive_convex_quads(5, 0.5, 3, seed=0)
    assert quads > 3000 and frags > 5000


@pytest.mark.slow
def test_exhaustive_convex_quads_on_a_larger_lattice():
    quads, frags = _exhaustive_convex_quads(7, 0.5, 4, seed=1)
    assert quads > 100000


def test_random_fans_cover_every_pixel_exactly_once():
    """Fans around one vertex (inside or on a pixel centre) whose rim encloses the frame."""
    rng = np.random.default_rng(3)
    w, h = 32, 24
    for trial in range(30):
        centre = rng.uniform([2, 2], [w - 2, h - 2])
        if trial % 3 == 0:
            centre = np.floor(centre) + 0.5  # on a pixel centre
        elif trial % 3 == 1:
            centre = np.floor(centre)  # on a pixel corner
        # rim: random points on a rectangle enclosing the frame, sorted by angle
        n = int(rng.integers(4, 40))
        t = np.sort(rng.uniform(0, 4, n))
        side, u = np.floor(t).astype(int), t % 1
        x0, y0, x1, y1 = -3.0, -3.0, w + 3.0, h + 3.0
        corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0)]
        rim = [
            np.array(corners[s]) + uu * (np.array(corners[s + 1]) - np.array(corners[s]))
            for s, uu in zip(side, u, strict=True)
        ]
        rim += [np.array(c) for c in corners[:4]]
        ang = [np.arctan2(p[1] - centre[1], p[0] - centre[0]) for p in rim]
        rim = [rim[i] for i in np.argsort(ang)]
        rim = np.round(np.array(rim) * 16) / 16
        tris = []
        for i in range(len(rim)):
            tri = (centre, rim[i], rim[(i + 1) % len(rim)])
            tris.append(tri if rng.random() < 0.5 else tri[::-1])
        count = coverage_count(np.array(tris), w, h)
        assert count.min() == 1 and count.max() == 1, trial


def test_huge_triangles_near_the_coordinate_limit_stay_exact():
    """Vertices ~2**25 px away (the int64 limit with 4 sub-pixel bits): a huge quad split along
    a diagonal through the frame still covers every pixel exactly once (no overflow)."""
    big = 33_000_000.0
    quad = [(-big, -big + 7.3), (big, -big), (big - 1.7, big), (-big, big)]
    a, b, c, d = quad
    count = coverage_count([(a, b, c), (a, c, d)], 48, 32)
    assert count.min() == 1 and count.max() == 1
    # a huge triangle whose edge passes just right of pixel column 20's centres: exact cut
    edge_x = 20.5 + 1 / 16
    tri = [(edge_x, -big), (edge_x, big), (-big, 0.0)]
    count = coverage_count([tri], 48, 32)
    assert np.all(count[:, :21] == 1) and np.all(count[:, 21:] == 0)


def test_degenerate_triangles_cover_nothing():
    for xy in (
        [[3.0, 3.0], [3.0, 3.0], [3.0, 3.0]],
        [[1.0, 1.0], [10.0, 10.0], [20.0, 20.0]],  # collinear
        [[0.5, 4.5], [30.5, 4.5], [12.5, 4.5]],  # horizontal, through pixel centres
        [[2.0, 2.0], [2.0, 2.0], [20.0, 9.0]],  # two equal vertices
        [[1.51, 1.5], [1.52, 1.5], [1.53, 1.5]],  # collapses when snapped
    ):
        cov = rasterize_triangle(snap(np.array(xy)), 32, 32)
        assert len(cov) == 0
        assert cov.bary.shape == (0, 3)


def test_barycentrics_reconstruct_the_pixel_centre():
    rng = np.random.default_rng(11)
    for _ in range(50):
        v = snap(rng.uniform(-5, 45, (3, 2)))
        cov = rasterize_triangle(v, 40, 40)
        if len(cov) == 0:
            continue
        assert np.allclose(cov.bary.sum(axis=1), 1.0)
        assert cov.bary.min() >= 0.0
        p = cov.bary @ (v / 16.0)
        assert np.allclose(p[:, 0], cov.x + 0.5) and np.allclose(p[:, 1], cov.y + 0.5)
        # raster order: y then x
        key = cov.y * 1000 + cov.x
        assert np.all(np.diff(key) > 0)


def test_scissor_is_a_half_open_rectangle_intersection():
    v = snap(np.array([[-10.0, -4.0], [50.0, 3.0], [10.0, 44.0]]))
    full = rasterize_triangle(v, 40, 40)
    sc = (5, 7, 23, 19)
    cut = rasterize_triangle(v, 40, 40, scissor=sc)
    keep = (full.x >= 5) & (full.x < 23) & (full.y >= 7) & (full.y < 19)
    assert np.array_equal(cut.x, full.x[keep]) and np.array_equal(cut.y, full.y[keep])
    assert np.array_equal(cut.bary, full.bary[keep])
    assert len(rasterize_triangle(v, 40, 40, scissor=(10, 10, 10, 30))) == 0


def test_batched_rasterization_matches_one_at_a_time():
    rng = np.random.default_rng(5)
    centres = rng.uniform(-10, 110, (300, 1, 2))
    size = rng.choice([0.7, 3, 12, 60, 150], (300, 1, 1))
    xy = snap(centres + rng.uniform(-1, 1, (300, 3, 2)) * size)
    batch = rasterize_triangles(xy, 100, 80)
    for t in range(0, 300, 7):
        one = rasterize_triangle(xy[t], 100, 80)
        sel = batch.tri == t
        assert np.array_equal(one.x, batch.x[sel]) and np.array_equal(one.y, batch.y[sel])
        assert np.array_equal(one.bary, batch.bary[sel])
    assert np.all(np.diff(batch.tri) >= 0)


@pytest.mark.parametrize("bits", [0, 4, 8])
def test_span_and_grid_rasterizers_agree_exactly(bits):
    """Two independent implementations of the same rules: per-row spans from integer
    divisions (the default) and the bounding-box grid test."""
    rng = np.random.default_rng(40 + bits)
    centres = rng.uniform(-20, 140, (600, 1, 2))
    size = rng.choice([0.2, 0.7, 3, 12, 60, 150], (600, 1, 1))
    xy = snap(centres + rng.uniform(-1, 1, (600, 3, 2)) * size, bits)
    xy[::17, 2] = xy[::17, 1]  # some degenerate
    xy[::13, 1, 1] = xy[::13, 0, 1]  # some with an exactly horizontal edge
    xy[::11, 2, 0] = xy[::11, 0, 0]  # some with an exactly vertical edge
    for sc in (None, (7, 3, 90, 61)):
        a = rasterize_triangles(xy, 120, 90, bits, sc)
        b = rasterize_triangles(xy, 120, 90, bits, sc, method="grid")
        assert len(a) > 10000
        for k in ("tri", "x", "y", "bary"):
            assert np.array_equal(getattr(a, k), getattr(b, k)), k


# --- Gouraud colour ------------------------------------------------------------------------


def test_gouraud_colour_at_the_centroid_is_the_mean_of_the_vertex_colours():
    rng = np.random.default_rng(2)
    checked = 0
    for _ in range(60):
        c = rng.integers(4, 28, 2) + 0.5  # the centroid, on a pixel centre
        v0, v1 = np.round(rng.uniform(-8, 40, (2, 2)) * 16) / 16
        v2 = 3 * c - v0 - v1
        xy = np.array([v0, v1, v2])
        rgb = rng.uniform(0, 1, (3, 3))
        scene = parse_hw_scene(
            {"width": 32, "height": 32, "triangles": [{"xy": xy.tolist(), "rgb": rgb.tolist()}]}
        )
        if abs((v1 - v0)[0] * (v2 - v0)[1] - (v1 - v0)[1] * (v2 - v0)[0]) < 1:
            continue
        frame = render_hw_pass(scene)
        px = frame[int(c[1]), int(c[0])]
        assert np.allclose(px, rgb.mean(axis=0), atol=1e-12)
        checked += 1
    assert checked > 40


def test_render_hw_pass_background_offset_and_scale():
    scene = parse_hw_scene(
        {
            "width": 8,
            "height": 6,
            "background": [0.2, 0.4, 0.6],
            "triangles": [
                {"xy": [[0, 0], [2, 0], [2, 2]], "rgb": [[1, 1, 1]] * 3},
                {"xy": [[0, 0], [2, 2], [0, 2]], "rgb": [[1, 1, 1]] * 3},
            ],
        }
    )
    f = render_hw_pass(scene)
    assert f.shape == (6, 8, 3)
    white = np.all(f == 1.0, axis=-1)
    assert white.sum() == 4 and white[:2, :2].all()
    assert np.allclose(f[~white], [0.2, 0.4, 0.6])
    moved = render_hw_pass(scene, offset=(3.0, 1.0))
    assert np.all(moved[1:3, 3:5] == 1.0) and np.all(moved == 1.0, axis=-1).sum() == 4
    big = render_hw_pass(scene, scale=2)
    assert big.shape == (12, 16, 3) and np.all(big == 1.0, axis=-1).sum() == 16


# --- depth ---------------------------------------------------------------------------------


def sequential_depth(x, y, d, w, h, compare, clear, write):
    """Reference: test fragments one at a time in order."""
    ops = {
        "never": lambda a, b: False,
        "less": lambda a, b: a < b,
        "lequal": lambda a, b: a <= b,
        "equal": lambda a, b: a == b,
        "greater": lambda a, b: a > b,
        "gequal": lambda a, b: a >= b,
        "notequal": lambda a, b: a != b,
        "always": lambda a, b: True,
    }
    buf = np.full((h, w), clear)
    owner = np.full((h, w), -1)
    for i in range(len(x)):
        if ops[compare](d[i], buf[y[i], x[i]]):
            owner[y[i], x[i]] = i
            if write:
                buf[y[i], x[i]] = d[i]
    return owner, buf


@pytest.mark.parametrize("compare", DEPTH_COMPARES)
@pytest.mark.parametrize("write", [True, False])
def test_depth_buffer_matches_sequential_testing(compare, write):
    rng = np.random.default_rng(DEPTH_COMPARES.index(compare) * 2 + write)
    w, h, n = 5, 4, 400
    x = rng.integers(0, w, n)
    y = rng.integers(0, h, n)
    d = rng.integers(0, 5, n) / 4.0  # few levels: many ties, some equal to the clear value
    clear = 0.5
    owner, buf = sequential_depth(x, y, d, w, h, compare, clear, write)
    db = DepthBuffer(w, h, compare, clear, write)
    win = db.resolve(x, y, d)
    got = np.full((h, w), -1)
    got[y[win], x[win]] = win
    assert np.array_equal(got, owner)
    assert np.array_equal(db.values, buf)
    # raster order of the winners
    assert np.all(np.diff(y[win] * w + x[win]) > 0)


def test_depth_test_nearer_triangle_wins_in_either_order_and_ties_keep_the_first():
    a = [[0, 0], [16, 0], [0, 16]]
    b = [[16, 16], [0, 16], [16, 0]]
    big = [[-1, -1], [40, -1], [-1, 40]]
    xy = snap(np.array([big, a, b], float))
    z = np.array([[0.5] * 3, [0.2] * 3, [0.7] * 3])
    ids = visible_fragments(xy, 16, 16, z=z).id_buffer()
    # a (z 0.2) wins over big (0.5) where it covers; b (0.7) is hidden by big everywhere
    cov_a = rasterize_triangle(xy[1], 16, 16)
    assert np.all(ids[cov_a.y, cov_a.x] == 1)
    assert not np.any(ids == 2) and np.all(ids >= 0)
    # reversed draw order: same winners
    ids_r = visible_fragments(xy[::-1], 16, 16, z=z[::-1]).id_buffer()
    assert np.array_equal(2 - ids_r, ids)
    # equal depths: less keeps the first drawn, lequal the last, no z: the last
    zeq = np.full((3, 3), 0.3)
    assert np.all(visible_fragments(xy, 16, 16, z=zeq).id_buffer()[cov_a.y, cov_a.x] == 0)
    le = visible_fragments(xy, 16, 16, z=zeq, compare="lequal").id_buffer()
    assert np.all(le[cov_a.y, cov_a.x] == 1)
    nz = visible_fragments(xy, 16, 16).id_buffer()
    assert np.all(nz[cov_a.y, cov_a.x] == 1)
    # depth beyond the clear value never passes less
    far = visible_fragments(xy, 16, 16, z=np.ones((3, 3)))
    assert len(far) == 0


def test_depth_buffer_persists_across_calls():
    xy = snap(np.array([[[0, 0], [20, 0], [0, 20]]], float))
    db = DepthBuffer(16, 16, "less", 1.0)
    first = visible_fragments(xy, 16, 16, z=np.full((1, 3), 0.4), depth_buffer=db)
    again = visible_fragments(xy, 16, 16, z=np.full((1, 3), 0.6), depth_buffer=db)
    nearer = visible_fragments(xy, 16, 16, z=np.full((1, 3), 0.3), depth_buffer=db)
    assert len(first) > 0 and len(again) == 0 and len(nearer) == len(first)
    assert np.allclose(db.values[first.y, first.x], 0.3)


def test_depth_interpolates_linearly_in_screen_space():
    xy = snap(np.array([[[0, 0], [32, 0], [0, 32]]], float))
    vis = visible_fragments(xy, 32, 32, z=np.array([[0.0, 0.5, 0.25]]))
    want = 0.5 * (vis.x + 0.5) / 32 + 0.25 * (vis.y + 0.5) / 32
    assert np.allclose(vis.depth, want)


def test_depth_arguments_are_checked():
    with pytest.raises(AkcelError, match="compare"):
        DepthBuffer(4, 4, "closer")
    with pytest.raises(AkcelError, match="z must have shape"):
        visible_fragments(snap(np.zeros((2, 3, 2))), 4, 4, z=np.zeros((3, 3)))


# --- interpolation -------------------------------------------------------------------------


def test_perspective_correct_interpolation_follows_the_surface():
    """Interpolating the eye-space position perspective-correctly at a pixel centre gives the
    point of the 3-D triangle seen through that pixel; affine interpolation does not."""
    f = 32.0  # focal length in pixels, principal point at the frame centre (32, 32)
    P = np.array([[-1.0, -1.0, 2.0], [3.0, -0.5, 9.0], [-0.5, 2.5, 4.0]])  # eye space, z > 0
    xy = f * P[:, :2] / P[:, 2:] + 32.0
    v = snap(xy, 8)  # fine snap so the projected triangle is nearly exact
    cov = rasterize_triangle(v, 64, 64, subpixel_bits=8)
    assert len(cov) > 100
    # exact projection of the snapped 2-D vertices: re-derive the 3-D vertices on the same rays
    rays = np.column_stack([(v / 256.0 - 32.0) / f, np.ones(3)])
    Ps = rays * P[:, 2:]
    inv_w = 1.0 / Ps[:, 2]
    got = interpolate(cov, Ps, inv_w)
    px = f * got[:, :2] / got[:, 2:] + 32.0
    assert np.allclose(px[:, 0], cov.x + 0.5, atol=1e-9)
    assert np.allclose(px[:, 1], cov.y + 0.5, atol=1e-9)
    aff = interpolate(cov, Ps, inv_w, affine=True)
    pxa = f * aff[:, :2] / aff[:, 2:] + 32.0
    assert np.abs(pxa[:, 0] - (cov.x + 0.5)).max() > 0.5  # the affine error is visible
    # scalar attributes and per-fragment attribute arrays
    u = interpolate(cov.bary, np.array([0.0, 1.0, 0.0]), inv_w)
    u2 = interpolate(
        cov.bary,
        np.broadcast_to([[0.0], [1.0], [0.0]], (len(cov), 3, 1)),
        np.broadcast_to(inv_w, (len(cov), 3)),
    )
    assert u.shape == (len(cov),) and np.allclose(u, u2[:, 0])
    assert np.allclose(interpolate(cov, np.array([0.0, 1.0, 0.0])), cov.bary[:, 1])


# --- hardware-level scene JSON -------------------------------------------------------------


def test_the_issue_example_parses_exactly(tmp_path):
    assert is_hw_scene(EXAMPLE) and not is_hw_scene({"camera": {}})
    s = parse_hw_scene(EXAMPLE)
    assert (s.width, s.height, s.aa) == (64, 48, "none")
    assert s.xy.shape == (1, 3, 2) and s.xy[0, 0].tolist() == [1.5, 2.25]
    assert s.rgb.shape == (1, 3, 3) and s.z.shape == (1, 3)
    assert s.background.tolist() == [0.0, 0.0, 0.0]
    p = tmp_path / "tri.json"
    p.write_text(json.dumps({**EXAMPLE, "aa": "rgss4"}))
    s2 = load_hw_scene(p)
    assert s2.aa == "rgss4" and s2.name == "tri"
    again = parse_hw_scene(hw_scene_to_json(s2))
    assert np.array_equal(again.xy, s2.xy) and again.aa == "rgss4"
    nz = parse_hw_scene(
        {"width": 4, "height": 4, "triangles": [{"xy": [[0, 0]] * 3, "rgb": [[0, 0, 0]] * 3}]}
    )
    assert nz.z is None
    empty = parse_hw_scene({"width": 4, "height": 4, "triangles": []})
    assert empty.xy.shape == (0, 3, 2) and render_hw_pass(empty).shape == (4, 4, 3)


def _bad(mutate):
    obj = json.loads(json.dumps(EXAMPLE))
    obj["triangles"].append(json.loads(json.dumps(EXAMPLE["triangles"][0])))
    mutate(obj)
    return obj


@pytest.mark.parametrize(
    "mutate, needle",
    [
        (lambda o: o.update(width=0), "width = 0"),
        (lambda o: o.update(height=5000), "height = 5000"),
        (lambda o: o.update(width=64.5), "width must be an integer"),
        (lambda o: o.pop("width"), "missing required field 'width'"),
        (lambda o: o.update(background=[0, 0]), "background must be a list of 3"),
        (lambda o: o.update(background=[0, 2, 0]), r"background\[1\] = 2"),
        (lambda o: o.pop("triangles"), "triangles"),
        (lambda o: o.update(triangles={}), "triangles must be a list"),
        (lambda o: o["triangles"][1]["rgb"][1].__setitem__(2, 1.5), r"triangles\[1\]\.rgb\[1\]"),
        (lambda o: o["triangles"][1]["rgb"].pop(), r"triangles\[1\]\.rgb must be a list of 3"),
        (
            lambda o: o["triangles"][1]["xy"][2].__setitem__(0, float("nan")),
            r"triangles\[1\]\.xy\[2\]\[0\].*not finite",
        ),
        (
            lambda o: o["triangles"][1]["xy"][0].__setitem__(1, "3"),
            r"triangles\[1\]\.xy\[0\]\[1\] must be a number",
        ),
        (lambda o: o["triangles"][1]["xy"][0].__setitem__(1, 1e9), r"triangles\[1\]\.xy\[0\]\[1\]"),
        (lambda o: o["triangles"][1]["z"].__setitem__(0, -0.1), r"triangles\[1\]\.z\[0\]"),
        (lambda o: o["triangles"][1].pop("z"), r"triangles\[1\]\.z is missing"),
        (lambda o: o["triangles"][0].pop("xy"), r"triangles\[0\]: missing required field 'xy'"),
        (lambda o: o["triangles"][0].update(colour=1), r"triangles\[0\]: unknown field 'colour'"),
        (lambda o: o.update(triangle=[]), "unknown field 'triangle'"),
        (lambda o: o.update(aa="msaa4"), "aa: unknown AA mode 'msaa4'.*rgss4"),
        (lambda o: o.update(aa=4), "aa must be a string"),
        (lambda o: o["triangles"].__setitem__(0, [1, 2]), r"triangles\[0\] must be an object"),
    ],
)
def test_hw_scene_errors_name_the_field(mutate, needle):
    with pytest.raises(SceneError, match=needle) as exc:
        parse_hw_scene(_bad(mutate), source="bad.json")
    assert str(exc.value).startswith("bad.json: ")


def test_hw_scene_file_errors(tmp_path):
    with pytest.raises(SceneError, match="cannot read"):
        load_hw_scene(tmp_path / "missing.json")
    p = tmp_path / "broken.json"
    p.write_text("{ not json")
    with pytest.raises(SceneError, match="not valid JSON"):
        load_hw_scene(p)
    with pytest.raises(SceneError, match="JSON object"):
        parse_hw_scene([1, 2])


# --- long randomized sweeps (slow suite) ---------------------------------------------------


@pytest.mark.slow
def test_watertight_sweep_over_subpixel_bits_and_vertex_grids():
    """Many jittered meshes at every sub-pixel precision 0..8, vertices on pixel centres,
    pixel corners, the sub-pixel grid or anywhere: every pixel covered exactly once."""
    rng = np.random.default_rng(99)
    for bits in range(9):
        for quantum in (1.0, 0.5, 1 / 16, 1e-9):
            for step in (2, 3, 7, 16):
                tris = jittered_mesh(rng, 96, 64, step, step / 5, quantum)
                for method in ("spans", "grid"):
                    count = coverage_count(tris, 96, 64, bits, method)
                    assert count.min() == 1 and count.max() == 1, (bits, quantum, step, method)


@pytest.mark.slow
def test_depth_buffer_long_random_sequences():
    rng = np.random.default_rng(1234)
    for trial in range(40):
        compare = DEPTH_COMPARES[trial % len(DEPTH_COMPARES)]
        write = bool(trial % 3)
        w, h, n = 7, 5, 3000
        x = rng.integers(0, w, n)
        y = rng.integers(0, h, n)
        d = rng.integers(0, 9, n) / 8.0
        clear = float(rng.integers(0, 9)) / 8.0
        owner, buf = sequential_depth(x, y, d, w, h, compare, clear, write)
        db = DepthBuffer(w, h, compare, clear, write)
        win = db.resolve(x, y, d)
        got = np.full((h, w), -1)
        got[y[win], x[win]] = win
        assert np.array_equal(got, owner) and np.array_equal(db.values, buf), compare


@pytest.mark.slow
def test_batched_equals_single_on_many_random_triangles():
    rng = np.random.default_rng(77)
    xy = snap(
        rng.uniform(-30, 230, (2000, 1, 2))
        + rng.normal(0, 1, (2000, 3, 2)) * rng.choice([0.3, 2, 8, 40, 120], (2000, 1, 1))
    )
    batch = rasterize_triangles(xy, 200, 150)
    starts = np.searchsorted(batch.tri, np.arange(2001))
    for t in range(2000):
        one = rasterize_triangle(xy[t], 200, 150)
        s, e = starts[t], starts[t + 1]
        assert np.array_equal(one.x, batch.x[s:e]) and np.array_equal(one.y, batch.y[s:e])


def test_hw_scenes_built_in_code_are_checked_too():
    from model.hwscene import HwScene

    ok = HwScene(8, 8, [0, 0, 0], [[[0, 0], [4, 0], [0, 4]]], [[[1, 0, 0]] * 3], None)
    assert ok.xy.dtype == np.float64 and ok.xy.shape == (1, 3, 2) and ok.background.shape == (3,)
    with pytest.raises(SceneError, match=r"xy has shape \(1, 3, 3\), expected \(T, 3, 2\)"):
        HwScene(8, 8, np.zeros(3), np.zeros((1, 3, 3)), np.zeros((1, 3, 3)), None)
    with pytest.raises(SceneError, match=r"rgb has shape \(2, 3, 3\), expected \(1, 3, 3\)"):
        HwScene(8, 8, np.zeros(3), np.zeros((1, 3, 2)), np.zeros((2, 3, 3)), None)
    with pytest.raises(SceneError, match=r"rgb value 2 is outside the allowed range \[0, 1\]"):
        HwScene(8, 8, np.zeros(3), np.zeros((1, 3, 2)), np.full((1, 3, 3), 2.0), None)
    with pytest.raises(SceneError, match="z contains a non-finite"):
        HwScene(
            8, 8, np.zeros(3), np.zeros((1, 3, 2)), np.zeros((1, 3, 3)), np.full((1, 3), np.nan)
        )
    with pytest.raises(SceneError, match="width = 0"):
        HwScene(0, 8, np.zeros(3), np.zeros((0, 3, 2)), np.zeros((0, 3, 3)), None)
