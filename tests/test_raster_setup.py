"""Triangle setup + the rasterizer's integer model against the float golden rules.

Coverage must equal :func:`model.raster.rasterize_triangle` (top-left rule) on the same
snapped vertices; every iterated channel must stay within its stated bound of the exact
plane of those vertices (colour and Z within 1 LSB); bad input is refused by name.
"""

import numpy as np
import pytest

from model.errors import AkcelError, SetupError
from model.fixed import FixedFormat
from model.raster import rasterize_triangle, snap
from model.raster_int import rasterize_commands
from model.setup import (
    GOURAUD_ATTRS,
    LIGHT_ATTRS,
    TEXTURE_ATTRS,
    AttrSpec,
    RasterFormat,
    gouraud_attributes,
    perspective_attributes,
    setup_triangles,
)


def _random_tris(rng, n, lo, hi):
    return rng.uniform(lo, hi, (n, 3, 2))


def _check_against_golden(xy, rgb, z, scissor, width, height):
    """Coverage equal to the golden rules, colour/Z within 1 LSB; returns (#frags, errs)."""
    cmds = setup_triangles(xy, gouraud_attributes(rgb, z), scissor=scissor)
    frags = rasterize_commands(cmds)
    total = 0
    worst = {"rgb": 0.0, "z": 0.0}
    made = set(cmds.tri.tolist())
    for t in range(xy.shape[0]):
        cov = rasterize_triangle(snap(xy[t]), width, height, scissor=scissor)
        if t not in made:
            assert len(cov) == 0, f"triangle {t} covers pixels but got no command"
            continue
        k = int(np.nonzero(cmds.tri == t)[0][0])
        sel = frags.cmd == k
        assert np.array_equal(frags.x[sel], cov.x), t
        assert np.array_equal(frags.y[sel], cov.y), t
        total += len(cov)
        if not len(cov):
            continue
        g = cov.bary @ rgb[t] * 255.0
        got = np.stack([frags.values[c][sel] for c in "rgb"], axis=-1)
        err = np.abs(got - g)
        # stated bound: within 1 LSB of the exact golden value (and of its rounding)
        assert err.max() < 1.0, (t, err.max())
        assert np.abs(got - np.floor(g + 0.5)).max() <= 1
        worst["rgb"] = max(worst["rgb"], float(err.max()))
        gz = cov.bary @ z[t] * 65535.0
        zerr = np.abs(frags.values["z"][sel] - gz)
        assert zerr.max() < 1.0, (t, zerr.max())
        worst["z"] = max(worst["z"], float(zerr.max()))
        assert np.all(frags.values["a"][sel] == 255)
    assert len(frags) == total
    return total, worst


def test_random_triangles_match_golden_coverage_and_colour():
    rng = np.random.default_rng(10)
    xy = _random_tris(rng, 400, -12, 76)
    n, worst = _check_against_golden(
        xy, rng.uniform(0, 1, (400, 3, 3)), rng.uniform(0, 1, (400, 3)), (0, 0, 64, 48), 64, 48
    )
    assert n > 50_000
    assert worst["rgb"] > 0.3  # the comparison is not vacuous


def test_slivers_and_tiny_triangles():
    rng = np.random.default_rng(11)
    base = rng.uniform(0, 60, (300, 2))
    d = rng.uniform(-40, 40, (300, 2))
    # second vertex far away, third within 1/16 .. 1 px of the line: thin slivers whose
    # colour gradient across the sliver is enormous
    perp = np.stack([-d[:, 1], d[:, 0]], 1) / np.linalg.norm(d, axis=1, keepdims=True)
    t = rng.uniform(0.2, 0.8, (300, 1))
    off = rng.uniform(1 / 16, 1.0, (300, 1))
    xy = np.stack([base, base + d, base + t * d + off * perp], axis=1)
    tiny = rng.uniform(0, 60, (200, 1, 2)) + rng.uniform(-1.5, 1.5, (200, 3, 2))
    xy = np.concatenate([xy, tiny])
    rgb = rng.integers(0, 2, (500, 3, 3)).astype(float)  # extreme colour swings
    n, _ = _check_against_golden(xy, rgb, rng.uniform(0, 1, (500, 3)), (0, 0, 64, 48), 64, 48)
    assert n > 1000


