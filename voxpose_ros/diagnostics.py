"""The nodes' status dicts as ``diagnostic_msgs``, for ``/diagnostics``.

``/diagnostics`` is the ROS standard topic (rqt_robot_monitor, Foxglove's diagnostics panels
read it). The carver and the estimator publish a ``DiagnosticArray`` there every
``status_period``, next to their JSON status on ``/voxpose/status``, built from the same dict
(``Carver.stats()``, ``Estimator.stats()``) by the pure functions here:

- :func:`carver_statuses`: one status per camera, ``voxpose <node>: <cam>`` with the camera as
  hardware_id (OK; WARN when it missed frames or sent bad images since the last period, or
  sent nothing for 2 s (the carver's rate window); ERROR when it has been missing from
  ``stale_frames`` frames in a row, the carver's "stopped" report), then one for the carver
  itself (WARN while waiting for the rig or when frames were dropped since the last period).
- :func:`estimator_status`: one status, ``voxpose <node>``, with the model in use (path,
  format and version, K, M, relevance vectors: :func:`model_info`); WARN when it skipped
  frames (overload) or got bad grids since the last period.

"Since the last period" compares with the previous status dict (``previous``; None: since the
start). Every value is a string, as KeyValue wants; a number that is not known yet (no latency
of a replayed bag, no carve before the first frame) is ``nan``.
"""

from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from . import qos

TOPIC = "/diagnostics"
OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR
CAMERA_KEYS = ("rate_hz", "received", "bad", "missing", "late", "repeated", "backwards")


def publisher(node):
    """A ``/diagnostics`` publisher on ``node`` (keep last 10, reliable, like
    diagnostic_updater's)."""
    return node.create_publisher(DiagnosticArray, TOPIC, qos.stream_qos(10))


def array(node, statuses) -> DiagnosticArray:
    """The statuses in one ``DiagnosticArray`` stamped with ``node``'s clock."""
    msg = DiagnosticArray(status=list(statuses))
    msg.header.stamp = node.get_clock().now().to_msg()
    return msg


def model_info(estimator, path) -> dict:
    """What :func:`estimator_status` reports of a loaded ``PoseEstimator``."""
    from voxpose_core.pipeline import MODEL_FORMAT, MODEL_VERSION

    c = estimator.config
    mm = getattr(estimator, "moment_map_", None)
    features = (f"{c.features} + moments ({mm.n_features_ - c.n_components})"
                if float(c.moments) > 0 and mm is not None else c.features)
    return {"model": str(path), "model_format": MODEL_FORMAT,  # load() refuses any other
            "model_version": MODEL_VERSION, "features": features,
            "K": int(estimator.config.n_components),
            "M": int(estimator.pose_pca_.n_components_),
            "relevance_vectors": int(estimator.regressor_.n_relevance_)}


def carver_statuses(stats: dict, previous: dict | None = None, stale=(), min_views=None,
                    stale_frames=None) -> list:
    """A carver's status dict -> one DiagnosticStatus per camera, then the carver's.

    Parameters
    ----------
    stats, previous : dict
        ``Carver.stats()`` now and at the previous period (None: the first period).
    stale : collection of str
        Cameras missing from ``stale_frames`` closed frames in a row (ERROR).
    min_views : int, optional
        k of n, the cameras a frame needs.
    """
    node = stats["node"]
    prev_cams = (previous or {}).get("cameras", {})
    out = []
    for cam, c in stats.get("cameras", {}).items():
        p = prev_cams.get(cam, {})
        if cam in stale:
            level, text = ERROR, (f"missing from {stale_frames} or more frames in a row: stopped"
                                  if stale_frames else "stopped")
        elif not c["received"]:
            level, text = WARN, "no image received"
        elif not c["rate_hz"]:
            level, text = WARN, "no image in the last 2 s"
        else:
            news = [f"{n} {what} since the last period" for n, what in (
                (c["missing"] - p.get("missing", 0), "frames without it"),
                (c["bad"] - p.get("bad", 0), "bad images")) if n > 0]
            level, text = (WARN, "; ".join(news)) if news else (OK, f"{c['rate_hz']:g} Hz")
        out.append(_status(level, f"voxpose {node}: {cam}", text, cam,
                           {k: c.get(k) for k in CAMERA_KEYS}))
    values = {"carved": stats["carved"], "partial": stats.get("partial"),
              "dropped": stats.get("dropped"), "pending": stats.get("pending"),
              "min_views": min_views, "cameras": len(stats.get("cameras", {})),
              **_percentiles("carve_ms", stats["carve_ms"]),
              **_percentiles("latency_ms", stats["latency_ms"]),
              **_matched(stats, cameras=False)}
    dropped = (stats.get("dropped") or 0) - (previous or {}).get("dropped", 0)
    if stats.get("rig") is None:
        level, text = WARN, "waiting for the rig"
    elif dropped > 0:
        level, text = WARN, f"dropped {dropped} incomplete frames since the last period"
    else:
        level, text = OK, f"carved {stats['carved']} frames"
    out.append(_status(level, f"voxpose {node}", text, "", values))
    return out


def estimator_status(stats: dict, model: dict, previous: dict | None = None):
    """An estimator's status dict and :func:`model_info` -> one DiagnosticStatus."""
    prev = previous or {}
    news = [f"{n} {what} since the last period" for n, what in (
        (stats["skipped"] - prev.get("skipped", 0), "frames skipped (overload)"),
        (stats["bad"] - prev.get("bad", 0), "bad grids")) if n > 0]
    level, text = (WARN, "; ".join(news)) if news else (
        OK, f"published {stats['published']} of {stats['received']} grids")
    values = {**model, **{k: stats[k] for k in ("received", "published", "skipped", "bad",
                                                 "pending")},
              **_percentiles("estimate_ms", stats["predict_ms"]),
              **_percentiles("latency_ms", stats["latency_ms"]),
              **_matched(stats)}
    return _status(level, f"voxpose {stats['node']}", text, "", values)


def _matched(stats: dict, cameras: bool = True) -> dict:
    """The node's matched ends: ``"<topic> publishers"`` (writers it hears) and ``"<topic>
    subscribers"`` (readers it reaches); without ``cameras``, not the per-camera inputs."""
    out = {}
    for kind in ("publishers", "subscribers"):
        for topic, n in (stats.get(kind) or {}).items():
            if cameras or not topic.startswith("/cameras/"):
                out[f"{topic} {kind}"] = n
    return out


def _percentiles(key: str, summary: dict) -> dict:
    return {f"{key}_{q}": summary.get(q) for q in ("median", "p99")}


def _value(v) -> str:
    return "nan" if v is None else str(v)


def _status(level, name: str, message: str, hardware_id: str, values: dict):
    return DiagnosticStatus(level=level, name=name, message=message, hardware_id=hardware_id,
                            values=[KeyValue(key=k, value=_value(v)) for k, v in values.items()])
