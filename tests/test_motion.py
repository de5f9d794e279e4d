"""Motion processing: vendored trials, lead-in, frame rate, resampling, height, world axes, the
contract's 42 angles and their round trip."""

from pathlib import Path

import numpy as np
import pytest

from voxpose_core.bvh import read_bvh
from voxpose_core.errors import VoxposeError
from voxpose_core.kinematics import (euler_to_matrix, heading_pitch_roll_to_matrix,
                                     local_rotations, rotation_angle)
from voxpose_core.motion import (BVH_TO_WORLD, DATA_DIR, LEAD_IN_SPEED, angles_to_channels,
                                 capture_frame_time, channels_to_angles, contract_joint_indices,
                                 detect_lead_in, frame_jumps, from_angles, list_mocap,
                                 load_motion, mocap_path, resample_motion, synthetic_frames)
from voxpose_core.names import ANGLE_NAMES, CANONICAL_JOINT_MAP, JOINT_NAMES
from voxpose_core.skeletons import detect_family


def _raw(name):
    m = read_bvh(mocap_path(name))
    return m, detect_family(m.skeleton)


# ------------------------------------------------------------------------------ vendored data

def test_vendored_index_and_paths():
    rows = list_mocap()
    assert len(rows) == 37
    assert {r["folder"] for r in rows} == {"cmu_mb", "cmu_daz", "cmu_max"}
    for r in rows:
        assert Path(r["path"]).is_file() and DATA_DIR in Path(r["path"]).parents
    r = next(r for r in rows if r["name"] == "07_01")
    assert r["subject"] == "CMU subject 7" and r["motion_type"] == "walk"
    assert mocap_path("07_01") == mocap_path("cmu_mb/07_01") == mocap_path("07_01.bvh")
    with pytest.raises(VoxposeError, match="99_99"):
        mocap_path("99_99")
    ack = (DATA_DIR / "ACKNOWLEDGEMENT.md").read_text()
    assert "obtained from mocap.cs.cmu.edu" in ack and "NSF EIA-0196217" in ack
    assert (DATA_DIR / "FILES.tsv").is_file()


# ------------------------------------------------------------------------------ lead-in

@pytest.mark.parametrize("name, expected", [
    ("07_01", 1), ("09_12", 1),          # cmu_mb: the integer T-pose frame
    ("07_12", 7), ("09_10", 5),          # ... followed by all-zero frames (07_12: then
    #                                      a left ankle held at 0 for 5 frames)
    ("10_04", 5), ("13_11", 5),          # Daz: T-pose, then a 4-frame ease
    ("16_01", 0), ("131_01", 0),         # no lead-in at all
    ("07_02", 1),                        # a knee clamped at 0 that starts to bend is motion
])
def test_lead_in_detected(name, expected):
    m, fam = _raw(name)
    start = detect_lead_in(m, fam, capture_frame_time(m, fam))
    assert start == expected
    # The first kept frame is real motion: not synthetic, and no impossible jump from it.
    assert not synthetic_frames(m)[start]
    jumps = frame_jumps(m.slice(start, start + 10), contract_joint_indices(m.skeleton, fam))
    assert jumps.max() < LEAD_IN_SPEED / 120.0
    if expected:
        # What was dropped holds the T-pose: far from the first kept frame.
        R = local_rotations(m.slice(0, start + 1))[:, contract_joint_indices(m.skeleton, fam)]
        d = rotation_angle(np.swapaxes(R[0], -1, -2) @ R[start])
        assert np.degrees(d.max()) > 15


def test_mb_tpose_frame_is_integer_and_zero_frames_follow():
    m, _ = _raw("09_10")
    synth = synthetic_frames(m)
    assert synth[:5].all() and not synth[5:].any()
    assert np.all(m.frames[1:5, 3:] == 0)


def test_load_motion_drops_lead_in():
    m = load_motion(mocap_path("07_12"))
    raw, _ = _raw("07_12")
    assert m.lead_in == 7 and m.n_frames == raw.n_frames - 7
    assert np.array_equal(m.motion.frames, raw.frames[7:])


# ------------------------------------------------------------------------------ frame rate

def test_amc2bvh_default_frame_time_is_overridden():
    m, fam = _raw("16_01")
    assert m.frame_time == pytest.approx(0.033333)
    assert capture_frame_time(m, fam) == pytest.approx(1 / 120)
    cm = load_motion(mocap_path("16_01"))
    assert cm.fps == pytest.approx(120) and cm.source_fps == pytest.approx(120)
    # explicit override
    assert load_motion(mocap_path("16_01"), source_fps=30).fps == pytest.approx(30)
    # a file with a real rate is trusted (and .0083333 is snapped to 120)
    m2, fam2 = _raw("07_01")
    assert 1 / capture_frame_time(m2, fam2) == 120.0


