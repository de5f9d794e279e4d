"""ROS ``camera_calibration`` YAML (intrinsics, one file per camera) + a voxpose extrinsics file.

The intrinsics file is what ``camera_calibration`` / ``camera_info_manager`` write::

    image_width: 640
    image_height: 480
    camera_name: cam0
    camera_matrix: {rows: 3, cols: 3, data: [fx, 0, cx, 0, fy, cy, 0, 0, 1]}
    distortion_model: plumb_bob
    distortion_coefficients: {rows: 1, cols: 5, data: [k1, k2, p1, p2, k3]}
    rectification_matrix: {rows: 3, cols: 3, data: [1, 0, 0, 0, 1, 0, 0, 0, 1]}
    projection_matrix: {rows: 3, cols: 4, data: [fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0]}

Only the raw image's model (K, D, size) is used; the rectification and projection matrices
describe rectified images and are written for a monocular camera (identity, ``[K | 0]``).

ROS has no standard multi-camera extrinsics file, so voxpose defines one,
``voxpose-extrinsics/1`` (default file name ``extrinsics.yaml``)::

    format: voxpose-extrinsics/1
    world_frame: world              # optional
    cameras:
      - name: cam0                  # [A-Za-z0-9_]+, unique, the rig's camera name
        intrinsics: cam0.yaml       # optional: default <name>.yaml; relative to this file
        R: [r11, ..., r33]          # world -> optical, row-major   (or rvec: Rodrigues [3])
        t: [tx, ty, tz]             # metres, X_cam = R X_world + t (or tvec: [3])

Exactly one of ``R``/``rvec`` and one of ``t``/``tvec`` is expected; if both of a pair are
given they must agree.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..camera import Camera
from ..errors import RigError
from ..rig import NAME_RE, Rig, _numbers, _size, format_float
from .rotations import rotation_to_rvec, rvec_to_rotation

EXTRINSICS_FORMAT = "voxpose-extrinsics/1"
EXTRINSICS_NAME = "extrinsics.yaml"
DISTORTION_MODELS = ("plumb_bob",)


def _yaml_load(text: str, source: str):
    import yaml

    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise RigError(f"{source}: not valid YAML: {' '.join(str(e).split())}") from None


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise RigError(f"{path}: cannot read: {getattr(e, 'strerror', None) or e}") from None


def _matrix_data(d, key, n, source, cam):
    if key not in d:
        raise RigError(f"{source}: camera {cam!r}: field {key!r}: missing")
    m = d[key]
    data = m.get("data") if isinstance(m, dict) else m
    if data is None:
        raise RigError(f"{source}: camera {cam!r}: field '{key}.data': missing")
    return _numbers(data, n, source, None, cam, f"{key}.data") if not isinstance(n, tuple) \
        else _numbers_any(data, n, source, cam, f"{key}.data")


def _numbers_any(data, sizes, source, cam, field):
    n = len(data) if isinstance(data, list) else -1
    if n not in sizes:
        raise RigError(f"{source}: camera {cam!r}: field {field!r}: expected one of {sizes} "
                       f"numbers, got {n if n >= 0 else repr(data)}")
    return _numbers(data, n, source, None, cam, field)


def intrinsics_from_ros_yaml(text: str, source: str = "<camera.yaml>", name: str | None = None):
    """Parse a ROS camera YAML.

    Returns
    -------
    dict with ``camera_name`` (str), ``width``, ``height`` (int), ``K`` (3, 3), ``D`` (5,).
    """
    d = _yaml_load(text, source)
    if not isinstance(d, dict):
        raise RigError(f"{source}: not a ROS camera_calibration mapping")
    cam = name or (d.get("camera_name") if isinstance(d.get("camera_name"), str) else None)
    for key in ("image_width", "image_height", "camera_matrix", "distortion_coefficients"):
        if key not in d:
            raise RigError(f"{source}: camera {cam!r}: field {key!r}: missing")
    model = d.get("distortion_model", "plumb_bob")
    if model not in DISTORTION_MODELS:
        raise RigError(f"{source}: camera {cam!r}: field 'distortion_model': {model!r} is not "
                       f"supported (plumb_bob only)")
    width = _size(d["image_width"], source, None, cam, "image_width")
    height = _size(d["image_height"], source, None, cam, "image_height")
    K = _matrix_data(d, "camera_matrix", 9, source, cam).reshape(3, 3)
    D = _matrix_data(d, "distortion_coefficients", (0, 4, 5), source, cam)
    return {"camera_name": d.get("camera_name", cam), "width": width, "height": height,
            "K": K, "D": np.concatenate([D, np.zeros(5 - D.size)])}


def ros_yaml_text(camera: Camera) -> str:
    """The ROS ``camera_calibration`` YAML of a camera's intrinsics (monocular)."""
    def mat(key, rows, cols, values):
        data = ", ".join(format_float(v) for v in np.ravel(values))
        return [f"{key}:", f"  rows: {rows}", f"  cols: {cols}", f"  data: [{data}]"]

    P = np.hstack([camera.K, np.zeros((3, 1))])
    lines = [f"image_width: {camera.width}", f"image_height: {camera.height}",
             f'camera_name: "{camera.name}"']
    lines += mat("camera_matrix", 3, 3, camera.K)
    lines += ["distortion_model: plumb_bob"]
    lines += mat("distortion_coefficients", 1, 5, camera.D)
    lines += mat("rectification_matrix", 3, 3, np.eye(3))
    lines += mat("projection_matrix", 3, 4, P)
    return "\n".join(lines) + "\n"


