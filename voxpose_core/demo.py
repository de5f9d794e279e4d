"""``voxpose demo [--bag B.mcap] [--out OUT.mcap] [--model M.npz]``: the README's main job.

A bag (default: the bundled ``bags/demo_09_12.mcap``, 300 frames of 6 synthetic cameras) is
replayed through the live node suite, each node its own process talking over DDS:

    player --/cameras/*/silhouette, /rig--> carver --/voxels--> estimator --/joint_states,
    /joints--> recorder (with /voxels and the ground truth) --> OUT.mcap

The suite is ``config/launch_demo.yaml`` (the format of ``voxpose launch``). So that no frame
is lost to discovery, carver, estimator and recorder start first; the player starts once they
are on the graph (and itself waits until the carver listens to every camera). A small
monitor node in this process follows ``/joint_states`` and the nodes' ``/voxpose/status`` and
stops the suite (SIGINT, upstream first) once every frame of the bag came out, or the
pipeline went quiet after the player finished. Discovery stays on this machine
(``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` unless set) in a random ``ROS_DOMAIN_ID`` (unless
set), so the demo neither disturbs nor hears other ROS systems. The nodes' output goes to
``OUT.log``.

Printed from OUT: frames in and out, the rate, the latency from a frame's replay (the
recorder's receipt of its ground truth, sent with the images) to the recorder's receipt of its
JointState, and the error against the ground truth (:mod:`voxpose_core.metrics`); a PNG strip
``OUT.png`` shows 4 frames of voxels with the estimated and true skeletons.

A missing bag or model, a node that dies, or a pipeline that does not finish is one line and a
non-zero exit; no node process outlives the demo (each also gets SIGTERM if the demo dies).
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from . import names
from .errors import VoxposeError

BAGS_DIR = Path(__file__).resolve().parent.parent / "bags"
DEFAULT_BAG = BAGS_DIR / "demo_09_12.mcap"
STARTUP_TIMEOUT = 60.0   # seconds for the nodes to come up on the graph
WARMUP_SEC = 3.0         # latency also given without the frames of the first seconds
QUIET_SEC = 3.0          # after the player: this long without output and nothing pending = done
STATUS_TOPIC = "/voxpose/status"
PIPELINE = ("carver", "estimator", "recorder")  # started before the player


def default_bag() -> Path:
    if not DEFAULT_BAG.is_file():
        raise VoxposeError(f"{DEFAULT_BAG}: the bundled demo bag is missing (regenerate it with "
                           "`voxpose synth --bvh 09_12 --out bags/demo_09_12.mcap --frames 0:300`)")
    return DEFAULT_BAG


def demo_environment(env=None) -> dict:
    """Localhost-only discovery and a random domain, unless the user chose them."""
    env = os.environ if env is None else env
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("ROS_DOMAIN_ID", str(random.randint(1, 100)))
    return env


def input_frames(bag: Path):
    """Stamps (F,) of the bag's frames; ground truth: angles (F, 42), joints (F, 14, 3) or None;
    the bag's topics.

    Frames are the distinct stamps of the ground truth when the bag has it, else the distinct
    log times of the silhouettes (no image is decoded).
    """
    from .bag import BagReader

    reader = BagReader(str(bag))  # BagError: missing, damaged, no rig attachment
    topics = reader.topics()
    if not any(t.endswith("/silhouette") for t in topics):
        raise VoxposeError(f"{bag}: no /cameras/<cam>/silhouette topics to replay")
    gt_angles = gt_joints = None
    if names.GT_JOINT_STATES_TOPIC in topics:
        stamps, gt_angles = reader.joint_states(names.GT_JOINT_STATES_TOPIC)
        if names.GT_JOINTS_TOPIC in topics:
            js, gt_joints = reader.joint_positions(names.GT_JOINTS_TOPIC)
            if not np.array_equal(js, stamps):
                gt_joints = None
    else:
        sil = [t for t in topics if t.endswith("/silhouette")]
        stamps = np.unique([lt for _t, _ty, lt, _pt, _d in reader.raw_messages(sil)])
    return np.asarray(stamps, dtype=np.int64), gt_angles, gt_joints, sorted(topics)


# ---------------------------------------------------------------------- the node processes
# A node is started through this prologue instead of a preexec_fn (not safe while this process
# runs threads, as the monitor does): it asks for SIGTERM when the demo dies (Linux parent-death
# signal, kept across exec), gives up if the demo is already gone, then becomes the node.
_CHILD_PROLOGUE = """import ctypes, os, sys
try:
    ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, 15)  # PR_SET_PDEATHSIG, SIGTERM