# ------------------------------------------------------------------------------ resampling

def test_resample_120_to_30():
    src = load_motion(mocap_path("07_01"))
    out = load_motion(mocap_path("07_01"), fps=30)
    F = src.n_frames
    assert out.n_frames == (F - 1) // 4 + 1
    assert out.fps == pytest.approx(30)
    # Coincident times: exact copies of every 4th frame.
    assert np.array_equal(out.motion.frames, src.motion.frames[::4])


def test_resample_between_frames_is_slerp():
    src = load_motion(mocap_path("09_01")).motion
    out = resample_motion(src, 80.0)  # frame k at source frame 1.5 k
    assert out.n_frames == int(np.floor((src.n_frames - 1) / 1.5)) + 1
    Rs, Ro = local_rotations(src), local_rotations(out)
    # Output frame 1 sits at source 1.5: half way between source frames 1 and 2 (on the arc).
    a = rotation_angle(np.swapaxes(Rs[1], -1, -2) @ Ro[1])
    b = rotation_angle(np.swapaxes(Ro[1], -1, -2) @ Rs[2])
    assert np.allclose(a, b, atol=1e-9)
    assert np.allclose(out.frames[1, :3], 0.5 * (src.frames[1, :3] + src.frames[2, :3]))
    assert np.array_equal(out.frames[2], src.frames[3])
    # Channels stay continuous with the stored ones (no principal-value hops).
    cols = np.concatenate([src.skeleton.rotation_columns(j)[0]
                           for j in range(src.skeleton.n_joints)])
    mid = 0.5 * (src.frames[1:-1:3] + src.frames[2::3])[:, cols]
    assert np.abs(out.frames[1::2][: len(mid), cols] - mid).max() < 30


# ------------------------------------------------------------------------------ height, axes

@pytest.mark.parametrize("name", ["07_01", "12_01", "16_02", "131_02"])
@pytest.mark.parametrize("h", [1.55, 1.9])
def test_scaled_height(name, h):
    m = load_motion(mocap_path(name), fps=30, height=h)
    assert m.height == pytest.approx(h)
    names, P, _ = m.world_transforms()
    idx = {n: i for i, n in enumerate(names)}
    feet = [idx[n] for n in ("LeftToeBase", "RightToeBase", "LeftToeBase_End",
                             "RightToeBase_End", "LeftFoot", "RightFoot")]
    head_over_feet = P[:, idx["Head_End"], 2] - P[:, feet, 2].min(axis=1)
    # Walking knees and a bowed head take a little off; a jump's pointed toes add a little.
    assert np.median(head_over_feet) == pytest.approx(h, rel=0.04)


def test_tpose_frame_stands_at_full_height():
    """cmu_mb's synthetic T-pose straightens the splayed rest legs: head over soles is h."""
    m = load_motion(mocap_path("07_01"), height=1.8, drop_lead_in=False).slice(0, 1)
    names, P, _ = m.world_transforms()
    idx = {n: i for i, n in enumerate(names)}
    top = P[0, idx["Head_End"], 2]
    sole = P[0, [idx["LeftToeBase"], idx["RightToeBase"]], 2].min()
    assert top - sole == pytest.approx(1.8, rel=0.01)


def test_world_axes_walk_along_x():
    raw, _ = _raw("07_01")
    m = load_motion(mocap_path("07_01"))
    dz_bvh = raw.frames[-1, 2] - raw.frames[1, 2]
    assert dz_bvh > 20  # the subject walks along +z in BVH
    root = m.root_position()
    d = root[-1] - root[0]
    assert d[0] > 2.0 and abs(d[1]) < 0.3 and abs(d[2]) < 0.15  # +x in the world, metres
    assert d[0] == pytest.approx(dz_bvh * m.scale, rel=1e-9)
    # facing +x: the subject's left hip is on +y, the head above the hips (+z)
    J = m.joint_positions()
    left = J[:, JOINT_NAMES.index("left_hip")] - J[:, JOINT_NAMES.index("right_hip")]
    assert np.median(left[:, 1]) > 0.1 and np.abs(np.median(left[:, 0])) < 0.05
    names, P, R = m.world_transforms()
    assert np.all(P[:, names.index("Head"), 2] > P[:, 0, 2] + 0.3)
    assert np.allclose(np.linalg.det(BVH_TO_WORLD), 1.0)
    assert np.allclose(R @ np.swapaxes(R, -1, -2), np.eye(3), atol=1e-9)


def test_world_rotations_carry_local_offsets():
    m = load_motion(mocap_path("05_01"), fps=30)
    names, P, R = m.world_transforms()
    sk = m.skeleton
    for child in ("LeftLeg", "LeftForeArm", "Neck1"):
        c = sk.index(child)
        p = sk.parents[c]
        pred = P[:, p] + R[:, p] @ (sk.offsets[c] * m.scale)
        assert np.allclose(P[:, c], pred, atol=1e-9)
    assert np.allclose(m.joint_positions(),
                       P[:, [names.index(CANONICAL_JOINT_MAP[j]) for j in JOINT_NAMES]])


