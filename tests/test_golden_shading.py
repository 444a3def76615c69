"""Full-scene pipeline and shading modes: fragments() attributes against analytic geometry,
the shading modes, depth, clipping, culling, AA, and the highlight Gouraud loses."""

import copy

import numpy as np
import pytest

from model.aa import render_hw_scene
from model.geometry import look_at
from model.pipeline import fragments, prepare, render_golden
from model.scenes import load_scene, parse_scene

CAM = {"eye": [0.3, 2.0, 3.0], "target": [0, 0, 0], "fov_y": 50, "near": 0.1, "far": 50}
LIGHT = {"type": "point", "position": [1.0, 3.0, 1.0], "color": [1, 1, 1]}


def scene(meshes, materials=None, **kw):
    obj = {
        "width": 48,
        "height": 36,
        "camera": CAM,
        "lights": [LIGHT],
        "materials": materials or {"m": {"diffuse": [0.8, 0.8, 0.8]}},
        "meshes": meshes,
    }
    obj.update(kw)
    return parse_scene(obj, "test")


FLOOR = {
    "primitive": "plane",
    "size": [4, 4],
    "subdivisions": 2,
    "uv_scale": [2, 2],
    "material": "m",
}


def pixel_rays(sc, x, y):
    """World-space ray directions through the pixel centres (x, y)."""
    cam = sc.camera
    rot = look_at(cam.eye, cam.target, cam.up)[:3, :3]  # rows: right, up, -forward
    ty = np.tan(np.radians(cam.fov_y) / 2)
    ndc_x = (x + 0.5) / sc.width * 2 - 1
    ndc_y = 1 - (y + 0.5) / sc.height * 2
    d_eye = np.stack([ndc_x * ty * sc.width / sc.height, ndc_y * ty, -np.ones_like(ndc_x)], -1)
    return d_eye @ rot


def test_fragments_of_a_floor_match_ray_plane_intersection():
    sc = scene([FLOOR])
    fr = fragments(sc)
    assert len(fr) > 200
    d = pixel_rays(sc, fr.x, fr.y)
    t = -sc.camera.eye[1] / d[:, 1]
    hit = sc.camera.eye + t[:, None] * d
    # the vertices snap to 1/16 pixel, so positions agree to a small fraction of a pixel
    np.testing.assert_allclose(fr.position, hit, atol=0.01)
    # uv = (x/4 + 0.5, z/4 + 0.5) * uv_scale: perspective-correct
    uv = (hit[:, [0, 2]] / 4 + 0.5) * 2
    np.testing.assert_allclose(fr.uv, uv, atol=0.005)
    np.testing.assert_allclose(fr.light_vec[:, 0], np.array(LIGHT["position"]) - fr.position)
    np.testing.assert_allclose(fr.view_vec, sc.camera.eye - fr.position)
    nn = fr.normal / np.linalg.norm(fr.normal, axis=1, keepdims=True)
    np.testing.assert_allclose(nn, np.tile([0, 1.0, 0], (len(fr), 1)), atol=1e-12)
    tn = fr.tangent / np.linalg.norm(fr.tangent, axis=1, keepdims=True)
    bn = fr.bitangent / np.linalg.norm(fr.bitangent, axis=1, keepdims=True)
    np.testing.assert_allclose(tn, np.tile([1.0, 0, 0], (len(fr), 1)), atol=1e-12)
    np.testing.assert_allclose(bn, np.tile([0, 0, 1.0], (len(fr), 1)), atol=1e-12)
    # raster order, one fragment per pixel, depth in [0, 1]
    key = fr.y * sc.width + fr.x
    assert np.all(np.diff(key) > 0)
    assert fr.depth.min() >= 0 and fr.depth.max() <= 1


def test_affine_switch_differs_from_perspective():
    persp = fragments(scene([FLOOR]))
    affine = fragments(scene([FLOOR], perspective_correct=False))
    np.testing.assert_array_equal(persp.x, affine.x)
    err = np.abs(persp.uv - affine.uv).max()
    assert err > 0.02  # a slanted floor: affine mapping visibly swims


