"""``player`` node: replays an MCAP bag onto its topics.

Messages go out as the recorded CDR bytes (``Publisher.publish(bytes)`` publishes raw), at the
recorded log-time spacing divided by ``rate`` (``rate: 0``: as fast as possible), once or in a
loop. The bag's ``rig.yaml`` attachment is published on the latched ``/rig``
(std_msgs/String, transient local), so that a carver gets the rig from the bag. The node exits
when the bag is done (unless ``loop``), after the subscribers acknowledged everything.

Header stamps are replayed as recorded: a looping player sends the same stamps again, which
the synchronizer counts as late/backwards.

Parameters: ``bag``, ``rate``, ``loop``, ``topics``, ``start_delay``, ``wait_for_subscribers``,
``wait_timeout``, ``wait_topics``, ``qos_depth``, ``linger``. See ``config/player.yaml``.
"""

from __future__ import annotations

import fnmatch
import sys
import threading
import time
from typing import List, Sequence

from rclpy.duration import Duration
from rclpy.node import Node

from voxpose_core.bag import BagReader

from . import qos, runtime

DEFAULTS = {
    "bag": "",
    "rate": 1.0,
    "loop": False,
    "topics": [],
    "start_delay": 0.0,
    "wait_for_subscribers": 0,
    "wait_timeout": 10.0,
    "wait_topics": [],
    "qos_depth": 100,
    "linger": 5.0,
}
DESCRIPTIONS = {
    "bag": "the MCAP bag to play (required)",
    "rate": "speed factor on the recorded timing; 0 plays as fast as possible",
    "loop": "play again from the start when done (the node then runs until stopped)",
    "topics": "topics to play; empty: every topic of the bag",
    "start_delay": "seconds to wait before the first message",
    "wait_for_subscribers": "before starting, wait until every topic has this many subscribers",
    "wait_timeout": "longest wait for those subscribers, seconds (then play anyway)",
    "wait_topics": "the topics (glob patterns) whose subscribers to wait for; empty: all",
    "qos_depth": "publisher queue depth (reliable, keep last)",
    "linger": "at the end, longest wait for the subscribers to acknowledge, seconds",
}


def schedule(log_times_ns: Sequence[int], rate: float) -> List[float]:
    """Seconds after the start at which each message is due (``rate`` 0: all at 0).

    The first message is due at 0; a message never waits for an earlier log time.
    """
    if not log_times_ns:
        return []
    if rate <= 0:
        return [0.0] * len(log_times_ns)
    t0 = log_times_ns[0]
    out, latest = [], 0.0
    for t in log_times_ns:
        latest = max(latest, (t - t0) / 1e9 / rate)
        out.append(latest)
    return out


def loop_gap_ns(log_times_ns: Sequence[int]) -> int:
    """Time between the last message of a pass and the first of the next: the mean spacing of
    the distinct log times (so a looped 30 Hz bag stays at 30 Hz)."""
    distinct = sorted(set(log_times_ns))
    if len(distinct) < 2:
        return 0
    return (distinct[-1] - distinct[0]) // (len(distinct) - 1)


class Player(Node):
    NODE_NAME = "player"

    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        p = runtime.declare(self, DEFAULTS, DESCRIPTIONS)
        if not p["bag"]:
            raise runtime.ParameterError("parameter 'bag' must name the MCAP file to play")
        if p["rate"] < 0:
            raise runtime.ParameterError(f"parameter 'rate' must be >= 0 (0: as fast as "
                                         f"possible), got {p['rate']}")
        if p["qos_depth"] < 1:
            raise runtime.ParameterError(f"parameter 'qos_depth' must be >= 1, got "
                                         f"{p['qos_depth']}")
        self.params = p
        self._reader = BagReader(p["bag"], require_rig=False)  # BagError: named file, problem
        topics = self._reader.topics()
        for t in p["topics"]:
            if t not in topics:
                self.get_logger().warning(f"parameter 'topics': {t} is not in {p['bag']}")
        chosen = {t: ty for t, ty in topics.items() if not p["topics"] or t in p["topics"]}
        self._pubs = {}
        for topic, type_name in chosen.items():
            try:
                cls = runtime.message_class(type_name)
            except ValueError as e:
                self.get_logger().error(f"topic {topic}: {e}; not played")
                continue
            self._pubs[topic] = self.create_publisher(cls, topic, qos.stream_qos(p["qos_depth"]))
        self._rig_pub = None
        try:
            rig_text = self._reader.rig_yaml()
        except Exception:
            rig_text = None
            self.get_logger().warning(f"{p['bag']}: no rig attachment; nothing on "
                                      f"{qos.RIG_TOPIC}")
        if rig_text is not None:
            string = runtime.message_class(qos.RIG_TYPE)
            self._rig_pub = self.create_publisher(string, qos.RIG_TOPIC, qos.latched_qos())
            self._rig_pub.publish(string(data=rig_text))
        self.sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._play, name="player", daemon=True)
        self._thread.start()

    # playing -------------------------------------------------------------------------------
    def _wait_for_subscribers(self) -> None:
        need = self.params["wait_for_subscribers"]
        if need <= 0:
            return
        end = time.monotonic() + self.params["wait_timeout"]
        while not self._stop.is_set():
            pats = self.params["wait_topics"]
            short = [t for t, pub in self._pubs.items()
                     if (not pats or any(fnmatch.fnmatchcase(t, q) for q in pats))
                     and pub.get_subscription_count() < need]
            if not short:
                return
            if time.monotonic() > end:
                self.get_logger().warning(
                    f"playing without {need} subscriber(s) on {len(short)} topic(s), e.g. "
                    f"{short[0]}, after {self.params['wait_timeout']} s")
                return
            self._stop.wait(0.05)

    def _play(self) -> None:
        try:
            self._wait_for_subscribers()
            if self._stop.wait(self.params["start_delay"]):
                return
            topics = list(self._pubs)
            log_times = [m[2] for m in self._reader.raw_messages(topics)]
            due = schedule(log_times, self.params["rate"])
            rate = self.params["rate"]
            gap = loop_gap_ns(log_times) / 1e9 / rate if rate > 0 else 0.0
            passes = 0
            start = time.monotonic()
            self.get_logger().info(f"playing {len(log_times)} messages on {len(topics)} topics "
                                   f"from {self.params['bag']} at rate {rate or 'max'}")
            while not self._stop.is_set():
                for (topic, _type, _lt, _pt, data), at in zip(
                        self._reader.raw_messages(topics), due):
                    wait = start + at - time.monotonic()
                    if wait > 0 and self._stop.wait(wait):
                        return
                    self._pubs[topic].publish(data)
                    self.sent += 1
                passes += 1
                if not self.params["loop"]:
                    break
                start += (due[-1] if due else 0.0) + gap
            self._finish()
        except Exception as e:  # the node says why it stopped, then exits non-zero
            self.get_logger().error(f"playing {self.params['bag']}: {type(e).__name__}: {e}")
            runtime.request_exit(self, 1)

    def _finish(self) -> None:
        end = time.monotonic() + self.params["linger"]
        for topic, pub in self._pubs.items():
            left = max(0.0, end - time.monotonic())
            if pub.get_subscription_count() and not pub.wait_for_all_acked(
                    Duration(nanoseconds=int(left * 1e9))):
                self.get_logger().warning(f"topic {topic}: not every message acknowledged "
                                          f"after {self.params['linger']} s")
        self.get_logger().info(f"done: {self.sent} messages sent")
        runtime.request_exit(self, 0)

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)


def main(args=None) -> int:
    return runtime.run_node(Player, args)


if __name__ == "__main__":
    sys.exit(main())
