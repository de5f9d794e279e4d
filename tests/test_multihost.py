"""The pipeline across two "hosts": network namespaces joined by a veth pair.

Namespace A (10.77.0.1/24) runs the player and the carver, namespace B (10.77.0.2/24) the
estimator and the recorder; each has only its loopback and its end of the veth, no route out,
so nothing can leave the machine. Every process uses ``config/fastdds_multihost.xml`` (UDPv4
with large socket buffers between hosts, shared memory within one) with
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and
``ROS_STATIC_PEERS`` = the other namespace's address (docs/DEPLOYMENT.md). Checked: every frame
of a 12-frame cut of the demo bag comes out of B's recorder as one VoxelGrid and one JointState
with the frame's stamp, and the bytes really crossed the veth (its counters hold at least the
recorded /voxels payload, twice: the estimator and the recorder): shared memory is not used
across the namespaces.

Skipped, with the reason, when not root or when network namespaces or veth pairs cannot be
made (CI containers).
"""

from __future__ import annotations

import functools
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("rclpy")

from voxpose_core import names  # noqa: E402
from voxpose_core.bag import BagReader  # noqa: E402
from voxpose_ros import runtime  # noqa: E402
from test_carver_node import cut_bag  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
PROFILE = REPO / "config" / "fastdds_multihost.xml"
N_FRAMES = 12
ADDR = {"a": "10.77.0.1", "b": "10.77.0.2"}

# Run in namespace B: reports what it sees of the graph, every /joint_states stamp and every
# /voxpose/status (A's carver's too), one JSON object a line, until stdin closes.
WATCHER = r"""
import json, sys, threading
from voxpose_ros import qos, runtime
from sensor_msgs.msg import JointState
from std_msgs.msg import String
lock = threading.Lock()
def say(**kw):
    with lock:
        sys.stdout.write(json.dumps(kw) + "\n")
        sys.stdout.flush()
spun = runtime.ThreadedNode("multihost_watcher")
n = spun.node
n.create_subscription(JointState, "/joint_states", lambda m: say(
    js=m.header.stamp.sec * 10**9 + m.header.stamp.nanosec), qos.stream_qos(100))
n.create_subscription(String, "/voxpose/status", lambda m: say(status=json.loads(m.data)),
                      qos.stream_qos(20))
done = threading.Event()
threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True).start()
while not done.wait(0.2):
    say(voxels_pubs=n.count_publishers("/voxels"), voxels_subs=n.count_subscribers("/voxels"),
        js_pubs=n.count_publishers("/joint_states"))
spun.close()
"""


def sh(*cmd, check=True):
    return subprocess.run(list(cmd), capture_output=True, text=True, check=check, timeout=20)


@pytest.fixture()
def netns():
    """Two namespaces joined by a veth pair: {"a": (ns, dev), "b": (ns, dev)}; removed after."""
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root")
    if shutil.which("ip") is None:
        pytest.skip("iproute2 ('ip') is not installed")
    tag = f"{os.getpid() % 100000}"
    spaces = {k: (f"vxp{tag}{k}", f"vxp{tag}{k}0") for k in ("a", "b")}
    made = []
    try:
        for k, (ns, _dev) in spaces.items():
            r = sh("ip", "netns", "add", ns, check=False)
            if r.returncode:
                pytest.skip(f"cannot create a network namespace: {r.stderr.strip()}")
            made.append(ns)
        (na, da), (nb, db) = spaces["a"], spaces["b"]
        r = sh("ip", "link", "add", da, "type", "veth", "peer", "name", db, check=False)
        if r.returncode:
            pytest.skip(f"cannot create a veth pair: {r.stderr.strip()}")
        for k, (ns, dev) in spaces.items():
            sh("ip", "link", "set", dev, "netns", ns)
            sh("ip", "-n", ns, "addr", "add", f"{ADDR[k]}/24", "dev", dev)
            sh("ip", "-n", ns, "link", "set", "lo", "up")
            sh("ip", "-n", ns, "link", "set", dev, "up")
        yield spaces
    finally:
        for ns in made:
            sh("ip", "netns", "del", ns, check=False)  # takes its end of the veth along


def ns_env(tmp_path, peer: str) -> dict:
    env = dict(os.environ)  # the random ROS_DOMAIN_ID of conftest
    env.update(AMENT_PREFIX_PATH=env.get("AMENT_PREFIX_PATH") or sys.prefix,
               FASTDDS_DEFAULT_PROFILES_FILE=str(PROFILE), ROS_STATIC_PEERS=peer,
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_LOG_DIR=str(tmp_path / "ros_log"),
               PYTHONUNBUFFERED="1", OPENBLAS_NUM_THREADS="1")
    return env


def tails(tmp_path, lines: int = 15) -> str:
    """The end of every node's log, for a failure's message."""
    out = []
    for f in sorted(tmp_path.glob("*.log")) + sorted(tmp_path.glob("*.err")):
        text = f.read_text(errors="replace").splitlines()[-lines:]
        out.append(f"--- {f.name}\n" + "\n".join(text))
    return "\n".join(out)


def veth_bytes(ns: str, dev: str) -> dict:
    (link,) = json.loads(sh("ip", "-n", ns, "-s", "-j", "link", "show", "dev", dev).stdout)
    return {"tx": link["stats64"]["tx"]["bytes"], "rx": link["stats64"]["rx"]["bytes"]}


