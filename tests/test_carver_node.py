"""The carver node as a real process over real DDS (localhost discovery, the random domain of
conftest).

A small bag is cut from the bundled demo bag (24 frames of 6 cameras, 640x480); the player
node plays it (and the rig on the latched /rig), the carver carves it, a probe node in the test
process receives /voxels. Checked:

- every frame gives one VoxelGrid with the frame's stamp, equal (origin, voxel size, every
  voxel) to carving the same frames offline with ``carve_bag``;
- bad images (wrong size, wrong encoding, short data, bad step), a camera not in the rig and
  another message type on a silhouette topic are logged with topic and field, and carving goes
  on: the good frames around them come out, equal to an offline carve of those frames;
- a camera that stops mid-run: with ``min_views: 5`` the frames without it are carved from 5
  views (equal to an offline 5-of-6 carve with that camera seeing nothing); with all views
  required they are dropped and counted; both recover when it returns.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

from voxpose_core import names  # noqa: E402
from voxpose_core.bag import BagReader, BagWriter  # noqa: E402
from voxpose_core.carve import AdaptiveCarver, carve_bag  # noqa: E402
from voxpose_core.rig import capture_volume, save_rig  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
DEMO = REPO / "bags" / "demo_09_12.mcap"
N_FRAMES = 24
GAP = range(8, 16)  # frames without cam5 in the gap bag
GAP_CAM = "cam5"


# ---------------------------------------------------------------------- fixtures
def cut_bag(path: Path, n: int, skip=lambda topic, frame: False) -> Path:
    """The first ``n`` frames of the demo bag (silhouettes and ground truth), raw bytes."""
    reader = BagReader(DEMO)
    topics = [t for t in reader.topics() if t.endswith("/silhouette") or
              t.startswith("/ground_truth")]
    times = []
    with BagWriter(path) as out:
        out.add_rig(reader.rig_yaml())
        for topic, type_name, log_time, pub_time, data in reader.raw_messages(topics):
            if not times or times[-1] != log_time:
                if log_time in times:
                    continue
                times.append(log_time)
            f = len(times) - 1
            if f >= n:
                break
            if not skip(topic, f):
                out.write_raw(topic, type_name, data, log_time, pub_time)
    return path


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    d = tmp_path_factory.mktemp("carver_bags")
    full = cut_bag(d / "full.mcap", N_FRAMES)
    gap = cut_bag(d / "gap.mcap", N_FRAMES,
                  lambda t, f: t == names.silhouette_topic(GAP_CAM) and f in GAP)
    return {"full": full, "gap": gap}


@pytest.fixture(scope="module")
def frames(bags):
    return list(BagReader(bags["full"]).frames())


class Probe:
    """An rclpy node in the test process, spun in a thread: subscribes, publishes, waits."""

    def __init__(self):
        from voxpose_ros import runtime

        self._spun = runtime.ThreadedNode("probe")
        self.node = self._spun.node
        self.got = defaultdict(list)
        self.subs = {}

    @staticmethod
    def _cls(cls):
        """A message class, or a type name such as 'sensor_msgs/msg/JointState'."""
        from voxpose_ros import runtime

        return runtime.message_class(cls) if isinstance(cls, str) else cls

    def subscribe(self, topic, cls, depth=200):
        from voxpose_ros import qos

        self.subs[topic] = self.node.create_subscription(
            self._cls(cls), topic, lambda m, t=topic: self.got[t].append(m),
            qos.stream_qos(depth))

    def publisher(self, topic, cls, depth=200):
        from voxpose_ros import qos

        return self.node.create_publisher(self._cls(cls), topic, qos.stream_qos(depth))

    def status(self, node):
        """The latest JSON status of ``node`` on /voxpose/status (subscribe first), or None."""
        for m in reversed(self.got["/voxpose/status"]):
            s = json.loads(m.data)
            if s.get("node") == node:
                return s
        return None

    @staticmethod
    def wait_for(pred, timeout=20.0, what="condition"):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if pred():
                return
            time.sleep(0.05)
        raise AssertionError(f"timed out after {timeout} s waiting for {what}")

    def close(self):
        self._spun.close()


@pytest.fixture()
def probe():
    p = Probe()
    yield p
    p.close()


def node_env(tmp_path) -> dict:
    env = dict(os.environ)
    env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    env["ROS_LOG_DIR"] = str(tmp_path / "ros_log")
    env["PYTHONUNBUFFERED"] = "1"
    return env


def start_carver(tmp_path, name="carver", remap=(), **params):
    import yaml

    f = tmp_path / f"{name}.yaml"
    f.write_text(yaml.safe_dump({name: {"ros__parameters": {
        "queue_depth": 100, "summary_period": 0.0, **params}}}))
    args = ["--ros-args", "--params-file", str(f)]
    if name != "carver":
        args += ["-r", f"__node:={name}"]
    for a, b in remap:
        args += ["-r", f"{a}:={b}"]
    log = open(tmp_path / f"{name}.log", "wb")
    return subprocess.Popen([sys.executable, "-m", "voxpose_ros.carver", *args],
                            env=node_env(tmp_path), stdout=log, stderr=subprocess.STDOUT,
                            cwd=tmp_path)


def play(bag, tmp_path, subscribers=1):
    r = subprocess.run([sys.executable, "-m", "voxpose_ros.player", "--ros-args",
                        "-p", f"bag:={bag}", "-p", "rate:=1.0",
                        "-p", f"wait_for_subscribers:={subscribers}",
                        "-p", "wait_topics:=[/cameras/*/silhouette]",
                        "-p", "wait_timeout:=20.0"],
                       env=node_env(tmp_path), capture_output=True, text=True, timeout=45,
                       cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "playing without" not in r.stderr
    return r


def stop(proc, tmp_path, name="carver") -> str:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return (tmp_path / f"{name}.log").read_text()


def wait_log(tmp_path, name, needles, timeout=20.0) -> None:
    """Until every one of ``needles`` is in the node's log (the log is asserted on after)."""
    f = tmp_path / f"{name}.log"
    Probe.wait_for(lambda: all(n in f.read_text(errors="replace") for n in needles),
                   timeout=timeout, what=f"{needles} in {f.name}")


