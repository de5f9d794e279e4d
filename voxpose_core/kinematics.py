"""Rotations from Euler triples in any order, forward kinematics, quaternions and slerp.

Conventions (BVH): a joint whose channels are ``Zrotation Xrotation Yrotation`` has the local
rotation R = Rz(z) Rx(x) Ry(y) (column vectors, the first channel outermost); BVH stores degrees,
every function here takes radians. An *order* is a string of the three axes in channel order,
e.g. ``"ZXY"``. Everything is vectorized over leading (frame) axes.
"""

from __future__ import annotations

from typing import Tuple

import numpy as np

from .bvh import Motion, Skeleton

_AXIS = {"X": 0, "Y": 1, "Z": 2}


def _check_order(order: str) -> Tuple[int, int, int]:
    order = order.upper()
    if len(order) != 3 or sorted(order) != ["X", "Y", "Z"]:
        raise ValueError(f"rotation order must be a permutation of XYZ, got {order!r}")
    return tuple(_AXIS[a] for a in order)


def axis_rotation(axis: str, angle) -> np.ndarray:
    """Rotation about a coordinate axis.

    Parameters
    ----------
    axis : {'X', 'Y', 'Z'}
    angle : array-like of shape (...)
        Radians.

    Returns
    -------
    ndarray of shape (..., 3, 3)
    """
    a = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    i = _AXIS[axis.upper()]
    j, k = (i + 1) % 3, (i + 2) % 3
    R[..., i, i] = 1.0
    R[..., j, j] = c
    R[..., k, k] = c
    R[..., j, k] = -s
    R[..., k, j] = s
    return R


def euler_to_matrix(angles, order: str) -> np.ndarray:
    """Compose R = R_order[0](a0) R_order[1](a1) R_order[2](a2).

    Parameters
    ----------
    angles : array-like of shape (..., 3)
        Radians, in the order of ``order``.
    order : str
        E.g. ``"ZYX"`` for the CMU MotionBuilder channels ``Zrotation Yrotation Xrotation``.

    Returns
    -------
    ndarray of shape (..., 3, 3)
    """
    _check_order(order)
    a = np.asarray(angles, dtype=np.float64)
    R = axis_rotation(order[0], a[..., 0])
    R = R @ axis_rotation(order[1], a[..., 1])
    return R @ axis_rotation(order[2], a[..., 2])


def matrix_to_euler(R, order: str, eps: float = 1e-9) -> np.ndarray:
    """Decompose R = R_i(a) R_j(b) R_k(c) for an order ``ijk`` (inverse of euler_to_matrix).

    The middle angle b is in [-pi/2, pi/2], the outer angles a and c in [-pi, pi]. At gimbal
    lock (|cos b| < eps) c is set to 0 and a absorbs the rotation.

    Parameters
    ----------
    R : array-like of shape (..., 3, 3)
    order : str

    Returns
    -------
    ndarray of shape (..., 3)
        Radians, in the order of ``order``.
    """
    i, j, k = _check_order(order)
    R = np.asarray(R, dtype=np.float64)
    # e = +1 for a cyclic order (XYZ, YZX, ZXY), -1 otherwise: it fixes the signs below.
    e = 1.0 if (j - i) % 3 == 1 else -1.0
    sb = np.clip(e * R[..., i, k], -1.0, 1.0)
    b = np.arcsin(sb)
    a = np.arctan2(-e * R[..., j, k], R[..., k, k])
    c = np.arctan2(-e * R[..., i, j], R[..., i, i])
    lock = np.sqrt(R[..., j, k] ** 2 + R[..., k, k] ** 2) < eps
    if np.any(lock):
        # With c = 0, R = R_i(a) R_j(b): its j-th column is R_i(a) e_j.
        a_lock = np.arctan2(e * R[..., k, j], R[..., j, j])
        a = np.where(lock, a_lock, a)
        c = np.where(lock, 0.0, c)
    return np.stack([a, b, c], axis=-1)