def test_uv_derivatives_match_finite_differences():
    sc = scene([FLOOR])
    fr = fragments(sc)
    d0 = pixel_rays(sc, fr.x, fr.y)
    d1 = pixel_rays(sc, fr.x + 1e-3, fr.y)
    hit = [sc.camera.eye + (-sc.camera.eye[1] / d[:, 1])[:, None] * d for d in (d0, d1)]
    fd = ((hit[1] - hit[0])[:, [0, 2]] / 4 * 2) / 1e-3
    np.testing.assert_allclose(fr.duv_dx, fd, rtol=0.02, atol=1e-3)


def test_depth_test_nearer_sphere_wins_in_either_draw_order():
    mats = {"a": {"diffuse": [1, 0, 0]}, "b": {"diffuse": [0, 0, 1]}}
    near = {"primitive": "sphere", "radius": 0.5, "position": [0, 0.4, 1.0], "material": "a"}
    far = {"primitive": "sphere", "radius": 1.0, "position": [0, 0, -0.5], "material": "b"}
    for order in ([near, far], [far, near]):
        sc = scene(order, mats)
        fr = fragments(sc)
        # the pixel the near sphere's centre projects to shows material a
        ray = pixel_rays(sc, fr.x, fr.y)
        centre = np.array(near["position"]) - sc.camera.eye
        cosang = ray @ centre / np.linalg.norm(ray, axis=1) / np.linalg.norm(centre)
        i = np.argmax(cosang)
        assert sc.materials[fr.material[i]].name == "a"
        assert np.sum(fr.material == 1) > 0


def test_near_plane_clipping_keeps_the_floor_under_the_camera():
    cam = {"eye": [0, 0.5, 0], "target": [0, 0.3, -2], "fov_y": 60, "near": 0.1, "far": 100}
    sc = scene([{**FLOOR, "size": [40, 40], "subdivisions": 1}], camera=cam)
    prep = prepare(sc)
    assert prep.pos.shape[0] == 2  # two huge triangles, both crossing the near plane
    fr = fragments(sc, prep=prep)
    covered = np.zeros((sc.height, sc.width), bool)
    covered[fr.y, fr.x] = True
    # every pixel below the horizon row is floor, none above the horizon is
    rays = pixel_rays(sc, *np.meshgrid(np.arange(sc.width), np.arange(sc.height)))
    hits = (rays[..., 1] < 0) & (
        (-0.5 / np.minimum(rays[..., 1], -1e-12)) * np.linalg.norm(rays[..., [0, 2]], axis=-1) < 19
    )
    sure = hits & ~np.roll(~hits, 1, axis=0)
    assert covered[sure].all()
    assert not covered[rays[..., 1] > 0.05].any()


def test_back_face_culling():
    below = {"eye": [0, -2, 3], "target": [0, 0, 0], "fov_y": 50}
    assert len(fragments(scene([FLOOR], camera=below, cull="none"))) > 100
    assert len(fragments(scene([FLOOR], camera=below, cull="back"))) == 0
    assert len(fragments(scene([FLOOR], cull="back"))) > 100  # seen from above: front
    assert len(fragments(scene([FLOOR], cull="front"))) == 0


def test_red_surface_under_blue_light_renders_black():
    sc = scene(
        [{"primitive": "sphere", "material": "red", "shading": "phong"}],
        {"red": {"ambient": [1, 0, 0], "diffuse": [1, 0, 0], "specular": [1, 0, 0]}},
        lights=[{**LIGHT, "color": [0, 0, 1]}],
        ambient=[0, 0, 1],
        background=[0, 0, 0],
    )
    frame = render_golden(sc).frame
    assert frame.max() == 0.0
    white = scene(
        [{"primitive": "sphere", "material": "red"}],
        {"red": {"diffuse": [1, 0, 0]}},
        background=[0, 0, 0],
    )
    assert render_golden(white).frame[..., 0].max() > 0.5