def grids_of(msgs, topic):
    from voxpose_ros.convert import msg_to_voxel_grid, stamp_ns

    return {stamp_ns(m.header.stamp): msg_to_voxel_grid(m, topic) for m in msgs}


def assert_same_grid(a, b):
    np.testing.assert_allclose(a.origin, b.origin, atol=1e-12)
    assert a.voxel_size == pytest.approx(b.voxel_size, abs=1e-15)
    assert a.shape == b.shape and a.count == b.count
    assert np.array_equal(a.occupancy, b.occupancy)


def offline(frames, rig, keep, min_views=None, blind=()):
    """Carve frames ``keep`` in order, cameras in ``blind`` seeing nothing."""
    c = AdaptiveCarver(list(rig), capture_volume(rig), min_views=min_views)
    out = {}
    for f in keep:
        fr = frames[f]
        sils = [np.zeros_like(fr.silhouettes[n]) if n in blind else fr.silhouettes[n]
                for n in rig.names]
        out[fr.stamp_ns] = c.carve(sils)
    return out


def voxel_cls():
    from voxpose_msgs.msg import VoxelGrid

    return VoxelGrid


# ---------------------------------------------------------------------- tests
def test_every_frame_carved_once_with_its_stamp_equal_to_carve_bag(bags, probe, tmp_path):
    from std_msgs.msg import String

    probe.subscribe(names.VOXELS_TOPIC, voxel_cls())
    probe.subscribe("/voxpose/status", String)
    carver = start_carver(tmp_path)
    try:
        probe.wait_for(lambda: probe.subs[names.VOXELS_TOPIC].get_publisher_count() >= 1,
                       what="the carver's /voxels publisher")
        play(bags["full"], tmp_path)
        probe.wait_for(lambda: len(probe.got[names.VOXELS_TOPIC]) >= N_FRAMES,
                       what=f"{N_FRAMES} grids")
        time.sleep(1.2)  # no extra grid, and one more status message
    finally:
        log = stop(carver, tmp_path)
    msgs = probe.got[names.VOXELS_TOPIC]
    assert all(m.header.frame_id == "world" for m in msgs)
    live = grids_of(msgs, names.VOXELS_TOPIC)
    ref = carve_bag(bags["full"])
    assert len(msgs) == N_FRAMES == len(live)  # once each
    assert list(live) == ref["stamps"].tolist()  # the capture stamps, in order
    assert [g.count for g in live.values()] == ref["voxels"].tolist()
    for g, r in zip(live.values(), ref["grids"]):
        assert_same_grid(g, r)
    assert "carving 6 cameras (cam0, cam1, cam2, cam3, cam4, cam5) from /rig; min_views 6" in log
    assert f"summary: carved {N_FRAMES} frames (0 with k of n), dropped 0 incomplete" in log
    status = json.loads(probe.got["/voxpose/status"][-1].data)
    assert status["carved"] == N_FRAMES and status["dropped"] == 0
    assert set(status["cameras"]) == {f"cam{i}" for i in range(6)}
    assert all(c["received"] == N_FRAMES and c["bad"] == 0 for c in status["cameras"].values())
    assert status["carve_ms"]["median"] > 0