def heading_pitch_roll(R) -> np.ndarray:
    """The contract's torso angles: R = Ry(y) Rx(x) Rz(z) in BVH axes.

    Parameters
    ----------
    R : array-like of shape (..., 3, 3)

    Returns
    -------
    ndarray of shape (..., 3)
        ``(x, y, z)`` = (pitch in [-pi/2, pi/2], heading in (-pi, pi], roll in (-pi, pi]),
        i.e. in the contract's x, y, z order (not the composition order).
    """
    yxz = matrix_to_euler(R, "YXZ")
    out = np.stack([yxz[..., 1], yxz[..., 0], yxz[..., 2]], axis=-1)
    # atan2 returns [-pi, pi]; the contract's half-open interval excludes -pi.
    out[..., 1:] = np.where(out[..., 1:] <= -np.pi, out[..., 1:] + 2 * np.pi, out[..., 1:])
    return out


def heading_pitch_roll_to_matrix(xyz) -> np.ndarray:
    """Inverse of :func:`heading_pitch_roll`: (..., 3) contract (x, y, z) -> (..., 3, 3)."""
    xyz = np.asarray(xyz, dtype=np.float64)
    return euler_to_matrix(np.stack([xyz[..., 1], xyz[..., 0], xyz[..., 2]], axis=-1), "YXZ")


def rotation_angle(R) -> np.ndarray:
    """Geodesic angle (radians) of rotation matrices, shape (...,)."""
    R = np.asarray(R, dtype=np.float64)
    tr = np.trace(R, axis1=-2, axis2=-1)
    return np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))


def rotation_between(u, v) -> np.ndarray:
    """The smallest rotation taking direction u to direction v.

    Parameters
    ----------
    u, v : array-like of shape (..., 3)
        Non-zero vectors (normalised here).

    Returns
    -------
    ndarray of shape (..., 3, 3)
        R with R @ u/|u| = v/|v|; for opposite vectors, a half turn about an axis normal to u.
    """
    u = np.asarray(u, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    u = u / np.linalg.norm(u, axis=-1, keepdims=True)
    v = v / np.linalg.norm(v, axis=-1, keepdims=True)
    axis = np.cross(u, v)
    s = np.linalg.norm(axis, axis=-1)
    c = np.sum(u * v, axis=-1)
    # Opposite vectors: any normal axis; pick the one from the least-aligned coordinate axis.
    alt = np.cross(u, np.eye(3)[np.argmin(np.abs(u), axis=-1)])
    axis = np.where((s < 1e-12)[..., None], alt, axis)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    angle = np.arctan2(s, c)
    return axis_angle_to_matrix(axis * angle[..., None])


def axis_angle_to_matrix(rotvec) -> np.ndarray:
    """Rodrigues: rotation vectors (..., 3) (axis * radians) -> (..., 3, 3)."""
    r = np.asarray(rotvec, dtype=np.float64)
    theta = np.linalg.norm(r, axis=-1)
    small = theta < 1e-12
    k = r / np.where(small, 1.0, theta)[..., None]
    K = np.zeros(r.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2] = -k[..., 2], k[..., 1]
    K[..., 1, 0], K[..., 1, 2] = k[..., 2], -k[..., 0]
    K[..., 2, 0], K[..., 2, 1] = -k[..., 1], k[..., 0]
    s, c = np.sin(theta)[..., None, None], np.cos(theta)[..., None, None]
    return np.eye(3) + s * K + (1 - c) * (K @ K)


# --------------------------------------------------------------------------------------------
# quaternions (w, x, y, z) and slerp

def matrix_to_quat(R) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> unit quaternions (..., 4) as (w, x, y, z), w >= 0.

    Shepperd's method: the largest of the four candidate denominators is used per element, so
    the result is accurate for every rotation.
    """
    R = np.asarray(R, dtype=np.float64)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    tr = m00 + m11 + m22
    cand = np.stack([tr, m00, m11, m22], axis=-1)
    best = np.argmax(cand, axis=-1)
    q = np.empty(R.shape[:-2] + (4,))
    # w largest
    s = np.sqrt(np.maximum(1.0 + tr, 1e-300)) * 2
    qw = np.stack([0.25 * s, (R[..., 2, 1] - R[..., 1, 2]) / s,
                   (R[..., 0, 2] - R[..., 2, 0]) / s, (R[..., 1, 0] - R[..., 0, 1]) / s], -1)
    s = np.sqrt(np.maximum(1.0 + m00 - m11 - m22, 1e-300)) * 2
    qx = np.stack([(R[..., 2, 1] - R[..., 1, 2]) / s, 0.25 * s,
                   (R[..., 0, 1] + R[..., 1, 0]) / s, (R[..., 0, 2] + R[..., 2, 0]) / s], -1)
    s = np.sqrt(np.maximum(1.0 + m11 - m00 - m22, 1e-300)) * 2
    qy = np.stack([(R[..., 0, 2] - R[..., 2, 0]) / s, (R[..., 0, 1] + R[..., 1, 0]) / s,
                   0.25 * s, (R[..., 1, 2] + R[..., 2, 1]) / s], -1)
    s = np.sqrt(np.maximum(1.0 + m22 - m00 - m11, 1e-300)) * 2
    qz = np.stack([(R[..., 1, 0] - R[..., 0, 1]) / s, (R[..., 0, 2] + R[..., 2, 0]) / s,
                   (R[..., 1, 2] + R[..., 2, 1]) / s, 0.25 * s], -1)
    allq = np.stack([qw, qx, qy, qz], axis=-2)
    q = np.take_along_axis(allq, best[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def quat_to_matrix(q) -> np.ndarray:
    """Quaternions (..., 4) as (w, x, y, z) (normalised here) -> (..., 3, 3)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
    ], axis=-1)
    return R.reshape(q.shape[:-1] + (3, 3))


