"""``recorder`` node: records topics to an MCAP bag from the wire bytes.

Subscriptions are raw (``raw=True``): the CDR bytes as received are written, never a
re-serialization (``serialize_message`` leaves uninitialized padding that rosbags rejects).
Schemas are the ros2msg texts of :mod:`voxpose_core.msgdefs` (or, for a type not bundled, the
installed ``.msg`` files composed the same way). The rig on the latched ``/rig`` topic (or the
``rig_file`` parameter) becomes the bag's ``rig.yaml`` attachment.

The bag is finished (summary and footer) on SIGINT/SIGTERM after taking the messages already
received; after a SIGKILL the file holds every finished chunk (``BagReader(..., recover=True)``).

An output that cannot be created (a missing or read-only directory) is one error line and exit
code 2 at start. A write that fails later (disk full, I/O error) is one error line naming the
file and the problem; the recorder then stops writing and exits with code 1. The file keeps the
chunks written before the failure and never gets its summary and footer, so it cannot pass for
a complete recording: MCAP readers report it as truncated (``BagReader`` refuses it, naming
``recover=True``, which reads it up to its last complete chunk).

Parameters: ``output``, ``topics`` (empty: every contract topic, cameras as they appear),
``chunk_size``, ``compression``, ``reliability``, ``qos_depth``, ``discovery_period``,
``rig_file``. See ``config/recorder.yaml``.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node

from voxpose_core import msgdefs, names
from voxpose_core.bag import DEFAULT_CHUNK_SIZE, BagWriter
from voxpose_core.errors import BagError, OutputError

from . import qos, runtime

_CAMERA_TOPIC = re.compile(r"^/cameras/[A-Za-z0-9_]+/(silhouette|camera_info)$")
_FIXED_TOPICS = {
    names.GT_JOINT_STATES_TOPIC: msgdefs.JOINT_STATE,
    names.GT_JOINTS_TOPIC: msgdefs.POSE_ARRAY,
    names.VOXELS_TOPIC: msgdefs.VOXEL_GRID,
    names.JOINT_STATES_TOPIC: msgdefs.JOINT_STATE,
    names.JOINTS_TOPIC: msgdefs.POSE_ARRAY,
}

DEFAULTS = {
    "output": "voxpose-recording.mcap",
    "topics": [],
    "chunk_size": DEFAULT_CHUNK_SIZE,
    "compression": "zstd",
    "reliability": "reliable",
    "qos_depth": 100,
    "discovery_period": 0.5,
    "rig_file": "",
}
DESCRIPTIONS = {
    "output": "the MCAP file to write (overwritten)",
    "topics": "topics to record; empty: every topic of the contract (docs/interfaces.md)",
    "chunk_size": "uncompressed bytes per MCAP chunk; a SIGKILL loses at most one chunk",
    "compression": "chunk compression: zstd, lz4 or none",
    "reliability": "subscription reliability: reliable or best_effort (for best-effort "
                   "publishers)",
    "qos_depth": "subscription queue depth",
    "discovery_period": "seconds between looks at the graph for new topics",
    "rig_file": "a voxpose-rig/1 file to attach as rig.yaml (else the /rig topic's)",
}


def contract_type(topic: str):
    """The message type the contract fixes for a topic, or None."""
    m = _CAMERA_TOPIC.match(topic)
    if m:
        return msgdefs.IMAGE if m.group(1) == "silhouette" else msgdefs.CAMERA_INFO
    return _FIXED_TOPICS.get(topic)


def ament_definition(type_name: str) -> str:
    """Full ros2msg text of a type from the installed ``share/<pkg>/msg/*.msg`` files,
    composed as :func:`voxpose_core.msgdefs.full_definition` does for the bundled ones."""
    import os

    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]

    def text_of(t: str) -> str:
        pkg, _, name = t.replace("/msg/", "/").partition("/")
        for prefix in prefixes:
            f = Path(prefix) / "share" / pkg / "msg" / f"{name}.msg"
            if f.is_file():
                return f.read_text(encoding="utf-8")
        raise BagError(f"no message definition of {t} in AMENT_PREFIX_PATH")

    seen = set()

    def append(t: str, depth: int) -> str:
        if depth <= 0:
            raise BagError(f"message definition of {type_name!r} recurses too deeply")
        out = text = text_of(t)
        for dep in msgdefs.dependencies(text, t.split("/")[0]):
            if dep not in seen:
                seen.add(dep)
                out += "\n" + msgdefs.DELIMITER + f"MSG: {dep}\n" + append(dep, depth - 1)
        return out

    return append(type_name, 50)


def definition_of(type_name: str):
    """None for a bundled type (BagWriter knows it), else the installed definition text."""
    try:
        msgdefs.full_definition(type_name)
        return None
    except BagError:
        return ament_definition(type_name)


class Recorder(Node):
    NODE_NAME = "recorder"
    drain_sec = 0.3  # after a signal, keep taking what DDS already received

    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        p = runtime.declare(self, DEFAULTS, DESCRIPTIONS)
        self._check(p)
        self.params = p
        self._writer = BagWriter(p["output"], chunk_size=p["chunk_size"],
                                 compression=p["compression"])  # OutputError: clear, at start
        self._failed = None
        self._qos = qos.subscription_qos(p["reliability"], p["qos_depth"])
        self._subs = {}
        self._with_info = runtime.executor_kind() != "events"
        self.counts = {}
        self._last_log = {}  # topic -> log time of its last message (ns)
        self._rig_text = None
        self._closed = False
        if p["rig_file"]:
            try:
                text = Path(p["rig_file"]).read_text(encoding="utf-8")
            except OSError as e:
                raise runtime.ParameterError(f"parameter 'rig_file': {p['rig_file']}: cannot "
                                             f"read: {e.strerror or e}") from None
            self._attach_rig(text, source=p["rig_file"])
        else:
            self.create_subscription(runtime.message_class(qos.RIG_TYPE), qos.RIG_TOPIC,
                                     self._on_rig, qos.latched_qos())
        self._wanted = list(p["topics"])
        for topic in self._wanted or list(_FIXED_TOPICS):
            if contract_type(topic) is not None:
                self._subscribe(topic, contract_type(topic))
        self._discover()
        self.create_timer(p["discovery_period"], self._discover)
        what = ", ".join(self._wanted) if self._wanted else "every contract topic"
        self.get_logger().info(f"recording {what} to {p['output']}")

    @staticmethod
    def _check(p) -> None:
        if not p["output"]:
            raise runtime.ParameterError("parameter 'output' must name a file")
        if p["chunk_size"] <= 0:
            raise runtime.ParameterError(f"parameter 'chunk_size' must be > 0 bytes, got "
                                         f"{p['chunk_size']}")
        if p["compression"].lower() not in ("zstd", "lz4", "none"):
            raise runtime.ParameterError(f"parameter 'compression' must be zstd, lz4 or none, "
                                         f"got {p['compression']!r}")
        if p["qos_depth"] < 1:
            raise runtime.ParameterError(f"parameter 'qos_depth' must be >= 1, got "
                                         f"{p['qos_depth']}")
        if not p["discovery_period"] > 0:
            raise runtime.ParameterError(f"parameter 'discovery_period' must be > 0 s, got "
                                         f"{p['discovery_period']}")
        try:
            qos.subscription_qos(p["reliability"], 1)
        except ValueError as e:
            raise runtime.ParameterError(f"parameter 'reliability': {e}") from None
        for t in p["topics"]:
            if not t.startswith("/"):
                raise runtime.ParameterError(f"parameter 'topics': {t!r} must be absolute "
                                             f"(start with '/')")

    # subscriptions -------------------------------------------------------------------------
    def _discover(self) -> None:
        """Subscribe to the wanted topics that have appeared on the graph."""
        for topic, types in self.get_topic_names_and_types():
            if topic in self._subs or topic == qos.RIG_TOPIC:
                continue
            fixed = contract_type(topic)
            if self._wanted and topic not in self._wanted:
                continue
            if not self._wanted and fixed is None:
                continue
            type_name = types[0] if types else None
            if fixed is not None and type_name != fixed:
                self._subs[topic] = None  # report once
                self.get_logger().error(f"topic {topic}: carries {type_name}, the contract "
                                        f"says {fixed}; not recorded")
                continue
            self._subscribe(topic, type_name)

    def _subscribe(self, topic: str, type_name: str) -> None:
        try:
            cls = runtime.message_class(type_name)
            definition = definition_of(type_name)
        except (ValueError, BagError) as e:
            self._subs[topic] = None
            self.get_logger().error(f"topic {topic}: {e}; not recorded")
            return

        if self._with_info:
            def on_message(data: bytes, info) -> None:
                self._write(topic, type_name, definition, data, info)
        else:  # the EventsExecutor cannot give a MessageInfo: log time = receive time
            def on_message(data: bytes) -> None:
                self._write(topic, type_name, definition, data, {})

        def incompatible(event) -> None:
            self.get_logger().error(
                f"topic {topic}: a publisher's QoS does not match this subscription "
                f"({event.last_policy_kind}); set parameter 'reliability' to best_effort for "
                f"best-effort publishers")

        self._subs[topic] = self.create_subscription(
            cls, topic, on_message, self._qos, raw=True,
            event_callbacks=SubscriptionEventCallbacks(incompatible_qos=incompatible))
        self.counts.setdefault(topic, 0)

    # writing -------------------------------------------------------------------------------
    def _write(self, topic, type_name, definition, data: bytes, info) -> None:
        if self._closed:
            return
        received = int(info.get("received_timestamp") or 0) or self.get_clock().now().nanoseconds
        sent = int(info.get("source_timestamp") or 0) or received
        # Readers sort by log time, and a topic's messages come in order, but a resent one (a
        # NACKed sample, e.g. the first of a writer that matched us late, as a restarted
        # node's) was received after the later ones that DDS held back for it: never log a
        # message before the topic's previous one.
        received = max(received, self._last_log.get(topic, received))
        self._last_log[topic] = received
        try:
            self._writer.write_raw(topic, type_name, data, received, sent, definition=definition)
            self.counts[topic] += 1
        except OutputError as e:
            self._stop_writing(e)
        except BagError as e:
            self.get_logger().error(f"topic {topic}: {e}")

    def _stop_writing(self, e: OutputError) -> None:
        """A failed write (disk full): one error, nothing more written, exit code 1."""
        if self._failed is None:
            self._failed = str(e)
            self.get_logger().error(f"{e}; recording stopped")
            self.close()
            runtime.request_exit(self, 1)

    def _on_rig(self, msg) -> None:
        self._attach_rig(msg.data, source=qos.RIG_TOPIC)

    def _attach_rig(self, text: str, source: str) -> None:
        if self._closed or text == self._rig_text:
            return
        try:
            self._writer.add_rig(text, log_time_ns=self.get_clock().now().nanoseconds)
            self._rig_text = text
            self.get_logger().info(f"attached the rig from {source} as {names.RIG_ATTACHMENT}")
        except OutputError as e:
            self._stop_writing(e)
        except BagError as e:
            self.get_logger().error(f"{source}: {e}")

    def close(self) -> None:
        """Finish the bag: summary and footer (idempotent). After a failed write, or when the
        summary cannot be written, the file is closed unfinished (``OutputError`` from the
        latter: ``run_node`` logs it and exits 1)."""
        if self._closed:
            return
        self._closed = True
        self._writer.close()
        n = sum(self.counts.values())
        busy = sum(1 for c in self.counts.values() if c)
        if self._failed:
            self.get_logger().warning(f"{self.params['output']} is unfinished: {n} messages "
                                      f"were taken before the failure; those in its complete "
                                      f"chunks read back with BagReader(recover=True)")
            return
        self.get_logger().info(f"wrote {n} messages on {busy} topics to {self.params['output']}")
        if self._rig_text is None:
            self.get_logger().warning(f"no rig received on {qos.RIG_TOPIC}: the bag has no "
                                      f"{names.RIG_ATTACHMENT} attachment")


def main(args=None) -> int:
    return runtime.run_node(Recorder, args)


if __name__ == "__main__":
    sys.exit(main())
