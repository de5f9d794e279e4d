"""Skeleton families of the CMU BVH conversions, their joint maps, and detection.

Each family says which of its joints plays each of the contract's 14 joints
(``names.JOINT_NAMES``), and how its bones correspond to the canonical CMU MotionBuilder
skeleton's for retargeting (:mod:`voxpose_core.retarget`).

Checked against the vendored files (rest-pose offsets, and which channels move):

* ``cmu_mb`` (B. Hahne, MotionBuilder-friendly): LeftShoulder is the clavicle (a fixed connector,
  its channels are always 0), LeftArm the upper arm; Neck sits at Spine1 with zero offset and is
  the lower neck. LHipJoint/RHipJoint are fixed (always 0) too, but LowerBack does move in every
  vendored file. Rest pose: T-pose with the legs splayed ~20 degrees.
* ``cmu_asf`` (raw amc2bvh, ASF names; 16_01, 16_02): joint for joint the same tree as cmu_mb
  (lclavicle = LeftShoulder, lhumerus = LeftArm, lowerneck = Neck, lhand = LeftFingerBase ...).
* ``cmu_max`` (3dsMax-friendly): the same tree again, but LeftCollar is the clavicle,
  LeftShoulder the upper arm (ball joint), LeftElbow the forearm, LeftWrist the hand; the contract's
  neck is ``lowerneck`` (3dsMax ``Neck`` is cmu_mb's Neck1). The arms rest hanging down (-y) and
  their channels are Z X Y.
* ``daz`` (Daz/Poser names): hip, abdomen, chest, neck, head; lCollar, lShldr, lForeArm, lHand;
  lButtock, lThigh, lShin, lFoot; channels Z X Y. Collars and buttocks never move.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, Optional, Tuple

import numpy as np

from .bvh import Skeleton
from .errors import UnknownSkeletonError
from .kinematics import rest_positions, with_end_sites
from .names import CANONICAL_JOINT_MAP, JOINT_NAMES

# Canonical (cmu_mb) joints that are fixed connectors: their channels are 0 in every cmu_mb file,
# so a retargeted motion keeps them at identity too.
CANONICAL_CONNECTORS = ("LHipJoint", "RHipJoint", "LeftShoulder", "RightShoulder")

# For each canonical joint, the descendant whose direction from the joint is "its bone" (the
# segment its rotation swings). Zero-length links (Spine1 -> Neck, LeftHand -> LeftFingerBase)
# are skipped over. ``<joint>_End`` is an End Site.
CANONICAL_BONE_END = {
    "LowerBack": "Spine", "Spine": "Spine1", "Spine1": "Neck1", "Neck": "Neck1",
    "Neck1": "Head", "Head": "Head_End",
    "LeftUpLeg": "LeftLeg", "LeftLeg": "LeftFoot", "LeftFoot": "LeftToeBase",
    "LeftToeBase": "LeftToeBase_End",
    "RightUpLeg": "RightLeg", "RightLeg": "RightFoot", "RightFoot": "RightToeBase",
    "RightToeBase": "RightToeBase_End",
    "LeftArm": "LeftForeArm", "LeftForeArm": "LeftHand", "LeftHand": "LeftHandIndex1",
    "LeftFingerBase": "LeftHandIndex1", "LeftHandIndex1": "LeftHandIndex1_End",
    "LThumb": "LThumb_End",
    "RightArm": "RightForeArm", "RightForeArm": "RightHand", "RightHand": "RightHandIndex1",
    "RightFingerBase": "RightHandIndex1", "RightHandIndex1": "RightHandIndex1_End",
    "RThumb": "RThumb_End",
}

# The child bone of each of the 14 contract joints on the canonical skeleton (None: the torso,
# compared by its whole orientation).
CANONICAL_BONES = {
    "torso": ("Hips", None), "neck": ("Neck", "Neck1"),
    "left_shoulder": ("LeftArm", "LeftForeArm"), "left_elbow": ("LeftForeArm", "LeftHand"),
    "left_wrist": ("LeftHand", "LeftHandIndex1"),
    "right_shoulder": ("RightArm", "RightForeArm"), "right_elbow": ("RightForeArm", "RightHand"),
    "right_wrist": ("RightHand", "RightHandIndex1"),
    "left_hip": ("LeftUpLeg", "LeftLeg"), "left_knee": ("LeftLeg", "LeftFoot"),
    "left_ankle": ("LeftFoot", "LeftToeBase"),
    "right_hip": ("RightUpLeg", "RightLeg"), "right_knee": ("RightLeg", "RightFoot"),
    "right_ankle": ("RightFoot", "RightToeBase"),
}


@dataclass(frozen=True)
class SkeletonFamily:
    """A naming/topology family of BVH skeletons.

    Attributes
    ----------
    name : str
    description : str
    joint_map : dict
        Contract joint (``JOINT_NAMES``) -> this family's joint.
    retarget_map : dict
        Canonical (cmu_mb) joint -> ``(source joint, source bone end or None)``. With a bone end,
        the canonical bone is made parallel to the source bone (joint -> end, ``<j>_End`` for an
        End Site); with None, the canonical joint takes the source joint's global orientation
        (both rest frames are the BVH axes). Canonical joints not listed keep an identity local
        rotation (they move rigidly with their parent).
    bones : dict
        Contract joint -> ``(joint, child or None)``: the child bone that the retargeted motion
        must reproduce (tests, diagnostics).
    leg : tuple of str
        Left (hip, knee, ankle) joints, used to measure the leg length.
    """

    name: str
    description: str
    joint_map: Dict[str, str]
    retarget_map: Dict[str, Tuple[str, Optional[str]]]
    bones: Dict[str, Tuple[str, Optional[str]]]
    leg: Tuple[str, str, str]
    extra_signature: Tuple[str, ...] = field(default=())

    @property
    def signature(self) -> Tuple[str, ...]:
        """The joints a skeleton must have to belong to this family."""
        names = set(self.joint_map.values()) | set(self.extra_signature)
        for src, end in self.retarget_map.values():
            names.add(src)
            if end is not None and not end.endswith("_End"):
                names.add(end)
        return tuple(sorted(names))

    def missing(self, skeleton: Skeleton) -> Tuple[str, ...]:
        have = set(skeleton.names)
        return tuple(n for n in self.signature if n not in have)


def _one_to_one(rename: Dict[str, str]) -> Dict[str, Tuple[str, Optional[str]]]:
    """Retarget map of a family with cmu_mb's exact tree under other names."""
    out = {"Hips": (rename["Hips"], None)}
    for c, end in CANONICAL_BONE_END.items():
        if c in CANONICAL_CONNECTORS:
            continue
        e = end[:-4] if end.endswith("_End") else end
        src_end = rename[e] + ("_End" if end.endswith("_End") else "")
        out[c] = (rename[c], src_end)
    return out


