"""DDS throughput of camera images: with and without the shipped Fast DDS profile.

6 publishers (one process) of 640x480 mono8 ``sensor_msgs/Image`` at 30 Hz for N seconds to
one subscriber process, over the stream QoS of the node suite (reliable, keep last 10).
Prints, per camera, delivered/sent and the latency (publish -> subscriber callback, header
stamp to the subscriber's clock) median and p99, first with ``config/fastdds.xml``, then with
Fast DDS's defaults.

    python bench/bench_dds.py [SECONDS] [--cameras 6] [--rate 30] [--profile both|shipped|none]
        [--executor single|events]

Discovery stays on this machine (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, a random domain).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

W, H = 640, 480


def _init():
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)


def publisher(a) -> None:
    import numpy as np
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import Image

    from voxpose_ros.qos import stream_qos

    _init()
    node = Node("bench_publisher")
    pubs, msgs = [], []
    for c in range(a.cameras):
        pubs.append(node.create_publisher(Image, f"/cameras/cam{c}/silhouette", stream_qos()))
        m = Image(height=H, width=W, encoding="mono8", step=W)
        m.data = np.random.default_rng(c).integers(0, 2, W * H, dtype=np.uint8).tobytes()
        msgs.append(m)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    end = time.monotonic() + 20
    while any(p.get_subscription_count() == 0 for p in pubs) and time.monotonic() < end:
        ex.spin_once(timeout_sec=0.05)
    time.sleep(0.5)  # both sides matched
    sent = [0] * a.cameras
    period = 1.0 / a.rate
    t0 = time.monotonic()
    for k in range(int(a.seconds * a.rate)):
        wait = t0 + k * period - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        for c, (p, m) in enumerate(zip(pubs, msgs)):
            now = time.time_ns()
            m.header.stamp.sec, m.header.stamp.nanosec = divmod(now, 10**9)
            m.header.frame_id = f"cam{c}:{k}"
            p.publish(m)
            sent[c] += 1
    late = time.monotonic() - (t0 + a.seconds)
    time.sleep(1.0)
    print(json.dumps({"sent": sent, "behind_s": late}), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


def subscriber(a) -> None:
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import Image

    from voxpose_ros.qos import stream_qos
    from voxpose_ros.runtime import make_executor

    _init()
    node = Node("bench_subscriber")
    got = [set() for _ in range(a.cameras)]
    lat = [[] for _ in range(a.cameras)]

    def cb(c):
        def f(m):
            now = time.time_ns()
            lat[c].append((now - (m.header.stamp.sec * 10**9 + m.header.stamp.nanosec)) / 1e6)
            got[c].add(m.header.frame_id)
        return f

    for c in range(a.cameras):
        node.create_subscription(Image, f"/cameras/cam{c}/silhouette", cb(c), stream_qos())
    ex = make_executor(a.executor)
    ex.add_node(node)
    end = time.monotonic() + a.seconds + 25
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.1)
        if os.path.exists(a.stop_file):
            break
    print(json.dumps({"delivered": [len(g) for g in got], "latency_ms": lat}), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


def _pct(xs, q):
    if not xs:
        return float("nan")
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(round(q * (len(xs) - 1))))]


def run_one(a, profile: bool) -> dict:
    import tempfile

    env = dict(os.environ)
    env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = env.get("ROS_DOMAIN_ID") or str(random.randint(1, 100))
    if profile:
        env["FASTDDS_DEFAULT_PROFILES_FILE"] = str(REPO / "config" / "fastdds.xml")
    else:
        env.pop("FASTDDS_DEFAULT_PROFILES_FILE", None)
    stop = Path(tempfile.mkdtemp(prefix="bench-dds-")) / "stop"
    common = ["--cameras", str(a.cameras), "--rate", str(a.rate), "--executor", a.executor,
              "--stop-file", str(stop)]
    me = [sys.executable, __file__, str(a.seconds)]
    sub = subprocess.Popen(me + common + ["--role", "sub"], env=env, stdout=subprocess.PIPE,
                           text=True)
    time.sleep(1.0)
    pub = subprocess.run(me + common + ["--role", "pub"], env=env, capture_output=True,
                         text=True, timeout=a.seconds + 60)
    stop.write_text("")
    out, _ = sub.communicate(timeout=60)
    p = json.loads(pub.stdout.strip().splitlines()[-1])
    s = json.loads(out.strip().splitlines()[-1])
    return {"sent": p["sent"], "behind_s": p["behind_s"], **s}


def report(name: str, r: dict) -> None:
    print(f"\n== {name}")
    print(f"{'camera':8} {'delivered/sent':>15} {'lost %':>7} {'median ms':>10} {'p99 ms':>8}")
    alll = []
    for c, (d, n, lat) in enumerate(zip(r["delivered"], r["sent"], r["latency_ms"])):
        alll += lat
        print(f"cam{c:<5} {f'{d}/{n}':>15} {100 * (1 - d / n) if n else 0:7.1f} "
              f"{_pct(lat, 0.5):10.2f} {_pct(lat, 0.99):8.2f}")
    d, n = sum(r["delivered"]), sum(r["sent"])
    print(f"{'all':8} {f'{d}/{n}':>15} {100 * (1 - d / n) if n else 0:7.1f} "
          f"{_pct(alll, 0.5):10.2f} {_pct(alll, 0.99):8.2f}   (publisher {r['behind_s']:+.3f} s "
          f"off schedule at the end)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("seconds", nargs="?", type=float, default=10.0)
    ap.add_argument("--cameras", type=int, default=6)
    ap.add_argument("--rate", type=float, default=30.0)
    ap.add_argument("--profile", choices=("both", "shipped", "none"), default="both")
    ap.add_argument("--executor", choices=("single", "events"), default="single")
    ap.add_argument("--role", choices=("pub", "sub"), help=argparse.SUPPRESS)
    ap.add_argument("--stop-file", help=argparse.SUPPRESS)
    a = ap.parse_args()
    os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    if a.role == "pub":
        publisher(a)
        return 0
    if a.role == "sub":
        subscriber(a)
        return 0
    print(f"{a.cameras} cameras x {W}x{H} mono8 at {a.rate:g} Hz for {a.seconds:g} s, "
          f"reliable keep-last 10, {a.executor} executor")
    if a.profile in ("both", "shipped"):
        report("shipped profile config/fastdds.xml (SHM 16 MB + loopback UDPv4)", run_one(a, True))
    if a.profile in ("both", "none"):
        report("Fast DDS defaults (no profile)", run_one(a, False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
