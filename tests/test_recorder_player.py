"""The player and recorder nodes as real processes over real DDS (localhost discovery, the
random domain of conftest), and the parameter handling of voxpose_ros.runtime.

A small bag (2 cameras of 64x48 silhouettes and the ground-truth JointState, 10 frames) is
played by the player node and recorded by the recorder node; the recording must hold every
message, byte for byte, readable by the independent ``rosbags`` library after a SIGTERM, and
up to its last finished chunk after a SIGKILL.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

from voxpose_core import msgdefs, names  # noqa: E402
from voxpose_core.bag import BagReader, BagWriter  # noqa: E402
from voxpose_core.errors import BagError  # noqa: E402
from voxpose_core.rig import circular_rig, rig_to_yaml_text  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
N_FRAMES = 10
START_NS = 1_700_000_000_000_000_000
PERIOD_NS = 33_333_333
CAMS = ("cam0", "cam1")


def silhouette(cam: int, f: int) -> np.ndarray:
    img = np.zeros((48, 64), np.uint8)
    img[8 + cam:40, 10 + 2 * f:30 + 2 * f] = 255
    return img


@pytest.fixture(scope="module")
def bag_in(tmp_path_factory):
    path = tmp_path_factory.mktemp("bags") / "in.mcap"
    rig = circular_rig(2, width=64, height=48)
    with BagWriter(path, chunk_size=8192) as bag:
        bag.add_rig(rig_to_yaml_text(rig))
        for f in range(N_FRAMES):
            t = START_NS + f * PERIOD_NS
            for i, cam in enumerate(CAMS):
                bag.write_image(names.silhouette_topic(cam), t, names.optical_frame(cam),
                                silhouette(i, f))
            bag.write_joint_state(names.GT_JOINT_STATES_TOPIC, t, names.ANGLE_NAMES,
                                  np.linspace(-1, 1, 42) * (f + 1) / N_FRAMES)
    return path


def node_env(tmp_path) -> dict:
    env = dict(os.environ)  # ROS_DOMAIN_ID and the localhost discovery range of conftest
    env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    env["ROS_LOG_DIR"] = str(tmp_path / "ros_log")
    env["PYTHONUNBUFFERED"] = "1"
    return env


def start(module: str, args, tmp_path, log_name: str, **env) -> subprocess.Popen:
    log = open(tmp_path / log_name, "wb")
    return subprocess.Popen([sys.executable, "-m", module, *args],
                            env={**node_env(tmp_path), **env}, stdout=log,
                            stderr=subprocess.STDOUT, cwd=tmp_path)


def run(module: str, args, tmp_path, timeout=30) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", module, *args], env=node_env(tmp_path),
                          capture_output=True, text=True, timeout=timeout, cwd=tmp_path)


def write_params(path: Path, node: str, params: dict) -> Path:
    import yaml

    path.write_text(yaml.safe_dump({node: {"ros__parameters": params}}))
    return path


def record_and_play(bag_in, tmp_path, chunk_size: int):
    """Start the recorder (from a parameter file), play the bag into it, wait for the player;
    returns the running recorder and the output path."""
    out = tmp_path / "out.mcap"
    params = write_params(tmp_path / "recorder.yaml", "recorder", {
        "output": str(out), "chunk_size": chunk_size, "compression": "zstd",
        "discovery_period": 0.2, "chunk_sise": 1})  # a typo: warned about, ignored
    rec = start("voxpose_ros.recorder", ["--ros-args", "--params-file", str(params)], tmp_path,
                "recorder.log")
    try:
        player = run("voxpose_ros.player",
                     ["--ros-args", "-p", f"bag:={bag_in}", "-p", "rate:=4",
                      "-p", "wait_for_subscribers:=1", "-p", "wait_timeout:=15.0"], tmp_path)
        assert player.returncode == 0, player.stderr
        assert f"done: {N_FRAMES * 3} messages sent" in player.stderr
        assert "playing without" not in player.stderr  # the recorder was there from the start
    except BaseException:
        rec.kill()
        rec.wait()
        raise
    return rec, out


def original_messages(bag_in):
    return {(t, msg_stamp): data for t, msg_stamp, data in _stamped(bag_in, recover=False)}


def _stamped(path, recover):
    r = BagReader(path, recover=recover, require_rig=False)
    for (topic, _type, log_time, _pt, data), (_t, stamp, _m) in zip(r.raw_messages(),
                                                                    r.messages()):
        yield topic, stamp, data


# ---------------------------------------------------------------------- processes over DDS
def test_sigterm_recording_holds_every_message_readable_by_rosbags(bag_in, tmp_path):
    from rosbags.highlevel import AnyReader

    rec, out = record_and_play(bag_in, tmp_path, chunk_size=16384)
    time.sleep(0.3)
    rec.send_signal(signal.SIGTERM)
    assert rec.wait(timeout=15) == 0
    log = (tmp_path / "recorder.log").read_text()
    assert f"recording every contract topic to {out}" in log  # the parameter file was read
    assert f"parameter file {tmp_path / 'recorder.yaml'}: 'chunk_sise' is not a parameter of " \
           f"node recorder; ignored" in log
    assert f"wrote {N_FRAMES * 3} messages on 3 topics" in log

    want = original_messages(bag_in)
    reader = BagReader(out)  # finished (summary and footer), the rig attached from /rig
    assert not reader.truncated
    assert reader.rig_yaml() == BagReader(bag_in).rig_yaml()
    got = {(t, s): d for t, s, d in _stamped(out, recover=False)}
    assert got == want  # every message, the very bytes that were played

    with AnyReader([out]) as ar:
        types = {c.topic: c.msgtype for c in ar.connections}
        assert types == {names.silhouette_topic(c): msgdefs.IMAGE for c in CAMS} | {
            names.GT_JOINT_STATES_TOPIC: msgdefs.JOINT_STATE}
        for c in ar.connections:
            assert c.msgdef.data == msgdefs.full_definition(c.msgtype)
        counts = Counter()
        for conn, _log_time, raw in ar.messages():
            msg = ar.deserialize(raw, conn.msgtype)
            f = (msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec - START_NS) // PERIOD_NS
            counts[conn.topic] += 1
            if conn.msgtype == msgdefs.IMAGE:
                cam = CAMS.index(conn.topic.split("/")[2])
                np.testing.assert_array_equal(np.asarray(msg.data).reshape(48, 64),
                                              silhouette(cam, f))
            else:
                assert list(msg.name) == list(names.ANGLE_NAMES)
                np.testing.assert_allclose(msg.position, np.linspace(-1, 1, 42) * (f + 1) / 10)
    assert counts == {t: N_FRAMES for t in types}


def test_sigkill_recording_recovers_up_to_the_last_chunk(bag_in, tmp_path):
    chunk = 4096
    rec, out = record_and_play(bag_in, tmp_path, chunk_size=chunk)
    time.sleep(0.5)
    rec.kill()
    rec.wait(timeout=10)
    with pytest.raises(BagError, match="recover=True"):
        BagReader(out)
    want = original_messages(bag_in)
    got = {(t, s): d for t, s, d in _stamped(out, recover=True)}
    assert BagReader(out, recover=True).truncated
    assert set(got) <= set(want) and all(got[k] == want[k] for k in got)
    # only the open chunk is lost: less than chunk_size bytes of messages
    lost = sum(len(want[k]) for k in set(want) - set(got))
    assert len(got) > 0 and lost < chunk, (len(got), len(want), lost)


def test_looping_player_latched_rig_for_a_late_recorder_and_topic_selection(bag_in, tmp_path):
    """The player loops until stopped; a recorder started after the player published /rig
    still gets it (transient local) and records only the topic it was given (and runs on the
    EventsExecutor)."""
    gt = names.GT_JOINT_STATES_TOPIC
    player = start("voxpose_ros.player", [
        "--ros-args", "-p", f"bag:={bag_in}", "-p", "rate:=4.0", "-p", "loop:=true",
        "-p", "wait_for_subscribers:=1", "-p", "wait_topics:=[/ground_truth/*]",
        "-p", "wait_timeout:=20.0"], tmp_path, "player.log")
    out = tmp_path / "loop.mcap"
    try:
        time.sleep(1.5)  # the player is up and has published /rig
        rec = start("voxpose_ros.recorder", ["--ros-args", "-p", f"output:={out}",
                                             "-p", f"topics:=[{gt}]"], tmp_path, "rec.log",
                    VOXPOSE_EXECUTOR="events")  # the other executor of runtime
        try:
            time.sleep(3.0)
            player.send_signal(signal.SIGINT)
            assert player.wait(timeout=15) == 0
            time.sleep(0.3)
            rec.send_signal(signal.SIGTERM)
            assert rec.wait(timeout=15) == 0
        finally:
            if rec.poll() is None:
                rec.kill()
    finally:
        if player.poll() is None:
            player.kill()
    r = BagReader(out)  # the rig came from the latched /rig
    assert r.rig_yaml() == BagReader(bag_in).rig_yaml()
    assert r.topics() == {gt: msgdefs.JOINT_STATE}
    want = {d for t, _s, d in _stamped(bag_in, recover=False) if t == gt}
    got = [d for t, _s, d in _stamped(out, recover=False)]
    assert len(got) > 2 * N_FRAMES  # more than two passes
    assert set(got) == want  # the same messages again and again


def test_definitions_of_installed_types_are_composed_like_the_bundled_ones():
    from voxpose_ros.recorder import ament_definition, contract_type, definition_of

    for t in (msgdefs.IMAGE, msgdefs.JOINT_STATE, msgdefs.CAMERA_INFO, msgdefs.POSE_ARRAY):
        assert ament_definition(t) == msgdefs.full_definition(t)
        assert definition_of(t) is None  # BagWriter has it
    assert "string data" in definition_of("std_msgs/msg/String")
    assert contract_type("/cameras/c_1/silhouette") == msgdefs.IMAGE
    assert contract_type("/cameras/c_1/camera_info") == msgdefs.CAMERA_INFO
    assert contract_type("/voxels") == msgdefs.VOXEL_GRID and contract_type("/chatter") is None


def test_bad_parameters_are_refused_with_a_clear_line(tmp_path, bag_in):
    bad = write_params(tmp_path / "bad.yaml", "recorder", {"chunk_size": "big",
                                                           "output": str(tmp_path / "x.mcap")})
    r = run("voxpose_ros.recorder", ["--ros-args", "--params-file", str(bad)], tmp_path)
    assert r.returncode == 2
    assert f"parameter file {bad}: parameter 'chunk_size' must be an integer, got string " \
           f"'big'" in r.stderr
    assert "Traceback" not in r.stderr

    broken = tmp_path / "broken.yaml"
    broken.write_text("recorder:\n  ros__parameters:\n    output: [unclosed\n")
    r = run("voxpose_ros.recorder", ["--params-file", str(broken)], tmp_path)
    assert r.returncode == 2 and f"parameter file {broken}: not valid YAML" in r.stderr

    r = run("voxpose_ros.recorder", ["--ros-args", "-p", "output:=/nonexistent/dir/o.mcap"],
            tmp_path)
    assert r.returncode == 2 and "/nonexistent/dir/o.mcap: cannot create bag" in r.stderr

    r = run("voxpose_ros.player", ["--ros-args", "-p", f"bag:={bag_in}", "-p", "rate:=-1"],
            tmp_path)
    assert r.returncode == 2 and "parameter 'rate' must be >= 0" in r.stderr

    r = run("voxpose_ros.player", ["--ros-args", "-p", f"bag:={tmp_path / 'none.mcap'}"],
            tmp_path)
    assert r.returncode == 2 and "none.mcap: no such file" in r.stderr


# ---------------------------------------------------------------------- in-process pieces
def test_params_file_sections_wildcards_and_precedence(tmp_path):
    from voxpose_ros.runtime import load_params_file

    f = tmp_path / "p.yaml"
    f.write_text("/**:\n  ros__parameters:\n    rate: 1\n    loop: true\n"
                 "player:\n  ros__parameters:\n    rate: 2.5\n    qos: {depth: 7}\n"
                 "/ns:\n  recorder:\n    ros__parameters:\n      output: a.mcap\n")
    params, own = load_params_file(f, "player")
    assert params == {"rate": 2.5, "loop": True, "qos.depth": 7} and own == {"rate",
                                                                               "qos.depth"}
    assert load_params_file(f, "recorder", "/ns")[0] == {"rate": 1, "loop": True,
                                                         "output": "a.mcap"}
    assert load_params_file(f, "recorder")[0] == {"rate": 1, "loop": True}


def test_overrides_are_coerced_or_refused_by_the_default_type():
    from voxpose_ros.runtime import ParameterError, _coerce

    assert _coerce("rate", 1.0, 2, "f") == 2.0 and isinstance(_coerce("rate", 1.0, 2, "f"), float)
    assert _coerce("topics", [""], ["/a", "/b"], "f") == ["/a", "/b"]
    with pytest.raises(ParameterError, match="'loop' must be a bool, got integer 1"):
        _coerce("loop", False, 1, "f")
    with pytest.raises(ParameterError, match="'n' must be an integer, got double 1.5"):
        _coerce("n", 3, 1.5, "f")


def test_parse_args_takes_out_params_files_and_overrides():
    from voxpose_ros.runtime import parse_args

    a = parse_args(["--params-file", "a.yaml", "--ros-args", "-r", "__node:=rec2",
                    "--params-file", "b.yaml", "-p", "rate:=0.5", "-p", "topics:=[/a]",
                    "--log-level", "warn", "--", "extra"])
    assert a.params_files == ["a.yaml", "b.yaml"] and a.node_name == "rec2"
    assert a.overrides == {"rate": 0.5, "topics": ["/a"]}
    assert a.ros_args == ["-r", "__node:=rec2", "--log-level", "warn"] and a.rest == ["extra"]


def test_playback_schedule_rate_order_and_loop_gap():
    from voxpose_ros.player import Schedule

    s = Schedule(2.0)
    times = [10, 10, 2_000_000_010, 1_000_000_010]  # the third is out of order
    assert [s.due(t) for t in times] == [0.0, 0.0, 1.0, 1.0]
    s.next_pass()  # 3 distinct times over 2 s: the gap is 1 s of log time, 0.5 s at rate 2
    assert [s.due(t) for t in (10, 1_000_000_010)] == [1.5, 2.0]
    fast = Schedule(0)
    assert [fast.due(t) for t in (5, 9)] == [0.0, 0.0]
    fast.next_pass()
    assert fast.due(5) == 0.0


def test_environment_defaults_are_set_only_when_unset():
    from voxpose_ros.runtime import fastdds_profile, prepare_environment

    env = prepare_environment({})
    assert env["AMENT_PREFIX_PATH"] == sys.prefix
    assert env["FASTDDS_DEFAULT_PROFILES_FILE"] == str(REPO / "config" / "fastdds.xml")
    assert fastdds_profile() == REPO / "config" / "fastdds.xml"
    mine = {"FASTDDS_DEFAULT_PROFILES_FILE": "/my.xml", "AMENT_PREFIX_PATH": "/opt/ros"}
    assert prepare_environment(dict(mine)) == mine
