"""Bad input (issue 6): each case is logged by the node naming the topic and the field while the
node keeps running, or refused by a command in one line naming the file and the problem.

Covered elsewhere, and not repeated here: images of the wrong encoding, size (against the rig)
or step, short data, a camera not in the rig and another type on a silhouette topic
(``test_carver_node.py::test_bad_input_is_logged_with_topic_and_field_and_carving_goes_on``);
malformed grids (``test_estimator_node.py::test_bad_grids_logged_node_keeps_running``); the
bag reader's truncated, unknown-schema and rig-less bags (``test_bag.py``); damaged models
(``test_pipeline.py``); the converters' field checks (``test_convert.py``).

Here: over DDS, garbage CDR bytes on a subscribed topic (a raw publisher of the right type),
camera info with a zero or NaN focal length, stamps that repeat, go backwards or never match
across cameras, all-white and all-black silhouettes (carver); garbage CDR and non-finite grids
(estimator). In process: the ``voxpose`` commands given truncated, wrong-version and crafted
rig and model files, damaged bags and bags whose images or ground truth are wrong; and a scan
of the sources for the ways a file could execute code (pickle, eval, unsafe YAML).
"""

from __future__ import annotations

import re
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

from voxpose_core import names  # noqa: E402
from voxpose_core.bag import BagReader, BagWriter  # noqa: E402
from voxpose_core.cli import main  # noqa: E402
from voxpose_core.errors import RigError  # noqa: E402
from voxpose_core.pipeline import DEFAULT_MODEL  # noqa: E402
from voxpose_core.rig import circular_rig, load_rig, rig_to_yaml_text, save_rig  # noqa: E402

from test_carver_node import DEMO, Probe, start_carver, stop  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
S0 = 1_700_000_000_000_000_000
PERIOD = 33_333_333


def one_line_error(capsys, rc, *words):
    """The command failed with exit code 2 and one stderr line holding every word."""
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2, err
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for w in words:
        assert str(w) in lines[0], (w, lines[0])
    return lines[0]


def blob(h, w, cx, cy, r):
    """A filled disc silhouette, uint8 (h, w)."""
    yy, xx = np.mgrid[:h, :w]
    return (((xx - cx) ** 2 + (yy - cy) ** 2 <= r * r) * 255).astype(np.uint8)


