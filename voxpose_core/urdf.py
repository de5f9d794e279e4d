"""The human URDF (``urdf/voxpose_human.urdf``) generated from the canonical skeleton.

robot_state_publisher given this robot and the contract's ``/joint_states`` (42 names)
reproduces the pose of :func:`voxpose_core.motion.from_angles`:

- ``base_link`` is world-aligned (REP 103); place it at the torso position (``/joints[0]``)
  with a TF ``world -> base_link``. A fixed joint turns it into the BVH axes
  (:data:`~voxpose_core.motion.BVH_TO_WORLD`), where the skeleton's offsets live.
- The torso is the floating base's rotation: R = Ry(torso_y) Rx(torso_x) Rz(torso_z) (the
  contract's heading, pitch, roll), three revolute joints in that order down to ``Hips``.
- Each of the other 13 mapped BVH joints is its three rotation channels as three revolute
  joints ``<joint>_z``, ``<joint>_y``, ``<joint>_x`` in the file's channel order (Z Y X on the
  CMU skeleton: R = Rz Ry Rx), chained by massless links; the first carries the bone offset.
- The unmapped BVH joints (spine, clavicles, head, toes, fingers) are fixed at their offsets:
  from_angles leaves their channels at zero.

Offsets are scaled to a subject of ``height`` metres (from_angles' default 1.75 m). Visuals:
one cylinder per bone. Regenerate with ``python -m voxpose_core.urdf urdf/voxpose_human.urdf``.
"""

from __future__ import annotations

import sys
from typing import List, Optional
from xml.sax.saxutils import quoteattr

import numpy as np

from .bvh import Skeleton
from .kinematics import matrix_to_euler
from .motion import BVH_TO_WORLD, canonical_height
from .names import CANONICAL_JOINT_MAP

ROBOT_NAME = "voxpose_human"
BASE_LINK = "base_link"
TORSO_CHAIN = (("torso_y", "Y"), ("torso_x", "X"), ("torso_z", "Z"))  # R = Ry Rx Rz
AXIS = {"X": (1, 0, 0), "Y": (0, 1, 0), "Z": (0, 0, 1)}
LIMITS = {"torso_x": (-np.pi / 2, np.pi / 2), "torso_y": (-np.pi, np.pi),
          "torso_z": (-np.pi, np.pi)}
DEFAULT_LIMIT = (-2 * np.pi, 2 * np.pi)  # BVH channels are not confined to one turn


def _f(x: float) -> str:
    return format(float(x), ".9g") if abs(x) > 1e-12 else "0"


def _vec(v) -> str:
    return " ".join(_f(x) for x in v)


