"""``voxpose demo`` end to end: real node processes over real DDS (localhost discovery; the
demo picks its own domain unless ROS_DOMAIN_ID is set, as conftest does).

A 40-frame synthetic bag (CMU 07_01, 6 cameras) goes through player, carver, estimator and
recorder. Checked:

- exit 0; the MCAP is readable by ``rosbags`` with the contract's types on /voxels,
  /joint_states, /joints and the ground truth; exactly one JointState per input frame with the
  frame's stamp, equal (1e-6) to ``PoseEstimator.predict`` on the recorded /voxels; a PNG next to
  it; the summary lines (frames in/out, rate, latency, error against the ground truth);
- a missing bag: non-zero, one line naming the file, no node started;
- a node that dies mid-run (the estimator, SIGKILL): non-zero, one line naming the node;
- no node process is left behind (every process that inherited the test's marker is gone).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import uuid
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

from voxpose_core import msgdefs, names  # noqa: E402
from voxpose_core.bag import BagReader  # noqa: E402
from voxpose_core.rig import circular_rig  # noqa: E402
from voxpose_core.synth import resolve_bvh, synthesize  # noqa: E402

N_FRAMES = 40


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("demo_bag") / "in.mcap"
    synthesize(resolve_bvh("07_01"), path, circular_rig(6), frames=(0, N_FRAMES), progress=False)
    return path


def marked_env(tmp_path):
    mark = uuid.uuid4().hex
    env = dict(os.environ)
    env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    env["ROS_LOG_DIR"] = str(tmp_path / "ros_log")
    env["VOXPOSE_TEST_MARK"] = mark
    return env, mark


def marked_processes(mark: str):
    """pid -> command line of every live process whose environment holds the marker."""
    found = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            if f"VOXPOSE_TEST_MARK={mark}".encode() in (d / "environ").read_bytes():
                stat = (d / "stat").read_text()
                if stat.rsplit(")", 1)[1].split()[0] != "Z":  # a zombie is gone, unreaped
                    found[int(d.name)] = (d / "cmdline").read_bytes().replace(b"\0", b" ")
        except OSError:
            continue
    return found


def assert_no_process_left(mark: str):
    end = time.monotonic() + 5.0
    while marked_processes(mark) and time.monotonic() < end:
        time.sleep(0.1)
    assert marked_processes(mark) == {}


def demo(args, tmp_path, env, timeout=120):
    return subprocess.Popen([sys.executable, "-m", "voxpose_core.cli", "demo", *args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=tmp_path)


def test_private_localhost_domain_unless_chosen():
    from voxpose_core.demo import demo_environment

    env = demo_environment({})
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert 1 <= int(env["ROS_DOMAIN_ID"]) <= 100
    chosen = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "ROS_DOMAIN_ID": "7"}
    assert demo_environment(dict(chosen)) == chosen


def test_pace_line_names_the_node_times_and_an_estimator_behind_the_frames():
    from voxpose_core.demo import _pace

    stamps = np.arange(10) * 33_333_333  # 30 Hz
    status = {"estimator": {"predict_ms": {"median": 12.5}}, "carver": {"carve_ms": {"median": 4}}}
    (line,) = _pace(status, stamps)
    assert "estimate 12.5 ms" in line and "carve 4.0 ms" in line and "every 33.3 ms" in line
    assert "slower" not in line
    status["estimator"]["predict_ms"]["median"] = 40.0
    assert "slower than the frames come" in _pace(status, stamps)[0]
    assert _pace({}, stamps) == []  # no status seen: no line


def test_demo_end_to_end(bag, tmp_path):
    from rosbags.highlevel import AnyReader

    from voxpose_core.pipeline import PoseEstimator

    env, mark = marked_env(tmp_path)
    out = tmp_path / "out" / "demo.mcap"
    p = demo(["--bag", str(bag), "--out", str(out)], tmp_path, env)
    stdout, stderr = p.communicate(timeout=120)
    assert p.returncode == 0, stderr + stdout
    assert_no_process_left(mark)
    assert f"frames: {N_FRAMES} in, {N_FRAMES} carved (/voxels), {N_FRAMES} estimated" in stdout
    for what in ("rate:", "latency, replay -> JointState received: median", "mean RMS",
                 "heading", "MPJPE"):
        assert what in stdout, what
    png = out.with_suffix(".png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f"picture: {png}" in stdout
    assert not list(out.parent.glob("*.partial*"))

    want = {names.VOXELS_TOPIC: msgdefs.VOXEL_GRID, names.JOINT_STATES_TOPIC: msgdefs.JOINT_STATE,
            names.JOINTS_TOPIC: msgdefs.POSE_ARRAY,
            names.GT_JOINT_STATES_TOPIC: msgdefs.JOINT_STATE,
            names.GT_JOINTS_TOPIC: msgdefs.POSE_ARRAY}
    stamps = {t: Counter() for t in want}
    angles = {}
    with AnyReader([out]) as ar:
        assert {c.topic: c.msgtype for c in ar.connections} == want
        for conn, _log_time, raw in ar.messages():
            msg = ar.deserialize(raw, conn.msgtype)
            s = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            stamps[conn.topic][s] += 1
            if conn.topic == names.JOINT_STATES_TOPIC:
                assert list(msg.name) == list(names.ANGLE_NAMES)
                angles[s] = np.asarray(msg.position)
    frames = set(int(s) for s in BagReader(bag).joint_states(names.GT_JOINT_STATES_TOPIC)[0])
    assert len(frames) == N_FRAMES
    for t in want:
        assert stamps[t] == Counter({s: 1 for s in frames}), t  # one per frame, same stamps

    est = PoseEstimator.load()
    for s, grid in BagReader(out).voxel_grids(names.VOXELS_TOPIC):
        # 1e-5 rad: the float32 relevance-vector products round with the BLAS thread count
        np.testing.assert_allclose(angles[s], est.predict(grid)[0], rtol=0, atol=1e-5)


@pytest.mark.parametrize("what", ["bag", "model"])
def test_demo_missing_bag_or_model_one_line(what, bag, tmp_path):
    env, mark = marked_env(tmp_path)
    missing = tmp_path / "nope"
    args = ["--bag", str(missing)] if what == "bag" else ["--bag", str(bag), "--model",
                                                           str(missing)]
    p = demo(args + ["--out", str(tmp_path / "o.mcap")], tmp_path, env)
    stdout, stderr = p.communicate(timeout=60)
    assert p.returncode != 0
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and str(missing) in lines[0] and "Traceback" not in stderr, stderr
    assert not (tmp_path / "o.mcap").exists()
    assert_no_process_left(mark)


def test_demo_dead_node_one_line_nothing_left(bag, tmp_path):
    env, mark = marked_env(tmp_path)
    out = tmp_path / "dead.mcap"
    p = demo(["--bag", str(bag), "--out", str(out)], tmp_path, env)
    try:
        end = time.monotonic() + 60
        victim = None
        while victim is None and time.monotonic() < end and p.poll() is None:
            victim = next((pid for pid, cmd in marked_processes(mark).items()
                           if b"voxpose_ros.estimator" in cmd), None)
            time.sleep(0.1)
        assert victim is not None, "the estimator never started"
        time.sleep(2.0)  # let it come up (or be in the middle of the run)
        os.kill(victim, signal.SIGKILL)
        stdout, stderr = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode != 0
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and "the estimator node was killed by signal 9" in lines[0], stderr
    assert not out.exists()
    assert_no_process_left(mark)
