"""``carver`` node: silhouettes of every camera of the rig -> ``/voxels``.

The rig comes from ``rig_file`` or the latched ``/rig``; the ``/cameras/<cam>/silhouette``
subscriptions are made once it is known. Each image is checked against the rig (encoding
mono8, width, height, step, data length: :func:`convert.image_to_array`); a bad one is logged
with its topic and field, counted, and skipped. Frames are paired by header stamp
(:class:`~voxpose_core.sync.StampSynchronizer`, a timer calls ``poll``), carved by
:class:`~voxpose_core.carve.AdaptiveCarver` and published as ``voxpose_msgs/msg/VoxelGrid``
stamped with the capture stamp, frame ``world``. Carving runs in the executor's thread (a
carving thread starves the receiving one on two cores, and frames then time out); the time
spent carving is left out of ``timeout_ms``.

Start-up: the rig's tables (the coarse lookup tables; scipy's labelling) are built and an empty
frame is carved before the camera subscriptions are made, then the node logs ``ready`` and its
status says ``"ready": true``. The fine tables depend on the subject's height, measured on the
first frame with a subject: that frame projects only its window's columns (~0.2 s instead of
~1.2 s for the whole volume), and the node projects the rest between frames
(``AdaptiveCarver.prepare``, a few ms at a time), so later frames never wait for a table.

Carving on arrival (``carve_on_arrival``, default on): each image is tested against its frame
when it arrives (:meth:`AdaptiveCarver.begin`, :class:`~voxpose_core.carve.FrameCarve`): the first
one tests the whole window, the next ones the voxels still alive, so when the frame completes
only its last image is left (~1 ms instead of ~4 ms for 6 cameras), and the frame's result is
bit for bit the whole-frame carve's. Off: each frame is carved once complete.

k of n: with ``min_views: k`` a frame that lacks cameras (one stopped, or sent a bad image) is
carved from the ones it has when at least k are there, a missing camera counting as one that
sees nothing (a voxel needs k cameras' silhouettes); with fewer it is dropped and counted. A
camera that comes back is simply in the next frames again. Which cameras are live, their
counts and rates: :class:`voxpose_core.camera_health.CameraHealth`.

Status: every ``status_period`` a JSON ``std_msgs/String`` on ``/voxpose/status`` (per-camera
rates, counts, carve time and capture-to-publish latency); every
``summary_period`` and at shutdown one log line with the counts. Status keys: ``node``,
``uptime_s``, ``rig``, ``carved``, ``partial`` (k of n), ``dropped``, ``pending``,
``carve_ms`` (a frame's whole carve), ``finish_ms`` (what was left of it when its last image
came), ``complete_ms`` (capture stamp to the frame complete) and ``latency_ms`` (capture stamp to
``/voxels`` published) (``median``, ``p99``, ``last``; latencies only for live stamps),
``ready``, ``cameras``: name -> ``rate_hz``, ``received``, ``bad``, ``lost``, ``losses``,
``missing``, ``late``, ``repeated``, ``backwards``; ``publishers``: input topic -> matched
publishers, ``subscribers``: ``{"/voxels": matched subscriptions}`` (a tool that starts a
stream waits for these, not for its own view of the graph: discovery is per participant and
can take seconds). The same, as ``diagnostic_msgs/msg/DiagnosticArray``, on ``/diagnostics``
(:mod:`voxpose_ros.diagnostics`: a status per camera and one for the carver).

Topics of cameras that are not in the rig, or that carry another type, are reported once; a
camera missing from ``stale_frames`` frames in a row is reported, and its return.
"""

from __future__ import annotations

import json
import sys
import time
from collections import deque

import numpy as np
from rclpy.node import Node

from voxpose_core import names
from voxpose_core.camera_health import CameraHealth
from voxpose_core.carve import AdaptiveCarver
from voxpose_core.errors import VoxposeError
from voxpose_core.rig import capture_volume, load_rig
from voxpose_core.sync import StampSynchronizer

from . import convert, diagnostics, qos, runtime