def test_limits_of_coordinate_range_with_scissor():
    rng = np.random.default_rng(12)
    vmax = 2047.9  # signed 12.4 holds -2048 .. 2047.9375
    xy = rng.choice([-2048.0, vmax], (60, 3, 2))
    xy[:20] = rng.uniform(-2048, vmax, (20, 3, 2))
    rgb = rng.uniform(0, 1, (60, 3, 3))
    z = rng.uniform(0, 1, (60, 3))
    for sc in [(0, 0, 24, 20), (2024, 2030, 2048, 2048), (1000, 990, 1030, 1010)]:
        _check_against_golden(xy, rgb, z, sc, 2048, 2048)


def test_box_cut_to_scissor_and_offscreen_triangles_dropped():
    xy = np.array(
        [
            [[-30.0, -20.0], [100.0, 5.0], [10.0, 90.0]],
            [[70.0, 70.0], [90.0, 70.0], [80.0, 95.0]],  # wholly outside
            [[5.0, 5.0], [10.0, 10.0], [15.0, 15.0]],
        ]
    )  # degenerate (collinear)
    rgb = np.full((3, 3, 3), 0.5)
    cmds = setup_triangles(xy, gouraud_attributes(rgb), scissor=(0, 0, 64, 48))
    assert cmds.tri.tolist() == [0]
    assert cmds.bbox.tolist() == [[0, 0, 64, 48]]
    _check_against_golden(xy, rgb, np.zeros((3, 3)), (0, 0, 64, 48), 64, 48)


def _coverage_count(xy, width, height):
    cmds = setup_triangles(
        xy, gouraud_attributes(np.zeros((len(xy), 3, 3))), scissor=(0, 0, width, height)
    )
    f = rasterize_commands(cmds)
    count = np.zeros((height, width), dtype=np.int64)
    np.add.at(count, (f.y, f.x), 1)
    return count


def test_fan_covers_each_pixel_exactly_once():
    rng = np.random.default_rng(13)
    c = np.array([31.37, 22.81])
    ang = (np.arange(17) + rng.uniform(-0.4, 0.4, 17)) * (2 * np.pi / 17)
    ang = np.concatenate([ang, ang[:1] + 2 * np.pi])
    rim = c + 120 * np.stack([np.cos(ang), np.sin(ang)], 1)  # the fan covers the frame
    xy = np.stack([np.broadcast_to(c, (17, 2)), rim[:-1], rim[1:]], axis=1)
    xy[::2] = xy[::2, ::-1]  # mixed windings
    count = _coverage_count(xy, 64, 48)
    assert count.min() == 1 and count.max() == 1


def test_strip_mesh_shared_edges_cover_once():
    rng = np.random.default_rng(14)
    # a jittered grid of vertices (edges exactly through pixel centres included) split
    # into triangle pairs: the union is a polygon, every inner pixel covered exactly once
    gx, gy = np.meshgrid(np.linspace(4, 60, 8), np.linspace(4, 44, 6))
    jit = rng.choice([0.0, 0.5, 0.25, 1 / 16], gx.shape + (2,)) * rng.choice(
        [-1, 1], gx.shape + (2,)
    )
    jit[0, :] = jit[-1, :] = 0
    jit[:, 0] = jit[:, -1] = 0
    v = np.stack([gx, gy], -1) + jit
    tris = []
    for j in range(5):
        for i in range(7):
            a, b, c, d = v[j, i], v[j, i + 1], v[j + 1, i], v[j + 1, i + 1]
            tris += [[a, b, c], [b, d, c]] if (i + j) % 2 else [[a, b, d], [a, d, c]]
    count = _coverage_count(np.array(tris), 64, 48)
    assert count.max() == 1
    # every pixel centre strictly inside the outer rectangle [4, 60) x [4, 44) is covered
    assert count[4:44, 4:60].min() == 1 and count.sum() == 40 * 56


