"""Quick-look pictures: voxels with skeletons overlaid, as a PNG strip (matplotlib, headless)."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .names import JOINT_NAMES

_J = {n: i for i, n in enumerate(JOINT_NAMES)}
# Bones between the contract's 14 joints, for drawing.
SKELETON_EDGES = tuple((_J[a], _J[b]) for a, b in (
    ("torso", "neck"),
    ("neck", "left_shoulder"), ("left_shoulder", "left_elbow"), ("left_elbow", "left_wrist"),
    ("neck", "right_shoulder"), ("right_shoulder", "right_elbow"), ("right_elbow", "right_wrist"),
    ("torso", "left_hip"), ("left_hip", "left_knee"), ("left_knee", "left_ankle"),
    ("torso", "right_hip"), ("right_hip", "right_knee"), ("right_knee", "right_ankle"),
))


def _draw_skeleton(ax, joints, color, label):
    for k, (a, b) in enumerate(SKELETON_EDGES):
        ax.plot(*np.stack([joints[a], joints[b]]).T, color=color, lw=2.2,
                label=label if k == 0 else None)
    ax.scatter(*joints.T, color=color, s=10, depthshade=False)


def save_strip(path, grids: Sequence, skeletons: Sequence[dict] = (), titles=None,
               max_points=6000, seed=0):
    """Write a PNG of several frames side by side.

    Parameters
    ----------
    path : str
        Output PNG.
    grids : sequence of VoxelGrid
        One per panel (None for a panel without voxels).
    skeletons : sequence of dict
        Per panel, ``{label: (joints (14, 3), colour)}`` drawn over the voxels.
    titles : sequence of str, optional
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(grids)
    rng = np.random.default_rng(seed)
    fig = plt.figure(figsize=(3.2 * n, 4.2), dpi=100)
    for i, grid in enumerate(grids):
        ax = fig.add_subplot(1, n, i + 1, projection="3d")
        pts = grid.occupied_points() if grid is not None else np.zeros((0, 3))
        if len(pts) > max_points:
            pts = pts[rng.choice(len(pts), max_points, replace=False)]
        if len(pts):
            ax.scatter(*pts.T, s=1.5, color="steelblue", alpha=0.25, depthshade=False)
        allpts = [pts]
        for label, (joints, colour) in (skeletons[i] if i < len(skeletons) else {}).items():
            joints = np.asarray(joints)
            _draw_skeleton(ax, joints, colour, label)
            allpts.append(joints)
        allpts = np.concatenate([p for p in allpts if len(p)]) if any(len(p) for p in allpts) \
            else np.zeros((1, 3))
        c = (allpts.min(0) + allpts.max(0)) / 2
        r = max(float(np.max(allpts.max(0) - allpts.min(0))) / 2, 0.5)
        ax.set_xlim(c[0] - r, c[0] + r)
        ax.set_ylim(c[1] - r, c[1] + r)
        ax.set_zlim(c[2] - r, c[2] + r)
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(elev=12, azim=-60)
        ax.set_xticks([]); ax.set_yticks([]); ax.set_zticks([])
        if titles:
            ax.set_title(titles[i], fontsize=9)
        if i == 0 and skeletons and skeletons[0]:
            ax.legend(loc="upper left", fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
