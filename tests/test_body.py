"""The articulated body of ellipsoids (voxpose_core/body.py)."""

import numpy as np
import pytest

from voxpose_core.body import (
    SEGMENTS, BodyModel, ellipsoid_extent, ellipsoid_volumes, points_inside, standing_pose,
)
from voxpose_core.errors import VoxposeError

# BVH -> world axes (docs/interfaces.md): x_world = z_bvh, y_world = x_bvh, z_world = y_bvh.
M_BVH = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])

# The rest-pose OFFSETs of the CMU "MotionBuilder-friendly" skeleton (07_01.bvh, BVH axes and
# units), with the thigh and shank offsets made vertical (same lengths) so that the subject
# stands instead of splaying its legs as the CMU rest pose does. (parent, offset)
CMU = {
    "Hips": (None, (0, 0, 0)),
    "LHipJoint": ("Hips", (0, 0, 0)),
    "LeftUpLeg": ("LHipJoint", (1.85590, -1.73949, 0.84976)),
    "LeftLeg": ("LeftUpLeg", (0, -np.hypot(2.36836, 6.50702), 0)),
    "LeftFoot": ("LeftLeg", (0, -np.hypot(2.53268, 6.95849), 0)),
    "LeftToeBase": ("LeftFoot", (0.15935, -0.43781, 1.94506)),
    "LeftToeBase_End": ("LeftToeBase", (0.0, 0.0, 1.00661)),
    "RHipJoint": ("Hips", (0, 0, 0)),
    "RightUpLeg": ("RHipJoint", (-1.68297, -1.73949, 0.84976)),
    "RightLeg": ("RightUpLeg", (0, -np.hypot(2.44709, 6.72334), 0)),
    "RightFoot": ("RightLeg", (0, -np.hypot(2.43843, 6.69953), 0)),
    "RightToeBase": ("RightFoot", (-0.20854, -0.57295, 2.02172)),
    "RightToeBase_End": ("RightToeBase", (0.0, 0.0, 1.05594)),
    "LowerBack": ("Hips", (0, 0, 0)),
    "Spine": ("LowerBack", (-0.01560, 2.23971, -0.03712)),
    "Spine1": ("Spine", (0.05490, 2.19225, -0.19086)),
    "Neck": ("Spine1", (0, 0, 0)),
    "Neck1": ("Neck", (-0.12403, 1.43168, 0.27585)),
    "Head": ("Neck1", (0.17855, 1.46173, -0.32578)),
    "Head_End": ("Head", (0.07217, 1.51590, -0.14537)),
    "LeftShoulder": ("Spine1", (0, 0, 0)),
    "LeftArm": ("LeftShoulder", (3.27650, 0.85634, 0.05396)),
    "LeftForeArm": ("LeftArm", (4.96755, 0, 0)),
    "LeftHand": ("LeftForeArm", (3.35751, 0, 0)),
    "LeftFingerBase": ("LeftHand", (0, 0, 0)),
    "LeftHandIndex1": ("LeftFingerBase", (0.79697, 0, 0)),
    "LeftHandIndex1_End": ("LeftHandIndex1", (0.64254, 0, 0)),
    "LThumb": ("LeftHand", (0, 0, 0)),
    "LThumb_End": ("LThumb", (0.65235, 0, 0.65235)),
    "RightShoulder": ("Spine1", (0, 0, 0)),
    "RightArm": ("RightShoulder", (-3.24434, 1.02034, 0.34688)),
    "RightForeArm": ("RightArm", (-5.21859, 0, 0)),
    "RightHand": ("RightForeArm", (-3.36504, 0, 0)),
    "RightFingerBase": ("RightHand", (0, 0, 0)),
    "RightHandIndex1": ("RightFingerBase", (-0.62044, 0, 0)),
    "RightHandIndex1_End": ("RightHandIndex1", (-0.50022, 0, 0)),
    "RThumb": ("RightHand", (0, 0, 0)),
    "RThumb_End": ("RThumb", (-0.50786, 0, 0.50786)),
}


def cmu_standing(height=1.75, yaw=0.0, convention="raw"):
    """The CMU rest skeleton standing (T-pose arms), in world axes, scaled so that crown to the
    lowest toe tip spans ``height``, soles on z = 0, rotated by ``yaw`` about the vertical.

    convention "raw": world rotation = Rz(yaw) @ M_BVH (local axes are the BVH axes);
    "conj": Rz(yaw) (BVH rotations conjugated into world axes, local axes relabelled).
    """
    names = list(CMU)
    pos_bvh = {}
    for n in names:
        parent, off = CMU[n]
        pos_bvh[n] = np.asarray(off, float) + (pos_bvh[parent] if parent else 0.0)
    P = np.array([M_BVH @ pos_bvh[n] for n in names])
    P *= height / (P[names.index("Head_End"), 2] - P[:, 2].min())
    P[:, 2] -= P[:, 2].min()
    c, s = np.cos(yaw), np.sin(yaw)
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    P = P @ Rz.T
    R0 = Rz @ M_BVH if convention == "raw" else Rz
    R = np.broadcast_to(R0, (len(names), 3, 3)).copy()
    return tuple(names), P[None], R[None]


