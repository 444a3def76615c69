"""Float golden geometry: matrices, transforms, clipping, perspective divide, viewport, culling.

Conventions (OpenGL's, so that textbook matrices apply unchanged):

- Right-handed world and eye space; the camera looks along eye ``-z`` with ``+y`` up.
- Clip space after :func:`perspective` / :func:`orthographic`: visible when
  ``-w <= x, y, z <= w``; NDC = clip / w in [-1, 1].
- :func:`viewport`: pixel ``x = (ndc_x + 1) / 2 * W``, ``y = (1 - ndc_y) / 2 * H`` (origin at
  the frame's top-left corner, y down, pixel centres at +0.5 as the rasterizer samples them),
  depth ``z = (ndc_z + 1) / 2`` in [0, 1] (near 0, far 1), the hardware-scene convention.
- Front faces are counter-clockwise *as seen on the screen* (``front_face="ccw"``, OpenGL's
  default). On the y-down pixel grid :func:`signed_area` is positive for triangles that look
  clockwise, so a ccw front face has a negative signed area.

Clipping happens in clip space (before the divide), against the near plane ``z + w >= 0``
(always needed: it keeps ``w > 0``) and optionally the far plane and a guard band; attributes
are interpolated linearly in clip space there, which is exact for perspective-correct
attributes. Every function is vectorized over vertices or triangles.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import AkcelError

CULL_MODES = ("none", "back", "front")
FRONT_FACES = ("ccw", "cw")


class GeometryError(AkcelError):
    """A camera, matrix or mesh parameter is outside its allowed range."""


def _vec3(v, what: str) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise GeometryError(f"{what} must be 3 finite numbers, not {v!r}")
    return a


def _normalize(v: np.ndarray, what: str) -> np.ndarray:
    n = np.linalg.norm(v)
    if n < 1e-12:
        raise GeometryError(f"{what} has zero length")
    return v / n


def look_at(eye, target, up=(0.0, 1.0, 0.0)) -> np.ndarray:
    """View matrix (4, 4) of a camera at ``eye`` looking at ``target`` (gluLookAt)."""
    eye, target, up = _vec3(eye, "eye"), _vec3(target, "target"), _vec3(up, "up")
    f = _normalize(target - eye, "target - eye (camera at its target)")
    s = np.cross(f, _normalize(up, "up"))
    if np.linalg.norm(s) < 1e-9:
        raise GeometryError("up is parallel to the viewing direction")
    s = s / np.linalg.norm(s)
    u = np.cross(s, f)
    m = np.eye(4)
    m[0, :3], m[1, :3], m[2, :3] = s, u, -f
    m[:3, 3] = -m[:3, :3] @ eye
    return m


def perspective(fovy_deg: float, aspect: float, near: float, far: float) -> np.ndarray:
    """Projection matrix (4, 4) (gluPerspective): vertical field of view in degrees."""
    if not 0 < fovy_deg < 180:
        raise GeometryError(f"fovy = {fovy_deg} degrees: allowed (0, 180)")
    if not aspect > 0:
        raise GeometryError(f"aspect = {aspect}: must be > 0")
    if not 0 < near < far:
        raise GeometryError(f"near = {near}, far = {far}: need 0 < near < far")
    f = 1.0 / np.tan(np.radians(fovy_deg) / 2)
    m = np.zeros((4, 4))
    m[0, 0] = f / aspect
    m[1, 1] = f
    m[2, 2] = (far + near) / (near - far)
    m[2, 3] = 2 * far * near / (near - far)
    m[3, 2] = -1.0
    return m


def orthographic(left, right, bottom, top, near, far) -> np.ndarray:
    """Projection matrix (4, 4) of an orthographic camera (glOrtho)."""
    if right == left or top == bottom or far == near:
        raise GeometryError("orthographic: left/right, bottom/top and near/far must differ")
    m = np.eye(4)
    m[0, 0] = 2 / (right - left)
    m[1, 1] = 2 / (top - bottom)
    m[2, 2] = -2 / (far - near)
    m[0, 3] = -(right + left) / (right - left)
    m[1, 3] = -(top + bottom) / (top - bottom)
    m[2, 3] = -(far + near) / (far - near)
    return m


def translate(t) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = _vec3(t, "translation")
    return m


def scale(s) -> np.ndarray:
    s = np.broadcast_to(np.asarray(s, dtype=np.float64), (3,))
    return np.diag([*s, 1.0])


def rotate(axis, angle_deg: float) -> np.ndarray:
    """Rotation (4, 4) by ``angle_deg`` about ``axis`` (right-hand rule)."""
    x, y, z = _normalize(_vec3(axis, "axis"), "axis")
    a = np.radians(angle_deg)
    c, s, t = np.cos(a), np.sin(a), 1 - np.cos(a)
    m = np.eye(4)
    m[:3, :3] = [
        [t * x * x + c, t * x * y - s * z, t * x * z + s * y],
        [t * x * y + s * z, t * y * y + c, t * y * z - s * x],
        [t * x * z - s * y, t * y * z + s * x, t * z * z + c],
    ]
    return m


def transform(matrix, points) -> np.ndarray:
    """Apply a (4, 4) matrix to points (..., 3) (w = 1) or homogeneous (..., 4); -> (..., 4)."""
    p = np.asarray(points, dtype=np.float64)
    if p.shape[-1] == 3:
        p = np.concatenate([p, np.ones((*p.shape[:-1], 1))], axis=-1)
    elif p.shape[-1] != 4:
        raise GeometryError(f"points must have 3 or 4 components, not shape {p.shape}")
    return p @ np.asarray(matrix, dtype=np.float64).T


def transform_normals(matrix, normals) -> np.ndarray:
    """Normals (..., 3) through the inverse transpose of the matrix's 3x3 part (stays
    perpendicular to transformed surfaces under non-uniform scale); not renormalized."""
    m3 = np.asarray(matrix, dtype=np.float64)[:3, :3]
    return np.asarray(normals, dtype=np.float64) @ np.linalg.inv(m3)


def perspective_divide(clip) -> tuple[np.ndarray, np.ndarray]:
    """Clip coordinates (..., 4) -> (NDC (..., 3), 1/w (...)). Needs w > 0 (clip the near
    plane first)."""
    c = np.asarray(clip, dtype=np.float64)
    w = c[..., 3]
    if np.any(w <= 0):
        raise GeometryError("perspective_divide: w <= 0 (vertices behind the eye); clip_near first")
    inv_w = 1.0 / w
    return c[..., :3] * inv_w[..., None], inv_w


def viewport(ndc, width: int, height: int) -> np.ndarray:
    """NDC (..., 3) -> (..., 3) pixel x, y (origin top-left, y down) and depth z in [0, 1]."""
    n = np.asarray(ndc, dtype=np.float64)
    out = np.empty(n.shape)
    out[..., 0] = (n[..., 0] + 1.0) * 0.5 * width
    out[..., 1] = (1.0 - n[..., 1]) * 0.5 * height
    out[..., 2] = (n[..., 2] + 1.0) * 0.5
    return out


@dataclass
class ClippedTriangles:
    clip: np.ndarray  #: (T', 3, 4) clip-space vertices
    attrs: np.ndarray | None  #: (T', 3, K) attributes, linearly interpolated in clip space
    source: np.ndarray  #: (T',) int64 index of the input triangle each came from


NEAR_PLANE = np.array([0.0, 0.0, 1.0, 1.0])  #: z + w >= 0
FAR_PLANE = np.array([0.0, 0.0, -1.0, 1.0])  #: w - z >= 0


def guard_band_planes(g: float) -> tuple[np.ndarray, ...]:
    """The four side planes ``|x| <= g w``, ``|y| <= g w`` (g = 1: the viewport edges; a
    guard band g > 1 leaves every new edge outside the frame, so clipping there changes no
    visible pixel, only keeps far-off vertices within the rasterizer's coordinate range)."""
    if not g >= 1.0:
        raise GeometryError(f"guard band {g}: must be >= 1 (1 = the viewport edges)")
    return (
        np.array([1.0, 0.0, 0.0, g]),
        np.array([-1.0, 0.0, 0.0, g]),
        np.array([0.0, 1.0, 0.0, g]),
        np.array([0.0, -1.0, 0.0, g]),
    )


def _clip_plane(clip, attrs, source, plane):
    d = clip @ plane  # (T, 3) signed distance, inside >= 0
    inside = d >= 0
    count = inside.sum(axis=1)
    outs_c, outs_a, outs_s = [clip[count == 3]], [], [source[count == 3]]
    if attrs is not None:
        outs_a.append(attrs[count == 3])

    def rot(sel, first):
        """Rotate the vertices of triangles ``sel`` so that vertex ``first`` comes first
        (cyclic: the winding is kept)."""
        idx = (first[:, None] + np.arange(3)[None, :]) % 3
        rows = sel[:, None]
        return clip[rows, idx], (attrs[rows, idx] if attrs is not None else None), d[rows, idx]

    def cut(p, q, dp, dq, ap, aq):
        t = (dp / (dp - dq))[:, None]
        c = p + t * (q - p)
        return c, (ap + t * (aq - ap) if ap is not None else None)

    one = np.nonzero(count == 1)[0]
    if one.size:
        c, a, dd = rot(one, np.argmax(inside[one], axis=1))
        # a inside: (a, ab, ac)
        ab, aab = cut(c[:, 0], c[:, 1], dd[:, 0], dd[:, 1], *_pair(a, 0, 1))
        ac, aac = cut(c[:, 0], c[:, 2], dd[:, 0], dd[:, 2], *_pair(a, 0, 2))
        outs_c.append(np.stack([c[:, 0], ab, ac], axis=1))
        if attrs is not None:
            outs_a.append(np.stack([a[:, 0], aab, aac], axis=1))
        outs_s.append(source[one])
    two = np.nonzero(count == 2)[0]
    if two.size:
        c, a, dd = rot(two, np.argmin(inside[two], axis=1))
        # vertex 0 outside, 1 and 2 inside: polygon (v1, v2, v2->v0 cut, v0->v1 cut)
        bc, abc = cut(c[:, 2], c[:, 0], dd[:, 2], dd[:, 0], *_pair(a, 2, 0))
        ca, aca = cut(c[:, 0], c[:, 1], dd[:, 0], dd[:, 1], *_pair(a, 0, 1))
        outs_c += [np.stack([c[:, 1], c[:, 2], bc], axis=1), np.stack([c[:, 1], bc, ca], axis=1)]
        if attrs is not None:
            outs_a += [
                np.stack([a[:, 1], a[:, 2], abc], axis=1),
                np.stack([a[:, 1], abc, aca], axis=1),
            ]
        outs_s += [source[two], source[two]]
    new_c = np.concatenate(outs_c)
    new_s = np.concatenate(outs_s)
    new_a = np.concatenate(outs_a) if attrs is not None else None
    # keep the input's triangle order (draw order matters for equal depths)
    order = np.argsort(new_s, kind="stable")
    return new_c[order], (new_a[order] if new_a is not None else None), new_s[order]


def _pair(a, i, j):
    if a is None:
        return None, None
    return a[:, i], a[:, j]


def clip_triangles(clip, attrs=None, planes=(NEAR_PLANE,)) -> ClippedTriangles:
    """Clip triangles (T, 3, 4) against planes ``p`` (inside where ``clip @ p >= 0``).

    A triangle fully inside is kept as is, fully outside is dropped, one crossing a plane
    becomes one or two triangles with the same winding. ``attrs`` (T, 3, K) are cut at the
    same parameter as the positions. Output keeps the input order (``source`` ascending)."""
    c = np.asarray(clip, dtype=np.float64)
    if c.ndim != 3 or c.shape[1:] != (3, 4):
        raise GeometryError(f"clip must have shape (T, 3, 4), not {c.shape}")
    a = None if attrs is None else np.asarray(attrs, dtype=np.float64)
    if a is not None and (a.ndim != 3 or a.shape[:2] != c.shape[:2]):
        raise GeometryError(f"attrs must have shape ({c.shape[0]}, 3, K), not {a.shape}")
    src = np.arange(c.shape[0], dtype=np.int64)
    for plane in planes:
        c, a, src = _clip_plane(c, a, src, np.asarray(plane, dtype=np.float64))
    return ClippedTriangles(clip=c, attrs=a, source=src)


def clip_near(clip, attrs=None) -> ClippedTriangles:
    """Clip triangles (T, 3, 4) against the near plane ``z >= -w``."""
    return clip_triangles(clip, attrs, (NEAR_PLANE,))


def signed_area(xy) -> np.ndarray:
    """Twice the signed area of triangles (T, 3, 2) in pixel coordinates (y down): positive
    when the triangle looks clockwise on the screen (the rasterizer's edge-function sign)."""
    v = np.asarray(xy, dtype=np.float64)
    e1 = v[:, 1] - v[:, 0]
    e2 = v[:, 2] - v[:, 0]
    return e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]


