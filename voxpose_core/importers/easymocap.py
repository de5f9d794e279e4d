"""EasyMocap calibration: ``intri.yml`` and ``extri.yml`` (OpenCV FileStorage, YAML or XML).

``intri.yml``: ``names`` (list of camera names), per camera ``K_<cam>`` (3x3), ``dist_<cam>``
(1x5 or 1x4 plumb_bob; EasyMocap's reader also accepts ``D_<cam>``) and optionally ``H_<cam>``,
``W_<cam>`` (image size). ``extri.yml``: ``names``, per camera ``R_<cam>`` (3x1 Rodrigues vector),
``Rot_<cam>`` (3x3) and ``T_<cam>`` (3x1, metres), world -> camera: ``X_cam = Rot X + T``.

When both ``Rot_`` and ``R_`` are present we take the matrix (it is exact) and refuse the file
if the Rodrigues vector disagrees with it. Files without ``H_``/``W_`` need ``size=(w, h)``
(or ``sizes={name: (w, h)}``) since the rig must know each image size.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..camera import Camera
from ..errors import RigError
from ..rig import Rig
from .opencv_storage import open_storage, read_int, read_mat, read_string_list
from .rotations import rotation_to_rvec, rvec_to_rotation

INTRI_NAMES = ("intri.yml", "intri.yaml", "intri.xml")
EXTRI_NAMES = ("extri.yml", "extri.yaml", "extri.xml")
YAML_KEYWORDS = ("null", "true", "false")
ROT_TOL = 1e-6  # Rodrigues vs matrix agreement (EasyMocap writes both from one R)


def find_pair(directory):
    """``(intri, extri)`` paths in a directory, or None."""
    d = Path(directory)
    intri = next((d / n for n in INTRI_NAMES if (d / n).is_file()), None)
    extri = next((d / n for n in EXTRI_NAMES if (d / n).is_file()), None)
    return (intri, extri) if intri and extri else None


def _pair_from(path, extri=None):
    path = Path(path)
    if path.is_dir():
        pair = find_pair(path)
        if pair is None:
            raise RigError(f"{path}: no intri.yml and extri.yml in the directory")
        return pair
    if extri is not None:
        return path, Path(extri)
    stem_other = {"intri": "extri", "extri": "intri"}.get(path.stem)
    if stem_other is None:
        raise RigError(f"{path}: not named intri.* or extri.*; pass the directory or extri=")
    other = path.with_name(stem_other + path.suffix)
    if not other.is_file():
        raise RigError(f"{path}: its partner {other.name} is missing")
    return (path, other) if path.stem == "intri" else (other, path)


def load_easymocap_rig(path, extri=None, size=None, sizes=None) -> Rig:
    """Rig from EasyMocap's ``intri.yml`` + ``extri.yml``.

    Parameters
    ----------
    path : path
        The directory holding both files, or ``intri.yml`` (``extri.yml`` beside it, or given as
        ``extri``), or ``extri.yml``.
    size : (int, int), optional
        ``(width, height)`` for cameras without ``W_``/``H_``.
    sizes : dict, optional
        Per camera ``(width, height)``, overriding ``size``.
    """
    intri_path, extri_path = _pair_from(path, extri)
    fi, fe = open_storage(intri_path), open_storage(extri_path)
    try:
        names = read_string_list(fi, "names", intri_path)
        cams = []
        for name in names:
            K = read_mat(fi, f"K_{name}", intri_path, (3, 3), name)
            D = read_mat(fi, f"dist_{name}", intri_path, None, name, required=False)
            if D is None:
                D = read_mat(fi, f"D_{name}", intri_path, None, name, required=False)
            D = np.zeros(5) if D is None else D.ravel()
            if D.size not in (4, 5):
                raise RigError(f"{intri_path}: camera {name!r}: field 'dist_{name}': expected 4 "
                               f"or 5 plumb_bob coefficients, got {D.size}")
            W = read_int(fi, f"W_{name}", intri_path, name)
            H = read_int(fi, f"H_{name}", intri_path, name)
            if W is None or H is None or W <= 0 or H <= 0:
                wh = (sizes or {}).get(name, size)
                if wh is None:
                    raise RigError(f"{intri_path}: camera {name!r}: field 'W_{name}/H_{name}': "
                                   f"missing; pass size=(width, height)")
                W, H = int(wh[0]), int(wh[1])
            Rot = read_mat(fe, f"Rot_{name}", extri_path, (3, 3), name, required=False)
            rvec = read_mat(fe, f"R_{name}", extri_path, None, name, required=Rot is None)
            if rvec is not None and rvec.size == 9 and Rot is None:
                Rot = rvec.reshape(3, 3)  # some writers put the matrix under R_
            elif rvec is not None:
                if rvec.size != 3:
                    raise RigError(f"{extri_path}: camera {name!r}: field 'R_{name}': expected a "
                                   f"3-vector (Rodrigues), got {rvec.size} numbers")
                Rr = rvec_to_rotation(rvec.ravel())
                if Rot is None:
                    Rot = Rr
                elif np.abs(Rr - Rot).max() > ROT_TOL:
                    raise RigError(f"{extri_path}: camera {name!r}: field 'R_{name}': disagrees "
                                   f"with Rot_{name} by {np.abs(Rr - Rot).max():.3g}")
            T = read_mat(fe, f"T_{name}", extri_path, (3,), name)
            cams.append(Camera(name, W, H, K, D, Rot, T))
    finally:
        fi.release()
        fe.release()
    return Rig(cams, source=str(Path(path)))


def save_easymocap_rig(rig: Rig, directory, ext: str = "yml") -> tuple:
    """Write ``intri.<ext>`` and ``extri.<ext>`` (``yml`` or ``xml``) with cv2.FileStorage.

    Returns
    -------
    (intri_path, extri_path)
    """
    import cv2

    d = Path(directory)
    if ext != "xml":
        # OpenCV's YAML writer leaves these unquoted and its reader then sees null/booleans.
        bad = [c.name for c in rig if c.name.lower() in YAML_KEYWORDS]
        if bad:
            raise RigError(f"{d}: camera {bad[0]!r}: field 'name': OpenCV YAML cannot store "
                           f"this name; write XML (ext='xml') or rename the camera")
    d.mkdir(parents=True, exist_ok=True)
    intri_path, extri_path = d / f"intri.{ext}", d / f"extri.{ext}"
    fi, fe = open_storage(intri_path, "w"), open_storage(extri_path, "w")
    try:
        for fs in (fi, fe):
            fs.startWriteStruct("names", cv2.FileNode_SEQ)
            for c in rig:
                fs.write("", c.name)
            fs.endWriteStruct()
        for c in rig:
            fi.write(f"K_{c.name}", c.K)
            fi.write(f"dist_{c.name}", c.D.reshape(1, 5))
            fi.write(f"H_{c.name}", int(c.height))
            fi.write(f"W_{c.name}", int(c.width))
            fe.write(f"R_{c.name}", rotation_to_rvec(c.R).reshape(3, 1))
            fe.write(f"Rot_{c.name}", c.R)
            fe.write(f"T_{c.name}", c.t.reshape(3, 1))
    finally:
        fi.release()
        fe.release()
    return intri_path, extri_path
