"""Rodrigues vectors <-> rotation matrices, accurate at every angle.

``cv2.Rodrigues`` loses digits near 180 degrees (a circular rig's far cameras are there), so the
conversions go through unit quaternions (scipy), which are well conditioned everywhere.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def rvec_to_rotation(rvec) -> np.ndarray:
    """Rodrigues vector (3,) (axis * angle, radians) -> rotation matrix (3, 3)."""
    return Rotation.from_rotvec(np.asarray(rvec, dtype=np.float64).reshape(3)).as_matrix()


def rotation_to_rvec(R) -> np.ndarray:
    """Rotation matrix (3, 3) -> Rodrigues vector (3,), angle in [0, pi]."""
    return Rotation.from_matrix(np.asarray(R, dtype=np.float64).reshape(3, 3)).as_rotvec()