def coarse_sphere(shading, **mat):
    m = {
        "ambient": [0.1] * 3,
        "diffuse": [0.5, 0.5, 0.5],
        "specular": [1, 1, 1],
        "shininess": 80,
        **mat,
    }
    cam = {"eye": [0, 0, 6], "target": [0, 0, 0], "fov_y": 25}
    # vertices sit every 45 degrees of longitude and 30 of colatitude; aim the Blinn half
    # vector at a face centre (22.5, 75 degrees), the farthest point from every vertex
    phi, theta = np.radians(22.5), np.radians(75)
    h = np.array([np.sin(theta) * np.sin(phi), np.cos(theta), np.sin(theta) * np.cos(phi)])
    to_light = 2 * h[2] * h - np.array([0, 0, 1.0])  # H = normalize(L + V) = h for V = +z
    light = {"type": "directional", "direction": (-to_light).tolist(), "color": [1, 1, 1]}
    return scene(
        [{"primitive": "sphere", "segments": 8, "rings": 6, "material": "m", "shading": shading}],
        {"m": m},
        camera=cam,
        lights=[light],
        width=64,
        height=64,
        specular_model="blinn",
    )


def test_phong_shows_a_highlight_gouraud_misses():
    phong = render_golden(coarse_sphere("phong")).frame
    gouraud = render_golden(coarse_sphere("gouraud")).frame
    # blinn N.H -> the brightest phong pixel carries nearly the whole specular term
    assert phong.max() > 0.95
    assert gouraud.max() < phong.max() - 0.2
    # the per-pixel highlight is where the Gouraud image is much darker
    y, x = np.unravel_index(np.argmax(phong.sum(-1)), phong.shape[:2])
    assert gouraud[y, x].sum() < phong[y, x].sum() - 0.6


def test_flat_shading_gives_one_colour_per_triangle():
    sc = coarse_sphere("flat")
    fr = fragments(sc)
    from model.shading import shade_fragments

    col = shade_fragments(sc, fr)
    for t in np.unique(fr.tri):
        c = col[fr.tri == t]
        assert np.ptp(c, axis=0).max() == 0
    assert len(np.unique(fr.tri)) > 10


def test_gouraud_vertex_colour_is_shade_at_vertex():
    from model.lighting import lighting_terms

    sc = coarse_sphere("gouraud")
    prep = prepare(sc)
    mat = sc.materials[0]
    p = prep.pos[:, 0]
    b, s = lighting_terms(
        prep.normal[:, 0],
        np.array([[-sc.lights[0].direction]] * len(p)),
        sc.camera.eye - p,
        [sc.lights[0].color],
        sc.ambient,
        mat,
        "blinn",
    )
    np.testing.assert_allclose(prep.base_rgb[:, 0], np.clip(b, 0, 1))
    np.testing.assert_allclose(prep.spec_rgb[:, 0], np.clip(s, 0, 1))


def test_perpixel_with_flat_height_map_equals_phong_up_to_dot3_rounding():
    bump = {"bump": {"height": {"source": "flat", "size": [8, 8]}, "strength": 5}}
    flatmap = render_golden(coarse_sphere("perpixel", **bump)).frame
    phong = render_golden(coarse_sphere("phong")).frame
    # the flat map's normal (0, 0, 1) stores as (128, 128, 255) -> expands to (1/255, 1/255, 1):
    # a 0.3 degree tilt, the DOT3 rounding the model keeps rather than hides
    diff = np.abs(flatmap - phong).max()
    assert 0 < diff < 0.03


def test_perpixel_bumps_change_shading_not_silhouette():
    bump = {"bump": {"height": {"source": "noise", "size": [64, 32]}, "strength": 8}}
    a = coarse_sphere("perpixel", **bump)
    b = coarse_sphere("phong")
    fa, fb = fragments(a), fragments(b)
    np.testing.assert_array_equal(fa.x, fb.x)
    np.testing.assert_array_equal(fa.y, fb.y)
    assert np.abs(render_golden(a).frame - render_golden(b).frame).max() > 0.2


