"""Soak: 6 cameras of 640x480 mono8 at 30 Hz through carver and estimator for N minutes.

The set-up of ``bench_pipeline_live.py``, from ``bench/_live.py`` (the camera publisher of
``bench_carver_node.py --publish`` stamping each frame with the wall clock at sending, the
carver and estimator nodes as processes, this process receiving ``/voxels``, ``/joint_states``
and ``/voxpose/status``), held for a long time. Printed:

- frames sent, carved and estimated, and where the lost ones went (carver dropped, estimator
  skipped, the wire), in all and per time bin;
- resident memory (VmRSS) of every process, sampled every ``--sample`` seconds: first and last
  after the warm-up, peak, and the growth after the warm-up in % (target < 5 %: the mean of the
  last quarter of the samples against the mean of the first quarter after the warm-up);
- latency from the capture stamp to the receipt of the JointState, median / p90 / p99 / max per
  time bin (default one minute), and the bins' spread (stable: the medians within a few ms).

    python bench/bench_soak.py [--minutes 10] [--bin 60] [--warmup 60] [--sample 5]
                               [--queue-depth 1] [--frames 30]

Nothing is timed against a threshold; the numbers are for the record (docs/RESULTS.md).
Discovery stays on this machine (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _live import (DEMO, cpu_seconds, live_env, node_in_thread,  # noqa: E402
                   receive_outputs, start_pipeline, start_publisher, stop, wait_ready,
                   write_rig)


def rss_mb(pid: int) -> float:
    """Resident memory of a process (VmRSS), MB; nan once it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


class MemorySampler:
    """VmRSS of named processes every ``period`` seconds, in a thread: [(t, {name: MB})]."""

    def __init__(self, pids: dict, period: float):
        self.pids, self.period = dict(pids), period
        self.samples = []
        self._stop = threading.Event()
        self._t0 = time.monotonic()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while True:
            self.samples.append((time.monotonic() - self._t0,
                                 {n: rss_mb(p) for n, p in self.pids.items()}))
            if self._stop.wait(self.period):
                return

    def close(self):
        self._stop.set()
        self._thread.join(timeout=5)