def slerp(q0, q1, t) -> np.ndarray:
    """Spherical linear interpolation along the shorter arc.

    Parameters
    ----------
    q0, q1 : array-like of shape (..., 4)
        Unit quaternions.
    t : array-like broadcastable to (...)
        0 gives q0, 1 gives q1.

    Returns
    -------
    ndarray of shape (..., 4)
    """
    q0 = np.asarray(q0, dtype=np.float64)
    q1 = np.asarray(q1, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)[..., None]
    d = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(d < 0, -q1, q1)  # q and -q are the same rotation: take the short way
    d = np.abs(d)
    theta = np.arccos(np.clip(d, -1.0, 1.0))
    sin_t = np.sin(theta)
    near = sin_t < 1e-9
    w0 = np.where(near, 1.0 - t, np.sin((1.0 - t) * theta) / np.where(near, 1.0, sin_t))
    w1 = np.where(near, t, np.sin(t * theta) / np.where(near, 1.0, sin_t))
    q = w0 * q0 + w1 * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


# --------------------------------------------------------------------------------------------
# forward kinematics

def local_rotations(motion: Motion) -> np.ndarray:
    """Each joint's local rotation from its rotation channels (identity if it has none).

    Returns
    -------
    ndarray of shape (F, J, 3, 3)
    """
    sk = motion.skeleton
    F = motion.n_frames
    R = np.broadcast_to(np.eye(3), (F, sk.n_joints, 3, 3)).copy()
    for j in range(sk.n_joints):
        cols, order = sk.rotation_columns(j)
        if len(cols):
            R[:, j] = euler_to_matrix(np.radians(motion.frames[:, cols]), order)
    return R


