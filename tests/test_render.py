"""Exact silhouette rendering of ellipsoids (voxpose_core/render.py).

The references are independent of the renderer's formulation: the outline conic from the dual
quadric (Hartley & Zisserman, result 8.9: C* = P Q* P^T), the analytic disc of a sphere on the
optical axis, a brute-force float64 ray/ellipsoid intersection over the whole image, and
``Camera.project`` (forward distortion) of points on the ellipsoid's limb.
"""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from voxpose_core.body import BodyModel, standing_pose
from voxpose_core.camera import Camera, look_at
from voxpose_core.render import SilhouetteRenderer, outline_conic
from voxpose_core.rig import circular_rig

DIST = np.array([-0.22, 0.06, 8e-4, -6e-4, 0.0])


def make_cam(width=320, height=240, f=300.0, D=None, eye=(4.0, 0.0, 1.2), target=(0, 0, 1.0)):
    K = np.array([[f, 0, (width - 1) / 2 + 3.3], [0, f * 1.01, (height - 1) / 2 - 2.1],
                  [0, 0, 1]])
    R, t = look_at(eye, target)
    return Camera("c", width, height, K, np.zeros(5) if D is None else D, R, t)


def sphere(c, r):
    return np.asarray(c, float)[None], (np.eye(3) / r ** 2)[None]


def rotated_ellipsoid(c, semi, angles):
    a, b, g = angles
    Rx = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    Ry = np.array([[math.cos(b), 0, math.sin(b)], [0, 1, 0], [-math.sin(b), 0, math.cos(b)]])
    Rz = np.array([[math.cos(g), -math.sin(g), 0], [math.sin(g), math.cos(g), 0], [0, 0, 1]])
    Q = Rz @ Ry @ Rx
    return np.asarray(c, float)[None], (Q @ np.diag(1 / np.square(semi)) @ Q.T)[None]


def dual_quadric_conic(cam, c, A):
    """Outline conic in undistorted pixel coordinates from the dual quadric."""
    Q = np.zeros((4, 4))
    Q[:3, :3] = A
    Q[:3, 3] = Q[3, :3] = -A @ c
    Q[3, 3] = c @ A @ c - 1.0
    P = cam.K @ np.hstack([cam.R, cam.t[:, None]])
    return np.linalg.inv(P @ np.linalg.inv(Q) @ P.T)


def ellipse_area_centre(C):
    """Area and centre of the ellipse p^T C p = 0 (p = (u, v, 1))."""
    A2, b, c0 = C[:2, :2], C[:2, 2], C[2, 2]
    x0 = -np.linalg.solve(A2, b)
    f0 = c0 + b @ x0
    return math.pi * abs(f0) / math.sqrt(abs(np.linalg.det(A2))), x0


def stats(mask):
    v, u = np.nonzero(mask)
    return len(u), np.array([u.mean(), v.mean()])


def undistort_pixels(cam):
    """Undistorted pixel coordinates of every pixel centre by fixed-point inversion of
    ``Camera.distort_normalized`` (no OpenCV), shape (H, W, 2)."""
    v, u = np.mgrid[0:cam.height, 0:cam.width].astype(float)
    K = cam.K
    yd = (v - K[1, 2]) / K[1, 1]
    xd = (u - K[0, 2] - K[0, 1] * yd) / K[0, 0]
    x, y = xd.copy(), yd.copy()
    for _ in range(200):
        xx, yy = cam.distort_normalized(x, y)
        x, y = x + (xd - xx), y + (yd - yy)
    return np.stack([K[0, 0] * x + K[0, 1] * y + K[0, 2], K[1, 1] * y + K[1, 2]], axis=-1)


