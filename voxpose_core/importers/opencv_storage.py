"""Small helpers around ``cv2.FileStorage`` shared by the OpenCV-based importers.

OpenCV's FileStorage reports a missing file or a parse error as ``cv2.error`` with a long C++
message, and a missing node as an empty node; these helpers turn both into a :class:`RigError`
that names the file and the field.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import RigError


def open_storage(path, mode: str = "r"):
    """Open a FileStorage for reading (``"r"``) or writing (``"w"``); raise RigError on failure."""
    import cv2

    path = Path(path)
    if mode == "r" and not path.is_file():
        raise RigError(f"{path}: no such calibration file")
    flag = cv2.FILE_STORAGE_READ if mode == "r" else cv2.FILE_STORAGE_WRITE
    try:
        fs = cv2.FileStorage(str(path), flag)
    except cv2.error as e:
        raise RigError(f"{path}: not an OpenCV FileStorage file ({_short(e)})") from None
    if not fs.isOpened():
        raise RigError(f"{path}: cannot open as an OpenCV FileStorage file")
    return fs


def _short(e) -> str:
    return " ".join(str(e).split())[-160:]


def read_mat(fs, key: str, path, shape=None, camera: str | None = None,
             required: bool = True):
    """Read matrix node ``key`` as float64, optionally reshaped (checking the size).

    Returns ``None`` for a missing optional node.
    """
    node = fs.getNode(key)
    where = f"{path}: " + (f"camera {camera!r}: " if camera else "") + f"field {key!r}"
    if node.empty() or node.isNone():
        if required:
            raise RigError(f"{where}: missing")
        return None
    m = node.mat()
    if m is None:
        if node.isSeq() or node.isReal() or node.isInt():
            m = np.array([node.at(i).real() for i in range(node.size())]) if node.isSeq() \
                else np.array([node.real()])
        else:
            raise RigError(f"{where}: not a matrix")
    m = np.asarray(m, dtype=np.float64)
    if shape is not None:
        if m.size != int(np.prod(shape)):
            raise RigError(f"{where}: expected {int(np.prod(shape))} numbers, got {m.size}")
        m = m.reshape(shape)
    if not np.all(np.isfinite(m)):
        raise RigError(f"{where}: non-finite value")
    return m


def read_int(fs, key: str, path, camera: str | None = None, required: bool = False):
    node = fs.getNode(key)
    if node.empty() or node.isNone():
        if required:
            raise RigError(f"{path}: " + (f"camera {camera!r}: " if camera else "")
                           + f"field {key!r}: missing")
        return None
    return int(round(node.real()))


def read_string_list(fs, key: str, path, required: bool = True):
    node = fs.getNode(key)
    if node.empty() or node.isNone():
        if required:
            raise RigError(f"{path}: field {key!r}: missing")
        return None
    if node.isString():
        return [node.string()]
    if not node.isSeq():
        raise RigError(f"{path}: field {key!r}: expected a list of names")
    return [node.at(i).string() for i in range(node.size())]