def local_translations(motion: Motion) -> np.ndarray:
    """Each joint's translation in its parent's frame: OFFSET plus its position channels.

    Position channels are *added* to the OFFSET (the CMU roots have zero offsets, so this equals
    the common "channels replace offset" reading for them).

    Returns
    -------
    ndarray of shape (F, J, 3)
    """
    sk = motion.skeleton
    t = np.broadcast_to(sk.offsets, (motion.n_frames, sk.n_joints, 3)).copy()
    for j in range(sk.n_joints):
        cols, axes = sk.position_columns(j)
        for c, ax in zip(cols, axes):
            t[:, j, _AXIS[ax]] += motion.frames[:, c]
    return t


def with_end_sites(skeleton: Skeleton) -> Tuple[list, np.ndarray, np.ndarray]:
    """Joint names, parents and offsets with each End Site appended as a joint ``<parent>_End``.

    Returns
    -------
    names : list of str, length J + E
    parents : ndarray of shape (J + E,)
    offsets : ndarray of shape (J + E, 3)
    """
    names = list(skeleton.names)
    parents = list(skeleton.parents)
    offsets = list(skeleton.offsets)
    for j in sorted(skeleton.end_sites):
        names.append(f"{skeleton.names[j]}_End")
        parents.append(j)
        offsets.append(skeleton.end_sites[j])
    return names, np.array(parents, dtype=int), np.array(offsets, dtype=np.float64)


def forward_kinematics_local(parents: np.ndarray, local_R: np.ndarray,
                             local_t: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Chain local transforms down a hierarchy.

    Parameters
    ----------
    parents : ndarray of shape (J,)
        Parent indices, parents before children, -1 for the root.
    local_R : ndarray of shape (F, J, 3, 3)
    local_t : ndarray of shape (F, J, 3)
        Translation of each joint in its parent's frame (for the root: in the BVH world).

    Returns
    -------
    positions : ndarray of shape (F, J, 3)
    rotations : ndarray of shape (F, J, 3, 3)
        Global (BVH world) position and orientation of every joint.
    """
    F, J = local_t.shape[:2]
    pos = np.empty((F, J, 3))
    rot = np.empty((F, J, 3, 3))
    for j in range(J):  # loop over joints, vectorized over frames
        p = parents[j]
        if p < 0:
            rot[:, j] = local_R[:, j]
            pos[:, j] = local_t[:, j]
        else:
            rot[:, j] = rot[:, p] @ local_R[:, j]
            pos[:, j] = pos[:, p] + np.einsum("fab,fb->fa", rot[:, p], local_t[:, j])
    return pos, rot


def forward_kinematics(motion: Motion, end_sites: bool = False):
    """Global joint positions and rotations of a BVH motion.

    Parameters
    ----------
    motion : Motion
    end_sites : bool
        Also return the End Sites, appended after the joints as ``<parent>_End`` (their
        rotation is their parent's).

    Returns
    -------
    positions : ndarray of shape (F, J[+E], 3)
        BVH world positions in file units.
    rotations : ndarray of shape (F, J[+E], 3, 3)
    """
    sk = motion.skeleton
    R = local_rotations(motion)
    t = local_translations(motion)
    parents = sk.parents
    if end_sites and sk.end_sites:
        _, parents, offsets = with_end_sites(sk)
        E = len(parents) - sk.n_joints
        R = np.concatenate([R, np.broadcast_to(np.eye(3), (R.shape[0], E, 3, 3))], axis=1)
        t = np.concatenate([t, np.broadcast_to(offsets[sk.n_joints:], (t.shape[0], E, 3))],
                           axis=1)
    return forward_kinematics_local(parents, R, t)


def rest_positions(skeleton: Skeleton, end_sites: bool = True) -> np.ndarray:
    """Joint positions in the rest pose (all channels zero), shape (J[+E], 3), file units."""
    if end_sites:
        _, parents, offsets = with_end_sites(skeleton)
    else:
        parents, offsets = skeleton.parents, skeleton.offsets
    pos = np.zeros_like(offsets)
    for j, p in enumerate(parents):
        pos[j] = offsets[j] + (pos[p] if p >= 0 else 0.0)
    return pos
