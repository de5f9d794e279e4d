"""ROS 2 ``.msg`` definition texts for the ``ros2msg`` schemas of our MCAP bags.

The texts are composed exactly as rosbag2 does (``LocalMessageDefinitionSource``): the
definition of the main type, then for each dependency (found by rosbag2's field-type rule,
visited depth first in sorted order, each once) a newline, a line of 80 ``=``, a line
``MSG: pkg/Type`` and that type's text. Byte equality with rosbag2's output matters because
readers (rosbag2, rosbags, Foxglove) parse these texts and rosbag2 compares type hashes.
"""

from __future__ import annotations

import re
from functools import lru_cache
from pathlib import Path

from ..errors import BagError

MSGDEF_DIR = Path(__file__).resolve().parent

# rosbag2: "Match field types from .msg definitions" (a type at the start of a line).
_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_PRIMITIVES = frozenset({
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64", "string",
})

DELIMITER = "=" * 80 + "\n"

# The message types of the contract's topics (docs/interfaces.md).
IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
JOINT_STATE = "sensor_msgs/msg/JointState"
POSE_ARRAY = "geometry_msgs/msg/PoseArray"
VOXEL_GRID = "voxpose_msgs/msg/VoxelGrid"
TOP_LEVEL_TYPES = (IMAGE, CAMERA_INFO, JOINT_STATE, POSE_ARRAY, VOXEL_GRID)

# REP 2011 type description hashes (RIHS01) of the bundled definitions, as rosidl generates them
# (share/<pkg>/msg/<Type>.json); rosbag2 records them as the channel's ``topic_type_hash``.
# tests/test_bag.py recomputes them from the texts: a changed .msg must update its hash here.
TYPE_HASHES = {
    IMAGE: "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47",
    CAMERA_INFO: "RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275",
    JOINT_STATE: "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e",
    POSE_ARRAY: "RIHS01_af0cc36d190e104d546d168d6b39df04fa4b4ccecf59cb4c9ed328d3d5004aa0",
    VOXEL_GRID: "RIHS01_c1d55efd4a164cae8cab97cfd07826340ffe99e7c78ce2b943de5ce989d64977",
}


def _split_type(type_name: str) -> tuple[str, str]:
    """``pkg/Type`` or ``pkg/msg/Type`` -> (pkg, Type)."""
    parts = type_name.split("/")
    if len(parts) == 2:
        return parts[0], parts[1]
    if len(parts) == 3 and parts[1] == "msg":
        return parts[0], parts[2]
    raise BagError(f"message type {type_name!r} is not of the form pkg/msg/Type")


def msg_path(type_name: str) -> Path:
    """Path of the bundled ``.msg`` file of a type."""
    pkg, name = _split_type(type_name)
    return MSGDEF_DIR / pkg / "msg" / f"{name}.msg"


@lru_cache(maxsize=None)
def msg_text(type_name: str) -> str:
    """The bundled ``.msg`` text of one type (no dependencies).

    Raises
    ------
    BagError
        When no definition of ``type_name`` is bundled.
    """
    path = msg_path(type_name)
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise BagError(f"no bundled message definition for {type_name!r} ({path})") from None


def dependencies(text: str, package: str) -> list[str]:
    """Non-primitive field types of a ``.msg`` text, as rosbag2 finds them, sorted.

    Types without a package are qualified with ``package`` (the package of the text).
    """
    deps = set()
    for m in _FIELD_TYPE.finditer(text):
        t = m.group(1)
        if t in _PRIMITIVES:
            continue
        deps.add(t if "/" in t else f"{package}/{t}")
    return sorted(deps)  # rosbag2 keeps them in a std::set


@lru_cache(maxsize=None)
def full_definition(type_name: str) -> str:
    """The complete ``ros2msg`` definition text of a type, composed as rosbag2 does.

    Parameters
    ----------
    type_name : str
        ``pkg/msg/Type``, e.g. ``sensor_msgs/msg/Image``.
    """
    seen: set[str] = set()

    def append(t: str, depth: int) -> str:
        if depth <= 0:  # a cyclic definition; rosbag2 gives up the same way
            raise BagError(f"message definition of {type_name!r} recurses too deeply")
        text = msg_text(t)
        out = text
        for dep in dependencies(text, _split_type(t)[0]):
            if dep not in seen:
                seen.add(dep)
                out += "\n" + DELIMITER + f"MSG: {dep}\n" + append(dep, depth - 1)
        return out

    return append(type_name, 50)


def _short(type_name: str) -> str:
    """``pkg/msg/Type`` or ``pkg/Type`` -> ``pkg/Type`` (for comparing names)."""
    pkg, name = _split_type(type_name)
    return f"{pkg}/{name}"


def undefined_types(full_text: str, type_name: str) -> list[str]:
    """Field types used but not defined in a complete ros2msg text (empty when it is whole).

    A decoder built from an incomplete text fails only on the first message; this check lets
    a reader refuse the schema up front.
    """
    sections = full_text.split("\n" + DELIMITER)
    defined = {_short(type_name): sections[0]}
    for sec in sections[1:]:
        head, _, body = sec.partition("\n")
        if not head.startswith("MSG: "):
            return [f"(section {head!r})"]
        defined[_short(head[5:].strip())] = body
    missing = set()
    for name, body in defined.items():
        pkg = name.split("/")[0]
        for dep in dependencies(body, pkg):
            try:
                short = _short(dep)
            except BagError:
                missing.add(dep)
                continue
            if short in defined:
                continue
            if short == f"{pkg}/Header" and "std_msgs/Header" in defined:
                continue  # the legacy unqualified Header means std_msgs/Header
            missing.add(dep)
    return sorted(missing)
