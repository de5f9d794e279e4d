"""Property-based tests (hypothesis) of the message -> array converters and the file readers:
whatever the input (arbitrary field values, arbitrary bytes, mutations of a valid file), the
result is a valid value or one of the project's own errors (``voxpose_core.errors``), never
another exception.

Deterministic: every test is ``derandomize=True`` (the examples follow from the test, not from a
seed or a database), with modest example counts (the file runs in about ten seconds).
"""

from __future__ import annotations

import io
import zipfile
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from voxpose_core import names
from voxpose_core.bag import BagReader, BagWriter
from voxpose_core.bvh import parse_bvh
from voxpose_core.errors import BagError, BVHError, ModelError, RigError
from voxpose_core.rig import Rig, circular_rig, rig_from_yaml_text, rig_to_yaml_text

FUZZ = settings(derandomize=True, deadline=None, max_examples=60, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
FEW = settings(FUZZ, max_examples=25)

RIG = circular_rig(2, width=32, height=24)
RIG_TEXT = rig_to_yaml_text(RIG)


def mutations(data: bytes):
    """Strategy: ``data`` cut, with bytes overwritten, inserted or removed."""
    n = len(data)
    edit = st.tuples(st.integers(0, max(n - 1, 0)), st.binary(min_size=0, max_size=8),
                     st.integers(0, 8))

    @st.composite
    def mutate(draw):
        b = bytearray(data)
        for pos, new, drop in draw(st.lists(edit, min_size=1, max_size=4)):
            pos = min(pos, len(b))
            b[pos:pos + drop] = new
        if draw(st.booleans()):
            b = b[:draw(st.integers(0, len(b)))]
        return bytes(b)

    return mutate()


# ---------------------------------------------------------------------- converters
rclpy = pytest.importorskip("rclpy")
from voxpose_ros import convert  # noqa: E402

anything = st.one_of(st.none(), st.booleans(), st.integers(-2**70, 2**70), st.floats(),
                     st.text(max_size=8), st.binary(max_size=16))
size = st.one_of(st.integers(-3, 40), st.sampled_from([2**32 - 1, 2**31, -2**31]))


@FUZZ
@given(enc=st.one_of(st.sampled_from(["mono8", "bgr8", "rgb8", "16UC1", ""]), st.text(max_size=6)),
       h=size, w=size, step=size, data=st.binary(max_size=200), want=st.booleans())
def test_image_to_array_gives_the_image_or_a_conversion_error(enc, h, w, step, data, want):
    msg = SimpleNamespace(encoding=enc, height=h, width=w, step=step, data=data)
    kw = {"width": 4, "height": 3} if want else {}
    try:
        img = convert.image_to_array(msg, "/t", ("mono8", "bgr8", "rgb8"), **kw)
    except convert.ConversionError as e:
        assert str(e).startswith("/t: ")
        return
    ch = convert.CHANNELS[enc]
    assert img.dtype == np.uint8 and img.shape == ((h, w) if ch == 1 else (h, w, 3))
    assert len(data) == step * h and step >= w * ch and h > 0 and w > 0
    if want:
        assert (w, h) == (4, 3)


@FUZZ
@given(fields=st.fixed_dictionaries({}, optional={
    k: anything for k in ("encoding", "height", "width", "step", "data")}))
def test_image_to_array_of_a_malformed_object(fields):
    with pytest.raises(convert.ConversionError):
        convert.image_to_array(SimpleNamespace(**fields), "/t")


@FUZZ
@given(sx=size, sy=size, sz=size, occupancy=st.binary(max_size=64),
       count=st.integers(-2, 600), voxel=st.floats(allow_subnormal=True),
       origin=st.tuples(st.floats(), st.floats(), st.floats()))
def test_msg_to_voxel_grid_gives_a_grid_or_a_conversion_error(sx, sy, sz, occupancy, count,
                                                              voxel, origin):
    msg = SimpleNamespace(size_x=sx, size_y=sy, size_z=sz, occupancy=occupancy,
                          occupied_count=count, voxel_size=voxel,
                          origin=SimpleNamespace(x=origin[0], y=origin[1], z=origin[2]))
    try:
        g = convert.msg_to_voxel_grid(msg, "/voxels")
    except convert.ConversionError as e:
        assert str(e).startswith("/voxels: ")
        return
    assert g.shape == (sx, sy, sz) and g.count == count
    lo, hi = convert.VOXEL_SIZE_RANGE
    assert lo <= g.voxel_size <= hi and np.all(np.isfinite(g.origin))


def _cdr(type_name, fields):
    from mcap_ros2._dynamic import serialize_dynamic

    from voxpose_core import msgdefs

    return serialize_dynamic(type_name, msgdefs.full_definition(type_name))[type_name](fields)


GOOD_IMAGE = _cdr("sensor_msgs/msg/Image", {
    "header": {"stamp": {"sec": 1, "nanosec": 2}, "frame_id": "cam0_optical"}, "height": 3,
    "width": 4, "encoding": "mono8", "is_bigendian": 0, "step": 4, "data": bytes(range(12))})


@FUZZ
@given(data=st.one_of(st.binary(max_size=120), mutations(GOOD_IMAGE)),
       type_name=st.sampled_from(["sensor_msgs/msg/Image", "sensor_msgs/msg/CameraInfo",
                                  "voxpose_msgs/msg/VoxelGrid", "geometry_msgs/msg/PoseArray"]))
def test_wire_bytes_decode_or_give_a_conversion_error(data, type_name):
    # what a raw subscription hands the nodes: garbage is a ConversionError, never a crash
    try:
        msg = convert.deserialize(data, type_name, "/t")
    except convert.ConversionError as e:
        assert str(e).startswith(f"/t: {len(data)} bytes that are not a valid CDR {type_name}")
        return
    if type_name == "sensor_msgs/msg/Image":
        try:
            img = convert.image_to_array(msg, "/t")
        except convert.ConversionError:
            return
        assert img.shape == (msg.height, msg.width)


def test_the_unmutated_image_decodes():
    msg = convert.deserialize(GOOD_IMAGE, "sensor_msgs/msg/Image", "/t")
    assert convert.stamp_ns(msg.header.stamp) == 1_000_000_002
    assert np.array_equal(convert.image_to_array(msg, "/t", width=4, height=3),
                          np.arange(12, dtype=np.uint8).reshape(3, 4))


@FUZZ
@given(w=size, h=size, k=st.lists(st.floats(), max_size=10), d=st.lists(st.floats(), max_size=8))
def test_check_camera_info_passes_only_the_rig_camera(w, h, k, d):
    cam = RIG["cam0"]
    msg = SimpleNamespace(width=w, height=h, k=k, d=d)
    try:
        convert.check_camera_info(msg, "/ci", cam)
    except convert.ConversionError as e:
        assert str(e).startswith("/ci: ")
        return
    assert (w, h) == (cam.width, cam.height)
    np.testing.assert_allclose(k, cam.K.ravel(), atol=1e-3)


@FUZZ
@given(points=st.lists(st.tuples(st.floats(), st.floats(), st.floats()), max_size=16),
       expected=st.one_of(st.none(), st.integers(0, 16)))
def test_pose_array_to_points(points, expected):
    poses = [SimpleNamespace(position=SimpleNamespace(x=x, y=y, z=z)) for x, y, z in points]
    try:
        pts = convert.pose_array_to_points(SimpleNamespace(poses=poses), "/j", expected)
    except convert.ConversionError:
        assert (expected is not None and expected != len(points)) or not np.all(
            np.isfinite(np.array(points, dtype=float)))
        return
    assert pts.shape == (len(points), 3) and np.all(np.isfinite(pts))


@FUZZ
@given(events=st.lists(st.tuples(st.sampled_from(["a", "b", "c"]),
                                 st.integers(-2**63, 2**63)), max_size=60),
       slop=st.integers(0, 10**7))
def test_stamp_watch_never_raises_and_names_the_topic(events, slop):
    logged = []
    log = SimpleNamespace(warning=logged.append, error=logged.append)
    w = convert.StampWatch(log, ["a", "b", "c"], slop)
    for cam, stamp in events:
        text = w.check(cam, f"/cameras/{cam}/silhouette", stamp)
        assert text is None or text.startswith(f"/cameras/{cam}/silhouette: field 'header.stamp'")
    assert all("header.stamp" in t for t in logged)


# ---------------------------------------------------------------------- rig YAML
def _check_rig(text):
    try:
        rig = rig_from_yaml_text(text, "fuzz.yaml")
    except RigError as e:
        assert str(e).startswith("fuzz.yaml")
        assert "\n" not in str(e)
        return None
    assert isinstance(rig, Rig) and len(rig) >= 1
    return rig


@FUZZ
@given(data=mutations(RIG_TEXT.encode()))
def test_rig_yaml_mutations_give_a_rig_or_a_rig_error(data):
    _check_rig(data.decode("utf-8", errors="replace"))


@FUZZ
@given(text=st.text(max_size=300))
def test_arbitrary_text_is_not_a_rig(text):
    _check_rig(text)


yaml_values = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-10**20, 10**20), st.floats(),
              st.text(max_size=6)),
    lambda kids: st.one_of(st.lists(kids, max_size=10),
                           st.dictionaries(st.sampled_from(
                               ["format", "cameras", "name", "width", "height", "K", "D", "R",
                                "t", "world_frame"]), kids, max_size=8)),
    max_leaves=40)