def memory_report(samples, warmup: float) -> list:
    """Lines: per process first/last/peak after the warm-up and the growth in %."""
    after = [(t, m) for t, m in samples if t >= warmup]
    if len(after) < 4:
        return [f"  memory: only {len(after)} samples after the {warmup:g} s warm-up "
                f"(run longer or sample more often)"]
    q = max(1, len(after) // 4)
    lines = [f"  resident memory (VmRSS, MB) over {after[-1][0] - after[0][0]:.0f} s after the "
             f"{warmup:g} s warm-up, {len(after)} samples; growth = mean of the last quarter "
             f"vs the first quarter:"]
    for name in after[0][1]:
        v = np.array([m[name] for _t, m in after])
        v = v[np.isfinite(v)]
        if len(v) < 4:
            continue
        first, last = v[:q].mean(), v[-q:].mean()
        lines.append(f"    {name:10s} start {v[0]:7.1f}  end {v[-1]:7.1f}  peak {v.max():7.1f}  "
                     f"growth {100 * (last - first) / first:+.2f} %")
    return lines


def percentiles(a) -> str:
    a = np.asarray(a, dtype=float)
    if not len(a):
        return "no frames"
    return (f"median {np.median(a):6.1f}  p90 {np.percentile(a, 90):6.1f}  p99 "
            f"{np.percentile(a, 99):6.1f}  max {a.max():6.1f} ms")


def bench(args) -> int:
    seconds = args.seconds = args.minutes * 60.0
    tmp, env = live_env("bench_soak_")
    env["OPENBLAS_NUM_THREADS"] = "1"
    rig_file = write_rig(args.bag, tmp)
    joint_states, voxels, status = [], [], {}

    def on_status(m):
        s = json.loads(m.data)
        status[s["node"]] = s

    node, close = node_in_thread("bench_soak")
    receive_outputs(node, joint_states, voxels, on_status)
    procs = start_pipeline(status, rig_file, env, tmp, args.queue_depth, "bench_soak")
    if procs is None:
        close()
        return 1
    pub = procs["publisher"] = start_publisher(args, env, tmp)
    sampler = None
    try:
        if not wait_ready(pub):
            return 1
        pids = {n: p.pid for n, p in procs.items()} | {"receiver": os.getpid()}
        sampler = MemorySampler(pids, args.sample)
        cpu0, wall0, t0_ns = {n: cpu_seconds(p) for n, p in pids.items()}, time.monotonic(), \
            time.time_ns()
        result = json.loads(pub.stdout.readline())
        wall1 = time.monotonic()
        cpu1 = {n: cpu_seconds(p) for n, p in pids.items() if n != "publisher"}
        pub.wait(timeout=30)
        time.sleep(2.5)  # the backlog, the last status messages
    finally:
        if sampler is not None:
            sampler.close()
        for p in procs.values():
            stop(p)
        close()
    sent, carved, out = result["sent"], len(voxels), len(joint_states)
    c, e = status.get("carver", {}), status.get("estimator", {})
    run = wall1 - wall0
    print(f"bench_soak: {result['cameras']} cameras x 640x480 mono8 at {args.rate:g} Hz for "
          f"{seconds / 60:g} min through carver and estimator (queue_depth {args.queue_depth}); "
          f"publisher overrun {result['overrun_s']} s; logs in {tmp}")
    print(f"  frames sent {sent}, carved {carved}, estimated {out}: lost {sent - out} "
          f"({100 * (sent - out) / max(sent, 1):.2f} %): carver dropped {c.get('dropped')}, "
          f"estimator skipped {e.get('skipped')} (overload, newest kept), bad {e.get('bad')}, "
          f"wire {sent - carved - (c.get('dropped') or 0)} + "
          f"{carved - (e.get('received') or 0)}")
    print(f"  output {out / max(run, 1e-9):.2f} JointStates/s over {run:.0f} s")
    # per time bin, by capture stamp
    period_ns = 1e9 / args.rate
    n_bins = int(np.ceil(seconds / args.bin))
    js = np.array(joint_states, dtype=np.int64).reshape(-1, 2)
    vx = np.array(voxels, dtype=np.int64)
    print(f"  per {args.bin:g} s (by capture time): frames sent (expected), carved, estimated; "
          f"latency capture -> /joint_states receipt")
    medians = []
    t0_ns = int(min(vx.min() if len(vx) else t0_ns, js[:, 0].min() if len(js) else t0_ns))
    for b in range(n_bins):  # from the first frame's stamp; the last bin takes the rest
        lo, hi = t0_ns + b * args.bin * 1e9, t0_ns + min((b + 1) * args.bin, seconds) * 1e9
        expected = int(round((hi - lo) / period_ns))
        hi = hi if b + 1 < n_bins else float("inf")
        inb = js[(js[:, 0] >= lo) & (js[:, 0] < hi)]
        lat = (inb[:, 1] - inb[:, 0]) / 1e6
        n_vx = int(((vx >= lo) & (vx < hi)).sum())
        if len(lat):
            medians.append(float(np.median(lat)))
        print(f"    {b * args.bin / 60:5.1f}-{min((b + 1) * args.bin, seconds) / 60:4.1f} min: "
              f"{expected:5d} {n_vx:5d} {len(inb):5d}  {percentiles(lat)}")
    if len(medians) > 1:
        steady = medians[1:] if len(medians) > 2 else medians
        print(f"  bin medians (after the first bin): {min(steady):.1f} to {max(steady):.1f} ms "
              f"(spread {max(steady) - min(steady):.1f} ms)")
    for line in memory_report(sampler.samples, args.warmup):
        print(line)
    print("  CPU (user+sys / wall, 100 % = one core): " + ", ".join(
        f"{n} {100 * (cpu1[n] - cpu0[n]) / run:.0f} %" for n in cpu1))
    print(f"  carver: carve {c.get('carve_ms')} ms, pending {c.get('pending')}; estimator: "
          f"estimate {e.get('predict_ms')} ms, pending {e.get('pending')}")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=30.0)
    ap.add_argument("--frames", type=int, default=30, help="distinct frames, looped")
    from voxpose_ros.estimator import DEFAULTS

    ap.add_argument("--queue-depth", type=int, default=DEFAULTS["queue_depth"],
                    help=f"the estimator's mailbox ({DEFAULTS['queue_depth']}, the node's default)")
    ap.add_argument("--bin", type=float, default=60.0, help="seconds per reported time bin")
    ap.add_argument("--warmup", type=float, default=60.0,
                    help="seconds left out of the memory growth")
    ap.add_argument("--sample", type=float, default=5.0, help="seconds between memory samples")
    ap.add_argument("--bag", default=str(DEMO))
    return bench(ap.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