except Exception:
    pass
if os.getppid() != int(sys.argv[1]):
    sys.exit(1)
os.execvp(sys.argv[2], sys.argv[2:])
"""


class _Node:
    """One node process of the suite, its output appended to the demo's log."""

    def __init__(self, spec, params_dir: Path, log):
        import yaml

        self.name = spec.name
        self.command = list(spec.command) + ["--ros-args", "-r", f"__node:={spec.name}"]
        if spec.parameters:
            f = params_dir / f"{spec.name}.yaml"
            f.write_text(yaml.safe_dump({"/**": {"ros__parameters": spec.parameters}}))
            self.command += ["--params-file", str(f)]
        self.env = spec.env
        self.log = log
        self.proc = None
        self.last_error = ""

    def start(self, env: dict) -> None:
        cmd = [sys.executable, "-c", _CHILD_PROLOGUE, str(os.getpid()), *self.command]
        # own session: the terminal's Ctrl-C reaches the demo only; it stops the nodes in order
        self.proc = subprocess.Popen(cmd, env={**env, **self.env, "PYTHONUNBUFFERED": "1"},
                                     stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, start_new_session=True)
        self._pump = threading.Thread(target=self._read, daemon=True)
        self._pump.start()

    def _read(self) -> None:
        for raw in iter(self.proc.stdout.readline, b""):
            line = raw.decode("utf-8", "replace").rstrip()
            if "[ERROR]" in line or "[FATAL]" in line or line.startswith("voxpose"):
                self.last_error = line.split("]: ", 1)[-1]
            self.log.write(f"[{self.name}] {line}\n")
            self.log.flush()
        self.proc.stdout.close()

    def returncode(self):
        return None if self.proc is None else self.proc.poll()

    def stop(self, timeout: float) -> int:
        if self.proc is None:
            return 0
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.log.write(f"[demo] {self.name}: did not stop within {timeout:g} s: "
                               "SIGKILL\n")
                self.proc.kill()
                self.proc.wait()
        self._pump.join(timeout=2.0)
        return self.proc.returncode

    def died(self) -> str:
        rc = self.proc.returncode
        how = f"exited with code {rc}" if rc >= 0 else f"was killed by signal {-rc}"
        why = f": {self.last_error}" if self.last_error else ""
        return f"the {self.name} node {how}{why}"


class _Monitor:
    """An rclpy node in this process: the graph, ``/joint_states`` stamps, nodes' status."""

    def __init__(self):
        from voxpose_ros import qos, runtime

        self._spun = runtime.ThreadedNode("voxpose_demo")
        self.node = self._spun.node
        self.stamps = set()
        self.last_output = time.monotonic()
        self.status = {}
        self._lock = threading.Lock()
        self.node.create_subscription(runtime.message_class("sensor_msgs/msg/JointState"),
                                      names.JOINT_STATES_TOPIC, self._on_joint_state,
                                      qos.stream_qos(100))
        self.node.create_subscription(runtime.message_class("std_msgs/msg/String"),
                                      STATUS_TOPIC, self._on_status, qos.stream_qos(20))

    def _on_joint_state(self, msg) -> None:
        with self._lock:
            self.stamps.add(int(msg.header.stamp.sec) * 1_000_000_000 + msg.header.stamp.nanosec)
            self.last_output = time.monotonic()

    def _on_status(self, msg) -> None:
        try:
            s = json.loads(msg.data)
            self.status[s["node"]] = s
        except (ValueError, KeyError, TypeError):
            pass

    def got_all(self, want: set) -> bool:
        with self._lock:
            return want <= self.stamps

    def pipeline_ready(self) -> bool:
        """Carver and estimator up, their own ends matched (:func:`runtime.pipeline_linked`):
        /voxels reaches the estimator and the recorder, /joint_states the recorder and this
        monitor."""
        from voxpose_ros import runtime

        return runtime.pipeline_linked(self.status, voxels_readers=2, joint_state_readers=2)

    def pending(self) -> int:
        return sum(int(self.status.get(k, {}).get("pending", 0)) for k in ("carver", "estimator"))

    def close(self) -> None:
        self._spun.close()


