"""The live pipeline under load: 6 cameras of 640x480 mono8 at 30 Hz through carver and
estimator over DDS.

Four processes: the synthetic camera publisher of ``bench_carver_node.py --publish`` (the
bundled bag's silhouettes, pre-decoded, looped, stamped with the wall-clock time of sending:
the capture stamp), the carver node (rig from a file), the estimator node (its default
``queue_depth: 32``: under overload the newest grids wait, the oldest are skipped) and this process, which
receives ``/joint_states``, ``/voxels`` and ``/voxpose/status``. Printed: frames sent, carved
and estimated, lost (with where: dropped by the carver, skipped by the estimator, lost on the
wire), latency from the capture stamp to the receipt of the JointState (median, p99; all
frames and after the warm-up), the estimator's own capture-to-publish latency and estimate
time, and the CPU of every process (user+sys from /proc/<pid>/stat over the run's wall time).

    python bench/bench_pipeline_live.py [SECONDS] [--rate 30] [--frames 30] [--queue-depth 1]
        [--threads 2] [--carve-whole] [--pin]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _live import (DEMO, cpu_seconds, live_env, node_in_thread,  # noqa: E402
                   pinning, receive_outputs, start_pipeline, start_publisher, stop,
                   wait_ready, write_rig)


def bench(args) -> int:
    tmp, env = live_env("bench_pipeline_")
    rig_file = write_rig(args.bag, tmp)
    joint_states, voxels, status = [], [], {}

    def on_status(m):
        s = json.loads(m.data)
        status[s["node"]] = s

    node, close = node_in_thread("bench_receiver")
    receive_outputs(node, joint_states, voxels, on_status)
    model = {"model": str(Path(args.model).resolve())} if args.model else {}
    procs = start_pipeline(status, rig_file, env, tmp, args.queue_depth, "bench_pipeline_live",
                           carver={"carve_on_arrival": not args.carve_whole},
                           estimator={"threads": args.threads, "rig_file": rig_file,
                                      "recarve": args.recarve, "refine": args.refine,
                                      **model},
                           cpus=pinning(args.pin))
    if procs is None:
        close()
        return 1
    pub = procs["publisher"] = start_publisher(args, env, tmp, pinning(args.pin).get("publisher"))
    try:
        if not wait_ready(pub):
            return 1
        pids = {n: p.pid for n, p in procs.items()} | {"receiver": os.getpid()}
        cpu0, wall0 = {n: cpu_seconds(pid) for n, pid in pids.items()}, time.monotonic()
        result = json.loads(pub.stdout.readline())
        cpu1 = {n: cpu_seconds(pid) for n, pid in pids.items() if n != "publisher"}
        cpu1["publisher"] = cpu_seconds(pub.pid) if pub.poll() is None else cpu0["publisher"]
        wall1 = time.monotonic()
        pub.wait(timeout=30)
        time.sleep(2.5)  # the backlog, the last status messages
    finally:
        for p in procs.values():
            stop(p)
        close()
    sent, carved, out = result["sent"], len(voxels), len(joint_states)
    c, e = status.get("carver", {}), status.get("estimator", {})
    lat = np.array([(r - s) / 1e6 for s, r in joint_states])
    t_first = joint_states[0][0] if joint_states else 0
    steady = np.array([(r - s) / 1e6 for s, r in joint_states if s - t_first > args.warmup * 1e9])
    pins = pinning(args.pin)
    print(f"bench_pipeline_live: {result['cameras']} cameras x 640x480 mono8 at {args.rate:g} Hz "
          f"for {args.seconds:g} s through carver and estimator (queue_depth "
          f"{args.queue_depth}; " + (f"pinned: estimator on CPU {pins['estimator']}, carver and cameras "
          f"on {pins['carver']}" if pins else "not pinned") + f"; executors: carver and estimator "
          f"{os.environ.get('VOXPOSE_EXECUTOR') or 'events'}); publisher overrun {result['overrun_s']} s, publishing a frame "
          f"(stamp -> last camera's publish returned) {result.get('publish_ms')} ms median")
    print(f"  frames sent {sent}, carved {carved} (/voxels), estimated {out} (/joint_states): "
          f"lost {sent - out} ({100 * (sent - out) / max(sent, 1):.1f} %): carver dropped "
          f"{c.get('dropped')}, estimator skipped {e.get('skipped')} (overload, newest kept), "
          f"bad {e.get('bad')}, wire {sent - carved - (c.get('dropped') or 0)} + "
          f"{carved - (e.get('received') or 0)}")
    print(f"  output rate {out / max(wall1 - wall0, 1e-9):.1f} JointStates/s")
    if len(lat):
        print(f"  latency capture -> /joint_states receipt: median {np.median(lat):.0f} ms, p99 "
              f"{np.percentile(lat, 99):.0f} ms, max {lat.max():.0f} ms (all frames)")
    if len(steady):
        print(f"  after {args.warmup:g} s of warm-up: median {np.median(steady):.0f} ms, p99 "
              f"{np.percentile(steady, 99):.0f} ms")
    print(f"  estimator status (threads {args.threads}, recarve {e.get('recarve')}, refine {e.get('refine')}): estimate {e.get('predict_ms')} ms (thread CPU {e.get('predict_cpu_ms')}), capture -> publish "
          f"{e.get('latency_ms')} ms, capture -> grid received {e.get('arrival_ms')} ms")
    print(f"  carver status (carve_on_arrival {not args.carve_whole}): carve {c.get('carve_ms')} "
          f"ms, of which left when the frame completed {c.get('finish_ms')} ms, capture -> publish "
          f"{c.get('latency_ms')} ms, capture -> frame complete {c.get('complete_ms')} ms")
    run = wall1 - wall0
    print(f"  CPU over {run:.1f} s (user+sys / wall, 100 % = one core): " + ", ".join(
        f"{n} {100 * (cpu1[n] - cpu0[n]) / run:.0f} %" for n in cpu0))
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("seconds", type=float, nargs="?", default=60.0)
    ap.add_argument("--rate", type=float, default=30.0)
    ap.add_argument("--frames", type=int, default=30, help="distinct frames, looped")
    from voxpose_ros.estimator import DEFAULTS

    ap.add_argument("--queue-depth", type=int, default=DEFAULTS["queue_depth"],
                    help=f"the estimator's mailbox ({DEFAULTS['queue_depth']}, the node's default)")
    ap.add_argument("--warmup", type=float, default=3.0, help="seconds left out of the "
                    "steady-state latency")
    ap.add_argument("--bag", default=str(DEMO))
    ap.add_argument("--threads", type=int, default=1, help="the estimator's threads (1, "
                    "its default)")
    ap.add_argument("--carve-whole", action="store_true", help="the carver's "
                    "carve_on_arrival off: each frame carved once complete")
    from voxpose_core.names import RECARVE_POLICIES, REFINE_POLICIES

    ap.add_argument("--recarve", default=DEFAULTS["recarve"],
                    choices=RECARVE_POLICIES, help="the estimator's recarve (the "
                    "estimator gets the bag's rig as rig_file too)")
    ap.add_argument("--refine", default=DEFAULTS["refine"], choices=REFINE_POLICIES,
                    help="the estimator's refine (never: the model's first stage alone)")
    ap.add_argument("--model", default=None, help="the estimator's model file (default: the "
                    "bundled one; voxpose_core/data/models/accurate.npz: the slower, more accurate one)")
    ap.add_argument("--pin", action="store_true", help="the estimator alone on the last CPU, "
                    "the carver and the cameras on the others (voxpose launch's cpus)")
    return bench(ap.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