@FUZZ
@given(doc=yaml_values, cams=st.lists(yaml_values, max_size=3))
def test_structured_yaml_gives_a_rig_or_a_rig_error(doc, cams):
    import yaml

    if isinstance(doc, dict):
        doc = {**doc, "format": "voxpose-rig/1", "cameras": cams or doc.get("cameras")}
    _check_rig(yaml.safe_dump(doc))


# ---------------------------------------------------------------------- MCAP bags
def _small_bag() -> bytes:
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        path = f"{d}/small.mcap"
        with BagWriter(path, chunk_size=600, compression="none") as w:
            w.add_rig(RIG_TEXT)
            for f in range(3):
                t = 10**18 + f * 33_333_333
                for c in RIG.names:
                    img = np.zeros((24, 32), np.uint8)
                    img[5:19, 8 + f:20 + f] = 255
                    w.write_image(names.silhouette_topic(c), t, names.optical_frame(c), img)
                w.write_joint_state(names.GT_JOINT_STATES_TOPIC, t, names.ANGLE_NAMES,
                                    np.full(42, 0.1 * f))
        with open(path, "rb") as f:
            return f.read()


SMALL_BAG = _small_bag()


def _read_everything(path, recover):
    r = BagReader(path, recover=recover, require_rig=False)
    r.topics()
    r.cameras()
    for _ in r.raw_messages():
        pass
    try:
        rig = r.rig()
    except (BagError, RigError):
        rig = None
    if rig is not None and r.cameras():
        for fr in r.frames():
            assert all(s.dtype == np.uint8 and s.ndim == 2 for s in fr.silhouettes.values())
    if names.GT_JOINT_STATES_TOPIC in r.topics():
        stamps, angles = r.joint_states(names.GT_JOINT_STATES_TOPIC)
        assert angles.shape == (len(stamps), 42) and np.all(np.isfinite(angles))


