"""The QoS profiles of the node suite, in one place so that publishers and subscribers match.

- :func:`stream_qos` for the contract's topics (images, camera info, ground truth, outputs):
  reliable, volatile, keep last ``depth``. It matches what a bag's channels record as offered
  (``voxpose_core.bag.OFFERED_QOS_PROFILES``). A reliable subscriber does not match a
  best-effort publisher: give such a subscriber :func:`best_effort_qos`.
- :func:`latched_qos` for ``/rig``: reliable, transient local, keep last 1, so that a node that
  starts later still gets the rig.
"""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

RIG_TOPIC = "/rig"
RIG_TYPE = "std_msgs/msg/String"


def stream_qos(depth: int = 10) -> QoSProfile:
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=int(depth),
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def best_effort_qos(depth: int = 10) -> QoSProfile:
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=int(depth),
                      reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)


def latched_qos() -> QoSProfile:
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def subscription_qos(reliability: str, depth: int) -> QoSProfile:
    """``reliable`` or ``best_effort`` (a node parameter) -> profile."""
    r = str(reliability).lower().replace("-", "_")
    if r == "reliable":
        return stream_qos(depth)
    if r == "best_effort":
        return best_effort_qos(depth)
    raise ValueError(f"reliability must be 'reliable' or 'best_effort', got {reliability!r}")