STATUS_TOPIC = "/voxpose/status"
IMAGE_TYPE = "sensor_msgs/msg/Image"
IDLE_MS = 8.0  # no image for this long (and no open frame): time to prepare tables

DEFAULTS = {
    "rig_file": "",
    "slop_ms": 1.0,
    "timeout_ms": 200.0,
    "min_views": 0,
    "outside": "carve",
    "queue_depth": 60,
    "reliability": "reliable",
    "poll_ms": 20.0,
    "status_period": 1.0,
    "summary_period": 10.0,
    "stale_frames": 5,
    "carve_on_arrival": True,
}
DESCRIPTIONS = {
    "rig_file": "a voxpose-rig/1 file; empty: the rig on the latched /rig topic",
    "slop_ms": "largest stamp difference within one frame, ms",
    "timeout_ms": "an incomplete frame is closed this long after its first image, ms",
    "min_views": "k of n: carve a frame with at least this many cameras; 0: all of them",
    "outside": "a voxel outside a camera's image: carve (rejected) or keep",
    "queue_depth": "subscription queue depth per camera (covers the ~1 s first carve)",
    "reliability": "subscription reliability: reliable or best_effort",
    "poll_ms": "period of the timer that closes timed-out frames, ms",
    "status_period": "seconds between JSON status messages on /voxpose/status",
    "summary_period": "seconds between summary log lines (0: only at shutdown)",
    "stale_frames": "a camera missing from this many frames in a row is reported as stopped",
    "carve_on_arrival": "carve each image as it arrives (false: the whole frame once complete)",
}


class _Window:
    """Recent values for rates and percentiles (bounded)."""

    def __init__(self, n: int = 300):
        self.values = deque(maxlen=n)

    def add(self, v: float) -> None:
        self.values.append(float(v))

    def summary(self) -> dict:
        if not self.values:
            return {}
        a = np.asarray(list(self.values))
        return {"median": round(float(np.median(a)), 3),
                "p99": round(float(np.percentile(a, 99)), 3), "last": round(a[-1], 3)}