def test_the_unmutated_bag_reads():
    import tempfile

    with tempfile.NamedTemporaryFile(suffix=".mcap") as f:
        f.write(SMALL_BAG)
        f.flush()
        r = BagReader(f.name)
        assert r.rig().allclose(RIG) and len(list(r.frames())) == 3


@FEW
@given(data=mutations(SMALL_BAG), recover=st.booleans())
def test_bag_mutations_read_or_give_a_bag_error(tmp_path_factory, data, recover):
    p = tmp_path_factory.mktemp("fuzz_bag") / "b.mcap"
    p.write_bytes(data)
    try:
        _read_everything(p, recover)
    except (BagError, RigError) as e:
        assert str(e).startswith(str(p))


@FEW
@given(data=st.binary(max_size=400))
def test_arbitrary_bytes_are_not_a_bag(tmp_path_factory, data):
    p = tmp_path_factory.mktemp("fuzz_bag") / "junk.mcap"
    p.write_bytes(b"\x89MCAP0\r\n" + data)
    try:
        _read_everything(p, recover=True)
    except (BagError, RigError) as e:
        assert str(e).startswith(str(p))


# ---------------------------------------------------------------------- model .npz
@pytest.fixture(scope="module")
def small_model(tmp_path_factory):
    """The bundled model's zip with its members stored (not deflated), so that most byte
    mutations reach the arrays rather than only the CRCs of compressed streams."""
    from voxpose_core.pipeline import DEFAULT_MODEL

    out = io.BytesIO()
    with zipfile.ZipFile(DEFAULT_MODEL) as src, zipfile.ZipFile(out, "w",
                                                                 zipfile.ZIP_STORED) as dst:
        for info in src.infolist():
            data = src.read(info)
            if info.filename.startswith("mvrvm_relevance_X") or info.filename.startswith(
                    "mppca_loadings"):
                dst.writestr(info.filename, data, zipfile.ZIP_DEFLATED)  # the big ones
            else:
                dst.writestr(info.filename, data)
    return out.getvalue()


