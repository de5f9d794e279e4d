"""Message <-> array converters of the nodes: the only place that knows message layouts.

Every decoder checks what it reads and raises :class:`ConversionError` whose message names the
topic and the field, e.g. ``/cameras/cam0/silhouette: field 'width' is 320 but the rig says
640``; a node logs it and keeps running.

- Images: ``sensor_msgs/msg/Image`` ``mono8`` -> uint8 (H, W), ``bgr8``/``rgb8`` -> uint8
  (H, W, 3) BGR (the order :mod:`voxpose_core.segment` wants); and back.
- Voxel grids: ``voxpose_msgs/msg/VoxelGrid`` <-> :class:`voxpose_core.grid.VoxelGrid`, with the
  bit packing of :mod:`voxpose_core.bag` (so a live grid and a bag's are the same bytes).
- Joint states and pose arrays: builders for the contract's outputs, and a PoseArray decoder.
"""

from __future__ import annotations

from typing import Iterable, Optional, Sequence

import numpy as np

from voxpose_core import names
from voxpose_core.bag import pack_occupancy, unpack_occupancy
from voxpose_core.errors import BagError, VoxposeError
from voxpose_core.grid import VoxelGrid

_NS = 1_000_000_000
CHANNELS = {"mono8": 1, "bgr8": 3, "rgb8": 3}


class ConversionError(VoxposeError, ValueError):
    """A message that cannot be converted; the text names the topic and the field."""


# ---------------------------------------------------------------------- stamps
def stamp_ns(stamp) -> int:
    """``builtin_interfaces/Time`` -> integer nanoseconds."""
    return int(stamp.sec) * _NS + int(stamp.nanosec)


def to_time(ns: int):
    """Integer nanoseconds -> ``builtin_interfaces/msg/Time``."""
    from builtin_interfaces.msg import Time

    sec, nanosec = divmod(int(ns), _NS)
    return Time(sec=sec, nanosec=nanosec)


def make_header(stamp: int, frame_id: str):
    """A ``std_msgs/msg/Header`` from integer nanoseconds and a frame id."""
    from std_msgs.msg import Header

    return Header(stamp=to_time(stamp), frame_id=str(frame_id))


# ---------------------------------------------------------------------- images
def image_to_array(msg, topic: str, encodings: Sequence[str] = ("mono8",),
                   width: Optional[int] = None, height: Optional[int] = None,
                   expected_by: str = "the rig") -> np.ndarray:
    """A ``sensor_msgs/msg/Image`` -> uint8 (H, W) (mono8) or (H, W, 3) BGR (bgr8, rgb8).

    Parameters
    ----------
    msg : sensor_msgs.msg.Image
    topic : str
        Named in errors.
    encodings : sequence of str
        The accepted encodings (of ``mono8``, ``bgr8``, ``rgb8``).
    width, height : int, optional
        The size the image must have (a camera of the rig).
    expected_by : str
        Who fixes ``width``/``height``, for the message.

    Returns
    -------
    ndarray, uint8, own memory (not a view of the message)

    Raises
    ------
    ConversionError
        Naming the topic and the field: ``encoding``, ``width``, ``height``, ``step``,
        ``data`` or ``is_bigendian`` (irrelevant for 8-bit data, so not checked).
    """
    try:
        enc = str(msg.encoding)
        h, w, step = int(msg.height), int(msg.width), int(msg.step)
        data = msg.data
    except AttributeError as e:
        raise ConversionError(f"{topic}: not an Image message ({e})") from None
    if enc not in encodings or enc not in CHANNELS:
        raise ConversionError(f"{topic}: field 'encoding' is {enc!r}; expected "
                              f"{' or '.join(repr(e) for e in encodings)}")
    if width is not None and w != int(width):
        raise ConversionError(f"{topic}: field 'width' is {w} but {expected_by} says "
                              f"{int(width)} (image {w}x{h}, expected {int(width)}x{height})")
    if height is not None and h != int(height):
        raise ConversionError(f"{topic}: field 'height' is {h} but {expected_by} says "
                              f"{int(height)} (image {w}x{h}, expected {width}x{int(height)})")
    if w <= 0 or h <= 0:
        raise ConversionError(f"{topic}: field 'width'/'height' is {w}x{h}; the image is empty")
    row = w * CHANNELS[enc]
    if step < row:
        raise ConversionError(f"{topic}: field 'step' is {step}, less than width * channels "
                              f"= {row} for {enc}")
    if len(data) != step * h:
        raise ConversionError(f"{topic}: field 'data' has {len(data)} bytes, expected "
                              f"step * height = {step} * {h} = {step * h}")
    rows = np.frombuffer(data, dtype=np.uint8).reshape(h, step)[:, :row]
    if CHANNELS[enc] == 1:
        return rows.copy()
    img = rows.reshape(h, w, 3)
    return (img[..., ::-1] if enc == "rgb8" else img).copy()


