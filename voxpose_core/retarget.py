"""Retarget any supported skeleton family onto the canonical CMU MotionBuilder skeleton.

For every canonical joint c mapped to a source joint s (``SkeletonFamily.retarget_map``) we want
the canonical bone (c -> its bone end) to point where the source bone (s -> its end) points. In
the rest pose every BVH joint frame is parallel to the BVH axes, and all CMU families stand
upright facing +z, so one constant rotation per joint relates the two frames:

    A_c = smallest rotation taking the canonical rest bone direction d_c to the source's d_s,
    G_c(t) = G_s(t) A_c                                    (global orientations)

which gives G_c d_c = G_s d_s exactly: the bone directions are reproduced, and the twist about
the bone is the source's, carried by the smallest rest-pose change. Joints mapped without a bone
end (the root, the Daz head) take the source orientation (A = I). Unmapped canonical joints (the
clavicle and hip connectors, which never move in cmu_mb files, and joints with no counterpart)
keep an identity local rotation. Local rotations L_c = G_parent^T G_c are then decomposed in the
canonical channel order (Z Y X). All of it is vectorized over frames; loops run over joints.

The root is placed so that the midpoint of the two hip joints follows the source's, with the
source's lengths scaled by the ratio of straight leg lengths (so strides match the new legs).
"""

from __future__ import annotations

from functools import lru_cache
from typing import Dict, Tuple

import numpy as np

from .bvh import Motion, Skeleton, read_bvh
from .kinematics import (forward_kinematics, matrix_to_euler, rest_positions, rotation_between,
                         with_end_sites)
from .skeletons import CMU_MB, SkeletonFamily, detect_family, leg_length, rest_index

# The vendored cmu_mb file whose hierarchy is the canonical template for non-cmu_mb sources.
TEMPLATE_TRIAL = "07_01"


@lru_cache(maxsize=1)
def _template_cached() -> Skeleton:
    from .motion import mocap_path

    return read_bvh(mocap_path(TEMPLATE_TRIAL)).skeleton


def canonical_template() -> Skeleton:
    """The canonical skeleton for retargeted motions (the hierarchy of vendored cmu_mb 07_01).

    Returns a copy: callers may scale or edit it.
    """
    return _template_cached().copy()


def rest_alignment(canonical: Skeleton, source: Skeleton,
                   family: SkeletonFamily) -> Dict[str, Tuple[int, np.ndarray]]:
    """Per canonical joint: (source joint index, constant rotation A_c (3, 3)).

    Only the canonical joints in ``family.retarget_map`` appear.
    """
    from .skeletons import CANONICAL_BONE_END

    pc = rest_positions(canonical, end_sites=True)
    ps = rest_positions(source, end_sites=True)
    ic, is_ = rest_index(canonical), rest_index(source)
    out = {}
    for c, (s, s_end) in family.retarget_map.items():
        if c not in ic:
            continue
        if s_end is None:
            A = np.eye(3)
        else:
            c_end = CANONICAL_BONE_END[c]
            A = rotation_between(pc[ic[c_end]] - pc[ic[c]], ps[is_[s_end]] - ps[is_[s]])
        out[c] = (source.index(s), A)
    return out


def retarget_rotations(source_rot: np.ndarray, canonical: Skeleton,
                       alignment: Dict[str, Tuple[int, np.ndarray]]) -> np.ndarray:
    """Canonical local rotations from source global rotations.

    Parameters
    ----------
    source_rot : ndarray of shape (F, Js, 3, 3)
        Global rotations of the source joints.
    canonical : Skeleton
    alignment : dict
        From :func:`rest_alignment`.

    Returns
    -------
    ndarray of shape (F, Jc, 3, 3)
        Local rotations of the canonical joints.
    """
    F = source_rot.shape[0]
    Jc = canonical.n_joints
    G = np.empty((F, Jc, 3, 3))
    L = np.empty((F, Jc, 3, 3))
    for c in range(Jc):
        p = canonical.parents[c]
        name = canonical.names[c]
        if name in alignment:
            s, A = alignment[name]
            G[:, c] = source_rot[:, s] @ A
        else:
            G[:, c] = G[:, p] if p >= 0 else np.eye(3)
        L[:, c] = G[:, c] if p < 0 else np.swapaxes(G[:, p], -1, -2) @ G[:, c]
    return L


