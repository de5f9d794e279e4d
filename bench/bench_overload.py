"""Overload: cameras faster than the estimator can go, then back to normal.

The live set-up of ``bench/_live.py`` (carver and estimator nodes as processes, this process
receiving ``/voxels``, ``/joint_states``, ``/voxpose/status`` and ``/diagnostics``) fed by
phased synthetic cameras (this script with ``--publish``: the bundled bag's silhouettes,
pre-decoded and looped, 6 x 640x480 mono8, stamped with the wall clock at sending), by default
30 Hz for 20 s, 90 Hz for 30 s, 30 Hz for 20 s. The estimator runs with its default
``queue_depth: 32`` (up to 32 grids wait; when full the oldest is skipped, counted; ``--queue-depth``). No sleep is
added anywhere: on this machine the estimator needs ~10-20 ms a frame on a shared core.

Printed per phase: frames sent, carved and estimated; the carver's drops and the estimator's
skips as the nodes count them (``/diagnostics`` values at the phase's end minus at its start);
frames lost before the carver (never seen by it: the subscription queues, keep last
``queue_depth``, drop the oldest); the nodes' ``pending`` at most (bounded queues); the
latency capture -> JointState (median, p99; first and second half of the phase: a growing
backlog would show as a growing latency, newest-kept as a flat one); the gaps between the
nodes' ``/diagnostics`` arrays (responsive: about ``--status-period``, 0.2 s here); resident
memory. The counters are cumulative; a phase's share is read from the last arrays before its
first frame and before the next phase's first frame (to within one status period).

    python bench/bench_overload.py [--phases 30:20,90:30,30:20] [--queue-depth 1]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _live import (DEMO, live_env, node_in_thread, stop,  # noqa: E402
                   receive_outputs, start_pipeline, wait_ready, write_rig)
from bench_soak import rss_mb  # noqa: E402


def parse_phases(text: str):
    """'30:20,90:30' -> [(30.0, 20.0), (90.0, 30.0)] (rate Hz, seconds)."""
    out = []
    for part in text.split(","):
        rate, secs = part.split(":")
        out.append((float(rate), float(secs)))
    return out


# ---------------------------------------------------------------------- the cameras
def publish(args) -> int:
    from bench_carver_node import camera_publishers, send_at_rate

    ready = camera_publishers(args.bag, args.frames, "bench_overload_cameras")
    if ready is None:
        return 1
    close, pubs, msgs = ready
    sent = 0
    for rate, seconds in parse_phases(args.phases):
        start_ns = time.time_ns()
        n, late = send_at_rate(pubs, msgs, rate, seconds, first=sent)
        sent += n
        print(json.dumps({"rate": rate, "seconds": seconds, "sent": n, "start_ns": start_ns,
                          "end_ns": time.time_ns(), "overrun_s": round(late, 3)}), flush=True)
    time.sleep(0.5)
    close()
    print(json.dumps({"done": sent}), flush=True)
    return 0


# ---------------------------------------------------------------------- the bench
def diag_values(arr, name: str):
    for s in arr.status:
        if s.name == name:
            return {kv.key: kv.value for kv in s.values}, int.from_bytes(s.level, "little") \
                if isinstance(s.level, bytes) else int(s.level)
    return None


def bench(args) -> int:
    from diagnostic_msgs.msg import DiagnosticArray

    from voxpose_ros import qos

    tmp, env = live_env("bench_overload_")
    env["OPENBLAS_NUM_THREADS"] = "1"
    rig_file = write_rig(args.bag, tmp)
    joint_states, voxels, status, diags, mem = [], [], {}, {"carver": [], "estimator": []}, []

    def on_status(m):
        s = json.loads(m.data)
        status[s["node"]] = s
        if s["node"] in ("carver", "estimator"):
            diags_pending[s["node"]].append((time.time_ns(), s.get("pending", 0)))

    diags_pending = {"carver": [], "estimator": []}

    def on_diag(m):
        now = time.time_ns()
        for node in diags:
            v = diag_values(m, f"voxpose {node}")
            if v is not None:
                diags[node].append((now, v[0], v[1]))

    node, close = node_in_thread("bench_overload")
    receive_outputs(node, joint_states, voxels, on_status)
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, qos.stream_qos(20))
    procs = start_pipeline(status, rig_file, env, tmp, args.queue_depth, "bench_overload", extra={"status_period": args.status_period})
    if procs is None:
        close()
        return 1
    pub = procs["publisher"] = subprocess.Popen(
        [sys.executable, __file__, "--publish", "--phases", args.phases, "--frames",
         str(args.frames), "--bag", str(args.bag)], env=env, stdout=subprocess.PIPE, text=True,
        cwd=tmp)
    phases = []
    try:
        if not wait_ready(pub):
            return 1
        for _ in parse_phases(args.phases):
            line = pub.stdout.readline()
            while line and '"rate"' not in line:
                line = pub.stdout.readline()
            phases.append(json.loads(line))
            mem.append({n: rss_mb(procs[n].pid) for n in ("carver", "estimator")})
        pub.wait(timeout=30)
        time.sleep(3.0)  # the backlog, two more diagnostics
    finally:
        for p in procs.values():
            stop(p)
        close()

    js = np.array(joint_states, dtype=np.int64).reshape(-1, 2)
    vx = np.array(voxels, dtype=np.int64)

    def value_at(name, t_ns, key):
        """A node's diagnostics value in the last array received before t_ns."""
        before = [v for t, v, _lvl in diags[name] if t <= t_ns]
        return int(before[-1][key]) if before else 0

    print(f"bench_overload: 6 cameras x 640x480 mono8, phases {args.phases} (Hz:s), estimator "
          f"queue_depth {args.queue_depth}; logs in {tmp}")
    total = {"sent": 0, "out": 0}
    for i, ph in enumerate(phases):
        lo, hi = ph["start_ns"], ph["end_ns"]
        nxt = phases[i + 1]["start_ns"] if i + 1 < len(phases) else hi + 3 * 10**9
        # counters: the last arrays before this phase's frames and after they were handled
        t_before, t_after = lo, nxt
        d_drop = value_at("carver", t_after, "dropped") - value_at("carver", t_before, "dropped")
        c_rx = value_at("carver", t_after, "carved") - value_at("carver", t_before, "carved")
        e_rx = value_at("estimator", t_after, "received") - value_at("estimator", t_before,
                                                                        "received")
        e_skip = value_at("estimator", t_after, "skipped") - value_at("estimator", t_before,
                                                                         "skipped")
        inb = js[(js[:, 0] >= lo) & (js[:, 0] < hi)]
        lat = (inb[:, 1] - inb[:, 0]) / 1e6
        n_vx = int(((vx >= lo) & (vx < hi)).sum())
        sent = ph["sent"]
        total["sent"] += sent
        total["out"] += len(inb)
        half = lo + (hi - lo) // 2
        halves = [(inb[:, 1] - inb[:, 0])[m] / 1e6 for m in (inb[:, 0] < half,
                                                             inb[:, 0] >= half)]
        print(f"  phase {i + 1}: {ph['rate']:g} Hz for {ph['seconds']:g} s (publisher overrun "
              f"{ph['overrun_s']} s): sent {sent}, carved {n_vx}, estimated {len(inb)} "
              f"({100 * len(inb) / max(sent, 1):.1f} %)")
        print(f"    carver: dropped {d_drop} incomplete (diagnostics), never saw "
              f"{sent - n_vx - d_drop} (subscription queues, oldest dropped); estimator: "
              f"received {e_rx}, skipped {e_skip} (newest kept), estimated {len(inb)}")
        pend = {n: max([p for t, p in diags_pending[n] if lo <= t < t_after] or [0])
                for n in diags_pending}
        print(f"    pending at most: carver {pend['carver']} frames, estimator "
              f"{pend['estimator']} (queue_depth {args.queue_depth} + the one being estimated)")
        if len(lat):
            print(f"    latency capture -> JointState: median {np.median(lat):.0f} ms, p99 "
                  f"{np.percentile(lat, 99):.0f} ms; first half median "
                  f"{np.median(halves[0]) if len(halves[0]) else float('nan'):.0f} ms, second "
                  f"half {np.median(halves[1]) if len(halves[1]) else float('nan'):.0f} ms")
        for n in ("carver", "estimator"):
            t = np.array([t for t, _v, _l in diags[n] if lo <= t < hi], dtype=np.int64)
            gaps = np.diff(t) / 1e9 if len(t) > 1 else np.array([float("nan")])
            warn = sum(1 for tt, _v, lvl in diags[n] if lo <= tt < hi and lvl > 0)
            print(f"    {n} /diagnostics: {len(t)} arrays ({len(t) / ph['seconds']:.2f}/s), "
                  f"largest gap {np.nanmax(gaps):.2f} s, {warn} of them WARN or worse")
        print(f"    resident memory at the phase's end: carver {mem[i]['carver']:.0f} MB, "
              f"estimator {mem[i]['estimator']:.0f} MB")
    print(f"  all phases: sent {total['sent']}, estimated {total['out']}")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--phases", default="30:20,90:30,30:20",
                    help="rate:seconds of each phase, comma-separated")
    ap.add_argument("--frames", type=int, default=30, help="distinct frames, looped")
    from voxpose_ros.estimator import DEFAULTS

    ap.add_argument("--queue-depth", type=int, default=DEFAULTS["queue_depth"],
                    help=f"the estimator's mailbox ({DEFAULTS['queue_depth']}, the node's default)")
    ap.add_argument("--status-period", type=float, default=0.2,
                    help="the nodes' status/diagnostics period, s (the counters are read at "
                         "the phase boundaries to this precision)")
    ap.add_argument("--bag", default=str(DEMO))
    ap.add_argument("--publish", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    return publish(args) if args.publish else bench(args)


if __name__ == "__main__":
    sys.exit(main())
