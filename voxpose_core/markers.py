"""Pure geometry behind the visualization markers (the ``markers`` node): skeleton bones as
line segments, voxel grids as the centres of their surface voxels."""

from __future__ import annotations

import numpy as np

from .grid import VoxelGrid
from .names import JOINT_NAMES
from .surface import surface_mask

# The skeleton's bones between the contract's 14 joints (names.JOINT_NAMES), as index pairs.
BONE_NAMES = (
    ("torso", "neck"),
    ("neck", "left_shoulder"), ("left_shoulder", "left_elbow"), ("left_elbow", "left_wrist"),
    ("neck", "right_shoulder"), ("right_shoulder", "right_elbow"),
    ("right_elbow", "right_wrist"),
    ("torso", "left_hip"), ("left_hip", "left_knee"), ("left_knee", "left_ankle"),
    ("torso", "right_hip"), ("right_hip", "right_knee"), ("right_knee", "right_ankle"),
)
BONES = np.array([(JOINT_NAMES.index(a), JOINT_NAMES.index(b)) for a, b in BONE_NAMES])


def bone_segments(joints) -> np.ndarray:
    """Line-list vertices of the skeleton.

    Parameters
    ----------
    joints : array_like (14, 3)
        The contract's joint positions, ``names.JOINT_NAMES`` order.

    Returns
    -------
    ndarray (2 * len(BONES), 3)
        Consecutive pairs are the two ends of one bone.
    """
    j = np.asarray(joints, dtype=np.float64).reshape(-1, 3)
    if len(j) != len(JOINT_NAMES):
        raise ValueError(f"expected {len(JOINT_NAMES)} joints, got {len(j)}")
    return j[BONES.reshape(-1)]


def surface_points(grid: VoxelGrid, max_points: int = 20000, surface_only: bool = True
                   ) -> np.ndarray:
    """World centres of a grid's surface voxels (occupied with an empty 6-neighbour).

    A person carved at h/60 has ~2000 surface voxels of ~4000; beyond ``max_points`` every
    k-th one is kept so that a viewer is never flooded.

    Returns
    -------
    ndarray (N, 3), N <= max_points
    """
    mask = surface_mask(grid.occupancy) if surface_only else grid.occupancy
    idx = np.argwhere(mask)
    if max_points > 0 and len(idx) > max_points:
        idx = idx[:: int(np.ceil(len(idx) / max_points))]
    return grid.index_to_world(idx)
