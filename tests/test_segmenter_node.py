"""The segmenter node as a real process over real DDS.

A probe node in the test process (``Probe`` of test_carver_node) publishes camera images: first
the empty room (the node learns its background model from them), then frames with the person;
the silhouettes must come back with the images' headers (stamp, frame id) and agree with
``BackgroundModel.apply`` run offline on the same frames (IoU > 0.95; in practice identical).
On the Utrecht 4-camera videos (bgr8, two cameras; skipped when ../shared is absent) and on a
small synthetic mono8 room that needs no data.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import numpy as np
import pytest

pytest.importorskip("rclpy")

from test_carver_node import Probe, node_env  # noqa: E402
from voxpose_core.segment import BackgroundModel, read_video  # noqa: E402

START_NS = 1_700_000_000_000_000_000
PERIOD_NS = 20_000_000


@pytest.fixture()
def probe():
    p = Probe()
    yield p
    p.close()


def iou(a, b) -> float:
    a, b = a != 0, b != 0
    union = np.count_nonzero(a | b)
    return 1.0 if union == 0 else np.count_nonzero(a & b) / union


def run_segmenter(probe, tmp_path, cams, background, video, encoding, **params):
    """Start the node, publish background then video frames per camera; returns
    (silhouette messages per camera, the node's log)."""
    import yaml
    from sensor_msgs.msg import Image

    from voxpose_ros.convert import array_to_image

    f = tmp_path / "segmenter.yaml"
    f.write_text(yaml.safe_dump({"segmenter": {"ros__parameters": {
        "cameras": list(cams), "background_frames": len(background[cams[0]]),
        "queue_depth": 100, **params}}}))
    log = open(tmp_path / "segmenter.log", "wb")
    node = subprocess.Popen([sys.executable, "-m", "voxpose_ros.segmenter", "--ros-args",
                             "--params-file", str(f)], env=node_env(tmp_path), stdout=log,
                            stderr=subprocess.STDOUT, cwd=tmp_path)
    try:
        pubs = {}
        for c in cams:
            pubs[c] = probe.publisher(f"/cameras/{c}/image", Image)
            probe.subscribe(f"/cameras/{c}/silhouette", Image)
        probe.wait_for(lambda: all(p.get_subscription_count() for p in pubs.values()) and
                       all(probe.subs[f"/cameras/{c}/silhouette"].get_publisher_count()
                           for c in cams), what="the segmenter")
        frames = {c: list(background[c]) + list(video[c]) for c in cams}
        for i in range(len(frames[cams[0]])):
            for c in cams:
                img = frames[c][i]
                if encoding == "mono8" and img.ndim == 3:
                    img = img[..., 0]
                pubs[c].publish(array_to_image(img, START_NS + i * PERIOD_NS,
                                               f"{c}_optical", encoding))
            time.sleep(0.02)
        n = {c: len(video[c]) for c in cams}
        probe.wait_for(lambda: all(len(probe.got[f"/cameras/{c}/silhouette"]) >= n[c]
                                   for c in cams), timeout=40, what="the silhouettes")
        time.sleep(0.3)
    finally:
        node.send_signal(signal.SIGINT)
        try:
            node.wait(timeout=15)
        except subprocess.TimeoutExpired:
            node.kill()
    return {c: probe.got[f"/cameras/{c}/silhouette"] for c in cams}, \
        (tmp_path / "segmenter.log").read_text()


def check(out, cams, background, video, model_kw):
    from voxpose_ros.convert import image_to_array, stamp_ns

    for c in cams:
        msgs = out[c]
        assert len(msgs) == len(video[c])  # one silhouette per non-background image
        nb = len(background[c])
        assert [stamp_ns(m.header.stamp) for m in msgs] == \
            [START_NS + (nb + i) * PERIOD_NS for i in range(len(video[c]))]
        assert all(m.header.frame_id == f"{c}_optical" and m.encoding == "mono8" for m in msgs)
        bg = [b if b.ndim == 3 else np.repeat(b[..., None], 3, axis=2) for b in background[c]]
        model = BackgroundModel(**model_kw).fit(bg)
        for m, frame in zip(msgs, video[c]):
            frame = frame if frame.ndim == 3 else np.repeat(frame[..., None], 3, axis=2)
            want = model.apply(frame)
            got = image_to_array(m, c)
            assert got.shape == want.shape
            assert np.count_nonzero(want) > 0.01 * want.size  # a person is there
            assert iou(got, want) > 0.95


def test_utrecht_two_cameras_bgr8_silhouettes_match_offline(utrecht_dir, probe, tmp_path):
    cams = ("cam1", "cam2")
    background = {c: list(read_video(utrecht_dir / c / "background.avi", count=15, step=8))
                  for c in cams}
    video = {c: list(read_video(utrecht_dir / c / "video.avi", count=4, step=100))
             for c in cams}
    out, log = run_segmenter(probe, tmp_path, cams, background, video, "bgr8")
    check(out, cams, background, video, {})
    assert "camera cam1: background learned from 15 images; segmenting" in log
    assert "camera cam2: 4 silhouettes, 0 bad images; segmenting" in log


def synthetic_room(rng, n_bg=8, n_video=3, h=60, w=80):
    base = rng.integers(60, 120, size=(h, w), dtype=np.uint8)
    bg = [np.clip(base + rng.integers(-3, 4, size=base.shape), 0, 255).astype(np.uint8)
          for _ in range(n_bg)]
    video = []
    for k in range(n_video):
        f = np.clip(base + rng.integers(-3, 4, size=base.shape), 0, 255).astype(np.uint8)
        f[10:50, 20 + 5 * k:40 + 5 * k] = 230  # the "person"
        video.append(f)
    return bg, video


def test_synthetic_mono8_room(probe, tmp_path):
    rng = np.random.default_rng(0)
    bg, video = synthetic_room(rng)
    cams = ("c0",)
    kw = {"min_area": 50}
    out, log = run_segmenter(probe, tmp_path, cams, {"c0": bg}, {"c0": video}, "mono8", **kw)
    check(out, cams, {"c0": bg}, {"c0": video}, kw)
    assert "Traceback" not in log