# ------------------------------------------------------------------------------ angles

def test_mb_angles_are_the_channels():
    m = load_motion(mocap_path("09_12"))
    a = m.angles()
    assert a.shape == (m.n_frames, 42) and len(ANGLE_NAMES) == 42
    sk, fr = m.skeleton, m.motion.frames
    for k, name in enumerate(ANGLE_NAMES[3:], start=3):
        joint, axis = name.rsplit("_", 1)
        col = sk.channel_column(CANONICAL_JOINT_MAP[joint], f"{axis.upper()}rotation")
        assert np.array_equal(a[:, k], np.radians(fr[:, col])), name
    # torso: Ry(y) Rx(x) Rz(z) gives back the root rotation composed from its channels
    R_root = euler_to_matrix(np.radians(fr[:, 3:6]), "ZYX")
    assert np.allclose(heading_pitch_roll_to_matrix(a[:, 0:3]), R_root, atol=1e-12)
    x, y, z = a[:, 0], a[:, 1], a[:, 2]
    assert np.all(np.abs(x) <= np.pi / 2) and np.all((y > -np.pi) & (y <= np.pi))
    assert np.all((z > -np.pi) & (z <= np.pi))
    # 09_12 turns around: the heading covers most of the circle
    assert np.ptp(y) > np.pi


@pytest.mark.parametrize("name", ["07_01", "13_39", "131_03"])
def test_angles_channels_round_trip(name):
    m = load_motion(mocap_path(name), fps=30)
    a = m.angles()
    frames = angles_to_channels(a, m.skeleton)
    from voxpose_core.bvh import Motion

    back = channels_to_angles(Motion(m.skeleton, frames, m.motion.frame_time))
    assert np.allclose(back, a, atol=1e-12)
    # from_angles with the root and the uncovered channels gives the same joints
    m2 = from_angles(a, m.root_position(), m.skeleton, m.fps, m.height, base=m.motion.frames)
    assert np.allclose(m2.angles(), a, atol=1e-12)
    assert np.allclose(m2.joint_positions(), m.joint_positions(), atol=1e-9)
    names, P, _ = m.world_transforms()
    names2, P2, _ = m2.world_transforms()
    assert names == names2 and np.allclose(P, P2, atol=1e-9)


def test_from_angles_defaults():
    rng = np.random.default_rng(0)
    a = rng.uniform(-1, 1, (5, 42))
    a[:, 0] = rng.uniform(-1.5, 1.5, 5)  # pitch within its interval
    m = from_angles(a, height=1.7)
    assert m.n_frames == 5 and m.fps == 30 and m.height == pytest.approx(1.7)
    assert np.allclose(m.angles(), a, atol=1e-12)
    assert np.allclose(m.root_position(), 0)
    with pytest.raises(ValueError):
        angles_to_channels(np.zeros((3, 41)), m.skeleton)


def test_slice():
    m = load_motion(mocap_path("09_01"), fps=60)
    s = m.slice(5, 15)
    assert s.n_frames == 10 and s.fps == m.fps and s.scale == m.scale
    assert np.array_equal(s.angles(), m.angles()[5:15])
    assert np.allclose(s.joint_positions(), m.joint_positions()[5:15])


def test_retargeted_families_give_plausible_knees():
    """Walking knees bend one way and by a walking amount on every family."""
    for name in ("07_01", "12_01", "131_02"):
        m = load_motion(mocap_path(name), fps=30)
        J = m.joint_positions()
        hip, knee, ankle = (J[:, JOINT_NAMES.index(j)] for j in
                            ("left_hip", "left_knee", "left_ankle"))
        u, v = knee - hip, ankle - knee
        flex = np.degrees(np.arccos(np.sum(u * v, 1) / np.linalg.norm(u, axis=1)
                                    / np.linalg.norm(v, axis=1)))
        assert 40 < flex.max() < 100, name
        assert flex.min() < 15, name


def test_export_angles_as_bvh(tmp_path):
    """Estimated angles -> canonical BVH -> read back: the same 42 angles (file precision)."""
    m = load_motion(mocap_path("12_02"), fps=30).slice(0, 40)
    a = m.angles()
    est = from_angles(a, m.root_position(), fps=30, height=1.75)
    out = tmp_path / "export.bvh"
    est.to_bvh(out)
    back = read_bvh(out)
    assert detect_family(back.skeleton).name == "cmu_mb" and back.n_frames == 40
    assert back.frame_time == pytest.approx(1 / 30)
    assert np.allclose(channels_to_angles(back), a, atol=1e-6)