def test_extra_attributes_within_stated_bound():
    rng = np.random.default_rng(15)
    fmt = RasterFormat(attrs=GOURAUD_ATTRS + TEXTURE_ATTRS + LIGHT_ATTRS)
    xy = _random_tris(rng, 80, -8, 72)
    st = rng.uniform(0, 256, (80, 3, 2))
    w = rng.uniform(1, 8, (80, 3))
    light = rng.uniform(-1, 1, (80, 3, 3))
    attrs = gouraud_attributes(rng.uniform(0, 1, (80, 3, 3)), rng.uniform(0, 1, (80, 3)))
    attrs |= perspective_attributes(st, w)
    attrs |= {n: light[..., k] for k, n in enumerate(("lx", "ly", "lz"))}
    cmds = setup_triangles(xy, attrs, fmt, scissor=(0, 0, 64, 48))
    frags = rasterize_commands(cmds)
    bound = cmds.error_bound()
    worst = 0.0
    for k in range(len(cmds)):
        t = cmds.tri[k]
        cov = rasterize_triangle(cmds.xy_fixed[k], 64, 48)
        sel = frags.cmd == k
        i = frags.x[sel] - cmds.bbox[k, 0]
        j = frags.y[sel] - cmds.bbox[k, 1]
        for a in TEXTURE_ATTRS + LIGHT_ATTRS:
            exact = cov.bary @ attrs[a.name][t] * a.scale * a.fmt.scale
            err = np.abs(frags.values[a.name][sel] - exact)
            # per pixel: (1 + i + j) / 2 LSB, plus float noise of the exact value
            assert np.all(err <= (1 + i + j) / 2 + 1e-6 * np.abs(exact) + 1e-3), a.name
            if err.size:
                worst = max(worst, float((err / bound[k]).max()))
    assert 0.0 < worst <= 1.0


@pytest.mark.parametrize(
    "xy,match",
    [
        ([[[0, 0], [2048.0, 5], [3, 9]]], r"vertex 1 x = 2048 px does not fit the signed 12\.4"),
        (
            [[[0, 0], [5, -2048.1], [3, 9]]],
            r"vertex 1 y = -2048\.1 px .*allowed \[-2048, 2047\.94\]",
        ),
    ],
)
def test_refuses_coordinates_out_of_range(xy, match):
    with pytest.raises(SetupError, match=match):
        setup_triangles(
            np.array(xy, float), gouraud_attributes(np.zeros((1, 3, 3))), scissor=(0, 0, 64, 48)
        )


def test_refuses_bad_attributes_and_scissor():
    xy = np.array([[[0.0, 0], [20, 5], [3, 9]]])
    with pytest.raises(SetupError, match=r"attribute r = 9 does not fit signed 12\.12"):
        setup_triangles(xy, gouraud_attributes(np.full((1, 3, 3), 9.0)), scissor=(0, 0, 8, 8))
    with pytest.raises(SetupError, match=r"scissor x1 = 4096 .*allowed 0\.\.2048"):
        setup_triangles(xy, gouraud_attributes(np.zeros((1, 3, 3))), scissor=(0, 0, 4096, 8))
    with pytest.raises(SetupError, match=r"format iterates"):
        setup_triangles(xy, {"r": np.zeros((1, 3))}, scissor=(0, 0, 8, 8))
    with pytest.raises(SetupError, match="non-finite"):
        setup_triangles(xy, gouraud_attributes(np.full((1, 3, 3), np.nan)), scissor=(0, 0, 8, 8))
    with pytest.raises(SetupError, match="w must be > 0"):
        perspective_attributes(np.zeros((1, 3, 2)), np.array([[1.0, 0.0, 2.0]]))
    with pytest.raises(AkcelError, match="must be signed"):
        AttrSpec("u", FixedFormat(4, 4, signed=False))


def test_frame_too_large_for_coordinate_format():
    from model.hwscene import HwScene
    from model.setup import setup_hw_scene

    sc = HwScene(4096, 64, np.zeros(3), np.zeros((0, 3, 2)), np.zeros((0, 3, 3)), None)
    with pytest.raises(SetupError, match=r"frame 4096x64 exceeds .*at most 2048"):
        setup_hw_scene(sc)
    assert len(setup_hw_scene(sc, RasterFormat(coord_int_bits=13))) == 0