def matrix_to_rpy(R) -> np.ndarray:
    """URDF roll, pitch, yaw of a rotation: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    yaw, pitch, roll = matrix_to_euler(np.asarray(R, dtype=np.float64), "ZYX")
    return np.array([roll, pitch, yaw])


def z_to(direction) -> np.ndarray:
    """A rotation taking +z to ``direction`` (for a cylinder along a bone)."""
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    z = np.array([0.0, 0.0, 1.0])
    v, c = np.cross(z, d), float(z @ d)
    if np.linalg.norm(v) < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1.0 + c)


def _link(name: str, bones: List[np.ndarray], radius: float) -> str:
    out = [f"  <link name={quoteattr(name)}>"]
    for b in bones:
        length = float(np.linalg.norm(b))
        if length < 1e-6:
            continue
        rpy = matrix_to_rpy(z_to(b))
        out += ["    <visual>",
                f"      <origin xyz=\"{_vec(b / 2)}\" rpy=\"{_vec(rpy)}\"/>",
                f"      <geometry><cylinder radius=\"{_f(radius)}\" length=\"{_f(length)}\"/>"
                "</geometry>",
                "      <material name=\"skin\"/>",
                "    </visual>"]
    if len(out) == 1:
        return f"  <link name={quoteattr(name)}/>"
    out.append("  </link>")
    return "\n".join(out)


def _joint(name: str, kind: str, parent: str, child: str, xyz=(0, 0, 0), rpy=(0, 0, 0),
           axis: Optional[str] = None) -> str:
    out = [f"  <joint name={quoteattr(name)} type=\"{kind}\">",
           f"    <parent link={quoteattr(parent)}/>",
           f"    <child link={quoteattr(child)}/>",
           f"    <origin xyz=\"{_vec(xyz)}\" rpy=\"{_vec(rpy)}\"/>"]
    if axis is not None:
        lo, hi = LIMITS.get(name, DEFAULT_LIMIT)
        out += [f"    <axis xyz=\"{_vec(AXIS[axis])}\"/>",
                f"    <limit lower=\"{_f(lo)}\" upper=\"{_f(hi)}\" effort=\"0\" velocity=\"0\"/>"]
    out.append("  </joint>")
    return "\n".join(out)


def human_urdf(height: float = 1.75, skeleton: Optional[Skeleton] = None,
               radius: float = 0.025) -> str:
    """The URDF text of the canonical skeleton scaled to ``height`` metres.

    Parameters
    ----------
    height : float
        Subject height (metres), as in :func:`voxpose_core.motion.from_angles`.
    skeleton : Skeleton, optional
        A cmu_mb skeleton (default: the canonical template).
    radius : float
        Radius of the bone cylinders (metres).
    """
    if skeleton is None:
        from .retarget import canonical_template

        skeleton = canonical_template()
    scale = height / canonical_height(skeleton)
    contract = {bvh: j for j, bvh in CANONICAL_JOINT_MAP.items()}
    sk = skeleton
    parts = ["<?xml version=\"1.0\"?>",
             f"<!-- Generated by voxpose_core/urdf.py (python -m voxpose_core.urdf); do not "
             f"edit. Canonical CMU skeleton, {_f(height)} m; revolute joints named as the "
             f"contract's 42 angles. -->",
             f"<robot name=\"{ROBOT_NAME}\">",
             "  <material name=\"skin\"><color rgba=\"0.85 0.65 0.5 1\"/></material>",
             f"  <link name=\"{BASE_LINK}\"/>",
             _joint("bvh_axes", "fixed", BASE_LINK, "bvh_base", rpy=matrix_to_rpy(BVH_TO_WORLD)),
             "  <link name=\"bvh_base\"/>"]

    def bones(j):
        out = [sk.offsets[c] * scale for c in sk.children(j)]
        if j in sk.end_sites:
            out.append(sk.end_sites[j] * scale)
        return out

    def chain(parent_link: str, j: int, names_axes, xyz) -> None:
        """Revolute joints ``names_axes`` from ``parent_link`` down to the link of joint j."""
        link = parent_link
        for i, (jname, axis) in enumerate(names_axes):
            last = i == len(names_axes) - 1
            child = sk.names[j] if last else f"{sk.names[j]}_{jname[-1]}"
            parts.append(_joint(jname, "revolute", link, child, xyz if i == 0 else (0, 0, 0),
                                axis=axis))
            parts.append(_link(child, bones(j) if last else [], radius))
            link = child

    chain("bvh_base", 0, TORSO_CHAIN, sk.offsets[0] * scale)
    for j in range(1, sk.n_joints):
        parent, name = sk.names[sk.parents[j]], sk.names[j]
        xyz = sk.offsets[j] * scale
        if name in contract:
            _, order = sk.rotation_columns(j)
            chain(parent, j, [(f"{contract[name]}_{a.lower()}", a) for a in order], xyz)
        else:
            parts.append(_joint(f"{name}_fixed", "fixed", parent, name, xyz))
            parts.append(_link(name, bones(j), radius))
    parts.append("</robot>")
    return "\n".join(parts) + "\n"


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    text = human_urdf()
    if argv:
        with open(argv[0], "w", encoding="utf-8") as f:
            f.write(text)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