def vertical_span(centres, A):
    """(sole, crown) z of a body of ellipsoids, analytically."""
    h = ellipsoid_extent(A, [0, 0, 1])
    return float((centres[..., 2] - h).min()), float((centres[..., 2] + h).max())


def surface_points(c, A, n=400, seed=0):
    """Points on the surface of one ellipsoid, from its eigen-decomposition."""
    w, V = np.linalg.eigh(A)
    z = np.random.default_rng(seed).normal(size=(n, 3))
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    return c + (z / np.sqrt(w)) @ V.T


@pytest.fixture(params=["drillis", "cmu"])
def pose(request):
    if request.param == "drillis":
        return standing_pose(1.75)
    return cmu_standing(1.75)


def test_shapes_and_names(pose):
    body = BodyModel(height=1.75)
    names, P, R = pose
    c, A = body.ellipsoids(names, P, R)
    E = len(SEGMENTS)
    assert E == len(body) == len(body.names) >= 17
    assert c.shape == (1, E, 3) and A.shape == (1, E, 3, 3)
    assert np.allclose(A, np.swapaxes(A, -1, -2))
    assert np.all(np.linalg.eigvalsh(A) > 0)
    c2, A2 = body.ellipsoids(names, P[0], R[0])  # one frame, no frame axis
    assert c2.shape == (E, 3) and np.allclose(A2, A[0])


@pytest.mark.parametrize("H", [1.50, 1.75, 1.95])
def test_height_crown_to_sole(H):
    for names, P, R in (standing_pose(H), cmu_standing(H)):
        c, A = BodyModel(height=H).ellipsoids(names, P, R)
        sole, crown = vertical_span(c, A)
        assert abs((crown - sole) - H) < 0.03 * H
        assert abs(sole) < 0.03 * H  # the soles stand on the floor


def test_volume_plausible_and_scales_with_height(pose):
    names, P, R = pose
    body = BodyModel(height=1.75)
    v = body.volume(names, P, R)
    assert 0.06 <= v <= 0.09
    assert 0.06 <= body.volume() <= 0.09  # default: the Drillis & Contini standing pose
    _, A = body.ellipsoids(names, P, R)
    assert v == pytest.approx(np.sum(4 / 3 * np.pi / np.sqrt(np.linalg.det(A))))
    # Everything is a fraction of the height, so the volume of the default pose goes as H^3.
    assert BodyModel(height=2.0).volume() / body.volume() == pytest.approx((2.0 / 1.75) ** 3)


def test_ellipsoids_stay_in_their_bones_span(pose):
    """Every ellipsoid is inside the capsule around its bone: along the bone within the
    proximal/distal extensions, across it within the tabulated half-width; the bone's middle is
    inside it and its long axis is the bone's direction (within 1 degree)."""
    names, P, R = pose
    H = 1.75
    c, A = BodyModel(height=H).ellipsoids(names, P, R)
    idx = {n: i for i, n in enumerate(names)}

    def point(options):
        for kind, *rest in options:
            if kind == "mean":
                return P[0, [idx[n] for n in rest[0]]].mean(axis=0)
            if kind == "end":
                return P[0, idx[rest[0] + "_End"]]
        raise AssertionError(options)

    for e, seg in enumerate(SEGMENTS):
        p0, p1 = point(seg.proximal), point(seg.distal)
        L = np.linalg.norm(p1 - p0)
        u = (p1 - p0) / L
        X = surface_points(c[0, e], A[0, e])
        t = (X - p0) @ u
        radial = np.linalg.norm((X - p0) - t[:, None] * u, axis=1)
        lo = -(seg.ext_proximal * L + seg.pad_proximal * H)
        hi = L + seg.ext_distal * L + seg.pad_distal * H
        assert t.min() >= lo - 1e-9 and t.max() <= hi + 1e-9, seg.name
        assert radial.max() <= 0.5 * max(seg.width, seg.depth) * H + 1e-9, seg.name
        assert points_inside((0.5 * (p0 + p1))[None], c[0, e:e + 1], A[0, e:e + 1])[0]
        w, V = np.linalg.eigh(A[0, e])
        axis = V[:, np.argmin(w)]
        if max(seg.width, seg.depth) * H / 2 < 0.9 * (hi - lo) / 2:  # the long axis is the bone
            assert abs(axis @ u) > np.cos(np.radians(1.0)), seg.name


