"""BVH reader/writer and kinematics: hand-computed FK, all vendored files, malformed files,
Euler orders, heading/pitch/roll, quaternions and slerp."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from voxpose_core.bvh import Motion, Skeleton, parse_bvh, read_bvh, write_bvh
from voxpose_core.errors import BVHError
from voxpose_core.kinematics import (axis_rotation, euler_to_matrix, forward_kinematics,
                                     heading_pitch_roll, heading_pitch_roll_to_matrix,
                                     matrix_to_euler, matrix_to_quat, quat_to_matrix,
                                     rest_positions, rotation_angle, rotation_between, slerp)
from voxpose_core.motion import list_mocap
from voxpose_core.names import JOINT_NAMES
from voxpose_core.skeletons import detect_family

ORDERS = ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"]

# Root: translation then Z X Y rotations; a child with Y X Z rotations and an End Site; a second
# child with 6 channels (its position channels are added to its OFFSET).
TINY = """HIERARCHY
ROOT root
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT arm
  {
    OFFSET 0 1 0
    CHANNELS 3 Yrotation Xrotation Zrotation
    End Site
    {
      OFFSET 2 0 0
    }
  }
  JOINT slider
  {
    OFFSET 0 0 1
    CHANNELS 6 Zrotation Yrotation Xrotation Xposition Yposition Zposition
    End Site
    {
      OFFSET 0 0 1
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.5
1 2 3 90 0 0  90 0 0  0 0 0 0.5 0 0
0 0 0 0 90 0  0 0 0   0 0 0 0 0 0
"""


def test_tiny_file_structure():
    m = parse_bvh(TINY, "tiny.bvh")
    sk = m.skeleton
    assert sk.names == ["root", "arm", "slider"]
    assert list(sk.parents) == [-1, 0, 0]
    assert sk.channels[1] == ("Yrotation", "Xrotation", "Zrotation")
    assert sk.n_channels == 15 and m.frames.shape == (2, 15)
    assert np.allclose(sk.end_sites[1], [2, 0, 0]) and np.allclose(sk.end_sites[2], [0, 0, 1])
    assert m.frame_time == 0.5
    assert sk.rotation_columns(0)[1] == "ZXY"
    assert sk.channel_column("arm", "Yrotation") == 6


def test_fk_hand_computed():
    m = parse_bvh(TINY, "tiny.bvh")
    pos, rot = forward_kinematics(m, end_sites=True)
    # Frame 0: root at (1,2,3) turned 90 deg about Z: x -> y, y -> -x.
    # arm = root + Rz90 (0,1,0) = (1,2,3) + (-1,0,0).
    assert np.allclose(pos[0, 1], [0, 2, 3])
    # arm's End Site: Rz90 Ry90 (2,0,0); Ry90 takes x to -z, Rz90 leaves z: (0,0,-2).
    assert np.allclose(pos[0, 3], [0, 2, 1])
    # slider = root + Rz90 ((0,0,1) + (0.5,0,0)) = (1,2,3) + (0,0.5,1).
    assert np.allclose(pos[0, 2], [1, 2.5, 4])
    assert np.allclose(pos[0, 4], [1, 2.5, 5])
    # Frame 1: root at origin turned 90 deg about X: y -> z, z -> -y.
    assert np.allclose(pos[1, 1], [0, 0, 1])
    assert np.allclose(pos[1, 3], [2, 0, 1])
    assert np.allclose(pos[1, 2], [0, -1, 0])
    assert np.allclose(rot[0, 0], axis_rotation("Z", np.pi / 2))
    assert pos.shape == (2, 5, 3) and rot.shape == (2, 5, 3, 3)


def test_fk_real_frame_against_scipy():
    """07_01 frame 2: LeftUpLeg and LeftLeg from the channels, composed independently."""
    path = next(r["path"] for r in list_mocap() if r["name"] == "07_01")
    m = read_bvh(path)
    sk = m.skeleton
    f = m.frames[2]
    pos, _ = forward_kinematics(m)

    def R(joint):  # intrinsic Z-Y-X in scipy = Rz Ry Rx, the file's channel order
        c = sk.channel_starts[sk.index(joint)] + (3 if joint == "Hips" else 0)
        return Rotation.from_euler("ZYX", f[c:c + 3], degrees=True).as_matrix()

    root = f[:3]
    G_hips = R("Hips")
    G_lhj = G_hips @ R("LHipJoint")
    upleg = root + G_lhj @ sk.offsets[sk.index("LeftUpLeg")]  # LHipJoint offset is 0
    leg = upleg + G_lhj @ R("LeftUpLeg") @ sk.offsets[sk.index("LeftLeg")]
    assert np.allclose(pos[2, sk.index("Hips")], root)
    assert np.allclose(pos[2, sk.index("LeftUpLeg")], upleg)
    assert np.allclose(pos[2, sk.index("LeftLeg")], leg)
    # The thigh keeps its length.
    assert np.isclose(np.linalg.norm(leg - upleg), np.linalg.norm(sk.offsets[sk.index("LeftLeg")]))


def test_all_vendored_files_parse_and_map():
    rows = list_mocap()
    assert len(rows) == 37
    families = set()
    for row in rows:
        m = read_bvh(row["path"])
        assert m.n_frames == row["frames"], row["name"]
        assert np.isclose(1.0 / m.frame_time, row["fps"], rtol=1e-3), row["name"]
        fam = detect_family(m.skeleton)
        families.add(fam.name)
        assert set(fam.joint_map) == set(JOINT_NAMES)
        idx = [m.skeleton.index(fam.joint_map[j]) for j in JOINT_NAMES]
        assert len(set(idx)) == 14
        expected = {"cmu_mb": "cmu_mb", "cmu_max": "cmu_max"}.get(row["folder"])
        if expected:
            assert fam.name == expected
        else:
            assert fam.name == ("cmu_asf" if row["name"] in ("16_01", "16_02") else "daz")
    assert families == {"cmu_mb", "cmu_max", "cmu_asf", "daz"}


def test_write_read_round_trip(tmp_path):
    path = next(r["path"] for r in list_mocap() if r["name"] == "131_03")  # mixed channel orders
    m = read_bvh(path)
    out = tmp_path / "copy.bvh"
    write_bvh(out, m)
    m2 = read_bvh(out)
    assert m2.skeleton.names == m.skeleton.names
    assert m2.skeleton.channels == m.skeleton.channels
    assert np.array_equal(m2.skeleton.parents, m.skeleton.parents)
    assert np.allclose(m2.skeleton.offsets, m.skeleton.offsets, atol=1e-6)
    assert m2.skeleton.end_sites.keys() == m.skeleton.end_sites.keys()
    assert np.allclose(m2.frames, m.frames, atol=1e-6)
    assert np.isclose(m2.frame_time, m.frame_time)


@pytest.mark.parametrize("text, where, what", [
    (TINY.replace("CHANNELS 3 Yrotation", "CHANNELS 3 Wrotation"), ":9:", "unknown channel"),
    (TINY.replace("OFFSET 0 1 0", "OFFSET 0 one 0"), ":8:", "number"),
    (TINY.replace("0 0 0 0 90 0", "0 0 0 0 9x0 0"), ":29:", "not a number"),
    (TINY.replace("0 0 0 0.5 0 0", "0 0 0.5 0 0"), ":28:", "values"),
    (TINY.replace("Frames: 2", "Frames: 3"), "", "header says 3"),
    (TINY.replace("Frame Time: 0.5", "Frame Tim: 0.5"), ":27:", "Frame Time"),
    (TINY.replace("MOTION", "MOTIONS"), "", "no MOTION"),
    (TINY.replace("  }\n  JOINT slider", "  JOINT slider", 1), "", "end of HIERARCHY"),
    (TINY.replace("CHANNELS 3 Yrotation Xrotation Zrotation",
                  "CHANNELS 2 Yrotation Xrotation"), ":9:", "channels"),
])
def test_malformed_files_name_file_and_line(tmp_path, text, where, what):
    p = tmp_path / "bad.bvh"
    p.write_text(text)
    with pytest.raises(BVHError) as e:
        read_bvh(p)
    msg = str(e.value)
    assert str(p) in msg and what in msg
    assert where in msg


def test_missing_file():
    with pytest.raises(BVHError, match="nope.bvh"):
        read_bvh("/nonexistent/nope.bvh")


def test_skeleton_rejects_child_before_parent():
    with pytest.raises(ValueError):
        Skeleton(["a", "b"], [1, -1], np.zeros((2, 3)), [(), ()])
    with pytest.raises(ValueError):
        Motion(Skeleton(["a"], [-1], np.zeros((1, 3)), [("Xrotation", "Yrotation",
                                                         "Zrotation")]), np.zeros((2, 4)), 0.1)


# ------------------------------------------------------------------------------- kinematics

angle = st.floats(-np.pi + 1e-3, np.pi - 1e-3)
middle = st.floats(-np.pi / 2 + 1e-3, np.pi / 2 - 1e-3)


@pytest.mark.parametrize("order", ORDERS)
def test_euler_matches_scipy_intrinsic(order):
    rng = np.random.default_rng(0)
    a = rng.uniform(-np.pi, np.pi, (50, 3))
    ref = Rotation.from_euler(order, a).as_matrix()  # upper case: intrinsic = R0 R1 R2
    assert np.allclose(euler_to_matrix(a, order), ref, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(a=angle, b=middle, c=angle, order=st.sampled_from(ORDERS))
def test_euler_round_trip(a, b, c, order):
    R = euler_to_matrix([a, b, c], order)
    assert np.allclose(matrix_to_euler(R, order), [a, b, c], atol=1e-9)


@pytest.mark.parametrize("order", ORDERS)
def test_euler_gimbal_lock_recomposes(order):
    R = euler_to_matrix([0.3, np.pi / 2, -0.4], order)
    e = matrix_to_euler(R, order)
    assert np.isclose(abs(e[1]), np.pi / 2) and e[2] == 0.0
    assert np.allclose(euler_to_matrix(e, order), R, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(y=angle, x=middle, z=angle)
def test_heading_pitch_roll(y, x, z):
    R = axis_rotation("Y", y) @ axis_rotation("X", x) @ axis_rotation("Z", z)
    hpr = heading_pitch_roll(R)
    assert np.allclose(hpr, [x, y, z], atol=1e-9)
    assert np.allclose(heading_pitch_roll_to_matrix(hpr), R, atol=1e-12)


def test_heading_interval_is_half_open():
    hpr = heading_pitch_roll(axis_rotation("Y", np.pi))
    assert np.isclose(hpr[1], np.pi) and hpr[1] > 0


def test_quaternions_and_slerp():
    rng = np.random.default_rng(1)
    R = Rotation.random(40, random_state=2).as_matrix()
    q = matrix_to_quat(R)
    assert np.allclose(quat_to_matrix(q), R, atol=1e-12)
    assert np.all(q[:, 0] >= 0)
    R2 = Rotation.random(40, random_state=3).as_matrix()
    q2 = matrix_to_quat(R2)
    assert np.allclose(slerp(q, q2, 0.0), q, atol=1e-12)
    assert np.allclose(quat_to_matrix(slerp(q, q2, 1.0)), R2, atol=1e-12)
    t = rng.uniform(0, 1, 40)
    mid = quat_to_matrix(slerp(q, q2, t))
    total = rotation_angle(np.swapaxes(R, -1, -2) @ R2)
    # On the geodesic: the angle from R is t of the total, the rest is left to R2.
    assert np.allclose(rotation_angle(np.swapaxes(R, -1, -2) @ mid), t * total, atol=1e-9)
    assert np.allclose(rotation_angle(np.swapaxes(mid, -1, -2) @ R2), (1 - t) * total,
                       atol=1e-9)


def test_rotation_between():
    rng = np.random.default_rng(4)
    u, v = rng.normal(size=(30, 3)), rng.normal(size=(30, 3))
    v[0] = -u[0]  # the antiparallel case
    R = rotation_between(u, v)
    un, vn = u / np.linalg.norm(u, axis=1)[:, None], v / np.linalg.norm(v, axis=1)[:, None]
    assert np.allclose(np.einsum("nab,nb->na", R, un), vn, atol=1e-12)
    assert np.allclose(np.linalg.det(R), 1)
    # The smallest rotation: its angle is the angle between the vectors.
    assert np.allclose(rotation_angle(R), np.arccos(np.clip(np.sum(un * vn, 1), -1, 1)))


def test_rest_positions():
    m = parse_bvh(TINY, "tiny.bvh")
    p = rest_positions(m.skeleton, end_sites=True)
    assert np.allclose(p, [[0, 0, 0], [0, 1, 0], [0, 0, 1], [2, 1, 0], [0, 0, 2]])
