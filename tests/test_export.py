"""``voxpose export``: a bag's /joint_states as a BVH on the canonical CMU skeleton.

Read back with ``voxpose_core.bvh.read_bvh`` / ``load_motion`` (as a Blender-style reader
would), the file must give the bag's 42 angles (1e-6 rad), a root that follows the torso of
/joints (world -> BVH axes, file units of the measured subject height), all 14 joints at the
/joints positions, and the frame time of the stamps. Checked on the offline estimator's output
(``voxpose estimate``) and on a motion with known angles, with and without /joints, with frames
missing (held), and the one-line refusals.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from voxpose_core import names
from voxpose_core.bag import BagReader, BagWriter
from voxpose_core.bvh import read_bvh
from voxpose_core.bvh_export import export_bvh, subject_height
from voxpose_core.motion import channels_to_angles, from_angles, load_motion, mocap_path
from voxpose_core.rig import circular_rig
from voxpose_core.synth import resolve_bvh, synthesize

START = 1_700_000_000_000_000_000
PERIOD = 33_333_333


def write_output_bag(path, stamps, angles, joints=None):
    with BagWriter(path) as w:
        for i, s in enumerate(stamps):
            w.write_joint_state(names.JOINT_STATES_TOPIC, int(s), names.ANGLE_NAMES, angles[i])
            if joints is not None:
                w.write_pose_array(names.JOINTS_TOPIC, int(s), joints[i],
                                   frame_id=names.WORLD_FRAME)
    return path


@pytest.fixture(scope="module")
def known():
    """30 frames of CMU 07_01 as contract angles, a moving root, FK joints at 1.62 m."""
    m = load_motion(mocap_path("07_01"), fps=30.0).slice(0, 30)
    angles = m.angles()
    root = np.linspace([0.2, -0.1, 0.9], [0.8, 0.3, 0.95], len(angles))
    joints = from_angles(angles, root_position=root, height=1.62).joint_positions()
    stamps = START + PERIOD * np.arange(len(angles))
    return stamps, angles, joints


def check_bvh(bvh, angles, joints, height, frame_time=PERIOD / 1e9):
    motion = read_bvh(bvh)
    assert motion.frame_time == pytest.approx(frame_time, abs=1e-8)
    np.testing.assert_allclose(channels_to_angles(motion), angles, rtol=0, atol=1e-6)
    lm = load_motion(bvh, height=height, drop_lead_in=False)  # the BVH reader of the project
    assert lm.n_frames == len(angles)
    np.testing.assert_allclose(lm.angles(), angles, rtol=0, atol=1e-6)
    if joints is not None:
        np.testing.assert_allclose(lm.root_position(), joints[:, 0], rtol=0, atol=1e-6)
        np.testing.assert_allclose(lm.joint_positions(), joints, rtol=0, atol=1e-6)


def test_known_motion_angles_root_and_joints(known, tmp_path):
    stamps, angles, joints = known
    bag = write_output_bag(tmp_path / "out.mcap", stamps, angles, joints)
    r = export_bvh(bag, tmp_path / "m.bvh")
    assert r["frames"] == len(stamps) and r["filled"] == 0 and r["root"] == names.JOINTS_TOPIC
    assert r["height"] == pytest.approx(1.62, abs=1e-9) == subject_height(joints)
    check_bvh(tmp_path / "m.bvh", angles, joints, r["height"])
    text = (tmp_path / "m.bvh").read_text()
    assert text.startswith("HIERARCHY\nROOT Hips\n") and "MOTION\nFrames: 30\n" in text


def test_estimator_output_round_trips(tmp_path):
    """``voxpose estimate`` writes what the live estimator publishes; export reads it back."""
    sil = tmp_path / "sil.mcap"
    synthesize(resolve_bvh("07_01"), sil, circular_rig(6), frames=(0, 12), progress=False)
    out = tmp_path / "est.mcap"
    r = subprocess.run([sys.executable, "-m", "voxpose_core.cli", "estimate", "--bag", str(sil),
                        "--out", str(out)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    bvh = tmp_path / "est.bvh"
    r = subprocess.run([sys.executable, "-m", "voxpose_core.cli", "export", "--bag", str(out),
                        "--bvh", str(bvh)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "12 joint states" in r.stdout and "root from /joints" in r.stdout
    reader = BagReader(out, require_rig=False)
    _, angles = reader.joint_states(names.JOINT_STATES_TOPIC)
    _, joints = reader.joint_positions(names.JOINTS_TOPIC)
    check_bvh(bvh, angles, joints, subject_height(joints))


def test_without_joints_root_at_origin(known, tmp_path):
    stamps, angles, _ = known
    bag = write_output_bag(tmp_path / "out.mcap", stamps, angles)
    r = export_bvh(bag, tmp_path / "m.bvh")
    assert r["root"] == "origin" and r["height"] == 1.75
    check_bvh(tmp_path / "m.bvh", angles, None, 1.75)
    lm = load_motion(tmp_path / "m.bvh", height=1.75, drop_lead_in=False)
    np.testing.assert_allclose(lm.root_position(), 0, atol=1e-9)


def test_missing_frames_hold_the_previous_pose(known, tmp_path):
    stamps, angles, joints = known
    keep = np.r_[0:10, 13:30]  # three frames skipped by a live estimator
    bag = write_output_bag(tmp_path / "gap.mcap", stamps[keep], angles[keep], joints[keep])
    r = export_bvh(bag, tmp_path / "g.bvh")
    assert r["frames"] == 30 and r["filled"] == 3 and r["joint_states"] == 27
    held = np.r_[0:10, 9, 9, 9, 13:30]
    motion = read_bvh(tmp_path / "g.bvh")
    assert motion.frame_time == pytest.approx(PERIOD / 1e9, abs=1e-8)
    np.testing.assert_allclose(channels_to_angles(motion), angles[held], rtol=0, atol=1e-6)
    lm = load_motion(tmp_path / "g.bvh", height=r["height"], drop_lead_in=False)
    np.testing.assert_allclose(lm.root_position()[keep], joints[keep, 0], rtol=0, atol=1e-6)


@pytest.mark.parametrize("case", ["missing", "no_joint_states"])
def test_refusals_one_line(case, tmp_path):
    bag = tmp_path / "b.mcap"
    if case == "no_joint_states":
        with BagWriter(bag) as w:
            w.write_pose_array(names.JOINTS_TOPIC, START, np.zeros((14, 3)))
    r = subprocess.run([sys.executable, "-m", "voxpose_core.cli", "export", "--bag", str(bag),
                        "--bvh", str(tmp_path / "x.bvh")], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and str(bag) in lines[0], r.stderr
    assert not (tmp_path / "x.bvh").exists()