def brute_force(cam, centres, A):
    """Float64 ray/ellipsoid intersection for every pixel and ellipsoid, no bounding."""
    d = cam.pixel_rays().reshape(-1, 3) @ cam.R  # world directions
    o = cam.centre
    hit = np.zeros(len(d), dtype=bool)
    for c, a in zip(centres, A):
        w = o - c
        qa = np.einsum("ni,ij,nj->n", d, a, d)
        qb = d @ (a @ w)
        qc = w @ a @ w - 1.0
        disc = qb * qb - qa * qc
        s_far = (-qb + np.sqrt(np.maximum(disc, 0))) / qa
        hit |= (disc >= 0) & (s_far > 0)
    return hit.reshape(cam.height, cam.width)


# ------------------------------------------------------------------ analytic discs and conics
def test_sphere_on_axis_is_the_analytic_disc():
    cam = make_cam(width=640, height=480, f=500.0)
    K = cam.K.copy()
    K[1, 1] = K[0, 0]  # square pixels: the image of a sphere on the axis is a disc
    cam = Camera("c", 640, 480, K, np.zeros(5), cam.R, cam.t)
    D, r = 4.0, 0.3
    centre = cam.centre + D * cam.R[2]  # on the optical axis
    mask = SilhouetteRenderer([cam]).render_masks(*sphere(centre, r))[0]
    area, cen = stats(mask)
    rho = K[0, 0] * math.tan(math.asin(r / D))
    assert area == pytest.approx(math.pi * rho ** 2, rel=0.01)
    # Pixel-centre sampling of a disc of radius ~38 px moves its centroid < 0.1 px.
    assert np.allclose(cen, K[:2, 2], atol=0.1)
    assert np.allclose(cen, cam.project(centre), atol=0.1)


@pytest.mark.parametrize("case", range(4))
def test_ellipsoid_renders_to_projected_conic(case):
    rng = np.random.default_rng(case)
    cam = make_cam()
    centre = np.array([0.0, 0.0, 1.0]) + rng.uniform(-0.5, 0.5, 3)
    if case == 0:
        c, A = sphere(centre, 0.25)
    else:
        c, A = rotated_ellipsoid(centre, rng.uniform(0.08, 0.4, 3), rng.uniform(-3, 3, 3))
    mask = SilhouetteRenderer([cam]).render_masks(c, A)[0]
    C = dual_quadric_conic(cam, c[0], A[0])
    area_ref, cen_ref = ellipse_area_centre(C)
    area, cen = stats(mask)
    assert area > 500
    assert area == pytest.approx(area_ref, rel=0.01)
    assert np.allclose(cen, cen_ref, atol=0.15)
    # The outline's centre is near (not exactly at: perspective) the projected centre.
    assert np.linalg.norm(cen - cam.project(c[0])) < 2.0
    # The module's own conic is the same conic up to scale.
    C2 = outline_conic(cam, c[0], A[0])
    C2n, Cn = C2 / np.abs(C2).max(), C / np.abs(C).max()
    assert np.allclose(C2n, Cn, atol=1e-9) or np.allclose(C2n, -Cn, atol=1e-9)


# ------------------------------------------------------------------ distortion
@pytest.mark.parametrize("case", range(3))
def test_distorted_render_equals_conic_at_undistorted_coordinates(case):
    """Every pixel of the distorted image is foreground iff its undistorted position is inside
    the outline conic: the distorted render is the ideal one remapped through the lens."""
    rng = np.random.default_rng(10 + case)
    cam = make_cam(D=DIST)
    c, A = rotated_ellipsoid(np.array([0, 0, 1.0]) + rng.uniform(-0.8, 0.8, 3),
                             rng.uniform(0.1, 0.35, 3), rng.uniform(-3, 3, 3))
    mask = SilhouetteRenderer([cam]).render_masks(c, A)[0]
    C = dual_quadric_conic(cam, c[0], A[0])
    uv = undistort_pixels(cam)
    p = np.concatenate([uv, np.ones(uv.shape[:2] + (1,))], axis=-1)
    q = np.einsum("hwi,ij,hwj->hw", p, C, p)
    # Inside the ellipse the conic has the sign of -f0 at the centre, i.e. of -C[2,2]-ish:
    _, x0 = ellipse_area_centre(C)
    inside_sign = np.sign(np.array([*x0, 1.0]) @ C @ np.array([*x0, 1.0]))
    ref = q * inside_sign >= 0
    bad = mask != ref
    # Disagreements only where the conic is ~0 (a pixel centre on the outline).
    scale = np.abs(q).max()
    assert mask.sum() > 300
    assert np.all(np.abs(q[bad]) < 1e-6 * scale), np.count_nonzero(bad)