def _mirror(d: Dict[str, str], left: str, right: str) -> Dict[str, str]:
    """Add right-side entries by replacing ``left`` with ``right`` in keys and values."""
    out = dict(d)
    for k, v in d.items():
        if left in k or left in v:
            out[k.replace(left, right)] = v.replace(left, right)
    return out


def _bones(joint_map: Dict[str, str], children: Dict[str, Optional[str]]):
    return {j: (joint_map[j], children[joint_map[j]]) for j in JOINT_NAMES}


# ---------------------------------------------------------------------------- cmu_mb
_MB_NAMES = ["Hips", "LHipJoint", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase",
             "RHipJoint", "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase",
             "LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head",
             "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand", "LeftFingerBase",
             "LeftHandIndex1", "LThumb", "RightShoulder", "RightArm", "RightForeArm",
             "RightHand", "RightFingerBase", "RightHandIndex1", "RThumb"]

CMU_MB = SkeletonFamily(
    name="cmu_mb",
    description="CMU, B. Hahne's MotionBuilder-friendly names (the canonical skeleton)",
    joint_map=dict(CANONICAL_JOINT_MAP),
    retarget_map=_one_to_one({n: n for n in _MB_NAMES}),
    bones=dict(CANONICAL_BONES),
    leg=("LeftUpLeg", "LeftLeg", "LeftFoot"),
    extra_signature=("LHipJoint", "LeftShoulder", "LeftToeBase"),
)

# ---------------------------------------------------------------------------- cmu_asf
_ASF_RENAME = _mirror({
    "Hips": "hip", "LHipJoint": "lhipjoint", "LeftUpLeg": "lfemur", "LeftLeg": "ltibia",
    "LeftFoot": "lfoot", "LeftToeBase": "ltoes", "LowerBack": "lowerback", "Spine": "upperback",
    "Spine1": "thorax", "Neck": "lowerneck", "Neck1": "upperneck", "Head": "head",
    "LeftShoulder": "lclavicle", "LeftArm": "lhumerus", "LeftForeArm": "lradius",
    "LeftHand": "lwrist", "LeftFingerBase": "lhand", "LeftHandIndex1": "lfingers",
    "LThumb": "lthumb",
}, "Left", "Right")
_ASF_RENAME.update({"RHipJoint": "rhipjoint", "RThumb": "rthumb"})
for _k in list(_ASF_RENAME):
    if _k.startswith("Right"):
        _ASF_RENAME[_k] = "r" + _ASF_RENAME[_k.replace("Right", "Left")][1:]