# ---------------------------------------------------------------------- the carver over DDS
def test_carver_reports_garbage_camera_info_and_stamps_and_carves_on(probe_carver, tmp_path):
    from voxpose_msgs.msg import VoxelGrid

    from voxpose_ros.convert import array_to_image, make_header, msg_to_voxel_grid, stamp_ns

    probe, carver_args = probe_carver
    rig = circular_rig(2, width=160, height=120)
    rig_file = tmp_path / "rig.yaml"
    save_rig(rig, rig_file)
    probe.subscribe(names.VOXELS_TOPIC, VoxelGrid)
    probe.subscribe("/voxpose/status", "std_msgs/msg/String")
    pubs = {c: probe.publisher(names.silhouette_topic(c), "sensor_msgs/msg/Image")
            for c in rig.names}
    infos = {c: probe.publisher(names.camera_info_topic(c), "sensor_msgs/msg/CameraInfo")
             for c in rig.names}
    carver = start_carver(tmp_path, rig_file=str(rig_file), status_period=0.2, **carver_args)
    sil = blob(120, 160, 80, 60, 25)

    def send(cam, f, img=sil, offset=0):
        pubs[cam].publish(array_to_image(img, S0 + f * PERIOD + offset,
                                         names.optical_frame(cam)))

    def frame(f, img=sil, offset1=0):
        send("cam0", f, img)
        send("cam1", f, img, offset1)
        time.sleep(0.03)

    def camera_info(cam, fx):
        from sensor_msgs.msg import CameraInfo

        c = rig[cam]
        K = c.K.copy()
        K[0, 0] = fx
        return CameraInfo(header=make_header(S0, names.optical_frame(cam)), width=c.width,
                          height=c.height, distortion_model="plumb_bob", d=list(c.D),
                          k=K.ravel().tolist())

    try:
        probe.wait_for(lambda: all(p.get_subscription_count() for p in pubs.values())
                       and all(p.get_subscription_count() for p in infos.values())
                       and probe.subs[names.VOXELS_TOPIC].get_publisher_count(),
                       what="the carver's subscriptions")
        frame(0)
        frame(1)
        pubs["cam0"].publish(b"\x00\x01\x00\x00 garbage, not an Image at all")  # raw CDR bytes
        empty = array_to_image(sil, S0 + 2 * PERIOD, "cam1_optical")
        empty.data = b""
        pubs["cam1"].publish(empty)
        infos["cam0"].publish(camera_info("cam0", 0.0))
        infos["cam1"].publish(camera_info("cam1", float("nan")))
        infos["cam1"].publish(camera_info("cam1", rig["cam1"].K[0, 0]))  # a good one: quiet
        send("cam0", 2)
        send("cam0", 2)  # the same stamp again
        send("cam1", 2)
        send("cam1", 0)  # backwards
        time.sleep(0.03)
        frame(3, np.full((120, 160), 255, np.uint8))  # every pixel: the person
        frame(4, np.zeros((120, 160), np.uint8))  # no pixel: nobody
        for f in range(5, 17):
            frame(f, offset1=5_000_000)  # cam1 5 ms off: never within slop_ms of cam0
        frame(17)
        frame(18)
        want = [0, 1, 2, 3, 4, 17, 18]
        probe.wait_for(lambda: len(probe.got[names.VOXELS_TOPIC]) >= len(want),
                       what="the grids of the good frames")
        probe.wait_for(lambda: (probe.status("carver") or {}).get("carved") == len(want)
                       and probe.status("carver")["pending"] == 0, what="a status after them")
        assert carver.poll() is None  # still running
        status = probe.status("carver")
    finally:
        log = stop(carver, tmp_path)
    grids = {stamp_ns(m.header.stamp): msg_to_voxel_grid(m, names.VOXELS_TOPIC)
             for m in probe.got[names.VOXELS_TOPIC]}
    assert sorted(grids) == [S0 + f * PERIOD for f in want]
    full, none, good = grids[S0 + 3 * PERIOD], grids[S0 + 4 * PERIOD], grids[S0]
    assert none.count == 0 and 0 < good.count < full.count
    assert full.count == full.occupancy.size  # the whole capture volume is "person"
    assert re.search(r"/cameras/cam0/silhouette: \d+ bytes that are not a valid CDR "
                     r"sensor_msgs/msg/Image .*; image skipped", log)
    assert ("/cameras/cam1/silhouette: field 'data' has 0 bytes, expected step * height = "
            "160 * 120 = 19200" in log)
    assert "/cameras/cam0/camera_info: field 'k': focal lengths fx=0.0" in log
    assert "/cameras/cam1/camera_info: field 'k': focal lengths fx=nan" in log
    assert log.count("/camera_info:") == 2
    assert f"/cameras/cam0/silhouette: field 'header.stamp' repeats {S0 + 2 * PERIOD}" in log
    assert (f"/cameras/cam1/silhouette: field 'header.stamp' goes backwards: {S0} ns after "
            f"{S0 + 2 * PERIOD} ns" in log)
    # with two cameras either may be the odd one out (whichever is judged first)
    assert re.search(r"/cameras/cam[01]/silhouette: field 'header.stamp' matches no other "
                     r"camera's: .*\([+-]5\.000 ms, slop 1 ms\); the frames of cam[01] never "
                     r"complete", log)
    cams = status["cameras"]
    assert cams["cam0"]["bad"] == 1 and cams["cam1"]["bad"] == 1
    # the repeat is "repeated" if frame 2 was still open, "late" if cam1's image closed it
    # first (two topics: no order between them)
    assert cams["cam0"]["repeated"] + cams["cam0"]["late"] == 1
    assert cams["cam1"]["backwards"] == 1
    assert status["dropped"] == 2 * 12 and status["carved"] == len(want)  # 12 frames, 2 halves
    assert "Traceback" not in log


