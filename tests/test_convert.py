"""voxpose_ros.convert: message <-> array converters, in process (no DDS).

Images round-trip (mono8, bgr8, rgb8 into BGR, padded rows); every defect is refused naming the
topic and the field; voxel grids round-trip with the bags' bit packing (the same bytes as
``voxpose_core.bag``); the joint builders carry the contract's names and frames; a message
serialized by rclpy decodes with the bag code (rosbags-compatible CDR).
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rclpy")

from voxpose_core import names  # noqa: E402
from voxpose_core.bag import voxel_grid_to_msg as bag_voxel_dict  # noqa: E402
from voxpose_core.grid import VoxelGrid  # noqa: E402
from voxpose_ros.convert import (ConversionError, array_to_image, image_to_array,  # noqa: E402
                                 joint_state_msg, msg_to_voxel_grid, pose_array_msg,
                                 pose_array_to_points, stamp_ns, to_time, voxel_grid_to_msg)

T = "/cameras/cam0/silhouette"
STAMP = 1_700_000_000_987_654_321


def test_stamps_round_trip():
    assert stamp_ns(to_time(STAMP)) == STAMP
    t = to_time(STAMP)
    assert (t.sec, t.nanosec) == (1_700_000_000, 987_654_321)


def test_mono8_round_trip_and_padded_rows():
    img = np.random.default_rng(0).integers(0, 256, (5, 7), dtype=np.uint8)
    msg = array_to_image(img, STAMP, "cam0_optical")
    assert (msg.encoding, msg.width, msg.height, msg.step) == ("mono8", 7, 5, 7)
    assert msg.header.frame_id == "cam0_optical" and stamp_ns(msg.header.stamp) == STAMP
    out = image_to_array(msg, T, width=7, height=5)
    assert np.array_equal(out, img) and out.flags.writeable
    padded = np.zeros((5, 8), np.uint8)
    padded[:, :7] = img
    msg.step, msg.data = 8, padded.tobytes()
    assert np.array_equal(image_to_array(msg, T), img)


def test_colour_images_come_out_bgr():
    bgr = np.random.default_rng(1).integers(0, 256, (4, 6, 3), dtype=np.uint8)
    for enc in ("bgr8", "rgb8"):
        msg = array_to_image(bgr, STAMP, "c", enc)
        assert msg.encoding == enc and msg.step == 18
        assert np.array_equal(image_to_array(msg, T, ("bgr8", "rgb8")), bgr)
    rgb = array_to_image(bgr, STAMP, "c", "rgb8")
    assert bytes(rgb.data)[:3] == bytes(bgr[0, 0, ::-1])


@pytest.mark.parametrize("change, field, text", [
    (lambda m: setattr(m, "encoding", "16UC1"), "encoding", "is '16UC1'; expected 'mono8'"),
    (lambda m: setattr(m, "width", 8), "width", "is 8 but the rig says 7"),
    (lambda m: setattr(m, "height", 4), "height", "is 4 but the rig says 5"),
    (lambda m: setattr(m, "step", 6), "step", "is 6, less than width * channels = 7"),
    (lambda m: setattr(m, "data", b"\0" * 34), "data", "has 34 bytes, expected step * height "
                                                       "= 7 * 5 = 35"),
])
def test_bad_images_name_topic_and_field(change, field, text):
    msg = array_to_image(np.zeros((5, 7), np.uint8), STAMP, "c")
    change(msg)
    with pytest.raises(ConversionError) as e:
        image_to_array(msg, T, ("mono8",), width=7, height=5)
    assert str(e.value).startswith(f"{T}: field '{field}' {text}")


def test_not_an_image_and_bad_arrays():
    from std_msgs.msg import String

    with pytest.raises(ConversionError, match=f"{T}: not an Image message"):
        image_to_array(String(data="x"), T)
    with pytest.raises(ConversionError, match="uint8"):
        array_to_image(np.zeros((2, 2), np.float32), 0, "c")
    with pytest.raises(ConversionError, match="does not fit"):
        array_to_image(np.zeros((2, 2), np.uint8), 0, "c", "bgr8")


def test_voxel_grid_round_trip_uses_the_bag_packing():
    occ = np.random.default_rng(2).random((5, 6, 7)) < 0.3
    grid = VoxelGrid((0.5, -1.0, 0.02), 0.029, occ)
    msg = voxel_grid_to_msg(grid, STAMP)
    ref = bag_voxel_dict(STAMP, grid)
    assert bytes(msg.occupancy) == ref["occupancy"] and msg.occupied_count == grid.count
    assert (msg.size_x, msg.size_y, msg.size_z) == (5, 6, 7)
    assert msg.header.frame_id == names.WORLD_FRAME and stamp_ns(msg.header.stamp) == STAMP
    back = msg_to_voxel_grid(msg, "/voxels")
    assert np.array_equal(back.occupancy, occ) and back.voxel_size == 0.029
    np.testing.assert_array_equal(back.origin, grid.origin)
    msg.occupied_count += 1
    with pytest.raises(ConversionError, match="/voxels: field 'occupied_count'"):
        msg_to_voxel_grid(msg, "/voxels")
    msg.occupied_count -= 1
    msg.occupancy = bytes(msg.occupancy)[:-1]
    with pytest.raises(ConversionError, match="/voxels: field 'occupancy'"):
        msg_to_voxel_grid(msg, "/voxels")


def test_rclpy_serialized_grid_and_image_decode_with_the_bag_code():
    """The live messages are the bags' messages: rclpy's CDR decodes with the bag decoder."""
    from rclpy.serialization import serialize_message

    from voxpose_core import msgdefs
    from voxpose_core.bag import decode_image, decode_voxel_grid

    from mcap_ros2._dynamic import generate_dynamic  # the decoder bag.py uses

    occ = np.zeros((3, 4, 5), bool)
    occ[1, 2, 3] = occ[2, 0, 0] = True
    grid = VoxelGrid((1, 2, 3), 0.05, occ)
    dec = generate_dynamic(msgdefs.VOXEL_GRID, msgdefs.full_definition(msgdefs.VOXEL_GRID))
    got = decode_voxel_grid(dec[msgdefs.VOXEL_GRID](serialize_message(
        voxel_grid_to_msg(grid, STAMP))), "x")
    assert np.array_equal(got.occupancy, occ)
    img = np.arange(12, dtype=np.uint8).reshape(3, 4)
    dec = generate_dynamic(msgdefs.IMAGE, msgdefs.full_definition(msgdefs.IMAGE))
    out = decode_image(dec[msgdefs.IMAGE](serialize_message(array_to_image(img, STAMP, "c"))),
                       "x")
    assert np.array_equal(out, img)


def test_joint_builders():
    js = joint_state_msg(np.linspace(-1, 1, 42), STAMP)
    assert list(js.name) == list(names.ANGLE_NAMES) and len(js.position) == 42
    assert stamp_ns(js.header.stamp) == STAMP
    with pytest.raises(ConversionError, match="41 angles for 42 joint names"):
        joint_state_msg(np.zeros(41), STAMP)
    pts = np.arange(42, dtype=float).reshape(14, 3)
    pa = pose_array_msg(pts, STAMP)
    assert pa.header.frame_id == "world" and len(pa.poses) == 14
    assert all(p.orientation.w == 1.0 for p in pa.poses)
    np.testing.assert_array_equal(pose_array_to_points(pa, "/joints", 14), pts)
    with pytest.raises(ConversionError, match="/joints: field 'poses' has 14 entries, "
                                              "expected 13"):
        pose_array_to_points(pa, "/joints", 13)
