"""Scene format and built-in scenes: loading, validation errors naming the field, overrides,
mesh files, and every built-in scene rendering cleanly."""

import copy
import json

import numpy as np
import pytest

from model.errors import SceneError
from model.hwscene import HwScene
from model.pipeline import render_golden
from model.scenes import Scene, list_scenes, load_scene, parse_scene

BASE = {
    "width": 32,
    "height": 24,
    "camera": {"eye": [0, 0, 5], "target": [0, 0, 0]},
    "lights": [{"type": "point", "position": [2, 2, 5], "color": [1, 1, 1]}],
    "materials": {"m": {"diffuse": [0.8, 0.2, 0.2]}},
    "meshes": [{"primitive": "sphere", "radius": 1, "material": "m"}],
}


def with_change(path, value):
    obj = copy.deepcopy(BASE)
    d = obj
    keys = path.split(".")
    for k in keys[:-1]:
        d = d[int(k)] if isinstance(d, list) else d[k]
    last = keys[-1]
    if isinstance(d, list):
        d[int(last)] = value
    elif value is KeyError:
        del d[last]
    else:
        d[last] = value
    return obj


def test_builtin_scenes_listed_with_descriptions():
    scenes = dict(list_scenes())
    for name in ("demo", "gouraud", "shading"):
        assert name in scenes and len(scenes[name]) > 10


@pytest.mark.parametrize("name", [n for n, _ in list_scenes()])
def test_every_builtin_scene_renders_small_without_nan(name):
    scene = load_scene(name, size=(48, 36))
    golden = render_golden(scene)
    f = golden.frame
    assert f.shape == (36, 48, 3)
    assert np.all(np.isfinite(f)) and f.min() >= 0 and f.max() <= 1
    assert np.ptp(f) > 0.05  # something is drawn, not just the background


def test_demo_has_what_the_issue_asks_for():
    scene = load_scene("demo")
    assert isinstance(scene, Scene)
    assert (scene.width, scene.height, scene.aa) == (320, 240, "rgss4")
    assert len(scene.lights) == 2
    assert not np.allclose(
        scene.lights[0].color / scene.lights[0].color.max(),
        scene.lights[1].color / scene.lights[1].color.max(),
    )  # coloured
    mats = scene.materials
    assert any(
        m.texture is not None
        and m.texture.blocks is not None
        and m.normal_map is not None
        and m.specular.max() > 0
        for m in mats
    )
    assert {m.shading for m in scene.meshes} >= {"perpixel"}


def test_gouraud_and_shading_scenes():
    g = load_scene("gouraud")
    assert isinstance(g, HwScene) and g.num_triangles >= 30 and g.z is not None
    s = load_scene("shading")
    assert [m.shading for m in s.meshes] == ["flat", "gouraud", "phong", "perpixel"]


def test_issue_hw_scene_json_accepted_exactly(tmp_path):
    text = """{"width": 64, "height": 48, "background": [0, 0, 0],
     "triangles": [{"xy": [[1.5, 2.25], [60.0, 10.0], [20.0, 44.75]],
                    "rgb": [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
                    "z": [0.5, 0.5, 0.5]}]}"""
    p = tmp_path / "tri.json"
    p.write_text(text)
    scene = load_scene(str(p))
    assert isinstance(scene, HwScene) and scene.num_triangles == 1
    f = render_golden(scene).frame
    assert f.shape == (48, 64, 3) and f[20, 25].sum() > 0.5


def test_size_and_aa_overrides(tmp_path):
    s = load_scene("shading", size=(64, 20), aa="none")
    assert (s.width, s.height, s.aa) == (64, 20, "none")
    assert render_golden(s).frame.shape == (20, 64, 3)
    with pytest.raises(SceneError, match="jitter"):
        load_scene("shading", aa="jitter999")
    h = load_scene("gouraud", size=(160, 120))
    assert h.xy.max() <= 160 + 1e-9
    assert render_golden(h).frame.shape == (120, 160, 3)


def test_unknown_scene_name():
    with pytest.raises(SceneError, match="not a built-in scene"):
        load_scene("no_such_scene_anywhere")


@pytest.mark.parametrize(
    "path, value, match",
    [
        ("width", 0, r"width: 0 is outside"),
        ("camera.fov_y", 200, r"camera\.fov_y"),
        ("camera.near", -1, r"camera\.near"),
        ("camera.eye", [0, 0], r"camera\.eye"),
        ("camera.target", [0, 0, 5], r"camera\.target: must differ"),
        ("camera", KeyError, r"camera: missing"),
        ("lights.0.type", "spot", r"lights\[0\]\.type"),
        ("lights.0.color", [1, "x", 1], r"lights\[0\]\.color\[1\]"),
        ("materials.m.shininess", 0, r"materials\.m\.shininess"),
        ("materials.m.colour", 1, r"materials\.m: unknown field 'colour'"),
        ("materials.m.texture", {"source": "checker", "wrap": "mirror"}, r"materials\.m\.texture"),
        ("meshes.0.radius", -2, r"meshes\[0\]\.radius"),
        ("meshes.0.primitive", "cone", r"meshes\[0\]\.primitive"),
        ("meshes.0.material", "gold", r"meshes\[0\]\.material: 'gold' is not defined"),
        ("meshes.0.shading", "toon", r"meshes\[0\]\.shading"),
        ("meshes.0.segments", 2.5, r"meshes\[0\]\.segments"),
        ("aa", "fxaa", r"aa: unknown AA mode"),
        ("specular_model", "cook", r"specular_model"),
        ("cull", "sideways", r"cull"),
        ("shinyness", 3, r"unknown field 'shinyness'"),
    ],
)
def test_scene_errors_name_the_field(path, value, match):
    with pytest.raises(SceneError, match=match):
        parse_scene(with_change(path, value), "bad.json")


