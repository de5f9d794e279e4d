"""``/diagnostics`` (diagnostic_msgs/msg/DiagnosticArray) from the carver and the estimator.

The pure functions of :mod:`voxpose_ros.diagnostics` on status dicts shaped like
``Carver.stats()`` / ``Estimator.stats()``: levels of a healthy camera (OK), one that missed
frames or went quiet (WARN) and one gone for ``stale_frames`` frames (ERROR); the carver WARN
while waiting for the rig or dropping frames; the estimator WARN when it skipped frames in the
last period; every key present, every count and time numeric.

One real-process test (localhost discovery, the random domain of conftest): a 60-frame cut of
the demo bag played at 30 Hz to the carver node; its DiagnosticArray has a status per camera
(hardware_id the camera) whose rate is within 20 % of 30 Hz, all OK, and the carver's own with
every frame carved; an estimator node next to it reports the model file it loaded.
"""

from __future__ import annotations

import math
import subprocess
import sys

import pytest

pytest.importorskip("diagnostic_msgs")

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402

from voxpose_ros import diagnostics  # noqa: E402

CAMS = ("cam0", "cam1", "cam2")
CAMERA_KEYS = ("rate_hz", "received", "bad", "missing", "late")
CARVER_KEYS = ("carved", "dropped", "carve_ms_median", "carve_ms_p99", "latency_ms_median",
               "latency_ms_p99", "min_views")
ESTIMATOR_KEYS = ("K", "M", "relevance_vectors", "model_version", "received", "published",
                  "skipped", "bad", "estimate_ms_median", "estimate_ms_p99",
                  "latency_ms_median", "latency_ms_p99")
MODEL = {"model": "/models/m.npz", "model_format": "voxpose-model", "model_version": 1,
         "features": "mppca", "K": 200, "M": 13, "relevance_vectors": 1793}


def carver_stats(carved=30, dropped=0, **cams):
    """A ``Carver.stats()`` dict: every camera healthy unless given (name -> changes)."""
    cameras = {c: {"rate_hz": 30.0, "received": 30, "bad": 0, "missing": 0, "late": 0,
                   "repeated": 0, "backwards": 0, **cams.get(c, {})} for c in CAMS}
    return {"node": "carver", "uptime_s": 1.0, "rig": list(CAMS), "carved": carved,
            "partial": 0, "dropped": dropped, "pending": 0,
            "carve_ms": {"median": 12.5, "p99": 30.25, "last": 11.0},
            "latency_ms": {"median": 40.0, "p99": 80.0, "last": 41.0}, "cameras": cameras}


def estimator_stats(received=30, published=30, skipped=0, bad=0):
    return {"node": "estimator", "uptime_s": 1.0, "model": MODEL["model"],
            "received": received, "published": published, "skipped": skipped, "bad": bad,
            "pending": 0, "predict_ms": {"median": 17.0, "p99": 25.0, "last": 16.0},
            "latency_ms": {}, "publishers": {"/voxels": 1},
            "subscribers": {"/joint_states": 2, "/joints": 0}}


def values(status) -> dict:
    return {kv.key: kv.value for kv in status.values}


def by_name(statuses) -> dict:
    return {s.name: s for s in statuses}


def assert_numeric(status, keys):
    v = values(status)
    for k in keys:
        assert k in v, (status.name, k)
        float(v[k])  # a number, or nan when not known yet


# ---------------------------------------------------------------------- carver, pure
def test_healthy_cameras_and_carver_are_ok_with_numeric_values():
    s = carver_stats()
    out = diagnostics.carver_statuses(s, carver_stats(carved=0), min_views=3, stale_frames=5)
    assert all(isinstance(x, DiagnosticStatus) for x in out)
    assert [x.name for x in out] == [f"voxpose carver: {c}" for c in CAMS] + ["voxpose carver"]
    for cam, st in zip(CAMS, out):
        assert st.level == DiagnosticStatus.OK and st.hardware_id == cam
        assert st.message == "30 Hz"
        assert_numeric(st, CAMERA_KEYS)
        assert float(values(st)["rate_hz"]) == 30.0 and values(st)["received"] == "30"
    me = out[-1]
    assert me.level == DiagnosticStatus.OK
    assert_numeric(me, CARVER_KEYS)
    v = values(me)
    assert (v["carved"], v["min_views"], v["carve_ms_median"], v["carve_ms_p99"]) == (
        "30", "3", "12.5", "30.25")