def cull_mask(xy, cull: str = "back", front_face: str = "ccw") -> np.ndarray:
    """(T,) bool: which triangles survive face culling. ``cull``: none, back or front;
    ``front_face``: ccw or cw as seen on the screen. Zero-area triangles are culled whenever
    culling is on (they cover nothing)."""
    if cull not in CULL_MODES:
        raise GeometryError(f"cull = {cull!r}: allowed {', '.join(CULL_MODES)}")
    if front_face not in FRONT_FACES:
        raise GeometryError(f"front_face = {front_face!r}: allowed {', '.join(FRONT_FACES)}")
    area = signed_area(xy)
    if cull == "none":
        return np.ones(area.shape, bool)
    front = area < 0 if front_face == "ccw" else area > 0
    back = area > 0 if front_face == "ccw" else area < 0
    return front if cull == "back" else back


@dataclass
class ScreenTriangles:
    """Triangles ready for the rasterizer: what :func:`project_triangles` returns."""

    xy: np.ndarray  #: (T, 3, 2) float64 pixel coordinates (origin top-left, y down)
    z: np.ndarray  #: (T, 3) float64 depth in [0, 1]
    inv_w: np.ndarray  #: (T, 3) float64 1/w for perspective-correct interpolation
    attrs: np.ndarray | None  #: (T, 3, K) per-vertex attributes (after clipping)
    source: np.ndarray  #: (T,) int64 index of the input face each came from