def test_texture_modulates_lit_colour():
    tex = {
        "source": "checker",
        "size": [8, 8],
        "squares": 2,
        "filter": "nearest",
        "colors": [[1, 1, 1], [0, 0, 0]],
    }
    lit = scene([FLOOR], {"m": {"diffuse": [0.8, 0.8, 0.8]}})
    textured = scene([FLOOR], {"m": {"diffuse": [0.8, 0.8, 0.8], "texture": tex}})
    a, b = render_golden(lit).frame, render_golden(textured).frame
    fr = fragments(lit)
    va, vb = a[fr.y, fr.x], b[fr.y, fr.x]
    white = np.all(vb == va, axis=1)
    black = np.all(vb == 0, axis=1)
    assert np.all(white | black) and white.sum() > 50 and black.sum() > 50


def test_aa_passes_average_and_hw_scenes_delegate():
    sc = coarse_sphere("phong")
    sc.aa = "rgss4"
    g = render_golden(sc, keep_passes=True)
    assert len(g.passes) == 4
    np.testing.assert_allclose(g.frame, np.mean(g.passes, axis=0))
    assert not np.allclose(g.passes[0], g.passes[1])
    hw = load_scene("gouraud", size=(64, 48), aa="rgss2")
    np.testing.assert_array_equal(render_golden(hw).frame, render_hw_scene(hw).frame)
    fr = fragments(hw)
    assert len(fr) > 0 and fr.rgb.max() <= 1


def test_ogss_renders_bigger_and_filters_down():
    sc = coarse_sphere("phong")
    sc2 = copy.copy(sc)
    sc2.aa = "ogss2"
    g = render_golden(sc2, keep_passes=True)
    assert g.passes[0].shape == (128, 128, 3) and g.frame.shape == (64, 64, 3)
    np.testing.assert_allclose(g.frame, g.passes[0].reshape(64, 2, 64, 2, 3).mean(axis=(1, 3)))


@pytest.mark.parametrize("shading", ["flat", "gouraud", "phong", "perpixel"])
def test_shading_scene_spheres(shading):
    sc = load_scene("shading", size=(160, 48), aa="none")
    fr = fragments(sc)
    modes = {m.shading for m in sc.meshes}
    assert shading in modes and len(fr) > 500


def test_grid4_accumulation_matches_ordered_grid_supersampling():
    # grid4 samples each pixel at its centre +-1/4 by moving the scene; ogss2 renders 2x2
    # bigger, whose pixel centres are the same points: the two AA paths of the pipeline
    # (offset vs scale) must agree up to vertex snapping (1/16 vs 1/32 pixel)
    sc = coarse_sphere("phong")
    a, b = copy.copy(sc), copy.copy(sc)
    a.aa, b.aa = "grid4", "ogss2"
    fa, fb = render_golden(a).frame, render_golden(b).frame
    mse = np.mean((fa - fb) ** 2)
    assert 10 * np.log10(1 / mse) > 40  # measured 54.5 dB
    # where snapping flips an edge sample, one of the four samples differs: <= 1/4
    assert np.abs(fa - fb).max() <= 0.25


def test_normal_map_png_tilts_the_normal_along_the_tangent(tmp_path):
    from PIL import Image

    from model.bump import encode_normal_u8

    s = np.sqrt(0.5)
    for name, n in (("px", [s, 0, s]), ("mx", [-s, 0, s]), ("pz", [0, s, s])):
        img = np.broadcast_to(encode_normal_u8(np.array(n)), (4, 4, 3)).copy()
        Image.fromarray(img).save(tmp_path / f"{name}.png")

    def floor_colour(name):
        mats = {"m": {"ambient": 0, "diffuse": [1, 1, 1], "normal_map": str(tmp_path / name)}}
        light = {"type": "directional", "direction": [-1, -1, 0], "color": [1, 1, 1]}  # from +x
        sc = scene([{**FLOOR, "shading": "perpixel"}], mats, lights=[light])
        fr = fragments(sc)
        from model.shading import shade_fragments

        return shade_fragments(sc, fr).mean()

    # floor tangent = +x: tilting toward +x faces the light (N.L = 1), toward -x turns away
    # (N.L = 0); tilting along the bitangent (+z) leaves N.L = cos 45 * cos 45 = 0.5
    assert floor_colour("px.png") == pytest.approx(1.0, abs=0.01)
    assert floor_colour("mx.png") == pytest.approx(0.0, abs=0.01)
    assert floor_colour("pz.png") == pytest.approx(0.5, abs=0.01)