def test_a_camera_missing_frames_or_quiet_warns_and_one_gone_is_an_error():
    prev = carver_stats(cam1={"missing": 2})
    now = carver_stats(dropped=3, cam1={"missing": 5, "bad": 1},
                       cam2={"rate_hz": 0.0, "received": 12})
    out = by_name(diagnostics.carver_statuses(now, prev, min_views=3, stale_frames=5))
    assert out["voxpose carver: cam0"].level == DiagnosticStatus.OK
    cam1 = out["voxpose carver: cam1"]
    assert cam1.level == DiagnosticStatus.WARN
    assert "3 frames without it" in cam1.message and "1 bad images" in cam1.message
    cam2 = out["voxpose carver: cam2"]  # received some, nothing for 2 s: stale
    assert cam2.level == DiagnosticStatus.WARN and "no image" in cam2.message
    assert out["voxpose carver"].level == DiagnosticStatus.WARN
    assert "dropped 3" in out["voxpose carver"].message
    # the next period without news: back to OK
    again = by_name(diagnostics.carver_statuses(now, now, stale_frames=5))
    assert again["voxpose carver: cam1"].level == DiagnosticStatus.OK
    assert again["voxpose carver"].level == DiagnosticStatus.OK
    # gone for the stale window (stale_frames frames in a row): ERROR, whatever its rate
    gone = by_name(diagnostics.carver_statuses(now, now, stale={"cam1"}, stale_frames=5))
    assert gone["voxpose carver: cam1"].level == DiagnosticStatus.ERROR
    assert "5 or more frames in a row" in gone["voxpose carver: cam1"].message
    assert gone["voxpose carver: cam0"].level == DiagnosticStatus.OK
    for st in gone.values():
        assert_numeric(st, CAMERA_KEYS if st.hardware_id else CARVER_KEYS)


def test_first_period_counts_from_the_start_and_a_silent_camera_warns():
    s = carver_stats(cam0={"missing": 1}, cam1={"received": 0, "rate_hz": 0.0})
    out = by_name(diagnostics.carver_statuses(s))  # previous None: since the start
    assert out["voxpose carver: cam0"].level == DiagnosticStatus.WARN
    assert out["voxpose carver: cam1"].level == DiagnosticStatus.WARN
    assert out["voxpose carver: cam1"].message == "no image received"
    assert values(out["voxpose carver"])["min_views"] == "nan"


def test_no_rig_yet_only_the_carver_status_warns():
    s = {"node": "carver_k5", "uptime_s": 0.5, "rig": None, "carved": 0, "carve_ms": {},
         "latency_ms": {}}
    (st,) = diagnostics.carver_statuses(s)
    assert st.name == "voxpose carver_k5"  # a renamed node: its own names
    assert st.level == DiagnosticStatus.WARN and st.message == "waiting for the rig"
    assert_numeric(st, CARVER_KEYS)
    assert math.isnan(float(values(st)["carve_ms_median"]))


# ---------------------------------------------------------------------- estimator, pure
def test_estimator_names_the_model_and_warns_only_on_skips_in_the_last_period():
    st = diagnostics.estimator_status(estimator_stats(), MODEL, estimator_stats(20, 20))
    assert st.name == "voxpose estimator" and st.level == DiagnosticStatus.OK
    v = values(st)
    assert v["model"] == "/models/m.npz" and v["model_format"] == "voxpose-model"
    assert (v["K"], v["M"], v["relevance_vectors"]) == ("200", "13", "1793")
    assert_numeric(st, ESTIMATOR_KEYS)
    assert v["estimate_ms_median"] == "17.0" and v["latency_ms_median"] == "nan"
    assert (v["/voxels publishers"], v["/joint_states subscribers"], v["/joints subscribers"]) \
        == ("1", "2", "0")
    prev = estimator_stats(20, 18, skipped=2)
    skipping = diagnostics.estimator_status(estimator_stats(30, 24, skipped=6), MODEL, prev)
    assert skipping.level == DiagnosticStatus.WARN and "4 frames skipped" in skipping.message
    steady = diagnostics.estimator_status(estimator_stats(30, 24, skipped=6), MODEL,
                                          estimator_stats(30, 24, skipped=6))
    assert steady.level == DiagnosticStatus.OK


