"""Golden geometry: matrices on known points, divide, viewport, near clipping, culling."""

import numpy as np
import pytest

from model.errors import AkcelError
from model.geometry import (
    clip_near,
    clip_triangles,
    cull_mask,
    look_at,
    orthographic,
    perspective,
    perspective_divide,
    project_triangles,
    rotate,
    scale,
    signed_area,
    transform,
    transform_normals,
    translate,
    viewport,
)
from model.raster import rasterize_triangles, snap


def test_look_at_maps_known_points():
    eye = np.array([3.0, 2.0, 5.0])
    target = np.array([1.0, 0.0, -1.0])
    v = look_at(eye, target, up=(0, 1, 0))
    assert np.allclose(transform(v, eye)[:3], 0)
    dist = np.linalg.norm(target - eye)
    assert np.allclose(transform(v, target)[:3], [0, 0, -dist])
    r = v[:3, :3]
    assert np.allclose(r @ r.T, np.eye(3)) and np.isclose(np.linalg.det(r), 1)
    # world up stays in the upper half of the view, the camera's right is +x
    up_dir = r @ np.array([0, 1.0, 0])
    assert up_dir[1] > 0 and abs(up_dir[0]) < 1e-12
    # a standard camera: at +z looking at the origin is the identity rotation
    v0 = look_at((0, 0, 4), (0, 0, 0))
    assert np.allclose(v0, translate((0, 0, -4)))


def test_perspective_maps_the_frustum_corners():
    fovy, aspect, near, far = 60.0, 1.5, 0.5, 20.0
    p = perspective(fovy, aspect, near, far)
    t = np.tan(np.radians(fovy / 2))
    for d, z_ndc in ((near, -1.0), (far, 1.0)):
        corner = np.array([t * d * aspect, t * d, -d])
        ndc, inv_w = perspective_divide(transform(p, corner))
        assert np.allclose(ndc, [1, 1, z_ndc]) and np.isclose(inv_w, 1 / d)
    # depth after the divide is monotonic in distance
    zs = perspective_divide(transform(p, [[0, 0, -d] for d in np.linspace(near, far, 9)]))[0]
    assert np.all(np.diff(zs[:, 2]) > 0)


def test_orthographic_and_viewport():
    o = orthographic(-2, 6, -1, 3, 1, 11)
    pts = transform(o, [[-2, -1, -1], [6, 3, -11], [2, 1, -6]])
    assert np.allclose(pts, [[-1, -1, -1, 1], [1, 1, 1, 1], [0, 0, 0, 1]])
    vp = viewport(np.array([[-1, 1, -1], [1, -1, 1], [0, 0, 0]]), 64, 48)
    # NDC top-left is the frame's top-left corner (y down), depth in [0, 1]
    assert np.allclose(vp, [[0, 0, 0], [64, 48, 1], [32, 24, 0.5]])


def test_model_transforms_on_known_points():
    assert np.allclose(transform(translate((1, 2, 3)), [1, 1, 1]), [2, 3, 4, 1])
    assert np.allclose(transform(scale((2, 3, 4)), [1, 1, 1]), [2, 3, 4, 1])
    assert np.allclose(transform(rotate((0, 0, 1), 90), [1, 0, 0]), [0, 1, 0, 1])
    assert np.allclose(transform(rotate((1, 0, 0), 90), [0, 1, 0]), [0, 0, 1, 1])
    assert np.allclose(transform(rotate((0, 1, 0), 90), [0, 0, 1]), [1, 0, 0, 1])
    # homogeneous input passes through
    assert np.allclose(transform(translate((1, 0, 0)), [0, 0, 0, 0]), [0, 0, 0, 0])
    # normals stay perpendicular to the surface under a non-uniform scale
    m = rotate((1, 1, 0), 30) @ scale((1, 4, 0.5))
    tangent = np.array([1.0, 1.0, 0.0])
    normal = np.array([1.0, -1.0, 0.0])
    t2 = transform(m, tangent)[:3] - transform(m, [0, 0, 0])[:3]
    assert abs(np.dot(transform_normals(m, normal), t2)) < 1e-12


def test_geometry_errors():
    with pytest.raises(AkcelError, match="fovy"):
        perspective(180, 1, 1, 2)
    with pytest.raises(AkcelError, match="near"):
        perspective(60, 1, 0, 2)
    with pytest.raises(AkcelError, match="parallel"):
        look_at((0, 0, 0), (0, 1, 0), up=(0, 1, 0))
    with pytest.raises(AkcelError, match="w <= 0"):
        perspective_divide(np.array([[0, 0, 0, -1.0]]))
    with pytest.raises(AkcelError, match="vertex index 5"):
        project_triangles(np.zeros((3, 3)), np.array([[0, 1, 5]]), np.eye(4), 8, 8)
    with pytest.raises(AkcelError, match="cull"):
        cull_mask(np.zeros((1, 3, 2)), cull="both")


