"""``estimator`` node: ``/voxels`` -> ``/joint_states`` and ``/joints``.

A thin adapter around :class:`voxpose_core.pipeline.PoseEstimator`: each
``voxpose_msgs/msg/VoxelGrid`` is converted (:func:`convert.msg_to_voxel_grid`), estimated
(``PoseEstimator.predict``: 3DSC -> MPPCA -> MVRVM -> 42 angles, FK -> 14 joints) and
published as the contract's ``sensor_msgs/msg/JointState`` (42 names) and
``geometry_msgs/msg/PoseArray`` (frame ``world``, identity orientations), both stamped with the
grid's header stamp, the capture stamp.

Overload: a frame takes ~10-12 ms, cameras come at 30 Hz, but the carver's first frame with a
subject builds its tables (~0.2-0.35 s), after which it sends the frames that waited in a burst.
The subscription callback only puts the message in a mailbox of ``queue_depth`` slots (default 32:
a burst of ~1 s at 30 Hz is absorbed; measured, 1 and 4 slots lose 8 and 4 frames of a 60 s
run to that start-up burst, 8 slots none in 60 s but 1 in a 10-min soak, 16 none in 10 min but
1 in a 60 s run on a slow hour of the ninth session, whose start-up burst lasted 0.6 s;
``bench/bench_pipeline_live.py``, ``bench/bench_soak.py``) and a worker thread
estimates what is there, so the executor keeps taking messages while a frame is estimated and
every message that is pushed out of the mailbox unestimated is counted (``skipped``). The worker
publishes (rclpy publishers are thread-safe); the single-threaded executor only moves messages.

Start-up: the model is loaded and one frame is estimated before ``/voxels`` is subscribed to
(:func:`warmup_grid`: the standing body model voxelized at l = h / 60): the first call builds
the 3DSC offset table and the caches of every stage (~0.2 s in a live process, against ~10 ms
for later frames), which a live pipeline would otherwise pay as skipped frames. Then the node
logs ``ready`` and its status says ``"ready": true``.

A malformed grid (sizes that disagree with the occupancy bytes, a wrong ``occupied_count``, a
non-positive ``voxel_size``, an empty grid) is logged naming the topic and the field, counted
(``bad``) and skipped; the node keeps running. A missing or damaged model is one line and exit
code 2 (``runtime.run_node``).

Status: every ``status_period`` a JSON ``std_msgs/String`` on ``/voxpose/status`` (counts,
estimate time (``predict_ms`` wall, ``predict_cpu_ms`` the estimating thread's CPU time of the
same: equal when the thread is never kept waiting), capture-to-publish latency of live stamps,
``publishers``: ``{"/voxels": matched publishers}``, ``subscribers``: output topic -> matched
subscriptions), like the carver's, and the same with the model in use as ``diagnostic_msgs/msg/DiagnosticArray`` on
``/diagnostics``; every ``summary_period`` and at shutdown one log line.

BLAS: the node runs OpenBLAS on one thread unless ``OPENBLAS_NUM_THREADS`` is set (it must be
set before NumPy loads, so it is done on import): on two busy cores a frame took 17 ms with one
thread and 53 ms with OpenBLAS's default thread pool.

Latency: the JointState is published as soon as the angles are known; the joints (FK) and the
PoseArray follow. With ``threads: 2`` the 3DSC of a frame's basis voxels is computed in two
blocks on two threads (SciPy's sparse kernel releases the GIL), on the core the carver leaves
idle while a frame is estimated; results are the same bit for bit. The default is 1: on this
project's 2-vCPU machine two threads were 9.1 -> 7.7 ms a frame alone, but not faster in the live
pipeline (median 26/29 ms against 24/28 ms, p99 worse; ``bench/bench_pipeline_live.py
--threads N``); on a machine with cores to spare, set 2.
``latency_ms`` is capture stamp -> JointState published, ``arrival_ms`` capture stamp -> grid
received.

Accuracy for time: ``turns: 2`` or ``4`` predicts each frame from 2 or 4 quarter turns of it and
averages them (``PoseEstimator.set_turns``; the bundled model's default is 1). The bundled
model's second stage (``refine: auto``, :mod:`voxpose_core.refine`) corrects each pose from the
grid along its estimated bones, twice: 7.37 -> 6.38 degrees on the test split for about 7 ms a
frame; ``refine: never`` estimates with the first stage alone.

Rigs with more cameras than the model's training rig (``recarve: auto``, the default): each grid
is carved again through the model's reference rig before it is estimated
(:mod:`voxpose_core.recarve`; 2-4 ms a frame: live with 8 cameras the estimate
took 15.0 ms median against 11.8 as carved, 24 ms capture -> JointState against 20, nothing
lost; ``bench/bench_recarve.py``, ``bench/bench_pipeline_live.py --bag <8-camera bag>``), so
that the hull is the kind the model was trained on (8 cameras: 23 % worse than the training rig
as carved, 2-5 % re-carved). The rig comes from ``rig_file`` or, when that is empty, the
latched ``/rig`` (as the carver's); until one is known grids are estimated as carved.
``always`` and ``never`` force it.

Parameters: ``model``, ``queue_depth``, ``recarve``, ``refine``, ``reliability``, ``rig_file``,
``status_period``, ``summary_period``, ``threads``, ``turns``. See ``config/estimator.yaml``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before NumPy loads (module docstring)

import json  # noqa: E402
import sys  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from collections import deque  # noqa: E402

from rclpy.node import Node  # noqa: E402

import numpy as np  # noqa: E402

from voxpose_core import names  # noqa: E402
from voxpose_core.grid import VoxelGrid  # noqa: E402
from voxpose_core.pipeline import DEFAULT_MODEL, PoseEstimator  # noqa: E402

from . import convert, diagnostics, qos, runtime  # noqa: E402
from .carver import STATUS_TOPIC, _Window  # noqa: E402

VOXEL_GRID_TYPE = "voxpose_msgs/msg/VoxelGrid"

DEFAULTS = {
    "model": "",
    "queue_depth": 32,
    "recarve": "auto",
    "refine": "auto",
    "reliability": "reliable",
    "rig_file": "",
    "status_period": 1.0,
    "summary_period": 10.0,
    "threads": 1,
    "turns": 0,
}
DESCRIPTIONS = {
    "model": "the model file (.npz); empty: the model bundled with voxpose",
    "queue_depth": "grids waiting to be estimated; when full the oldest is skipped, so the "
                   "newest is always kept (1: only the newest frame waits)",
    "recarve": "carve each grid again through the model's training rig: auto (when the rig "
               "has more cameras than that rig), always or never",
    "refine": "correct each pose from the hull along its estimated bones (the model's second "
              "stage): auto (when the model has one) or never",
    "reliability": "subscription reliability: reliable or best_effort",
    "rig_file": "the voxpose-rig/1 file of the cameras the grids were carved from (for "
                "recarve); empty: the latched /rig",
    "status_period": "seconds between JSON status messages on /voxpose/status",
    "summary_period": "seconds between summary log lines (0: only at shutdown)",
    "threads": "threads describing a frame's basis voxels (1: the worker thread alone)",
    "turns": "quarter-turn hypotheses averaged per frame: 1, 2 or 4 (0: the model's); more "
             "accurate, 2 costs ~3.5 ms a frame more, 4 ~20 ms",
}


class Estimator(Node):
    NODE_NAME = "estimator"

    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        p = self.params = runtime.declare(self, DEFAULTS, DESCRIPTIONS)
        if p["queue_depth"] < 1:
            raise runtime.ParameterError(f"parameter 'queue_depth' must be >= 1, got "
                                         f"{p['queue_depth']}")
        try:
            sub_qos = qos.subscription_qos(p["reliability"], max(10, p["queue_depth"]))
        except ValueError as e:
            raise runtime.ParameterError(f"parameter 'reliability': {e}") from None
        if p["threads"] < 1:
            raise runtime.ParameterError(f"parameter 'threads' must be >= 1, got "
                                         f"{p['threads']}")
        self.model_path = p["model"] or str(DEFAULT_MODEL)
        self._est = PoseEstimator.load(self.model_path)  # ModelError: one line, exit code 2
        self._est.set_threads(p["threads"])
        try:
            self._est.set_turns(p["turns"])
        except ValueError as e:
            raise runtime.ParameterError(f"parameter 'turns': {e}") from None
        try:
            self._est.set_recarve(p["recarve"])
        except ValueError as e:
            raise runtime.ParameterError(f"parameter 'recarve': {e}") from None
        if p["refine"] not in names.REFINE_POLICIES:
            raise runtime.ParameterError(f"parameter 'refine' must be one of "
                                         f"{', '.join(names.REFINE_POLICIES)}, got {p['refine']!r}")
        self._est.set_refine(p["refine"] != "never")
        self.rig, self._recarver = None, None
        if p["rig_file"]:
            from voxpose_core.errors import VoxposeError
            from voxpose_core.rig import load_rig

            try:
                self._use_rig(load_rig(p["rig_file"]), p["rig_file"])
            except (OSError, VoxposeError) as e:
                raise runtime.ParameterError(f"parameter 'rig_file': {e}") from None
        elif self._est.recarve != "never" and self._est.reference_rig_ is not None:
            self.create_subscription(runtime.message_class(qos.RIG_TYPE), qos.RIG_TOPIC,
                                     self._on_rig, qos.latched_qos())
        if self._est.recarve == "always" and self._recarver is None:
            self._use_rig(None, "recarve: always")
        self._joint_states = self.create_publisher(runtime.message_class(
            "sensor_msgs/msg/JointState"), names.JOINT_STATES_TOPIC, qos.stream_qos(10))
        self._joints = self.create_publisher(runtime.message_class(
            "geometry_msgs/msg/PoseArray"), names.JOINTS_TOPIC, qos.stream_qos(10))
        self._string = runtime.message_class(qos.RIG_TYPE)
        self._status = self.create_publisher(self._string, STATUS_TOPIC, qos.stream_qos(10))
        self._diagnostics, self._last_stats = diagnostics.publisher(self), None
        self._model_info = diagnostics.model_info(self._est, self.model_path)
        self.received = self.published = self.skipped = self.bad = 0
        self._mailbox = deque()
        self._cv = threading.Condition()
        self._busy = False
        self._stop = False
        self._predict_ms, self._latency_ms, self._arrival_ms = _Window(), _Window(), _Window()
        self._predict_cpu_ms = _Window()  # the estimating thread's CPU time of the same
        self._started = time.monotonic()
        self._last_bad = ("", -1e9)
        t0 = time.perf_counter()
        self._est.predict(warmup_grid(self._est.config.divisions))
        self.warmup_ms = (time.perf_counter() - t0) * 1e3
        self.ready = True
        self._voxels_sub = self.create_subscription(  # raw: garbage CDR is reported
            runtime.message_class(VOXEL_GRID_TYPE), names.VOXELS_TOPIC, convert.checked_callback(
                VOXEL_GRID_TYPE, names.VOXELS_TOPIC, self._on_voxels, self._on_undecodable),
            sub_qos, raw=True)
        self.create_timer(p["status_period"], self._publish_status)
        if p["summary_period"] > 0:
            self.create_timer(p["summary_period"], self._log_summary)
        self._worker = threading.Thread(target=self._work, name="estimator", daemon=True)
        self._worker.start()
        self.get_logger().info(f"ready: model {self.model_path} loaded, warm-up frame "
                               f"{self.warmup_ms:.0f} ms; estimating {names.VOXELS_TOPIC} -> "
                               f"{names.JOINT_STATES_TOPIC}, {names.JOINTS_TOPIC} "
                               f"(queue_depth {p['queue_depth']})")

    # the rig (for recarve) -------------------------------------------------------------------
    def _on_rig(self, msg) -> None:
        rig = runtime.rig_from_message(self, msg, "grids are estimated as carved")
        if rig is None:
            return
        if self.rig is None or not rig.allclose(self.rig):
            self._use_rig(rig, qos.RIG_TOPIC)

    def _use_rig(self, rig, source: str) -> None:
        self.rig = rig
        self._recarver = self._est.recarver_for(rig)  # read by the worker: one assignment
        ref = self._est.reference_rig_
        if self._recarver is not None:
            self.get_logger().info(
                f"re-carving every grid through the model's {len(ref)}-camera training rig "
                f"({source}: {len(rig) if rig is not None else '?'} cameras; recarve "
                f"{self._est.recarve})")
        elif rig is not None:
            self.get_logger().info(f"rig from {source}: {len(rig)} cameras; grids are estimated "
                                   f"as carved (recarve {self._est.recarve})")

    # the mailbox ---------------------------------------------------------------------------
    def _on_voxels(self, msg) -> None:
        arrival = (time.time_ns() - convert.stamp_ns(msg.header.stamp)) / 1e6
        with self._cv:
            self.received += 1
            if 0 <= arrival < 60e3:  # live stamps only
                self._arrival_ms.add(arrival)
            if len(self._mailbox) >= self.params["queue_depth"]:
                self._mailbox.popleft()
                self.skipped += 1
            self._mailbox.append(msg)
            self._cv.notify()

    def _on_undecodable(self, error) -> None:
        with self._cv:
            self.bad += 1
        self._log_bad(str(error))

    def _work(self) -> None:
        while True:
            with self._cv:
                while not self._mailbox and not self._stop:
                    self._cv.wait()
                if self._stop:
                    return
                msg = self._mailbox.popleft()
                self._busy = True
            try:
                self._estimate(msg)
            finally:
                with self._cv:
                    self._busy = False

    def _estimate(self, msg) -> None:
        topic = names.VOXELS_TOPIC
        try:
            stamp = convert.stamp_ns(msg.header.stamp)
            grid = convert.msg_to_voxel_grid(msg, topic)
            if grid.count == 0:
                raise convert.ConversionError(f"{topic}: field 'occupancy' has no occupied "
                                              f"voxel (occupied_count 0): nothing was carved")
            t0, c0 = time.perf_counter(), time.thread_time()
            recarver = self._recarver
            if recarver is not None:
                grid = recarver(grid)
            angles, root, scale = self._est.predict_angles(grid)
            took, cpu = time.perf_counter() - t0, time.thread_time() - c0
        except Exception as e:  # ConversionError names topic and field; anything else too
            self.bad += 1
            text = str(e) if isinstance(e, convert.ConversionError) else (
                f"{topic}: frame not estimated ({type(e).__name__}: {e})")
            self._log_bad(text)
            return
        # the angles go out first; the joints (FK) follow
        self._joint_states.publish(convert.joint_state_msg(angles, stamp))
        latency = (time.time_ns() - stamp) / 1e6
        t1, c1 = time.perf_counter(), time.thread_time()
        joints = self._est.joint_positions(angles, root, scale)[0]
        cpu += time.thread_time() - c1
        self._joints.publish(convert.pose_array_msg(joints, stamp))
        self.published += 1
        self._predict_ms.add((took + time.perf_counter() - t1) * 1e3)
        self._predict_cpu_ms.add(cpu * 1e3)
        if 0 <= latency < 60e3:  # live stamps only (a replayed bag's are long past)
            self._latency_ms.add(latency)

    def _log_bad(self, text: str) -> None:
        """Every bad grid is counted; the same complaint is logged at most once a second."""
        now = time.monotonic()
        last_text, last_t = self._last_bad
        if text != last_text or now - last_t > 1.0:
            self._last_bad = (text, now)
            self.get_logger().error(f"{text}; skipped")

    # status --------------------------------------------------------------------------------
    def stats(self) -> dict:
        with self._cv:
            pending = len(self._mailbox) + int(self._busy)
        return {"node": self.get_name(), "uptime_s": round(time.monotonic() - self._started, 1),
                "model": self.model_path, "ready": self.ready, "received": self.received,
                "recarve": self._recarver is not None, "refine": self._est.refine,
                "published": self.published, "skipped": self.skipped, "bad": self.bad,
                "pending": pending, "predict_ms": self._predict_ms.summary(),
                "predict_cpu_ms": self._predict_cpu_ms.summary(),
                "latency_ms": self._latency_ms.summary(),
                "arrival_ms": self._arrival_ms.summary(),
                # matched ends (resolved topic names): writers it hears, readers it reaches
                "publishers": runtime.matched([self._voxels_sub]),
                "subscribers": runtime.matched([self._joint_states, self._joints])}

    def _publish_status(self) -> None:
        s = self.stats()
        self._status.publish(self._string(data=json.dumps(s, sort_keys=True)))
        self._diagnostics.publish(diagnostics.array(self, [diagnostics.estimator_status(
            s, self._model_info, self._last_stats)]))
        self._last_stats = s

    def summary_line(self) -> str:
        s = self.stats()
        ms = s["predict_ms"].get("median", float("nan"))
        return (f"summary: received {s['received']} grids, published {s['published']}, skipped "
                f"{s['skipped']} (overload), bad {s['bad']}, pending {s['pending']}; estimate "
                f"{ms} ms median")

    def _log_summary(self) -> None:
        self.get_logger().info(self.summary_line())

    def close(self) -> None:
        with self._cv:
            self._stop = True
            self._cv.notify()
        if self._worker.is_alive():
            self._worker.join(timeout=5.0)  # the frame being estimated (~0.1 s)
        self._log_summary()


def warmup_grid(divisions: float = 60.0, height: float = 1.75) -> VoxelGrid:
    """The standing body model (:mod:`voxpose_core.body`, T-pose) voxelized at l = h /
    ``divisions``: a frame like a carved one, for warming the estimator up."""
    from voxpose_core.body import BodyModel, points_inside, standing_pose

    jnames, pos, rot = standing_pose(height, arms="tpose")
    centres, A = BodyModel(height).ellipsoids(jnames, pos[0], rot[0])
    l = height / divisions
    lo = centres.min(0) - 0.15 * height
    shape = tuple(int(n) for n in np.ceil((centres.max(0) + 0.15 * height - lo) / l))
    ijk = np.indices(shape).reshape(3, -1).T
    inside = points_inside(lo + ijk * l, centres, A)
    return VoxelGrid(lo, l, inside.reshape(shape))


def main(args=None) -> int:
    return runtime.run_node(Estimator, args, executor="events")


if __name__ == "__main__":
    sys.exit(main())
