"""MCAP bags of the contract's topics (docs/interfaces.md): ``ros2`` profile, ``ros2msg``
schemas, ``cdr`` messages, the rig file as the ``rig.yaml`` attachment.

Messages are encoded and decoded with ``mcap_ros2``'s CDR code, driven by the definition texts
in :mod:`voxpose_core.msgdefs` (writing) or by the bag's own schemas (reading). Its byte-array
path is a single copy, so 640x480 images go at tens of thousands per second; the MCAP chunk
compression is what costs (see ``bench/bench_bag.py``). ``tests/test_bag.py`` reads the output
back with the independent ``rosbags`` library (whose own CDR serializer reproduces every
message byte for byte, zero padding included) and with the ROS 2 C typesupport (rclpy).

Crash safety: the writer pushes every finished chunk to the operating system at once, so a
writer that dies leaves a file of complete chunks followed by at most one partial record;
``BagReader(path, recover=True)`` reads such a file up to its last complete chunk.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Dict, Iterable, Iterator, Optional, Tuple

import numpy as np

from . import msgdefs, names
from .errors import BagError, OutputError
from .grid import VoxelGrid

MCAP_MAGIC = b"\x89MCAP0\r\n"
RIG_MEDIA_TYPE = "application/yaml"
ROS2_PROFILE = "ros2"
SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"
DEFAULT_CHUNK_SIZE = 4 * 1024 * 1024
MAX_GRID_SIDE = 1 << 16  # voxels along one axis of a VoxelGrid; more is a damaged message
SILHOUETTE_TOPIC_RE = re.compile(r"^/cameras/([A-Za-z0-9_]+)/silhouette$")
_NS = 1_000_000_000
_UNINDEXED = object()  # _read_summary: a valid footer without a summary section

# The channel's offered QoS as rosbag2 (metadata version 9) records it: the default profile,
# reliable, volatile, keep last 10, infinite durations. ``ros2 bag play`` offers it again.
_INFINITE = "{sec: 9223372036, nsec: 854775807}"
OFFERED_QOS_PROFILES = (
    "- history: keep_last\n  depth: 10\n  reliability: reliable\n  durability: volatile\n"
    f"  deadline: {_INFINITE}\n  lifespan: {_INFINITE}\n  liveliness: automatic\n"
    f"  liveliness_lease_duration: {_INFINITE}\n  avoid_ros_namespace_conventions: false\n")


# ---------------------------------------------------------------------- small pure helpers
def stamp_to_time(stamp_ns: int) -> dict:
    """Integer nanoseconds -> ``builtin_interfaces/Time`` fields (nanosec in [0, 1e9))."""
    sec, nanosec = divmod(int(stamp_ns), _NS)
    if not -2**31 <= sec < 2**31:
        raise BagError(f"stamp {stamp_ns} ns does not fit builtin_interfaces/Time (int32 sec)")
    return {"sec": sec, "nanosec": nanosec}


def time_to_stamp(t) -> int:
    """``builtin_interfaces/Time`` (attributes sec, nanosec) -> integer nanoseconds."""
    return int(t.sec) * _NS + int(t.nanosec)


def header(stamp_ns: int, frame_id: str) -> dict:
    return {"stamp": stamp_to_time(stamp_ns), "frame_id": str(frame_id)}


def pack_occupancy(occupancy: np.ndarray) -> bytes:
    """Bool grid (nx, ny, nz) -> VoxelGrid.msg ``occupancy`` bytes.

    C order (x slowest, z fastest), eight voxels a byte, most significant bit first
    (``numpy.packbits`` big bit order), the last byte padded with zero bits.
    """
    occ = np.ascontiguousarray(occupancy, dtype=bool)
    return np.packbits(occ.reshape(-1), bitorder="big").tobytes()


def unpack_occupancy(data: bytes, shape: Tuple[int, int, int]) -> np.ndarray:
    """Inverse of :func:`pack_occupancy`.

    Raises
    ------
    BagError
        When ``data`` has not exactly ``ceil(nx*ny*nz / 8)`` bytes.
    """
    shape = tuple(int(s) for s in shape)
    if len(shape) != 3 or min(shape) < 0 or max(shape) > MAX_GRID_SIDE:
        raise BagError(f"a grid of shape {shape} (three sizes in [0, {MAX_GRID_SIDE}] "
                       f"expected)")
    n = shape[0] * shape[1] * shape[2]  # Python ints: no int64 wrap-around for crafted sizes
    expected = (n + 7) // 8
    if len(data) != expected:
        raise BagError(f"occupancy has {len(data)} bytes, expected {expected} for a grid of "
                       f"shape {shape}")
    bits = np.unpackbits(np.frombuffer(data, dtype=np.uint8), count=n, bitorder="big")
    return bits.reshape(shape).astype(bool)


def voxel_grid_to_msg(stamp_ns: int, grid: VoxelGrid, frame_id: str = names.WORLD_FRAME) -> dict:
    """A :class:`VoxelGrid` as a ``voxpose_msgs/msg/VoxelGrid`` field dict."""
    sx, sy, sz = grid.shape
    o = grid.origin
    return {
        "header": header(stamp_ns, frame_id),
        "voxel_size": float(grid.voxel_size),
        "origin": {"x": float(o[0]), "y": float(o[1]), "z": float(o[2])},
        "size_x": sx, "size_y": sy, "size_z": sz,
        "occupied_count": grid.count,
        "occupancy": pack_occupancy(grid.occupancy),
    }


def camera_info_msg(stamp_ns: int, camera) -> dict:
    """A :class:`voxpose_core.camera.Camera` as a ``sensor_msgs/msg/CameraInfo`` field dict.

    plumb_bob D, K, R = identity (a monocular camera is its own rectified frame),
    P = [K | 0], frame ``<cam>_optical``.
    """
    K = np.asarray(camera.K, dtype=np.float64).reshape(3, 3)
    P = np.hstack([K, np.zeros((3, 1))])
    return {
        "header": header(stamp_ns, names.optical_frame(camera.name)),
        "height": int(camera.height),
        "width": int(camera.width),
        "distortion_model": "plumb_bob",
        "d": np.asarray(camera.D, dtype=np.float64).ravel().tolist(),
        "k": K.ravel().tolist(),
        "r": np.eye(3).ravel().tolist(),
        "p": P.ravel().tolist(),
        "binning_x": 0,
        "binning_y": 0,
        "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False},
    }


def plain_fields(value):
    """Numpy values in a field dict -> what the CDR encoder takes.

    ``uint8`` arrays become ``bytes`` (the one-copy path for ``uint8[]``), other arrays and
    numpy scalars Python lists and numbers; dicts, lists and tuples are converted within.
    """
    if isinstance(value, np.ndarray):
        return value.tobytes() if value.dtype == np.uint8 else value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, dict):
        return {k: plain_fields(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain_fields(v) for v in value]
    return value


def _compression(name):
    from mcap.writer import CompressionType

    table = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
             "none": CompressionType.NONE, None: CompressionType.NONE}
    key = name.lower() if isinstance(name, str) else name
    if key not in table:
        raise BagError(f"unknown bag compression {name!r} (zstd, lz4 or none)")
    return table[key]


class _FlushingFile:
    """A file whose every write goes straight to the OS.

    The MCAP writer writes only whole records (a chunk, its message indexes, an attachment,
    the summary), so pushing each write out means a crash loses at most the open chunk.

    A write the OS refuses (disk full, I/O error) raises :class:`OutputError` naming the file,
    and every later write is refused too: the file then ends with complete chunks and at most
    one partial record, and never gets a footer (see :class:`BagWriter`).
    """

    def __init__(self, path, name):
        self.name = name
        self.failed: Optional[str] = None
        self._f = open(path, "wb")

    def _fail(self, e: OSError) -> OutputError:
        self.failed = (f"{self.name}: cannot write: {e.strerror or e}; the bag is cut short "
                       f"(unfinished, no summary)")
        return OutputError(self.failed)

    def write(self, data) -> int:
        if self.failed:
            raise OutputError(self.failed)
        try:
            n = self._f.write(data)
            self._f.flush()
        except OSError as e:
            raise self._fail(e) from None
        return n

    def tell(self) -> int:
        return self._f.tell()

    def flush(self) -> None:
        if self.failed:
            raise OutputError(self.failed)
        try:
            self._f.flush()
        except OSError as e:
            raise self._fail(e) from None

    def close(self) -> None:
        try:
            self._f.close()  # closes the descriptor even when the last flush fails
        except OSError as e:
            if not self.failed:
                raise self._fail(e) from None


# ---------------------------------------------------------------------- writer
class BagWriter:
    """Writes a contract bag (MCAP, ros2 profile, ros2msg schemas, cdr).

    Parameters
    ----------
    path : str or Path
        Output file; overwritten.
    chunk_size : int
        Uncompressed bytes per MCAP chunk. A crash loses at most one chunk.
    compression : {"zstd", "lz4", "none"}
        Chunk compression.

    Notes
    -----
    Use as a context manager; the summary (indexes) is written on exit, also when the block
    raises, so that everything written so far stays readable. Every ``write_*`` takes
    ``stamp_ns`` (the header stamp) and optional ``log_time_ns``/``publish_time_ns``, both
    defaulting to the stamp.
    """

    def __init__(self, path, chunk_size: int = DEFAULT_CHUNK_SIZE, compression: str = "zstd",
                 name=None):
        from mcap.writer import Writer

        try:
            from mcap_ros2 import __version__ as ros2_version
        except ImportError:  # pragma: no cover
            ros2_version = "?"
        self.path = Path(path)
        self.name = Path(name) if name is not None else self.path  # in messages
        kind = _compression(compression)
        try:
            self._file = _FlushingFile(self.path, self.name)
        except OSError as e:
            raise OutputError(f"{self.name}: cannot create bag: {e.strerror or e}") from None
        self._writer = Writer(self._file, chunk_size=int(chunk_size), compression=kind)
        try:
            self._writer.start(profile=ROS2_PROFILE,
                               library=f"voxpose bag.py (mcap-ros2-support {ros2_version})")
        except OutputError:
            self._file.close()
            raise
        self._schemas: Dict[str, int] = {}
        self._encoders: Dict[str, Callable] = {}
        self._channels: Dict[str, Tuple[int, str]] = {}
        self._sequence: Dict[str, int] = {}
        self._closed = False

    # context manager ------------------------------------------------------------------
    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def failed(self) -> Optional[str]:
        """Why a write failed (the bag is cut short), or None."""
        return self._file.failed

    def close(self) -> None:
        """Writes the summary and closes the file (idempotent).

        After a failed write (disk full) nothing more is written: the file keeps its complete
        chunks and no footer, so every MCAP reader sees it as unfinished (``BagReader`` refuses
        it unless ``recover=True``); a summary written after a lost chunk would make it look
        complete.
        """
        if self._closed:
            return
        self._closed = True
        try:
            if not self._file.failed:
                self._writer.finish()
        finally:
            self._file.close()

    def _check_open(self) -> None:
        if self._file.failed:
            raise OutputError(self._file.failed)
        if self._closed:
            raise BagError(f"{self.name}: bag writer is closed")

    # schemas and channels ---------------------------------------------------------------
    def _channel(self, topic: str, type_name: str, definition: Optional[str]) -> int:
        from mcap_ros2._dynamic import serialize_dynamic

        if topic in self._channels:
            channel_id, known = self._channels[topic]
            if known != type_name:
                raise BagError(f"{self.name}: topic {topic} already carries {known}, "
                               f"cannot write a {type_name}")
            return channel_id
        if not topic.startswith("/"):
            raise BagError(f"{self.name}: topic {topic!r} must be absolute (start with '/')")
        if type_name not in self._schemas:
            text = definition if definition is not None else msgdefs.full_definition(type_name)
            try:
                encoders = serialize_dynamic(type_name, text)
            except Exception as e:
                raise BagError(f"{self.name}: cannot parse the definition of {type_name}: "
                               f"{e}") from None
            self._encoders[type_name] = encoders[type_name]
            self._schemas[type_name] = self._writer.register_schema(
                type_name, SCHEMA_ENCODING, text.encode("utf-8"))
        # the channel metadata rosbag2 writes (the MCAP ros2 profile requires the QoS)
        metadata = {"offered_qos_profiles": OFFERED_QOS_PROFILES}
        if definition is None and type_name in msgdefs.TYPE_HASHES:
            metadata["topic_type_hash"] = msgdefs.TYPE_HASHES[type_name]
        channel_id = self._writer.register_channel(
            topic=topic, message_encoding=MESSAGE_ENCODING, schema_id=self._schemas[type_name],
            metadata=metadata)
        self._channels[topic] = (channel_id, type_name)
        self._sequence[topic] = 0
        return channel_id

    # generic -----------------------------------------------------------------------------
    def write(self, topic: str, type_name: str, msg: dict, stamp_ns: int, *,
              log_time_ns: Optional[int] = None, publish_time_ns: Optional[int] = None,
              definition: Optional[str] = None) -> None:
        """Write one message given as a (nested) field dict.

        Parameters
        ----------
        topic : str
        type_name : str
            ``pkg/msg/Type``; its definition is the bundled one unless ``definition`` (a full
            ros2msg text) is given.
        msg : dict
            Field values; arrays as lists or numpy arrays, ``uint8[]`` best as ``bytes``.
        stamp_ns : int
            Default log and publish time.
        """
        self._check_open()
        channel_id = self._channel(topic, type_name, definition)
        try:
            data = self._encoders[type_name](plain_fields(msg))
        except Exception as e:
            raise BagError(f"{self.name}: topic {topic}: cannot encode {type_name}: {e}") from None
        log_time = int(stamp_ns if log_time_ns is None else log_time_ns)
        publish_time = log_time if publish_time_ns is None else int(publish_time_ns)
        seq = self._sequence[topic] = self._sequence[topic] + 1
        self._writer.add_message(channel_id=channel_id, log_time=log_time, data=data,
                                 publish_time=publish_time, sequence=seq)

    def write_raw(self, topic: str, type_name: str, cdr_bytes: bytes, log_time_ns: int,
                  publish_time_ns: Optional[int] = None, *,
                  definition: Optional[str] = None) -> None:
        """Write one message already serialized (CDR with its encapsulation header, as a ROS 2
        raw subscription receives it); the recorder's path, no decoding.

        ``definition`` is the full ros2msg text for a type whose definition is not bundled.
        """
        self._check_open()
        channel_id = self._channel(topic, type_name, definition)
        log_time = int(log_time_ns)
        publish_time = log_time if publish_time_ns is None else int(publish_time_ns)
        seq = self._sequence[topic] = self._sequence[topic] + 1
        self._writer.add_message(channel_id=channel_id, log_time=log_time, data=bytes(cdr_bytes),
                                 publish_time=publish_time, sequence=seq)

    # attachments --------------------------------------------------------------------------
    def add_rig(self, rig_yaml_text: str, log_time_ns: int = 0) -> None:
        """Attach the rig file as ``rig.yaml`` (media type ``application/yaml``)."""
        self._check_open()
        if not isinstance(rig_yaml_text, str):
            raise BagError(f"{self.name}: the rig attachment must be YAML text, "
                           f"got {type(rig_yaml_text).__name__}")
        self._writer.add_attachment(create_time=0, log_time=int(log_time_ns),
                                    name=names.RIG_ATTACHMENT, media_type=RIG_MEDIA_TYPE,
                                    data=rig_yaml_text.encode("utf-8"))

    # the contract's types --------------------------------------------------------------
    def write_image(self, topic: str, stamp_ns: int, frame_id: str, image: np.ndarray,
                    **times) -> None:
        """Write a ``mono8`` ``sensor_msgs/msg/Image``.

        Parameters
        ----------
        image : ndarray (H, W) of uint8, or bool (written as 0/255)
        """
        img = np.asarray(image)
        if img.dtype == bool:
            img = img.astype(np.uint8) * np.uint8(255)
        if img.ndim != 2 or img.dtype != np.uint8:
            raise BagError(f"{self.name}: topic {topic}: image must be uint8 (H, W) mono8, "
                           f"got {img.dtype} {img.shape}")
        h, w = img.shape
        msg = {"header": header(stamp_ns, frame_id), "height": h, "width": w,
               "encoding": "mono8", "is_bigendian": 0, "step": w,
               "data": np.ascontiguousarray(img).tobytes()}
        self.write(topic, msgdefs.IMAGE, msg, stamp_ns, **times)

    def write_camera_info(self, topic: str, stamp_ns: int, camera, **times) -> None:
        """Write the ``sensor_msgs/msg/CameraInfo`` of a :class:`~voxpose_core.camera.Camera`."""
        self.write(topic, msgdefs.CAMERA_INFO, camera_info_msg(stamp_ns, camera), stamp_ns,
                   **times)

    def write_joint_state(self, topic: str, stamp_ns: int, joint_names: Iterable[str],
                          positions, frame_id: str = "", **times) -> None:
        """Write a ``sensor_msgs/msg/JointState`` (names and positions; no velocity/effort)."""
        joint_names = [str(n) for n in joint_names]
        pos = np.asarray(positions, dtype=np.float64).ravel()
        if pos.size != len(joint_names):
            raise BagError(f"{self.name}: topic {topic}: {len(joint_names)} joint names but "
                           f"{pos.size} positions")
        msg = {"header": header(stamp_ns, frame_id), "name": joint_names,
               "position": pos.tolist(), "velocity": [], "effort": []}
        self.write(topic, msgdefs.JOINT_STATE, msg, stamp_ns, **times)

    def write_pose_array(self, topic: str, stamp_ns: int, points,
                         frame_id: str = names.WORLD_FRAME, **times) -> None:
        """Write points (N, 3) as a ``geometry_msgs/msg/PoseArray`` with identity orientations."""
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise BagError(f"{self.name}: topic {topic}: points must have shape (N, 3), "
                           f"got {pts.shape}")
        poses = [{"position": {"x": x, "y": y, "z": z},
                  "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}
                 for x, y, z in pts.tolist()]
        msg = {"header": header(stamp_ns, frame_id), "poses": poses}
        self.write(topic, msgdefs.POSE_ARRAY, msg, stamp_ns, **times)

    def write_voxel_grid(self, topic: str, stamp_ns: int, grid: VoxelGrid,
                         frame_id: str = names.WORLD_FRAME, **times) -> None:
        """Write a :class:`VoxelGrid` as ``voxpose_msgs/msg/VoxelGrid`` (bit-packed)."""
        self.write(topic, msgdefs.VOXEL_GRID, voxel_grid_to_msg(stamp_ns, grid, frame_id),
                   stamp_ns, **times)


# ---------------------------------------------------------------------- reading helpers
@dataclass
class Frame:
    """One synchronized frame of a bag.

    Attributes
    ----------
    stamp_ns : int
        The common header stamp (capture time).
    silhouettes : dict
        Camera name -> uint8 (H, W) silhouette.
    gt_angles : ndarray (42,) or None
        Ground-truth angles in the order of ``names.ANGLE_NAMES``.
    gt_joints : ndarray (14, 3) or None
        Ground-truth joint positions, world frame.
    """

    stamp_ns: int
    silhouettes: dict
    gt_angles: Optional[np.ndarray] = None
    gt_joints: Optional[np.ndarray] = None


def _field(msg, name: str, where: str):
    try:
        return getattr(msg, name)
    except AttributeError:
        raise BagError(f"{where}: message has no field {name!r}") from None


def decode_image(msg, where: str) -> np.ndarray:
    """A decoded ``sensor_msgs/msg/Image`` -> uint8 (H, W), checking the encoding and sizes.

    ``where`` names the culprit in errors (file and topic).
    """
    enc = _field(msg, "encoding", where)
    if enc != "mono8":
        raise BagError(f"{where}: field 'encoding' is {enc!r}; only 'mono8' silhouettes are "
                       f"supported")
    h, w, step = (int(_field(msg, f, where)) for f in ("height", "width", "step"))
    data = _field(msg, "data", where)
    if step < w:
        raise BagError(f"{where}: field 'step' is {step}, less than width {w}")
    if len(data) != step * h:
        raise BagError(f"{where}: field 'data' has {len(data)} bytes, expected step*height = "
                       f"{step}*{h} = {step * h}")
    img = np.frombuffer(data, dtype=np.uint8).reshape(h, step)[:, :w]
    return img.copy()  # own, writable memory, not a view into the chunk buffer


def decode_joint_state(msg, where: str, order: Tuple[str, ...] = names.ANGLE_NAMES) -> np.ndarray:
    """A decoded JointState -> positions (len(order),) reordered by the message's names."""
    msg_names = list(_field(msg, "name", where))
    pos = np.asarray(_field(msg, "position", where), dtype=np.float64)
    if len(msg_names) != pos.size:
        raise BagError(f"{where}: field 'name' has {len(msg_names)} entries but field "
                       f"'position' {pos.size}")
    if not np.all(np.isfinite(pos)):
        raise BagError(f"{where}: field 'position' holds non-finite values")
    index = {n: i for i, n in enumerate(msg_names)}
    missing = [n for n in order if n not in index]
    if missing:
        raise BagError(f"{where}: field 'name' lacks {', '.join(missing[:3])}"
                       f"{' ...' if len(missing) > 3 else ''} ({len(missing)} of {len(order)})")
    return pos[[index[n] for n in order]]