def _renamed_map(rename):
    return {j: rename[CANONICAL_JOINT_MAP[j]] for j in JOINT_NAMES}


def _renamed_bones(rename):
    return {j: (rename[a], rename[b] if b else None) for j, (a, b) in CANONICAL_BONES.items()}


CMU_ASF = SkeletonFamily(
    name="cmu_asf",
    description="CMU ASF joint names (raw amc2bvh: hip, lfemur, ltibia, lhumerus, lradius ...)",
    joint_map=_renamed_map(_ASF_RENAME),
    retarget_map=_one_to_one(_ASF_RENAME),
    bones=_renamed_bones(_ASF_RENAME),
    leg=("lfemur", "ltibia", "lfoot"),
    extra_signature=("lclavicle", "lhipjoint"),
)

# ---------------------------------------------------------------------------- cmu_max
_MAX_RENAME = {
    "Hips": "Hips", "LHipJoint": "LHipJoint", "LeftUpLeg": "LeftHip", "LeftLeg": "LeftKnee",
    "LeftFoot": "LeftAnkle", "LeftToeBase": "LeftToe", "RHipJoint": "RHipJoint",
    "RightUpLeg": "RightHip", "RightLeg": "RightKnee", "RightFoot": "RightAnkle",
    "RightToeBase": "RightToe", "LowerBack": "lowerback", "Spine": "Chest", "Spine1": "Chest2",
    "Neck": "lowerneck", "Neck1": "Neck", "Head": "Head",
    "LeftShoulder": "LeftCollar", "LeftArm": "LeftShoulder", "LeftForeArm": "LeftElbow",
    "LeftHand": "LeftWrist", "LeftFingerBase": "lhand", "LeftHandIndex1": "LFingers",
    "LThumb": "LThumb",
    "RightShoulder": "RightCollar", "RightArm": "RightShoulder", "RightForeArm": "RightElbow",
    "RightHand": "RightWrist", "RightFingerBase": "rhand", "RightHandIndex1": "RFingers",
    "RThumb": "RThumb",
}

CMU_MAX = SkeletonFamily(
    name="cmu_max",
    description="CMU, 3dsMax-friendly names (LeftShoulder = upper arm, LeftElbow, LeftWrist)",
    joint_map=_renamed_map(_MAX_RENAME),
    retarget_map=_one_to_one(_MAX_RENAME),
    bones=_renamed_bones(_MAX_RENAME),
    leg=("LeftHip", "LeftKnee", "LeftAnkle"),
    extra_signature=("LeftCollar", "LeftElbow", "lowerneck"),
)

# ---------------------------------------------------------------------------- daz
_DAZ_MAP = {
    "torso": "hip", "neck": "neck",
    "left_shoulder": "lShldr", "left_elbow": "lForeArm", "left_wrist": "lHand",
    "right_shoulder": "rShldr", "right_elbow": "rForeArm", "right_wrist": "rHand",
    "left_hip": "lThigh", "left_knee": "lShin", "left_ankle": "lFoot",
    "right_hip": "rThigh", "right_knee": "rShin", "right_ankle": "rFoot",
}


def _daz_side(side: str) -> Dict[str, Tuple[str, Optional[str]]]:
    S = "Left" if side == "l" else "Right"
    T = "LThumb" if side == "l" else "RThumb"
    return {
        f"{S}UpLeg": (f"{side}Thigh", f"{side}Shin"),
        f"{S}Leg": (f"{side}Shin", f"{side}Foot"),
        f"{S}Foot": (f"{side}Foot", f"{side}Foot_End"),
        # Daz has no toe joint: the canonical toe stays rigid with the foot.
        f"{S}Arm": (f"{side}Shldr", f"{side}ForeArm"),
        f"{S}ForeArm": (f"{side}ForeArm", f"{side}Hand"),
        f"{S}Hand": (f"{side}Hand", f"{side}Mid1"),
        f"{S}HandIndex1": (f"{side}Mid2", f"{side}Mid2_End"),
        T: (f"{side}Thumb2", f"{side}Thumb2_End"),
    }


