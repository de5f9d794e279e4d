"""The contract's accuracy metrics (docs/interfaces.md, "Commands" -> ``voxpose evaluate``).

All angles are radians on input (the contract's unit); every metric is returned in degrees
(or millimetres for ``mpjpe_mm``). Arrays are frames first: angle vectors ``(F, 42)`` in the
order of ``names.ANGLE_NAMES``, joint positions ``(F, 14, 3)`` in metres.

The torso triple (``torso_x, torso_y, torso_z`` = pitch, heading, roll) is the root rotation
R = Ry(torso_y) Rx(torso_x) Rz(torso_z) in BVH axes. One orientation has two such triples,
(h, p, r) and (h + pi, pi - p, r + pi); the canonical one has p in [-pi/2, pi/2]. An estimate
is canonicalised before it is scored so that equivalent orientations score equal.
"""

from __future__ import annotations

import numpy as np

from .names import ANGLE_NAMES, HEADING_INDEX

# Column indices of the torso triple in a 42-vector: pitch (x), heading (y), roll (z).
TORSO_X, TORSO_Y, TORSO_Z = (ANGLE_NAMES.index(f"torso_{a}") for a in "xyz")
N_ANGLES = len(ANGLE_NAMES)
# Below this |cos(pitch)| the heading and roll are not separable (gimbal lock): roll is set 0.
_GIMBAL_EPS = 1e-9


# --------------------------------------------------------------------------- rotations
def rot_x(a):
    """Rotation about x by angle(s) ``a``, shape ``(...)`` -> ``(..., 3, 3)``."""
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([o, z, z], -1),
                     np.stack([z, c, -s], -1),
                     np.stack([z, s, c], -1)], -2)


def rot_y(a):
    """Rotation about y by angle(s) ``a``, shape ``(...)`` -> ``(..., 3, 3)``."""
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, z, s], -1),
                     np.stack([z, o, z], -1),
                     np.stack([-s, z, c], -1)], -2)


def rot_z(a):
    """Rotation about z by angle(s) ``a``, shape ``(...)`` -> ``(..., 3, 3)``."""
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, -s, z], -1),
                     np.stack([s, c, z], -1),
                     np.stack([z, z, o], -1)], -2)


def torso_matrix(pitch, heading, roll):
    """R = Ry(heading) Rx(pitch) Rz(roll) (BVH axes), shapes ``(...)`` -> ``(..., 3, 3)``."""
    return rot_y(heading) @ rot_x(pitch) @ rot_z(roll)


def torso_angles_from_matrix(R):
    """Canonical (pitch, heading, roll) of rotation(s) ``R (..., 3, 3)``.

    Inverts R = Ry(h) Rx(p) Rz(r), whose entries are R[1,2] = -sin p,
    (R[0,2], R[2,2]) = cos p (sin h, cos h) and (R[1,0], R[1,1]) = cos p (sin r, cos r):
    taking cos p >= 0 gives the canonical branch p in [-pi/2, pi/2]. At gimbal lock
    (cos p = 0) only h -/+ r is defined; there roll is set to 0 and R = Ry(h) Rx(p).

    Returns
    -------
    pitch, heading, roll : ndarrays of shape ``(...)``; heading and roll in (-pi, pi].
    """
    R = np.asarray(R, dtype=float)
    cp = np.hypot(R[..., 1, 0], R[..., 1, 1])
    # atan2 rather than arcsin: accurate near +-pi/2, where arcsin's slope blows up.
    pitch = np.arctan2(-R[..., 1, 2], cp)
    heading = np.arctan2(R[..., 0, 2], R[..., 2, 2])
    roll = np.arctan2(R[..., 1, 0], R[..., 1, 1])
    lock = cp < _GIMBAL_EPS
    if np.any(lock):
        heading = np.where(lock, np.arctan2(-R[..., 2, 0], R[..., 0, 0]), heading)
        roll = np.where(lock, 0.0, roll)
    return pitch, wrap_pi(heading), wrap_pi(roll)


def wrap_pi(a):
    """Angles wrapped into (-pi, pi] (the contract's range for heading and roll)."""
    a = np.asarray(a, dtype=float)
    w = np.mod(a + np.pi, 2 * np.pi) - np.pi  # [-pi, pi)
    return np.where(w <= -np.pi, w + 2 * np.pi, w)


def canonical_torso(angles):
    """Bring torso triples to the canonical decomposition (pitch in [-pi/2, pi/2]).

    Parameters
    ----------
    angles : array_like, shape ``(..., 42)`` (full angle vectors, only the torso columns
        change) or ``(..., 3)`` (torso triples ``(torso_x, torso_y, torso_z)``), radians.

    Returns
    -------
    ndarray of the same shape: a copy whose torso triple describes the same rotation
    R = Ry(torso_y) Rx(torso_x) Rz(torso_z) with torso_x in [-pi/2, pi/2], torso_y and
    torso_z in (-pi, pi].
    """
    a = np.array(angles, dtype=float, copy=True)
    if a.shape[-1] == N_ANGLES:
        ix, iy, iz = TORSO_X, TORSO_Y, TORSO_Z
    elif a.shape[-1] == 3:
        ix, iy, iz = 0, 1, 2
    else:
        raise ValueError(f"canonical_torso: last axis must be 42 or 3, got shape {a.shape}")
    R = torso_matrix(a[..., ix], a[..., iy], a[..., iz])
    a[..., ix], a[..., iy], a[..., iz] = torso_angles_from_matrix(R)
    return a


