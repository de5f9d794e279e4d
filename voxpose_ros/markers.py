"""``markers`` node: the estimate, the ground truth and the voxels for RViz / Foxglove.

Subscribes ``/joints`` and ``/ground_truth/joints`` (geometry_msgs/PoseArray, 14 joints) and
``/voxels`` (voxpose_msgs/VoxelGrid); on each message publishes a
``visualization_msgs/MarkerArray`` on ``/voxpose/markers`` with that input's markers, in the
input's frame and stamp:

- a skeleton: a LINE_LIST of the 13 bones and a SPHERE_LIST of the 14 joints, namespace
  ``joints`` (green) or ``ground_truth`` (orange);
- the voxels: a CUBE_LIST of the surface voxels only (about half of a person's, see
  :func:`voxpose_core.markers.surface_points`), namespace ``voxels``.

Each namespace keeps fixed ids, so a new message replaces the previous markers. A bad message
is logged with its topic and field and skipped.
"""

from __future__ import annotations

import sys

from rclpy.node import Node

from voxpose_core import names
from voxpose_core.markers import bone_segments, surface_points

from . import convert, qos, runtime

MARKERS_TOPIC = "/voxpose/markers"
COLOURS = {"joints": (0.2, 0.9, 0.3, 1.0), "ground_truth": (1.0, 0.55, 0.1, 1.0),
           "voxels": (0.3, 0.5, 1.0, 0.6)}

DEFAULTS = {
    "line_width": 0.02,
    "joint_diameter": 0.06,
    "max_voxels": 20000,
    "surface_only": True,
    "voxel_alpha": 0.6,
    "lifetime": 0.0,
    "queue_depth": 10,
}
DESCRIPTIONS = {
    "line_width": "bone line width, metres",
    "joint_diameter": "joint sphere diameter, metres",
    "max_voxels": "most cubes in the voxel marker (every k-th surface voxel beyond)",
    "surface_only": "draw only surface voxels (an empty 6-neighbour); false: all occupied",
    "voxel_alpha": "voxel cube opacity",
    "lifetime": "marker lifetime, seconds (0: until replaced)",
    "queue_depth": "subscription queue depth",
}


def _marker(header, ns: str, mid: int, kind: int, points, scale, colour, lifetime: float):
    from builtin_interfaces.msg import Duration
    from geometry_msgs.msg import Point
    from std_msgs.msg import ColorRGBA
    from visualization_msgs.msg import Marker

    m = Marker(header=header, ns=ns, id=mid, type=kind, action=Marker.ADD)
    m.pose.orientation.w = 1.0
    m.scale.x, m.scale.y, m.scale.z = scale
    m.color = ColorRGBA(r=colour[0], g=colour[1], b=colour[2], a=colour[3])
    m.lifetime = Duration(sec=int(lifetime), nanosec=int((lifetime % 1) * 1e9))
    m.points = [Point(x=x, y=y, z=z) for x, y, z in points.tolist()]
    return m


def skeleton_markers(joints, header, ns: str, line_width=0.02, joint_diameter=0.06,
                     lifetime=0.0):
    """(14, 3) joints -> [LINE_LIST of the bones, SPHERE_LIST of the joints]."""
    from visualization_msgs.msg import Marker

    colour = COLOURS.get(ns, COLOURS["joints"])
    d = joint_diameter
    return [_marker(header, ns, 0, Marker.LINE_LIST, bone_segments(joints),
                    (line_width, 0.0, 0.0), colour, lifetime),
            _marker(header, ns, 1, Marker.SPHERE_LIST, joints, (d, d, d), colour, lifetime)]


def voxel_markers(grid, header, max_voxels=20000, surface_only=True, alpha=0.6, lifetime=0.0):
    """A VoxelGrid -> [CUBE_LIST of its (surface) voxel centres]."""
    from visualization_msgs.msg import Marker

    s = grid.voxel_size
    colour = COLOURS["voxels"][:3] + (alpha,)
    return [_marker(header, "voxels", 0, Marker.CUBE_LIST,
                    surface_points(grid, max_voxels, surface_only), (s, s, s), colour, lifetime)]


class Markers(Node):
    NODE_NAME = "markers"

    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        p = self.params = runtime.declare(self, DEFAULTS, DESCRIPTIONS)
        self._array = runtime.message_class("visualization_msgs/msg/MarkerArray")
        self._pub = self.create_publisher(self._array, MARKERS_TOPIC, qos.stream_qos(10))
        poses = runtime.message_class("geometry_msgs/msg/PoseArray")
        depth = qos.stream_qos(p["queue_depth"])
        for topic, ns in ((names.JOINTS_TOPIC, "joints"), (names.GT_JOINTS_TOPIC,
                                                          "ground_truth")):
            self.create_subscription(poses, topic,
                                     lambda m, t=topic, n=ns: self._on_joints(t, n, m), depth)
        self.create_subscription(runtime.message_class("voxpose_msgs/msg/VoxelGrid"),
                                 names.VOXELS_TOPIC, self._on_voxels, depth)
        self.published = 0

    def _publish(self, markers) -> None:
        self._pub.publish(self._array(markers=markers))
        self.published += 1

    def _on_joints(self, topic: str, ns: str, msg) -> None:
        p = self.params
        try:
            joints = convert.pose_array_to_points(msg, topic, expected=len(names.JOINT_NAMES))
        except convert.ConversionError as e:
            self.get_logger().error(f"{e}; skipped", throttle_duration_sec=1.0)
            return
        self._publish(skeleton_markers(joints, msg.header, ns, p["line_width"],
                                       p["joint_diameter"], p["lifetime"]))

    def _on_voxels(self, msg) -> None:
        p = self.params
        try:
            grid = convert.msg_to_voxel_grid(msg, names.VOXELS_TOPIC)
        except convert.ConversionError as e:
            self.get_logger().error(f"{e}; skipped", throttle_duration_sec=1.0)
            return
        self._publish(voxel_markers(grid, msg.header, p["max_voxels"], p["surface_only"],
                                    p["voxel_alpha"], p["lifetime"]))

    def close(self) -> None:
        self.get_logger().info(f"published {self.published} marker arrays on {MARKERS_TOPIC}")


def main(args=None) -> int:
    return runtime.run_node(Markers, args)


if __name__ == "__main__":
    sys.exit(main())