def test_pipeline_across_namespaces_gives_every_frame_as_a_joint_state(netns, tmp_path):
    (na, da), (nb, db) = netns["a"], netns["b"]
    for ns in (na, nb):  # no way off the machine: a connected route to the pair, nothing else
        routes = sh("ip", "-n", ns, "route", "show").stdout.strip().splitlines()
        assert len(routes) == 1 and routes[0].startswith("10.77.0.0/24 dev "), routes
    bag = cut_bag(tmp_path / "in.mcap", N_FRAMES)
    frames = [fr.stamp_ns for fr in BagReader(bag).frames()]
    rig = tmp_path / "rig.yaml"
    rig.write_text(BagReader(bag).rig_yaml())
    out = tmp_path / "out.mcap"
    env = {"a": ns_env(tmp_path, ADDR["b"]), "b": ns_env(tmp_path, ADDR["a"])}
    procs = {}

    def start(name, side, module, *params, stdin=None, stdout=None):
        ns = netns[side][0]
        args = ["--ros-args", *[x for p in params for x in ("-p", p)]]
        cmd = ["ip", "netns", "exec", ns, sys.executable]
        cmd += ["-c", WATCHER] if module is None else ["-m", module, *args]
        procs[name] = subprocess.Popen(
            cmd, env=env[side], cwd=tmp_path, stdin=stdin, text=stdout is not None,
            stdout=stdout or open(tmp_path / f"{name}.log", "wb"), stderr=subprocess.STDOUT
            if stdout is None else open(tmp_path / f"{name}.err", "wb"))
        return procs[name]

    # the nodes' own ends matched (their status): /voxels to the estimator and the recorder,
    # /joint_states to the recorder and the watcher; the watcher's view of the graph says
    # nothing of what the carver has found (discovery is per participant, seconds at times)
    linked = functools.partial(runtime.pipeline_linked, voxels_readers=2, joint_state_readers=2)
    before = veth_bytes(na, da)
    seen = []
    try:
        start("carver", "a", "voxpose_ros.carver", f"rig_file:={rig}", "queue_depth:=100",
              "summary_period:=0.0")
        start("estimator", "b", "voxpose_ros.estimator", "queue_depth:=1000",
              "summary_period:=0.0")
        start("recorder", "b", "voxpose_ros.recorder", f"output:={out}",
              f"topics:=[{names.VOXELS_TOPIC},{names.JOINT_STATES_TOPIC},"
              f"{names.GT_JOINT_STATES_TOPIC}]")
        watcher = start("watcher", "b", None, stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        end = time.monotonic() + 60
        graph, status = {}, {}
        while time.monotonic() < end and not linked(status):
            line = watcher.stdout.readline()  # B sees A's carver; the nodes' own ends match
            if not line:
                break
            said = json.loads(line)
            if "status" in said:
                status[said["status"]["node"]] = said["status"]
            elif "js" not in said:
                graph = said
        assert linked(status), \
            f"the pipeline never linked up: graph {graph}, status {status}\n{tails(tmp_path)}"
        # the player waits for the carver (A) and for the recorder (B) on the ground truth
        player = start("player", "a", "voxpose_ros.player", f"bag:={bag}", "rate:=1.0",
                       "wait_for_subscribers:=1",
                       "wait_topics:=[/cameras/*/silhouette,/ground_truth/joint_states]",
                       "wait_timeout:=20.0")
        end = time.monotonic() + 40
        while len(seen) < N_FRAMES and time.monotonic() < end:
            line = watcher.stdout.readline()
            if not line:
                break
            seen += [json.loads(line)["js"]] if '"js"' in line else []
        assert player.wait(timeout=30) == 0
        time.sleep(0.5)  # the recorder takes the last ones (it and the estimator share B)
    finally:
        for name in ("player", "carver", "estimator", "recorder", "watcher"):  # upstream first
            p = procs.get(name)
            if p is None:
                continue
            if name == "watcher":
                p.stdin.close()
            elif p.poll() is None:
                p.send_signal(signal.SIGINT)
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
    after = veth_bytes(na, da)
    logs = {n: (tmp_path / f"{n}.log").read_text() for n in ("player", "carver", "recorder")}
    assert "playing without" not in logs["player"]
    assert procs["recorder"].returncode == 0, logs["recorder"]
    assert sorted(seen) == frames, tails(tmp_path)  # B's watcher: a JointState a frame, live

    reader = BagReader(out)  # B's recording, with the rig that came from A's player
    assert reader.rig_yaml() == rig.read_text()
    voxels = [s for s, _g in reader.voxel_grids(names.VOXELS_TOPIC)]
    joint_states = list(reader.joint_states(names.JOINT_STATES_TOPIC)[0])
    truth = list(reader.joint_states(names.GT_JOINT_STATES_TOPIC)[0])
    assert voxels == frames and joint_states == frames and truth == frames
    payload = sum(len(d) for t, _ty, _l, _p, d in reader.raw_messages([names.VOXELS_TOPIC]))
    sent = after["tx"] - before["tx"]
    # A -> B carried the grids (twice: the estimator and the recorder), over the veth
    assert sent >= 2 * payload, (sent, payload)
    assert veth_bytes(nb, db)["rx"] >= 2 * payload
