"""Calibrated camera rigs and the ``voxpose-rig/1`` file (docs/interfaces.md).

A :class:`Rig` is an ordered, validated set of :class:`~voxpose_core.camera.Camera`. The file is
YAML::

    format: voxpose-rig/1
    world_frame: world          # optional, defaults to "world"
    cameras:
      - name: cam0              # [A-Za-z0-9_]+, unique
        width: 640
        height: 480
        K: [fx, 0, cx, 0, fy, cy, 0, 0, 1]
        D: [k1, k2, p1, p2, k3]
        R: [r11, r12, r13, r21, r22, r23, r31, r32, r33]   # world -> optical, row-major
        t: [tx, ty, tz]                                    # metres, X_cam = R X_world + t

Every defect is reported as a :class:`~voxpose_core.errors.RigError` whose message names the
file, the camera and the field, e.g. ``rig.yaml: camera 'cam2' (#2): field 'R': not orthonormal
(max |R R^T - I| = 0.03)``.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Iterable, Iterator, Sequence

import numpy as np

from .camera import Camera, look_at
from .errors import RigError
from .names import WORLD_FRAME

FORMAT = "voxpose-rig/1"
NAME_RE = re.compile(r"^[A-Za-z0-9_]+$")
CAMERA_KEYS = ("name", "width", "height", "K", "D", "R", "t")

# A rotation read from a file with ~9 significant digits is orthonormal to ~1e-9; hand-written
# ones with 6 decimals to ~1e-6. 1e-5 accepts both and still catches a scaled or sheared matrix.
ORTHONORMAL_TOL = 1e-5
MAX_IMAGE_SIZE = 1 << 16  # pixels a side; a larger "size" is a damaged or crafted file
MAX_RIG_BYTES = 16 << 20  # a rig of a hundred cameras is ~100 kB


# ---------------------------------------------------------------------------------- validation
def _where(source: str, index: int | None, name: str | None, field: str | None) -> str:
    parts = [str(source)]
    if index is not None or name is not None:
        parts.append(f"camera {name!r} (#{index})" if name is not None else f"camera #{index}")
    if field is not None:
        parts.append(f"field {field!r}")
    return ": ".join(parts)


def _fail(source, index, name, field, problem) -> RigError:
    if len(problem) > 300:  # a crafted file's values are quoted, not dumped
        problem = problem[:300] + " ..."
    return RigError(f"{_where(source, index, name, field)}: {problem}")


def _numbers(value, n: int, source, index, name, field) -> np.ndarray:
    """A list of exactly ``n`` finite numbers (also accepts nested lists of that total size)."""
    if isinstance(value, np.ndarray):
        arr = value
    else:
        if not isinstance(value, (list, tuple)):
            raise _fail(source, index, name, field, f"expected a list of {n} numbers, got {value!r}")
        flat = []
        stack = list(value)
        budget = 4 * n + 16  # YAML aliases can nest a list in itself or blow it up 9**8 times
        while stack:  # flatten nested lists (a 3x3 written as rows)
            budget -= 1
            if budget < 0 or len(flat) > n:
                raise _fail(source, index, name, field, f"expected a list of {n} numbers, got "
                            f"a longer or deeper nesting")
            v = stack.pop(0)
            if isinstance(v, (list, tuple)):
                stack[0:0] = list(v)
                continue
            if isinstance(v, bool) or v is None:
                raise _fail(source, index, name, field, f"not a number: {v!r}")
            try:
                flat.append(float(v))  # a YAML 1.2 writer's "1e-05" reaches us as a string
            except (TypeError, ValueError, OverflowError):
                raise _fail(source, index, name, field,
                            f"not a number: {str(v)[:40]!r}") from None
        arr = np.asarray(flat, dtype=np.float64)
    arr = np.asarray(arr, dtype=np.float64).ravel()
    if arr.size != n:
        raise _fail(source, index, name, field, f"expected {n} numbers, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise _fail(source, index, name, field, f"non-finite value in {arr.tolist()}")
    return arr


def _size(value, source, index, name, field) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer, float)):
        raise _fail(source, index, name, field, f"expected a positive integer, got {value!r}")
    if isinstance(value, float) and not value.is_integer():
        raise _fail(source, index, name, field, f"expected a positive integer, got {value!r}")
    if not value > 0:
        raise _fail(source, index, name, field, f"must be positive, got {value!r}")
    if value > MAX_IMAGE_SIZE:
        raise _fail(source, index, name, field, f"{str(value)[:40]} pixels is not an image size "
                    f"(at most {MAX_IMAGE_SIZE})")
    return int(value)


def validate_camera(cam: Camera, source: str = "<rig>", index: int | None = None) -> Camera:
    """Check one camera's geometry; return it unchanged or raise :class:`RigError`.

    Checks: name ``[A-Za-z0-9_]+``; positive integer size; K finite with ``fx, fy > 0``, zero
    skew (OpenCV's distortion model has none) and last row ``0 0 1``; D of 5 finite numbers;
    R orthonormal with determinant +1; t of 3 finite numbers.
    """
    name = cam.name
    if not isinstance(name, str) or not NAME_RE.match(name):
        raise _fail(source, index, None if not isinstance(name, str) else name, "name",
                    f"must match [A-Za-z0-9_]+, got {name!r}")
    _size(cam.width, source, index, name, "width")
    _size(cam.height, source, index, name, "height")
    K = _numbers(cam.K, 9, source, index, name, "K").reshape(3, 3)
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise _fail(source, index, name, "K",
                    f"focal lengths must be positive, got fx={K[0, 0]!r}, fy={K[1, 1]!r}")
    if K[0, 1] != 0.0:
        raise _fail(source, index, name, "K", f"skew K[0][1] must be 0, got {K[0, 1]!r}")
    if K[1, 0] != 0.0 or not np.allclose(K[2], [0.0, 0.0, 1.0], rtol=0.0, atol=1e-12):
        raise _fail(source, index, name, "K",
                    f"must be [fx, 0, cx, 0, fy, cy, 0, 0, 1], got {K.ravel().tolist()}")
    _numbers(cam.D, 5, source, index, name, "D")
    R = _numbers(cam.R, 9, source, index, name, "R").reshape(3, 3)
    err = float(np.abs(R @ R.T - np.eye(3)).max())
    if err > ORTHONORMAL_TOL:
        raise _fail(source, index, name, "R", f"not orthonormal (max |R R^T - I| = {err:.3g})")
    if np.linalg.det(R) < 0:
        raise _fail(source, index, name, "R", "a reflection (det R = -1), not a rotation")
    _numbers(cam.t, 3, source, index, name, "t")
    return cam


# ------------------------------------------------------------------------------------- the rig
class Rig:
    """An ordered set of calibrated cameras with unique names.

    Parameters
    ----------
    cameras : iterable of Camera
        In rig order; validated (see :func:`validate_camera`).
    world_frame : str
        The frame id of the world (the contract's ``world``).
    source : str
        Where the rig came from (a path); error messages start with it.

    Examples
    --------
    >>> rig = circular_rig(4)
    >>> rig.names, len(rig), rig["cam0"].width
    (('cam0', 'cam1', 'cam2', 'cam3'), 4, 640)
    """

    def __init__(self, cameras: Iterable[Camera], world_frame: str = WORLD_FRAME,
                 source: str = "<rig>"):
        self.source = str(source)
        self.world_frame = world_frame
        cams = list(cameras)
        if not cams:
            raise RigError(f"{self.source}: field 'cameras': the rig has no cameras")
        seen: dict = {}
        for i, cam in enumerate(cams):
            if not isinstance(cam, Camera):
                raise _fail(self.source, i, None, None, f"not a Camera: {cam!r}")
            validate_camera(cam, self.source, i)
            if cam.name in seen:
                raise _fail(self.source, i, cam.name, "name",
                            f"duplicate name (also camera #{seen[cam.name]})")
            seen[cam.name] = i
        self._cameras = tuple(cams)
        self._index = seen

    # sequence / mapping behaviour
    @property
    def cameras(self) -> tuple:
        return self._cameras

    @property
    def names(self) -> tuple:
        return tuple(c.name for c in self._cameras)

    def __len__(self) -> int:
        return len(self._cameras)

    def __iter__(self) -> Iterator[Camera]:
        return iter(self._cameras)

    def __contains__(self, name) -> bool:
        return name in self._index

    def __getitem__(self, key) -> Camera:
        """``rig["cam0"]`` by name, or ``rig[0]`` by position."""
        if isinstance(key, str):
            try:
                return self._cameras[self._index[key]]
            except KeyError:
                raise KeyError(f"{self.source}: no camera named {key!r}; the rig has "
                               f"{list(self.names)}") from None
        return self._cameras[key]

    def __repr__(self) -> str:
        return f"Rig({list(self.names)}, source={self.source!r})"

    # geometry
    @property
    def centres(self) -> np.ndarray:
        """Camera centres in world coordinates, shape (n, 3)."""
        return np.stack([c.centre for c in self._cameras])

    def check_image(self, name: str, width: int, height: int) -> None:
        """Raise :class:`RigError` unless an image of ``width x height`` fits camera ``name``."""
        if name not in self._index:
            raise RigError(f"{self.source}: camera {name!r}: not in the rig {list(self.names)}")
        cam = self[name]
        i = self._index[name]
        if (int(width), int(height)) != (cam.width, cam.height):
            field = "width" if int(width) != cam.width else "height"
            raise _fail(self.source, i, name, field,
                        f"the image is {int(width)}x{int(height)} but the rig says "
                        f"{cam.width}x{cam.height}")

    def allclose(self, other: "Rig", atol: float = 1e-9) -> bool:
        """Same names, sizes, and K, D, R, t equal to ``atol``."""
        if self.names != other.names:
            return False
        for a, b in zip(self, other):
            if (a.width, a.height) != (b.width, b.height):
                return False
            for f in "KDRt":
                if not np.allclose(getattr(a, f), getattr(b, f), rtol=0.0, atol=atol):
                    return False
        return True

    def capture_volume(self, **kw) -> tuple:
        """Box around the region seen by all cameras; see :func:`capture_volume`."""
        return capture_volume(self, **kw)


# -------------------------------------------------------------------------------- YAML file
def _camera_from_dict(d, source: str, index: int) -> Camera:
    if not isinstance(d, dict):
        raise _fail(source, index, None, None, f"expected a mapping, got {type(d).__name__}")
    name = d.get("name")
    name = name if isinstance(name, str) else None
    for key in CAMERA_KEYS:
        if key not in d:
            raise _fail(source, index, name, key, "missing")
    if name is None or not NAME_RE.match(name):
        hint = " (quote it: YAML reads it as a number or boolean)" \
            if isinstance(d["name"], (int, float, bool)) else ""
        raise _fail(source, index, name, "name",
                    f"must match [A-Za-z0-9_]+, got {d['name']!r}{hint}")
    width = _size(d["width"], source, index, name, "width")
    height = _size(d["height"], source, index, name, "height")
    arrays = {f: _numbers(d[f], n, source, index, name, f)
              for f, n in (("K", 9), ("D", 5), ("R", 9), ("t", 3))}
    return Camera(name, width, height, arrays["K"], arrays["D"], arrays["R"], arrays["t"])


def rig_from_dict(data, source: str = "<rig>") -> Rig:
    """Build a rig from the parsed YAML mapping of a ``voxpose-rig/1`` file."""
    if not isinstance(data, dict):
        raise RigError(f"{source}: not a voxpose-rig/1 mapping (got {type(data).__name__})")
    if "format" not in data:
        raise RigError(f"{source}: field 'format': missing (expected {FORMAT!r})")
    if data["format"] != FORMAT:
        raise RigError(f"{source}: field 'format': expected {FORMAT!r}, got {data['format']!r}")
    world_frame = data.get("world_frame", WORLD_FRAME)
    if not isinstance(world_frame, str) or not world_frame:
        raise RigError(f"{source}: field 'world_frame': expected a frame id, got {world_frame!r}")
    if "cameras" not in data:
        raise RigError(f"{source}: field 'cameras': missing")
    cams = data["cameras"]
    if not isinstance(cams, list):
        raise RigError(f"{source}: field 'cameras': expected a list, got {type(cams).__name__}")
    return Rig([_camera_from_dict(c, source, i) for i, c in enumerate(cams)], world_frame, source)


def rig_from_yaml_text(text: str, source: str = "<rig.yaml>") -> Rig:
    """Parse and validate the text of a ``voxpose-rig/1`` file (e.g. an MCAP attachment)."""
    import yaml

    try:
        data = yaml.safe_load(text)  # plain data only: no tags that construct objects
    except yaml.YAMLError as e:
        raise RigError(f"{source}: not valid YAML: {' '.join(str(e).split())}") from None
    except RecursionError:
        raise RigError(f"{source}: not a voxpose-rig/1 file: nested too deeply") from None
    return rig_from_dict(data, source)


def load_rig(path) -> Rig:
    """Read and validate a ``voxpose-rig/1`` file."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_RIG_BYTES + 1)  # not all of /dev/zero
        if len(raw) > MAX_RIG_BYTES:
            raise RigError(f"{path}: larger than {MAX_RIG_BYTES >> 20} MB: not a rig file")
        text = raw.decode("utf-8")
    except OSError as e:
        raise RigError(f"{path}: cannot read the rig file: {e.strerror or e}") from None
    except UnicodeDecodeError:
        raise RigError(f"{path}: not a text file") from None
    return rig_from_yaml_text(text, source=str(path))


def format_float(x: float) -> str:
    """Shortest round-tripping text of a float that YAML 1.1 (PyYAML) reads as a float.

    ``repr`` gives ``1e-05``, which PyYAML reads as a *string*: the mantissa needs a dot.
    """
    x = float(x)
    if not math.isfinite(x):
        raise ValueError(f"cannot write a non-finite number {x!r}")
    if x == 0.0:
        return "0.0"  # also turns -0.0 into 0.0
    s = repr(x)
    if "e" in s:
        mant, exp = s.split("e")
        if "." not in mant:
            mant += ".0"
        s = f"{mant}e{exp}"
    return s


def _flow(values) -> str:
    return "[" + ", ".join(format_float(v) for v in np.asarray(values, dtype=np.float64).ravel()) + "]"


def rig_to_yaml_text(rig: Rig) -> str:
    """The ``voxpose-rig/1`` text of a rig; floats round-trip exactly."""
    lines = [f"format: {FORMAT}", f"world_frame: {rig.world_frame}", "cameras:"]
    for c in rig:
        lines += [
            # Quoted: YAML 1.1 would read names such as 01, 1_0 or yes as numbers/booleans.
            f'  - name: "{c.name}"',
            f"    width: {c.width}",
            f"    height: {c.height}",
            f"    K: {_flow(c.K)}",
            f"    D: {_flow(c.D)}",
            f"    R: {_flow(c.R)}",
            f"    t: {_flow(c.t)}",
        ]
    return "\n".join(lines) + "\n"


def save_rig(rig: Rig, path) -> None:
    """Write a rig as a ``voxpose-rig/1`` file."""
    Path(path).write_text(rig_to_yaml_text(rig), encoding="utf-8")


# --------------------------------------------------------------------------- synthetic rigs
# Defaults of circular_rig, chosen so that a 1.75-2.0 m subject standing anywhere within 1 m of
# the centre with its arms out is inside every 640x480 image with a margin: the body cylinder
# (radius 1.25 m, floor to 2.1 m) and the arm disc (radius 2.0 m, 1.0 to 1.8 m high) are at least
# 52 px inside each image edge for 4 to 12 cameras (tests/test_rig.py asserts 40 px). Cameras 2 m
# up looking slightly down (14 deg) see the feet and the head of a subject close to them.
CIRCULAR_RADIUS = 4.0          # m, camera distance from the vertical axis through the target
CIRCULAR_HEIGHT = 2.0          # m, camera height above the floor (looking slightly down)
CIRCULAR_TARGET = (0.0, 0.0, 1.0)   # centre of the capture volume, about the subject's hip height
CIRCULAR_HFOV_DEG = 70.0       # horizontal field of view; vertical ~55.5 deg at 4:3


def focal_from_fov(fov_deg: float, size: int) -> float:
    """Focal length in pixels giving a full field of view ``fov_deg`` across ``size`` pixels."""
    return 0.5 * size / math.tan(math.radians(fov_deg) / 2.0)


def circular_rig(n: int = 6, radius: float = CIRCULAR_RADIUS,
                 camera_height: float = CIRCULAR_HEIGHT, target=CIRCULAR_TARGET,
                 width: int = 640, height: int = 480, fov: float | None = None,
                 focal: float | None = None, distortion: Sequence[float] | None = None,
                 names: str = "cam{i}", phase: float = 0.0) -> Rig:
    """The paper's rig: ``n`` cameras evenly spaced on a circle, all looking at the target.

    Camera ``i`` stands at azimuth ``phase + 2 pi i / n`` (camera 0 on the +x axis by default),
    ``radius`` metres from the vertical axis through ``target``, at ``camera_height`` above the
    floor (z = 0), optical axis through ``target``, image x axis horizontal (no roll).
    With the defaults (6 cameras, 4 m, 2 m high, target (0, 0, 1), 640x480, 70 deg horizontal
    field of view, f = 457 px) a 2 m subject anywhere within 1 m of the centre, arms out, is
    fully inside every image with more than 50 px to spare.

    Parameters
    ----------
    n : int
        Number of cameras.
    radius, camera_height : float
        Metres. Defaults 4.0 and 2.0.
    target : array-like of shape (3,)
        The point every optical axis passes through. Default (0, 0, 1.0).
    width, height : int
        Image size, default 640x480; the principal point is the image centre.
    fov : float, optional
        Horizontal field of view in degrees (default 70).
    focal : float, optional
        Focal length in pixels (fx = fy); overrides ``fov``.
    distortion : sequence of 5 floats, optional
        plumb_bob ``k1, k2, p1, p2, k3`` for every camera; default none.
    names : str
        Format of the names, with ``{i}`` the index. Default ``cam{i}``.
    phase : float
        Azimuth of camera 0 in radians.

    Returns
    -------
    Rig
    """
    if n < 1:
        raise RigError(f"circular_rig: field 'n': needs at least one camera, got {n}")
    target = np.asarray(target, dtype=np.float64).reshape(3)
    if focal is None:
        focal = focal_from_fov(CIRCULAR_HFOV_DEG if fov is None else fov, width)
    K = np.array([[focal, 0.0, (width - 1) / 2.0], [0.0, focal, (height - 1) / 2.0], [0, 0, 1.0]])
    D = np.zeros(5) if distortion is None else np.asarray(distortion, dtype=np.float64)
    cams = []
    for i in range(n):
        a = phase + 2.0 * math.pi * i / n
        eye = np.array([target[0] + radius * math.cos(a), target[1] + radius * math.sin(a),
                        camera_height])
        R, t = look_at(eye, target)
        cams.append(Camera(names.format(i=i), width, height, K.copy(), D.copy(), R, t))
    return Rig(cams, source="circular_rig")


# --------------------------------------------------------------------------- capture volume
def in_view(camera: Camera, X: np.ndarray, margin: float = 0.0, near: float = 0.05) -> np.ndarray:
    """Which world points project inside a camera's image.

    A point counts when it is at least ``near`` metres in front of the camera and its distorted
    projection lies in the image shrunk by ``margin`` pixels. Points whose ideal normalized
    radius exceeds that of the image corners are refused too: a polynomial lens model folds
    far-off-axis points back into the image, which would fake visibility.

    Parameters
    ----------
    camera : Camera
    X : ndarray of shape (N, 3)
    margin : float
        Pixels.
    near : float
        Metres.

    Returns
    -------
    mask : ndarray of shape (N,), bool
    """
    X = np.asarray(X, dtype=np.float64).reshape(-1, 3)
    mask = camera.world_to_camera(X)[:, 2] > near
    idx = np.flatnonzero(mask)
    Xc = camera.world_to_camera(X[idx])
    r2 = (Xc[:, 0] / Xc[:, 2]) ** 2 + (Xc[:, 1] / Xc[:, 2]) ** 2
    uv = camera.project(X[idx])
    lo, hi_u, hi_v = -0.5 + margin, camera.width - 0.5 - margin, camera.height - 0.5 - margin
    inside = (uv[:, 0] >= lo) & (uv[:, 0] <= hi_u) & (uv[:, 1] >= lo) & (uv[:, 1] <= hi_v)
    mask[idx] = inside & (r2 <= _max_ideal_r2(camera) * 1.0001)
    return mask


def _max_ideal_r2(camera: Camera) -> float:
    """Largest squared ideal normalized radius over the image border, shape ()."""
    w, h = camera.width, camera.height
    s = np.linspace(0.0, 1.0, 65)
    u = np.concatenate([s * (w - 1), s * (w - 1), np.zeros_like(s), np.full_like(s, w - 1.0)])
    v = np.concatenate([np.zeros_like(s), np.full_like(s, h - 1.0), s * (h - 1), s * (h - 1)])
    K = camera.K
    yn = (v - K[1, 2]) / K[1, 1]
    xn = (u - K[0, 2]) / K[0, 0]
    x, y = camera.undistort_normalized(xn, yn)
    return float(np.max(x * x + y * y))


def capture_volume(rig: Rig, floor: float | None = 0.0, ceiling: float | None = None,
                   margin: float = 0.0, samples: int = 40, extent: float | None = None,
                   passes: int = 3) -> tuple:
    """Axis-aligned box around the region every camera sees (for sizing the carving grid).

    The common region is found by sampling a lattice over a search box (the cameras' bounding
    box, grown by ``extent``), keeping the points :func:`in_view` of every camera and taking
    their bounding box grown by one lattice step; each further pass re-samples that box, so the
    step shrinks and the box closes in on the region from outside.

    Parameters
    ----------
    rig : Rig
    floor, ceiling : float or None
        Clip the box to ``floor <= z <= ceiling`` (metres); ``None`` leaves that side free.
        The floor defaults to 0: nothing is carved below the floor.
    margin : float
        Image margin in pixels for :func:`in_view`.
    samples : int
        Lattice points per axis and pass (cost ``passes * samples**3 * len(rig)`` projections).
    extent : float, optional
        How far the first search box reaches beyond the cameras' bounding box; default half its
        largest side (at least 1 m).
    passes : int
        Lattice refinements.

    Returns
    -------
    lo, hi : ndarray of shape (3,)
        Box corners in world metres.

    Raises
    ------
    RigError
        If no point is seen by all cameras.
    """
    C = rig.centres
    cmin, cmax = C.min(axis=0), C.max(axis=0)
    if extent is None:
        extent = max(1.0, 0.5 * float(np.max(cmax - cmin)))
    lo, hi = cmin - extent, cmax + extent

    def clip(lo, hi):
        if floor is not None:
            lo[2] = max(lo[2], floor)
        if ceiling is not None:
            hi[2] = min(hi[2], ceiling)
        if np.any(hi < lo):
            raise RigError(f"{rig.source}: the floor/ceiling leave no capture volume")
        return lo, hi

    lo, hi = clip(lo, hi)
    for _ in range(max(1, passes)):
        axes = [np.linspace(lo[a], hi[a], samples) for a in range(3)]
        step = (hi - lo) / max(samples - 1, 1)
        P = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        seen = np.ones(len(P), dtype=bool)
        for cam in rig:
            idx = np.flatnonzero(seen)
            seen[idx] = in_view(cam, P[idx], margin=margin)
        if not seen.any():
            raise RigError(f"{rig.source}: no point of the search box is seen by all cameras")
        lo, hi = clip(P[seen].min(axis=0) - step, P[seen].max(axis=0) + step)
    return lo, hi