def array_to_image(array: np.ndarray, stamp: int, frame_id: str, encoding: Optional[str] = None):
    """uint8 (H, W) -> mono8 Image, (H, W, 3) -> bgr8 (BGR order), stamped in nanoseconds."""
    from sensor_msgs.msg import Image

    a = np.ascontiguousarray(array)
    if a.dtype != np.uint8 or a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] != 3):
        raise ConversionError(f"expected a uint8 (H, W) or (H, W, 3) array, got {a.dtype} "
                              f"{a.shape}")
    enc = encoding or ("mono8" if a.ndim == 2 else "bgr8")
    if CHANNELS.get(enc) != (1 if a.ndim == 2 else 3):
        raise ConversionError(f"encoding {enc!r} does not fit an array of shape {a.shape}")
    if enc == "rgb8":
        a = np.ascontiguousarray(a[..., ::-1])
    h, w = a.shape[:2]
    msg = Image(header=make_header(stamp, frame_id), height=h, width=w, encoding=enc,
                is_bigendian=0, step=w * CHANNELS[enc])
    msg.data = a.tobytes()
    return msg


# ---------------------------------------------------------------------- voxel grids
def voxel_grid_to_msg(grid: VoxelGrid, stamp: int, frame_id: str = names.WORLD_FRAME):
    """A :class:`VoxelGrid` -> ``voxpose_msgs/msg/VoxelGrid`` (bit-packed as in bags)."""
    from geometry_msgs.msg import Point
    from voxpose_msgs.msg import VoxelGrid as VoxelGridMsg

    sx, sy, sz = grid.shape
    o = grid.origin
    msg = VoxelGridMsg(header=make_header(stamp, frame_id), voxel_size=float(grid.voxel_size),
                       origin=Point(x=float(o[0]), y=float(o[1]), z=float(o[2])),
                       size_x=sx, size_y=sy, size_z=sz, occupied_count=grid.count)
    msg.occupancy = pack_occupancy(grid.occupancy)
    return msg


def msg_to_voxel_grid(msg, topic: str) -> VoxelGrid:
    """A ``voxpose_msgs/msg/VoxelGrid`` -> :class:`VoxelGrid`, checking sizes and count."""
    shape = (int(msg.size_x), int(msg.size_y), int(msg.size_z))
    try:
        occ = unpack_occupancy(bytes(msg.occupancy), shape)
    except BagError as e:
        raise ConversionError(f"{topic}: field 'occupancy': {e}") from None
    n = int(np.count_nonzero(occ))
    if int(msg.occupied_count) != n:
        raise ConversionError(f"{topic}: field 'occupied_count' is {msg.occupied_count} but "
                              f"occupancy has {n} set bits")
    if not float(msg.voxel_size) > 0:
        raise ConversionError(f"{topic}: field 'voxel_size' is {msg.voxel_size}, must be > 0")
    o = msg.origin
    return VoxelGrid((o.x, o.y, o.z), float(msg.voxel_size), occ)


# ---------------------------------------------------------------------- joints
def joint_state_msg(angles, stamp: int, joint_names: Iterable[str] = names.ANGLE_NAMES):
    """The contract's ``/joint_states``: 42 names, positions in radians."""
    from sensor_msgs.msg import JointState

    jn = list(joint_names)
    a = np.asarray(angles, dtype=np.float64).reshape(-1)
    if a.size != len(jn):
        raise ConversionError(f"{a.size} angles for {len(jn)} joint names")
    return JointState(header=make_header(stamp, ""), name=jn, position=a.tolist())


def pose_array_msg(points, stamp: int, frame_id: str = names.WORLD_FRAME):
    """(N, 3) positions -> ``geometry_msgs/msg/PoseArray`` with identity orientations."""
    from geometry_msgs.msg import Pose, PoseArray

    msg = PoseArray(header=make_header(stamp, frame_id))
    for x, y, z in np.asarray(points, dtype=np.float64).reshape(-1, 3).tolist():
        p = Pose()
        p.position.x, p.position.y, p.position.z = x, y, z
        p.orientation.w = 1.0
        msg.poses.append(p)
    return msg


def pose_array_to_points(msg, topic: str, expected: Optional[int] = None) -> np.ndarray:
    """``geometry_msgs/msg/PoseArray`` -> positions (N, 3), checking the count if given."""
    poses = msg.poses
    if expected is not None and len(poses) != expected:
        raise ConversionError(f"{topic}: field 'poses' has {len(poses)} entries, expected "
                              f"{expected}")
    pts = np.array([(p.position.x, p.position.y, p.position.z) for p in poses],
                   dtype=np.float64).reshape(-1, 3)
    if not np.all(np.isfinite(pts)):
        raise ConversionError(f"{topic}: field 'poses' holds non-finite positions")
    return pts