def test_bad_input_is_logged_with_topic_and_field_and_carving_goes_on(bags, frames, probe,
                                                                       tmp_path):
    from sensor_msgs.msg import Image
    from std_msgs.msg import String

    from voxpose_ros.convert import array_to_image

    rig = BagReader(bags["full"]).rig()
    rig_file = tmp_path / "rig.yaml"
    save_rig(rig, rig_file)
    probe.subscribe(names.VOXELS_TOPIC, voxel_cls())
    pubs = {c: probe.publisher(names.silhouette_topic(c), Image) for c in rig.names}
    stranger = probe.publisher(names.silhouette_topic("cam9"), Image)
    other = Probe()  # another participant: one may not hold two types on one topic
    garbage = other.publisher(names.silhouette_topic("cam4"), String)
    carver = start_carver(tmp_path, rig_file=str(rig_file))
    try:
        probe.wait_for(lambda: all(p.get_subscription_count() for p in pubs.values()) and
                       probe.subs[names.VOXELS_TOPIC].get_publisher_count(),
                       what="the carver's subscriptions")

        def image(f, cam):
            return array_to_image(frames[f].silhouettes[cam], frames[f].stamp_ns,
                                  names.optical_frame(cam))

        bad = {4: ("cam0", lambda m: array_to_image(np.zeros((240, 320), np.uint8),
                                                     frames[4].stamp_ns, "cam0_optical")),
               5: ("cam1", lambda m: array_to_image(np.repeat(
                   frames[5].silhouettes["cam1"][..., None], 3, axis=2), frames[5].stamp_ns,
                   "cam1_optical")),
               6: ("cam2", lambda m: setattr(m, "data", bytes(m.data)[:-640]) or m),
               7: ("cam3", lambda m: setattr(m, "step", 600) or m)}
        good = [0, 1, 2, 3, 8, 9, 10, 11]
        for f in range(12):
            for cam in rig.names:
                m = image(f, cam)
                if f in bad and bad[f][0] == cam:
                    m = bad[f][1](m)
                pubs[cam].publish(m)
            if f == 4:
                stranger.publish(image(4, "cam0"))
                garbage.publish(String(data="not an image"))
            time.sleep(0.03)
        probe.wait_for(lambda: len(probe.got[names.VOXELS_TOPIC]) >= len(good),
                       what="the good frames' grids")
        # the graph check (every 1 s) reports the stranger and the garbage once the carver's
        # participant has discovered theirs, which can take a few seconds
        wait_log(tmp_path, "carver", ["/cameras/cam9/silhouette: camera 'cam9'",
                                      "/cameras/cam4/silhouette: a publisher sends"])
        assert carver.poll() is None  # still running
    finally:
        log = stop(carver, tmp_path)
        other.close()
    assert carver.returncode == 0
    live = grids_of(probe.got[names.VOXELS_TOPIC], names.VOXELS_TOPIC)
    ref = offline(frames, rig, good)
    assert list(live) == list(ref)
    for s in ref:
        assert_same_grid(live[s], ref[s])
    assert ("/cameras/cam0/silhouette: field 'width' is 320 but the rig (camera cam0) says 640"
            in log)
    assert "/cameras/cam1/silhouette: field 'encoding' is 'bgr8'; expected 'mono8'" in log
    assert ("/cameras/cam2/silhouette: field 'data' has 306560 bytes, expected step * height "
            "= 640 * 480 = 307200" in log)
    assert "/cameras/cam3/silhouette: field 'step' is 600, less than width" in log
    assert "/cameras/cam9/silhouette: camera 'cam9' is not in the rig" in log
    assert ("/cameras/cam4/silhouette: a publisher sends" in log and "std_msgs/msg/String" in log)
    assert (f"summary: carved {len(good)} frames (0 with k of n), dropped 4 incomplete" in log)
    assert "bad {'cam0': 1, 'cam1': 1, 'cam2': 1, 'cam3': 1}" in log
    assert "Traceback" not in log