@pytest.fixture()
def probe_carver():
    p = Probe()
    yield p, {"summary_period": 0.0}
    p.close()


# ---------------------------------------------------------------------- the estimator over DDS
def demo_grid():
    from voxpose_core.carve import AdaptiveCarver
    from voxpose_core.rig import capture_volume

    reader = BagReader(DEMO)
    rig = reader.rig()
    fr = next(iter(reader.frames()))
    return fr.stamp_ns, AdaptiveCarver(list(rig), capture_volume(rig)).carve(
        [fr.silhouettes[c] for c in rig.names])


def test_estimator_reports_garbage_and_non_finite_grids_and_goes_on(tmp_path):
    from test_estimator_node import Probe as EstimatorProbe, start_estimator
    from test_estimator_node import stop as stop_estimator

    from voxpose_ros.convert import stamp_ns, to_time, voxel_grid_to_msg

    stamp, grid = demo_grid()
    probe = EstimatorProbe()
    probe.subscribe(names.JOINT_STATES_TOPIC, "sensor_msgs/msg/JointState")
    probe.subscribe("/voxpose/status", "std_msgs/msg/String")
    pub = probe.publisher(names.VOXELS_TOPIC, "voxpose_msgs/msg/VoxelGrid")
    est = start_estimator(tmp_path, "queue_depth:=20")
    try:
        probe.wait_for(lambda: pub.get_subscription_count() >= 1 and probe.status() is not None,
                       what="the estimator on /voxels")
        bad = []
        for field, value in (("x", float("nan")), ("y", float("inf"))):
            m = voxel_grid_to_msg(grid, stamp - 10 - len(bad))
            setattr(m.origin, field, value)
            bad.append(m)
        for size in (float("nan"), float("inf"), 1e-300):
            m = voxel_grid_to_msg(grid, stamp - 10 - len(bad))
            m.voxel_size = size
            bad.append(m)
        for m in bad:
            pub.publish(m)
        pub.publish(b"\x00\x01\x00\x00\xff\xff\xff\x7f")  # garbage CDR on /voxels
        good = voxel_grid_to_msg(grid, stamp)
        good.header.stamp = to_time(stamp)
        pub.publish(good)
        js = probe.got[names.JOINT_STATES_TOPIC]
        probe.wait_for(lambda: js, what="the good grid's joint state")
        probe.wait_for(lambda: probe.status()["bad"] == len(bad) + 1, what="the bad count")
        assert est.poll() is None
    finally:
        log = stop_estimator(est, tmp_path)
        probe.close()
    assert [stamp_ns(m.header.stamp) for m in js] == [stamp]
    assert np.all(np.isfinite(js[0].position))
    assert log.count("/voxels: field 'origin' is (") == 2
    assert log.count("/voxels: field 'voxel_size' is ") == 3
    assert re.search(r"/voxels: 8 bytes that are not a valid CDR voxpose_msgs/msg/VoxelGrid", log)
    assert "Traceback" not in log


# ---------------------------------------------------------------------- rig files
GOOD_RIG = rig_to_yaml_text(circular_rig(2, width=64, height=48))
# 9**11 numbers when expanded (a list nested in itself 11 times): never flattened
ALIAS_BOMB = "a: &a [1,1,1,1,1,1,1,1,1]\n" + "".join(
    f"{b}: &{b} [{', '.join(['*' + a] * 9)}]\n" for a, b in zip("abcdefghijk", "bcdefghijkl"))


