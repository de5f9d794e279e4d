"""Names fixed by the external contract (docs/interfaces.md)."""

# The contract's 14 joints, in order.
JOINT_NAMES = (
    "torso", "neck",
    "left_shoulder", "left_elbow", "left_wrist",
    "right_shoulder", "right_elbow", "right_wrist",
    "left_hip", "left_knee", "left_ankle",
    "right_hip", "right_knee", "right_ankle",
)

# 42 angle names, joint-major, x y z.
ANGLE_NAMES = tuple(f"{j}_{a}" for j in JOINT_NAMES for a in "xyz")

# Index of the torso heading (torso_y) in ANGLE_NAMES.
HEADING_INDEX = ANGLE_NAMES.index("torso_y")

# The canonical skeleton (CMU, B. Hahne's MotionBuilder-friendly names) joint for each of the 14.
CANONICAL_JOINT_MAP = {
    "torso": "Hips", "neck": "Neck",
    "left_shoulder": "LeftArm", "left_elbow": "LeftForeArm", "left_wrist": "LeftHand",
    "right_shoulder": "RightArm", "right_elbow": "RightForeArm", "right_wrist": "RightHand",
    "left_hip": "LeftUpLeg", "left_knee": "LeftLeg", "left_ankle": "LeftFoot",
    "right_hip": "RightUpLeg", "right_knee": "RightLeg", "right_ankle": "RightFoot",
}

WORLD_FRAME = "world"


def optical_frame(camera_name: str) -> str:
    """The contract's optical frame id of a camera."""
    return f"{camera_name}_optical"


def silhouette_topic(camera_name: str) -> str:
    return f"/cameras/{camera_name}/silhouette"


def camera_info_topic(camera_name: str) -> str:
    return f"/cameras/{camera_name}/camera_info"


GT_JOINT_STATES_TOPIC = "/ground_truth/joint_states"
GT_JOINTS_TOPIC = "/ground_truth/joints"
VOXELS_TOPIC = "/voxels"
JOINT_STATES_TOPIC = "/joint_states"
JOINTS_TOPIC = "/joints"
RIG_ATTACHMENT = "rig.yaml"

# When frames are carved again through a model's reference rig (voxpose_core.recarve):
# "auto" when the capturing rig has more cameras than the reference; "always"; "never".
RECARVE_POLICIES = ("auto", "always", "never")
# When a model's second stage corrects each pose from the hull (voxpose_core.refine): "auto"
# when the model has one; "never".
REFINE_POLICIES = ("auto", "never")