def test_random_cameras_inside_and_around_the_scene_render_cleanly():
    # cameras inside the sphere, under the floor, grazing the floor, far away: near-plane
    # clipping, culling and empty frames must all come out finite, in [0, 1], no exception
    rng = np.random.default_rng(5)
    meshes = [
        {**FLOOR, "size": [30, 30], "shading": "perpixel"},
        {
            "primitive": "sphere",
            "radius": 1.0,
            "position": [0, 1, 0],
            "material": "m",
            "shading": "gouraud",
        },
        {"primitive": "torus", "position": [1.5, 0.5, 0], "material": "m", "shading": "flat"},
    ]
    mats = {
        "m": {
            "diffuse": [0.7, 0.6, 0.5],
            "specular": [0.5] * 3,
            "shininess": 20,
            "bump": {"height": {"source": "noise", "size": [32, 32]}, "strength": 3},
        }
    }
    for _ in range(12):
        eye = rng.uniform([-4, -1, -4], [4, 4, 4])
        target = eye + rng.normal(size=3)
        cam = {
            "eye": eye.tolist(),
            "target": target.tolist(),
            "fov_y": float(rng.uniform(20, 120)),
            "near": float(rng.uniform(0.01, 0.5)),
            "far": 60,
        }
        sc = scene(meshes, mats, camera=cam, cull=str(rng.choice(["none", "back"])))
        f = render_golden(sc).frame
        assert f.shape == (36, 48, 3) and np.all(np.isfinite(f))
        assert f.min() >= 0 and f.max() <= 1


def test_no_lights_leaves_ambient_only():
    sc = scene(
        [FLOOR, {"primitive": "sphere", "material": "m", "shading": "phong"}],
        {"m": {"ambient": [0.5, 1.0, 0.25], "diffuse": [1, 1, 1]}},
        lights=[],
        ambient=[0.4, 0.4, 0.4],
    )
    fr = fragments(sc)
    assert fr.light_vec.shape == (len(fr), 0, 3)
    f = render_golden(sc).frame
    np.testing.assert_allclose(f[fr.y, fr.x], np.tile([0.2, 0.4, 0.1], (len(fr), 1)))


def test_huge_triangles_close_to_the_eye_are_guard_band_clipped():
    from model.pipeline import project

    cam = {"eye": [0, 0.01, 0], "target": [0, 0, -1], "fov_y": 60, "near": 0.001, "far": 1e4}
    sc = scene([{**FLOOR, "size": [2000, 2000], "subdivisions": 1}], camera=cam)
    pj = project(sc, prepare(sc))
    assert np.abs(pj.xy).max() <= 16 * sc.width  # inside the guard band (plus rounding)
    fr = fragments(sc)
    # below the horizon everything is floor
    covered = np.zeros((sc.height, sc.width), bool)
    covered[fr.y, fr.x] = True
    assert covered[sc.height // 2 + 2 :].all() and not covered[: sc.height // 2 - 1].any()


def test_to_hw_scene_matches_the_gouraud_render():
    from model.aa import render_hw_scene
    from model.pipeline import to_hw_scene

    sc = coarse_sphere("gouraud", specular=[0.3, 0.3, 0.3])
    sc.lights[0].color = np.array([0.6, 0.6, 0.6])  # no vertex saturates
    hw = to_hw_scene(sc)
    assert hw.xy.shape == (hw.rgb.shape[0], 3, 2) and hw.z.shape == hw.xy.shape[:2]
    assert hw.rgb.max() < 1
    a = render_golden(sc).frame
    b = render_hw_scene(hw).frame
    np.testing.assert_allclose(a, b, atol=1e-12)