def test_scene_file_errors(tmp_path):
    p = tmp_path / "broken.json"
    p.write_text('{"width": 3,')
    with pytest.raises(SceneError, match=r"broken\.json: not valid JSON"):
        load_scene(str(p))
    p.write_text(json.dumps(with_change("meshes.0", {"file": "nope.obj"})))
    with pytest.raises(SceneError, match=r"meshes\[0\]\.file.*does not exist"):
        load_scene(str(p))


def test_obj_mesh_through_trimesh(tmp_path):
    # a unit quad facing +z, two triangles, with uvs
    (tmp_path / "quad.obj").write_text(
        "v -1 -1 0\nv 1 -1 0\nv 1 1 0\nv -1 1 0\n"
        "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nvn 0 0 1\n"
        "f 1/1/1 2/2/1 3/3/1\nf 1/1/1 3/3/1 4/4/1\n"
    )
    obj = with_change("meshes.0", {"file": "quad.obj", "material": "m", "shading": "phong"})
    obj["materials"]["m"]["texture"] = {
        "source": "checker",
        "size": [8, 8],
        "squares": 2,
        "filter": "nearest",
    }
    (tmp_path / "s.json").write_text(json.dumps(obj))
    scene = load_scene(str(tmp_path / "s.json"))
    mesh = scene.meshes[0]
    assert mesh.faces.shape == (2, 3)
    # OBJ's v points up; this model's v runs down the image rows: the top edge has v = 0
    top = mesh.uvs[np.argmax(mesh.positions[:, 1])]
    assert top[1] == pytest.approx(0.0)
    np.testing.assert_allclose(mesh.tangents[0], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(mesh.bitangents[0], [0, -1, 0], atol=1e-12)
    f = render_golden(scene).frame
    assert np.all(np.isfinite(f)) and np.ptp(f) > 0.1


@pytest.mark.parametrize("prim", ["sphere", "plane", "cube", "torus"])
def test_primitives_are_counter_clockwise_outside_with_consistent_frames(prim):
    from model.scenes import cube, plane, sphere, torus

    p, n, uv, t, b, f = {"sphere": sphere, "plane": plane, "cube": cube, "torus": torus}[prim]()
    tri = p[f]
    face_n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = np.linalg.norm(face_n, axis=1)
    live = area > 1e-12  # the sphere's pole triangles are degenerate
    assert np.all(np.einsum("ij,ij->i", face_n[live], n[f[live, 0]]) > 0)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0)
    # tangent and bitangent follow increasing u and v across each face
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    d1, d2 = uv[f][:, 1] - uv[f][:, 0], uv[f][:, 2] - uv[f][:, 0]
    det = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    ok = live & (np.abs(det) > 1e-12)
    dpdu = (e1 * d2[:, 1:2] - e2 * d1[:, 1:2])[ok] / det[ok, None]
    dpdv = (e2 * d1[:, 0:1] - e1 * d2[:, 0:1])[ok] / det[ok, None]
    assert np.all(np.einsum("ij,ij->i", dpdu, t[f[ok, 0]]) > 0)
    assert np.all(np.einsum("ij,ij->i", dpdv, b[f[ok, 0]]) > 0)


@pytest.mark.parametrize("ext", ["ply", "glb"])
def test_ply_and_gltf_meshes_through_trimesh(tmp_path, ext):
    import trimesh

    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    box.export(tmp_path / f"box.{ext}")
    obj = with_change(
        "meshes.0",
        {"file": f"box.{ext}", "material": "m", "shading": "phong", "rotation": [20, 30, 0]},
    )
    (tmp_path / "s.json").write_text(json.dumps(obj))
    scene = load_scene(str(tmp_path / "s.json"))
    assert scene.meshes[0].faces.shape == (12, 3)
    f = render_golden(scene).frame
    assert np.all(np.isfinite(f)) and (f.max(axis=-1) > 0).sum() > 50


@pytest.mark.slow
@pytest.mark.parametrize("name", [n for n, _ in list_scenes()])
def test_every_builtin_scene_at_its_own_size(name):
    scene = load_scene(name)
    g = render_golden(scene, keep_passes=True)
    assert g.frame.shape == (scene.height, scene.width, 3)
    assert np.all(np.isfinite(g.frame)) and g.frame.min() >= 0 and g.frame.max() <= 1
    if len(g.passes) > 1:
        np.testing.assert_allclose(g.frame, np.mean(g.passes, axis=0))
