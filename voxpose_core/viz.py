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


def render_bag(bag, model=None, out="quicklook.png", n_panels=5, frames=None):
    """Quick look: ``n_panels`` evenly spaced frames of a bag, carved (l = h/60) and estimated
    with a model, the voxels with the estimated (red) and, when the bag has it, the true
    (green) skeleton overlaid, as one PNG strip. ``frames``: (first, stop) frame range."""
    from .bag import BagReader
    from .carve import AdaptiveCarver
    from .pipeline import PoseEstimator
    from .rig import capture_volume

    est = PoseEstimator.load(model)
    reader = BagReader(str(bag), require_rig=False)
    rig = reader.rig()
    carver = AdaptiveCarver(list(rig), capture_volume(rig), divisions=est.config.divisions)
    first, stop = frames if frames else (0, None)
    done = []
    for i, fr in enumerate(reader.frames()):
        if stop is not None and i >= stop:
            break
        if i < first or any(c.name not in fr.silhouettes for c in rig):
            continue
        grid = carver.carve([fr.silhouettes[c.name] for c in rig])  # every frame: it tracks
        done.append((i, grid, fr.gt_joints))
    done = [d for d in done if d[1].count]
    if not done:
        raise ValueError(f"{bag}: no frame could be carved")
    picks = np.unique(np.linspace(0, len(done) - 1, n_panels).round().astype(int))
    grids, skel, titles = [], [], []
    for p in picks:
        i, grid, gt = done[p]
        _, joints = est.predict(grid)
        panel = {"estimate": (joints, "crimson")}
        if gt is not None:
            panel["truth"] = (gt, "forestgreen")
            err = 1e3 * float(np.mean(np.linalg.norm(joints - gt, axis=-1)))
            titles.append(f"frame {i}: {err:.0f} mm")
        else:
            titles.append(f"frame {i}")
        grids.append(grid)
        skel.append(panel)
    return save_strip(str(out), grids, skel, titles=titles)


def main(argv=None) -> int:
    """``python -m voxpose_core.viz --bag B.mcap [--model M.npz] --out F.png``."""
    import argparse
    import sys

    p = argparse.ArgumentParser(prog="python -m voxpose_core.viz",
                                description="voxels with estimated and true skeletons, as PNG")
    p.add_argument("--bag", required=True)
    p.add_argument("--model", default=None, help="default: the bundled model")
    p.add_argument("--out", required=True)
    p.add_argument("--panels", type=int, default=5)
    p.add_argument("--frames", default=None, help="A:B, a frame range")
    a = p.parse_args(argv)
    fr = None
    if a.frames:
        lo, _, hi = a.frames.partition(":")
        fr = (int(lo or 0), int(hi) if hi else None)
    from .errors import VoxposeError

    try:
        out = render_bag(a.bag, a.model, a.out, n_panels=a.panels, frames=fr)
    except (VoxposeError, ValueError, OSError) as exc:
        print(f"viz: {exc}", file=sys.stderr)
        return 2
    print(f"viz: wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