def test_model_info_of_the_bundled_model():
    from voxpose_core.pipeline import DEFAULT_MODEL, PoseEstimator

    est = PoseEstimator.load()
    info = diagnostics.model_info(est, DEFAULT_MODEL)
    assert info["model"] == str(DEFAULT_MODEL) and info["model_format"] == "voxpose-model"
    assert info["K"] == est.config.n_components == 200
    assert info["M"] == est.pose_pca_.n_components_ > 0
    assert info["relevance_vectors"] == est.regressor_.n_relevance_ > 0
    assert info["features"] == "mppca + moments (400)"  # the bundled model's feature map


# ---------------------------------------------------------------------- real processes
N_FRAMES = 60  # 2 s at 30 Hz: the carver's rate window is past its first (~1 s) carve
RATE_HZ = 30.0


def test_carver_and_estimator_publish_diagnostics(tmp_path):
    pytest.importorskip("rclpy")
    from test_carver_node import (Probe, cut_bag, node_env, play, start_carver, stop,
                                  voxel_cls)

    from voxpose_core import names
    from voxpose_core.pipeline import DEFAULT_MODEL

    bag = cut_bag(tmp_path / "bag.mcap", N_FRAMES)
    probe = Probe()
    probe.subscribe(diagnostics.TOPIC, DiagnosticArray)
    probe.subscribe(names.VOXELS_TOPIC, voxel_cls())
    carver = start_carver(tmp_path, status_period=0.5)
    est_log = open(tmp_path / "estimator.log", "wb")
    estimator = subprocess.Popen(  # idle (no input): only its status is looked at
        [sys.executable, "-m", "voxpose_ros.estimator", "--ros-args", "-p",
         "status_period:=0.5", "-p", "summary_period:=0.0", "-r", "/voxels:=/unused"],
        env=node_env(tmp_path), stdout=est_log, stderr=subprocess.STDOUT, cwd=tmp_path)

    def latest(name):
        """The newest status called ``name`` and the array it came in."""
        for arr in reversed(probe.got[diagnostics.TOPIC]):
            found = by_name(arr.status)
            if name in found:
                return arr, found
        return None, {}

    try:
        probe.wait_for(lambda: probe.subs[names.VOXELS_TOPIC].get_publisher_count() >= 1 and
                       latest("voxpose estimator")[0] is not None,
                       what="the carver and the estimator's diagnostics")
        play(bag, tmp_path)
        probe.wait_for(lambda: len(probe.got[names.VOXELS_TOPIC]) >= N_FRAMES,
                       what=f"{N_FRAMES} grids")
        n = len(probe.got[diagnostics.TOPIC])
        probe.wait_for(lambda: len(probe.got[diagnostics.TOPIC]) >= n + 2,
                       what="diagnostics after the last frame")
    finally:
        stop(carver, tmp_path)
        stop(estimator, tmp_path, "estimator")
        probe.close()
    arr, carver_st = latest("voxpose carver")
    assert arr.header.stamp.sec > 0
    cams = [s for s in arr.status if s.name.startswith("voxpose carver: ")]
    assert [s.hardware_id for s in cams] == [f"cam{i}" for i in range(6)]
    for s in cams:
        v = values(s)
        assert s.level == DiagnosticStatus.OK, (s.name, s.message)
        assert v["received"] == str(N_FRAMES) and v["missing"] == "0" and v["bad"] == "0"
        assert float(v["rate_hz"]) == pytest.approx(RATE_HZ, rel=0.2), s.name
    me = carver_st["voxpose carver"]
    assert values(me)["carved"] == str(N_FRAMES) and values(me)["min_views"] == "6"
    assert float(values(me)["carve_ms_median"]) > 0
    assert values(me)["/voxels subscribers"] == "1"  # the probe (the estimator listens elsewhere)
    assert not any(k.startswith("/cameras/") for k in values(me))  # those are per camera
    _, est = latest("voxpose estimator")
    v = values(est["voxpose estimator"])
    assert v["model"] == str(DEFAULT_MODEL) and v["model_format"] == "voxpose-model"
    assert int(v["K"]) == 200 and int(v["M"]) > 0 and int(v["relevance_vectors"]) > 0
    assert_numeric(est["voxpose estimator"], ESTIMATOR_KEYS)
    assert v["/unused publishers"] == "0"  # /voxels remapped to /unused: nobody publishes there