# --------------------------------------------------------------------------- metrics
def wrapped_abs_deg(a, b, degrees=False):
    """Wrapped absolute difference min(|a-b|, 360-|a-b|) in degrees (paper eq. 6).

    Parameters
    ----------
    a, b : array_like, broadcastable; radians (or degrees if ``degrees=True``).

    Returns
    -------
    ndarray, values in [0, 180] degrees.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if not degrees:
        a, b = np.degrees(a), np.degrees(b)
    d = np.mod(np.abs(a - b), 360.0)  # reduce first: inputs may be several turns apart
    return np.minimum(d, 360.0 - d)


def _check_angles(est, true):
    est = np.asarray(est, dtype=float)
    true = np.asarray(true, dtype=float)
    if est.ndim == 1:
        est = est[None]
    if true.ndim == 1:
        true = true[None]
    if est.shape != true.shape or est.shape[-1] != N_ANGLES or est.ndim != 2:
        raise ValueError("expected est and true of shape (F, 42), "
                         f"got {est.shape} and {true.shape}")
    return est, true


def per_angle_rms_deg(est, true):
    """RMS over frames of the wrapped difference, per angle, after canonicalising ``est``.

    Parameters
    ----------
    est, true : array_like, shape ``(F, 42)``, radians.

    Returns
    -------
    ndarray, shape ``(42,)``, degrees.
    """
    est, true = _check_angles(est, true)
    d = wrapped_abs_deg(canonical_torso(est), true)
    return np.sqrt(np.mean(d**2, axis=0))


def mean_rms_deg(est, true):
    """The contract's ``mean_rms_deg``: mean over the 42 angles of the per-angle RMS.

    Parameters
    ----------
    est, true : array_like, shape ``(F, 42)``, radians; ``est`` is canonicalised first.

    Returns
    -------
    float, degrees.
    """
    return float(np.mean(per_angle_rms_deg(est, true)))


def per_joint_rms_deg(est, true):
    """The contract's ``per_joint_rms_deg``: ``{angle name: RMS degrees}`` for the 42 names.

    Parameters
    ----------
    est, true : array_like, shape ``(F, 42)``, radians.
    """
    return {n: float(v) for n, v in zip(ANGLE_NAMES, per_angle_rms_deg(est, true))}


def heading_rms_deg(est, true):
    """The contract's ``heading_rms_deg``: the per-angle RMS of ``torso_y``, degrees."""
    return float(per_angle_rms_deg(est, true)[HEADING_INDEX])


def geodesic_deg(R1, R2):
    """Angle of R1^T R2 in degrees, shapes ``(..., 3, 3)`` -> ``(...)``.

    Uses ||R1 - R2||_F = 2 sqrt(2) sin(theta / 2), accurate for small angles, where the
    arccos of the trace loses half the digits.
    """
    f = np.linalg.norm(np.asarray(R1) - np.asarray(R2), axis=(-2, -1))
    return np.degrees(2.0 * np.arcsin(np.clip(f / (2.0 * np.sqrt(2.0)), 0.0, 1.0)))


def torso_rotation_rms_deg(est, true):
    """The contract's ``torso_rotation_rms_deg``: RMS over frames of the geodesic angle.

    Parameters
    ----------
    est, true : array_like, shape ``(F, 42)``, radians. No canonicalisation is needed: the
        rotation is the same for either decomposition.

    Returns
    -------
    float, degrees.
    """
    est, true = _check_angles(est, true)
    Re = torso_matrix(est[:, TORSO_X], est[:, TORSO_Y], est[:, TORSO_Z])
    Rt = torso_matrix(true[:, TORSO_X], true[:, TORSO_Y], true[:, TORSO_Z])
    return float(np.sqrt(np.mean(geodesic_deg(Re, Rt) ** 2)))


def mpjpe_mm(est, true):
    """The contract's ``mpjpe_mm``: mean over frames and joints of the position error.

    Parameters
    ----------
    est, true : array_like, shape ``(F, 14, 3)``, metres (world frame).

    Returns
    -------
    float, millimetres.
    """
    est = np.asarray(est, dtype=float)
    true = np.asarray(true, dtype=float)
    if est.shape != true.shape or est.shape[-1] != 3:
        raise ValueError("expected est and true of shape (F, J, 3), "
                         f"got {est.shape} and {true.shape}")
    return float(np.mean(np.linalg.norm(est - true, axis=-1)) * 1000.0)


def angle_metrics(est, true):
    """All the angle metrics of ``voxpose evaluate`` in one dict.

    Parameters
    ----------
    est, true : array_like, shape ``(F, 42)``, radians.

    Returns
    -------
    dict with ``frames``, ``mean_rms_deg``, ``per_joint_rms_deg`` (42 names),
    ``heading_rms_deg`` and ``torso_rotation_rms_deg``.
    """
    est, true = _check_angles(est, true)
    per = per_angle_rms_deg(est, true)
    return {
        "frames": int(est.shape[0]),
        "mean_rms_deg": float(np.mean(per)),
        "per_joint_rms_deg": {n: float(v) for n, v in zip(ANGLE_NAMES, per)},
        "heading_rms_deg": float(per[HEADING_INDEX]),
        "torso_rotation_rms_deg": torso_rotation_rms_deg(est, true),
    }
