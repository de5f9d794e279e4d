"""Skeleton families and retargeting onto the canonical CMU MotionBuilder skeleton."""

import dataclasses

import numpy as np
import pytest

from voxpose_core.bvh import Skeleton, read_bvh
from voxpose_core.errors import UnknownSkeletonError
from voxpose_core.kinematics import forward_kinematics, local_rotations, rest_positions
from voxpose_core.motion import detect_lead_in, mocap_path
from voxpose_core.names import CANONICAL_JOINT_MAP, JOINT_NAMES
from voxpose_core.retarget import bone_direction_errors, canonical_template, retarget
from voxpose_core.skeletons import (CMU_ASF, CMU_MAX, CMU_MB, DAZ, FAMILIES, detect_family,
                                    leg_length, rest_index, standing_height)


def _load(name, n=None):
    m = read_bvh(mocap_path(name))
    fam = detect_family(m.skeleton)
    m = m.slice(detect_lead_in(m, fam), m.n_frames)
    return (m.slice(0, n) if n else m), fam


def test_canonical_template_is_cmu_mb():
    t = canonical_template()
    assert detect_family(t).name == "cmu_mb"
    assert t.n_joints == 31
    assert all(t.rotation_columns(j)[1] == "ZYX" for j in range(t.n_joints))
    assert t.channels[0][:3] == ("Xposition", "Yposition", "Zposition")


def test_mb_family_uses_contract_map():
    assert CMU_MB.joint_map == CANONICAL_JOINT_MAP


def test_max_shoulder_is_the_upper_arm():
    """3dsMax 'LeftShoulder' is the ball joint: its bone is as long as cmu_mb's LeftArm bone
    (upper arm), while its parent LeftCollar is cmu_mb's LeftShoulder (clavicle)."""
    mb = read_bvh(mocap_path("07_01")).skeleton
    mx = read_bvh(mocap_path("131_01")).skeleton
    assert CMU_MAX.joint_map["left_shoulder"] == "LeftShoulder"
    assert CMU_MAX.joint_map["left_elbow"] == "LeftElbow"
    assert CMU_MAX.joint_map["neck"] == "lowerneck"
    assert CMU_MAX.retarget_map["LeftArm"][0] == "LeftShoulder"

    def bone(sk, a, b):
        p = rest_positions(sk)
        i = rest_index(sk)
        return np.linalg.norm(p[i[b]] - p[i[a]]) / standing_height(sk, detect_family(sk))

    upper_mb = bone(mb, "LeftArm", "LeftForeArm")
    upper_mx = bone(mx, "LeftShoulder", "LeftElbow")
    fore_mx = bone(mx, "LeftElbow", "LeftWrist")
    collar_mx = bone(mx, "LeftCollar", "LeftShoulder")
    # Upper arm ~0.19 H (Drillis & Contini: shoulder 0.818 H - elbow 0.630 H), forearm ~0.15 H.
    assert 0.15 < upper_mb < 0.22 and 0.15 < upper_mx < 0.22
    assert 0.11 < fore_mx < 0.17 and collar_mx < upper_mx
    # the elbow's parent in 3dsMax is the shoulder ball joint
    assert mx.names[mx.parents[mx.index("LeftElbow")]] == "LeftShoulder"
    assert mx.names[mx.parents[mx.index("LeftShoulder")]] == "LeftCollar"


@pytest.mark.parametrize("name, family", [("07_01", "cmu_mb"), ("10_04", "daz"),
                                          ("16_01", "cmu_asf"), ("131_01", "cmu_max")])
def test_family_leg_lengths_are_plausible(name, family):
    sk = read_bvh(mocap_path(name)).skeleton
    fam = FAMILIES[family]
    # Leg (hip joint to sole) is about half the stature in every unit system.
    assert 0.48 < leg_length(sk, fam) / standing_height(sk, fam) < 0.60


def test_unknown_skeleton_names_file_and_missing_joints():
    sk = read_bvh(mocap_path("07_01")).skeleton
    names = [n.replace("LeftForeArm", "LeftLowerArm") for n in sk.names]
    bad = Skeleton(names, sk.parents, sk.offsets, sk.channels, sk.end_sites, source="odd.bvh")
    with pytest.raises(UnknownSkeletonError) as e:
        detect_family(bad)
    msg = str(e.value)
    assert "odd.bvh" in msg and "LeftForeArm" in msg and "cmu_mb" in msg


def test_mb_retarget_is_identity():
    m, fam = _load("09_12")
    r = retarget(m, fam)
    assert r.skeleton is m.skeleton
    assert np.array_equal(r.frames, m.frames)
    assert r.frame_time == m.frame_time


def test_generic_solver_on_mb_reproduces_rotations():
    """Running the general solver on a cmu_mb file (as if it were another family) recovers the
    same local rotations: rest frames coincide, so every A_c is the identity."""
    m, _ = _load("07_01", 120)
    generic = dataclasses.replace(CMU_MB, name="mb_generic")
    r = retarget(m, generic, canonical=m.skeleton)
    assert np.abs(local_rotations(m) - local_rotations(r)).max() < 1e-9
    pos_m, _ = forward_kinematics(m)
    pos_r, _ = forward_kinematics(r)
    assert np.abs(pos_m - pos_r).max() < 1e-6


@pytest.mark.parametrize("name", ["10_04", "13_41", "16_01", "16_02", "131_01", "131_03"])
def test_retarget_reproduces_bone_directions(name):
    m, fam = _load(name, 600)
    r = retarget(m, fam)
    assert detect_family(r.skeleton).name == "cmu_mb"
    errs = bone_direction_errors(m, fam, r)
    assert set(errs) == set(JOINT_NAMES)
    worst = max(float(v.max()) for v in errs.values())
    assert worst < 1.0, {k: float(v.max()) for k, v in errs.items()}
    # and the retargeted joints do move (not a trivially frozen skeleton)
    pos, _ = forward_kinematics(r)
    knee = r.skeleton.index("LeftLeg")
    assert np.ptp(pos[:, knee], axis=0).max() > 1.0


def test_retarget_root_follows_hip_midpoint():
    m, fam = _load("10_04", 300)
    r = retarget(m, fam)
    ps, _ = forward_kinematics(m)
    pc, _ = forward_kinematics(r)
    s = leg_length(r.skeleton, CMU_MB) / leg_length(m.skeleton, fam)
    mid_s = 0.5 * (ps[:, m.skeleton.index("lThigh")] + ps[:, m.skeleton.index("rThigh")])
    mid_c = 0.5 * (pc[:, r.skeleton.index("LeftUpLeg")] + pc[:, r.skeleton.index("RightUpLeg")])
    assert np.abs(mid_c - s * mid_s).max() < 1e-9


def test_retarget_keeps_connectors_fixed():
    m, fam = _load("131_03", 300)
    r = retarget(m, fam)
    for j in ("LHipJoint", "RHipJoint", "LeftShoulder", "RightShoulder"):
        cols, _ = r.skeleton.rotation_columns(r.skeleton.index(j))
        assert np.abs(r.frames[:, cols]).max() < 1e-9


def test_family_maps_name_real_joints():
    for name, fam in [("07_01", CMU_MB), ("12_01", DAZ), ("16_02", CMU_ASF), ("131_02", CMU_MAX)]:
        sk = read_bvh(mocap_path(name)).skeleton
        assert fam.missing(sk) == ()
        idx = rest_index(sk)
        for j, (a, b) in fam.bones.items():
            assert a in idx and (b is None or b in idx), (name, j)
