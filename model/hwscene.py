"""The hardware-level scene: screen-space Gouraud triangles, as the rasterizer RTL sees them.

JSON form (accepted exactly as the issue writes it)::

    {"width": 64, "height": 48, "background": [0, 0, 0],
     "triangles": [{"xy": [[1.5, 2.25], [60.0, 10.0], [20.0, 44.75]],
                    "rgb": [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
                    "z": [0.5, 0.5, 0.5]}],
     "aa": "rgss4"}

- ``width``, ``height``: integers in 1..4096.
- ``background``: optional RGB in [0, 1] (default black).
- ``triangles``: list (may be empty); each has ``xy`` (3 vertices of 2 finite pixel
  coordinates in [-32768, 32768], origin at the top-left corner of the frame, y down),
  ``rgb`` (3 vertices of 3 values in [0, 1]) and optionally ``z`` (3 values in [0, 1]).
  If any triangle has ``z``, all must (depth test less-than, buffer cleared to 1.0);
  without ``z`` triangles are drawn in order, later over earlier. No culling.
- ``aa``: optional AA mode name (:data:`model.aa.AA_MODES`), default ``none``.
- ``name``, ``description``: optional strings.

Any other key is rejected (a misspelt key would otherwise be silently ignored). Every
error is a :class:`SceneError` naming the source, the field path (``triangles[3].rgb[1]``),
the value and the allowed range.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import AkcelError, SceneError

MAX_SIZE = 4096
#: Largest |pixel coordinate| accepted: keeps every snapped, supersampled edge function
#: far inside int64 while allowing triangles that reach well outside a 4096 frame.
MAX_COORD = 32768.0

_TOP_KEYS = ("width", "height", "background", "triangles", "aa", "name", "description")
_TRI_KEYS = ("xy", "rgb", "z")


@dataclass
class HwScene:
    """Screen-space Gouraud triangles; see the module docstring for the meaning of each field."""

    width: int
    height: int
    background: np.ndarray  #: (3,) float64 in [0, 1]
    xy: np.ndarray  #: (T, 3, 2) float64 pixel coordinates, origin top-left, y down
    rgb: np.ndarray  #: (T, 3, 3) float64 in [0, 1]
    z: np.ndarray | None  #: (T, 3) float64 in [0, 1], or None (no depth test)
    aa: str = "none"
    name: str = ""

    def __post_init__(self):
        """Scenes built in code get the checks a JSON file gets (shapes, finiteness, ranges),
        with the same SceneError, and arrays normalized to float64."""
        where = f"HwScene {self.name!r}" if self.name else "HwScene"
        for key in ("width", "height"):
            v = getattr(self, key)
            if (
                not isinstance(v, int | np.integer)
                or isinstance(v, bool)
                or not (1 <= v <= MAX_SIZE)
            ):
                raise SceneError(f"{where}: {key} = {v!r}, allowed integers 1..{MAX_SIZE}")
        self.xy = _checked_array(self.xy, (None, 3, 2), "xy", where, MAX_COORD, -MAX_COORD)
        n = self.xy.shape[0]
        self.rgb = _checked_array(self.rgb, (n, 3, 3), "rgb", where, 1.0)
        self.background = _checked_array(self.background, (3,), "background", where, 1.0)
        if self.z is not None:
            self.z = _checked_array(self.z, (n, 3), "z", where, 1.0)
        if not isinstance(self.aa, str):
            raise SceneError(f"{where}: aa must be an AA mode name, not {self.aa!r}")

    @property
    def num_triangles(self) -> int:
        return int(self.xy.shape[0])


def _checked_array(v, shape, what, where, hi, lo=0.0) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise SceneError(f"{where}: {what} must be numbers of shape {shape}") from None
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
        want = "(" + ", ".join("T" if s is None else str(s) for s in shape) + ")"
        raise SceneError(f"{where}: {what} has shape {a.shape}, expected {want}")
    if a.size and not np.all(np.isfinite(a)):
        raise SceneError(f"{where}: {what} contains a non-finite value")
    if a.size and (a.min() < lo or a.max() > hi):
        bad = a.min() if a.min() < lo else a.max()
        raise SceneError(
            f"{where}: {what} value {bad:g} is outside the allowed range [{lo:g}, {hi:g}]"
        )
    return a


def is_hw_scene(obj) -> bool:
    """True when a parsed JSON object is the hardware-level form (top-level ``triangles``)."""
    return isinstance(obj, dict) and "triangles" in obj


def _is_number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _number(v, path: str, source: str, lo: float, hi: float) -> float:
    if not _is_number(v):
        raise SceneError(f"{source}: {path} must be a number, not {v!r}")
    f = float(v)
    if not math.isfinite(f):
        raise SceneError(f"{source}: {path} = {v!r} is not finite")
    if not lo <= f <= hi:
        raise SceneError(f"{source}: {path} = {v!r} is outside the allowed range [{lo:g}, {hi:g}]")
    return f


def _vector(v, n: int, path: str, source: str, lo: float, hi: float) -> list[float]:
    if not isinstance(v, list | tuple) or len(v) != n:
        raise SceneError(f"{source}: {path} must be a list of {n} numbers, not {v!r}")
    return [_number(x, f"{path}[{i}]", source, lo, hi) for i, x in enumerate(v)]


def _matrix(v, rows: int, cols: int, path: str, source: str, lo: float, hi: float):
    if not isinstance(v, list | tuple) or len(v) != rows:
        raise SceneError(
            f"{source}: {path} must be a list of {rows} vertices of {cols} numbers, not {v!r}"
        )
    return [_vector(r, cols, f"{path}[{i}]", source, lo, hi) for i, r in enumerate(v)]


def _size(obj: dict, key: str, source: str) -> int:
    if key not in obj:
        raise SceneError(f"{source}: missing required field {key!r} (an integer 1..{MAX_SIZE})")
    v = obj[key]
    if not isinstance(v, int) or isinstance(v, bool):
        raise SceneError(f"{source}: {key} must be an integer 1..{MAX_SIZE}, not {v!r}")
    if not 1 <= v <= MAX_SIZE:
        raise SceneError(f"{source}: {key} = {v} is outside the allowed range 1..{MAX_SIZE}")
    return v


def parse_hw_scene(obj: dict, source: str = "<scene>") -> HwScene:
    """Validate a parsed hardware-level JSON scene and return it as a :class:`HwScene`."""
    if not isinstance(obj, dict):
        raise SceneError(f"{source}: a hardware-level scene must be a JSON object, not {obj!r}")
    unknown = [k for k in obj if k not in _TOP_KEYS]
    if unknown:
        raise SceneError(
            f"{source}: unknown field {unknown[0]!r}; allowed fields: {', '.join(_TOP_KEYS)}"
        )
    width = _size(obj, "width", source)
    height = _size(obj, "height", source)
    background = _vector(obj.get("background", [0, 0, 0]), 3, "background", source, 0.0, 1.0)

    if "triangles" not in obj:
        raise SceneError(f"{source}: missing required field 'triangles' (a list)")
    tris = obj["triangles"]
    if not isinstance(tris, list):
        raise SceneError(f"{source}: triangles must be a list, not {type(tris).__name__}")
    xy, rgb, z = [], [], []
    for t, tri in enumerate(tris):
        path = f"triangles[{t}]"
        if not isinstance(tri, dict):
            raise SceneError(f"{source}: {path} must be an object with xy, rgb (and z)")
        bad = [k for k in tri if k not in _TRI_KEYS]
        if bad:
            raise SceneError(
                f"{source}: {path}: unknown field {bad[0]!r}; allowed: {', '.join(_TRI_KEYS)}"
            )
        for key in ("xy", "rgb"):
            if key not in tri:
                raise SceneError(f"{source}: {path}: missing required field {key!r}")
        xy.append(_matrix(tri["xy"], 3, 2, f"{path}.xy", source, -MAX_COORD, MAX_COORD))
        rgb.append(_matrix(tri["rgb"], 3, 3, f"{path}.rgb", source, 0.0, 1.0))
        if "z" in tri:
            z.append(_vector(tri["z"], 3, f"{path}.z", source, 0.0, 1.0))
        else:
            z.append(None)
    have_z = [v is not None for v in z]
    if any(have_z) and not all(have_z):
        first_with = have_z.index(True)
        first_without = have_z.index(False)
        raise SceneError(
            f"{source}: triangles[{first_without}].z is missing but triangles[{first_with}] "
            "has z: either every triangle has z (depth test) or none has"
        )

    aa = obj.get("aa", "none")
    if not isinstance(aa, str):
        raise SceneError(f"{source}: aa must be a string naming an AA mode, not {aa!r}")
    from .aa import aa_pattern  # late import: aa.py imports this module

    try:
        aa_pattern(aa)
    except AkcelError as exc:  # the message lists the valid names
        raise SceneError(f"{source}: aa: {exc}") from None
    name = obj.get("name", "")
    if not isinstance(name, str):
        raise SceneError(f"{source}: name must be a string, not {name!r}")
    desc = obj.get("description", "")
    if not isinstance(desc, str):
        raise SceneError(f"{source}: description must be a string, not {desc!r}")

    n = len(tris)
    return HwScene(
        width=width,
        height=height,
        background=np.array(background, dtype=np.float64),
        xy=np.array(xy, dtype=np.float64).reshape(n, 3, 2),
        rgb=np.array(rgb, dtype=np.float64).reshape(n, 3, 3),
        z=np.array(z, dtype=np.float64).reshape(n, 3) if n and all(have_z) else None,
        aa=aa,
        name=name or (Path(source).stem if source != "<scene>" else ""),
    )


def load_hw_scene(path: str | Path) -> HwScene:
    """Read and validate a hardware-level JSON scene file."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise SceneError(f"{path}: cannot read the scene file ({exc.strerror})") from None
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        raise SceneError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    return parse_hw_scene(obj, source=str(path))


def hw_scene_to_json(scene: HwScene) -> dict:
    """The JSON object of a scene (inverse of :func:`parse_hw_scene`)."""
    tris = []
    for t in range(scene.num_triangles):
        tri = {"xy": scene.xy[t].tolist(), "rgb": scene.rgb[t].tolist()}
        if scene.z is not None:
            tri["z"] = scene.z[t].tolist()
        tris.append(tri)
    obj = {
        "width": int(scene.width),
        "height": int(scene.height),
        "background": np.asarray(scene.background, dtype=float).tolist(),
        "triangles": tris,
    }
    if scene.aa != "none":
        obj["aa"] = scene.aa
    if scene.name:
        obj["name"] = scene.name
    return obj