def decode_points(msg, where: str, expected: Optional[int] = None) -> np.ndarray:
    """A decoded PoseArray -> positions (N, 3)."""
    poses = _field(msg, "poses", where)
    if expected is not None and len(poses) != expected:
        raise BagError(f"{where}: field 'poses' has {len(poses)} entries, expected {expected}")
    pts = np.array([(p.position.x, p.position.y, p.position.z) for p in poses],
                   dtype=np.float64).reshape(-1, 3)
    if not np.all(np.isfinite(pts)):
        raise BagError(f"{where}: field 'poses' holds non-finite positions")
    return pts


def decode_voxel_grid(msg, where: str) -> VoxelGrid:
    """A decoded ``voxpose_msgs/msg/VoxelGrid`` -> :class:`VoxelGrid`, checking its sizes."""
    shape = tuple(int(_field(msg, f, where)) for f in ("size_x", "size_y", "size_z"))
    try:
        occ = unpack_occupancy(_field(msg, "occupancy", where), shape)
    except BagError as e:
        raise BagError(f"{where}: field 'occupancy': {e}") from None
    count = int(_field(msg, "occupied_count", where))
    if count != int(np.count_nonzero(occ)):
        raise BagError(f"{where}: field 'occupied_count' is {count} but occupancy has "
                       f"{int(np.count_nonzero(occ))} set bits")
    o = _field(msg, "origin", where)
    size = float(_field(msg, "voxel_size", where))
    if not (size > 0 and np.isfinite(size)):
        raise BagError(f"{where}: field 'voxel_size' is {size}, must be positive and finite")
    origin = (float(o.x), float(o.y), float(o.z))
    if not np.all(np.isfinite(origin)):
        raise BagError(f"{where}: field 'origin' is {origin}, must be finite")
    return VoxelGrid(origin=origin, voxel_size=size, occupancy=occ)


