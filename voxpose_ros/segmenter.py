"""``segmenter`` node: camera images -> silhouettes, by background subtraction per camera.

For live rigs whose cameras deliver images, not silhouettes. Per camera ``<cam>`` it
subscribes ``/cameras/<cam>/image`` (``mono8``, ``bgr8`` or ``rgb8``) and publishes
``/cameras/<cam>/silhouette`` (``mono8``, 0 background, 255 person) with the very header of the
image (stamp and frame id), which is what the carver pairs frames by.

The first ``background_frames`` images of each camera are the empty room: they are not
segmented, they fit that camera's :class:`~voxpose_core.segment.BackgroundModel` (or
:class:`~voxpose_core.segment.AdaptiveBackgroundModel` with ``adaptive: true``, which then
follows slow lighting changes). Start the node with the room empty; restart it to re-learn.

Cameras: the ``cameras`` parameter, else every camera of the rig (``rig_file`` or the latched
``/rig``); with a rig, image sizes are checked against it. A bad image is logged with its topic
and field and skipped.
"""

from __future__ import annotations

import sys

import numpy as np
from rclpy.node import Node

from voxpose_core.errors import VoxposeError
from voxpose_core.rig import load_rig, rig_from_yaml_text
from voxpose_core.segment import AdaptiveBackgroundModel, BackgroundModel

from . import convert, qos, runtime

IMAGE_TYPE = "sensor_msgs/msg/Image"
ENCODINGS = ("mono8", "bgr8", "rgb8")

DEFAULTS = {
    "cameras": [],
    "rig_file": "",
    "background_frames": 30,
    "adaptive": False,
    "alpha": 0.05,
    "foreground_alpha": 0.002,
    "thresholds": [10.0, 40.0, 45.0],
    "k_sigma": 4.0,
    "min_saturation": 40.0,
    "open_size": 3,
    "close_size": 7,
    "min_area": 500,
    "keep_fraction": 0.1,
    "queue_depth": 30,
    "reliability": "reliable",
}
DESCRIPTIONS = {
    "cameras": "camera names; empty: every camera of the rig (rig_file or /rig)",
    "rig_file": "a voxpose-rig/1 file (cameras and image sizes); empty: the /rig topic",
    "background_frames": "the first N images of each camera are the empty room to learn",
    "adaptive": "follow slow lighting changes (running average on background pixels)",
    "alpha": "adaptive: learning rate on background pixels",
    "foreground_alpha": "adaptive: learning rate on the silhouette",
    "thresholds": "hue, saturation, value thresholds (OpenCV units)",
    "k_sigma": "per-pixel thresholds are max(thresholds, k_sigma * std)",
    "min_saturation": "hue counts only where this saturated",
    "open_size": "opening kernel (removes specks), pixels",
    "close_size": "closing kernel (fills gaps), pixels",
    "min_area": "smallest silhouette component kept, pixels",
    "keep_fraction": "components smaller than this fraction of the largest are dropped",
    "queue_depth": "subscription queue depth per camera",
    "reliability": "subscription reliability: reliable or best_effort",
}


class _Camera:
    """One camera's background frames, then its fitted model."""

    def __init__(self, name, model, n_background, size=None):
        self.name, self.model, self.n_background, self.size = name, model, n_background, size
        self.background = []
        self.fitted = False
        self.segmented = self.bad = 0


