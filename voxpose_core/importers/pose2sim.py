"""Pose2Sim ``Calib.toml`` (the Anipose/Pose2Sim calibration file).

One table per camera plus ``[metadata]``::

    [cam_01]
    name = "cam_01"
    size = [ 640.0, 480.0,]          # width, height
    matrix = [ [ fx, 0.0, cx,], [ 0.0, fy, cy,], [ 0.0, 0.0, 1.0,],]
    distortions = [ k1, k2, p1, p2,]
    rotation = [ rx, ry, rz,]        # Rodrigues, world -> camera
    translation = [ tx, ty, tz,]     # metres
    fisheye = false

    [metadata]
    adjusted = false
    error = 0.0

The camera's name is its ``name`` (falling back to the table's key). Pose2Sim keeps four
distortion coefficients; the writer adds ``k3`` as a fifth only when it is non-zero (Pose2Sim
hands the list to OpenCV, which takes 4 or 5), so a rig round-trips exactly. Fisheye cameras
are refused: voxpose models plumb_bob lenses only. The world frame is taken as it is.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..camera import Camera
from ..errors import RigError
from ..rig import Rig, format_float
from .rotations import rotation_to_rvec, rvec_to_rotation


def find_toml(directory):
    """The ``Calib*.toml`` in a directory (the first by name), or None."""
    hits = sorted(p for p in Path(directory).glob("*.toml") if p.name.lower().startswith("calib"))
    return hits[0] if hits else None


def _vec(table, key, n, path, cam) -> np.ndarray:
    if key not in table:
        raise RigError(f"{path}: camera {cam!r}: field {key!r}: missing")
    try:
        a = np.asarray(table[key], dtype=np.float64).ravel()
    except (TypeError, ValueError):
        raise RigError(f"{path}: camera {cam!r}: field {key!r}: not numbers") from None
    if n is not None and a.size not in (n if isinstance(n, tuple) else (n,)):
        raise RigError(f"{path}: camera {cam!r}: field {key!r}: expected {n} numbers, "
                       f"got {a.size}")
    if not np.all(np.isfinite(a)):
        raise RigError(f"{path}: camera {cam!r}: field {key!r}: non-finite value")
    return a


def pose2sim_rig_from_text(text: str, source: str = "<Calib.toml>") -> Rig:
    """Parse the text of a Pose2Sim calibration."""
    import tomllib

    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise RigError(f"{source}: not valid TOML: {e}") from None
    cams = []
    for key, table in data.items():
        if key == "metadata" or not isinstance(table, dict):
            continue
        name = table.get("name", key)
        if not isinstance(name, str):
            raise RigError(f"{source}: camera {key!r}: field 'name': not a string: {name!r}")
        if table.get("fisheye", False):
            raise RigError(f"{source}: camera {name!r}: field 'fisheye': fisheye lenses are not "
                           f"supported (plumb_bob only)")
        size = _vec(table, "size", 2, source, name)
        if not np.all(size == np.round(size)) or not np.all(size > 0):
            raise RigError(f"{source}: camera {name!r}: field 'size': expected positive integers,"
                           f" got {size.tolist()}")
        K = _vec(table, "matrix", 9, source, name).reshape(3, 3)
        D = _vec(table, "distortions", (4, 5), source, name)
        rvec = _vec(table, "rotation", 3, source, name)
        t = _vec(table, "translation", 3, source, name)
        cams.append(Camera(name, int(size[0]), int(size[1]), K, D, rvec_to_rotation(rvec), t))
    if not cams:
        raise RigError(f"{source}: no camera tables")
    return Rig(cams, source=source)


def load_pose2sim_rig(path) -> Rig:
    """Rig from a Pose2Sim ``Calib.toml`` (or the directory holding ``Calib*.toml``)."""
    path = Path(path)
    if path.is_dir():
        found = find_toml(path)
        if found is None:
            raise RigError(f"{path}: no Calib*.toml in the directory")
        path = found
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise RigError(f"{path}: cannot read: {e}") from None
    return pose2sim_rig_from_text(text, source=str(path))


def _arr(values) -> str:
    return "[ " + ", ".join(format_float(v) for v in np.ravel(values)) + ",]"


def pose2sim_text(rig: Rig, error: float = 0.0) -> str:
    """The ``Calib.toml`` text of a rig (tables ``[cam_01]``, ``[cam_02]``, ... in rig order)."""
    out = []
    for i, c in enumerate(rig, start=1):
        D = c.D if c.D[4] != 0.0 else c.D[:4]
        out += [
            f"[cam_{i:02d}]",
            f'name = "{c.name}"',
            f"size = [ {float(c.width)!r}, {float(c.height)!r},]",
            "matrix = [ " + " ".join(_arr(row) + "," for row in c.K) + "]",
            f"distortions = {_arr(D)}",
            f"rotation = {_arr(rotation_to_rvec(c.R))}",
            f"translation = {_arr(c.t)}",
            "fisheye = false",
            "",
        ]
    out += ["[metadata]", "adjusted = false", f"error = {format_float(error)}", ""]
    return "\n".join(out)


def save_pose2sim_rig(rig: Rig, path) -> Path:
    """Write a rig as a Pose2Sim ``Calib.toml``; returns the path."""
    path = Path(path)
    path.write_text(pose2sim_text(rig), encoding="utf-8")
    return path
