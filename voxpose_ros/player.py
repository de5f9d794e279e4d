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


class Schedule:
    """When each message of a (looping) playback is due, in seconds after the start.

    Feed the log times of a pass in order to :meth:`due`; :meth:`next_pass` before replaying.
    The recorded spacing is divided by ``rate`` (0: everything due at once); a message never
    comes before an earlier one; the next pass starts one mean frame spacing (of the distinct
    log times) after the last message, so a looped 30 Hz bag stays at 30 Hz.
    """

    def __init__(self, rate: float):
        self.rate = float(rate)
        self._offset = 0.0
        self._reset()

    def _reset(self) -> None:
        self._t0 = self._last = self._max = None
        self._latest = 0.0
        self._distinct = 0

    def due(self, log_time_ns: int) -> float:
        if self._t0 is None:
            self._t0 = self._max = log_time_ns
        self._max = max(self._max, log_time_ns)
        if log_time_ns != self._last:
            self._distinct += 1
            self._last = log_time_ns
        if self.rate <= 0:
            return 0.0
        self._latest = max(self._latest, (log_time_ns - self._t0) / 1e9 / self.rate)
        return self._offset + self._latest

    def next_pass(self) -> None:
        if self.rate > 0 and self._distinct > 1:
            gap = (self._max - self._t0) / (self._distinct - 1) / 1e9 / self.rate
            self._offset += self._latest + gap
        self._reset()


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
            rate = self.params["rate"]
            clock = Schedule(rate)
            looping = " in a loop" if self.params["loop"] else ""
            self.get_logger().info(f"playing {len(topics)} topics from {self.params['bag']} "
                                   f"at rate {rate or 'max'}{looping}")
            start = time.monotonic()
            while not self._stop.is_set():
                sent = self.sent
                for topic, _type, log_time, _pt, data in self._reader.raw_messages(topics):
                    wait = start + clock.due(log_time) - time.monotonic()
                    if wait > 0 and self._stop.wait(wait):
                        return
                    self._pubs[topic].publish(data)
                    self.sent += 1
                if not self.params["loop"] or self.sent == sent:
                    break
                clock.next_pass()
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
