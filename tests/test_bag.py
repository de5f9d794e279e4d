"""Bags: round trips through our reader and the independent `rosbags` reader, the ros2msg
definitions, validation errors, VoxelGrid packing and recovery of crashed bags."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from voxpose_core import msgdefs, names
from voxpose_core.bag import (BagReader, BagWriter, camera_info_msg, pack_occupancy,
                              stamp_to_time, unpack_occupancy, voxel_grid_to_msg)
from voxpose_core.camera import Camera, look_at
from voxpose_core.errors import BagError
from voxpose_core.grid import VoxelGrid

REPO = Path(__file__).resolve().parents[1]
SHARE = REPO / ".venv" / "share"
START_NS = 1_700_000_000_123_456_789
PERIOD_NS = 33_333_333
CAMS = ("cam0", "cam1", "cam2")
SIZES = {"cam0": (48, 64), "cam1": (40, 56), "cam2": (48, 64)}  # (H, W); cam1 differs
N_FRAMES = 4


def make_camera(i: int, name: str) -> Camera:
    h, w = SIZES[name]
    ang = 2 * np.pi * i / len(CAMS)
    R, t = look_at([3 * np.cos(ang), 3 * np.sin(ang), 1.5], [0, 0, 1])
    return Camera(name, w, h, K=[[60.0 + i, 0, w / 2], [0, 61.0 + i, h / 2], [0, 0, 1]],
                  D=[0.01 * i, -0.002, 0.0005, -0.0003, 0.0001 * i], R=R, t=t)


def rig_yaml(cameras) -> str:
    def flow(a):
        return "[" + ", ".join(repr(float(x)) for x in np.ravel(a)) + "]"

    lines = ["format: voxpose-rig/1", "world_frame: world", "cameras:"]
    for c in cameras:
        lines += [f"  - name: {c.name}", f"    width: {c.width}", f"    height: {c.height}",
                  f"    K: {flow(c.K)}", f"    D: {flow(c.D)}", f"    R: {flow(c.R)}",
                  f"    t: {flow(c.t)}"]
    return "\n".join(lines) + "\n"


def silhouette(name: str, f: int) -> np.ndarray:
    h, w = SIZES[name]
    v, u = np.mgrid[0:h, 0:w]
    return np.where((u + 2 * v + 7 * f + len(name) * CAMS.index(name)) % 5 < 2, 255,
                    0).astype(np.uint8)


def gt_angles(f: int) -> np.ndarray:
    return np.linspace(-3.0, 3.0, 42) + 0.01 * f


def gt_joints(f: int) -> np.ndarray:
    return np.arange(42, dtype=float).reshape(14, 3) * 0.1 + f


def grid_at(f: int) -> VoxelGrid:
    rng = np.random.default_rng(f)
    return VoxelGrid(origin=[-1.0, -0.5 + f, 0.025], voxel_size=0.05,
                     occupancy=rng.random((5, 6, 7)) < 0.3)


# shuffled on purpose: the reader must reorder by the message's names
PERM = np.random.default_rng(3).permutation(42)


def write_contract_bag(path, chunk_size=1 << 20, frames=N_FRAMES, rig=True):
    cams = [make_camera(i, n) for i, n in enumerate(CAMS)]
    with BagWriter(path, chunk_size=chunk_size) as bag:
        if rig:
            bag.add_rig(rig_yaml(cams))
        for f in range(frames):
            s = START_NS + f * PERIOD_NS
            for c in cams:
                bag.write_image(names.silhouette_topic(c.name), s, names.optical_frame(c.name),
                                silhouette(c.name, f))
                bag.write_camera_info(names.camera_info_topic(c.name), s, c)
            bag.write_joint_state(names.GT_JOINT_STATES_TOPIC, s,
                                  [names.ANGLE_NAMES[i] for i in PERM], gt_angles(f)[PERM])
            bag.write_pose_array(names.GT_JOINTS_TOPIC, s, gt_joints(f))
            bag.write_voxel_grid(names.VOXELS_TOPIC, s, grid_at(f))
    return cams


@pytest.fixture(scope="module")
def bag_path(tmp_path_factory):
    p = tmp_path_factory.mktemp("bag") / "contract.mcap"
    write_contract_bag(p)
    return p


# ---------------------------------------------------------------------- definitions
def test_voxelgrid_definition_is_the_interface_package_one():
    a = (REPO / "msgs_schema" / "msg" / "VoxelGrid.msg").read_bytes()
    b = msgdefs.msg_path(msgdefs.VOXEL_GRID).read_bytes()
    assert a == b


@pytest.mark.parametrize("type_name", [
    "sensor_msgs/msg/Image", "sensor_msgs/msg/CameraInfo", "sensor_msgs/msg/JointState",
    "sensor_msgs/msg/RegionOfInterest", "geometry_msgs/msg/PoseArray", "geometry_msgs/msg/Pose",
    "geometry_msgs/msg/Point", "geometry_msgs/msg/Quaternion", "std_msgs/msg/Header",
    "builtin_interfaces/msg/Time"])
def test_bundled_definitions_are_verbatim_upstream(type_name):
    pkg, _, name = type_name.split("/")
    upstream = SHARE / pkg / "msg" / f"{name}.msg"
    if not upstream.is_file():
        pytest.skip(f"{upstream} absent")
    assert msgdefs.msg_path(type_name).read_bytes() == upstream.read_bytes()


def test_full_definition_is_composed_as_rosbag2_does():
    text = msgdefs.full_definition(msgdefs.CAMERA_INFO)
    sep = "\n" + "=" * 80 + "\n"
    parts = text.split(sep)
    assert parts[0] == msgdefs.msg_text(msgdefs.CAMERA_INFO)
    # depth first, sorted, each once; names as written in the field types
    assert [p.split("\n", 1)[0] for p in parts[1:]] == [
        "MSG: sensor_msgs/RegionOfInterest", "MSG: std_msgs/Header",
        "MSG: builtin_interfaces/Time"]
    assert parts[2].split("\n", 1)[1] == msgdefs.msg_text("std_msgs/msg/Header")
    pose_array = msgdefs.full_definition(msgdefs.POSE_ARRAY)
    assert [ln for ln in pose_array.splitlines() if ln.startswith("MSG: ")] == [
        "MSG: geometry_msgs/Pose", "MSG: geometry_msgs/Point", "MSG: geometry_msgs/Quaternion",
        "MSG: std_msgs/Header", "MSG: builtin_interfaces/Time"]
    voxels = msgdefs.full_definition(msgdefs.VOXEL_GRID)
    assert [ln for ln in voxels.splitlines() if ln.startswith("MSG: ")] == [
        "MSG: geometry_msgs/Point", "MSG: std_msgs/Header", "MSG: builtin_interfaces/Time"]


@pytest.mark.parametrize("type_name", msgdefs.TOP_LEVEL_TYPES)
def test_rosbags_parses_our_definitions(type_name):
    from rosbags.typesys import get_types_from_msg

    types = get_types_from_msg(msgdefs.full_definition(type_name), type_name)
    assert type_name in types


@pytest.mark.parametrize("type_name", msgdefs.TOP_LEVEL_TYPES)
def test_type_hashes(type_name):
    """The recorded RIHS01 hashes are those of our texts (rosbags computes them) and, when the
    interface package is installed and current, those rosidl generated."""
    import json

    from rosbags.typesys import Stores, get_typestore, get_types_from_msg

    ts = get_typestore(Stores.EMPTY)
    ts.register(get_types_from_msg(msgdefs.full_definition(type_name), type_name))
    assert ts.hash_rihs01(type_name) == msgdefs.TYPE_HASHES[type_name]
    pkg, _, name = type_name.split("/")
    generated = SHARE / pkg / "msg" / f"{name}.json"
    source = SHARE / pkg / "msg" / f"{name}.msg"
    if not generated.is_file() or source.read_bytes() != msgdefs.msg_path(type_name).read_bytes():
        pytest.skip(f"{generated} absent or stale")
    hashes = {h["type_name"]: h["hash_string"]
              for h in json.loads(generated.read_text())["type_hashes"]}
    assert hashes[type_name] == msgdefs.TYPE_HASHES[type_name]


def test_unknown_bundled_type_is_refused():
    with pytest.raises(BagError, match="nav_msgs/msg/Odometry"):
        msgdefs.full_definition("nav_msgs/msg/Odometry")


# ---------------------------------------------------------------------- our reader
def test_reader_round_trip(bag_path):
    r = BagReader(bag_path)
    assert r.topics() == {
        **{names.silhouette_topic(c): msgdefs.IMAGE for c in CAMS},
        **{names.camera_info_topic(c): msgdefs.CAMERA_INFO for c in CAMS},
        names.GT_JOINT_STATES_TOPIC: msgdefs.JOINT_STATE,
        names.GT_JOINTS_TOPIC: msgdefs.POSE_ARRAY,
        names.VOXELS_TOPIC: msgdefs.VOXEL_GRID,
    }
    assert r.cameras() == list(CAMS)
    assert r.rig_yaml() == rig_yaml([make_camera(i, n) for i, n in enumerate(CAMS)])
    frames = list(r.frames())
    assert [fr.stamp_ns for fr in frames] == [START_NS + f * PERIOD_NS for f in range(N_FRAMES)]
    for f, fr in enumerate(frames):
        assert sorted(fr.silhouettes) == list(CAMS)
        for c in CAMS:
            sil = fr.silhouettes[c]
            assert sil.dtype == np.uint8 and sil.shape == SIZES[c]
            np.testing.assert_array_equal(sil, silhouette(c, f))
        np.testing.assert_array_equal(fr.gt_angles, gt_angles(f))  # reordered by name
        np.testing.assert_array_equal(fr.gt_joints, gt_joints(f))
    stamps, angles = r.joint_states(names.GT_JOINT_STATES_TOPIC)
    assert stamps.dtype == np.int64 and angles.shape == (N_FRAMES, 42)
    np.testing.assert_array_equal(angles, np.stack([gt_angles(f) for f in range(N_FRAMES)]))
    np.testing.assert_array_equal(stamps, [fr.stamp_ns for fr in frames])
    grids = list(r.voxel_grids())
    assert [s for s, _ in grids] == list(stamps)
    for f, (_, g) in enumerate(grids):
        ref = grid_at(f)
        np.testing.assert_array_equal(g.occupancy, ref.occupancy)
        np.testing.assert_array_equal(g.origin, ref.origin)
        assert g.voxel_size == ref.voxel_size
    js, pos = r.joint_positions(names.GT_JOINTS_TOPIC)
    np.testing.assert_array_equal(pos[2], gt_joints(2))


def test_camera_info_fields(bag_path):
    cam = make_camera(1, "cam1")
    msgs = list(BagReader(bag_path).messages([names.camera_info_topic("cam1")]))
    assert len(msgs) == N_FRAMES
    topic, stamp, m = msgs[0]
    assert stamp == START_NS
    assert m.header.frame_id == "cam1_optical"
    assert (m.width, m.height) == (cam.width, cam.height)
    assert m.distortion_model == "plumb_bob"
    np.testing.assert_array_equal(m.d, cam.D)
    np.testing.assert_array_equal(np.reshape(m.k, (3, 3)), cam.K)
    np.testing.assert_array_equal(np.reshape(m.r, (3, 3)), np.eye(3))
    np.testing.assert_array_equal(np.reshape(m.p, (3, 4)), np.hstack([cam.K, np.zeros((3, 1))]))


def test_rig_is_parsed_lazily(bag_path):
    rig_mod = pytest.importorskip("voxpose_core.rig")
    if not hasattr(rig_mod, "rig_from_yaml_text"):
        pytest.skip("voxpose_core.rig has no rig_from_yaml_text yet")
    rig = BagReader(bag_path).rig()
    cams = [make_camera(i, n) for i, n in enumerate(CAMS)]
    for c in cams:
        np.testing.assert_allclose(rig[c.name].K, c.K)
        np.testing.assert_allclose(rig[c.name].R, c.R)


# ---------------------------------------------------------------------- rosbags, independently
def test_rosbags_reads_our_bag(bag_path):
    from rosbags.highlevel import AnyReader

    seen = {}
    with AnyReader([bag_path]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        assert types == BagReader(bag_path).topics()
        for conn in reader.connections:
            assert conn.msgdef.data == msgdefs.full_definition(conn.msgtype)
            (qos,) = conn.ext.offered_qos_profiles
            assert (qos.history.name, qos.depth, qos.reliability.name, qos.durability.name) == (
                "KEEP_LAST", 10, "RELIABLE", "VOLATILE")
        for conn, log_time, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            assert stamp == log_time  # log time = header stamp
            f = (stamp - START_NS) // PERIOD_NS
            seen[conn.topic] = seen.get(conn.topic, 0) + 1
            if conn.msgtype == msgdefs.IMAGE:
                cam = conn.topic.split("/")[2]
                assert msg.encoding == "mono8" and msg.header.frame_id == f"{cam}_optical"
                assert (msg.height, msg.width, msg.step) == (*SIZES[cam], SIZES[cam][1])
                np.testing.assert_array_equal(np.asarray(msg.data).reshape(SIZES[cam]),
                                              silhouette(cam, f))
            elif conn.msgtype == msgdefs.JOINT_STATE:
                assert list(msg.name) == [names.ANGLE_NAMES[i] for i in PERM]
                np.testing.assert_array_equal(msg.position, gt_angles(f)[PERM])
            elif conn.msgtype == msgdefs.POSE_ARRAY:
                assert msg.header.frame_id == "world"
                p = np.array([(q.position.x, q.position.y, q.position.z) for q in msg.poses])
                np.testing.assert_array_equal(p, gt_joints(f))
                assert all(q.orientation.w == 1.0 for q in msg.poses)
            elif conn.msgtype == msgdefs.VOXEL_GRID:
                g = grid_at(f)
                assert (msg.size_x, msg.size_y, msg.size_z) == g.shape
                assert msg.occupied_count == g.count and msg.voxel_size == g.voxel_size
                assert (msg.origin.x, msg.origin.y, msg.origin.z) == tuple(g.origin)
                bits = np.unpackbits(np.asarray(msg.occupancy, dtype=np.uint8),
                                     count=g.occupancy.size)
                np.testing.assert_array_equal(bits.reshape(g.shape), g.occupancy)
            elif conn.msgtype == msgdefs.CAMERA_INFO:
                assert msg.distortion_model == "plumb_bob" and len(msg.d) == 5
    assert set(seen.values()) == {N_FRAMES} and len(seen) == 9


def test_our_cdr_is_byte_identical_to_rosbags_serializer(bag_path):
    """Every message in the bag re-serialized by rosbags (an independent CDR implementation,
    zero padding) gives the very same bytes: alignment and padding are right."""
    from rosbags.highlevel import AnyReader

    n = 0
    with AnyReader([bag_path]) as reader:
        for conn, _, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            again = reader.typestore.serialize_cdr(msg, conn.msgtype)
            assert bytes(again) == bytes(raw), conn.topic
            n += 1
    assert n == 9 * N_FRAMES


def test_messages_stamp_is_the_header_stamp(tmp_path):
    p = tmp_path / "late.mcap"
    with BagWriter(p) as bag:
        bag.add_rig("format: voxpose-rig/1\n")
        bag.write_joint_state("/js", 5_000, ["a"], [1.0], log_time_ns=9_000)
        bag.write("/plain", "builtin_interfaces/msg/Time", stamp_to_time(42), 7_000)
    out = list(BagReader(p).messages())
    assert [(t, s) for t, s, _ in out] == [("/plain", 7_000), ("/js", 5_000)]


# ---------------------------------------------------------------------- frames grouping
def test_frames_group_interleaved_stamps(tmp_path):
    """Frames are grouped by header stamp even when cameras' messages interleave."""
    p = tmp_path / "interleaved.mcap"
    img = {f: np.full((4, 6), f, np.uint8) for f in range(3)}
    order = [(0, "a"), (1, "a"), (0, "b"), (2, "a"), (1, "b"), (2, "b")]
    with BagWriter(p) as bag:
        bag.add_rig("format: voxpose-rig/1\n")
        for log, (f, cam) in enumerate(order):
            bag.write_image(names.silhouette_topic(cam), 100 + f, f"{cam}_optical", img[f],
                            log_time_ns=1_000 + log)
    frames = list(BagReader(p).frames())
    assert [fr.stamp_ns for fr in frames] == [100, 101, 102]
    for f, fr in enumerate(frames):
        assert sorted(fr.silhouettes) == ["a", "b"] and fr.gt_angles is None
        assert all((s == f).all() for s in fr.silhouettes.values())


