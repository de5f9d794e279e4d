"""Message <-> array converters of the nodes: the only place that knows message layouts.

Every decoder checks what it reads and raises :class:`ConversionError` whose message names the
topic and the field, e.g. ``/cameras/cam0/silhouette: field 'width' is 320 but the rig says
640``; a node logs it and keeps running.

- Images: ``sensor_msgs/msg/Image`` ``mono8`` -> uint8 (H, W), ``bgr8``/``rgb8`` -> uint8
  (H, W, 3) BGR (the order :mod:`voxpose_core.segment` wants); and back.
- Voxel grids: ``voxpose_msgs/msg/VoxelGrid`` <-> :class:`voxpose_core.grid.VoxelGrid`, with the
  bit packing of :mod:`voxpose_core.bag` (so a live grid and a bag's are the same bytes).
- Joint states and pose arrays: builders for the contract's outputs, and a PoseArray decoder.
- Camera info: :func:`check_camera_info` against the rig's camera (size, finite positive focal
  lengths, K, D).
- Wire bytes: :func:`deserialize` and :func:`checked_callback`, for raw subscriptions whose
  undecodable messages (garbage CDR) are reported instead of silently dropped by the RMW.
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
# The voxel sizes a grid of a human may have (the paper's l = h/60 is ~3 cm); outside them the
# estimator's scale is 0 or inf and its output non-finite.
VOXEL_SIZE_RANGE = (1e-4, 10.0)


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


# ---------------------------------------------------------------------- wire bytes
_DECODERS: dict = {}


def deserialize(data: bytes, type_name: str, topic: str):
    """CDR bytes (as a raw subscription receives them) -> the message, fields as attributes.

    Decoded by the pure-Python CDR code the bags use (``mcap_ros2``, the bundled definitions
    of :mod:`voxpose_core.msgdefs`), not by ``rclpy.serialization.deserialize_message``: the C
    typesupport crashes the process (SIGSEGV) on some malformed input. A 640x480 image takes
    ~50 us. ``uint8[]`` fields come out as ``bytes``.

    Raises
    ------
    ConversionError
        When the bytes are not a valid CDR message of that type (garbage, truncated, another
        type): a typed subscription would drop such a message without a word.
    """
    decode = _DECODERS.get(type_name)
    if decode is None:
        from mcap_ros2._dynamic import generate_dynamic

        from voxpose_core import msgdefs

        decode = _DECODERS[type_name] = generate_dynamic(
            type_name, msgdefs.full_definition(type_name))[type_name]
    try:
        return decode(bytes(data))
    except Exception as e:
        raise ConversionError(f"{topic}: {len(data)} bytes that are not a valid CDR {type_name} "
                              f"({' '.join(str(e).split())[:200] or type(e).__name__})") from None


def checked_callback(type_name: str, topic: str, on_message, on_bad):
    """A callback for ``create_subscription(cls, topic, ..., raw=True)``: decodes each
    message (:func:`deserialize`) and passes it to ``on_message(msg)``, or the
    :class:`ConversionError` to ``on_bad(error)`` when it cannot be decoded."""

    def callback(data) -> None:
        try:
            msg = deserialize(data, type_name, topic)
        except ConversionError as e:
            on_bad(e)
            return
        on_message(msg)

    return callback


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
    except (AttributeError, TypeError, ValueError, OverflowError) as e:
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
    try:
        shape = (int(msg.size_x), int(msg.size_y), int(msg.size_z))
        count, size = int(msg.occupied_count), float(msg.voxel_size)
        o = msg.origin
        origin = (float(o.x), float(o.y), float(o.z))
        data = bytes(msg.occupancy)
    except (AttributeError, TypeError, ValueError, OverflowError) as e:
        raise ConversionError(f"{topic}: not a VoxelGrid message ({e})") from None
    try:
        occ = unpack_occupancy(data, shape)
    except BagError as e:
        raise ConversionError(f"{topic}: field 'occupancy': {e}") from None
    n = int(np.count_nonzero(occ))
    if count != n:
        raise ConversionError(f"{topic}: field 'occupied_count' is {count} but "
                              f"occupancy has {n} set bits")
    lo, hi = VOXEL_SIZE_RANGE
    if not size > 0:
        raise ConversionError(f"{topic}: field 'voxel_size' is {size}, must be > 0")
    if not lo <= size <= hi:
        raise ConversionError(f"{topic}: field 'voxel_size' is {size} m, outside the plausible "
                              f"[{lo}, {hi}] m")
    if not all(np.isfinite(origin)):
        raise ConversionError(f"{topic}: field 'origin' is {origin}, must be finite")
    return VoxelGrid(origin, size, occ)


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
    try:
        poses = list(msg.poses)
        pts = np.array([(float(p.position.x), float(p.position.y), float(p.position.z))
                        for p in poses], dtype=np.float64).reshape(-1, 3)
    except (AttributeError, TypeError, ValueError) as e:
        raise ConversionError(f"{topic}: not a PoseArray message ({e})") from None
    if expected is not None and len(poses) != expected:
        raise ConversionError(f"{topic}: field 'poses' has {len(poses)} entries, expected "
                              f"{expected}")
    if not np.all(np.isfinite(pts)):
        raise ConversionError(f"{topic}: field 'poses' holds non-finite positions")
    return pts


# ---------------------------------------------------------------------- camera info
def check_camera_info(msg, topic: str, camera, atol: float = 1e-6) -> None:
    """Check a ``sensor_msgs/msg/CameraInfo`` against the rig's :class:`Camera`.

    The rig is what the carver uses; a camera info that disagrees with it (another size, a zero
    or non-finite focal length, other intrinsics or distortion) means the rig file and the
    camera drivers are out of step.

    Raises
    ------
    ConversionError
        Naming the topic and the field: ``width``, ``height``, ``k`` or ``d``.
    """
    try:
        w, h = int(msg.width), int(msg.height)
        K = np.asarray(msg.k, dtype=np.float64).ravel()
        D = np.asarray(msg.d, dtype=np.float64).ravel()
    except (AttributeError, TypeError, ValueError, OverflowError) as e:
        raise ConversionError(f"{topic}: not a CameraInfo message ({e})") from None
    where = f"the rig (camera {camera.name})"
    if (w, h) != (int(camera.width), int(camera.height)):
        field = "width" if w != int(camera.width) else "height"
        raise ConversionError(f"{topic}: field '{field}': camera info is {w}x{h} but {where} "
                              f"says {camera.width}x{camera.height}")
    if K.size != 9:
        raise ConversionError(f"{topic}: field 'k' has {K.size} numbers, expected 9")
    fx, fy = float(K[0]), float(K[4])
    if not (np.isfinite(fx) and np.isfinite(fy) and fx > 0 and fy > 0):
        raise ConversionError(f"{topic}: field 'k': focal lengths fx={fx!r}, fy={fy!r}; they "
                              f"must be finite and positive")
    if not np.all(np.isfinite(K)):
        raise ConversionError(f"{topic}: field 'k' holds non-finite values {K.tolist()}")
    ref = np.asarray(camera.K, dtype=np.float64).ravel()
    if not np.allclose(K, ref, rtol=0.0, atol=atol * max(1.0, float(np.abs(ref).max()))):
        raise ConversionError(f"{topic}: field 'k' is {K.tolist()} but {where} says "
                              f"{ref.tolist()}")
    ref_d = np.asarray(camera.D, dtype=np.float64).ravel()
    n = max(D.size, ref_d.size)
    d_pad, ref_pad = np.zeros(n), np.zeros(n)
    d_pad[:D.size], ref_pad[:ref_d.size] = D, ref_d
    if not np.all(np.isfinite(D)) or not np.allclose(d_pad, ref_pad, rtol=0.0, atol=atol):
        raise ConversionError(f"{topic}: field 'd' is {D.tolist()} but {where} says "
                              f"{ref_d.tolist()}")


class _Throttle:
    """Logs a complaint of one kind (a key: topic, what) at most once a second."""

    def __init__(self, logger, period_s: float = 1.0):
        self._log, self._period, self._last = logger, float(period_s), {}

    def __call__(self, key, text: str, level: str = "error") -> bool:
        import time

        now = time.monotonic()
        if now - self._last.get(key, -1e9) < self._period:
            return False
        self._last[key] = now
        if level == "warning":  # one call site per severity: rclpy insists
            self._log.warning(text)
        else:
            self._log.error(text)
        return True


def watch_camera_info(node, camera, qos_profile):
    """Subscribe ``node`` to ``/cameras/<cam>/camera_info`` and log, once a second at most,
    a camera info that disagrees with the rig's ``camera`` (:func:`check_camera_info`) or that
    cannot be decoded. Returns the subscription; ``.bad`` on the callback counts the bad ones."""
    from voxpose_ros import runtime

    topic = names.camera_info_topic(camera.name)
    type_name = "sensor_msgs/msg/CameraInfo"
    throttle = _Throttle(node.get_logger())

    def bad(e: ConversionError) -> None:
        callback.bad += 1
        throttle(topic, f"{e}; the rig is used")

    def on_info(msg) -> None:
        try:
            check_camera_info(msg, topic, camera)
        except ConversionError as e:
            bad(e)

    callback = checked_callback(type_name, topic, on_info, bad)
    callback.bad = 0
    return node.create_subscription(runtime.message_class(type_name), topic, callback,
                                    qos_profile, raw=True)


class StampWatch:
    """Complaints about the ``header.stamp`` of each camera's images (logged, throttled).

    - a stamp equal to the camera's previous one (repeats) or older (goes backwards);
    - a camera whose stamps match no other camera's: its last ``run`` stamps each fell within
      the span of stamps another camera sent around it (judged one image later, when the
      others have sent theirs), yet within ``slop_ns`` of none of them (clocks out of step, or
      a per-camera offset), so its frames never complete.

    The frames themselves are the synchronizer's business; this only says why they fail.
    """

    def __init__(self, logger, cameras, slop_ns: int, run: int = 8):
        from collections import deque

        self._throttle = _Throttle(logger)
        self.slop_ns, self.run = int(slop_ns), int(run)
        self._recent = {c: deque(maxlen=2 * self.run) for c in cameras}
        self._unmatched = {c: 0 for c in cameras}

    def check(self, camera, topic: str, stamp: int) -> Optional[str]:
        """Record one stamp; returns the complaint logged (None when there is none)."""
        recent = self._recent[camera]
        last = recent[-1] if recent else None
        text = kind = None
        if last is not None and stamp == last:
            kind = "repeats"
            text = f"{topic}: field 'header.stamp' repeats {stamp} ns (the previous image's)"
        elif last is not None and stamp < last:
            kind = "backwards"
            text = (f"{topic}: field 'header.stamp' goes backwards: {stamp} ns after "
                    f"{last} ns")
        recent.append(stamp)
        if text is None and last is not None:  # the previous stamp: the others have sent
            kind, text = "mismatch", self._mismatch(camera, topic, last)  # theirs by now
        if text is not None and self._throttle((topic, kind), text, "warning"):
            return text
        return None

    def _mismatch(self, camera, topic: str, stamp: int) -> Optional[str]:
        covering = [c for c, r in self._recent.items()
                    if c != camera and len(r) >= self.run and r[0] <= stamp <= r[-1]]
        if not covering:
            self._unmatched[camera] = 0
            return None
        if any(abs(s - stamp) <= self.slop_ns for c in covering for s in self._recent[c]):
            self._unmatched[camera] = 0
            return None
        self._unmatched[camera] += 1
        if self._unmatched[camera] < self.run:
            return None
        other = covering[0]
        near = min(self._recent[other], key=lambda s: abs(s - stamp))
        return (f"{topic}: field 'header.stamp' matches no other camera's: {stamp} ns, nearest "
                f"{other} {near} ns ({(stamp - near) / 1e6:+.3f} ms, slop "
                f"{self.slop_ns / 1e6:g} ms); the frames of {camera} never complete")
