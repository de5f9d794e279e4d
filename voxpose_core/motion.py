"""Motion capture for the pipeline: vendored trials, lead-in removal, frame-rate fixes,
resampling, height scaling, BVH -> world axes, and the contract's 42 angles.

The main entry point is :func:`load_motion`::

    m = load_motion(mocap_path("07_01"), fps=30, height=1.75)
    m.angles()            # (F, 42) contract angles, radians
    m.joint_positions()   # (F, 14, 3) world metres
    names, P, R = m.world_transforms()   # every canonical joint and End Site

Decisions (see also docs in each function):

* **Lead-in.** Hahne's converters put a synthetic T-pose in front of the motion (cmu_mb: integer
  angles, ~21 degrees on the legs; some files follow it with all-zero frames; Daz files ease from
  it over ~4 frames). :func:`detect_lead_in` drops the leading run of synthetic frames (all
  rotation channels integers) and of frames followed by a jump no body could make (a joint
  turning faster than ``LEAD_IN_SPEED``), plus the decaying tail of an ease-in.
* **Frame rate.** ``Frame Time: 0.033333`` on a raw amc2bvh (CMU ASF names) file is the
  converter's default, not the capture rate: CMU captured at 120 fps, so such files are read at
  120 fps (:func:`capture_frame_time`). ``load_motion(source_fps=...)`` overrides any file.
  Rates printed with few digits (``.0083333``) are snapped to the whole fps (:func:`snap_frame_time`).
* **Units.** Never assumed: the canonical skeleton's straight standing height (head End Site to
  sole) is measured from its offsets and the motion is scaled to the requested height.
* **Axes.** x_world = z_bvh, y_world = x_bvh, z_world = y_bvh (a proper rotation).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np

from .bvh import Motion, Skeleton, read_bvh, write_bvh
from .errors import BVHError, VoxposeError
from .kinematics import (euler_to_matrix, forward_kinematics, heading_pitch_roll,
                         heading_pitch_roll_to_matrix, local_rotations, matrix_to_euler,
                         matrix_to_quat, quat_to_matrix, rotation_angle, slerp, with_end_sites)
from .names import ANGLE_NAMES, CANONICAL_JOINT_MAP, JOINT_NAMES
from .skeletons import CMU_ASF, CMU_MB, SkeletonFamily, detect_family, standing_height

DATA_DIR = Path(__file__).resolve().parent / "data" / "mocap"

# BVH (Y up) -> world (REP 103, Z up): x_w = z_b, y_w = x_b, z_w = y_b. det = +1.
BVH_TO_WORLD = np.array([[0.0, 0.0, 1.0],
                         [1.0, 0.0, 0.0],
                         [0.0, 1.0, 0.0]])

# Faster than this (degrees per second) no body joint turns; the converters' lead-in does
# (the T-pose -> motion jump is 20-140 degrees in 1/120 s).
LEAD_IN_SPEED = 1000.0
# The lead-in is looked for in the first this many seconds only.
LEAD_IN_WINDOW = 0.25
# amc2bvh's default Frame Time, written whatever the capture rate was.
AMC2BVH_DEFAULT_FRAME_TIME = 0.033333
CMU_CAPTURE_FPS = 120.0


# --------------------------------------------------------------------------------------------
# vendored trials

def list_mocap() -> List[Dict[str, object]]:
    """The vendored CMU trials, from ``data/mocap/bvh_index.tsv``.

    Returns
    -------
    list of dict
        Keys: ``name`` ('07_01'), ``path`` (str), ``folder`` ('cmu_mb'), ``subject``,
        ``motion_type``, ``description``, ``frames`` (int), ``fps`` (float, as the file says),
        ``skeleton``, ``note``.
    """
    out = []
    with open(DATA_DIR / "bvh_index.tsv", newline="", encoding="utf-8") as f:
        for row in csv.DictReader(f, delimiter="\t"):
            rel = row["file"]
            out.append({
                "name": Path(rel).stem, "path": str(DATA_DIR / rel),
                "folder": Path(rel).parent.name, "subject": row["subject"],
                "motion_type": row["motion_type"], "description": row["source_description"],
                "frames": int(row["frames"]), "fps": float(row["fps"]),
                "skeleton": row["skeleton"], "note": row.get("note") or "",
            })
    return out


def mocap_path(name: str) -> str:
    """Path of a vendored trial: ``mocap_path("07_01")`` (also 'cmu_mb/07_01', '07_01.bvh').

    Raises
    ------
    VoxposeError
        No such vendored trial.
    """
    key = str(name)
    if key.endswith(".bvh"):
        key = key[:-4]
    for row in list_mocap():
        if key in (row["name"], f"{row['folder']}/{row['name']}"):
            return row["path"]
    names = " ".join(r["name"] for r in list_mocap())
    raise VoxposeError(f"{name}: no vendored mocap trial of that name (have: {names})")


# --------------------------------------------------------------------------------------------
# lead-in and frame rate

def contract_joint_indices(skeleton: Skeleton, family: SkeletonFamily) -> np.ndarray:
    """Indices of the 14 contract joints in a skeleton of ``family``, shape (14,)."""
    return np.array([skeleton.index(family.joint_map[j]) for j in JOINT_NAMES], dtype=int)


def joint_jumps(motion: Motion, joints: np.ndarray) -> np.ndarray:
    """Rotation of each joint between consecutive frames, degrees, shape (F-1, len(joints)).

    Geodesic angles of the local rotations (so that an Euler triple hopping to an equivalent
    form is no jump).
    """
    R = local_rotations(motion)[:, joints]
    return np.degrees(rotation_angle(np.swapaxes(R[:-1], -1, -2) @ R[1:]))


def frame_jumps(motion: Motion, joints: np.ndarray) -> np.ndarray:
    """Largest joint rotation between consecutive frames, degrees, shape (F-1,)."""
    d = joint_jumps(motion, joints)
    return d.max(axis=1) if d.size else np.zeros(0)


def synthetic_frames(motion: Motion) -> np.ndarray:
    """True for frames whose rotation channels are all integers (converter T-poses, zeros), (F,)."""
    sk = motion.skeleton
    cols = np.concatenate([sk.rotation_columns(j)[0] for j in range(sk.n_joints)])
    v = motion.frames[:, cols]
    return np.all(np.abs(v - np.round(v)) < 1e-9, axis=1)


def detect_lead_in(motion: Motion, family: SkeletonFamily, frame_time: float = None,
                   speed: float = LEAD_IN_SPEED, window: float = LEAD_IN_WINDOW) -> int:
    """Number of leading converter frames to drop (the index of the first frame to keep).

    The lead-in is the leading run, within the first ``window`` seconds, of frames that are

    * synthetic: all rotation channels integers (the cmu_mb T-pose, the all-zero frames that
      follow it in 07_12 and 09_10), or
    * followed by a jump no body makes: one of the 14 contract joints turning faster than
      ``speed`` deg/s between this frame and the next (T-pose -> motion is 20-140 degrees in
      1/120 s; the Daz ease steps 15-25 degrees).

    When the run holds two or more jumps it is an ease-in (Daz), whose steps shrink towards the
    motion; its tail is dropped while each step is still more than twice the next one.

    Finally, a contract joint still held at exactly 0 after that run and then stepping (faster
    than ``speed``, and more than 3 times its next change) to its first real value extends the
    lead-in to the step (07_12: the left ankle stays 0 for 5 frames after the all-zero frame,
    then jumps 19 degrees; a clamped CMU knee leaving 0 at a steady speed does not count).

    The rule reads the data, not a fixed count: a file without a lead-in (16_01, 131_01) keeps
    all its frames, 09_10 loses 5, 07_12 7, the Daz files 5, most cmu_mb files 1.

    Returns
    -------
    int
    """
    F = motion.n_frames
    if F < 2:
        return 0
    dt = frame_time if frame_time is not None else motion.frame_time
    W = int(min(F - 1, max(2, round(window / dt))))
    head = motion.slice(0, W + 2) if W + 2 <= F else motion
    joints = contract_joint_indices(motion.skeleton, family)
    per_joint = joint_jumps(head, joints)
    jumps = per_joint.max(axis=1)
    synth = synthetic_frames(head)
    big = jumps > speed * dt
    start, n_big = 0, 0
    while start < W and (synth[start] or big[start]):
        n_big += int(bool(big[start]) and not synth[start])
        start += 1
    if n_big >= 2:
        while start < W and start + 1 < len(jumps) and jumps[start] > 2.0 * jumps[start + 1]:
            start += 1
    # A joint still held at exactly zero after the synthetic frames, which then steps to its
    # first real value (07_12's left ankle for 5 frames), is part of the lead-in. A knee that
    # rests at exactly 0 (CMU clamps it there) and starts to bend is not: it leaves zero at a
    # speed it keeps, where a step is followed by a far smaller change.
    rot_cols = np.stack([motion.skeleton.rotation_columns(j)[0] for j in joints])  # (14, 3)
    zero = np.all(head.frames[:, rot_cols] == 0.0, axis=2)  # (W+2, 14)
    held = zero[start].copy() if start < W else np.zeros(len(joints), bool)
    i = start
    while held.any() and i < W and i + 1 < len(per_joint):
        step = per_joint[i]
        leaps = held & (step > speed * dt) & (step > 3.0 * per_joint[i + 1])
        if leaps.any():
            start = i + 1
            break
        held &= zero[i + 1]
        i += 1
    return start


def capture_frame_time(motion: Motion, family: SkeletonFamily) -> float:
    """The real seconds per frame of a CMU conversion.

    amc2bvh writes ``Frame Time: 0.033333`` whatever the capture rate; the CMU database was
    captured at 120 fps. So a raw amc2bvh file (CMU ASF names) claiming exactly that default is
    taken to be 120 fps; every other file is trusted.
    """
    if family.name == CMU_ASF.name and abs(motion.frame_time - AMC2BVH_DEFAULT_FRAME_TIME) < 5e-7:
        return 1.0 / CMU_CAPTURE_FPS
    return snap_frame_time(motion.frame_time)


def snap_frame_time(frame_time: float, tol: float = 1e-4) -> float:
    """1/round(fps) when the file's rate is a whole number of fps but for the digits printed.

    ``Frame Time: .0083333`` is 120.0005 fps; taken literally, frames of a 30 fps resampling would
    drift off the source frames (frame 80 would sit 0.0016 frames late). A rate within ``tol``
    (relative) of a whole number is snapped to it; 29.97 fps stays 29.97.
    """
    fps = 1.0 / frame_time
    whole = round(fps)
    if whole > 0 and abs(fps - whole) <= tol * fps:
        return 1.0 / whole
    return frame_time


# --------------------------------------------------------------------------------------------
# resampling

def nearest_euler(angles: np.ndarray, reference: np.ndarray, order: str) -> np.ndarray:
    """Of the equivalent Euler triples of ``angles``, the one closest to ``reference``.

    Tait-Bryan triples (a, b, c) and (a + pi, pi - b, c + pi) give the same rotation, and each
    angle may move by whole turns; radians, shapes (..., 3). Keeps resampled channels continuous
    with the stored ones ("as stored", not principal values).
    """
    del order  # both solutions hold for every Tait-Bryan order
    alt = np.stack([angles[..., 0] + np.pi, np.pi - angles[..., 1], angles[..., 2] + np.pi], -1)

    def wrap_to(x):
        return x + 2 * np.pi * np.round((reference - x) / (2 * np.pi))

    a, b = wrap_to(angles), wrap_to(alt)
    da = np.sum((a - reference) ** 2, -1)
    db = np.sum((b - reference) ** 2, -1)
    return np.where((db < da)[..., None], b, a)


def resample_motion(motion: Motion, fps: float, source_frame_time: float = None) -> Motion:
    """Resample a motion to ``fps``: slerp rotations, interpolate positions linearly.

    Output frame k is at time k / fps (k = 0 .. floor(duration * fps)); at times that coincide
    with a source frame the channels are copied exactly.

    Parameters
    ----------
    motion : Motion
    fps : float
    source_frame_time : float, optional
        The real seconds per source frame (default the file's).
    """
    dt = source_frame_time if source_frame_time is not None else motion.frame_time
    F = motion.n_frames
    if F == 0:
        return Motion(motion.skeleton, motion.frames.copy(), 1.0 / fps)
    n = int(np.floor((F - 1) * dt * fps + 1e-9)) + 1
    u = np.arange(n) / fps / dt  # fractional source frame of each output frame
    i0 = np.minimum(np.floor(u + 1e-9).astype(int), F - 1)
    w = u - i0
    exact = np.abs(w) < 1e-9
    w = np.where(exact, 0.0, w)
    i1 = np.minimum(i0 + 1, F - 1)
    sk = motion.skeleton
    src = motion.frames
    out = (1 - w)[:, None] * src[i0] + w[:, None] * src[i1]  # positions; rotations below
    R = local_rotations(motion)
    for j in range(sk.n_joints):
        cols, order = sk.rotation_columns(j)
        if not len(cols):
            continue
        q = matrix_to_quat(R[:, j])
        e = matrix_to_euler(quat_to_matrix(slerp(q[i0], q[i1], w)), order)
        e = nearest_euler(e, np.radians(src[i0][:, cols]), order)
        out[:, cols] = np.degrees(e)
    out[exact] = src[i0[exact]]
    return Motion(sk, out, 1.0 / fps)


# --------------------------------------------------------------------------------------------
# the canonical motion

def canonical_height(skeleton: Skeleton) -> float:
    """Straight standing height of a cmu_mb skeleton in its file units."""
    return standing_height(skeleton, CMU_MB)


@dataclass
class CanonicalMotion:
    """A motion on the canonical CMU MotionBuilder skeleton, scaled to a subject.

    Attributes
    ----------
    motion : Motion
        Canonical-skeleton BVH motion (file units, degrees, channels Z Y X) at ``fps``.
    scale : float
        Metres per file unit (height / the skeleton's standing height).
    family : str
        Skeleton family of the source file.
    source : str
        The source file.
    lead_in : int
        Source frames dropped as the converter's lead-in.
    source_fps : float
        Frame rate of the source as used (after the frame-rate fix).
    """

    motion: Motion
    scale: float
    family: str = CMU_MB.name
    source: str = ""
    lead_in: int = 0
    source_fps: float = 0.0
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def skeleton(self) -> Skeleton:
        return self.motion.skeleton

    @property
    def fps(self) -> float:
        return self.motion.fps

    @property
    def n_frames(self) -> int:
        return self.motion.n_frames

    @property
    def height(self) -> float:
        return self.scale * canonical_height(self.skeleton)

    def slice(self, a: int, b: int) -> "CanonicalMotion":
        """Frames a..b-1 (Python slice semantics)."""
        return CanonicalMotion(self.motion.slice(a, b), self.scale, self.family, self.source,
                               self.lead_in, self.source_fps)

    def angles(self) -> np.ndarray:
        """The contract's 42 angles, shape (F, 42), radians, ``names.ANGLE_NAMES`` order."""
        return channels_to_angles(self.motion)

    def _fk(self):
        if "fk" not in self._cache:
            self._cache["fk"] = forward_kinematics(self.motion, end_sites=True)
        return self._cache["fk"]

    def world_transforms(self) -> Tuple[List[str], np.ndarray, np.ndarray]:
        """Every canonical joint and End Site (``<joint>_End``) in the world.

        Returns
        -------
        names : list of str, length J + E
        positions : ndarray of shape (F, J + E, 3)
            World metres.
        rotations : ndarray of shape (F, J + E, 3, 3)
            Columns are the joint's local (BVH) axes in world coordinates, so a point v given in
            a joint's local frame in metres is at ``positions + rotations @ v``.
        """
        names, _, _ = with_end_sites(self.skeleton)
        pos, rot = self._fk()
        return names, bvh_to_world_points(pos) * self.scale, BVH_TO_WORLD @ rot

    def joint_positions(self) -> np.ndarray:
        """World positions (metres) of the contract's 14 joints, shape (F, 14, 3)."""
        idx = [self.skeleton.index(CANONICAL_JOINT_MAP[j]) for j in JOINT_NAMES]
        pos, _ = self._fk()
        return bvh_to_world_points(pos[:, idx]) * self.scale

    def root_position(self) -> np.ndarray:
        """World position (metres) of the root (Hips), shape (F, 3)."""
        return bvh_to_world_points(self._fk()[0][:, 0]) * self.scale

    def to_bvh(self, path) -> None:
        """Write the canonical motion as BVH (in the skeleton's file units)."""
        write_bvh(path, self.motion)


def bvh_to_world_points(p: np.ndarray) -> np.ndarray:
    """BVH-axes points (..., 3) -> world axes: (z, x, y)."""
    return np.asarray(p)[..., [2, 0, 1]]


def world_to_bvh_points(p: np.ndarray) -> np.ndarray:
    """World-axes points (..., 3) -> BVH axes: (y, z, x)."""
    return np.asarray(p)[..., [1, 2, 0]]


def _contract_columns(skeleton: Skeleton) -> np.ndarray:
    """(14, 3) frame columns of the X, Y, Z rotation channels of the 14 mapped joints."""
    return np.array([[skeleton.channel_column(CANONICAL_JOINT_MAP[j], f"{a}rotation")
                      for a in "XYZ"] for j in JOINT_NAMES], dtype=int)


def channels_to_angles(motion: Motion) -> np.ndarray:
    """Contract angles (F, 42) of a canonical-skeleton motion.

    Torso: heading/pitch/roll of the root rotation (R = Ry(y) Rx(x) Rz(z), BVH axes). The other
    13: the mapped joint's X, Y, Z rotation channels as stored, in radians.
    """
    sk = motion.skeleton
    cols = _contract_columns(sk)
    out = np.radians(motion.frames[:, cols.reshape(-1)])
    rc, order = sk.rotation_columns(0)
    R_root = euler_to_matrix(np.radians(motion.frames[:, rc]), order)
    out[:, 0:3] = heading_pitch_roll(R_root)
    return out


def angles_to_channels(angles, skeleton: Skeleton, root_translation=None,
                       base=None) -> np.ndarray:
    """Channel rows of a canonical skeleton from contract angles (inverse of channels_to_angles).

    Parameters
    ----------
    angles : array-like of shape (F, 42)
        Radians, ``ANGLE_NAMES`` order; the torso as heading/pitch/roll.
    skeleton : Skeleton
        A cmu_mb skeleton.
    root_translation : array-like of shape (F, 3), optional
        The root's position in BVH axes and file units (default zeros).
    base : array-like of shape (C,) or (F, C), optional
        Values of the channels the 42 angles do not cover (spine, clavicles, head, toes,
        fingers); default zeros.

    Returns
    -------
    ndarray of shape (F, C)
        Degrees (file convention). The root's rotation channels hold the torso rotation in the
        root's own channel order.
    """
    a = np.atleast_2d(np.asarray(angles, dtype=np.float64))
    if a.shape[1] != len(ANGLE_NAMES):
        raise ValueError(f"angles must have shape (F, {len(ANGLE_NAMES)}), got {a.shape}")
    F = a.shape[0]
    frames = np.zeros((F, skeleton.n_channels))
    if base is not None:
        frames[:] = np.broadcast_to(np.asarray(base, dtype=np.float64), frames.shape)
    cols = _contract_columns(skeleton)
    frames[:, cols[1:].reshape(-1)] = np.degrees(a[:, 3:])
    rc, order = skeleton.rotation_columns(0)
    frames[:, rc] = np.degrees(matrix_to_euler(heading_pitch_roll_to_matrix(a[:, 0:3]), order))
    pc, axes = skeleton.position_columns(0)
    if root_translation is not None:
        t = np.broadcast_to(np.asarray(root_translation, dtype=np.float64), (F, 3))
        for c, ax in zip(pc, axes):
            k = "XYZ".index(ax)
            frames[:, c] = t[:, k] - skeleton.offsets[0, k]
    return frames


def from_angles(angles, root_position=None, skeleton: Skeleton = None, fps: float = 30.0,
                height: float = 1.75, base=None) -> CanonicalMotion:
    """A canonical motion from contract angles and the root's world position.

    Parameters
    ----------
    angles : array-like of shape (F, 42)
        Radians.
    root_position : array-like of shape (F, 3), optional
        World position of the root (Hips) in metres; default the origin.
    skeleton : Skeleton, optional
        cmu_mb skeleton (default the canonical template).
    fps, height : float
        Frame rate and subject height (metres).
    base : array-like of shape (C,) or (F, C), optional
        Channels not covered by the 42 angles (see :func:`angles_to_channels`).

    ``from_angles(m.angles(), m.root_position(), m.skeleton, m.fps, m.height).angles()`` equals
    ``m.angles()`` and, with ``base=m.motion.frames``, the joint positions too.
    """
    if skeleton is None:
        from .retarget import canonical_template

        skeleton = canonical_template()
    scale = height / canonical_height(skeleton)
    t = None
    if root_position is not None:
        t = world_to_bvh_points(np.asarray(root_position, dtype=np.float64)) / scale
    frames = angles_to_channels(angles, skeleton, t, base)
    return CanonicalMotion(Motion(skeleton, frames, 1.0 / fps), scale, CMU_MB.name, "", 0, fps)


def load_motion(path, fps: Optional[float] = None, height: float = 1.75,
                source_fps: Optional[float] = None, drop_lead_in: bool = True) -> CanonicalMotion:
    """Read a BVH, drop the converter lead-in, retarget, resample and scale.

    Parameters
    ----------
    path : str or Path
        A BVH file of any supported family (or use :func:`mocap_path` for a vendored trial).
    fps : float, optional
        Target frame rate; default the source's (after the frame-rate fix).
    height : float
        Subject height in metres.
    source_fps : float, optional
        Override the source's frame rate (default :func:`capture_frame_time`).
    drop_lead_in : bool

    Returns
    -------
    CanonicalMotion

    Raises
    ------
    BVHError, UnknownSkeletonError
    """
    from .retarget import retarget

    if not height > 0:
        raise VoxposeError(f"height must be positive, got {height}")
    raw = read_bvh(path)
    family = detect_family(raw.skeleton)
    dt = 1.0 / source_fps if source_fps else capture_frame_time(raw, family)
    start = detect_lead_in(raw, family, dt) if drop_lead_in else 0
    raw = raw.slice(start, raw.n_frames)
    if raw.n_frames == 0:
        raise BVHError(f"{path}: no motion frames after the lead-in")
    canon = retarget(raw, family)
    canon = Motion(canon.skeleton, canon.frames, dt)
    if fps is not None and abs(fps * dt - 1.0) > 1e-9:
        canon = resample_motion(canon, fps, dt)
    scale = height / canonical_height(canon.skeleton)
    return CanonicalMotion(canon, scale, family.name, str(path), start, 1.0 / dt)
