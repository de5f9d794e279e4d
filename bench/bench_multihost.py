"""The live pipeline across two "hosts": 6 cameras at 30 Hz, carver in one network namespace,
estimator in another, over a veth pair.

Two namespaces (10.77.0.1/24 and 10.77.0.2/24, a veth pair, nothing else: no route off the
machine), every process with ``config/fastdds_multihost.xml``, ``ROS_STATIC_PEERS`` = the other
address and ``ROS_AUTOMATIC_DISCOVERY_RANGE`` = ``--discovery`` (LOCALHOST: unicast discovery to
this host and the peers only; SUBNET: multicast too, which here stays on the veth pair; see
docs/DEPLOYMENT.md on the doubled traffic of the first). Where the boundary is:

- ``--split voxels`` (default): cameras (``bench_carver_node.py --publish``) and carver in A,
  estimator and the receiver in B: ``/voxels`` (~40-60 KB a frame) crosses;
- ``--split cameras``: cameras in A, carver, estimator and receiver in B: the images cross
  (6 x 300 KB a frame, 55 MB/s), the hard case for socket buffers.

The receiver (this script with ``--receive``, in B) takes ``/voxels``, ``/joint_states`` and
``/voxpose/status``. One clock (one machine), so the latency capture -> JointState receipt is
exact. Printed: frames sent, carved, estimated, lost by stage, output rate, latency (median,
p99, after a warm-up), the veth's traffic (MB/s), and the kernel's socket buffer caps.
Needs root (ip netns); the namespaces are removed at the end.

    sudo python bench/bench_multihost.py [SECONDS] [--split voxels|cameras] [--rate 30]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _live import DEMO, PUBLISHER, REPO, live_env, write_rig  # noqa: E402

PROFILE = REPO / "config" / "fastdds_multihost.xml"
ADDR = {"a": "10.77.0.1", "b": "10.77.0.2"}


def sh(*cmd, check=True):
    return subprocess.run(list(cmd), capture_output=True, text=True, check=check, timeout=20)


@contextlib.contextmanager
def namespaces():
    """{"a": (ns, dev), "b": (ns, dev)}: two namespaces joined by a veth pair; removed after."""
    tag = f"{os.getpid() % 100000}"
    spaces = {k: (f"vxb{tag}{k}", f"vxb{tag}{k}0") for k in ("a", "b")}
    made = []
    try:
        for ns, _dev in spaces.values():
            sh("ip", "netns", "add", ns)
            made.append(ns)
        sh("ip", "link", "add", spaces["a"][1], "type", "veth", "peer", "name", spaces["b"][1])
        for k, (ns, dev) in spaces.items():
            sh("ip", "link", "set", dev, "netns", ns)
            sh("ip", "-n", ns, "addr", "add", f"{ADDR[k]}/24", "dev", dev)
            sh("ip", "-n", ns, "link", "set", "lo", "up")
            sh("ip", "-n", ns, "link", "set", dev, "up")
        yield spaces
    finally:
        for ns in made:
            sh("ip", "netns", "del", ns, check=False)


def link_bytes(ns: str, dev: str) -> int:
    (link,) = json.loads(sh("ip", "-n", ns, "-s", "-j", "link", "show", "dev", dev).stdout)
    return link["stats64"]["tx"]["bytes"]


# ---------------------------------------------------------------------- the receiver (in B)
def receive(args) -> int:
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String
    from voxpose_msgs.msg import VoxelGrid

    from voxpose_ros import qos, runtime
    from voxpose_ros.convert import stamp_ns

    spun = runtime.ThreadedNode("bench_multihost_receiver")
    n = spun.node
    js, vx, status = [], [], {}
    n.create_subscription(JointState, "/joint_states", lambda m: js.append(
        (stamp_ns(m.header.stamp), time.time_ns())), qos.stream_qos(100))
    n.create_subscription(VoxelGrid, "/voxels", lambda m: vx.append(stamp_ns(m.header.stamp)),
                          qos.stream_qos(100))

    def on_status(m):
        s = json.loads(m.data)
        status[s["node"]] = s

    n.create_subscription(String, "/voxpose/status", on_status, qos.stream_qos(20))
    end = time.monotonic() + 60
    # the nodes' own ends matched (their status), not only this receiver's view of the graph
    while not (runtime.pipeline_linked(status, voxels_readers=2, joint_state_readers=1)
               and all(status.get(k, {}).get("ready") for k in ("carver", "estimator"))):
        if time.monotonic() > end:
            print(json.dumps({"error": f"the nodes did not come up: status of "
                                       f"{sorted(status)}"}), flush=True)
            spun.close()
            return 1
        time.sleep(0.05)
    print(json.dumps({"ready": True}), flush=True)
    sys.stdin.read()  # until the bench closes it
    time.sleep(0.2)
    print(json.dumps({"js": js, "voxels": len(vx), "status": status}), flush=True)
    spun.close()
    return 0


# ---------------------------------------------------------------------- the bench
def bench(args) -> int:
    if os.geteuid() != 0:
        print("bench_multihost: needs root (ip netns)")
        return 2
    tmp, env = live_env("bench_multihost_")
    rig_file = write_rig(args.bag, tmp)
    env.update(FASTDDS_DEFAULT_PROFILES_FILE=str(PROFILE), OPENBLAS_NUM_THREADS="1",
               ROS_AUTOMATIC_DISCOVERY_RANGE=args.discovery.upper())
    side = {"publisher": "a", "carver": "a" if args.split == "voxels" else "b",
            "estimator": "b", "receiver": "b"}
    procs = {}
    with namespaces() as spaces:
        def run(name, cmd, **kw):
            ns = spaces[side[name]][0]
            peer = ADDR["b" if side[name] == "a" else "a"]
            kw.setdefault("stdout", open(tmp / f"{name}.log", "wb"))
            kw.setdefault("stderr", subprocess.STDOUT)
            procs[name] = subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, *cmd],
                                           env={**env, "ROS_STATIC_PEERS": peer}, cwd=tmp, **kw)
            return procs[name]

        def node(module, **params):
            return ["-m", module, "--ros-args", *[x for k, v in params.items()
                                                  for x in ("-p", f"{k}:={v}")]]

        ns_a, dev_a = spaces["a"]
        try:
            run("carver", node("voxpose_ros.carver", rig_file=rig_file, summary_period=0.0))
            run("estimator", node("voxpose_ros.estimator", queue_depth=args.queue_depth,
                                  summary_period=0.0))
            rx = run("receiver", [__file__, "--receive"], stdin=subprocess.PIPE,
                     stdout=subprocess.PIPE, stderr=open(tmp / "receiver.log", "wb"), text=True)
            ready = json.loads(rx.stdout.readline() or '{"error": "the receiver ended"}')
            if "error" in ready:
                print(f"bench_multihost: {ready['error']} (logs in {tmp})")
                return 1
            pub = run("publisher", [str(PUBLISHER), "--publish", "--seconds", str(args.seconds),
                                    "--rate", str(args.rate), "--frames", str(args.frames),
                                    "--bag", str(args.bag)], stdout=subprocess.PIPE,
                      stderr=open(tmp / "publisher.log", "wb"), text=True)
            line = pub.stdout.readline()
            if not line or "error" in json.loads(line):
                print(f"bench_multihost: the cameras found no carver (logs in {tmp})")
                return 1
            bytes0, wall0 = link_bytes(ns_a, dev_a), time.monotonic()
            result = json.loads(pub.stdout.readline())
            wall1, bytes1 = time.monotonic(), link_bytes(ns_a, dev_a)
            pub.wait(timeout=30)
            time.sleep(2.5)  # the backlog
            rx.stdin.close()
            got = json.loads(rx.stdout.readline())
            rx.wait(timeout=15)
        finally:
            for name in ("publisher", "carver", "estimator", "receiver"):
                p = procs.get(name)
                if p is not None and p.poll() is None:
                    p.send_signal(signal.SIGINT)
                    try:
                        p.wait(timeout=15)
                    except subprocess.TimeoutExpired:
                        p.kill()
                        p.wait()
    sent, carved, out = result["sent"], got["voxels"], len(got["js"])
    c, e = got["status"].get("carver", {}), got["status"].get("estimator", {})
    lat = np.array([(r - s) / 1e6 for s, r in got["js"]])
    t_first = got["js"][0][0] if got["js"] else 0
    steady = np.array([(r - s) / 1e6 for s, r in got["js"] if s - t_first > args.warmup * 1e9])
    run_s = wall1 - wall0
    caps = {k: sh("sysctl", "-n", f"net.core.{k}").stdout.strip() for k in ("rmem_max",
                                                                              "wmem_max")}
    where = ("cameras + carver | estimator + receiver: /voxels crosses" if args.split == "voxels"
             else "cameras | carver + estimator + receiver: the images cross")
    print(f"bench_multihost: {result['cameras']} cameras x 640x480 mono8 at {args.rate:g} Hz "
          f"for {args.seconds:g} s over a veth pair ({where}); discovery "
          f"{args.discovery.upper()} + static peers; publisher overrun "
          f"{result['overrun_s']} s; logs in {tmp}")
    print(f"  frames sent {sent}, carved {carved} (received across), estimated {out}: lost "
          f"{sent - out} ({100 * (sent - out) / max(sent, 1):.1f} %): carver dropped "
          f"{c.get('dropped')}, estimator skipped {e.get('skipped')} (overload, newest kept), "
          f"wire {sent - carved - (c.get('dropped') or 0)} + "
          f"{carved - (e.get('received') or 0)}")
    moved = bytes1 - bytes0
    print(f"  output rate {out / max(run_s, 1e-9):.1f} JointStates/s; veth A->B "
          f"{moved / run_s / 1e6:.2f} MB/s ({moved / max(sent, 1) / 1e3:.0f} KB a frame)")
    if len(lat):
        print(f"  latency capture -> /joint_states receipt: median {np.median(lat):.0f} ms, p99 "
              f"{np.percentile(lat, 99):.0f} ms, max {lat.max():.0f} ms (all frames)")
    if len(steady):
        print(f"  after {args.warmup:g} s of warm-up: median {np.median(steady):.0f} ms, p99 "
              f"{np.percentile(steady, 99):.0f} ms")
    print(f"  carver: carve {c.get('carve_ms')} ms, capture -> publish {c.get('latency_ms')} ms;"
          f" estimator: estimate {e.get('predict_ms')} ms")
    print(f"  kernel caps: net.core.rmem_max {caps['rmem_max']}, wmem_max {caps['wmem_max']} "
          f"(the profile asks for 8388608)")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("seconds", type=float, nargs="?", default=30.0)
    ap.add_argument("--split", choices=("voxels", "cameras"), default="voxels")
    ap.add_argument("--discovery", choices=("localhost", "subnet"), default="localhost",
                    help="ROS_AUTOMATIC_DISCOVERY_RANGE next to the static peers")
    ap.add_argument("--rate", type=float, default=30.0)
    ap.add_argument("--frames", type=int, default=30, help="distinct frames, looped")
    ap.add_argument("--queue-depth", type=int, default=1, help="the estimator's mailbox")
    ap.add_argument("--warmup", type=float, default=3.0)
    ap.add_argument("--bag", default=str(DEMO))
    ap.add_argument("--receive", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    return receive(args) if args.receive else bench(args)


if __name__ == "__main__":
    sys.exit(main())
