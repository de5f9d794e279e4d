"""Faults of a running suite, with real processes over real DDS (localhost discovery, the random
domain of conftest).

- A camera stops publishing mid-run and comes back: a 5-of-6 carver carves the frames without
  it from 5 views and a 6-of-6 carver drops them (counted); both say so on ``/diagnostics``
  (the camera ERROR while it is gone, the strict carver WARN for its drops) and on
  ``/voxpose/status``, and both go back to carving every camera, and to OK, without a restart.
- The estimator is SIGKILLed under ``voxpose launch`` and restarted by it (``restart:
  on-failure``): the carver and the recorder go on (started once), the recording has
  ``/voxels`` for every frame sent and JointStates before and after the gap.
- The recorder gets SIGTERM while messages flow: the bag is finished (``rosbags`` reads it) and
  holds every message a probe subscriber had received before the signal, in an unbroken run.
  It gets SIGKILL while messages flow: what reads back is an unbroken run from the first
  message (container read by the ``mcap`` library's stream reader, which stops at the torn
  chunk, the messages deserialized by ``rosbags``); what the probe had and the file lacks is
  less than one chunk (plus what was still in flight).

(tests/test_recorder_player.py has the recorder's signals after a finished playback.)
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

from voxpose_core import names  # noqa: E402
from voxpose_core.bag import BagReader  # noqa: E402
from voxpose_core.errors import BagError  # noqa: E402
from voxpose_core.rig import save_rig  # noqa: E402
from test_carver_node import DEMO, Probe, node_env, start_carver, stop  # noqa: E402
from test_launch import pids  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
START_NS = 1_700_000_000_000_000_000
PERIOD_NS = 33_333_333
DISTINCT = 12  # distinct images per camera, looped with new stamps


@pytest.fixture(scope="module")
def camera_frames():
    """The rig and the first DISTINCT frames of the demo bag: [{camera: silhouette}]."""
    reader = BagReader(DEMO)
    out = []
    for fr in reader.frames():
        out.append(fr.silhouettes)
        if len(out) >= DISTINCT:
            break
    return reader.rig(), out


@pytest.fixture()
def probe():
    p = Probe()
    yield p
    p.close()


class Cameras:
    """Publishes the looped demo silhouettes on every camera of the rig, frame i stamped
    START_NS + i * PERIOD_NS."""

    def __init__(self, probe, rig, frames):
        from sensor_msgs.msg import Image

        from voxpose_ros.convert import array_to_image

        self.rig = rig
        self.pubs = {c: probe.publisher(names.silhouette_topic(c), Image) for c in rig.names}
        self.msgs = [{c: array_to_image(f[c], 0, names.optical_frame(c)) for c in rig.names}
                     for f in frames]
        self.sent = 0

    def subscribed(self, n=1) -> bool:
        return all(p.get_subscription_count() >= n for p in self.pubs.values())

    def send(self, count, rate=30.0, without=()) -> list:
        """``count`` frames at ``rate`` Hz, the cameras in ``without`` left out; their stamps."""
        from voxpose_ros.convert import to_time

        stamps, t0 = [], time.monotonic()
        for k in range(count):
            wait = t0 + k / rate - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            stamp = START_NS + self.sent * PERIOD_NS
            for c, m in self.msgs[self.sent % len(self.msgs)].items():
                if c not in without:
                    m.header.stamp = to_time(stamp)
                    self.pubs[c].publish(m)
            stamps.append(stamp)
            self.sent += 1
        return stamps


def stamps_of(msgs) -> list:
    from voxpose_ros.convert import stamp_ns

    return [stamp_ns(m.header.stamp) for m in msgs]


def collapse(seq) -> list:
    """Consecutive repeats folded: [0, 0, 2, 2, 0] -> [0, 2, 0]."""
    return [x for i, x in enumerate(seq) if i == 0 or seq[i - 1] != x]


def is_subsequence(small, big) -> bool:
    it = iter(big)
    return all(any(x == y for y in it) for x in small)


# ---------------------------------------------------------------------- a camera goes away
def test_a_stopped_camera_is_reported_in_diagnostics_and_both_carvers_recover(
        camera_frames, probe, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus as DS
    from std_msgs.msg import String
    from voxpose_msgs.msg import VoxelGrid

    rig, frames = camera_frames
    rig_file = tmp_path / "rig.yaml"
    save_rig(rig, rig_file)
    gone, k5 = "cam5", "/voxels_k5"
    before, gap, after = 10, 30, 20  # frames; the gap is 1 s at 30 Hz
    probe.subscribe(names.VOXELS_TOPIC, VoxelGrid)
    probe.subscribe(k5, VoxelGrid)
    probe.subscribe("/voxpose/status", String, depth=500)
    probe.subscribe("/diagnostics", DiagnosticArray, depth=500)
    cams = Cameras(probe, rig, frames)
    common = dict(rig_file=str(rig_file), stale_frames=5, status_period=0.1)
    strict = start_carver(tmp_path, **common)
    lenient = start_carver(tmp_path, name="carver_k5", remap=[(names.VOXELS_TOPIC, k5)],
                           min_views=5, **common)
    try:
        probe.wait_for(lambda: cams.subscribed(2) and
                       probe.subs[names.VOXELS_TOPIC].get_publisher_count() and
                       probe.subs[k5].get_publisher_count(), what="both carvers")
        first = cams.send(before)  # the first carve builds the lookup tables (~1 s)
        probe.wait_for(lambda: len(probe.got[k5]) >= before and
                       len(probe.got[names.VOXELS_TOPIC]) >= before, what="the first grids")
        time.sleep(0.3)  # a few status periods with every camera there
        outage = cams.send(gap, without={gone})
        back = cams.send(after)
        probe.wait_for(lambda: set(back) <= set(stamps_of(probe.got[k5])) and
                       set(back) <= set(stamps_of(probe.got[names.VOXELS_TOPIC])),
                       what="the grids after the camera came back")
        n_diag = len(probe.got["/diagnostics"])
        probe.wait_for(lambda: len(probe.got["/diagnostics"]) >= n_diag + 8,
                       what="diagnostics after the last frame")  # 4 periods of each carver
        assert strict.poll() is None and lenient.poll() is None  # never restarted
    finally:
        log_strict = stop(strict, tmp_path)
        log_k5 = stop(lenient, tmp_path, "carver_k5")

    # /voxels: every frame from 5 of 6; only the frames with all 6 from the strict carver
    assert stamps_of(probe.got[k5]) == first + outage + back
    assert stamps_of(probe.got[names.VOXELS_TOPIC]) == first + back

    def history(node):
        """[(status name -> DiagnosticStatus)] of one node's arrays, in order."""
        return [{s.name: s for s in a.status} for a in probe.got["/diagnostics"]
                if any(s.name == f"voxpose {node}" for s in a.status)]

    for node in ("carver", "carver_k5"):
        h = history(node)
        assert len(h) >= 20, (node, len(h))  # ~10 Hz over > 2 s: the node stayed responsive
        cam = [d[f"voxpose {node}: {gone}"] for d in h]
        levels = collapse([s.level for s in cam])
        # OK while it sends, ERROR once it is missing from stale_frames frames, OK again
        assert is_subsequence([DS.OK, DS.ERROR, DS.OK], levels), (node, levels)
        assert cam[-1].level == DS.OK and cam[-1].message.endswith("Hz")
        assert any("missing from 5 or more frames in a row" in s.message for s in cam)
        final = {kv.key: kv.value for kv in cam[-1].values}
        assert int(final["missing"]) == gap
        assert int(final["received"]) == before + after
        for other in rig.names[:-1]:  # the others are never reported stopped
            assert all(d[f"voxpose {node}: {other}"].level != DS.ERROR for d in h), other
            last = {kv.key: kv.value for kv in h[-1][f"voxpose {node}: {other}"].values}
            assert (int(last["received"]), int(last["missing"])) == (before + gap + after, 0)
        me = [d[f"voxpose {node}"] for d in h]
        values = {kv.key: kv.value for kv in me[-1].values}
        assert me[-1].level == DS.OK
        if node == "carver_k5":  # degraded, not failing: never a WARN for itself
            assert all(s.level == DS.OK for s in me), [s.message for s in me if s.level]
            assert (values["carved"], values["partial"], values["dropped"]) == (
                str(before + gap + after), str(gap), "0")
            assert values["min_views"] == "5"
        else:  # the drops are reported while they happen, and the WARN clears
            warned = [s.message for s in me if s.level == DS.WARN]
            assert warned and all("incomplete frames since the last period" in m
                                  for m in warned)
            assert sum(int(m.split()[1]) for m in warned) == gap  # "dropped N incomplete ..."
            assert (values["carved"], values["partial"], values["dropped"]) == (
                str(before + after), "0", str(gap))
            assert values["min_views"] == "6"

    status = {n: probe.status(n) for n in ("carver", "carver_k5")}
    assert status["carver"]["dropped"] == gap and status["carver"]["carved"] == before + after
    assert status["carver_k5"]["partial"] == gap and status["carver_k5"]["dropped"] == 0
    for s in status.values():
        assert s["cameras"][gone]["missing"] == gap and s["cameras"][gone]["rate_hz"] > 0
    assert f"camera {gone}: missing from 5 frames in a row; carving with 5 of 6" in log_k5
    assert f"camera {gone}: missing from 5 frames in a row; frames are dropped" in log_strict
    for log in (log_strict, log_k5):
        assert f"camera {gone}: back in the frames" in log and "Traceback" not in log