class Segmenter(Node):
    NODE_NAME = "segmenter"

    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        p = self.params = runtime.declare(self, DEFAULTS, DESCRIPTIONS)
        if p["background_frames"] < 1:
            raise runtime.ParameterError(f"parameter 'background_frames' must be >= 1, got "
                                         f"{p['background_frames']}")
        if len(p["thresholds"]) != 3:
            raise runtime.ParameterError(f"parameter 'thresholds' must hold 3 numbers (hue, "
                                         f"saturation, value), got {p['thresholds']}")
        try:
            self._qos = qos.subscription_qos(p["reliability"], p["queue_depth"])
        except ValueError as e:
            raise runtime.ParameterError(f"parameter 'reliability': {e}") from None
        self._image = runtime.message_class(IMAGE_TYPE)
        self.cameras = {}
        if p["rig_file"]:
            try:
                self._setup(load_rig(p["rig_file"]))
            except (OSError, VoxposeError) as e:
                raise runtime.ParameterError(f"parameter 'rig_file': {e}") from None
        elif p["cameras"]:
            self._setup(None)
        else:
            string = runtime.message_class(qos.RIG_TYPE)
            self.create_subscription(string, qos.RIG_TOPIC, self._on_rig, qos.latched_qos())
            self.get_logger().info(f"waiting for the rig on {qos.RIG_TOPIC}")

    def _model(self) -> BackgroundModel:
        p = self.params
        kw = {k: p[k] for k in ("k_sigma", "min_saturation", "open_size", "close_size",
                                "min_area", "keep_fraction")}
        kw["thresholds"] = tuple(p["thresholds"])
        if p["adaptive"]:
            return AdaptiveBackgroundModel(alpha=p["alpha"],
                                           foreground_alpha=p["foreground_alpha"], **kw)
        return BackgroundModel(**kw)

    def _on_rig(self, msg) -> None:
        if self.cameras:
            return
        try:
            self._setup(rig_from_yaml_text(msg.data, source=qos.RIG_TOPIC))
        except VoxposeError as e:
            self.get_logger().error(f"{qos.RIG_TOPIC}: {e}; still waiting for a usable rig")

    def _setup(self, rig) -> None:
        wanted = self.params["cameras"] or list(rig.names)
        for name in wanted:
            size = None
            if rig is not None:
                if name not in rig:
                    raise runtime.ParameterError(f"parameter 'cameras': {name!r} is not in the "
                                                 f"rig {list(rig.names)}")
                size = (rig[name].width, rig[name].height)
            cam = self.cameras[name] = _Camera(name, self._model(),
                                               self.params["background_frames"], size)
            topic_in, topic_out = f"/cameras/{name}/image", f"/cameras/{name}/silhouette"
            cam.pub = self.create_publisher(self._image, topic_out, qos.stream_qos(10))
            self.create_subscription(self._image, topic_in,
                                     lambda m, c=cam, t=topic_in: self._on_image(c, t, m),
                                     self._qos)
        self.get_logger().info(f"segmenting {', '.join(wanted)}: learning the empty room from "
                               f"the first {self.params['background_frames']} images of each")

    def _on_image(self, cam: _Camera, topic: str, msg) -> None:
        w, h = cam.size if cam.size else (None, None)
        try:
            frame = convert.image_to_array(msg, topic, ENCODINGS, w, h)
        except convert.ConversionError as e:
            cam.bad += 1
            self.get_logger().error(f"{e}; image skipped")
            return
        if frame.ndim == 2:  # grey: hue and saturation are 0, value is the intensity
            frame = np.repeat(frame[..., None], 3, axis=2)
        if not cam.fitted:
            self._learn(cam, frame)
            return
        try:
            sil = cam.model.apply(frame)
        except VoxposeError as e:  # a size change after learning
            cam.bad += 1
            self.get_logger().error(f"{topic}: {e}; image skipped")
            return
        out = convert.array_to_image(sil, 0, "", "mono8")
        out.header = msg.header
        cam.pub.publish(out)
        cam.segmented += 1

    def _learn(self, cam: _Camera, frame) -> None:
        if cam.background and cam.background[0].shape != frame.shape:
            cam.bad += 1
            self.get_logger().error(f"/cameras/{cam.name}/image: the image size changed while "
                                    f"learning the background; image skipped")
            return
        cam.background.append(frame)
        if len(cam.background) >= cam.n_background:
            cam.model.fit(cam.background)
            cam.background = []
            cam.fitted = True
            self.get_logger().info(f"camera {cam.name}: background learned from "
                                   f"{cam.n_background} images; segmenting")

    def close(self) -> None:
        for cam in self.cameras.values():
            state = "segmenting" if cam.fitted else \
                f"still learning ({len(cam.background)}/{cam.n_background})"
            self.get_logger().info(f"camera {cam.name}: {cam.segmented} silhouettes, "
                                   f"{cam.bad} bad images; {state}")


def main(args=None) -> int:
    return runtime.run_node(Segmenter, args)


if __name__ == "__main__":
    sys.exit(main())
