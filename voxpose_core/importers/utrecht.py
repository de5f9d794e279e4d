"""The Utrecht 4-camera course data (``../shared/multiview/utrecht_4cam``): two calibrations.

Layout: ``camN/calib_<student>_<author>_config.xml`` (OpenCV FileStorage XML) per camera N = 1..4,
holding ``CameraMatrix`` (3x3), ``DistortionCoeffs`` (5x1 plumb_bob) and the board -> camera pose
as a Rodrigues vector and a translation (``RotationVector``/``TranslationVector`` for studentA,
``RotationValues``/``TranslationValues`` for studentB), in millimetres (the board's squares are
115 mm). studentA's ``*_intrinsics.xml`` files are all zeros, so the intrinsics are read from the
config files for both students. Images are 644x486.

World transform (to REP 103, metres)
------------------------------------
The calibration's world is the checkerboard lying on the floor: origin at a board corner,
x and y along the board's edges, z = x cross y, which points either up or into the floor
depending on the corner order of the detector. Both students' frames are right-handed:
studentA's z points into the floor (its cameras are at z ~ -1.4 m), studentB's points up.
We map board coordinates ``X_b`` (mm) to the world as::

    X_w = F @ X_b / 1000,   F = diag(1, -1, -1)  if the cameras' median z < 0   (studentA)
                            F = I                 otherwise                      (studentB)

F is the proper rotation of 180 degrees about the board's x axis, so z is up and the floor (the
board plane) is z = 0; the origin stays at the board's origin corner. The camera poses become
``R_w = R_b @ F.T`` and ``t_w = t_b / 1000``. After this the two calibrations differ by about a
translation of one board length (~0.8 m along y: the students chose opposite origin corners) and
by calibration noise.
"""

from __future__ import annotations

import glob
from pathlib import Path

import numpy as np

from ..camera import Camera
from ..errors import RigError
from ..rig import Rig
from .opencv_storage import open_storage, read_mat

UTRECHT_SIZE = (644, 486)
CALIBRATIONS = {
    # calibration name -> (rotation key, translation key)
    "studentA": ("RotationVector", "TranslationVector"),
    "studentB": ("RotationValues", "TranslationValues"),
}
MM = 1e-3
FLIP_X = np.diag([1.0, -1.0, -1.0])  # 180 degrees about x: proper, maps z-down to z-up


def board_to_world_rotation(board_centres: np.ndarray) -> np.ndarray:
    """The rotation F (3, 3) taking board axes to REP 103 axes, from camera centres (n, 3).

    Cameras stand above the floor, so their z must come out positive.
    """
    return FLIP_X if np.median(board_centres[:, 2]) < 0 else np.eye(3)


def _config_path(root: Path, cam: int, calibration: str) -> Path:
    hits = sorted(glob.glob(str(root / f"cam{cam}" / f"calib_{calibration}_*config.xml")))
    if not hits:
        raise RigError(f"{root / f'cam{cam}'}: no calib_{calibration}_*config.xml "
                       f"(is this the utrecht_4cam directory?)")
    return Path(hits[0])


def video_size(path) -> tuple:
    """(width, height) of the first frame of a video, read with cv2.VideoCapture."""
    import cv2

    cap = cv2.VideoCapture(str(path))
    try:
        ok, frame = cap.read()
    finally:
        cap.release()
    if not ok or frame is None:
        raise RigError(f"{path}: cannot read a frame")
    return int(frame.shape[1]), int(frame.shape[0])


def load_utrecht_rig(root_dir, calibration: str = "studentA", check_video: bool = True) -> Rig:
    """Rig of cameras ``cam1``..``cam4`` of the Utrecht data, in REP 103 metres.

    Parameters
    ----------
    root_dir : path
        The ``utrecht_4cam`` directory.
    calibration : {"studentA", "studentB"}
        Which of the two independent calibrations.
    check_video : bool
        Read the first frame of each ``camN/video.avi`` (when present) and refuse a size other
        than the rig's 644x486.

    Returns
    -------
    Rig
        Its ``source`` is ``<root_dir>[<calibration>]``.
    """
    root = Path(root_dir)
    if calibration not in CALIBRATIONS:
        raise RigError(f"{root}: unknown Utrecht calibration {calibration!r}; "
                       f"known: {sorted(CALIBRATIONS)}")
    rkey, tkey = CALIBRATIONS[calibration]
    raw = []
    for n in range(1, 5):
        path = _config_path(root, n, calibration)
        fs = open_storage(path)
        try:
            name = f"cam{n}"
            K = read_mat(fs, "CameraMatrix", path, (3, 3), name)
            D = read_mat(fs, "DistortionCoeffs", path, None, name).ravel()
            rvec = read_mat(fs, rkey, path, (3,), name)
            tvec = read_mat(fs, tkey, path, (3,), name)
        finally:
            fs.release()
        if D.size not in (4, 5):
            raise RigError(f"{path}: camera {name!r}: field 'DistortionCoeffs': expected 4 or 5 "
                           f"plumb_bob coefficients, got {D.size}")
        raw.append((name, K, D, rvec, tvec))

    import cv2

    Rb = [cv2.Rodrigues(r.reshape(3, 1))[0] for _, _, _, r, _ in raw]
    centres = np.stack([-R.T @ t for R, (_, _, _, _, t) in zip(Rb, raw)])
    F = board_to_world_rotation(centres)
    cams = []
    for R, (name, K, D, _, t) in zip(Rb, raw):
        width, height = UTRECHT_SIZE
        video = root / name / "video.avi"
        if check_video and video.is_file():
            vw, vh = video_size(video)
            if (vw, vh) != UTRECHT_SIZE:
                raise RigError(f"{video}: camera {name!r}: field 'width/height': the video is "
                               f"{vw}x{vh}, expected {width}x{height}")
        # float32 XML -> float64 Rodrigues is orthonormal to ~1e-16; R @ F.T stays so.
        cams.append(Camera(name, width, height, K, D, R @ F.T, t * MM))
    return Rig(cams, source=f"{root}[{calibration}]")