# ---------------------------------------------------------------------- the estimator dies
def test_killed_estimator_is_restarted_and_carver_and_recorder_go_on(camera_frames, probe,
                                                                     tmp_path):
    import yaml
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    rig, frames = camera_frames
    rig_file = tmp_path / "rig.yaml"
    save_rig(rig, rig_file)
    out = tmp_path / "faults.mcap"
    quiet = {"summary_period": 0.0, "status_period": 0.25}
    config = {"stop_timeout": 10.0, "env": {"OPENBLAS_NUM_THREADS": "1"}, "nodes": [
        {"name": "carver", "module": "voxpose_ros.carver", "restart": "never",
         # timeout_ms: a frame waits for its last camera (the test's publisher is not
         # real-time on a loaded machine) instead of being dropped: every frame is carved
         "parameters": {"rig_file": str(rig_file), "queue_depth": 100, "timeout_ms": 3000.0,
                        **quiet}},
        {"name": "estimator", "module": "voxpose_ros.estimator", "restart": "on-failure",
         "max_restarts": 1, "restart_delay": 0.5,
         "parameters": {"queue_depth": 1000, **quiet}},
        {"name": "recorder", "module": "voxpose_ros.recorder", "restart": "never",
         "parameters": {"output": str(out), "topics": [names.VOXELS_TOPIC,
                                                       names.JOINT_STATES_TOPIC],
                        "chunk_size": 4096}}]}  # small chunks: the test reads it meanwhile
    cfg = tmp_path / "launch.yaml"
    cfg.write_text(yaml.safe_dump(config, sort_keys=False))
    status_log = []  # (receipt time, status) of the estimator
    probe.subscribe(names.JOINT_STATES_TOPIC, JointState, depth=500)
    probe.node.create_subscription(
        String, "/voxpose/status",
        lambda m: status_log.append((time.monotonic(), m.data)) if '"estimator"' in m.data
        else None, 50)
    cams = Cameras(probe, rig, frames)

    def recorded() -> dict:
        """Topic -> the stamps of /voxels and /joint_states in the recording so far (its
        finished chunks)."""
        topics = (names.VOXELS_TOPIC, names.JOINT_STATES_TOPIC)
        try:
            r = BagReader(out, recover=True, require_rig=False)
            return {t: set(s for _t, s, _m in r.messages([t])) if t in r.topics() else set()
                    for t in topics}
        except (OSError, BagError):  # not created yet, or no header yet
            return {t: set() for t in topics}

    env = {**node_env(tmp_path), "PYTHONPATH": str(REPO)}
    launch_log = tmp_path / "launch.log"
    launch = subprocess.Popen([sys.executable, "-m", "voxpose_core.cli", "launch", "--config",
                               str(cfg)], env=env, stdout=open(launch_log, "w"),
                              stderr=subprocess.STDOUT, cwd=tmp_path)
    log_text = lambda: launch_log.read_text()  # noqa: E731
    try:
        probe.wait_for(lambda: all(f"{n}: started (pid" in log_text() for n in
                                   ("carver", "estimator", "recorder")), what="the nodes")
        lines = log_text().splitlines(True)
        first_pids = {x.split("]")[1].split(":")[0].strip(): p
                      for x, p in zip([x for x in lines if "started (pid" in x], pids(lines))}
        n = probe.node
        probe.wait_for(lambda: cams.subscribed(1) and n.count_subscribers(names.VOXELS_TOPIC) >= 2
                       and n.count_publishers(names.JOINT_STATES_TOPIC) >= 1
                       and n.count_subscribers(names.JOINT_STATES_TOPIC) >= 2 and status_log,
                       timeout=60, what="carver, estimator and recorder on the graph")
        got = lambda: set(stamps_of(probe.got[names.JOINT_STATES_TOPIC]))  # noqa: E731
        # warm-up: the first carve builds the lookup tables, and the endpoints the probe does
        # not see (estimator -> recorder, carver -> recorder) match: the count_subscribers
        # above only says that the recorder's subscriptions exist, not that the carver's and
        # estimator's writers know them, so frames are sent until both topics of them are in
        # the recording (then every later message is delivered: reliable, volatile)
        w = resume(cams, got, recorded, "no /voxels and JointState recorded at the start",
                   topics=(names.VOXELS_TOPIC, names.JOINT_STATES_TOPIC))
        a = cams.send(20, rate=15.0)
        probe.wait_for(lambda: set(a) <= got(), what="the JointStates of the first frames")

        os.kill(first_pids["estimator"], signal.SIGKILL)
        killed_at = time.monotonic()
        b = cams.send(10, rate=15.0)  # the estimator is down (restart_delay 0.5 s + start-up)
        probe.wait_for(lambda: any(t > killed_at + 0.2 for t, _ in status_log), timeout=60,
                       what="the restarted estimator's status")
        c = resume(cams, got, recorded, "no JointState recorded after the restart")
        d = cams.send(20, rate=15.0)
        probe.wait_for(lambda: set(d) <= got(), what="the JointStates after the restart")
        time.sleep(0.5)  # the recorder takes the last messages
        launch.send_signal(signal.SIGINT)
        launch.wait(timeout=60)
    finally:
        if launch.poll() is None:
            launch.kill()
            launch.wait()
    text = log_text()
    assert "[launch] estimator: killed by signal 9" in text
    assert "[launch] estimator: restarting in 0.5 s (1 of 1)" in text
    assert text.count("estimator: started (pid") == 2
    assert text.count("carver: started (pid") == 1 and text.count("recorder: started (pid") == 1
    assert "carver: stopped (code 0)" in text and "recorder: stopped (code 0)" in text
    assert launch.returncode == 1  # a node failed (the kill), as the supervisor reports it

    reader = BagReader(out, require_rig=False)  # finished by the recorder's SIGINT
    assert not reader.truncated
    voxels = [s for s, _g in reader.voxel_grids(names.VOXELS_TOPIC)]
    joint_states = list(reader.joint_states(names.JOINT_STATES_TOPIC)[0])
    sent = a + b + c + d
    assert voxels[-len(sent):] == sent  # /voxels throughout: the carver never noticed
    assert set(voxels) <= set(w + sent) and voxels == sorted(voxels)
    assert set(a) <= set(joint_states) and set(d) <= set(joint_states)  # before and after
    assert b[0] not in joint_states  # the gap is real: no estimator at that moment
    assert len(joint_states) == len(set(joint_states)) < len(w + sent)
    # in stamp order across the restart: each estimator publishes in stamp order, and the
    # recorder logs a topic's messages in the order it takes them (a NACKed, resent first
    # message of the restarted estimator is not logged before the ones after it)
    assert joint_states == sorted(joint_states)