def message_stamp(msg, log_time: int) -> int:
    """The header stamp of a decoded message, or ``log_time`` when it has no header."""
    h = getattr(msg, "header", None)
    stamp = getattr(h, "stamp", None)
    if stamp is None or not hasattr(stamp, "nanosec"):
        return int(log_time)
    return time_to_stamp(stamp)


def _resolve_path(path) -> Path:
    """A bag path; a rosbag2 directory holding exactly one ``.mcap`` file stands for it."""
    p = Path(path)
    if p.is_dir():
        files = sorted(p.glob("*.mcap"))
        if len(files) != 1:
            raise BagError(f"{p}: a bag directory must hold exactly one .mcap file, found "
                           f"{len(files)}")
        return files[0]
    return p


# ---------------------------------------------------------------------- reader
class BagReader:
    """Reads and validates a contract bag.

    Parameters
    ----------
    path : str or Path
        An ``.mcap`` file (or a rosbag2 directory holding one).
    recover : bool
        Read a bag without a valid summary (a writer that crashed) up to its last complete
        chunk instead of refusing it.
    require_rig : bool
        Refuse a bag without the ``rig.yaml`` attachment.

    Raises
    ------
    BagError
        Naming the file and the problem: missing, not an MCAP, truncated, not the ros2
        profile, a channel that is not cdr or whose schema is not ros2msg or cannot be parsed,
        no ``rig.yaml`` attachment.
    """

    def __init__(self, path, recover: bool = False, require_rig: bool = True):
        self.path = _resolve_path(path)
        self.recover = bool(recover)
        self.truncated = False  # True when recovering a bag without a valid summary
        self._linear = False  # no index: messages are read in file order
        self._schemas: Dict[int, object] = {}
        self._channels: Dict[int, object] = {}
        self._decoders: Dict[int, Callable] = {}
        self._rig_text: Optional[str] = None
        self._rig = None
        self._open()
        if require_rig and self._rig_text is None:
            raise BagError(f"{self.path}: no '{names.RIG_ATTACHMENT}' attachment (a bag must "
                           f"carry its rig file)")

    # opening and validation ----------------------------------------------------------------
    def _fail(self, problem: str) -> BagError:
        return BagError(f"{self.path}: {problem}")

    def _open(self) -> None:
        if not self.path.exists():
            raise self._fail("no such file")
        if not self.path.is_file():
            raise self._fail("not a regular file")
        try:
            with open(self.path, "rb") as f:
                magic = f.read(len(MCAP_MAGIC))
        except OSError as e:
            raise self._fail(f"cannot read: {e.strerror or e}") from None
        if magic != MCAP_MAGIC:
            raise self._fail("not an MCAP file (bad magic bytes)")
        summary = self._read_summary()
        if summary is _UNINDEXED:  # finished but written without a summary: read it in order
            self._linear = True
            self._scan_linear()
        elif summary is None:
            if not self.recover:
                raise self._fail("truncated or unfinished: no valid MCAP footer/summary (was "
                                 "the writer interrupted?); BagReader(..., recover=True) reads "
                                 "its complete chunks")
            self.truncated = self._linear = True
            self._scan_linear()
        else:
            self._summary = summary
            for sid, s in summary.schemas.items():
                self._schemas[sid] = s
            for cid, c in summary.channels.items():
                self._channels[cid] = c
            self._read_attachments_indexed()
        self._check_header()
        for cid, channel in self._channels.items():
            self._decoders[cid] = self._make_decoder(channel)

    def _read_summary(self):
        """The summary of a finished bag; ``_UNINDEXED`` for a finished bag without one; None
        when the footer or summary is missing or damaged."""
        from mcap.reader import SeekingReader

        size = self.path.stat().st_size
        try:
            with open(self.path, "rb") as f:
                summary = SeekingReader(f).get_summary()
        except Exception:  # any damage at the end means: no usable summary
            return None
        if summary is None:  # a valid footer that points at no summary
            return _UNINDEXED
        for ci in summary.chunk_indexes:  # a summary pointing past the end is stale
            if ci.chunk_start_offset + ci.chunk_length > size:
                return None
        return summary

    def _check_header(self) -> None:
        from mcap.records import Header
        from mcap.stream_reader import StreamReader

        try:
            with open(self.path, "rb") as f:
                rec = next(iter(StreamReader(f).records))
        except Exception as e:
            raise self._fail(f"cannot read the MCAP header: {e or type(e).__name__}") from None
        if not isinstance(rec, Header):
            raise self._fail(f"expected an MCAP header record, found {type(rec).__name__}")
        if rec.profile != ROS2_PROFILE:
            raise self._fail(f"MCAP profile is {rec.profile!r}, expected {ROS2_PROFILE!r}")

    def _read_attachments_indexed(self) -> None:
        from mcap.reader import SeekingReader

        try:
            with open(self.path, "rb") as f:
                for att in SeekingReader(f).iter_attachments():
                    self._take_attachment(att)
        except BagError:
            raise
        except Exception as e:
            raise self._fail(f"damaged attachment: {e or type(e).__name__}") from None

    def _take_attachment(self, att) -> None:
        if att.name != names.RIG_ATTACHMENT:
            return
        try:
            self._rig_text = bytes(att.data).decode("utf-8")
        except UnicodeDecodeError:
            raise self._fail(f"attachment '{names.RIG_ATTACHMENT}' is not UTF-8 text") from None

    def _records_linear(self):
        """Records (chunks broken up) of the file in order; a recovered (truncated) bag stops
        at its first damaged record, any other raises."""
        from mcap.stream_reader import StreamReader

        with open(self.path, "rb") as f:
            it = iter(StreamReader(f, validate_crcs=True).records)
            while True:
                try:
                    rec = next(it)
                except StopIteration:
                    return
                except Exception as e:  # a partial record at the end of a crashed bag
                    if self.truncated:
                        return
                    raise self._fail(f"damaged data: {e or type(e).__name__}") from None
                yield rec

    def _scan_linear(self) -> None:
        from mcap.records import Attachment, Channel, Schema

        for rec in self._records_linear():
            if isinstance(rec, Schema):
                self._schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                self._channels[rec.id] = rec
            elif isinstance(rec, Attachment):
                self._take_attachment(rec)

    def _make_decoder(self, channel) -> Callable:
        from mcap_ros2._dynamic import generate_dynamic

        where = f"{self.path}: topic {channel.topic}"
        if channel.message_encoding != MESSAGE_ENCODING:
            raise BagError(f"{where}: message encoding is {channel.message_encoding!r}, "
                           f"expected {MESSAGE_ENCODING!r}")
        schema = self._schemas.get(channel.schema_id)
        if schema is None:
            raise BagError(f"{where}: unknown schema (id {channel.schema_id} not in the bag)")
        if schema.encoding != SCHEMA_ENCODING:
            raise BagError(f"{where}: unknown schema: {schema.name!r} has encoding "
                           f"{schema.encoding!r}, expected {SCHEMA_ENCODING!r}")
        try:
            text = bytes(schema.data).decode("utf-8")
            missing = msgdefs.undefined_types(text, schema.name)
            if missing:
                raise BagError(f"{where}: unknown schema: the definition of {schema.name!r} "
                               f"lacks {', '.join(missing)}")
            return generate_dynamic(schema.name, text)[schema.name]
        except BagError:
            raise
        except Exception as e:
            raise BagError(f"{where}: unknown schema: cannot parse the definition of "
                           f"{schema.name!r}: {e or type(e).__name__}") from None

    def __enter__(self) -> "BagReader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Nothing is held open between calls; kept for symmetry with the writer."""

    # rig ----------------------------------------------------------------------------------
    def rig_yaml(self) -> str:
        """The text of the ``rig.yaml`` attachment."""
        if self._rig_text is None:
            raise self._fail(f"no '{names.RIG_ATTACHMENT}' attachment")
        return self._rig_text

    def has_rig(self) -> bool:
        """Whether the bag carries a ``rig.yaml`` attachment."""
        return self._rig_text is not None

    def rig(self):
        """The attached rig, parsed and validated (``voxpose_core.rig.rig_from_yaml_text``)."""
        if self._rig is None:
            from .rig import rig_from_yaml_text

            self._rig = rig_from_yaml_text(self.rig_yaml(),
                                           source=f"{self.path}:{names.RIG_ATTACHMENT}")
        return self._rig

    # topics -------------------------------------------------------------------------------
    def topics(self) -> Dict[str, str]:
        """Topic -> message type name, sorted by topic."""
        out = {c.topic: self._schemas[c.schema_id].name for c in self._channels.values()}
        return dict(sorted(out.items()))

    def cameras(self) -> list:
        """Camera names of the ``/cameras/<cam>/silhouette`` topics, sorted."""
        return sorted(m.group(1) for t in self.topics()
                      if (m := SILHOUETTE_TOPIC_RE.match(t)))

    def _channel_of(self, topic):
        for c in self._channels.values():
            if c.topic == topic:
                return c
        return None

    def _require_type(self, topic: str, type_name: str) -> None:
        have = self.topics().get(topic)
        if have is not None and have != type_name:
            raise self._fail(f"topic {topic} carries {have}, expected {type_name}")

    # raw and decoded messages ---------------------------------------------------------------
    def _raw(self, topics: Optional[Iterable[str]] = None):
        """(channel, Message record) in log-time order."""
        from mcap.records import Message
        from mcap.reader import SeekingReader

        wanted = None if topics is None else set(topics)
        if self._linear:
            # no index: the file order is the write order
            for rec in self._records_linear():
                if isinstance(rec, Message):
                    ch = self._channels.get(rec.channel_id)
                    if ch is None:
                        raise self._fail(f"message on unknown channel {rec.channel_id}")
                    if wanted is None or ch.topic in wanted:
                        yield ch, rec
            return
        try:
            with open(self.path, "rb") as f:
                reader = SeekingReader(f, validate_crcs=True)  # damage is an error, not data
                for _schema, ch, rec in reader.iter_messages(
                        topics=None if wanted is None else sorted(wanted), log_time_order=True):
                    yield ch, rec
        except BagError:
            raise
        except Exception as e:
            raise self._fail(f"damaged data: {e or type(e).__name__}") from None

    def _decode(self, channel, record):
        try:
            return self._decoders[channel.id](record.data)
        except Exception as e:
            raise self._fail(f"topic {channel.topic}: cannot decode a message at "
                             f"{record.log_time} ns: {e or type(e).__name__}") from None

    def raw_messages(self, topics: Optional[Iterable[str]] = None
                     ) -> Iterator[Tuple[str, str, int, int, bytes]]:
        """Undecoded messages in log-time order (the player's path).

        Yields
        ------
        (topic, type_name, log_time_ns, publish_time_ns, cdr_bytes)
        """
        for ch, rec in self._raw(topics):
            yield (ch.topic, self._schemas[ch.schema_id].name, int(rec.log_time),
                   int(rec.publish_time), bytes(rec.data))

    def messages(self, topics: Optional[Iterable[str]] = None
                 ) -> Iterator[Tuple[str, int, object]]:
        """Decoded messages in log-time order.

        Yields
        ------
        (topic, stamp_ns, msg)
            ``stamp_ns`` is the header stamp when the message has a header, else the log
            time; ``msg`` has the fields as attributes (``uint8[]`` as bytes).
        """
        for ch, rec in self._raw(topics):
            msg = self._decode(ch, rec)
            yield ch.topic, message_stamp(msg, rec.log_time), msg

    # the contract's views ---------------------------------------------------------------
    def frames(self, cameras: Optional[Iterable[str]] = None, window: int = 16
               ) -> Iterator[Frame]:
        """Synchronized frames, grouped by header stamp, in stamp order.

        Parameters
        ----------
        cameras : iterable of str, optional
            Cameras to read (default: every silhouette topic of the bag).
        window : int
            How many stamps may be open at once; a frame is given out when it is complete
            (every camera, and the ground truth the bag has) or when it is the oldest of more
            than ``window`` open frames (then with what it has). Messages arriving for a
            stamp already given out are dropped.
        """
        cams = self.cameras() if cameras is None else list(cameras)
        topic_cam = {names.silhouette_topic(c): c for c in cams}
        for t in topic_cam:
            if t not in self.topics():
                raise self._fail(f"no topic {t}")
            self._require_type(t, msgdefs.IMAGE)
        have_gt_angles = names.GT_JOINT_STATES_TOPIC in self.topics()
        have_gt_joints = names.GT_JOINTS_TOPIC in self.topics()
        self._require_type(names.GT_JOINT_STATES_TOPIC, msgdefs.JOINT_STATE)
        self._require_type(names.GT_JOINTS_TOPIC, msgdefs.POSE_ARRAY)
        wanted = list(topic_cam)
        wanted += [names.GT_JOINT_STATES_TOPIC] if have_gt_angles else []
        wanted += [names.GT_JOINTS_TOPIC] if have_gt_joints else []

        def complete(fr: Frame) -> bool:
            return (len(fr.silhouettes) == len(cams)
                    and (fr.gt_angles is not None or not have_gt_angles)
                    and (fr.gt_joints is not None or not have_gt_joints))

        pending: Dict[int, Frame] = {}
        last_out = None
        for topic, stamp, msg in self.messages(wanted):
            if last_out is not None and stamp <= last_out:
                continue
            fr = pending.get(stamp)
            if fr is None:
                fr = pending[stamp] = Frame(stamp_ns=stamp, silhouettes={})
            where = f"{self.path}: topic {topic}"
            if topic in topic_cam:
                fr.silhouettes[topic_cam[topic]] = decode_image(msg, where)
            elif topic == names.GT_JOINT_STATES_TOPIC:
                fr.gt_angles = decode_joint_state(msg, where)
            else:
                fr.gt_joints = decode_points(msg, where, expected=len(names.JOINT_NAMES))
            while pending:
                oldest = min(pending)
                if not (complete(pending[oldest]) or len(pending) > window):
                    break
                last_out = oldest
                yield pending.pop(oldest)
        for stamp in sorted(pending):
            yield pending[stamp]

    def voxel_grids(self, topic: str = names.VOXELS_TOPIC
                    ) -> Iterator[Tuple[int, VoxelGrid]]:
        """(stamp_ns, VoxelGrid) of every ``voxpose_msgs/msg/VoxelGrid`` on ``topic``."""
        self._require_type(topic, msgdefs.VOXEL_GRID)
        for t, stamp, msg in self.messages([topic]):
            yield stamp, decode_voxel_grid(msg, f"{self.path}: topic {t}")

    def joint_states(self, topic: str = names.JOINT_STATES_TOPIC
                     ) -> Tuple[np.ndarray, np.ndarray]:
        """Stamps (F,) int64 and angles (F, 42) in ``names.ANGLE_NAMES`` order of a topic."""
        self._require_type(topic, msgdefs.JOINT_STATE)
        stamps, rows = [], []
        for t, stamp, msg in self.messages([topic]):
            stamps.append(stamp)
            rows.append(decode_joint_state(msg, f"{self.path}: topic {t}"))
        angles = np.array(rows, dtype=np.float64).reshape(-1, len(names.ANGLE_NAMES))
        return np.array(stamps, dtype=np.int64), angles

    def joint_positions(self, topic: str = names.JOINTS_TOPIC
                        ) -> Tuple[np.ndarray, np.ndarray]:
        """Stamps (F,) int64 and joint positions (F, 14, 3) of a PoseArray topic."""
        self._require_type(topic, msgdefs.POSE_ARRAY)
        stamps, rows = [], []
        for t, stamp, msg in self.messages([topic]):
            stamps.append(stamp)
            rows.append(decode_points(msg, f"{self.path}: topic {t}",
                                      expected=len(names.JOINT_NAMES)))
        pos = np.array(rows, dtype=np.float64).reshape(-1, len(names.JOINT_NAMES), 3)
        return np.array(stamps, dtype=np.int64), pos