def rotations_to_frames(canonical: Skeleton, local_R: np.ndarray,
                        root_translation: np.ndarray) -> np.ndarray:
    """Channel rows (F, C) of a skeleton from local rotations and the root's translation.

    Parameters
    ----------
    canonical : Skeleton
    local_R : ndarray of shape (F, J, 3, 3)
    root_translation : ndarray of shape (F, 3)
        The root's position (OFFSET + position channels), file units.
    """
    F = local_R.shape[0]
    frames = np.zeros((F, canonical.n_channels))
    for j in range(canonical.n_joints):
        cols, order = canonical.rotation_columns(j)
        if len(cols):
            frames[:, cols] = np.degrees(matrix_to_euler(local_R[:, j], order))
        pcols, axes = canonical.position_columns(j)
        for c, ax in zip(pcols, axes):
            k = "XYZ".index(ax)
            base = root_translation[:, k] if j == 0 else 0.0
            frames[:, c] = base - canonical.offsets[j, k]
    return frames


def retarget(motion: Motion, family: SkeletonFamily = None,
             canonical: Skeleton = None) -> Motion:
    """Retarget a motion onto the canonical CMU MotionBuilder skeleton.

    Parameters
    ----------
    motion : Motion
        Any supported family.
    family : SkeletonFamily, optional
        Detected from the joint names when omitted.
    canonical : Skeleton, optional
        Target hierarchy for non-cmu_mb sources (default :func:`canonical_template`).

    Returns
    -------
    Motion
        For a cmu_mb source: the motion itself, channels untouched (the identity). Otherwise a
        motion on the canonical skeleton in its units, channels Z Y X, at the source frame rate.
    """
    family = family or detect_family(motion.skeleton)
    if family.name == CMU_MB.name:
        return Motion(motion.skeleton, motion.frames.copy(), motion.frame_time)
    canonical = canonical if canonical is not None else canonical_template()
    src = motion.skeleton
    src_pos, src_rot = forward_kinematics(motion)
    align = rest_alignment(canonical, src, family)
    L = retarget_rotations(src_rot, canonical, align)

    # Root: hip-joint midpoint follows the source's, scaled by the leg-length ratio.
    scale = leg_length(canonical, CMU_MB) / leg_length(src, family)
    lh, rh = src.index(family.leg[0]), src.index(_right(family.leg[0], family))
    mid_src = 0.5 * (src_pos[:, lh] + src_pos[:, rh])
    pc = rest_positions(canonical, end_sites=False)
    mid_c = 0.5 * (pc[canonical.index("LeftUpLeg")] + pc[canonical.index("RightUpLeg")]) - pc[0]
    root = scale * mid_src - np.einsum("fab,b->fa", L[:, 0], mid_c)
    frames = rotations_to_frames(canonical, L, root)
    return Motion(canonical, frames, motion.frame_time)


def _right(left_joint: str, family: SkeletonFamily) -> str:
    for j, v in family.joint_map.items():
        if v == left_joint:
            return family.joint_map[j.replace("left", "right")]
    raise KeyError(left_joint)


def bone_direction_errors(source: Motion, family: SkeletonFamily, target: Motion,
                          target_family: SkeletonFamily = CMU_MB) -> Dict[str, np.ndarray]:
    """Angle (degrees, per frame) between corresponding bones of two motions.

    For each contract joint with a child bone in both families' ``bones``: the angle between the
    bone directions; for the torso: the geodesic angle between the root orientations.

    Returns
    -------
    dict of contract joint -> ndarray of shape (F,)
    """
    def dirs(m: Motion, fam: SkeletonFamily):
        pos, rot = forward_kinematics(m, end_sites=True)
        names, _, _ = with_end_sites(m.skeleton)
        idx = {n: i for i, n in enumerate(names)}
        return pos, rot, idx, fam

    a, b = dirs(source, family), dirs(target, target_family)
    out = {}
    for j in family.bones:
        (ja, ea), (jb, eb) = a[3].bones[j], b[3].bones[j]
        if ea is None or eb is None:
            Ra, Rb = a[1][:, a[2][ja]], b[1][:, b[2][jb]]
            cos = (np.trace(np.swapaxes(Ra, -1, -2) @ Rb, axis1=-2, axis2=-1) - 1) / 2
        else:
            da = a[0][:, a[2][ea]] - a[0][:, a[2][ja]]
            db = b[0][:, b[2][eb]] - b[0][:, b[2][jb]]
            cos = np.sum(da * db, -1) / (np.linalg.norm(da, axis=-1) * np.linalg.norm(db, axis=-1))
        out[j] = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    return out
