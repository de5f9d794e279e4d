"""The carver node under a live load: 6 cameras of 640x480 mono8 at 30 Hz over DDS.

Three processes: a publisher (this script with ``--publish``) sends the bundled bag's
silhouettes (pre-decoded, looped) on ``/cameras/<cam>/silhouette`` with the wall-clock time of
sending as the capture stamp; the carver node (``python -m voxpose_ros.carver``, rig from a
file); this process receives ``/voxels`` and ``/voxpose/status``. Printed: frames sent and
carved, lost (sent - received), latency from the capture stamp to the receipt of /voxels
(median, p99; all frames, and after a warm-up that holds the ~1 s first carve, which builds
the lookup tables, and the backlog behind it), and the carver's CPU time (from /proc during
the run, and the child's rusage at exit).

    python bench/bench_carver_node.py --seconds 20 [--rate 30] [--frames 30] [--warmup 3]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _live import (DEMO, cpu_seconds, live_env, node_in_thread, start_node,  # noqa: E402
                   start_publisher, stop, wait_ready, write_rig)


def load_frames(bag, n):
    from voxpose_core.bag import BagReader

    r = BagReader(bag)
    rig = r.rig()
    frames = []
    for fr in r.frames():
        frames.append([fr.silhouettes[c] for c in rig.names])
        if len(frames) >= n:
            break
    return rig, frames


# ---------------------------------------------------------------------- the publisher
def camera_publishers(bag, n_frames: int, node_name: str):
    """One Image publisher per camera of ``bag``'s rig and its first ``n_frames`` silhouettes as
    messages; once every camera has a subscriber, prints the ``{"ready": true}`` line
    (:func:`_live.wait_ready`). Returns (close, pubs, msgs), or None after printing an error."""
    from sensor_msgs.msg import Image

    from voxpose_core import names
    from voxpose_ros import qos
    from voxpose_ros.convert import array_to_image

    rig, frames = load_frames(bag, n_frames)
    node, close = node_in_thread(node_name)
    pubs = [node.create_publisher(Image, names.silhouette_topic(c), qos.stream_qos(10))
            for c in rig.names]
    msgs = [[array_to_image(s, 0, names.optical_frame(c)) for s, c in zip(f, rig.names)]
            for f in frames]
    end = time.monotonic() + 30
    while not all(p.get_subscription_count() for p in pubs):
        if time.monotonic() > end:
            print(json.dumps({"error": "no carver subscribed"}), flush=True)
            close()
            return None
        time.sleep(0.05)
    print(json.dumps({"ready": True}), flush=True)
    return close, pubs, msgs


def send_at_rate(pubs, msgs, rate: float, seconds: float, first: int = 0, spans=None):
    """Publish frame after frame (looping over ``msgs`` from index ``first``) at ``rate`` Hz for
    ``seconds``, each stamped with the wall clock at sending. Returns (frames sent, overrun s);
    appends to the list ``spans``, if given, the ms from the stamp to the last camera's publish
    returning, frame by frame (the simulated cameras' own share of the latency)."""
    from voxpose_ros.convert import to_time

    t0, n = time.monotonic(), 0
    while True:
        due = t0 + n / rate
        if due - t0 >= seconds:
            break
        wait = due - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        stamp = to_time(time.time_ns())
        for pub, m in zip(pubs, msgs[(first + n) % len(msgs)]):
            m.header.stamp = stamp
            pub.publish(m)
        if spans is not None:
            spans.append((time.time_ns() - stamp.sec * 10 ** 9 - stamp.nanosec) / 1e6)
        n += 1
    return n, time.monotonic() - (t0 + seconds)


def publish(args) -> int:
    ready = camera_publishers(args.bag, args.frames, "bench_publisher")
    if ready is None:
        return 1
    close, pubs, msgs = ready
    spans = []
    sent, late = send_at_rate(pubs, msgs, args.rate, args.seconds, spans=spans)
    time.sleep(0.5)
    close()
    print(json.dumps({"sent": sent, "cameras": len(pubs), "overrun_s": round(late, 3),
                      "publish_ms": round(float(np.median(spans)), 2) if spans else None}),
          flush=True)
    return 0


# ---------------------------------------------------------------------- the bench
def bench(args) -> int:
    from std_msgs.msg import String
    from voxpose_msgs.msg import VoxelGrid

    from voxpose_core.bag import BagReader
    from voxpose_ros import qos
    from voxpose_ros.convert import stamp_ns

    tmp, env = live_env("bench_carver_")
    rig_file = write_rig(args.bag, tmp)
    got, status = [], []
    node, close = node_in_thread("bench_receiver")
    node.create_subscription(VoxelGrid, "/voxels",
                             lambda m: got.append((stamp_ns(m.header.stamp), time.time_ns(),
                                                   m.occupied_count)), qos.stream_qos(100))
    node.create_subscription(String, "/voxpose/status", lambda m: status.append(m.data),
                             qos.stream_qos(10))
    carver = start_node("voxpose_ros.carver", {"rig_file": rig_file,
                                               "min_views": args.min_views,
                                               "summary_period": 0.0}, env, tmp, "carver")
    pub = start_publisher(args, env, tmp)
    usage = None
    try:
        if not wait_ready(pub):
            return 1
        cpu0, wall0 = cpu_seconds(carver.pid), time.monotonic()
        result = json.loads(pub.stdout.readline())
        pub.wait(timeout=30)
        end = time.monotonic() + 5
        while len(got) < result["sent"] and time.monotonic() < end:
            time.sleep(0.05)
        time.sleep(1.2)  # the last status message
        cpu1, wall1 = cpu_seconds(carver.pid), time.monotonic()
    finally:
        if pub.poll() is None:
            pub.kill()
        usage = stop(carver)
        close()
    sent, recv = result["sent"], len(got)
    lat = np.array([(r - s) / 1e6 for s, r, _ in got])
    t_first = got[0][0] if got else 0
    steady = np.array([(r - s) / 1e6 for s, r, _ in got if s - t_first > args.warmup * 1e9])
    last = json.loads(status[-1]) if status else {}
    print(f"bench_carver_node: {result['cameras']} cameras x 640x480 mono8 at {args.rate} Hz "
          f"for {args.seconds} s (publisher overrun {result['overrun_s']} s), min_views "
          f"{args.min_views or 'all'}")
    print(f"  frames sent {sent}, /voxels received {recv}, lost {sent - recv} "
          f"({100 * (sent - recv) / max(sent, 1):.1f} %); carver: carved {last.get('carved')}, "
          f"dropped {last.get('dropped')}, partial {last.get('partial')}")
    if len(lat):
        print(f"  latency capture -> /voxels receipt: median {np.median(lat):.1f} ms, p99 "
              f"{np.percentile(lat, 99):.1f} ms, max {lat.max():.1f} ms (all frames)")
    if len(steady):
        print(f"  after {args.warmup:g} s of warm-up: median {np.median(steady):.1f} ms, p99 "
              f"{np.percentile(steady, 99):.1f} ms, max {steady.max():.1f} ms")
    print(f"  carve time (carver status): {last.get('carve_ms')}")
    run = wall1 - wall0
    print(f"  carver CPU during the run: {cpu1 - cpu0:.2f} s over {run:.1f} s "
          f"({100 * (cpu1 - cpu0) / run:.0f} % of one core, "
          f"{1e3 * (cpu1 - cpu0) / max(recv, 1):.1f} ms per frame)" + (
              f"; whole process (rusage): user {usage.ru_utime:.2f} s, system "
              f"{usage.ru_stime:.2f} s" if usage else ""))
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=30.0)
    ap.add_argument("--frames", type=int, default=30, help="distinct frames, looped")
    ap.add_argument("--min-views", type=int, default=0)
    ap.add_argument("--warmup", type=float, default=3.0, help="seconds left out of the "
                    "steady-state latency")
    ap.add_argument("--bag", default=str(DEMO))
    ap.add_argument("--publish", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    return publish(args) if args.publish else bench(args)


if __name__ == "__main__":
    sys.exit(main())
