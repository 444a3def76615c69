"""Scenes: the full JSON scene format, procedural and file meshes, built-in scenes.

A scene is either the hardware-level form (:mod:`model.hwscene`, recognised by a
top-level ``triangles``) or a full scene, parsed here into a :class:`Scene`::

    {"name": "demo", "description": "one line for `akcel scenes`",
     "width": 320, "height": 240, "background": [0.02, 0.02, 0.05], "aa": "rgss4",
     "camera": {"eye": [0, 1.5, 4], "target": [0, 0.5, 0], "up": [0, 1, 0],
                "fov_y": 45, "near": 0.1, "far": 100},
     "ambient": [0.1, 0.1, 0.1], "specular_model": "blinn", "shading": "phong",
     "cull": "back", "perspective_correct": true,
     "lights": [{"type": "point", "position": [3, 4, 2], "color": [1, 0.8, 0.6]},
                {"type": "directional", "direction": [-1, -1, 0], "color": [0.3, 0.4, 1]}],
     "textures": {"bricks": {"source": "skimage:brick", "dxt1": true, "mipmap": true}},
     "materials": {"floor": {"diffuse": [1, 1, 1], "specular": [0.2, 0.2, 0.2],
                             "shininess": 16, "texture": "bricks",
                             "bump": {"height": "bricks", "strength": 3}}},
     "meshes": [{"primitive": "sphere", "radius": 1, "segments": 48, "rings": 24,
                 "position": [0, 1, 0], "rotation": [0, 30, 0], "scale": 1,
                 "material": "floor", "shading": "perpixel", "uv_scale": [2, 1]},
                {"file": "bunny.obj", "material": "floor"}]}

- ``lights``: ``point`` (``position``, optional ``attenuation`` [c, l, q]: the colour is
  divided by ``c + l*d + q*d^2`` at distance d) or ``directional`` (``direction``: the
  way the light travels, so the surface->light vector is ``-direction``); ``color`` per
  channel (an intensity: values above 1 are allowed, the result is clamped).
- ``materials``: ``ambient``/``diffuse``/``specular`` [r, g, b] (a single number means
  grey), ``shininess`` 1..128, ``texture`` (modulates the lit colour), ``normal_map`` (a
  tangent-space DOT3 map, 8-bit channels expanded as 2x-1) or ``bump`` (a height texture
  and a ``strength``, turned into a normal map by finite differences).
- ``meshes``: ``primitive`` sphere / plane / cube / torus, or ``file`` (OBJ, PLY, glTF
  ... through trimesh, relative to the scene file). ``shading``: flat / gouraud / phong /
  perpixel (default: the scene's ``shading``). ``position``, ``rotation`` (degrees about
  X, then Y, then Z), ``scale``, ``uv_scale`` (texture repeats), ``flip_normals``.
  Every primitive is counter-clockwise seen from outside; uv: sphere u = longitude,
  v = colatitude (0 at the top); plane u along +x, v along +z; cube faces upright seen
  from outside; torus u along the ring, v around the tube.
- Defaults: material ambient 1, diffuse 0.8, specular 0, shininess 16; scene ambient
  light 0.1, specular model ``blinn``, shading ``phong``, cull ``none``, aa ``none``.
- Textures: see :func:`model.texture.load_texture`.

Every error is a :class:`SceneError` naming the file and the field path
(``meshes[2].radius``), the value and what is allowed. ``--size``/``--aa`` override.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import AkcelError, SceneError
from .hwscene import HwScene, is_hw_scene, parse_hw_scene
from .lighting import SPECULAR_MODELS, Material, normalize

SCENES_DIR = Path(__file__).with_name("scenes_data")
SHADING_MODES = ("flat", "gouraud", "phong", "perpixel")
PRIMITIVES = ("sphere", "plane", "cube", "torus")
CULL_MODES = ("none", "back", "front")
MAX_SIZE = 4096
MAX_LIGHTS = 8
MAX_TRIANGLES = 2_000_000


# ----------------------------------------------------------------------------- data model


@dataclass
class Camera:
    eye: np.ndarray  #: (3,) world position
    target: np.ndarray  #: (3,) point looked at
    up: np.ndarray  #: (3,) up direction
    fov_y: float = 45.0  #: vertical field of view, degrees
    near: float = 0.1
    far: float = 100.0


@dataclass
class Light:
    kind: str  #: "point" | "directional"
    color: np.ndarray  #: (3,) per-channel intensity IL
    position: np.ndarray | None = None  #: point lights
    direction: np.ndarray | None = None  #: directional: the way the light travels (unit)
    attenuation: tuple | None = None  #: point lights: (c, l, q), IL / (c + l*d + q*d^2)


@dataclass
class SurfaceMaterial(Material):
    """A :class:`model.lighting.Material` plus its maps (:class:`model.texture.Texture`)."""

    name: str = ""
    texture: object | None = None  #: colour texture, modulates the lit colour
    normal_map: object | None = None  #: tangent-space normals, texels expanded to [-1, 1]
    bump_strength: float = 0.0  #: the strength the normal map was made with (0: given map)


@dataclass
class Mesh:
    """Triangles in world space with per-vertex attributes (after the mesh's transform)."""

    positions: np.ndarray  #: (V, 3) world
    normals: np.ndarray  #: (V, 3) unit, world
    uvs: np.ndarray  #: (V, 2) texture coordinates (uv_scale applied)
    tangents: np.ndarray  #: (V, 3) world direction of increasing u
    bitangents: np.ndarray  #: (V, 3) world direction of increasing v
    faces: np.ndarray  #: (F, 3) int64 vertex indices
    material: int = 0  #: index into Scene.materials
    shading: str = "phong"
    name: str = ""


@dataclass
class Scene:
    """A full scene: camera, lights, materials, meshes, shading and AA settings."""

    width: int
    height: int
    camera: Camera
    lights: list
    materials: list
    meshes: list
    background: np.ndarray = field(default_factory=lambda: np.zeros(3))
    ambient: np.ndarray = field(default_factory=lambda: np.full(3, 0.1))
    aa: str = "none"
    specular_model: str = "blinn"
    cull: str = "none"
    perspective_correct: bool = True
    name: str = ""
    description: str = ""
    subpixel_bits: int = 4

    @property
    def num_triangles(self) -> int:
        return int(sum(m.faces.shape[0] for m in self.meshes))


# ----------------------------------------------------------------------------- validation


class _Ctx:
    """Field-path aware validators: every message starts with the file and the field."""

    def __init__(self, source: str):
        self.source = source

    def err(self, path: str, msg: str) -> SceneError:
        return SceneError(f"{self.source}: {path}: {msg}")

    def obj(self, v, path: str, keys) -> dict:
        if not isinstance(v, dict):
            raise self.err(path, f"must be an object, not {v!r}")
        bad = sorted(set(v) - set(keys))
        if bad:
            raise self.err(path, f"unknown field {bad[0]!r}; allowed: {', '.join(sorted(keys))}")
        return v

    def num(self, v, path: str, lo=-math.inf, hi=math.inf, lo_open=False) -> float:
        if not isinstance(v, int | float) or isinstance(v, bool) or not math.isfinite(v):
            raise self.err(path, f"must be a finite number, not {v!r}")
        if v < lo or v > hi or (lo_open and v == lo):
            lo_b = "(" if lo_open else "["
            raise self.err(path, f"{v!r} is outside the allowed range {lo_b}{lo:g}, {hi:g}]")
        return float(v)

    def integer(self, v, path: str, lo: int, hi: int) -> int:
        if not isinstance(v, int) or isinstance(v, bool):
            raise self.err(path, f"must be an integer in {lo}..{hi}, not {v!r}")
        if not lo <= v <= hi:
            raise self.err(path, f"{v} is outside the allowed range {lo}..{hi}")
        return v

    def vec(self, v, n: int, path: str, lo=-1e6, hi=1e6) -> np.ndarray:
        if isinstance(v, int | float) and not isinstance(v, bool) and n == 3:
            v = [v, v, v]
        if not isinstance(v, list | tuple) or len(v) != n:
            raise self.err(path, f"must be a list of {n} numbers, not {v!r}")
        return np.array([self.num(x, f"{path}[{i}]", lo, hi) for i, x in enumerate(v)])

    def choice(self, v, path: str, allowed) -> str:
        if v not in allowed:
            raise self.err(path, f"{v!r} is not one of {', '.join(allowed)}")
        return v

    def boolean(self, v, path: str) -> bool:
        if not isinstance(v, bool):
            raise self.err(path, f"must be true or false, not {v!r}")
        return v

    def string(self, v, path: str) -> str:
        if not isinstance(v, str):
            raise self.err(path, f"must be a string, not {v!r}")
        return v


_TOP = (
    "name",
    "description",
    "width",
    "height",
    "background",
    "aa",
    "camera",
    "lights",
    "ambient",
    "specular_model",
    "shading",
    "cull",
    "perspective_correct",
    "textures",
    "materials",
    "meshes",
    "subpixel_bits",
)
_CAMERA = ("eye", "target", "up", "fov_y", "near", "far")
_LIGHT = ("type", "position", "direction", "color", "attenuation")
_MATERIAL = ("ambient", "diffuse", "specular", "shininess", "texture", "normal_map", "bump")
_MESH_COMMON = (
    "primitive",
    "file",
    "position",
    "rotation",
    "scale",
    "material",
    "shading",
    "uv_scale",
    "name",
    "flip_normals",
)
_PRIM_PARAMS = {
    "sphere": {"radius": 1.0, "segments": 32, "rings": 16},
    "plane": {"size": [2.0, 2.0], "subdivisions": 1},
    "cube": {"size": 1.0},
    "torus": {"major_radius": 1.0, "minor_radius": 0.35, "segments": 48, "rings": 24},
}


def _check_aa(ctx: _Ctx, aa, path="aa") -> str:
    from .aa import aa_pattern

    if not isinstance(aa, str):
        raise ctx.err(path, f"must be a string naming an AA mode, not {aa!r}")
    try:
        aa_pattern(aa)
    except AkcelError as exc:
        raise ctx.err(path, str(exc)) from None
    return aa


def parse_scene(obj: dict, source: str = "<scene>", base_dir: str | Path = ".") -> Scene:
    """Validate a parsed full-scene JSON object and build the :class:`Scene` (meshes and
    textures loaded)."""
    from .texture import TextureError, load_texture

    ctx = _Ctx(source)
    ctx.obj(obj, "scene", _TOP)
    for key in ("width", "height", "camera", "meshes"):
        if key not in obj:
            raise ctx.err(key, "missing required field")
    width = ctx.integer(obj["width"], "width", 1, MAX_SIZE)
    height = ctx.integer(obj["height"], "height", 1, MAX_SIZE)
    background = ctx.vec(obj.get("background", [0, 0, 0]), 3, "background", 0, 1)
    aa = _check_aa(ctx, obj.get("aa", "none"))
    spec_model = ctx.choice(obj.get("specular_model", "blinn"), "specular_model", SPECULAR_MODELS)
    default_shading = ctx.choice(obj.get("shading", "phong"), "shading", SHADING_MODES)
    cull = ctx.choice(obj.get("cull", "none"), "cull", CULL_MODES)
    persp = ctx.boolean(obj.get("perspective_correct", True), "perspective_correct")
    sub_bits = ctx.integer(obj.get("subpixel_bits", 4), "subpixel_bits", 0, 8)
    ambient = ctx.vec(obj.get("ambient", [0.1, 0.1, 0.1]), 3, "ambient", 0, 16)

    cam = ctx.obj(obj["camera"], "camera", _CAMERA)
    for key in ("eye", "target"):
        if key not in cam:
            raise ctx.err(f"camera.{key}", "missing required field")
    camera = Camera(
        eye=ctx.vec(cam["eye"], 3, "camera.eye"),
        target=ctx.vec(cam["target"], 3, "camera.target"),
        up=ctx.vec(cam.get("up", [0, 1, 0]), 3, "camera.up"),
        fov_y=ctx.num(cam.get("fov_y", 45.0), "camera.fov_y", 1.0, 170.0),
        near=ctx.num(cam.get("near", 0.1), "camera.near", 0.0, 1e5, lo_open=True),
        far=ctx.num(cam.get("far", 100.0), "camera.far", 0.0, 1e7, lo_open=True),
    )
    if camera.far <= camera.near:
        raise ctx.err("camera.far", f"{camera.far:g} must be greater than near ({camera.near:g})")
    view_dir = camera.target - camera.eye
    if np.linalg.norm(view_dir) == 0:
        raise ctx.err("camera.target", "must differ from camera.eye")
    if np.linalg.norm(np.cross(view_dir, camera.up)) < 1e-9 * np.linalg.norm(view_dir):
        raise ctx.err("camera.up", f"{camera.up.tolist()} is parallel to the view direction")

    lights_in = obj.get("lights", [])
    if not isinstance(lights_in, list) or len(lights_in) > MAX_LIGHTS:
        raise ctx.err("lights", f"must be a list of at most {MAX_LIGHTS} lights")
    lights = []
    for i, li in enumerate(lights_in):
        p = f"lights[{i}]"
        ctx.obj(li, p, _LIGHT)
        kind = ctx.choice(li.get("type", "point"), f"{p}.type", ("point", "directional"))
        color = ctx.vec(li.get("color", [1, 1, 1]), 3, f"{p}.color", 0, 16)
        if kind == "point":
            if "position" not in li:
                raise ctx.err(f"{p}.position", "missing (a point light needs a position)")
            att = None
            if "attenuation" in li:
                att = tuple(ctx.vec(li["attenuation"], 3, f"{p}.attenuation", 0, 1e6))
                if att[0] <= 0:
                    raise ctx.err(f"{p}.attenuation[0]", "the constant term must be > 0")
            lights.append(
                Light(
                    kind,
                    color,
                    position=ctx.vec(li["position"], 3, f"{p}.position"),
                    attenuation=att,
                )
            )
        else:
            if "direction" not in li:
                raise ctx.err(f"{p}.direction", "missing (a directional light needs one)")
            d = ctx.vec(li["direction"], 3, f"{p}.direction")
            if not np.any(d):
                raise ctx.err(f"{p}.direction", "must not be the zero vector")
            lights.append(Light(kind, color, direction=d / np.linalg.norm(d)))

    tex_in = obj.get("textures", {})
    if not isinstance(tex_in, dict):
        raise ctx.err("textures", "must be an object mapping names to texture specs")
    textures = {}

    def texture(ref, path):
        """A texture by name (from ``textures``) or an inline spec."""
        if isinstance(ref, str) and ref in tex_in:
            if ref not in textures:
                try:
                    textures[ref] = load_texture(
                        tex_in[ref], base_dir, f"{source}: textures.{ref}", name=ref
                    )
                except TextureError:
                    raise
                except AkcelError as exc:
                    raise ctx.err(f"textures.{ref}", str(exc)) from None
            return textures[ref]
        try:
            return load_texture(ref, base_dir, f"{source}: {path}")
        except TextureError:
            raise
        except AkcelError as exc:
            raise ctx.err(path, str(exc)) from None

    mats_in = obj.get("materials", {})
    if not isinstance(mats_in, dict):
        raise ctx.err("materials", "must be an object mapping names to materials")
    materials = []
    mat_index = {}
    for name, m in mats_in.items():
        p = f"materials.{name}"
        ctx.obj(m, p, _MATERIAL)
        try:
            mat = SurfaceMaterial(
                ambient=ctx.vec(m.get("ambient", 1.0), 3, f"{p}.ambient", 0, 16),
                diffuse=ctx.vec(m.get("diffuse", 0.8), 3, f"{p}.diffuse", 0, 16),
                specular=ctx.vec(m.get("specular", 0.0), 3, f"{p}.specular", 0, 16),
                shininess=ctx.num(m.get("shininess", 16.0), f"{p}.shininess", 1, 128),
                name=name,
            )
        except SceneError:
            raise
        except AkcelError as exc:
            raise ctx.err(p, str(exc)) from None
        if "texture" in m:
            mat.texture = texture(m["texture"], f"{p}.texture")
        if "normal_map" in m and "bump" in m:
            raise ctx.err(p, "give either normal_map or bump, not both")
        if "normal_map" in m:
            mat.normal_map = _normal_map_from_texture(texture(m["normal_map"], f"{p}.normal_map"))
        if "bump" in m:
            b = ctx.obj(m["bump"], f"{p}.bump", ("height", "strength", "filter"))
            if "height" not in b:
                raise ctx.err(f"{p}.bump.height", "missing (a height texture)")
            strength = ctx.num(b.get("strength", 2.0), f"{p}.bump.strength", -1000, 1000)
            flt = ctx.choice(
                b.get("filter", "bilinear"), f"{p}.bump.filter", ("nearest", "bilinear")
            )
            mat.normal_map = _normal_map_from_height(
                texture(b["height"], f"{p}.bump.height"), strength, flt
            )
            mat.bump_strength = strength
        mat_index[name] = len(materials)
        materials.append(mat)
    if not materials:
        materials.append(SurfaceMaterial(name="default", ambient=np.ones(3)))
        mat_index["default"] = 0

    meshes_in = obj["meshes"]
    if not isinstance(meshes_in, list):
        raise ctx.err("meshes", "must be a list of meshes")
    meshes = []
    for i, mo in enumerate(meshes_in):
        meshes.append(_parse_mesh(ctx, mo, f"meshes[{i}]", mat_index, default_shading, base_dir))
    total = sum(m.faces.shape[0] for m in meshes)
    if total > MAX_TRIANGLES:
        raise ctx.err("meshes", f"{total} triangles; at most {MAX_TRIANGLES} allowed")

    return Scene(
        width=width,
        height=height,
        camera=camera,
        lights=lights,
        materials=materials,
        meshes=meshes,
        background=background,
        ambient=ambient,
        aa=aa,
        specular_model=spec_model,
        cull=cull,
        perspective_correct=persp,
        name=ctx.string(obj.get("name", ""), "name") or Path(source).stem,
        description=ctx.string(obj.get("description", ""), "description"),
        subpixel_bits=sub_bits,
    )


def _normal_map_from_texture(tex):
    """A DOT3 normal map: the 8-bit texels expanded as 2x/255 - 1 (the hardware's view)."""
    from .bump import expand_normal_u8
    from .texture import Texture

    u8 = tex.u8 if tex.u8 is not None else np.floor(tex.texels * 255 + 0.5).astype(np.uint8)
    if u8.shape[2] == 1:
        raise SceneError(f"normal map {tex.name!r} has one channel; a normal map needs RGB")
    return Texture(
        texels=expand_normal_u8(u8[..., :3]),
        name=tex.name,
        filter=tex.filter,
        wrap=tex.wrap,
        u8=u8[..., :3],
        mip_u8=[u8[..., :3]],
    )


def _normal_map_from_height(tex, strength: float, flt: str):
    """A height texture turned into an 8-bit DOT3 normal map (what the hardware stores)."""
    from .bump import encode_normal_u8, expand_normal_u8, height_to_normals
    from .texture import Texture, grey, quantized_mips

    normals = height_to_normals(grey(tex.texels), strength, wrap=tex.wrap == "wrap")
    u8 = encode_normal_u8(normals)
    # the height texture's mipmap flag carries over: averaged normals (renormalized when
    # sampled) keep distant bumps from sparkling; each level is stored as 8-bit texels
    mip_u8 = quantized_mips(u8) if tex.mips is not None else [u8]
    return Texture(
        texels=expand_normal_u8(u8),
        name=f"{tex.name}:normals",
        filter=flt,
        wrap=tex.wrap,
        u8=u8,
        mips=[expand_normal_u8(lv) for lv in mip_u8] if len(mip_u8) > 1 else None,
        mip_u8=mip_u8,
    )


# ----------------------------------------------------------------------------- meshes


def _rotation(deg) -> np.ndarray:
    """Rotation matrix of Euler angles in degrees, applied X first, then Y, then Z."""
    ax, ay, az = np.radians(deg)
    cx, sx, cy, sy, cz, sz = np.cos(ax), np.sin(ax), np.cos(ay), np.sin(ay), np.cos(az), np.sin(az)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


def sphere(radius=1.0, segments=32, rings=16):
    """UV sphere: u = longitude / 2pi (around +y), v = colatitude / pi (v = 0 at the top)."""
    u = np.linspace(0.0, 1.0, segments + 1)
    v = np.linspace(0.0, 1.0, rings + 1)
    uu, vv = np.meshgrid(u, v)
    phi, theta = uu * 2 * np.pi, vv * np.pi
    n = np.stack([np.sin(theta) * np.sin(phi), np.cos(theta), np.sin(theta) * np.cos(phi)], -1)
    t = np.stack([np.cos(phi), np.zeros_like(phi), -np.sin(phi)], -1)
    b = np.stack([np.cos(theta) * np.sin(phi), -np.sin(theta), np.cos(theta) * np.cos(phi)], -1)
    faces = _grid_faces(rings, segments)
    return (
        n.reshape(-1, 3) * radius,
        n.reshape(-1, 3),
        np.stack([uu, vv], -1).reshape(-1, 2),
        t.reshape(-1, 3),
        b.reshape(-1, 3),
        faces,
    )


def torus(major_radius=1.0, minor_radius=0.35, segments=48, rings=24):
    """Torus around +y: u along the big circle, v around the tube."""
    u = np.linspace(0.0, 1.0, segments + 1)
    v = np.linspace(0.0, 1.0, rings + 1)
    uu, vv = np.meshgrid(u, v)
    phi, psi = uu * 2 * np.pi, vv * 2 * np.pi
    ring = np.stack([np.sin(phi), np.zeros_like(phi), np.cos(phi)], -1)
    up = np.array([0.0, 1.0, 0.0])
    n = ring * np.cos(psi)[..., None] + up * np.sin(psi)[..., None]
    p = ring * major_radius + n * minor_radius
    t = np.stack([np.cos(phi), np.zeros_like(phi), -np.sin(phi)], -1)
    b = -ring * np.sin(psi)[..., None] + up * np.cos(psi)[..., None]
    faces = _grid_faces(rings, segments)[:, ::-1].copy()  # counter-clockwise from outside
    return (
        p.reshape(-1, 3),
        n.reshape(-1, 3),
        np.stack([uu, vv], -1).reshape(-1, 2),
        t.reshape(-1, 3),
        b.reshape(-1, 3),
        faces,
    )


def plane(size=(2.0, 2.0), subdivisions=1):
    """A plane in XZ facing +y, centred at the origin; u along +x, v along +z."""
    sx, sz = size
    k = subdivisions
    u = np.linspace(0.0, 1.0, k + 1)
    uu, vv = np.meshgrid(u, u)
    p = np.stack([(uu - 0.5) * sx, np.zeros_like(uu), (vv - 0.5) * sz], -1).reshape(-1, 3)
    nv = p.shape[0]
    n = np.tile([0.0, 1.0, 0.0], (nv, 1))
    t = np.tile([1.0, 0.0, 0.0], (nv, 1))
    b = np.tile([0.0, 0.0, 1.0], (nv, 1))
    return p, n, np.stack([uu, vv], -1).reshape(-1, 2), t, b, _grid_faces(k, k)


def cube(size=1.0):
    """An axis-aligned cube, 4 vertices per face (sharp edges), uv 0..1 on every face,
    each image upright as seen from outside (side faces: v down = -y; top and bottom: u
    along +x)."""
    h = size / 2
    ps, ns, uvs, ts, bs, fs = [], [], [], [], [], []
    up = np.array([0.0, 1.0, 0.0])
    for axis in range(3):
        for sign in (1.0, -1.0):
            n = np.zeros(3)
            n[axis] = sign
            if axis == 1:  # top / bottom: u along +x, v toward +z on top, -z below
                t = np.array([1.0, 0.0, 0.0])
                b = np.array([0.0, 0.0, sign])
            else:  # sides: u to the right seen from outside, v down
                t = np.cross(up, n)
                b = -up
            base = len(ps)
            for du, dv in ((0, 0), (1, 0), (1, 1), (0, 1)):
                ps.append(h * (n + (2 * du - 1) * t + (2 * dv - 1) * b))
                ns.append(n)
                uvs.append((du, dv))
                ts.append(t)
                bs.append(b)
            quad = [(base, base + 1, base + 2), (base, base + 2, base + 3)]
            if np.dot(np.cross(t, b), n) < 0:  # keep every face counter-clockwise outside
                quad = [q[::-1] for q in quad]
            fs += quad
    return (
        np.array(ps),
        np.array(ns),
        np.array(uvs, float),
        np.array(ts),
        np.array(bs),
        np.array(fs, np.int64),
    )


def _grid_faces(rows: int, cols: int) -> np.ndarray:
    r, c = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    a = r * (cols + 1) + c
    b = a + 1
    d = a + (cols + 1)
    e = d + 1
    return np.concatenate(
        [np.stack([a, d, b], -1).reshape(-1, 3), np.stack([b, d, e], -1).reshape(-1, 3)]
    ).astype(np.int64)


def compute_tangents(positions, normals, uvs, faces):
    """Per-vertex tangent and bitangent from the uv mapping (accumulated per face);
    vertices with no usable uv get an arbitrary frame perpendicular to the normal."""
    p = positions[faces]
    w = uvs[faces]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    d1, d2 = w[:, 1] - w[:, 0], w[:, 2] - w[:, 0]
    det = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    inv = np.divide(1.0, det, out=np.zeros_like(det), where=np.abs(det) > 1e-20)[:, None]
    ft = (e1 * d2[:, 1:2] - e2 * d1[:, 1:2]) * inv
    fb = (e2 * d1[:, 0:1] - e1 * d2[:, 0:1]) * inv
    t = np.zeros_like(positions)
    b = np.zeros_like(positions)
    for k in range(3):
        np.add.at(t, faces[:, k], ft)
        np.add.at(b, faces[:, k], fb)
    fallback = np.cross(
        normals, np.where(np.abs(normals[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
    )
    bad = np.linalg.norm(t, axis=1) < 1e-12
    t[bad] = fallback[bad]
    badb = np.linalg.norm(b, axis=1) < 1e-12
    b[badb] = np.cross(normals, t)[badb]
    return normalize(t), normalize(b)


def _load_mesh_file(ctx: _Ctx, path_str: str, path: str, base_dir):
    try:
        import trimesh
    except ImportError:  # pragma: no cover - trimesh is a dependency
        raise ctx.err(path, "mesh files need trimesh (pip install trimesh)") from None
    fpath = Path(path_str)
    if not fpath.is_absolute():
        fpath = Path(base_dir) / fpath
    if not fpath.exists():
        raise ctx.err(path, f"mesh file {str(fpath)!r} does not exist")
    try:
        loaded = trimesh.load(fpath, force="mesh", process=False)
    except Exception as exc:
        raise ctx.err(path, f"cannot read mesh {str(fpath)!r}: {exc}") from None
    if not hasattr(loaded, "faces") or len(loaded.faces) == 0:
        raise ctx.err(path, f"mesh file {str(fpath)!r} holds no triangles")
    pos = np.asarray(loaded.vertices, dtype=np.float64)
    faces = np.asarray(loaded.faces, dtype=np.int64)
    nrm = normalize(np.asarray(loaded.vertex_normals, dtype=np.float64))
    uv = getattr(getattr(loaded, "visual", None), "uv", None)
    if uv is None or len(uv) != len(pos):
        # no uv mapping: a spherical projection, so that textures still show something
        c = pos - pos.mean(axis=0)
        r = normalize(c)
        uv = np.stack(
            [
                0.5 + np.arctan2(r[:, 0], r[:, 2]) / (2 * np.pi),
                np.arccos(np.clip(r[:, 1], -1, 1)) / np.pi,
            ],
            -1,
        )
    else:
        uv = np.asarray(uv, dtype=np.float64).copy()
        uv[:, 1] = 1.0 - uv[:, 1]  # OBJ/glTF-style v up -> this model's v down the rows
    t, b = compute_tangents(pos, nrm, uv, faces)
    return pos, nrm, uv, t, b, faces


def _parse_mesh(ctx: _Ctx, mo, path: str, mat_index: dict, default_shading: str, base_dir):
    if not isinstance(mo, dict):
        raise ctx.err(path, f"must be an object, not {mo!r}")
    if ("primitive" in mo) == ("file" in mo):
        raise ctx.err(path, "needs exactly one of 'primitive' or 'file'")
    if "primitive" in mo:
        prim = ctx.choice(mo["primitive"], f"{path}.primitive", PRIMITIVES)
        params = _PRIM_PARAMS[prim]
        ctx.obj(mo, path, (*_MESH_COMMON, *params))
        kw = {}
        for key, default in params.items():
            v = mo.get(key, default)
            fp = f"{path}.{key}"
            if key in ("segments", "rings"):
                kw[key] = ctx.integer(v, fp, 3, 1024)
            elif key == "subdivisions":
                kw[key] = ctx.integer(v, fp, 1, 1024)
            elif key == "size" and prim == "plane":
                kw[key] = tuple(ctx.vec(v, 2, fp, 0, 1e6))
                if min(kw[key]) <= 0:
                    raise ctx.err(fp, f"{v!r}: both sizes must be > 0")
            else:
                kw[key] = ctx.num(v, fp, 0.0, 1e6, lo_open=True)
        geo = {"sphere": sphere, "plane": plane, "cube": cube, "torus": torus}[prim](**kw)
    else:
        ctx.obj(mo, path, _MESH_COMMON)
        geo = _load_mesh_file(ctx, ctx.string(mo["file"], f"{path}.file"), f"{path}.file", base_dir)
    pos, nrm, uv, tan, bit, faces = geo

    uv_scale = ctx.vec(mo.get("uv_scale", [1, 1]), 2, f"{path}.uv_scale", -1e4, 1e4)
    rot = _rotation(ctx.vec(mo.get("rotation", [0, 0, 0]), 3, f"{path}.rotation"))
    scale = mo.get("scale", 1.0)
    s = (
        ctx.vec(scale, 3, f"{path}.scale")
        if isinstance(scale, list)
        else np.full(3, ctx.num(scale, f"{path}.scale"))
    )
    if np.any(s == 0):
        raise ctx.err(f"{path}.scale", f"{scale!r}: no component may be 0")
    offset = ctx.vec(mo.get("position", [0, 0, 0]), 3, f"{path}.position")
    lin = rot @ np.diag(s)
    normal_m = np.linalg.inv(lin).T
    pos_w = pos @ lin.T + offset
    nrm_w = normalize(nrm @ normal_m.T)
    # the frame follows the surface, so tangents scale by the *scaled* u/v directions
    tan_w = tan @ lin.T / max(abs(uv_scale[0]), 1e-12) * np.sign(uv_scale[0] or 1)
    bit_w = bit @ lin.T / max(abs(uv_scale[1]), 1e-12) * np.sign(uv_scale[1] or 1)
    if mo.get("flip_normals", False):
        nrm_w = -nrm_w
        faces = faces[:, ::-1].copy()
    mat = mo.get("material", None)
    if mat is None:
        mat_i = 0
    else:
        if mat not in mat_index:
            raise ctx.err(
                f"{path}.material",
                f"{mat!r} is not defined in materials (defined: {', '.join(mat_index) or 'none'})",
            )
        mat_i = mat_index[mat]
    shading = ctx.choice(mo.get("shading", default_shading), f"{path}.shading", SHADING_MODES)
    return Mesh(
        positions=pos_w,
        normals=nrm_w,
        uvs=uv * uv_scale,
        tangents=tan_w,
        bitangents=bit_w,
        faces=faces.astype(np.int64),
        material=mat_i,
        shading=shading,
        name=ctx.string(mo.get("name", ""), f"{path}.name"),
    )


# ----------------------------------------------------------------------------- loading


def _read_json(path: Path):
    try:
        text = path.read_text()
    except OSError as exc:
        raise SceneError(f"{path}: cannot read the scene file ({exc.strerror})") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise SceneError(
            f"{path}: not valid JSON ({exc.msg} at line {exc.lineno}, column {exc.colno})"
        ) from None


def _builtin_files() -> dict[str, Path]:
    return {p.stem: p for p in sorted(SCENES_DIR.glob("*.json"))}


def list_scenes() -> list[tuple[str, str]]:
    """Built-in scenes (name, one-line description): the JSON files in model/scenes_data."""
    out = []
    for name, path in _builtin_files().items():
        try:
            desc = json.loads(path.read_text()).get("description", "")
        except (OSError, json.JSONDecodeError, AttributeError):
            desc = "(unreadable scene file)"
        out.append((name, str(desc).splitlines()[0] if desc else ""))
    return out


def parse_any(obj, source: str = "<scene>", base_dir: str | Path = ".") -> HwScene | Scene:
    """A parsed JSON object as a hardware-level or a full scene."""
    if not isinstance(obj, dict):
        raise SceneError(f"{source}: a scene must be a JSON object, not {type(obj).__name__}")
    if is_hw_scene(obj):
        return parse_hw_scene(obj, source)
    return parse_scene(obj, source, base_dir)


def load_scene(spec: str, size=None, aa=None) -> HwScene | Scene:
    """A built-in scene name or a JSON file path, with optional ``size`` (W, H) and ``aa``
    overrides. A full scene keeps its field of view (the image is re-projected at the new
    size); a hardware-level scene's pixel coordinates are scaled to the new size."""
    builtins = _builtin_files()
    path = builtins.get(spec)
    if path is None:
        path = Path(spec)
        if not path.exists():
            names = ", ".join(builtins) or "none"
            raise SceneError(f"scene {spec!r}: not a built-in scene ({names}) nor an existing file")
    obj = _read_json(path)
    scene = parse_any(obj, str(path), path.parent)
    if isinstance(obj, dict) and not obj.get("name"):
        scene.name = path.stem
    if size is not None:
        w, h = (int(v) for v in size)
        if not (1 <= w <= MAX_SIZE and 1 <= h <= MAX_SIZE):
            raise SceneError(f"--size {w}x{h}: width and height must be in 1..{MAX_SIZE}")
        if isinstance(scene, HwScene):
            scene.xy = scene.xy * np.array([w / scene.width, h / scene.height])
        scene.width, scene.height = w, h
    if aa is not None:
        scene.aa = _check_aa(_Ctx("--aa"), aa, "mode")
    return scene