def _pose(entry, source, i, name):
    has_R, has_rvec = "R" in entry, "rvec" in entry
    if not (has_R or has_rvec):
        raise RigError(f"{source}: camera {name!r} (#{i}): field 'R': missing (or give 'rvec')")
    R = _numbers(entry["R"], 9, source, i, name, "R").reshape(3, 3) if has_R else None
    if has_rvec:
        Rr = rvec_to_rotation(_numbers(entry["rvec"], 3, source, i, name, "rvec"))
        if R is not None and np.abs(R - Rr).max() > 1e-6:
            raise RigError(f"{source}: camera {name!r} (#{i}): field 'rvec': disagrees with 'R'")
        R = Rr if R is None else R
    has_t, has_tvec = "t" in entry, "tvec" in entry
    if not (has_t or has_tvec):
        raise RigError(f"{source}: camera {name!r} (#{i}): field 't': missing (or give 'tvec')")
    t = _numbers(entry["t" if has_t else "tvec"], 3, source, i, name, "t" if has_t else "tvec")
    if has_t and has_tvec:
        tv = _numbers(entry["tvec"], 3, source, i, name, "tvec")
        if np.abs(t - tv).max() > 1e-9:
            raise RigError(f"{source}: camera {name!r} (#{i}): field 'tvec': disagrees with 't'")
    return R, t


def load_ros_rig(path) -> Rig:
    """Rig from a ``voxpose-extrinsics/1`` file and the ROS camera YAMLs it names."""
    path = Path(path)
    if path.is_dir():
        path = path / EXTRINSICS_NAME
    source = str(path)
    d = _yaml_load(_read_text(path), source)
    if not isinstance(d, dict) or d.get("format") != EXTRINSICS_FORMAT:
        got = d.get("format") if isinstance(d, dict) else None
        raise RigError(f"{source}: field 'format': expected {EXTRINSICS_FORMAT!r}, got {got!r}")
    entries = d.get("cameras")
    if not isinstance(entries, list) or not entries:
        raise RigError(f"{source}: field 'cameras': expected a non-empty list")
    cams = []
    for i, e in enumerate(entries):
        if not isinstance(e, dict):
            raise RigError(f"{source}: camera #{i}: expected a mapping")
        name = e.get("name")
        if not isinstance(name, str) or not NAME_RE.match(name):
            hint = " (quote it)" if isinstance(name, (int, float, bool)) else ""
            raise RigError(f"{source}: camera #{i}: field 'name': must match [A-Za-z0-9_]+, "
                           f"got {name!r}{hint}")
        R, t = _pose(e, source, i, name)
        ipath = path.parent / str(e.get("intrinsics", f"{name}.yaml"))
        intr = intrinsics_from_ros_yaml(_read_text(ipath), str(ipath), name)
        cams.append(Camera(name, intr["width"], intr["height"], intr["K"], intr["D"], R, t))
    return Rig(cams, world_frame=d.get("world_frame", "world"), source=source)


def extrinsics_text(rig: Rig, rodrigues: bool = False) -> str:
    """The ``voxpose-extrinsics/1`` text of a rig (``R``/``t``, or ``rvec``/``tvec``)."""
    def flow(v):
        return "[" + ", ".join(format_float(x) for x in np.ravel(v)) + "]"

    lines = [f"format: {EXTRINSICS_FORMAT}", f"world_frame: {rig.world_frame}", "cameras:"]
    for c in rig:
        lines += [f'  - name: "{c.name}"', f'    intrinsics: "{c.name}.yaml"']
        if rodrigues:
            lines += [f"    rvec: {flow(rotation_to_rvec(c.R))}", f"    tvec: {flow(c.t)}"]
        else:
            lines += [f"    R: {flow(c.R)}", f"    t: {flow(c.t)}"]
    return "\n".join(lines) + "\n"


def save_ros_rig(rig: Rig, directory, rodrigues: bool = False) -> Path:
    """Write ``<name>.yaml`` per camera and ``extrinsics.yaml``; returns the latter's path."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    for c in rig:
        (d / f"{c.name}.yaml").write_text(ros_yaml_text(c), encoding="utf-8")
    out = d / EXTRINSICS_NAME
    out.write_text(extrinsics_text(rig, rodrigues), encoding="utf-8")
    return out
