"""``voxpose export --bag OUT.mcap --bvh F.bvh``: a bag's ``/joint_states`` as a BVH motion.

The motion is on the canonical CMU skeleton (B. Hahne's MotionBuilder-friendly names, the
template of :func:`voxpose_core.retarget.canonical_template`), so Blender, MotionBuilder and
other BVH readers open it as they open the CMU files:

- the 42 angles of each JointState become the channels (:func:`voxpose_core.motion.from_angles`:
  13 joints' X, Y, Z channels as the contract defines them, the torso's heading/pitch/roll
  composed back into the root's own channel order); the channels the 42 angles do not cover
  (spine, clavicles, head, hands, toes) are zero;
- the root (Hips) follows the ``torso`` position of ``/joints`` when the bag has it (world ->
  BVH axes: x_bvh = y_world, y_bvh = z_world, z_bvh = x_world), in file units of the skeleton
  scaled to the subject's height, which is measured from the ``/joints`` bone lengths; without
  ``/joints`` it stays at the origin (a 1.75 m subject);
- frame time: the median spacing of the stamps. A BVH has evenly spaced frames, so where frames
  are missing (a live estimator skips under overload) the previous pose is held for the missing
  frame times, and the count of filled frames is printed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from . import names
from .errors import VoxposeError

DEFAULT_FPS = 30.0
DEFAULT_HEIGHT = 1.75
DIGITS = 8  # decimals in the file: 1e-8 deg keeps the angles exact to ~1e-10 rad


def subject_height(joints: np.ndarray) -> float:
    """Height (m) of the template skeleton whose bones best fit joints (F, 14, 3): per frame the
    least-squares scale of the template's unit-height bone lengths, then the median."""
    from .motion import from_angles
    from .viz import SKELETON_EDGES

    unit = from_angles(np.zeros((1, len(names.ANGLE_NAMES))), height=1.0).joint_positions()[0]
    a, b = np.array(SKELETON_EDGES).T
    lt = np.linalg.norm(unit[a] - unit[b], axis=-1)
    lg = np.linalg.norm(joints[:, a] - joints[:, b], axis=-1)
    return float(np.median(lg @ lt / (lt @ lt)))


def frame_slots(stamps: np.ndarray):
    """Evenly spaced frame times for increasing stamps (ns).

    Returns
    -------
    frame_time : float
        Seconds: the median spacing (1/30 s for a single frame).
    slot : ndarray (F,) int
        The BVH frame of each stamp (rounded to the nearest frame time).
    """
    if len(stamps) < 2:
        return 1.0 / DEFAULT_FPS, np.zeros(len(stamps), dtype=int)
    dt = float(np.median(np.diff(stamps)))
    slot = np.rint((stamps - stamps[0]) / dt).astype(int)
    return dt / 1e9, slot


def export_bvh(bag, bvh) -> dict:
    """Write the ``/joint_states`` of ``bag`` as a BVH file; returns a summary dict.

    Raises
    ------
    BagError, VoxposeError
        A missing or damaged bag, one without ``/joint_states``.
    """
    from .bag import BagReader
    from .motion import from_angles, write_bvh

    reader = BagReader(str(bag), require_rig=False)
    topics = reader.topics()
    if names.JOINT_STATES_TOPIC not in topics:
        raise VoxposeError(f"{bag}: no {names.JOINT_STATES_TOPIC} topic to export")
    stamps, angles = reader.joint_states(names.JOINT_STATES_TOPIC)
    if len(stamps) == 0:
        raise VoxposeError(f"{bag}: {names.JOINT_STATES_TOPIC} has no messages")
    order = np.argsort(stamps, kind="stable")
    stamps, angles = stamps[order], angles[order]
    keep = np.concatenate([[True], np.diff(stamps) > 0])  # a repeated stamp: the first one
    stamps, angles = stamps[keep], angles[keep]

    root, height, root_source = None, DEFAULT_HEIGHT, "origin"
    if names.JOINTS_TOPIC in topics:
        js, joints = reader.joint_positions(names.JOINTS_TOPIC)
        by_stamp = {int(s): j for s, j in zip(js, joints)}
        have = np.array([int(s) in by_stamp for s in stamps])
        if have.any():
            pts = np.stack([by_stamp[int(s)] for s in stamps[have]])
            height = subject_height(pts)
            torso = names.JOINT_NAMES.index("torso")
            root = np.stack([np.interp(stamps, stamps[have], pts[:, torso, k])
                             for k in range(3)], axis=1)  # a stamp without /joints: between
            root_source = names.JOINTS_TOPIC

    frame_time, slot = frame_slots(stamps)
    n = int(slot[-1]) + 1
    idx = np.searchsorted(slot, np.arange(n), side="right") - 1  # hold the previous pose
    motion = from_angles(angles[idx], root_position=None if root is None else root[idx],
                         fps=1.0 / frame_time, height=height)
    bvh = Path(bvh)
    bvh.parent.mkdir(parents=True, exist_ok=True)
    tmp = bvh.with_name(bvh.name + ".partial")
    write_bvh(tmp, motion.motion, digits=DIGITS)
    tmp.replace(bvh)
    return {"bvh": str(bvh), "frames": n, "joint_states": len(stamps), "filled": n - len(stamps),
            "frame_time": frame_time, "height": height, "root": root_source}


def run_export(args) -> int:
    r = export_bvh(args.bag, args.bvh)
    filled = f", {r['filled']} missing frames filled with the previous pose" if r["filled"] else ""
    print(f"voxpose export: {r['joint_states']} joint states of {args.bag} -> {r['bvh']}: "
          f"{r['frames']} frames at {1.0 / r['frame_time']:.2f} fps{filled}; root from "
          f"{r['root']}, subject height {r['height']:.3f} m")
    return 0
