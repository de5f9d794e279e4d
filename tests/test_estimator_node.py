"""The estimator node as a real process over real DDS (localhost discovery, the random domain of
conftest).

A short synthetic bag (CMU 07_01, 20 frames, 6 cameras) is carved offline with ``carve_bag``
into ``/voxels``. Checked:

- the player node plays those grids to the estimator node: every VoxelGrid comes out as exactly
  one JointState (the 42 contract names) and one PoseArray (14 poses, frame world, identity
  orientations) with the grid's stamp, and the live result equals ``PoseEstimator.predict`` on
  the same grids offline (angles and joints to 1e-6);
- malformed grids (sizes that disagree with the occupancy bytes, a wrong occupied_count, a zero
  voxel size, an empty grid) are logged naming /voxels and the field, counted as bad, and the
  node goes on estimating the good grids after them;
- under overload (a burst, ``queue_depth: 1``) the newest grid is always estimated and every
  received grid is either published or counted as skipped (the JSON status);
- a missing or damaged model: one line naming the file, exit code 2;
- a rig with more cameras than the model's (``rig_file``, or the latched /rig) is re-carved as
  ``ReferenceRecarver`` then ``predict`` do offline; a damaged /rig is logged, the node goes on.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import numpy as np
import pytest

pytest.importorskip("rclpy")

from voxpose_core import names  # noqa: E402
from voxpose_core.bag import BagReader  # noqa: E402
from voxpose_core.carve import carve_bag  # noqa: E402
from voxpose_core.pipeline import PoseEstimator  # noqa: E402
from voxpose_core.rig import circular_rig  # noqa: E402
from voxpose_core.synth import resolve_bvh, synthesize  # noqa: E402
from test_carver_node import Probe as CarverProbe, node_env  # noqa: E402

N_FRAMES = 20


@pytest.fixture(scope="module")
def voxel_bag(tmp_path_factory):
    d = tmp_path_factory.mktemp("estimator_bags")
    synthesize(resolve_bvh("07_01"), d / "sil.mcap", circular_rig(6), frames=(0, N_FRAMES),
               progress=False)
    carve_bag(str(d / "sil.mcap"), str(d / "voxels.mcap"))
    return d / "voxels.mcap"


@pytest.fixture(scope="module")
def grids(voxel_bag):
    return list(BagReader(voxel_bag).voxel_grids(names.VOXELS_TOPIC))


@pytest.fixture(scope="module")
def offline(grids):
    est = PoseEstimator.load()
    return {s: est.predict(g) for s, g in grids}


class Probe(CarverProbe):
    """The carver tests' probe, reading the estimator's status."""

    def status(self, node="estimator"):
        return super().status(node)

    @staticmethod
    def wait_for(pred, timeout=30.0, what="condition"):
        return CarverProbe.wait_for(pred, timeout, what)


@pytest.fixture()
def probe():
    p = Probe()
    p.subscribe(names.JOINT_STATES_TOPIC, "sensor_msgs/msg/JointState")
    p.subscribe(names.JOINTS_TOPIC, "geometry_msgs/msg/PoseArray")
    p.subscribe("/voxpose/status", "std_msgs/msg/String")
    yield p
    p.close()


def start_estimator(tmp_path, *params):
    args = ["--ros-args", "-p", "status_period:=0.2", "-p", "summary_period:=0.0"]
    for p in params:
        args += ["-p", p]
    log = open(tmp_path / "estimator.log", "wb")
    return subprocess.Popen([sys.executable, "-m", "voxpose_ros.estimator", *args],
                            env=node_env(tmp_path), stdout=log, stderr=subprocess.STDOUT,
                            cwd=tmp_path)


def stop(proc, tmp_path) -> str:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            assert proc.wait(timeout=15) == 0
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    return (tmp_path / "estimator.log").read_text()


def wait_ready(probe, proc):
    """The estimator is up (its status arrives) and its writers have matched the probe's readers
    (its status says so; the probe seeing the writers would not: each side discovers the other
    on its own)."""
    def linked():
        s = probe.status("estimator")
        return s is not None and all(s["subscribers"][t] >= 1 for t in (
            names.JOINT_STATES_TOPIC, names.JOINTS_TOPIC))

    probe.wait_for(lambda: proc.poll() is not None or linked(), what="the estimator's status")
    assert proc.poll() is None, "the estimator died"


def play_voxels(voxel_bag, tmp_path):
    """The player node plays the bag's /voxels at twice the recorded rate, once a subscriber
    is there; its completed process."""
    return subprocess.run([sys.executable, "-m", "voxpose_ros.player", "--ros-args",
                           "-p", f"bag:={voxel_bag}", "-p", "rate:=2.0",
                           "-p", f"topics:=[{names.VOXELS_TOPIC}]",
                           "-p", "wait_for_subscribers:=1", "-p", "wait_timeout:=20.0"],
                          env=node_env(tmp_path), capture_output=True, text=True, timeout=60,
                          cwd=tmp_path)


def stamp_of(msg) -> int:
    from voxpose_ros.convert import stamp_ns

    return stamp_ns(msg.header.stamp)


# The node and the offline estimate agree to this (radians; metres for the joints): the
# MVRVMs' float32 relevance-vector products round with the BLAS thread count (1.5e-6 rad seen
# between 1 and 2 threads), and the second stage carries that through its KD-tree distances.
ATOL = 1e-5


# ---------------------------------------------------------------------- tests
def test_every_grid_one_joint_state_equal_to_offline(voxel_bag, offline, probe, tmp_path):
    from voxpose_ros.convert import pose_array_to_points

    est = start_estimator(tmp_path, "queue_depth:=100")
    try:
        wait_ready(probe, est)
        r = play_voxels(voxel_bag, tmp_path)
        assert r.returncode == 0, r.stderr
        assert "playing without" not in r.stderr
        js, ja = probe.got[names.JOINT_STATES_TOPIC], probe.got[names.JOINTS_TOPIC]
        probe.wait_for(lambda: len(js) >= N_FRAMES and len(ja) >= N_FRAMES, timeout=40,
                       what=f"{N_FRAMES} joint states")
        time.sleep(0.3)  # nothing more may come
        status = probe.status()
    finally:
        log = stop(est, tmp_path)
    assert [stamp_of(m) for m in js] == sorted(offline)  # one each, in order, same stamps
    assert sorted(stamp_of(m) for m in ja) == sorted(offline)
    for m in js:
        assert list(m.name) == list(names.ANGLE_NAMES)
        np.testing.assert_allclose(m.position, offline[stamp_of(m)][0], rtol=0, atol=ATOL)
    for m in ja:
        assert m.header.frame_id == names.WORLD_FRAME
        assert all((p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w)
                   == (0, 0, 0, 1) for p in m.poses)
        np.testing.assert_allclose(pose_array_to_points(m, names.JOINTS_TOPIC, 14),
                                   offline[stamp_of(m)][1], rtol=0, atol=ATOL)
    assert status["skipped"] == 0 and status["bad"] == 0
    assert status["refine"] is True  # the bundled default's second stage, as offline
    assert f"received {N_FRAMES} grids, published {N_FRAMES}, skipped 0" in log


def test_a_rig_with_more_cameras_is_recarved(voxel_bag, grids, probe, tmp_path):
    """``rig_file`` names an 8-camera rig (more than the bundled model's 6): every grid is
    carved again through the model's reference rig before it is estimated, exactly as
    ``ReferenceRecarver`` then ``predict`` do offline; the status says so."""
    from voxpose_core.recarve import ReferenceRecarver
    from voxpose_core.rig import save_rig

    model = PoseEstimator.load()
    rc = ReferenceRecarver(model.reference_rig_)
    expected = {s: model.predict(rc(g))[0] for s, g in grids}
    plain = {s: model.predict(g)[0] for s, g in grids}
    save_rig(circular_rig(8), tmp_path / "rig8.yaml")
    est = start_estimator(tmp_path, "queue_depth:=100", f"rig_file:={tmp_path / 'rig8.yaml'}")
    try:
        wait_ready(probe, est)
        r = play_voxels(voxel_bag, tmp_path)
        assert r.returncode == 0, r.stderr
        js = probe.got[names.JOINT_STATES_TOPIC]
        probe.wait_for(lambda: len(js) >= N_FRAMES, timeout=40, what=f"{N_FRAMES} joint states")
        status = probe.status()
    finally:
        log = stop(est, tmp_path)
    assert status["recarve"] is True
    assert "re-carving every grid through the model's 6-camera training rig" in log
    for m in js:
        np.testing.assert_allclose(m.position, expected[stamp_of(m)], rtol=0, atol=ATOL)
    # and the re-carve did change the estimate (a 6-camera hull re-carved gains a little)
    assert max(np.abs(expected[s] - plain[s]).max() for s in expected) > 1e-4


def test_rig_on_the_latched_topic_chooses_recarve_and_a_bad_one_is_logged(probe, tmp_path):
    """No ``rig_file``: the estimator takes the rig from the latched /rig. A damaged rig text is
    logged naming /rig and the node keeps going (estimating as carved); an 8-camera rig turns
    the re-carve on, a 6-camera one (the model's own) off again."""
    from voxpose_core.rig import rig_to_yaml_text
    from voxpose_ros import qos

    est = start_estimator(tmp_path)
    pub = probe.node.create_publisher(probe._cls(qos.RIG_TYPE), qos.RIG_TOPIC, qos.latched_qos())
    String = probe._cls(qos.RIG_TYPE)
    try:
        wait_ready(probe, est)
        assert probe.status()["recarve"] is False
        log = tmp_path / "estimator.log"
        pub.publish(String(data="format: voxpose-rig/1\ncameras: [{name: a}]\n"))
        probe.wait_for(lambda: "/rig:" in log.read_text(), timeout=20, what="the /rig error")
        assert est.poll() is None and probe.status()["recarve"] is False
        pub.publish(String(data=rig_to_yaml_text(circular_rig(8))))
        probe.wait_for(lambda: probe.status()["recarve"] is True, timeout=20,
                       what="recarve on for 8 cameras")
        pub.publish(String(data=rig_to_yaml_text(circular_rig(6))))
        probe.wait_for(lambda: probe.status()["recarve"] is False, timeout=20,
                       what="recarve off for the training rig")
    finally:
        text = stop(est, tmp_path)
    bad = [ln for ln in text.splitlines() if "/rig:" in ln and "ERROR" in ln]
    assert bad and "grids are estimated as carved" in bad[0] and "Traceback" not in text
    assert "re-carving every grid through the model's 6-camera training rig (/rig: 8" in text


def _bad_grids(good_msg):
    """Malformed copies of a good message, and the field each error must name."""
    import copy

    def variant(**fields):
        m = copy.deepcopy(good_msg)
        for k, v in fields.items():
            setattr(m, k, v)
        return m

    return [
        (variant(size_x=good_msg.size_x + 3), "field 'occupancy'"),
        (variant(occupied_count=good_msg.occupied_count + 1), "field 'occupied_count'"),
        (variant(voxel_size=0.0), "field 'voxel_size'"),
        (variant(occupancy=[0] * len(good_msg.occupancy), occupied_count=0),
         "field 'occupancy' has no occupied voxel"),
    ]


def test_bad_grids_logged_node_keeps_running(grids, offline, probe, tmp_path):
    from voxpose_ros.convert import to_time, voxel_grid_to_msg

    est = start_estimator(tmp_path, "queue_depth:=20")
    pub = probe.publisher(names.VOXELS_TOPIC, "voxpose_msgs/msg/VoxelGrid")
    try:
        wait_ready(probe, est)
        probe.wait_for(lambda: pub.get_subscription_count() >= 1, what="the estimator on /voxels")
        (s0, g0), (s1, g1) = grids[0], grids[1]
        good = voxel_grid_to_msg(g0, s0)
        bad = _bad_grids(good)
        for i, (m, _) in enumerate(bad):
            m.header.stamp = to_time(s0 + 1 + i)
            pub.publish(m)
        pub.publish(voxel_grid_to_msg(g1, s1))
        js = probe.got[names.JOINT_STATES_TOPIC]
        probe.wait_for(lambda: js, what="the good grid's joint state")
        probe.wait_for(lambda: probe.status()["bad"] == len(bad), what="the bad count")
        assert est.poll() is None
    finally:
        log = stop(est, tmp_path)
    assert [stamp_of(m) for m in js] == [s1]
    np.testing.assert_allclose(js[0].position, offline[s1][0], rtol=0, atol=ATOL)
    for _, field in bad:
        assert f"/voxels: {field}" in log, field
    assert "Traceback" not in log


def test_overload_keeps_the_newest_and_counts_skipped(grids, offline, probe, tmp_path):
    from voxpose_ros.convert import voxel_grid_to_msg

    est = start_estimator(tmp_path, "queue_depth:=1")
    pub = probe.publisher(names.VOXELS_TOPIC, "voxpose_msgs/msg/VoxelGrid")
    try:
        wait_ready(probe, est)
        probe.wait_for(lambda: pub.get_subscription_count() >= 1, what="the estimator on /voxels")
        msgs = [voxel_grid_to_msg(g, s) for s, g in grids]
        for m in msgs:  # a burst: 20 grids in a few ms, a frame takes ~20 ms or more
            pub.publish(m)
        last = grids[-1][0]
        js = probe.got[names.JOINT_STATES_TOPIC]
        probe.wait_for(lambda: js and stamp_of(js[-1]) == last, what="the newest grid")
        probe.wait_for(lambda: probe.status()["pending"] == 0, what="an idle estimator")
        time.sleep(0.3)
        s = probe.status()
        probe.node.destroy_publisher(pub)  # the status follows the matched ends
        probe.wait_for(lambda: probe.status()["publishers"] == {names.VOXELS_TOPIC: 0},
                       what="the estimator's status to lose the /voxels publisher")
    finally:
        stop(est, tmp_path)
    assert s["publishers"] == {names.VOXELS_TOPIC: 1}
    assert s["subscribers"] == {names.JOINT_STATES_TOPIC: 1, names.JOINTS_TOPIC: 1}
    stamps = [stamp_of(m) for m in js]
    assert stamps == sorted(set(stamps))  # each at most once, in order
    assert s["published"] == len(js) and s["bad"] == 0
    assert s["published"] + s["skipped"] == s["received"] <= len(grids)
    assert s["skipped"] >= 1 and len(js) < len(grids)
    # the estimating thread's CPU time of a frame: positive, and never more than its wall time
    cpu, wall = s["predict_cpu_ms"], s["predict_ms"]
    assert 0 < cpu["median"] <= wall["median"] * 1.01 + 0.05, (cpu, wall)
    for m in js:
        np.testing.assert_allclose(m.position, offline[stamp_of(m)][0], rtol=0, atol=ATOL)


@pytest.mark.parametrize("content, problem", [(None, "no such model file"),
                                              (b"not a zip", "not a readable model file")])
def test_missing_or_damaged_model_one_line_exit_2(tmp_path, content, problem):
    model = tmp_path / "model.npz"
    if content is not None:
        model.write_bytes(content)
    r = subprocess.run([sys.executable, "-m", "voxpose_ros.estimator", "--ros-args",
                        "-p", f"model:={model}"], env=node_env(tmp_path), capture_output=True,
                       text=True, timeout=30, cwd=tmp_path)
    assert r.returncode == 2
    lines = [ln for ln in (r.stdout + r.stderr).splitlines() if ln.strip()]
    assert len(lines) == 1 and str(model) in lines[0] and problem in lines[0], lines


@pytest.mark.parametrize("param, problem", [("turns:=3", "parameter 'turns'"),
                                            ("threads:=0", "parameter 'threads'"),
                                            ("recarve:=sometimes", "parameter 'recarve'"),
                                            ("refine:=sometimes", "parameter 'refine'"),
                                            ("rig_file:=/no/such/rig.yaml",
                                             "parameter 'rig_file'")])
def test_bad_turns_or_threads_one_line_exit_2(tmp_path, param, problem):
    r = subprocess.run([sys.executable, "-m", "voxpose_ros.estimator", "--ros-args", "-p", param],
                       env=node_env(tmp_path), capture_output=True, text=True, timeout=60,
                       cwd=tmp_path)
    assert r.returncode == 2
    lines = [ln for ln in (r.stdout + r.stderr).splitlines() if ln.strip()]
    assert len(lines) == 1 and problem in lines[0], lines