def _near_d(c):
    return c[..., 2] + c[..., 3]


def test_clip_near_cases_and_attribute_interpolation():
    rng = np.random.default_rng(0)
    clip = rng.uniform(-3, 3, (400, 3, 4))
    clip[..., 3] = rng.uniform(0.1, 3, (400, 3))
    # attributes linear in clip coordinates stay exactly that function of the new vertices
    lin = np.array([[0.3, -1.0], [2.0, 0.5], [-0.7, 1.1], [0.25, 0.0]])
    attrs = clip @ lin
    out = clip_near(clip, attrs)
    inside = (_near_d(clip) >= 0).sum(axis=1)
    want_n = 1 * (inside == 3) + 1 * (inside == 1) + 2 * (inside == 2)
    assert np.array_equal(np.bincount(out.source, minlength=400), want_n)
    assert np.all(np.diff(out.source) >= 0)
    assert np.all(_near_d(out.clip) >= -1e-12)
    assert np.allclose(out.attrs, out.clip @ lin)
    # fully inside triangles are untouched
    full = np.nonzero(inside == 3)[0]
    sel = np.isin(out.source, full)
    assert np.array_equal(out.clip[sel], clip[full])
    # every new vertex is an original one or lies on the plane
    for t in range(len(out.source)):
        orig = clip[out.source[t]]
        for v in out.clip[t]:
            on_plane = abs(v[2] + v[3]) < 1e-9
            is_orig = np.any(np.all(np.isclose(orig, v), axis=1))
            assert on_plane or is_orig

    # the clipped pieces have the winding of their source (projected to x, y in clip space)
    def xy_area(c):
        e1 = c[:, 1, :2] - c[:, 0, :2]
        e2 = c[:, 2, :2] - c[:, 0, :2]
        return e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]

    # use a plane-parallel projection (clip x, y): all pieces lie in the source triangle's
    # plane, so their signed areas share its sign and add up to the clipped polygon's area
    src_area = xy_area(clip)[out.source]
    piece = xy_area(out.clip)
    ok = np.abs(src_area) > 1e-6
    assert np.all(np.sign(piece[ok]) * np.sign(src_area[ok]) >= 0)


def test_clipping_keeps_exactly_the_visible_part():
    """A big triangle crossing the near plane: the pixels the clipped, projected triangles
    cover are the pixels whose viewing ray hits the 3-D triangle in front of the near plane."""
    w, h, fovy, near = 64, 48, 70.0, 1.0
    proj = perspective(fovy, w / h, near, 100.0)
    tri = np.array([[-3.0, -2.0, -0.2], [4.0, -1.0, -6.0], [-1.0, 3.0, -9.0]])  # eye space
    st = project_triangles(tri, np.array([[0, 1, 2]]), proj, w, h, cull="none")
    assert len(st.source) == 2  # one vertex behind the near plane -> a quad
    f = rasterize_triangles(snap(st.xy, 8), w, h, subpixel_bits=8)
    got = np.zeros((h, w), int)
    np.add.at(got, (f.y, f.x), 1)
    assert got.max() == 1  # the two pieces do not overlap
    # ray casting through each pixel centre
    t = np.tan(np.radians(fovy) / 2)
    px, py = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    d = np.stack([(2 * px / w - 1) * t * w / h, (1 - 2 * py / h) * t, -np.ones_like(px)], -1)
    a, b, c = tri
    n = np.cross(b - a, c - a)
    s = np.dot(a, n) / (d @ n)  # ray parameter: point = s * d, eye-space z = -s
    p = s[..., None] * d
    bary_ok = np.ones((h, w), bool)
    for u, v in ((a, b), (b, c), (c, a)):
        bary_ok &= (np.cross(v - u, p - u) @ n) > 0
    want = bary_ok & (s >= near)
    mismatch = np.count_nonzero(want != (got == 1))
    assert want.sum() > 500
    # differences could only come from snapping slivers along an edge
    assert mismatch <= 2  # measured: 0 of 1173


def test_back_face_culling():
    # on screen (y down) this triangle looks counter-clockwise: right, then up-left
    ccw = np.array([[[0.0, 10.0], [10.0, 10.0], [5.0, 0.0]]])
    cw = ccw[:, ::-1]
    assert signed_area(ccw)[0] < 0 < signed_area(cw)[0]
    assert cull_mask(ccw, "back")[0] and not cull_mask(cw, "back")[0]
    assert not cull_mask(ccw, "front")[0] and cull_mask(cw, "front")[0]
    assert cull_mask(cw, "back", front_face="cw")[0]
    assert cull_mask(np.concatenate([ccw, cw]), "none").all()
    assert not cull_mask(np.zeros((1, 3, 2)), "back")[0]