def test_a_camera_that_stops_gives_k_of_n_or_counted_drops_and_recovers(bags, frames, probe,
                                                                        tmp_path):
    rig = BagReader(bags["full"]).rig()
    k5 = "/voxels_k5"
    probe.subscribe(names.VOXELS_TOPIC, voxel_cls())
    probe.subscribe(k5, voxel_cls())
    strict = start_carver(tmp_path, stale_frames=3)
    lenient = start_carver(tmp_path, name="carver_k5", remap=[(names.VOXELS_TOPIC, k5)],
                           min_views=5, stale_frames=3)
    try:
        probe.wait_for(lambda: probe.subs[names.VOXELS_TOPIC].get_publisher_count() >= 1 and
                       probe.subs[k5].get_publisher_count() >= 1, what="both carvers")
        play(bags["gap"], tmp_path, subscribers=2)
        probe.wait_for(lambda: len(probe.got[k5]) >= N_FRAMES and
                       len(probe.got[names.VOXELS_TOPIC]) >= N_FRAMES - len(GAP),
                       what="the grids of both carvers")
        time.sleep(0.5)
    finally:
        log_strict = stop(strict, tmp_path)
        log_k5 = stop(lenient, tmp_path, "carver_k5")
    # all views required: the gap frames are dropped (and counted), carving resumes after
    live = grids_of(probe.got[names.VOXELS_TOPIC], names.VOXELS_TOPIC)
    keep = [f for f in range(N_FRAMES) if f not in GAP]
    ref = offline(frames, rig, keep)
    assert list(live) == list(ref)
    for s in ref:
        assert_same_grid(live[s], ref[s])
    assert (f"carved {len(keep)} frames (0 with k of n), dropped {len(GAP)} incomplete" in
            log_strict)
    assert f"missing {{'{GAP_CAM}': {len(GAP)}}}" in log_strict
    assert f"camera {GAP_CAM}: missing from 3 frames in a row; frames are dropped" in log_strict
    assert f"camera {GAP_CAM}: back in the frames" in log_strict
    # 5 of 6: every frame, the gap ones from 5 views
    live5 = grids_of(probe.got[k5], k5)
    ref5 = {}
    c = AdaptiveCarver(list(rig), capture_volume(rig), min_views=5)
    for f in range(N_FRAMES):
        sils = [np.zeros_like(frames[f].silhouettes[n]) if (n == GAP_CAM and f in GAP)
                else frames[f].silhouettes[n] for n in rig.names]
        ref5[frames[f].stamp_ns] = c.carve(sils)
    assert list(live5) == list(ref5)
    for s in ref5:
        assert_same_grid(live5[s], ref5[s])
    assert all(g.count > 1000 for g in live5.values())
    assert (f"carved {N_FRAMES} frames ({len(GAP)} with k of n), dropped 0 incomplete" in log_k5)
    assert f"camera {GAP_CAM}: missing from 3 frames in a row; carving with 5 of 6" in log_k5
    assert f"camera {GAP_CAM}: back in the frames" in log_k5
    for log in (log_strict, log_k5):  # no other camera is reported
        assert log.count("frames in a row") == 1 and log.count("back in the frames") == 1


def test_bad_parameters_and_rig_file_are_refused_in_one_line(tmp_path):
    r = subprocess.run([sys.executable, "-m", "voxpose_ros.carver", "--ros-args", "-p",
                        "rig_file:=/nonexistent/rig.yaml"], env=node_env(tmp_path),
                       capture_output=True, text=True, timeout=30, cwd=tmp_path)
    assert r.returncode == 2 and "parameter 'rig_file'" in r.stderr
    assert "/nonexistent/rig.yaml" in r.stderr and "Traceback" not in r.stderr
    r = subprocess.run([sys.executable, "-m", "voxpose_ros.carver", "--ros-args", "-p",
                        "outside:=maybe"], env=node_env(tmp_path), capture_output=True,
                       text=True, timeout=30, cwd=tmp_path)
    assert r.returncode == 2 and "parameter 'outside' must be carve or keep" in r.stderr
    rig_file = tmp_path / "rig.yaml"
    save_rig(BagReader(DEMO).rig(), rig_file)
    r = subprocess.run([sys.executable, "-m", "voxpose_ros.carver", "--ros-args", "-p",
                        f"rig_file:={rig_file}", "-p", "min_views:=7"], env=node_env(tmp_path),
                       capture_output=True, text=True, timeout=30, cwd=tmp_path)
    assert r.returncode == 2
    assert f"parameter 'min_views' is 7 but the rig from {rig_file} has 6 cameras" in r.stderr
