"""Exceptions with messages that name the culprit (file, camera, field)."""


class VoxposeError(Exception):
    """Base class: the CLI prints ``voxpose: <message>`` and exits non-zero, no traceback."""


class BVHError(VoxposeError):
    """A BVH file that cannot be read, or a skeleton no family map knows."""


class UnknownSkeletonError(BVHError):
    """The joint names match no supported skeleton family."""


class RigError(VoxposeError):
    """A rig/calibration file that is missing keys or is geometrically invalid."""


class BagError(VoxposeError):
    """A bag that is missing, truncated, lacks the rig attachment or has an unknown schema."""


class ModelError(VoxposeError):
    """A model file of the wrong version, with missing arrays, or damaged."""


class OutputError(VoxposeError):
    """An output file that cannot be created or written (unwritable path, disk full)."""
