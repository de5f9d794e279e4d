"""`voxpose synth`: the bag follows the contract and its ground truth equals the motion capture."""

import numpy as np
import pytest

from voxpose_core import names
from voxpose_core.bag import BagReader
from voxpose_core.bvh import read_bvh
from voxpose_core.cli import main
from voxpose_core.kinematics import euler_to_matrix
from voxpose_core.motion import mocap_path


@pytest.fixture(scope="module")
def native_bag(tmp_path_factory):
    """07_01 at its native 120 Hz (no resampling), so bag values are the file's channels."""
    out = tmp_path_factory.mktemp("synth") / "b.mcap"
    rc = main(["synth", "--bvh", "07_01", "--out", str(out), "--cameras", "4", "--fps", "120",
               "--frames", "0:12", "--height", "1.80"])
    assert rc == 0
    return out


def test_bag_reads_back_with_rosbags(native_bag):
    from rosbags.highlevel import AnyReader

    with AnyReader([native_bag]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        counts = {}
        for conn, _, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
            if conn.topic == names.GT_JOINT_STATES_TOPIC:
                assert list(msg.name) == list(names.ANGLE_NAMES)
            if conn.topic.endswith("/silhouette"):
                assert msg.encoding == "mono8" and msg.width == 640 and msg.height == 480
                assert msg.header.frame_id.endswith("_optical")
    assert types[names.GT_JOINT_STATES_TOPIC] == "sensor_msgs/msg/JointState"
    assert types[names.GT_JOINTS_TOPIC] == "geometry_msgs/msg/PoseArray"
    for cam in ("cam0", "cam1", "cam2", "cam3"):
        assert types[names.silhouette_topic(cam)] == "sensor_msgs/msg/Image"
        assert types[names.camera_info_topic(cam)] == "sensor_msgs/msg/CameraInfo"
    assert set(counts.values()) == {12}


def test_ground_truth_equals_bvh_channels(native_bag):
    """The 13 non-torso joints carry the file's X, Y, Z channels; the torso its heading/pitch/roll."""
    path = mocap_path("07_01")
    motion = read_bvh(path)
    reader = BagReader(str(native_bag))
    stamps, angles = reader.joint_states(names.GT_JOINT_STATES_TOPIC)
    assert len(stamps) == 12 and np.all(np.diff(stamps) > 0)

    sk = motion.skeleton

    def col(joint, axis):
        return sk.channel_column(joint, axis.upper() + "rotation")

    # Find the first kept frame: the bag's values must match a consecutive run of the file.
    knee_x = np.radians(motion.frames[:, col("LeftLeg", "x")])
    got_knee = angles[:, names.ANGLE_NAMES.index("left_knee_x")]
    start = int(np.argmin([np.abs(knee_x[s:s + 12] - got_knee).max()
                           for s in range(len(knee_x) - 12)]))
    assert start >= 1  # the synthetic T-pose lead-in is gone
    for joint, bvh_name in names.CANONICAL_JOINT_MAP.items():
        if joint == "torso":
            continue
        for axis in "xyz":
            want = np.radians(motion.frames[start:start + 12, col(bvh_name, axis)])
            got = angles[:, names.ANGLE_NAMES.index(f"{joint}_{axis}")]
            np.testing.assert_allclose(got, want, atol=1e-6, err_msg=f"{joint}_{axis}")

    # Torso: R_root (channels composed in file order) == Ry(heading) Rx(pitch) Rz(roll).
    cols, order = sk.rotation_columns(sk.index("Hips"))
    R_file = euler_to_matrix(np.radians(motion.frames[start:start + 12][:, cols]), order)
    t = angles[:, [names.ANGLE_NAMES.index(f"torso_{a}") for a in "xyz"]]
    R_con = euler_to_matrix(np.stack([t[:, 1], t[:, 0], t[:, 2]], axis=-1), "YXZ")
    np.testing.assert_allclose(R_con, R_file, atol=1e-9)
    assert np.all(np.abs(t[:, 0]) <= np.pi / 2 + 1e-12)


def test_joints_and_height(native_bag):
    reader = BagReader(str(native_bag))
    frames = list(reader.frames())
    assert len(frames) == 12
    rig = reader.rig()
    for fr in frames:
        j = fr.gt_joints
        assert j.shape == (14, 3)
        # Ankles near the floor, neck well above: a 1.80 m subject standing in the volume.
        assert j[:, 2].min() < 0.2 and 1.3 < j[names.JOINT_NAMES.index("neck"), 2] < 1.75
        # Every joint projects inside its silhouette in every camera.
        for cam in rig:
            uv = np.rint(cam.project(j)).astype(int)
            sil = fr.silhouettes[cam.name]
            inside = sil[np.clip(uv[:, 1], 0, cam.height - 1), np.clip(uv[:, 0], 0, cam.width - 1)]
            assert (inside > 0).mean() >= 0.85, cam.name


def test_bad_bvh_is_one_line_error(tmp_path, capsys):
    bad = tmp_path / "x.bvh"
    bad.write_text("HIERARCHY\nROOT Hips\n{\n")
    rc = main(["synth", "--bvh", str(bad), "--out", str(tmp_path / "o.mcap")])
    err = capsys.readouterr().err
    assert rc == 2 and "x.bvh" in err and "Traceback" not in err
    assert not (tmp_path / "o.mcap").exists()


def test_yaw_turns_heading_and_joints_only(tmp_path):
    """A motion turned about the vertical keeps every local angle; heading and joints turn."""
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    assert main(["synth", "--bvh", "07_01", "--out", str(a), "--cameras", "3", "--frames", "0:5"]) == 0
    assert main(["synth", "--bvh", "07_01", "--out", str(b), "--cameras", "3", "--frames", "0:5",
                 "--yaw", "150"]) == 0
    _, A = BagReader(str(a)).joint_states(names.GT_JOINT_STATES_TOPIC)
    _, B = BagReader(str(b)).joint_states(names.GT_JOINT_STATES_TOPIC)
    h = names.HEADING_INDEX
    d = np.degrees(np.angle(np.exp(1j * (B[:, h] - A[:, h]))))
    np.testing.assert_allclose(d, 150.0, atol=1e-9)
    others = [i for i in range(42) if i != h]
    np.testing.assert_allclose(B[:, others], A[:, others], atol=1e-12)
    ja = np.stack([f.gt_joints for f in BagReader(str(a)).frames()])
    jb = np.stack([f.gt_joints for f in BagReader(str(b)).frames()])
    # Same body shape: pairwise joint distances are unchanged by the turn.
    da = np.linalg.norm(ja[:, :, None] - ja[:, None], axis=-1)
    db = np.linalg.norm(jb[:, :, None] - jb[:, None], axis=-1)
    np.testing.assert_allclose(db, da, atol=1e-9)