def _wait(pred, timeout: float, nodes, what: str) -> None:
    """Until ``pred()``; VoxposeError when a node dies or after ``timeout`` seconds."""
    end = time.monotonic() + timeout
    while not pred():
        for n in nodes:
            rc = n.returncode()
            if rc is not None and not (n.name == "player" and rc == 0):
                raise VoxposeError(n.died())
        if time.monotonic() > end:
            raise VoxposeError(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(0.05)


def run_pipeline(bag: Path, out: Path, model, stamps, topics, log) -> dict:
    """Replay ``bag`` through the suite into ``out``; returns timings (seconds)."""
    from voxpose_ros import launch, runtime

    demo_environment()  # the nodes and this process's monitor: one private domain
    env = runtime.prepare_environment(dict(os.environ))
    path = runtime.config_path("launch_demo.yaml")
    if path is None:
        raise VoxposeError("config/launch_demo.yaml is not installed")
    config = launch.load_config(path)
    specs = {s.name: s for s in config.nodes}
    specs["player"].parameters["bag"] = str(bag)
    specs["player"].parameters["topics"] = [  # what the carver and the recorder take
        t for t in topics if t.endswith("/silhouette") or t.startswith("/ground_truth/")]
    specs["recorder"].parameters["output"] = str(out)
    if model:
        specs["estimator"].parameters["model"] = str(model)
    want = set(int(s) for s in stamps)
    t = {"start": time.monotonic()}
    monitor = None
    with tempfile.TemporaryDirectory(prefix="voxpose-demo-") as tmp:
        nodes = {n: _Node(specs[n], Path(tmp), log) for n in ("player",) + PIPELINE}
        try:
            monitor = _Monitor()
            for n in PIPELINE:
                nodes[n].start(env)
            _wait(monitor.pipeline_ready, STARTUP_TIMEOUT, nodes.values(),
                  "carver, estimator and recorder to come up")
            t["ready"] = time.monotonic()
            nodes["player"].start(env)
            n_frames = len(want)
            _wait(lambda: monitor.got_all(want) or nodes["player"].returncode() == 0,
                  60.0 + n_frames / 5.0, nodes.values(), "the player to finish")
            _wait(lambda: monitor.got_all(want) or (
                time.monotonic() - monitor.last_output > QUIET_SEC and monitor.pending() == 0),
                  60.0 + n_frames / 5.0, nodes.values(), "the last frames")
            t["done"] = time.monotonic()
            t["status"] = {k: dict(v) for k, v in monitor.status.items()}
        finally:
            codes = {n: nodes[n].stop(config.stop_timeout)
                     for n in ("player",) + PIPELINE}  # upstream first
            if monitor is not None:
                monitor.close()
        if codes["recorder"] not in (0, -signal.SIGINT):
            raise VoxposeError(nodes["recorder"].died())
    return t


# ---------------------------------------------------------------------- the summary
def recorded(out: Path) -> dict:
    """topic -> {stamp: (log_time, message)} of the demo's recording."""
    from .bag import BagReader

    reader = BagReader(str(out))
    got = {}
    for (topic, _ty, log_time, _pt, _d), (_t, stamp, msg) in zip(reader.raw_messages(),
                                                                 reader.messages()):
        got.setdefault(topic, {})[int(stamp)] = (int(log_time), msg)
    return got


def _pace(status: dict, stamps) -> list:
    """A line with the nodes' own per-frame times (their last status), and a word when the
    estimator is slower than the frames come: then frames queue and the latency grows."""
    est = status.get("estimator", {}).get("predict_ms", {}).get("median")
    carve = status.get("carver", {}).get("carve_ms", {}).get("median")
    if est is None:
        return []
    gap = float(np.median(np.diff(np.asarray(stamps, dtype=np.int64)))) / 1e6 \
        if len(stamps) > 1 else 0.0
    line = (f"  per frame: estimate {est:.1f} ms median" +
            (f", carve {carve:.1f} ms" if carve is not None else "") +
            (f"; a frame every {gap:.1f} ms" if gap > 0 else ""))
    if gap > 0 and est > gap:
        line += " (the estimator is slower than the frames come on this machine: they queue)"
    return [line]


def summarize(out: Path, stamps, gt_angles, gt_joints, timing: dict) -> list:
    """The summary lines, and the PNG strip next to ``out``."""
    from .bag import decode_joint_state, decode_points, decode_voxel_grid
    from .metrics import angle_metrics, mpjpe_mm
    from .viz import save_strip

    got = recorded(out)
    js = got.get(names.JOINT_STATES_TOPIC, {})
    joints = got.get(names.JOINTS_TOPIC, {})
    voxels = got.get(names.VOXELS_TOPIC, {})
    gt_seen = got.get(names.GT_JOINT_STATES_TOPIC, {})
    done = [int(s) for s in stamps if int(s) in js]
    lines = [f"  frames: {len(stamps)} in, {len(voxels)} carved (/voxels), {len(js)} "
             f"estimated (/joint_states) -> {out}"]
    if not done:
        raise VoxposeError(f"no /joint_states came out of the pipeline (see "
                           f"{out.with_suffix('.log')})")
    logs = np.array([js[s][0] for s in done], dtype=np.int64)
    lat = np.array([js[s][0] - gt_seen[s][0] for s in done if s in gt_seen]) / 1e6
    span = (logs.max() - min(gt_seen[s][0] for s in done if s in gt_seen)) / 1e9 \
        if len(lat) else (logs.max() - logs.min()) / 1e9
    lines.append(f"  rate: {len(done) / max(span, 1e-9):.1f} frames/s through the pipeline "
                 f"(start-up {timing['ready'] - timing['start']:.1f} s, run "
                 f"{timing['done'] - timing['ready']:.1f} s)")
    if len(lat):
        p = np.percentile(lat, [50, 90, 99])
        lines.append(f"  latency, replay -> JointState received: median {p[0]:.0f} ms, p90 "
                     f"{p[1]:.0f} ms, p99 {p[2]:.0f} ms, max {lat.max():.0f} ms")
        # The first carve builds the carver's lookup tables (~1 s); the frames behind it wait.
        replay = np.array([gt_seen[s][0] for s in done if s in gt_seen])
        steady = lat[replay - replay.min() > WARMUP_SEC * 1e9]
        if len(steady):
            q = np.percentile(steady, [50, 90, 99])
            lines.append(f"    after the first {WARMUP_SEC:g} s (the carver's lookup tables): "
                         f"median {q[0]:.0f} ms, p90 {q[1]:.0f} ms, p99 {q[2]:.0f} ms")
    lines += _pace(timing.get("status", {}), stamps)
    est = np.stack([decode_joint_state(js[s][1], f"{out}: {names.JOINT_STATES_TOPIC}")
                    for s in done])
    est_j = {s: decode_points(joints[s][1], f"{out}: {names.JOINTS_TOPIC}", 14)
             for s in done if s in joints}
    index = {int(s): i for i, s in enumerate(stamps)}
    truth_j = None
    if gt_angles is not None:
        m = angle_metrics(est, gt_angles[[index[s] for s in done]])
        text = (f"  error vs ground truth: mean RMS {m['mean_rms_deg']:.2f} deg, heading "
                f"{m['heading_rms_deg']:.2f} deg")
        if gt_joints is not None and len(est_j) == len(done):
            truth_j = gt_joints[[index[s] for s in done]]
            text += (f", MPJPE "
                     f"{mpjpe_mm(np.stack([est_j[s] for s in done]), truth_j):.0f} mm")
        lines.append(text)
    picks = [done[i] for i in np.linspace(0, len(done) - 1, 4).round().astype(int)]
    grids = [decode_voxel_grid(voxels[s][1], f"{out}: {names.VOXELS_TOPIC}")
             if s in voxels else None for s in picks]
    skel = []
    for s in picks:
        d = {}
        if s in est_j:
            d["estimate"] = (est_j[s], "tab:red")
        if gt_joints is not None:
            d["ground truth"] = (gt_joints[index[s]], "tab:green")
        skel.append(d)
    png = out.with_suffix(".png")
    save_strip(str(png), grids, skel, titles=[f"frame {index[s]}" for s in picks])
    lines.append(f"  picture: {png}")
    return lines


def run_demo(args) -> int:
    from .pipeline import PoseEstimator

    bag = Path(args.bag) if args.bag else default_bag()
    out = Path(args.out).resolve()
    model = getattr(args, "model", None)
    stamps, gt_angles, gt_joints, topics = input_frames(bag)  # a missing/damaged bag: one line
    if len(stamps) == 0:
        raise VoxposeError(f"{bag}: no frames")
    PoseEstimator.load(model)  # one line for a missing or damaged model, before any node runs
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = out.with_name(out.name + ".partial.mcap")
    log_path = out.with_suffix(".log")
    print(f"voxpose demo: {bag.name}: {len(stamps)} frames through player, carver, estimator "
          f"and recorder over DDS (domain {demo_environment()['ROS_DOMAIN_ID']}); node output "
          f"in {log_path}", flush=True)

    def on_term(signum, frame):
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, on_term)
    try:
        with open(log_path, "w", encoding="utf-8") as log:
            timing = run_pipeline(bag.resolve(), partial, model, stamps, topics, log)
        partial.replace(out)
    finally:
        signal.signal(signal.SIGTERM, old)
        partial.unlink(missing_ok=True)
    for line in summarize(out, stamps, gt_angles, gt_joints, timing):
        print(line)
    return 0