def _cube():
    v = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    faces = []
    for q in quads:
        # order each quad counter-clockwise seen from outside (normal pointing out)
        a, b, c, d = q
        nrm = np.cross(v[b] - v[a], v[c] - v[a])
        if np.dot(nrm, v[a] + v[c]) < 0:
            a, b, c, d = d, c, b, a
        faces += [(a, b, c), (a, c, d)]
    return v, np.array(faces)


def test_culled_cube_has_only_the_faces_toward_the_camera_and_no_overdraw():
    v, faces = _cube()
    w, h = 64, 64
    model = rotate((1, 1, 0), 35) @ rotate((0, 1, 0), 20)
    view = look_at((0.5, 0.8, 4.0), (0, 0, 0))
    mvp = perspective(50, 1, 0.5, 20) @ view @ model
    st = project_triangles(v, faces, mvp, w, h, cull="back")
    # expected: faces whose outward normal points toward the eye (in eye space)
    mv = view @ model
    pe = transform(mv, v)[:, :3]
    tri = pe[faces]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    toward = np.einsum("ij,ij->i", nrm, -tri[:, 0]) > 0
    assert sorted(st.source.tolist()) == np.nonzero(toward)[0].tolist()
    assert 4 <= len(st.source) <= 6
    f = rasterize_triangles(snap(st.xy), w, h)
    cnt = np.zeros((h, w), int)
    np.add.at(cnt, (f.y, f.x), 1)
    assert cnt.max() == 1 and cnt.sum() > 500  # a convex solid: each pixel once
    front = project_triangles(v, faces, mvp, w, h, cull="front")
    assert sorted(front.source.tolist()) == np.nonzero(~toward)[0].tolist()
    assert np.all((st.z > 0) & (st.z < 1))


def test_clip_far_and_generic_planes():
    clip = np.array([[[0, 0, 0.5, 1.0], [0.2, 0, 2.0, 1.0], [0, 0.3, 3.0, 1.0]]])
    near_only = clip_near(clip)
    assert len(near_only.source) == 1
    from model.geometry import FAR_PLANE, NEAR_PLANE

    both = clip_triangles(clip, None, (NEAR_PLANE, FAR_PLANE))
    assert len(both.source) == 1 and np.all(both.clip[..., 2] <= both.clip[..., 3] + 1e-12)
    gone = clip_triangles(clip + [0, 0, 5, 0], None, (FAR_PLANE,))
    assert len(gone.source) == 0 and gone.clip.shape == (0, 3, 4)


def test_guard_band_clipping_changes_no_visible_pixel():
    """Triangles reaching far outside the frame, clipped to a 2x guard band: the pixels
    inside the frame are the same as without side clipping (up to the snapping of the new
    vertices, which lie on the original edges), and no vertex stays far away."""
    rng = np.random.default_rng(8)
    w, h = 48, 32
    proj = perspective(60, w / h, 0.5, 50)
    pos = np.column_stack([rng.uniform(-30, 30, (60, 2)), rng.uniform(-20, -2, 60)])
    faces = rng.integers(0, 60, (40, 3))
    faces = faces[
        (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    ]
    plain = project_triangles(pos, faces, proj, w, h, cull="none")
    guard = project_triangles(pos, faces, proj, w, h, cull="none", guard_band=2.0)
    assert np.abs(plain.xy).max() > 4 * w  # the test reaches far outside
    assert np.all(guard.xy[..., 0] >= -w / 2 - 1e-6) and np.all(guard.xy[..., 0] <= 1.5 * w + 1e-6)
    assert np.all(guard.xy[..., 1] >= -h / 2 - 1e-6) and np.all(guard.xy[..., 1] <= 1.5 * h + 1e-6)

    def per_face(st):
        f = rasterize_triangles(snap(st.xy, 8), w, h, subpixel_bits=8)
        c = np.zeros((faces.shape[0], h, w), int)
        np.add.at(c, (st.source[f.tri], f.y, f.x), 1)
        return c

    a, b = per_face(plain), per_face(guard)
    assert b.max() <= 1 and a.sum() > 1000
    assert np.count_nonzero(a != b) <= 0.01 * a.sum()
    with pytest.raises(AkcelError, match="guard band"):
        project_triangles(pos, faces, proj, w, h, guard_band=0.5)
