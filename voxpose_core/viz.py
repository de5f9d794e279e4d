"""Quick-look pictures: voxels with skeletons overlaid, as a PNG strip or an animated GIF
(matplotlib, headless; Pillow writes the GIF)."""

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


def _draw_panel(ax, grid, skeleton: dict, title, rng, max_points, limits=None):
    """One 3-D panel: the voxels (blue), the skeletons over them, fixed or fitted limits."""
    pts = grid.occupied_points() if grid is not None else np.zeros((0, 3))
    if len(pts) > max_points:
        pts = pts[rng.choice(len(pts), max_points, replace=False)]
    if len(pts):
        ax.scatter(*pts.T, s=1.5, color="steelblue", alpha=0.25, depthshade=False)
    allpts = [pts]
    for label, (joints, colour) in (skeleton or {}).items():
        joints = np.asarray(joints)
        _draw_skeleton(ax, joints, colour, label)
        allpts.append(joints)
    c, r = limits if limits is not None else _fit_limits(allpts)
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(c[2] - r, c[2] + r)
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=12, azim=-60)
    ax.set_xticks([]); ax.set_yticks([]); ax.set_zticks([])
    if title:
        ax.set_title(title, fontsize=9)


def _fit_limits(point_sets):
    """Centre and half-width of a cube around every point (at least 0.5 m)."""
    pts = [np.asarray(p).reshape(-1, 3) for p in point_sets if len(p)]
    allpts = np.concatenate(pts) if pts else np.zeros((1, 3))
    c = (allpts.min(0) + allpts.max(0)) / 2
    return c, max(float(np.max(allpts.max(0) - allpts.min(0))) / 2, 0.5)


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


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
    plt = _pyplot()
    n = len(grids)
    rng = np.random.default_rng(seed)
    fig = plt.figure(figsize=(3.2 * n, 4.2), dpi=100)
    for i, grid in enumerate(grids):
        ax = fig.add_subplot(1, n, i + 1, projection="3d")
        _draw_panel(ax, grid, skeletons[i] if i < len(skeletons) else {},
                    titles[i] if titles else None, rng, max_points)
        if i == 0 and skeletons and skeletons[0]:
            ax.legend(loc="upper left", fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def save_gif(path, grids: Sequence, skeletons: Sequence[dict] = (), titles=None, fps=10.0,
             max_points=4000, seed=0, size=(4.0, 4.6), dpi=80):
    """Write an animated GIF, one frame per grid, over fixed axes (the motion shows).

    Parameters as :func:`save_strip`; ``fps``: frames per second of the animation. Returns
    ``path``.
    """
    from PIL import Image

    plt = _pyplot()
    if not len(grids):
        raise ValueError("save_gif: no frames")
    rng = np.random.default_rng(seed)
    every = [g.occupied_points() for g in grids if g is not None and g.count]
    every += [np.asarray(j) for sk in skeletons for j, _ in sk.values()]
    limits = _fit_limits(every)
    fig = plt.figure(figsize=size, dpi=dpi)
    images = []
    for i, grid in enumerate(grids):
        fig.clf()
        ax = fig.add_subplot(1, 1, 1, projection="3d")
        sk = skeletons[i] if i < len(skeletons) else {}
        _draw_panel(ax, grid, sk, titles[i] if titles else None, rng, max_points, limits)
        if sk:
            ax.legend(loc="upper left", fontsize=7)
        fig.canvas.draw()
        rgba = np.asarray(fig.canvas.buffer_rgba())
        images.append(Image.fromarray(rgba[..., :3].copy()).quantize(colors=64))
    plt.close(fig)
    images[0].save(path, format="GIF", save_all=True, append_images=images[1:],
                   duration=max(20, int(round(1000.0 / fps))), loop=0, disposal=2)
    return path


def render_bag(bag, model=None, out="quicklook.png", n_panels=5, frames=None, max_frames=90):
    """Quick look: frames of a bag, carved (l = h/60) and estimated with a model, the voxels
    with the estimated (red) and, when the bag has it, the true (green) skeleton overlaid.

    ``out`` ending in ``.gif``: an animation of the frames (every k-th, at most ``max_frames``,
    played at the bag's rate over k); otherwise a PNG strip of ``n_panels`` evenly spaced
    frames. ``frames``: (first, stop) frame range. Titles carry the frame's MPJPE."""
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
        done.append((i, grid, fr.gt_joints, fr.stamp_ns))
    done = [d for d in done if d[1].count]
    if not done:
        raise ValueError(f"{bag}: no frame could be carved")
    gif = str(out).lower().endswith(".gif")
    if gif:
        step = max(1, -(-len(done) // int(max_frames)))
        picks = np.arange(0, len(done), step)
    else:
        picks = np.unique(np.linspace(0, len(done) - 1, n_panels).round().astype(int))
    grids, skel, titles = [], [], []
    for p in picks:
        i, grid, gt, _ = done[p]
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
    if not gif:
        return save_strip(str(out), grids, skel, titles=titles)
    stamps = np.array([d[3] for d in done], dtype=np.float64)
    dt = np.median(np.diff(stamps)) / 1e9 if len(stamps) > 1 else 1 / 30
    fps = 1.0 / (max(dt, 1e-3) * (picks[1] - picks[0] if len(picks) > 1 else 1))
    return save_gif(str(out), grids, skel, titles=titles, fps=min(fps, 50.0))


def main(argv=None) -> int:
    """``python -m voxpose_core.viz --bag B.mcap [--model M.npz] --out F.png|F.gif``."""
    import argparse
    import sys

    p = argparse.ArgumentParser(prog="python -m voxpose_core.viz",
                                description="voxels with estimated and true skeletons, as a "
                                "PNG strip or (--out F.gif) an animated GIF")
    p.add_argument("--bag", required=True)
    p.add_argument("--model", default=None, help="default: the bundled model")
    p.add_argument("--out", required=True, help="F.png: a strip; F.gif: an animation")
    p.add_argument("--panels", type=int, default=5, help="panels of the PNG strip")
    p.add_argument("--max-frames", type=int, default=90, help="frames of the GIF at most "
                   "(every k-th frame of the range)")
    p.add_argument("--frames", default=None, help="A:B, a frame range")
    a = p.parse_args(argv)
    fr = None
    if a.frames:
        lo, _, hi = a.frames.partition(":")
        fr = (int(lo or 0), int(hi) if hi else None)
    from .errors import VoxposeError

    try:
        out = render_bag(a.bag, a.model, a.out, n_panels=a.panels, frames=fr,
                         max_frames=a.max_frames)
    except (VoxposeError, ValueError, OSError) as exc:
        print(f"viz: {exc}", file=sys.stderr)
        return 2
    print(f"viz: wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