# ---------------------------------------------------------------------- errors
def test_missing_file(tmp_path):
    p = tmp_path / "nope.mcap"
    with pytest.raises(BagError, match=r"nope\.mcap.*no such file"):
        BagReader(p)


def test_not_an_mcap(tmp_path):
    p = tmp_path / "text.mcap"
    p.write_text("hello, I am not a bag\n")
    with pytest.raises(BagError, match=r"text\.mcap.*not an MCAP"):
        BagReader(p)


def test_truncated_copy(bag_path, tmp_path):
    data = bag_path.read_bytes()
    for cut in (len(data) - 7, len(data) // 2, 20):
        p = tmp_path / f"cut{cut}.mcap"
        p.write_bytes(data[:cut])
        with pytest.raises(BagError, match=rf"cut{cut}\.mcap.*truncated"):
            BagReader(p)


def test_missing_rig_attachment(tmp_path):
    p = tmp_path / "norig.mcap"
    write_contract_bag(p, frames=1, rig=False)
    with pytest.raises(BagError, match=r"norig\.mcap.*rig\.yaml"):
        BagReader(p)
    assert BagReader(p, require_rig=False).cameras() == list(CAMS)


def test_unknown_schema(tmp_path):
    from mcap.writer import Writer

    p = tmp_path / "json.mcap"
    with open(p, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="test")
        w.add_attachment(0, 0, "rig.yaml", "application/yaml", b"format: voxpose-rig/1\n")
        sid = w.register_schema("my/msg/Thing", "jsonschema", b"{}")
        cid = w.register_channel("/thing", "json", sid)
        w.add_message(cid, 1, b"{}", 1)
        w.finish()
    with pytest.raises(BagError, match=r"json\.mcap.*/thing.*(encoding|schema)"):
        BagReader(p)

    p2 = tmp_path / "garbage.mcap"
    with open(p2, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="test")
        w.add_attachment(0, 0, "rig.yaml", "application/yaml", b"format: voxpose-rig/1\n")
        sid = w.register_schema("my/msg/Thing", "ros2msg", b"nosuch_pkg/Missing field\n")
        cid = w.register_channel("/thing", "cdr", sid)
        w.add_message(cid, 1, b"\x00\x01\x00\x00", 1)
        w.finish()
    with pytest.raises(BagError, match=r"garbage\.mcap.*/thing.*unknown schema"):
        BagReader(p2)


def test_wrong_profile(tmp_path):
    from mcap.writer import Writer

    p = tmp_path / "ros1.mcap"
    with open(p, "wb") as f:
        w = Writer(f)
        w.start(profile="ros1", library="test")
        w.add_attachment(0, 0, "rig.yaml", "application/yaml", b"x: 1\n")
        w.finish()
    with pytest.raises(BagError, match=r"ros1\.mcap.*profile"):
        BagReader(p)


def _image_msg(encoding="mono8", h=4, w=6, step=6, nbytes=None):
    return {"header": {"stamp": stamp_to_time(1), "frame_id": "cam0_optical"},
            "height": h, "width": w, "encoding": encoding, "is_bigendian": 0, "step": step,
            "data": bytes(step * h if nbytes is None else nbytes)}


@pytest.mark.parametrize("kw, field", [
    ({"encoding": "rgb8", "step": 18}, "encoding"),
    ({"nbytes": 23}, "data"),
    ({"step": 5}, "step"),
])
def test_bad_image_is_refused_naming_topic_and_field(tmp_path, kw, field):
    p = tmp_path / "badimg.mcap"
    with BagWriter(p) as bag:
        bag.add_rig("format: voxpose-rig/1\n")
        bag.write(names.silhouette_topic("cam0"), msgdefs.IMAGE, _image_msg(**kw), 1)
    with pytest.raises(BagError, match=rf"badimg\.mcap.*/cameras/cam0/silhouette.*'{field}'"):
        list(BagReader(p).frames())


def test_padded_rows_are_cropped(tmp_path):
    p = tmp_path / "step.mcap"
    img = np.arange(24, dtype=np.uint8).reshape(4, 6)
    padded = np.zeros((4, 8), np.uint8)
    padded[:, :6] = img
    msg = _image_msg(step=8)
    msg["data"] = padded.tobytes()
    with BagWriter(p) as bag:
        bag.add_rig("format: voxpose-rig/1\n")
        bag.write(names.silhouette_topic("cam0"), msgdefs.IMAGE, msg, 1)
    (fr,) = BagReader(p).frames()
    np.testing.assert_array_equal(fr.silhouettes["cam0"], img)


def test_writer_refuses_bad_input(tmp_path):
    with BagWriter(tmp_path / "w.mcap") as bag:
        with pytest.raises(BagError, match="/s.*uint8"):
            bag.write_image("/s", 1, "c_optical", np.zeros((4, 4), np.float32))
        with pytest.raises(BagError, match="/js.*2 joint names but 3"):
            bag.write_joint_state("/js", 1, ["a", "b"], [1, 2, 3])
        with pytest.raises(BagError, match=r"/p.*\(N, 3\)"):
            bag.write_pose_array("/p", 1, np.zeros((4, 2)))
        bag.write_joint_state("/js", 1, ["a"], [1.0])
        with pytest.raises(BagError, match="/js already carries sensor_msgs/msg/JointState"):
            bag.write_pose_array("/js", 1, np.zeros((1, 3)))


def test_joint_state_missing_names(tmp_path):
    p = tmp_path / "fewnames.mcap"
    with BagWriter(p) as bag:
        bag.add_rig("format: voxpose-rig/1\n")
        bag.write_joint_state(names.JOINT_STATES_TOPIC, 1, names.ANGLE_NAMES[:40],
                              np.zeros(40))
    with pytest.raises(BagError, match=r"fewnames\.mcap.*/joint_states.*'name'.*right_ankle_y"):
        BagReader(p).joint_states()


# ---------------------------------------------------------------------- VoxelGrid packing
def test_packing_bit_order():
    occ = np.zeros((2, 2, 3), bool)
    occ[0, 0, 0] = True   # bit 0 -> MSB of byte 0
    occ[1, 1, 2] = True   # bit 11 (last) -> byte 1, fourth bit from the top
    occ[0, 1, 0] = True   # bit 3 (x slowest, z fastest)
    assert pack_occupancy(occ) == bytes([0b10010000, 0b00010000])
    np.testing.assert_array_equal(unpack_occupancy(pack_occupancy(occ), occ.shape), occ)


def test_unpack_refuses_wrong_length():
    with pytest.raises(BagError, match="3 bytes, expected 2"):
        unpack_occupancy(b"\0\0\0", (2, 2, 3))


@settings(max_examples=60, deadline=None)
@given(hnp.arrays(bool, hnp.array_shapes(min_dims=3, max_dims=3, min_side=1, max_side=11)),
       st.floats(0.001, 1.0), hnp.arrays(float, 3, elements=st.floats(-10, 10)))
def test_voxel_grid_packing_round_trips(occ, size, origin):
    g = VoxelGrid(origin=origin, voxel_size=size, occupancy=occ)
    m = voxel_grid_to_msg(7, g)
    assert len(m["occupancy"]) == -(-occ.size // 8)
    assert m["occupied_count"] == int(occ.sum())
    np.testing.assert_array_equal(unpack_occupancy(m["occupancy"], occ.shape), occ)


def test_voxel_grid_round_trips_through_a_bag(tmp_path):
    rng = np.random.default_rng(0)
    grids = [VoxelGrid(rng.normal(size=3), 0.01 + rng.random(), rng.random(s) < 0.5)
             for s in [(1, 1, 1), (3, 1, 9), (17, 5, 2), (8, 8, 8)]]
    p = tmp_path / "grids.mcap"
    with BagWriter(p) as bag:
        bag.add_rig("format: voxpose-rig/1\n")
        for i, g in enumerate(grids):
            bag.write_voxel_grid(names.VOXELS_TOPIC, 10 + i, g)
    back = list(BagReader(p).voxel_grids())
    assert [s for s, _ in back] == [10, 11, 12, 13]
    for g, (_, h) in zip(grids, back):
        assert h.shape == g.shape and h.voxel_size == g.voxel_size
        np.testing.assert_array_equal(h.occupancy, g.occupancy)
        np.testing.assert_array_equal(h.origin, g.origin)


# ---------------------------------------------------------------------- crash safety
def _chunk_ends(path):
    """End offsets (chunk plus its message indexes) of every chunk of a finished bag."""
    from mcap.reader import SeekingReader

    with open(path, "rb") as f:
        summary = SeekingReader(f).get_summary()
    return [(ci.chunk_start_offset + ci.chunk_length + ci.message_index_length,
             ci.message_end_time) for ci in sorted(summary.chunk_indexes,
                                                   key=lambda c: c.chunk_start_offset)]


def test_bag_cut_after_a_chunk_reads_up_to_it(tmp_path):
    full = tmp_path / "full.mcap"
    write_contract_bag(full, chunk_size=20_000, frames=6)
    ends = _chunk_ends(full)
    assert len(ends) >= 4
    data = full.read_bytes()
    n_all = sum(1 for _ in BagReader(full).messages())
    cases = [(end, t, extra) for end, t in (ends[len(ends) // 2], ends[-1]) for extra in (0, 100)]
    for end, last_time, extra in cases:  # right after a chunk, or with a partial next record
        cut = tmp_path / f"cut{end}_{extra}.mcap"
        cut.write_bytes(data[:end + extra])
        with pytest.raises(BagError, match="truncated"):
            BagReader(cut)
        r = BagReader(cut, recover=True)
        assert r.truncated and r.cameras() == list(CAMS)
        got = list(r.messages())
        assert got and max(s for _, s, _ in got) == last_time
        if end == ends[-1][0]:
            assert len(got) == n_all  # cut after the last chunk: nothing lost
        frames = list(r.frames())
        complete = [fr for fr in frames if len(fr.silhouettes) == len(CAMS)]
        assert len(complete) >= 1
        for fr in complete:
            f = (fr.stamp_ns - START_NS) // PERIOD_NS
            np.testing.assert_array_equal(fr.silhouettes["cam1"], silhouette("cam1", f))


def test_unfinished_writer_leaves_readable_chunks(tmp_path):
    """What a crashed writer leaves (the file while still open) reads up to its last chunk."""
    p = tmp_path / "live.mcap"
    bag = BagWriter(p, chunk_size=20_000)
    bag.add_rig("format: voxpose-rig/1\n")
    for f in range(12):
        bag.write_image(names.silhouette_topic("cam0"), START_NS + f, "cam0_optical",
                        silhouette("cam0", f))
    snapshot = tmp_path / "crashed.mcap"
    shutil.copyfile(p, snapshot)
    bag.close()
    r = BagReader(snapshot, recover=True)
    frames = list(r.frames())
    assert 1 <= len(frames) < 12
    assert [fr.stamp_ns for fr in frames] == [START_NS + f for f in range(len(frames))]
    assert r.rig_yaml() == "format: voxpose-rig/1\n"
    assert len(list(BagReader(p).frames())) == 12


def test_camera_info_msg_of_camera():
    cam = make_camera(2, "cam2")
    m = camera_info_msg(5, cam)
    assert m["header"]["frame_id"] == "cam2_optical" and len(m["p"]) == 12
    assert m["header"]["stamp"] == {"sec": 0, "nanosec": 5}
    assert stamp_to_time(-1) == {"sec": -1, "nanosec": 999_999_999}


def test_undefined_types():
    for t in msgdefs.TOP_LEVEL_TYPES:
        assert msgdefs.undefined_types(msgdefs.full_definition(t), t) == []
    text = msgdefs.full_definition(msgdefs.IMAGE)
    cut = text.split("\n" + "=" * 80 + "\nMSG: builtin_interfaces/Time")[0]
    assert msgdefs.undefined_types(cut, msgdefs.IMAGE) == ["builtin_interfaces/Time"]


def test_damaged_chunk_is_an_error(tmp_path):
    full = tmp_path / "ok.mcap"
    write_contract_bag(full, chunk_size=20_000, frames=2)
    from mcap.reader import SeekingReader

    with open(full, "rb") as f:
        ci = min(SeekingReader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    data = bytearray(full.read_bytes())
    data[ci.chunk_start_offset + ci.chunk_length // 2] ^= 0xFF  # inside the compressed data
    bad = tmp_path / "flipped.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(BagError, match=r"flipped\.mcap"):
        list(BagReader(bad).messages())


def test_generic_write_takes_numpy_fields(tmp_path):
    p = tmp_path / "generic.mcap"
    cam = make_camera(0, "cam0")
    msg = camera_info_msg(3, cam)
    msg["k"] = cam.K.ravel()  # an ndarray instead of a list
    msg["binning_x"] = np.uint32(2)
    with BagWriter(p) as bag:
        bag.add_rig("format: voxpose-rig/1\n")
        bag.write("/info", msgdefs.CAMERA_INFO, msg, 3)
        bag.write(names.silhouette_topic("c"), msgdefs.IMAGE,
                  {**_image_msg(), "data": np.arange(24, dtype=np.uint8)}, 3)
    out = {t: m for t, _, m in BagReader(p).messages()}
    np.testing.assert_array_equal(out["/info"].k, cam.K.ravel())
    assert out["/info"].binning_x == 2
    (fr,) = BagReader(p).frames()
    np.testing.assert_array_equal(fr.silhouettes["c"].ravel(), np.arange(24))


def _typesupport_check(bag_path, classes) -> int:
    """Decode every message of the given types with rclpy and compare with our decoding."""
    ser = pytest.importorskip("rclpy.serialization")
    r = BagReader(bag_path)
    types = r.topics()
    n = 0
    for ch, rec in r._raw():
        cls = classes.get(types[ch.topic])
        if cls is None:
            continue
        ours = r._decode(ch, rec)
        theirs = ser.deserialize_message(rec.data, cls)
        assert theirs.header.stamp.sec == ours.header.stamp.sec
        assert theirs.header.stamp.nanosec == ours.header.stamp.nanosec
        assert theirs.header.frame_id == ours.header.frame_id
        kind = types[ch.topic]
        if kind == msgdefs.IMAGE:
            assert bytes(theirs.data) == ours.data and theirs.encoding == "mono8"
            assert (theirs.height, theirs.width, theirs.step) == (ours.height, ours.width,
                                                                  ours.step)
        elif kind == msgdefs.CAMERA_INFO:
            assert list(theirs.p) == list(ours.p) and list(theirs.d) == list(ours.d)
            assert list(theirs.k) == list(ours.k) and theirs.distortion_model == "plumb_bob"
        elif kind == msgdefs.JOINT_STATE:
            assert list(theirs.name) == list(ours.name)
            assert list(theirs.position) == list(ours.position)
        elif kind == msgdefs.POSE_ARRAY:
            assert [(p.position.x, p.position.z, p.orientation.w) for p in theirs.poses] == [
                (p.position.x, p.position.z, p.orientation.w) for p in ours.poses]
        else:
            assert bytes(theirs.occupancy) == ours.occupancy
            assert theirs.voxel_size == ours.voxel_size and theirs.origin.y == ours.origin.y
            assert (theirs.size_x, theirs.size_y, theirs.size_z, theirs.occupied_count) == (
                ours.size_x, ours.size_y, ours.size_z, ours.occupied_count)
        n += 1
    return n


def test_ros2_typesupport_decodes_our_messages(bag_path):
    """The ROS 2 C typesupport (rclpy) decodes our standard messages to the same values."""
    pytest.importorskip("rclpy")
    from geometry_msgs.msg import PoseArray
    from sensor_msgs.msg import CameraInfo, Image, JointState

    classes = {msgdefs.IMAGE: Image, msgdefs.CAMERA_INFO: CameraInfo,
               msgdefs.JOINT_STATE: JointState, msgdefs.POSE_ARRAY: PoseArray}
    assert _typesupport_check(bag_path, classes) == 8 * N_FRAMES


def test_ros2_typesupport_decodes_our_voxel_grids(bag_path):
    """The same for VoxelGrid, when the built voxpose_msgs matches msgs_schema/."""
    pytest.importorskip("rclpy")
    installed = SHARE / "voxpose_msgs" / "msg" / "VoxelGrid.msg"
    if not installed.is_file() or installed.read_bytes() != msgdefs.msg_path(
            msgdefs.VOXEL_GRID).read_bytes():
        pytest.skip(f"{installed} is absent or stale (differs from msgs_schema/): "
                    f"scripts/build_msgs.sh rebuilds it")
    from voxpose_msgs.msg import VoxelGrid as VoxelGridMsg

    assert _typesupport_check(bag_path, {msgdefs.VOXEL_GRID: VoxelGridMsg}) == N_FRAMES


def test_finished_bag_without_summary_reads_in_order(tmp_path):
    from mcap.writer import IndexType, Writer
    from mcap_ros2._dynamic import serialize_dynamic

    from voxpose_core.bag import OFFERED_QOS_PROFILES

    p = tmp_path / "unindexed.mcap"
    full = msgdefs.full_definition(msgdefs.JOINT_STATE)
    enc = serialize_dynamic(msgdefs.JOINT_STATE, full)[msgdefs.JOINT_STATE]
    with open(p, "wb") as f:
        w = Writer(f, index_types=IndexType.NONE, repeat_channels=False, repeat_schemas=False,
                   use_statistics=False, use_summary_offsets=False)
        w.start(profile="ros2", library="test")
        w.add_attachment(0, 0, "rig.yaml", "application/yaml", b"format: voxpose-rig/1\n")
        sid = w.register_schema(msgdefs.JOINT_STATE, "ros2msg", full.encode())
        cid = w.register_channel(names.JOINT_STATES_TOPIC, "cdr", sid,
                                 {"offered_qos_profiles": OFFERED_QOS_PROFILES})
        for f_ in range(3):
            msg = {"header": {"stamp": stamp_to_time(10 + f_), "frame_id": ""},
                   "name": list(names.ANGLE_NAMES), "position": gt_angles(f_).tolist(),
                   "velocity": [], "effort": []}
            w.add_message(cid, 10 + f_, enc(msg), 10 + f_)
        w.finish()
    r = BagReader(p)
    assert r._linear and not r.truncated
    stamps, angles = r.joint_states()
    assert list(stamps) == [10, 11, 12]
    np.testing.assert_array_equal(angles[2], gt_angles(2))