@pytest.mark.parametrize("convention", ["raw", "conj"])
@pytest.mark.parametrize("yaw", [0.0, np.pi / 2, 2.5])
def test_torso_is_wider_left_right_following_the_rotation(convention, yaw):
    names, P, R = cmu_standing(1.75, yaw=yaw, convention=convention)
    body = BodyModel(height=1.75)
    c, A = body.ellipsoids(names, P, R)
    left = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
    fwd = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    for seg in ("pelvis", "abdomen", "chest"):
        e = body.names.index(seg)
        wide = ellipsoid_extent(A[0, e], left)
        deep = ellipsoid_extent(A[0, e], fwd)
        seg_spec = SEGMENTS[e]
        assert wide == pytest.approx(0.5 * seg_spec.width * 1.75, rel=0.02), seg
        assert deep == pytest.approx(0.5 * seg_spec.depth * 1.75, rel=0.05), seg
        assert wide > 1.3 * deep
    # The feet point forward: longer along the heading than across.
    e = body.names.index("left_foot")
    assert ellipsoid_extent(A[0, e], fwd) > 2 * ellipsoid_extent(A[0, e], left)


def test_limbs_follow_bone_length_and_widths_follow_height():
    names, P, R = standing_pose(1.75)
    body = BodyModel(height=1.75)
    e = body.names.index("left_shank")
    _, A0 = body.ellipsoids(names, P, R)
    # Stretch the left shank by 10 cm: the ellipsoid grows by 10 cm * (1 + extensions).
    P2 = P.copy()
    below = [names.index(n) for n in ("LeftFoot", "LeftToeBase", "LeftToeBase_End")]
    P2[0, below, 2] -= 0.10
    _, A2 = body.ellipsoids(names, P2, R)
    seg = SEGMENTS[e]
    grow = ellipsoid_extent(A2[0, e], [0, 0, 1]) - ellipsoid_extent(A0[0, e], [0, 0, 1])
    assert grow == pytest.approx(0.05 * (1 + seg.ext_proximal + seg.ext_distal), rel=1e-6)
    # Same bones, taller model: fatter by the height ratio, no longer.
    _, A3 = BodyModel(height=2.1).ellipsoids(names, P, R)
    ratio = ellipsoid_extent(A3[0, e], [1, 0, 0]) / ellipsoid_extent(A0[0, e], [1, 0, 0])
    assert ratio == pytest.approx(2.1 / 1.75)
    assert ellipsoid_extent(A3[0, e], [0, 0, 1]) == pytest.approx(
        ellipsoid_extent(A0[0, e], [0, 0, 1]))


def test_many_frames_and_missing_end_sites():
    names, P, R = cmu_standing(1.75)
    F = 5
    rng = np.random.default_rng(1)
    PF = P + rng.normal(scale=0.01, size=(F, 1, 3))  # a jittered root translation
    RF = np.broadcast_to(R, (F,) + R.shape[1:])
    c, A = BodyModel().ellipsoids(names, PF, RF)
    assert c.shape == (F, len(SEGMENTS), 3)
    c1, _ = BodyModel().ellipsoids(names, PF[3], RF[3])
    assert np.allclose(c[3], c1)
    # Without End Sites the head and toes are extrapolated from their bones.
    keep = [i for i, n in enumerate(names) if not n.endswith("_End")]
    sub = tuple(names[i] for i in keep)
    c2, A2 = BodyModel().ellipsoids(sub, P[:, keep], R[:, keep])
    sole, crown = vertical_span(c2, A2)
    assert abs(crown - sole - 1.75) < 0.05 * 1.75


def test_inside_and_errors():
    names, P, R = standing_pose(1.75)
    c, A = BodyModel().ellipsoids(names, P, R)
    assert points_inside(c[0], c[0], A[0]).all()
    assert not points_inside(np.array([[2.0, 0, 1], [0, 0, 1.9]]), c[0], A[0]).any()
    assert ellipsoid_volumes(A[0]).shape == (len(SEGMENTS),)
    sub = tuple(n for n in names if n != "LeftForeArm")
    keep = [names.index(n) for n in sub]
    with pytest.raises(VoxposeError, match="LeftForeArm"):
        BodyModel().ellipsoids(sub, P[:, keep], R[:, keep])
    with pytest.raises(VoxposeError):
        BodyModel(height=-1)
    with pytest.raises(VoxposeError):
        BodyModel().ellipsoids(names[:-1], P, R)