def resume(cams, got, recorded, what, topics=(names.JOINT_STATES_TOPIC,),
           timeout=40.0) -> list:
    """Frames sent, 3 at a time, until JointStates of them reach the probe and messages of
    them on every topic of ``topics`` reach the recording (the estimator may be starting, or
    endpoints still matching)."""
    sent, end = [], time.monotonic() + timeout
    while not (set(sent) & got() and all(set(sent) & s for t, s in recorded().items()
                                          if t in topics)):
        assert time.monotonic() < end, what
        sent += cams.send(3, rate=15.0)
        time.sleep(0.2)
    return sent


# ---------------------------------------------------------------------- the recorder dies
class Flow:
    """A thread that publishes JointStates (seq in the stamp) at ``rate`` Hz, and a 640x480
    silhouette every ``image_every`` of them, until stopped."""

    def __init__(self, probe, rate=200.0, image_every=0):
        from sensor_msgs.msg import Image, JointState

        from voxpose_ros.convert import array_to_image, joint_state_msg

        self.js = probe.publisher(names.JOINT_STATES_TOPIC, JointState, depth=1000)
        self.img = probe.publisher(names.silhouette_topic("cam0"), Image, depth=100)
        self.js_msg = lambda i: joint_state_msg(np.full(42, i * 1e-3), START_NS + i * 10**6)
        sil = np.zeros((480, 640), np.uint8)
        sil[100:300, 200:400] = 255
        self.img_msg = lambda i: array_to_image(sil, START_NS + i * 10**6, "cam0_optical")
        self.rate, self.image_every = rate, image_every
        self.sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        t0 = time.monotonic()
        while not self._stop.is_set():
            wait = t0 + self.sent / self.rate - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            self.js.publish(self.js_msg(self.sent))
            if self.image_every and self.sent % self.image_every == 0:
                self.img.publish(self.img_msg(self.sent))
            self.sent += 1

    def start(self):
        self._thread.start()

    def stop(self):
        self._stop.set()
        self._thread.join(timeout=5)


