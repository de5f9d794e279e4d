"""`voxpose synth`: render a contract bag from motion capture.

motion capture (BVH) -> canonical skeleton at the bag's frame rate and the subject's height ->
placed in the capture volume -> body of ellipsoids -> exact silhouettes in every camera ->
MCAP with silhouettes, camera info, ground truth and the rig as the `rig.yaml` attachment.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import names
from .errors import VoxposeError

# Bags start at a fixed, plausible epoch so that stamps are reproducible run to run.
DEFAULT_START_NS = 1_700_000_000 * 1_000_000_000


@dataclass
class Placement:
    """How the subject is placed in the capture volume.

    ``offset`` (F, 3) is added to every world position of frame f.
    """

    mode: str
    offset: np.ndarray


def place_subject(positions: np.ndarray, root_index: int, target_xy, max_travel: float,
                  mode: str = "auto") -> Placement:
    """Place a motion inside the capture volume.

    Parameters
    ----------
    positions : ndarray of shape (F, J, 3)
        World positions of every joint (metres).
    root_index : int
        Index of the root joint (the hips) in axis 1.
    target_xy : array-like of shape (2,)
        Centre of the capture volume on the floor.
    max_travel : float
        Largest distance from the centre that the root may wander in ``centre`` mode.
    mode : {"auto", "centre", "treadmill"}
        ``centre`` keeps the trajectory and centres its bounding box on the target;
        ``treadmill`` removes the root's horizontal travel (the subject stays on the spot, its
        heading and limbs untouched); ``auto`` centres when the trajectory fits within
        ``max_travel`` and uses the treadmill otherwise.

    Returns
    -------
    Placement
        The floor (lowest point over the motion, robustly) is moved to z = 0.
    """
    F = positions.shape[0]
    root_xy = positions[:, root_index, :2]
    lo, hi = root_xy.min(axis=0), root_xy.max(axis=0)
    centre = (lo + hi) / 2.0
    half_extent = float(np.max(np.linalg.norm(root_xy - centre, axis=1))) if F else 0.0
    if mode == "auto":
        mode = "centre" if half_extent <= max_travel else "treadmill"
    offset = np.zeros((F, 3))
    if mode == "centre":
        offset[:, :2] = np.asarray(target_xy, dtype=float) - centre
    elif mode == "treadmill":
        offset[:, :2] = np.asarray(target_xy, dtype=float) - root_xy
    else:
        raise VoxposeError(f"unknown placement mode {mode!r} (auto, centre, treadmill)")
    # Floor: the 2nd percentile of each frame's lowest joint, so a jump leaves the floor.
    lowest = positions[:, :, 2].min(axis=1)
    offset[:, 2] = -float(np.percentile(lowest, 2.0)) if F else 0.0
    return Placement(mode, offset)


def resolve_bvh(path_or_name: str) -> Path:
    """A BVH path, or the name of a vendored trial such as ``07_01``."""
    p = Path(path_or_name)
    if p.is_file():
        return p
    from .motion import mocap_path

    try:
        return Path(mocap_path(path_or_name))
    except Exception:
        raise VoxposeError(f"{path_or_name}: no such BVH file or vendored trial")


def build_rig(rig_path=None, cameras=None, radius=None):
    """The rig of a synth run: a calibration file, or a circular rig (default 6 cameras)."""
    from .rig import circular_rig

    if rig_path:
        from .importers import load_any_rig

        return load_any_rig(rig_path)
    kw = {}
    if radius is not None:
        kw["radius"] = radius
    return circular_rig(n=cameras or 6, **kw)


def rotate_about_vertical(yaw, positions, rotations, joints, angles):
    """Turn a whole motion about the world z axis by ``yaw`` radians.

    World z is the BVH y axis, so the root's rotation R = Ry(h) Rx(p) Rz(r) becomes
    Ry(h + yaw) Rx(p) Rz(r): only the heading (``torso_y``) changes; every local angle stays.
    Used to cover all headings in training data.
    """
    from .names import HEADING_INDEX

    c, s = np.cos(yaw), np.sin(yaw)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    angles = angles.copy()
    angles[:, HEADING_INDEX] = np.angle(np.exp(1j * (angles[:, HEADING_INDEX] + yaw)))
    return positions @ Rz.T, Rz @ rotations, joints @ Rz.T, angles


def synthesize(bvh, out, rig, height=1.75, fps=30.0, frames=None, noise=None, seed=0,
               placement="auto", start_ns=DEFAULT_START_NS, progress=True, yaw_deg=0.0):
    """Render a synthetic bag. Returns a dict summary (frames, seconds, rates, placement)."""
    from .bag import BagWriter
    from .body import BodyModel
    from .motion import load_motion
    from .noise import apply_noise, parse_noise_spec
    from .render import SilhouetteRenderer
    from .outputs import atomic_output, check_output
    from .rig import rig_to_yaml_text

    t0 = time.perf_counter()
    out = check_output(out, make_parents=True)  # an unwritable output: refused before rendering
    motion = load_motion(str(bvh), fps=fps, height=height)
    if frames is not None:
        a, b = frames
        motion = motion.slice(a if a is not None else 0, b if b is not None else motion.n_frames)
    if motion.n_frames == 0:
        raise VoxposeError(f"{bvh}: no frames in the requested range")
    joint_names, positions, rotations = motion.world_transforms()
    joints14 = motion.joint_positions()
    angles = motion.angles()
    root = list(joint_names).index("Hips")
    if yaw_deg:
        positions, rotations, joints14, angles = rotate_about_vertical(
            np.radians(yaw_deg), positions, rotations, joints14, angles)

    cams = list(rig)
    centres_xy = np.mean([c.centre[:2] for c in cams], axis=0)
    radius = float(np.mean([np.linalg.norm(c.centre[:2] - centres_xy) for c in cams]))
    place = place_subject(positions, root, centres_xy, max_travel=0.25 * radius, mode=placement)
    positions = positions + place.offset[:, None, :]
    joints14 = joints14 + place.offset[:, None, :]

    body = BodyModel(height=height)
    centres, A = body.ellipsoids(joint_names, positions, rotations)
    renderer = SilhouetteRenderer(cams)
    models = parse_noise_spec(noise) if noise else []
    rng = np.random.default_rng(seed)

    t_render = 0.0
    n = motion.n_frames
    period_ns = int(round(1e9 / fps))
    bar = _progress(n, f"synth {out.name}", progress)
    # only a finished bag carries the requested name; a failed one (disk full) is removed
    with atomic_output(out) as tmp:
        with BagWriter(str(tmp), name=out) as bag:
            bag.add_rig(rig_to_yaml_text(rig))
            for f in range(n):
                stamp = start_ns + f * period_ns
                t1 = time.perf_counter()
                sils = renderer.render(centres[f], A[f])
                if models:
                    sils = apply_noise(sils, models, rng)
                t_render += time.perf_counter() - t1
                for cam, sil in zip(cams, sils):
                    bag.write_image(names.silhouette_topic(cam.name), stamp,
                                    names.optical_frame(cam.name), sil)
                    bag.write_camera_info(names.camera_info_topic(cam.name), stamp, cam)
                bag.write_joint_state(names.GT_JOINT_STATES_TOPIC, stamp, names.ANGLE_NAMES,
                                      angles[f])
                bag.write_pose_array(names.GT_JOINTS_TOPIC, stamp, joints14[f],
                                     frame_id=names.WORLD_FRAME)
                bar.update(1)
        bar.close()
    total = time.perf_counter() - t0
    return {
        "bag": str(out), "frames": n, "cameras": len(cams), "fps": fps, "height": height,
        "placement": place.mode, "seconds": total, "render_fps": n / max(t_render, 1e-9),
        "frames_per_second": n / max(total, 1e-9),
    }


class _NullBar:
    def update(self, n=1):
        pass

    def close(self):
        pass


def _progress(total, desc, enabled):
    if not enabled:
        return _NullBar()
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        return _NullBar()
    return tqdm(total=total, desc=desc, unit="frame", file=sys.stderr, leave=False,
                disable=not sys.stderr.isatty())


def run_synth(args) -> int:
    bvh = resolve_bvh(args.bvh)
    rig = build_rig(args.rig, args.cameras, args.radius)
    s = synthesize(bvh, args.out, rig, height=args.height, fps=args.fps, frames=args.frames,
                   noise=args.noise, seed=args.seed, yaw_deg=args.yaw)
    print(f"voxpose synth: wrote {s['bag']}: {s['frames']} frames x {s['cameras']} cameras at "
          f"{s['fps']:g} Hz, subject {s['height']:.2f} m, placement {s['placement']}, "
          f"{s['seconds']:.1f} s ({s['frames_per_second']:.0f} frames/s, rendering "
          f"{s['render_fps']:.0f} frames/s)")
    return 0