class Carver(Node):
    NODE_NAME = "carver"

    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        p = self.params = runtime.declare(self, DEFAULTS, DESCRIPTIONS)
        self._check(p)
        self._qos = qos.subscription_qos(p["reliability"], p["queue_depth"])
        self._voxels = self.create_publisher(runtime.message_class(
            "voxpose_msgs/msg/VoxelGrid"), names.VOXELS_TOPIC, qos.stream_qos(10))
        self._string = runtime.message_class(qos.RIG_TYPE)
        self._status = self.create_publisher(self._string, STATUS_TOPIC, qos.stream_qos(10))
        self._diagnostics, self._last_stats = diagnostics.publisher(self), None
        self.rig = self._sync = self._carver = self.health = None
        self.ready = False
        self._subs, self._reported = {}, set()
        self.carved = 0
        self._carve_ms, self._finish_ms = _Window(), _Window()
        self._latency_ms, self._complete_ms = _Window(), _Window()
        self._started = time.monotonic()
        if p["rig_file"]:
            try:
                self._setup(load_rig(p["rig_file"]), p["rig_file"])
            except (OSError, VoxposeError) as e:
                raise runtime.ParameterError(f"parameter 'rig_file': {e}") from None
        else:
            self.create_subscription(self._string, qos.RIG_TOPIC, self._on_rig,
                                     qos.latched_qos())
            self.get_logger().info(f"waiting for the rig on {qos.RIG_TOPIC}")
        self.create_timer(p["poll_ms"] / 1e3, self._poll)
        self.create_timer(p["status_period"], self._publish_status)
        if p["summary_period"] > 0:
            self.create_timer(p["summary_period"], self._log_summary)
        self.create_timer(1.0, self._check_graph)

    @staticmethod
    def _check(p) -> None:
        for k in ("timeout_ms", "poll_ms", "status_period"):
            if not p[k] > 0:
                raise runtime.ParameterError(f"parameter '{k}' must be > 0, got {p[k]}")
        if p["slop_ms"] < 0 or p["min_views"] < 0 or p["queue_depth"] < 1:
            raise runtime.ParameterError("parameters 'slop_ms' and 'min_views' must be >= 0 "
                                         "and 'queue_depth' >= 1")
        if p["outside"] not in ("carve", "keep"):
            raise runtime.ParameterError(f"parameter 'outside' must be carve or keep, got "
                                         f"{p['outside']!r}")
        try:
            qos.subscription_qos(p["reliability"], 1)
        except ValueError as e:
            raise runtime.ParameterError(f"parameter 'reliability': {e}") from None

    # the rig -------------------------------------------------------------------------------
    def _on_rig(self, msg) -> None:
        rig = runtime.rig_from_message(self, msg, "still waiting for a usable rig")
        if rig is None:
            return
        if self.rig is None:
            try:
                self._setup(rig, qos.RIG_TOPIC)
            except runtime.ParameterError as e:
                self.get_logger().error(f"{e}; still waiting for a usable rig")
        elif not rig.allclose(self.rig):
            self.get_logger().warning(f"{qos.RIG_TOPIC}: a different rig arrived; still "
                                      f"carving with the first (restart the node to change)")

    def _setup(self, rig, source: str) -> None:
        p = self.params
        n = len(rig)
        k = p["min_views"] or n
        if k > n:
            raise runtime.ParameterError(f"parameter 'min_views' is {k} but the rig from "
                                         f"{source} has {n} cameras")
        t0 = time.perf_counter()
        self._carver = AdaptiveCarver(list(rig), capture_volume(rig), outside=p["outside"],
                                      min_views=None if k == n else k)
        self._sync = StampSynchronizer(rig.names, slop_ns=int(p["slop_ms"] * 1e6),
                                       timeout_ns=int(p["timeout_ms"] * 1e6), min_cameras=k,
                                       report_dropped=True)  # CameraHealth sees every frame
        self._empty = {c.name: np.zeros((c.height, c.width), np.uint8) for c in rig}
        self._carver.carve([self._empty[c] for c in rig.names])  # warm-up: no subject, no state
        self.health = CameraHealth(rig.names, stale_frames=p["stale_frames"])
        self._bad_logged = {}
        self._busy_ns = self._last_image_ns = 0
        self._index = {c: i for i, c in enumerate(rig.names)}
        self._parts = {}  # frame stamp -> FrameCarve, or None: that frame is carved whole
        self.rig = rig
        self._stamps = convert.StampWatch(self.get_logger(), rig.names, int(p["slop_ms"] * 1e6))
        image = runtime.message_class(IMAGE_TYPE)
        for cam in rig:
            topic = names.silhouette_topic(cam.name)
            self._subs[topic] = self.create_subscription(image, topic, convert.checked_callback(
                IMAGE_TYPE, topic, lambda m, cam=cam, topic=topic: self._on_image(cam, topic, m),
                lambda e, cam=cam: self._log_bad(cam.name, f"{e}; image skipped")),
                self._qos, raw=True)  # raw: garbage CDR is reported, not dropped unseen
            self._subs[names.camera_info_topic(cam.name)] = convert.watch_camera_info(
                self, cam, self._qos)
        self.ready = True
        self.get_logger().info(f"ready: carving {n} cameras ({', '.join(rig.names)}) from "
                               f"{source}; min_views {k} of {n}; tables built in "
                               f"{(time.perf_counter() - t0) * 1e3:.0f} ms")

    # frames ----------------------------------------------------------------------------------
    def _on_image(self, cam, topic: str, msg) -> None:
        now = time.monotonic_ns()
        try:
            sil = convert.image_to_array(msg, topic, ("mono8",), cam.width, cam.height,
                                         expected_by=f"the rig (camera {cam.name})")
        except convert.ConversionError as e:
            self._log_bad(cam.name, f"{e}; image skipped")
            return
        stamp = convert.stamp_ns(msg.header.stamp)
        self._stamps.check(cam.name, topic, stamp)  # repeats, backwards, never matching: logged
        self.health.on_image(cam.name, now)
        self._last_image_ns = now
        frames = self._sync.add(cam.name, stamp, sil, self._sync_now())
        if self.params["carve_on_arrival"] and self._sync.joined_ is not None:
            self._carve_part(self._sync.joined_, cam.name, sil)
        self._carve(frames)

    def _carve_part(self, key: int, name: str, sil) -> None:
        """Test one image against its frame as it arrives (``AdaptiveCarver.begin``), so that
        when the frame completes only its last image is left to carve. One frame at a time:
        a frame that opens while an older one is still open (frames overlapping: a late camera,
        a backlog) is carved whole when it completes, so that each frame's window is the one
        its predecessor left, as when carving whole frames."""
        if key not in self._parts:
            part = None if self._parts else self._carver.begin()  # an older frame is open
            self._parts[key] = None if part is None else [part, 0.0]
        entry = self._parts[key]
        if entry is None:
            return
        t0 = time.perf_counter()
        try:
            entry[0].add(self._index[name], sil)
        except VoxposeError as e:  # not expected: the image was checked on arrival
            self.get_logger().error(f"frame {key}: {e}; carved whole when complete")
            self._parts[key] = None
        took = time.perf_counter() - t0
        self._busy_ns += int(took * 1e9)
        entry[1] += took * 1e3  # the frame's carve time so far (the whole carve in carve_ms)

    def _log_bad(self, cam: str, text: str) -> None:
        """Count a bad image; log it unless the same text was logged for it < 1 s ago."""
        self.health.on_bad(cam)
        now = time.monotonic()
        last_text, last_t = self._bad_logged.get(cam, (None, -1e9))
        if text != last_text or now - last_t > 1.0:
            self._bad_logged[cam] = (text, now)
            self.get_logger().error(text)

    def _sync_now(self) -> int:
        """The synchronizer's clock: monotonic time minus the time spent carving, so that
        frames queued behind a long carve (the first with a subject, ~0.2 s) or table
        preparation do not time out for our own delay: ``timeout_ms`` is time spent waiting for a camera."""
        return time.monotonic_ns() - self._busy_ns

    def _poll(self) -> None:
        if self._sync is not None:
            self._carve(self._sync.poll(self._sync_now()))
            self._prepare()

    def _prepare(self) -> None:
        """A few ms of the fine tables not projected yet (module docstring), when idle: no open
        frame and no image for ``IDLE_MS`` (a backlog drains first)."""
        idle = (self._sync.pending == 0
                and time.monotonic_ns() - self._last_image_ns > IDLE_MS * 1e6)
        if idle and not self._carver.prepared:
            t0 = time.perf_counter()
            self._carver.prepare()
            self._busy_ns += int((time.perf_counter() - t0) * 1e9)

    def _carve(self, frames) -> None:
        """Carve and publish the frames to use; all of them (dropped ones too) go to
        CameraHealth first."""
        self._track(frames)
        for fr in frames:
            part, early_ms = self._parts.pop(fr.stamp_ns, None) or (None, 0.0)
            if fr.dropped:
                continue
            sils = [fr.items.get(c, self._empty[c]) for c in self.rig.names]
            complete = (time.time_ns() - fr.stamp_ns) / 1e6
            if 0 <= complete < 60e3:  # live stamps only
                self._complete_ms.add(complete)
            t0 = time.perf_counter()
            try:
                grid = self._carver.carve(sils) if part is None else part.finish(sils)
            except VoxposeError as e:  # not expected: the images were checked on arrival
                self.get_logger().error(f"frame {fr.stamp_ns}: {e}; not carved")
                continue
            took = time.perf_counter() - t0
            self._busy_ns += int(took * 1e9)
            self._carve_ms.add(took * 1e3 + early_ms)  # the frame's whole carve
            self._finish_ms.add(took * 1e3)  # what was left when it completed
            self._voxels.publish(convert.voxel_grid_to_msg(grid, fr.stamp_ns))
            self.carved += 1
            latency = (time.time_ns() - fr.stamp_ns) / 1e6
            if 0 <= latency < 60e3:  # live stamps only (a replayed bag's are long past)
                self._latency_ms.add(latency)

    # graph, status, summary -------------------------------------------------------------------
    def _check_graph(self) -> None:
        """Report once a silhouette topic of a camera not in the rig, or of another type."""
        if self.rig is None:
            return
        for topic, types in self.get_topic_names_and_types():
            m = camera_of_topic(topic)
            if m is None or topic in self._reported:
                continue
            if m not in self.rig:
                self._reported.add(topic)
                self.get_logger().warning(f"{topic}: camera {m!r} is not in the rig "
                                          f"{list(self.rig.names)}; ignored")
            elif any(t != IMAGE_TYPE for t in types):
                self._reported.add(topic)
                self.get_logger().error(f"{topic}: a publisher sends {', '.join(types)}; the "
                                        f"contract says {IMAGE_TYPE}; those are not received")

    def _track(self, frames) -> None:
        """Log the cameras lost (missing from ``stale_frames`` closed frames in a row) or back,
        in the order of the frames (dropped ones included) that made them."""
        for ev in self.health.on_frames(frames, self._sync.missing_):
            if ev.kind == "back":
                self.get_logger().info(f"camera {ev.camera}: back in the frames")
                continue
            k = self._sync.min_cameras
            what = (f"carving with {k} of {len(self.rig)}" if k < len(self.rig)
                    else "frames are dropped")
            self.get_logger().warning(f"camera {ev.camera}: missing from {ev.missing_run} "
                                      f"frames in a row; {what}")

    def stats(self) -> dict:
        out = {"node": self.get_name(), "uptime_s": round(time.monotonic() - self._started, 1),
               "rig": None if self.rig is None else list(self.rig.names), "carved": self.carved,
               "ready": self.ready, "carve_ms": self._carve_ms.summary(),
               "finish_ms": self._finish_ms.summary(),
               "latency_ms": self._latency_ms.summary(),
               "complete_ms": self._complete_ms.summary(),
               # matched ends (resolved topic names): writers it hears, readers it reaches
               "publishers": runtime.matched(self._subs.values()),
               "subscribers": runtime.matched([self._voxels])}
        if self._sync is None:
            return out
        s = self._sync.stats()
        out.update(partial=s["partial"], dropped=s["dropped"], pending=s["pending"],
                   cameras=self.health.stats(time.monotonic_ns(), s))
        return out

    def _publish_status(self) -> None:
        s = self.stats()
        self._status.publish(self._string(data=json.dumps(s, sort_keys=True)))
        ready = self.rig is not None
        self._diagnostics.publish(diagnostics.array(self, diagnostics.carver_statuses(
            s, self._last_stats, stale=self.health.lost_ if ready else (),
            min_views=self._sync.min_cameras if ready else None,
            stale_frames=self.params["stale_frames"])))
        self._last_stats = s

    def summary_line(self) -> str:
        s = self.stats()
        if self.rig is None:
            return "no rig received: nothing carved"
        per = lambda key: {c: v[key] for c, v in s["cameras"].items() if v[key]}  # noqa: E731
        ms = s["carve_ms"].get("median", float("nan"))
        return (f"summary: carved {s['carved']} frames ({s['partial']} with k of n), dropped "
                f"{s['dropped']} incomplete, pending {s['pending']}; missing {per('missing')}, "
                f"late {per('late')}, bad {per('bad')}; received {per('received')}; carve "
                f"{ms} ms median")

    def _log_summary(self) -> None:
        self.get_logger().info(self.summary_line())

    def close(self) -> None:
        self._log_summary()


def camera_of_topic(topic: str):
    """The camera of a ``/cameras/<cam>/silhouette`` topic, or None."""
    from voxpose_core.bag import SILHOUETTE_TOPIC_RE

    m = SILHOUETTE_TOPIC_RE.match(topic)
    return m.group(1) if m else None


def main(args=None) -> int:
    return runtime.run_node(Carver, args, executor="events")


if __name__ == "__main__":
    sys.exit(main())