def seq_of(stamp: int) -> int:
    return (stamp - START_NS) // 10**6


def start_recorder(tmp_path, out, topics, chunk_size):
    from test_recorder_player import start, write_params

    params = write_params(tmp_path / "recorder.yaml", "recorder", {
        "output": str(out), "topics": topics, "chunk_size": chunk_size, "qos_depth": 1000,
        "discovery_period": 0.2})
    return start("voxpose_ros.recorder", ["--ros-args", "--params-file", str(params)],
                 tmp_path, "recorder.log")


def watch(probe, topics):
    """(monotonic receipt time, topic, stamp, serialized size) of every message on topics."""
    from rclpy.serialization import serialize_message

    from voxpose_ros import qos
    from voxpose_ros.convert import stamp_ns

    seen = []
    for topic, cls in topics.items():
        probe.node.create_subscription(
            cls, topic, lambda m, t=topic: seen.append(
                (time.monotonic(), t, stamp_ns(m.header.stamp), len(serialize_message(m)))),
            qos.stream_qos(1000))
    return seen


def test_recorder_sigterm_under_flow_keeps_every_message_received_before(probe, tmp_path):
    from rosbags.highlevel import AnyReader
    from sensor_msgs.msg import Image, JointState

    out = tmp_path / "term.mcap"
    img_topic = names.silhouette_topic("cam0")
    topics = {names.JOINT_STATES_TOPIC: JointState, img_topic: Image}
    seen = watch(probe, topics)
    flow = Flow(probe, rate=200.0, image_every=7)  # ~29 images/s of 300 KB
    rec = start_recorder(tmp_path, out, list(topics), chunk_size=1 << 20)
    try:
        probe.wait_for(lambda: flow.js.get_subscription_count() >= 2 and
                       flow.img.get_subscription_count() >= 2, what="the recorder")
        flow.start()
        probe.wait_for(lambda: flow.sent > 400, what="two seconds of messages")
        rec.send_signal(signal.SIGTERM)
        t_signal = time.monotonic()
        code = rec.wait(timeout=20)
        time.sleep(0.3)
    finally:
        flow.stop()
        if rec.poll() is None:
            rec.kill()
    assert code == 0
    before = {(t, s) for r, t, s, _n in seen if r < t_signal}
    assert len(before) > 400

    reader = BagReader(out, require_rig=False)  # summary and footer: a finished bag
    assert not reader.truncated
    in_file = {(t, s) for t, s, _m in reader.messages()}
    missing = before - in_file
    assert not missing, sorted(missing)[:5]
    for topic in topics:  # an unbroken run from the first message
        seqs = sorted(seq_of(s) for t, s in in_file if t == topic)
        step = 1 if topic == names.JOINT_STATES_TOPIC else 7
        assert seqs == list(range(0, seqs[-1] + 1, step)), topic
    with AnyReader([out]) as ar:  # the independent reader agrees, message by message
        assert sum(c.msgcount for c in ar.connections) == len(in_file)
        n = 0
        for conn, _t, raw in ar.messages():
            msg = ar.deserialize(raw, conn.msgtype)
            i = seq_of(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
            if conn.topic == names.JOINT_STATES_TOPIC:
                np.testing.assert_allclose(msg.position, np.full(42, i * 1e-3))
            else:
                assert (msg.width, msg.height, int(np.asarray(msg.data).sum() // 255)) == (
                    640, 480, 200 * 200)
            n += 1
    assert n == len(in_file)


def read_torn_mcap(path):
    """(topic, stamp, message) of every message of an MCAP file whose end is torn off: the
    container read by the ``mcap`` library's stream reader up to the first incomplete record,
    each message deserialized by ``rosbags`` from the schema in the file."""
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.EMPTY)
    schemas, channels, out = {}, {}, []
    records, error = StreamReader(str(path), skip_magic=False).records, None
    while True:
        try:
            rec = next(records)
        except StopIteration:
            break
        except Exception as e:  # the torn chunk at the end (EndOfFile, a short record)
            error = e
            break
        if isinstance(rec, Schema):
            schemas[rec.id] = rec
            store.register(_types_of(rec, get_types_from_msg))
        elif isinstance(rec, Channel):
            channels[rec.id] = rec
        elif isinstance(rec, Message):
            ch = channels[rec.channel_id]
            msg = store.deserialize_cdr(rec.data, schemas[ch.schema_id].name)
            out.append((ch.topic, msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec,
                        msg))
    return out, error


def _types_of(schema, get_types_from_msg) -> dict:
    """The types of one ros2msg schema text (the main type and the ``MSG:`` dependencies)."""
    types = {}
    parts = schema.data.decode().split("=" * 80 + "\n")
    types.update(get_types_from_msg(parts[0], schema.name))
    for part in parts[1:]:
        head, _, body = part.partition("\n")
        name = head.removeprefix("MSG: ").strip()
        if "/" in name and "/msg/" not in name:
            name = name.replace("/", "/msg/")
        types.update(get_types_from_msg(body, name))
    return types


def test_recorder_sigkill_under_flow_reads_back_up_to_the_last_chunk(probe, tmp_path):
    from sensor_msgs.msg import JointState

    chunk = 65536
    out = tmp_path / "kill.mcap"
    seen = watch(probe, {names.JOINT_STATES_TOPIC: JointState})
    flow = Flow(probe, rate=200.0)  # ~1.6 KB messages: a chunk every ~0.2 s
    rec = start_recorder(tmp_path, out, [names.JOINT_STATES_TOPIC], chunk_size=chunk)
    try:
        probe.wait_for(lambda: flow.js.get_subscription_count() >= 2, what="the recorder")
        flow.start()
        probe.wait_for(lambda: flow.sent > 530, what="2.6 seconds of messages")  # mid-chunk
        rec.kill()
        t_kill = time.monotonic()
        rec.wait(timeout=10)
    finally:
        flow.stop()
        if rec.poll() is None:
            rec.kill()
    before = {s: n for r, _t, s, n in seen if r < t_kill}
    in_flight = sum(n for r, _t, _s, n in seen if t_kill - 0.2 <= r < t_kill)
    with pytest.raises(BagError, match="recover=True"):
        BagReader(out, require_rig=False)

    msgs, error = read_torn_mcap(out)
    assert error is not None  # it did stop at a torn record: the file was not finished
    stamps = [s for _t, s, _m in msgs]
    assert len(stamps) > 100
    assert [seq_of(s) for s in stamps] == list(range(len(stamps)))  # from the first, no gap
    for _t, s, m in msgs:
        np.testing.assert_allclose(m.position, np.full(42, seq_of(s) * 1e-3))
        assert list(m.name) == list(names.ANGLE_NAMES)
    recovered = [s for _t, s, _m in BagReader(out, recover=True, require_rig=False).messages()]
    assert recovered == stamps  # our reader's recovery agrees with the mcap library
    assert set(stamps) <= set(before)
    lost = sum(n for s, n in before.items() if s not in set(stamps))
    assert lost < chunk + in_flight, (lost, chunk, in_flight)  # the open chunk, no more