def project_triangles(
    positions,
    faces,
    mvp,
    width: int,
    height: int,
    attrs=None,
    cull: str = "back",
    front_face: str = "ccw",
    clip_far: bool = False,
    guard_band: float | None = None,
) -> ScreenTriangles:
    """Mesh (positions (V, 3), faces (T, 3) vertex indices) through ``mvp`` (4, 4) =
    projection @ view @ model: transform, near-plane clip (and far with ``clip_far``, the
    side planes of a ``guard_band`` >= 1 with it set), perspective divide, viewport, face
    culling. ``attrs`` (V, K) are carried per vertex."""
    pos = np.asarray(positions, dtype=np.float64)
    f = np.asarray(faces)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise GeometryError(f"positions must have shape (V, 3), not {pos.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
        raise GeometryError(f"faces must be integer (T, 3), not {f.dtype} {f.shape}")
    if f.size and (f.min() < 0 or f.max() >= pos.shape[0]):
        bad = int(f.min() if f.min() < 0 else f.max())
        raise GeometryError(f"faces: vertex index {bad} outside 0..{pos.shape[0] - 1}")
    clip = transform(mvp, pos)[f]  # (T, 3, 4)
    a = None
    if attrs is not None:
        av = np.asarray(attrs, dtype=np.float64)
        if av.ndim == 1:
            av = av[:, None]
        if av.shape[0] != pos.shape[0]:
            raise GeometryError(f"attrs has {av.shape[0]} rows, positions {pos.shape[0]}")
        a = av[f]
    planes = (NEAR_PLANE, FAR_PLANE) if clip_far else (NEAR_PLANE,)
    if guard_band is not None:
        planes = planes + guard_band_planes(guard_band)
    ct = clip_triangles(clip, a, planes)
    ndc, inv_w = perspective_divide(ct.clip)
    scr = viewport(ndc, width, height)
    xy = scr[..., :2]
    keep = cull_mask(xy, cull, front_face)
    return ScreenTriangles(
        xy=xy[keep],
        z=scr[..., 2][keep],
        inv_w=inv_w[keep],
        attrs=ct.attrs[keep] if ct.attrs is not None else None,
        source=ct.source[keep],
    )