@pytest.mark.parametrize("text, problem", [
    (GOOD_RIG[: len(GOOD_RIG) // 2], "camera #1"),                  # truncated mid-camera
    (GOOD_RIG[:40], "field 'cameras': missing"),                    # truncated after the header
    (GOOD_RIG.replace("voxpose-rig/1", "voxpose-rig/2"), "expected 'voxpose-rig/1', got "
                                                         "'voxpose-rig/2'"),
    ("!!python/object/apply:os.system ['touch PWNED']\n", "unknown calibration format"),
    ("format: voxpose-rig/1\n!!python/object/apply:os.system ['touch PWNED']\n",
     "not valid YAML"),
    ("format: voxpose-rig/1\ncameras: !!python/object/new:os.system [echo]\n", "not valid YAML"),
    ("format: voxpose-rig/1\ncameras: " + "[" * 3000 + "]" * 3000 + "\n", "nested too deeply"),
    (GOOD_RIG.replace("K: [", "K: *l\n    K_was: [", 1).replace("cameras:", ALIAS_BOMB
                                                                + "cameras:"),
     "field 'K': expected a list of 9 numbers, got a longer or deeper nesting"),
    ("format: voxpose-rig/1\ncameras:\n  - &c [*c]\n", "expected a mapping"),
    (GOOD_RIG.replace("width: 64", "width: 1" + "0" * 30, 1), "not an image size"),
    (GOOD_RIG.replace("K: [", "K: [1" + "0" * 400 + ", ", 1), "field 'K'"),
    ("format: voxpose-rig/1\n\x00\x01\x02", "not valid YAML"),
])
def test_bad_rig_file_is_one_line_naming_the_file(tmp_path, capsys, text, problem):
    rig = tmp_path / "rig.yaml"
    rig.write_text(text)
    out = tmp_path / "out.mcap"
    rc = main(["synth", "--bvh", "07_01", "--rig", str(rig), "--out", str(out),
               "--frames", "0:1"])
    one_line_error(capsys, rc, rig, problem)
    assert not out.exists() and not (tmp_path / "PWNED").exists()


def test_binary_and_endless_rig_files(tmp_path):
    binary = tmp_path / "rig.bin"
    binary.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(RigError, match="rig.bin: not a text file"):
        load_rig(binary)
    with pytest.raises(RigError, match="/dev/zero: larger than 16 MB"):
        load_rig("/dev/zero")


def test_carver_refuses_a_crafted_rig_file_in_one_line(tmp_path):
    import subprocess
    import sys

    from test_carver_node import node_env

    rig = tmp_path / "rig.yaml"
    rig.write_text(GOOD_RIG.replace("voxpose-rig/1", "voxpose-rig/0"))
    r = subprocess.run([sys.executable, "-m", "voxpose_ros.carver", "--ros-args", "-p",
                        f"rig_file:={rig}"], env=node_env(tmp_path), capture_output=True,
                       text=True, timeout=60, cwd=tmp_path)
    lines = [ln for ln in (r.stdout + r.stderr).splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1, lines
    assert str(rig) in lines[0] and "'voxpose-rig/0'" in lines[0]


# ---------------------------------------------------------------------- model files
@pytest.fixture(scope="module")
def model_arrays():
    with np.load(DEFAULT_MODEL, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _write_model(path, arrays):
    with open(path, "wb") as f:
        np.savez(f, **arrays)
    return path


@pytest.mark.parametrize("change, problem", [
    (lambda a: {**a, "version": np.array(2)}, "model format version 2"),
    (lambda a: {**a, "version": np.array("one")}, "invalid model"),
    (lambda a: {**a, "format": np.array("other-model")}, "not a voxpose-model file"),
    (lambda a: {k: v for k, v in a.items() if k != "mvrvm_weights"}, "mvrvm_weights"),
    (lambda a: {**a, "mvrvm_weights": np.full_like(a["mvrvm_weights"], np.nan)},
     "array 'mvrvm_weights' holds non-finite numbers"),
    (lambda a: {**a, "height_ratio": np.array(np.inf)}, "'height_ratio' holds non-finite"),
    (lambda a: {**a, "pose_pca_mean": np.zeros(3)}, "invalid model"),
    (lambda a: {**a, "pose_pca_components": np.zeros((13, 5))}, "invalid model"),
    (lambda a: {**a, "mvrvm_relevance_X": np.zeros(4)}, "invalid model"),
    (lambda a: {**a, "pose_pca_encoding": np.array("rot13")}, "invalid model"),
    (lambda a: {**a, "template_names": np.array(3)}, "invalid model"),
    (lambda a: {**a, "config_json": np.array("{not json")}, "invalid model"),
    (lambda a: {**a, "mvrvm_weights": np.array(["a", "b"])}, "invalid model"),
])
def test_wrong_version_or_crafted_model_is_one_line(model_arrays, tmp_path, capsys, change,
                                                    problem):
    model = _write_model(tmp_path / "m.npz", change(model_arrays))
    out = tmp_path / "out.mcap"
    rc = main(["estimate", "--model", str(model), "--bag", str(DEMO), "--out", str(out)])
    one_line_error(capsys, rc, model, problem)
    assert not out.exists()


def test_truncated_or_pickled_model_is_one_line(model_arrays, tmp_path, capsys):
    raw = DEFAULT_MODEL.read_bytes()
    for cut in (len(raw) // 2, len(raw) - 30, 100):
        m = tmp_path / f"cut{cut}.npz"
        m.write_bytes(raw[:cut])
        rc = main(["evaluate", "--model", str(m), "--bag", str(DEMO)])
        one_line_error(capsys, rc, m, "not a readable model file")
    evil = tmp_path / "evil.npz"
    with zipfile.ZipFile(evil, "w") as z:  # an object array: a pickle inside the .npy
        import io

        buf = io.BytesIO()
        np.save(buf, np.array([{"x": 1}], dtype=object), allow_pickle=True)
        z.writestr("mvrvm_weights.npy", buf.getvalue())
    rc = main(["evaluate", "--model", str(evil), "--bag", str(DEMO)])
    one_line_error(capsys, rc, evil, "allow_pickle=False")


# ---------------------------------------------------------------------- bags
@pytest.fixture(scope="module")
def small_bag(tmp_path_factory):
    """3 frames of 2 cameras (64x48), ground truth, the rig attached."""
    p = tmp_path_factory.mktemp("bad_bags") / "small.mcap"
    write_small_bag(p)
    return p


def write_small_bag(path, rig_text=GOOD_RIG, size=(48, 64), gt_value=0.1, frames=3):
    with BagWriter(path, chunk_size=4096) as w:
        if rig_text is not None:
            w.add_rig(rig_text)
        for f in range(frames):
            t = S0 + f * PERIOD
            for c in ("cam0", "cam1"):
                w.write_image(names.silhouette_topic(c), t, names.optical_frame(c),
                              blob(*size, size[1] // 2, size[0] // 2, 8))
            w.write_joint_state(names.GT_JOINT_STATES_TOPIC, t, names.ANGLE_NAMES,
                                np.full(42, gt_value))
    return path


def test_truncated_bag_is_one_line(small_bag, tmp_path, capsys):
    data = small_bag.read_bytes()
    for cut in (len(data) // 2, len(data) - 9, 12):
        p = tmp_path / f"cut{cut}.mcap"
        p.write_bytes(data[:cut])
        rc = main(["estimate", "--bag", str(p), "--out", str(tmp_path / "o.mcap")])
        one_line_error(capsys, rc, p, "truncated")
        rc = main(["carve", "--bag", str(p)])
        one_line_error(capsys, rc, p, "truncated")
    assert not (tmp_path / "o.mcap").exists()


def test_bag_with_an_unknown_schema_is_one_line(tmp_path, capsys):
    from mcap.writer import Writer

    p = tmp_path / "proto.mcap"
    with open(p, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="test")
        w.add_attachment(0, 0, "rig.yaml", "application/yaml", GOOD_RIG.encode())
        sid = w.register_schema("sensor_msgs/msg/Image", "protobuf", b"\x0a\x03abc")
        cid = w.register_channel("/cameras/cam0/silhouette", "protobuf", sid)
        w.add_message(cid, 1, b"\x08\x01", 1)
        w.finish()
    rc = main(["evaluate", "--bag", str(p)])
    one_line_error(capsys, rc, p, "/cameras/cam0/silhouette", "message encoding is 'protobuf'")


def test_bag_without_the_rig_attachment_is_one_line(tmp_path, capsys):
    p = write_small_bag(tmp_path / "norig.mcap", rig_text=None)
    rc = main(["carve", "--bag", str(p)])
    one_line_error(capsys, rc, p, "no 'rig.yaml' attachment")
    rc = main(["estimate", "--bag", str(p), "--out", str(tmp_path / "o.mcap")])
    one_line_error(capsys, rc, p, "no 'rig.yaml' attachment")


def test_bag_images_that_disagree_with_the_rig_are_one_line(tmp_path, capsys):
    p = write_small_bag(tmp_path / "small_images.mcap", size=(24, 32))
    rc = main(["carve", "--bag", str(p)])
    one_line_error(capsys, rc, "cam0", "32x24", "64x48")


def test_bag_with_nan_ground_truth_is_one_line(tmp_path, capsys):
    p = write_small_bag(tmp_path / "nan_gt.mcap", gt_value=np.nan)
    rc = main(["evaluate", "--bag", str(p)])
    one_line_error(capsys, rc, p, names.GT_JOINT_STATES_TOPIC,
                   "field 'position' holds non-finite values")


def test_bag_rig_attachment_that_is_crafted_is_one_line(tmp_path, capsys):
    p = write_small_bag(tmp_path / "evil_rig.mcap",
                        rig_text="!!python/object/apply:os.system ['touch PWNED']\n")
    rc = main(["carve", "--bag", str(p)])
    one_line_error(capsys, rc, f"{p}:rig.yaml", "not valid YAML")
    assert not (tmp_path / "PWNED").exists()


# ---------------------------------------------------------------------- no code execution
CODE_PATTERNS = [
    (r"\bimport\s+pickle\b|\bfrom\s+pickle\b|\bcPickle\b|\bdill\b|\bjoblib\b", "pickle"),
    (r"allow_pickle\s*=\s*True", "allow_pickle=True"),
    (r"(?<![\w.])eval\s*\(|(?<![\w.])exec\s*\(", "eval/exec"),
    (r"yaml\.(unsafe_load|full_load|load_all)\s*\(|yaml\.load\s*\((?![^)]*SafeLoader)",
     "yaml.load without SafeLoader"),
    (r"Loader\s*=\s*yaml\.(Loader|UnsafeLoader|FullLoader)", "an unsafe YAML loader"),
    (r"\bmarshal\.loads\b|\bshelve\b|torch\.load\s*\(", "marshal/shelve/torch.load"),
]


def test_no_code_execution_from_files_anywhere_in_the_sources():
    files = [p for d in ("voxpose_core", "voxpose_ros", "bench", "scripts")
             for p in (REPO / d).rglob("*.py")]
    assert len(files) > 40
    hits = []
    for p in files:
        text = p.read_text(encoding="utf-8")
        for pattern, what in CODE_PATTERNS:
            for m in re.finditer(pattern, text):
                line = text.count("\n", 0, m.start()) + 1
                hits.append(f"{p.relative_to(REPO)}:{line}: {what}")
    assert hits == []
    # the checks would see them: the patterns match what they are meant to
    for sample in ("import pickle", "np.load(f, allow_pickle=True)", "eval(s)",
                   "yaml.load(text)", "yaml.load(t, Loader=yaml.Loader)", "yaml.full_load(t)"):
        assert any(re.search(p, sample) for p, _ in CODE_PATTERNS), sample
    for sample in ("yaml.safe_load(t)", "np.load(p, allow_pickle=False)", "self.evaluate(x)",
                   "yaml.load(t, Loader=yaml.SafeLoader)"):
        assert not any(re.search(p, sample) for p, _ in CODE_PATTERNS), sample