@FEW
@given(data=st.data())
def test_model_mutations_load_or_give_a_model_error(small_model, tmp_path_factory, data):
    from voxpose_core.pipeline import PoseEstimator

    raw = data.draw(mutations(small_model))
    p = tmp_path_factory.mktemp("fuzz_model") / "m.npz"
    p.write_bytes(raw)
    try:
        est = PoseEstimator.load(p)
    except ModelError as e:
        assert str(e).startswith(str(p))
        return
    assert est.pose_pca_.n_components_ > 0  # a mutation the zip and arrays survive


# ---------------------------------------------------------------------- BVH
TINY_BVH = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Spine
  {
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 5 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.0333333
0 90 0 0 0 0 5 0 0
1 90 0 10 0 0 -5 0 0
"""


def _check_bvh(text):
    try:
        m = parse_bvh(text, "fuzz.bvh")
    except BVHError as e:
        assert str(e).startswith("fuzz.bvh")
        return
    assert m.frames.shape == (m.n_frames, m.skeleton.n_channels)
    assert np.all(np.isfinite(m.frames)) and m.frame_time > 0


def test_the_unmutated_bvh_parses():
    m = parse_bvh(TINY_BVH, "tiny.bvh")
    assert m.n_frames == 2 and m.skeleton.names == ["Hips", "Spine"]


@FUZZ
@given(data=mutations(TINY_BVH.encode()))
def test_bvh_mutations_parse_or_give_a_bvh_error(data):
    _check_bvh(data.decode("utf-8", errors="replace"))


BVH_TOKENS = ["{", "}", "\n", "0", "1", "-2.5", "1e400", "nan", "inf", "HIERARCHY", "ROOT",
              "JOINT", "End", "Site", "OFFSET", "CHANNELS", "3", "6", "MOTION", "Frames:",
              "Frame Time:", "Xrotation", "Yrotation", "Zrotation", "Xposition", "j"]


@FUZZ
@given(text=st.lists(st.sampled_from(BVH_TOKENS), max_size=60).map(" ".join))
def test_bvh_token_soup_parses_or_gives_a_bvh_error(text):
    _check_bvh(text)


def test_deeply_nested_bvh_is_a_bvh_error():
    depth = 5000
    text = ("HIERARCHY\nROOT r\n{\nOFFSET 0 0 0\nCHANNELS 3 Zrotation Xrotation Yrotation\n"
            + "".join(f"JOINT j{i}\n{{\nOFFSET 0 1 0\n" for i in range(depth))
            + "}\n" * depth + "}\nMOTION\nFrames: 0\nFrame Time: 0.1\n")
    with pytest.raises(BVHError, match="nests joints too deeply"):
        parse_bvh(text, "deep.bvh")
