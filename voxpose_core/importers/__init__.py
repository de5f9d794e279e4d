"""Importers (and writers) of foreign calibration formats, one module per format.

| module | format |
|---|---|
| :mod:`.ros_camera_info` | ROS ``camera_calibration`` YAML per camera + a ``voxpose-extrinsics/1`` file |
| :mod:`.easymocap` | EasyMocap ``intri.yml`` / ``extri.yml`` (OpenCV FileStorage YAML or XML) |
| :mod:`.utrecht` | the Utrecht 4-camera course data (``camN/calib_<student>_*_config.xml``) |
| :mod:`.pose2sim` | Pose2Sim ``Calib.toml`` |

:func:`load_any_rig` detects the format of a file or directory and loads it as a
:class:`~voxpose_core.rig.Rig`.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import RigError
from ..rig import Rig, load_rig

__all__ = ["load_any_rig", "detect_format"]


def _head(path: Path, n: int = 4096) -> str:
    try:
        with open(path, "rb") as f:
            return f.read(n).decode("utf-8", errors="replace")
    except OSError as e:
        raise RigError(f"{path}: cannot read: {e.strerror or e}") from None


def detect_format(path) -> str:
    """Name of the calibration format at ``path``.

    Returns one of ``"voxpose"``, ``"ros"`` (a ``voxpose-extrinsics/1`` file),
    ``"ros_intrinsics"`` (a lone ROS camera YAML), ``"easymocap"``, ``"utrecht"``, ``"pose2sim"``.
    """
    from . import easymocap, pose2sim, ros_camera_info, utrecht  # noqa: F401  (cheap modules)

    path = Path(path)
    if path.is_dir():
        if sorted(path.glob("cam1/calib_*config.xml")):
            return "utrecht"
        if easymocap.find_pair(path) is not None:
            return "easymocap"
        if pose2sim.find_toml(path) is not None:
            return "pose2sim"
        if (path / ros_camera_info.EXTRINSICS_NAME).is_file():
            return "ros"
        if (path / "rig.yaml").is_file():
            return "voxpose"
        raise RigError(f"{path}: no calibration this program knows in the directory")
    if not path.is_file():
        raise RigError(f"{path}: no such file or directory")
    head = _head(path)
    if "voxpose-rig/" in head:  # another version too: the rig loader names the version
        return "voxpose"
    if ros_camera_info.EXTRINSICS_FORMAT in head:
        return "ros"
    if ("!!opencv-matrix" in head or "<opencv_storage>" in head
            or head.lstrip().startswith("%YAML:")):
        if path.name.startswith("calib_") and path.parent.name.startswith("cam"):
            return "utrecht"
        return "easymocap"
    if path.suffix.lower() == ".toml" or "[metadata]" in head:
        return "pose2sim"
    if "camera_matrix" in head:
        return "ros_intrinsics"
    raise RigError(f"{path}: unknown calibration format (not voxpose-rig/1, "
                   f"voxpose-extrinsics/1 with ROS camera YAML, OpenCV FileStorage or Pose2Sim "
                   f"TOML)")


def load_any_rig(path, **kw) -> Rig:
    """Load a rig from any supported calibration file or directory.

    Parameters
    ----------
    path : path
        A ``voxpose-rig/1`` file (or a directory holding ``rig.yaml``); a
        ``voxpose-extrinsics/1`` file (or its directory) for ROS camera YAMLs; a lone ROS camera
        YAML together with ``extrinsics=``; an EasyMocap ``intri.yml``/``extri.yml`` or their
        directory; a Pose2Sim ``Calib*.toml`` or its directory; the Utrecht ``utrecht_4cam``
        directory or one of its ``camN/calib_<student>_*`` files.
    **kw
        Passed to the format's loader (e.g. ``calibration="studentB"`` for Utrecht,
        ``size=(w, h)`` for EasyMocap files without ``H_``/``W_``).
    """
    from . import easymocap, pose2sim, ros_camera_info, utrecht

    path = Path(path)
    fmt = detect_format(path)
    if fmt == "voxpose":
        return load_rig(path / "rig.yaml" if path.is_dir() else path)
    if fmt == "utrecht":
        if path.is_file():  # camN/calib_<student>_<author>_*.xml: the student is in the name
            kw.setdefault("calibration", path.name.split("_")[1])
            path = path.parent.parent
        return utrecht.load_utrecht_rig(path, **kw)
    if fmt == "easymocap":
        return easymocap.load_easymocap_rig(path, **kw)
    if fmt == "pose2sim":
        return pose2sim.load_pose2sim_rig(path, **kw)
    if fmt == "ros":
        if path.is_dir():
            path = path / ros_camera_info.EXTRINSICS_NAME
        return ros_camera_info.load_ros_rig(path, **kw)
    if fmt == "ros_intrinsics":
        if "extrinsics" not in kw:
            raise RigError(f"{path}: a ROS camera_calibration file holds intrinsics only; "
                           f"load its {ros_camera_info.EXTRINSICS_FORMAT} file instead")
        return ros_camera_info.load_ros_rig(kw.pop("extrinsics"), **kw)
    raise RigError(f"{path}: unknown calibration format {fmt!r}")  # pragma: no cover