_DAZ_RETARGET = {
    "Hips": ("hip", None),
    # Daz's hip owns the pelvis-to-waist segment, which is cmu_mb's LowerBack bone.
    "LowerBack": ("hip", "abdomen"),
    "Spine": ("abdomen", "chest"),
    "Spine1": ("chest", "neck"),
    "Neck": ("neck", "head"),
    "Neck1": ("neck", "head"),
    # The Daz head has eyes, not a crown End Site: take its orientation.
    "Head": ("head", None),
}
_DAZ_RETARGET.update(_daz_side("l"))
_DAZ_RETARGET.update(_daz_side("r"))

DAZ = SkeletonFamily(
    name="daz",
    description="CMU, Daz/Poser-style names (hip, abdomen, chest, lShldr, lThigh ...)",
    joint_map=_DAZ_MAP,
    retarget_map=_DAZ_RETARGET,
    bones={**{j: (v, None) for j, v in _DAZ_MAP.items()},
           "neck": ("neck", "head"),
           "left_shoulder": ("lShldr", "lForeArm"), "left_elbow": ("lForeArm", "lHand"),
           "left_wrist": ("lHand", "lMid1"),
           "right_shoulder": ("rShldr", "rForeArm"), "right_elbow": ("rForeArm", "rHand"),
           "right_wrist": ("rHand", "rMid1"),
           "left_hip": ("lThigh", "lShin"), "left_knee": ("lShin", "lFoot"),
           "left_ankle": ("lFoot", "lFoot_End"),
           "right_hip": ("rThigh", "rShin"), "right_knee": ("rShin", "rFoot"),
           "right_ankle": ("rFoot", "rFoot_End")},
    leg=("lThigh", "lShin", "lFoot"),
    extra_signature=("abdomen", "chest"),
)

FAMILIES = {f.name: f for f in (CMU_MB, CMU_MAX, CMU_ASF, DAZ)}


def detect_family(skeleton: Skeleton) -> SkeletonFamily:
    """The family whose joints a skeleton has (checked in the order cmu_mb, cmu_max, cmu_asf,
    daz).

    Raises
    ------
    UnknownSkeletonError
        No family matches; the message names the file, the closest family and the joints the
        skeleton lacks for it.
    """
    best = None
    for fam in FAMILIES.values():
        miss = fam.missing(skeleton)
        if not miss:
            return fam
        if best is None or len(miss) < len(best[1]):
            best = (fam, miss)
    fam, miss = best
    shown = ", ".join(miss[:12]) + (" ..." if len(miss) > 12 else "")
    raise UnknownSkeletonError(
        f"{skeleton.source or '<skeleton>'}: unknown skeleton ({skeleton.n_joints} joints, root "
        f"{skeleton.names[0]!r}); closest family {fam.name!r} lacks joints: {shown}")


# ---------------------------------------------------------------------------- measurements

def rest_index(skeleton: Skeleton) -> Dict[str, int]:
    """Joint (and ``<j>_End``) name -> row of :func:`kinematics.rest_positions`."""
    names, _, _ = with_end_sites(skeleton)
    return {n: i for i, n in enumerate(names)}


def leg_length(skeleton: Skeleton, family: SkeletonFamily) -> float:
    """Hip-to-sole length of the left leg with the knee straight (file units).

    Thigh + shank bone lengths + the ankle's height above the lowest point below it in the rest
    pose: a length that does not depend on how the rest pose splays or bends the leg.
    """
    pos = rest_positions(skeleton, end_sites=True)
    idx = rest_index(skeleton)
    hip, knee, ankle = (idx[n] for n in family.leg)
    below = _descendants(skeleton, idx[family.leg[2]])
    sole = min(pos[i, 1] for i in below)
    return float(np.linalg.norm(pos[knee] - pos[hip]) + np.linalg.norm(pos[ankle] - pos[knee])
                 + (pos[ankle, 1] - sole))


def standing_height(skeleton: Skeleton, family: SkeletonFamily) -> float:
    """Height of the skeleton standing straight (file units).

    The rest pose's vertical extent from the hip joint to the highest point (the head's End Site
    on the CMU skeletons), plus the straight leg length. The rest pose is not used directly
    because cmu_mb rests with the legs splayed (its synthetic T-pose frame adds ~21 degrees to
    straighten them). On the Daz skeleton the highest points are the eyes, so its height is
    short of the crown by the forehead.
    """
    pos = rest_positions(skeleton, end_sites=True)
    idx = rest_index(skeleton)
    hip = idx[family.leg[0]]
    return float(pos[:, 1].max() - pos[hip, 1] + leg_length(skeleton, family))


def _descendants(skeleton: Skeleton, j: int):
    names, parents, _ = with_end_sites(skeleton)
    out = [j]
    for i in range(j + 1, len(parents)):
        if parents[i] in out:
            out.append(i)
    return out