def test_distorted_limb_projects_onto_the_silhouette_boundary():
    """Points on the ellipsoid's limb (tangent rays from the camera centre), projected with
    Camera.project (forward plumb_bob), lie on the boundary of the rendered silhouette."""
    cam = make_cam(D=DIST, eye=(3.0, 1.0, 1.5))
    c, A = rotated_ellipsoid([0.4, -0.6, 0.6], [0.35, 0.15, 0.2], [0.3, -0.7, 1.1])
    c, A = c[0], A[0]
    mask = SilhouetteRenderer([cam]).render_masks(c[None], A[None])[0]
    # Limb: with A = L L^T and z = L^T (x - c) on the unit sphere, tangency is w^T z = 1,
    # w = L^T (C - c).
    L = np.linalg.cholesky(A)
    w = L.T @ (cam.centre - c)
    n = w / np.linalg.norm(w)
    e1 = np.cross(n, [1.0, 0, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    th = np.linspace(0, 2 * np.pi, 90, endpoint=False)
    rho = math.sqrt(1 - 1 / (w @ w))
    z = n / np.linalg.norm(w) + rho * (np.cos(th)[:, None] * e1 + np.sin(th)[:, None] * e2)
    X = c + np.linalg.solve(L.T, z.T).T
    assert np.allclose(np.einsum("ni,ij,nj->n", X - c, A, X - c), 1.0)
    uv = cam.project(X)
    ctr = cam.project(c)
    radial = (uv - ctr) / np.linalg.norm(uv - ctr, axis=1, keepdims=True)

    def sample(p):
        ij = np.rint(p).astype(int)
        return mask[ij[:, 1], ij[:, 0]]

    assert sample(uv - 1.5 * radial).all()       # just inside: person
    assert not sample(uv + 1.5 * radial).any()   # just outside: background


# ------------------------------------------------------------------ against brute force
@pytest.mark.parametrize("D", [None, DIST], ids=["ideal", "distorted"])
def test_body_matches_brute_force(D):
    names, P, R = standing_pose(1.75, arms="tpose")
    c, A = BodyModel().ellipsoids(names, P[0], R[0])
    cams = [make_cam(D=D, eye=(3.5 * math.cos(a), 3.5 * math.sin(a), 1.6)) for a in (0.3, 2.2)]
    r = SilhouetteRenderer(cams)
    for cam, mask in zip(cams, r.render_masks(c, A)):
        ref = brute_force(cam, c, A)
        assert ref.sum() > 2000
        assert np.count_nonzero(mask != ref) <= 3


def test_unsorted_column_ranges_fall_back_to_a_scan():
    """The bounding boxes stay conservative when the per-column ranges are not monotone (a
    lens that folds the image): the scanning path gives the same image as the sorted one."""
    names, P, R = standing_pose(1.75)
    c, A = BodyModel().ellipsoids(names, P[0], R[0])
    cam = make_cam(D=DIST)
    fast = SilhouetteRenderer([cam])
    slow = SilhouetteRenderer([cam])
    slow._views[0].col_sorted = slow._views[0].row_sorted = False
    a, b = fast.render_masks(c, A)[0], slow.render_masks(c, A)[0]
    assert a.sum() > 1000 and np.array_equal(a, b)


def test_straddling_behind_and_inside():
    cam = make_cam(D=DIST)
    r = SilhouetteRenderer([cam])
    o, z = cam.centre, cam.R[2]
    # A long ellipsoid reaching from behind the camera to far in front, off the axis.
    side = cam.R[0]
    c, A = rotated_ellipsoid(o + 0.3 * side + 0.5 * z, [0.1, 0.1, 1.5], [0, 0, 0])
    Q = np.stack([side, cam.R[1], z], axis=1)
    A = (Q @ np.diag([1 / 0.1 ** 2, 1 / 0.1 ** 2, 1 / 1.5 ** 2]) @ Q.T)[None]
    mask = r.render_masks(c, A)[0]
    ref = brute_force(cam, c, A)
    assert ref.sum() > 100 and np.count_nonzero(mask != ref) <= 3
    # Entirely behind: nothing.
    assert not r.render_masks(*sphere(o - 2.0 * z, 0.5))[0].any()
    # The camera inside a sphere: everything.
    assert r.render_masks(*sphere(o + 0.1 * z, 0.5))[0].all()


# ------------------------------------------------------------------ images and rigs
def test_render_images_for_every_camera():
    names, P, R = standing_pose(1.75)
    c, A = BodyModel().ellipsoids(names, P[0], R[0])
    cams = [make_cam(width=160, height=120, f=150.0,
                     eye=(4 * math.cos(a), 4 * math.sin(a), 2.0)) for a in np.arange(6) * 1.047]
    r = SilhouetteRenderer(iter(cams))  # any iterable of cameras (a Rig iterates cameras)
    imgs = r.render(c, A)
    assert len(imgs) == len(r) == 6
    for img in imgs:
        assert img.dtype == np.uint8 and img.shape == (120, 160)
        assert set(np.unique(img)) == {0, 255}
    with pytest.raises(ValueError):
        r.render(c[None], A[None])
    assert not any(m.any() for m in r.render(np.zeros((0, 3)), np.zeros((0, 3, 3))))
    seq = list(r.render_sequence(c[None].repeat(2, 0), A[None].repeat(2, 0)))
    assert len(seq) == 2 and all(np.array_equal(a, b) for a, b in zip(seq[1], imgs))


@settings(max_examples=30, deadline=None)
@given(centre=st.tuples(*[st.floats(-1.5, 1.5)] * 3), semi=st.tuples(*[st.floats(0.03, 0.8)] * 3),
       angles=st.tuples(*[st.floats(-3.2, 3.2)] * 3), k1=st.floats(-0.3, 0.1),
       p=st.floats(-2e-3, 2e-3))
def test_random_ellipsoids_match_brute_force(centre, semi, angles, k1, p):
    """Any ellipsoid (in view, cut by the border, around or behind the camera) renders exactly
    as the float64 brute force, with or without distortion."""
    cam = make_cam(width=80, height=60, f=70.0, D=np.array([k1, 0.02, p, -p, 0.0]),
                   eye=(1.8, 0.4, 1.3))
    c, A = rotated_ellipsoid(np.array([0.0, 0.0, 1.0]) + centre, semi, angles)
    mask = SilhouetteRenderer([cam]).render_masks(c, A)[0]
    assert np.count_nonzero(mask != brute_force(cam, c, A)) <= 2


def test_standing_body_in_a_circular_rig():
    """The body seen by the paper's rig: in every view, the silhouette spans from the projected
    crown to the projected soles, and the frontal view is wider than the side views."""
    rig = circular_rig(6, width=320, height=240, target=(0.0, 0.0, 0.9))
    names, P, R = standing_pose(1.75)
    c, A = BodyModel().ellipsoids(names, P[0], R[0])
    masks = SilhouetteRenderer(rig).render_masks(c, A)
    widths = []
    for cam, mask in zip(rig, masks):
        rows = np.flatnonzero(mask.any(axis=1))
        cols = np.flatnonzero(mask.any(axis=0))
        top = cam.project(np.array([0.0, 0.0, 1.75]))[1]
        assert abs(rows[0] - top) < 2.0
        # The soles: the lowest pixel is a foot point, near the floor below the body.
        assert rows[-1] > cam.project(np.array([0.0, 0.0, 0.05]))[1] - 2.0
        widths.append(cols[-1] - cols[0])
    assert widths[0] > 1.5 * widths[1] and widths[0] > 1.5 * widths[2]  # cam0 faces the subject
