"""The synthetic subject: an articulated body of ellipsoids on the canonical CMU skeleton.

Sun et al. (BMVC 2006, section 6) render "an articulated body model represented by ellipsoids and
spheres". Here every body segment is one solid ellipsoid

    { x : (x - c)^T A (x - c) <= 1 },      A = Q diag(1/a^2, 1/b^2, 1/d^2) Q^T,

whose long axis runs along the actual bone of the posed skeleton (joint to child joint, so the
body follows whatever bone lengths the motion has) and whose cross-section comes from
anthropometric proportions of the subject's height, so that a taller subject is also wider.
Torso segments, the head, the hands and the feet have elliptical cross-sections oriented by the
global rotation of a joint (a chest is wider left-right than front-back); the limbs are round.

Joint names are the canonical skeleton's (CMU converted by B. Hahne, "MotionBuilder-friendly"):
Hips, LHipJoint, LeftUpLeg, LeftLeg, LeftFoot, LeftToeBase, RHipJoint, RightUpLeg, ...,
LowerBack, Spine, Spine1, Neck, Neck1, Head, LeftShoulder, LeftArm, LeftForeArm, LeftHand,
LeftFingerBase, LeftHandIndex1, LThumb, RightShoulder, ..., RThumb, plus End Sites (named
``<parent>_End`` by :func:`standing_pose`; :func:`find_end_site` accepts the usual spellings).

Sources of the proportions (all as fractions of stature H, so they scale with height):

* Segment lengths, joint heights, shoulder/hip/foot breadths: Drillis & Contini (1966), as drawn
  in D. A. Winter, *Biomechanics and Motor Control of Human Movement*, 4th ed. (2009), Fig. 4.1:
  shoulder height 0.818H, chin 0.870H, hip (trochanter) 0.530H, knee 0.285H, ankle 0.039H,
  elbow 0.630H, wrist 0.485H, hand 0.108H, head (chin to crown) 0.130H, shoulder breadth
  0.259H, hip breadth 0.191H, foot length 0.152H, foot breadth 0.055H.
* Girths and depths that Fig. 4.1 lacks (chest/waist/buttock depth and breadth, head breadth and
  length, neck, upper arm, forearm, thigh and calf diameters, hand thickness): rounded means of
  the 1988 US Army anthropometric survey of men (ANSUR, Gordon et al. 1989, mean stature about
  1756 mm), divided by that stature, diameters taken as circumference / pi and then reduced a
  little where a segment's ellipsoid is widest at its middle rather than at the measured site.

With these numbers the summed ellipsoid volume of a 1.75 m subject is about 0.067 m^3 (a 70 kg
body at density ~1.05 kg/l has 0.067 m^3).

Rotation convention: ``rotations[f, j]`` maps the joint's local axes to the world (columns are the
local axes in world coordinates). At the rest pose of a BVH every joint's local frame is parallel
to the root's, so one local "left" and one local "up" axis serve every joint; they are detected
from the data (the hip vector and the spine in the Hips frame) unless given, so that either form
of the BVH -> world change of axes (``M @ R_bvh`` or ``M @ R_bvh @ M.T``) works.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import VoxposeError

# --------------------------------------------------------------------------- end sites
END_SITE_SPELLINGS = ("{p}_End", "{p}End", "{p}_end", "{p}_EndSite", "{p}EndSite", "{p}_Nub",
                      "{p}Nub", "{p}_Site", "{p}/End Site", "{p} End Site", "End Site {p}",
                      "{p}_End_Site", "{p}_tip", "{p}_Tip")


def find_end_site(index: dict, parent: str):
    """Index of the End Site of joint ``parent`` under any usual spelling, or None.

    Parameters
    ----------
    index : dict
        Joint name -> column index.
    parent : str
        The joint owning the End Site (e.g. ``"Head"``).
    """
    for pattern in END_SITE_SPELLINGS:
        j = index.get(pattern.format(p=parent))
        if j is not None:
            return j
    return None


# --------------------------------------------------------------------------- segment table
# A skeleton point is a tuple of fallback options, tried in order by _resolve: the mean of some
# joints, the End Site of a joint, or an extrapolation base + factor * (base - back).
def _J(*names):
    return ("mean", names)


def _E(parent):
    return ("end", parent)


def _X(base, back, factor):
    return ("extrap", base, back, factor)


@dataclass(frozen=True)
class Segment:
    """One ellipsoid of the body.

    The long axis runs from ``proximal`` to ``distal`` (each a tuple of point options), extended
    beyond the proximal end by ``ext_proximal * L + pad_proximal * H`` and beyond the distal end
    by ``ext_distal * L + pad_distal * H`` (L the bone length, H the height; negative values
    shorten). ``width`` and ``depth`` are full diameters as fractions of H: ``width`` along the
    joint ``frame``'s local ``ref`` axis ("left" or "up", made orthogonal to the bone), ``depth``
    along the third axis. With ``frame`` None the cross-section is round (width == depth).
    """

    name: str
    proximal: tuple
    distal: tuple
    width: float
    depth: float
    ext_proximal: float = 0.0
    ext_distal: float = 0.0
    pad_proximal: float = 0.0
    pad_distal: float = 0.0
    frame: str | None = None
    ref: str = "left"


def _limbs(side: str) -> list:
    """Arm and leg segments of one side ("Left" or "Right")."""
    s = side
    return [
        # Upper arm: deltoid/biceps girth ~ 0.06H (ANSUR biceps circumference ~ 0.19H).
        Segment(f"{s.lower()}_upper_arm", (_J(f"{s}Arm"),), (_J(f"{s}ForeArm"),),
                0.060, 0.060, ext_proximal=0.10, ext_distal=0.04),
        # Forearm: ANSUR forearm circumference ~0.165H -> 0.05H diameter at the widest.
        Segment(f"{s.lower()}_forearm", (_J(f"{s}ForeArm"),), (_J(f"{s}Hand"),),
                0.050, 0.050, ext_proximal=0.04, ext_distal=0.04),
        # Hand: Drillis hand length 0.108H; ANSUR hand breadth ~0.051H, thickness ~0.025H.
        # Flat: its thin axis is the hand's local "up" (palm down at the T-pose rest).
        Segment(f"{s.lower()}_hand", (_J(f"{s}Hand"),),
                (_E(f"{s}HandIndex1"), _X(f"{s}HandIndex1", f"{s}Hand", 0.8),
                 _X(f"{s}Hand", f"{s}ForeArm", 0.43)),
                0.025, 0.051, ext_proximal=0.0, ext_distal=0.0, frame=f"{s}Hand", ref="up"),
        # Thigh: ANSUR thigh circumference ~0.34H at the crotch -> 0.10H mean-ish diameter.
        Segment(f"{s.lower()}_thigh", (_J(f"{s}UpLeg"),), (_J(f"{s}Leg"),),
                0.100, 0.100, ext_proximal=0.10, ext_distal=0.04),
        # Shank: ANSUR calf circumference ~0.22H -> 0.07H, ellipsoid widest mid-shank: 0.065H.
        Segment(f"{s.lower()}_shank", (_J(f"{s}Leg"),), (_J(f"{s}Foot"),),
                0.065, 0.065, ext_proximal=0.04, ext_distal=0.04),
        # Foot: ankle to toe tip, heel behind the ankle; Drillis foot breadth 0.055H; thickness
        # ~ twice the ankle height 0.039H, reduced: 0.045H.
        Segment(f"{s.lower()}_foot", (_J(f"{s}Foot"),),
                (_E(f"{s}ToeBase"), _X(f"{s}ToeBase", f"{s}Foot", 0.5)),
                0.055, 0.045, ext_proximal=0.22, ext_distal=0.0, frame=f"{s}Foot", ref="left"),
    ]


SEGMENTS = (
    # Pelvis: from the hip joint centres up to the root, reaching down to the crotch (Drillis:
    # crotch ~0.47H vs trochanter 0.53H) and wider than the trochanters (hip breadth 0.191H);
    # buttock depth (ANSUR ~0.14H) front-back.
    Segment("pelvis", (_J("LeftUpLeg", "RightUpLeg"),), (_J("Hips"),), 0.200, 0.140,
            pad_proximal=0.060, pad_distal=0.020, frame="Hips"),
    # Abdomen: ANSUR waist breadth ~0.174H, waist depth ~0.126H.
    Segment("abdomen", (_J("LowerBack", "Hips"),), (_J("Spine"),), 0.170, 0.120,
            ext_proximal=0.30, ext_distal=0.30, frame="Spine"),
    # Chest, up to and over the shoulders: ANSUR chest breadth ~0.19H, chest depth ~0.138H.
    Segment("chest", (_J("Spine"),), (_J("Spine1"),), 0.200, 0.135,
            ext_proximal=0.0, ext_distal=0.60, frame="Spine1"),
    # Neck: ANSUR neck circumference ~0.22H -> 0.069H.
    Segment("neck", (_J("Neck"),), (_J("Neck1"),), 0.069, 0.069, ext_distal=0.30),
    # Head: chin to crown 0.130H (Drillis); ANSUR head breadth ~0.088H, head length ~0.112H,
    # so the head is deeper front-back than wide.
    Segment("head", (_J("Neck1"),), (_E("Head"), _X("Head", "Neck1", 1.04)), 0.088, 0.112,
            ext_proximal=-0.10, ext_distal=0.0, frame="Head"),
    *_limbs("Left"),
    *_limbs("Right"),
)


# --------------------------------------------------------------------------- helpers
def _unit(v: np.ndarray, eps: float = 1e-12):
    """Unit vectors along the last axis and their norms."""
    n = np.linalg.norm(v, axis=-1)
    return v / np.maximum(n, eps)[..., None], n


def _resolve(options: tuple, index: dict, positions: np.ndarray):
    """World positions (F, 3) of a skeleton point given by a tuple of fallback options."""
    for opt in options:
        kind = opt[0]
        if kind == "mean":
            idx = [index.get(n) for n in opt[1]]
            if all(i is not None for i in idx):
                return positions[:, idx].mean(axis=1)
        elif kind == "end":
            j = find_end_site(index, opt[1])
            if j is not None:
                return positions[:, j]
        elif kind == "extrap":
            _, base, back, factor = opt
            if base in index and back in index:
                b = positions[:, index[base]]
                return b + factor * (b - positions[:, index[back]])
    wanted = sorted({n for o in options for n in (o[1] if o[0] == "mean" else o[1:2])})
    raise VoxposeError(f"body model: the skeleton lacks joint(s) {', '.join(wanted)}")


def detect_local_axes(index: dict, positions: np.ndarray, rotations: np.ndarray):
    """Which joint-local axes point to the subject's left and up, from the Hips frame.

    The hip vector (LeftUpLeg - RightUpLeg) and the spine (Spine1 - Hips), expressed in the Hips
    frame and averaged over frames, pick the local axis (with sign) each is closest to.

    Returns
    -------
    left, up : ndarray of shape (3,)
        Signed local unit axes.
    """
    def pick(v_world, avoid=None):
        local = np.einsum("fji,fj->fi", rotations[:, index["Hips"]], _unit(v_world)[0])
        m = local.mean(axis=0)
        if avoid is not None:
            m[np.argmax(np.abs(avoid))] = 0.0
        k = int(np.argmax(np.abs(m)))
        e = np.zeros(3)
        e[k] = 1.0 if m[k] >= 0 else -1.0
        return e

    try:
        hips = positions[:, index["Hips"]]
        left = pick(positions[:, index["LeftUpLeg"]] - positions[:, index["RightUpLeg"]])
        top = index.get("Spine1", index.get("Neck", index.get("Spine")))
        up = pick(positions[:, top] - hips, avoid=left)
    except KeyError as e:
        raise VoxposeError(f"body model: the skeleton lacks joint {e.args[0]}") from None
    return left, up


def ellipsoid_matrices(axes: np.ndarray, semi: np.ndarray) -> np.ndarray:
    """Shape matrices A = Q diag(1/s^2) Q^T.

    Parameters
    ----------
    axes : ndarray of shape (..., 3, 3)
        Orthonormal principal axes as columns Q.
    semi : ndarray of shape (..., 3)
        Semi-axis lengths in metres.

    Returns
    -------
    A : ndarray of shape (..., 3, 3)
    """
    w = 1.0 / np.square(semi)
    return np.einsum("...ik,...k,...jk->...ij", axes, w, axes)


def ellipsoid_volumes(A: np.ndarray) -> np.ndarray:
    """Volumes 4/3 pi a b c = 4/3 pi det(A)^(-1/2), shape A.shape[:-2]."""
    return (4.0 / 3.0) * np.pi / np.sqrt(np.linalg.det(A))


def ellipsoid_extent(A: np.ndarray, direction) -> np.ndarray:
    """Half-extent sqrt(n^T A^-1 n) of each ellipsoid along unit ``direction`` (support function).

    Parameters
    ----------
    A : ndarray of shape (..., 3, 3)
    direction : array-like of shape (3,)

    Returns
    -------
    h : ndarray of shape A.shape[:-2]
    """
    n = np.asarray(direction, dtype=np.float64)
    n = n / np.linalg.norm(n)
    B = np.linalg.inv(A)
    return np.sqrt(np.einsum("i,...ij,j->...", n, B, n))


def points_inside(points: np.ndarray, centres: np.ndarray, A: np.ndarray) -> np.ndarray:
    """Which points lie inside any ellipsoid (one frame).

    Parameters
    ----------
    points : ndarray of shape (N, 3)
    centres : ndarray of shape (E, 3)
    A : ndarray of shape (E, 3, 3)

    Returns
    -------
    inside : ndarray of shape (N,), bool
    """
    points = np.asarray(points, dtype=np.float64)
    inside = np.zeros(len(points), dtype=bool)
    for c, a in zip(centres, A):  # a loop over ellipsoids keeps memory at O(N)
        d = points - c
        inside |= np.einsum("ni,ij,nj->n", d, a, d) <= 1.0
    return inside


# --------------------------------------------------------------------------- the model
class BodyModel:
    """The articulated body of ellipsoids.

    Parameters
    ----------
    height : float
        Subject stature in metres; every cross-section and pad scales with it.
    segments : sequence of Segment, optional
        The segment table (default :data:`SEGMENTS`, 17 ellipsoids).
    thickness : float
        Extra scale of every cross-section (1.0 = the tabulated proportions), for heavier or
        slimmer subjects.
    local_left, local_up : array-like of shape (3,), optional
        The joint-local axes pointing to the subject's left and up at the rest pose; detected
        from the data when omitted (see :func:`detect_local_axes`).
    """

    def __init__(self, height: float = 1.75, segments=None, thickness: float = 1.0,
                 local_left=None, local_up=None):
        if not height > 0:
            raise VoxposeError(f"body model: height must be positive, got {height}")
        self.height = float(height)
        self.segments = tuple(SEGMENTS if segments is None else segments)
        self.thickness = float(thickness)
        self.local_left = None if local_left is None else np.asarray(local_left, float)
        self.local_up = None if local_up is None else np.asarray(local_up, float)

    @property
    def names(self) -> tuple:
        """Ellipsoid names, in output order, length E."""
        return tuple(s.name for s in self.segments)

    def __len__(self) -> int:
        return len(self.segments)

    def ellipsoids(self, names, positions, rotations=None):
        """Ellipsoids of the posed body.

        Parameters
        ----------
        names : sequence of str, length J
            Joint names (canonical skeleton, End Sites included where available).
        positions : ndarray of shape (F, J, 3) or (J, 3)
            World joint positions in metres.
        rotations : ndarray of shape (F, J, 3, 3) or (J, 3, 3), optional
            World joint rotations (columns = local axes in world). Without them every joint is
            taken as unrotated (world-aligned, local left = +y, up = +z).

        Returns
        -------
        centres : ndarray of shape (F, E, 3)
        A : ndarray of shape (F, E, 3, 3)
            A point x is inside ellipsoid e iff (x - c)^T A (x - c) <= 1.
            With 2-D ``positions`` the leading F axis is dropped.
        """
        positions = np.asarray(positions, dtype=np.float64)
        single = positions.ndim == 2
        if single:
            positions = positions[None]
        F, J = positions.shape[:2]
        if len(names) != J:
            raise VoxposeError(f"body model: {len(names)} names for {J} joints")
        if rotations is None:
            rotations = np.broadcast_to(np.eye(3), (F, J, 3, 3))
            left_l, up_l = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])
        else:
            rotations = np.asarray(rotations, dtype=np.float64)
            if single:
                rotations = rotations[None]
            index = {n: i for i, n in enumerate(names)}
            left_l, up_l = self.local_left, self.local_up
            if left_l is None or up_l is None:
                dl, du = detect_local_axes(index, positions, rotations)
                left_l = dl if left_l is None else left_l
                up_l = du if up_l is None else up_l
        index = {n: i for i, n in enumerate(names)}
        H, k = self.height, self.thickness
        E = len(self.segments)
        centres = np.empty((F, E, 3))
        A = np.empty((F, E, 3, 3))
        for e, seg in enumerate(self.segments):
            p0 = _resolve(seg.proximal, index, positions)
            p1 = _resolve(seg.distal, index, positions)
            c, Q, semi = _segment_frame(seg, p0, p1, index, rotations, left_l, up_l, H, k)
            centres[:, e] = c
            A[:, e] = ellipsoid_matrices(Q, semi)
        if single:
            return centres[0], A[0]
        return centres, A

    def volume(self, names=None, positions=None, rotations=None) -> float:
        """Analytic body volume in m^3: the sum of the ellipsoid volumes 4/3 pi a b c.

        Overlaps at the joints are counted twice (a few per cent of the total). Without a pose,
        the volume of :func:`standing_pose` at this model's height.
        """
        if positions is None:
            names, positions, rotations = standing_pose(self.height)
        _, A = self.ellipsoids(names, positions, rotations)
        vol = ellipsoid_volumes(A)  # (F, E) or (E,)
        return float(vol.reshape(-1, vol.shape[-1])[0].sum())


def _segment_frame(seg: Segment, p0, p1, index, rotations, left_l, up_l, H, k):
    """Centre (F,3), principal axes (F,3,3) and semi-axes (F,3) of one segment's ellipsoid."""
    F = p0.shape[0]
    u, L = _unit(p1 - p0)
    # A (near) zero-length bone, e.g. a skeleton whose root sits on the hip joints: fall back on
    # the frame's up axis (or world up) so the ellipsoid keeps a sensible orientation.
    short = L < 1e-6
    if np.any(short):
        if seg.frame is not None and seg.frame in index:
            fallback = rotations[:, index[seg.frame]] @ up_l
        else:
            fallback = np.broadcast_to([0.0, 0.0, 1.0], (F, 3))
        u = np.where(short[:, None], fallback, u)
    start = p0 - u * (seg.ext_proximal * L + seg.pad_proximal * H)[..., None]
    end = p1 + u * (seg.ext_distal * L + seg.pad_distal * H)[..., None]
    centre = 0.5 * (start + end)
    half_len = np.maximum(0.5 * np.einsum("fi,fi->f", end - start, u), 1e-3 * H)
    # Cross-section axes: the reference local axis of the frame joint, made orthogonal to the
    # bone; if it is (nearly) along the bone, the other local axis takes over.
    if seg.frame is not None and seg.frame in index:
        R = rotations[:, index[seg.frame]]
        ref_l, other_l = (left_l, up_l) if seg.ref == "left" else (up_l, left_l)
        r = R @ ref_l
        r_other = R @ other_l
    else:
        r = np.broadcast_to([0.0, 1.0, 0.0], (F, 3)).copy()
        r_other = np.broadcast_to([0.0, 0.0, 1.0], (F, 3)).copy()
    e1 = r - np.einsum("fi,fi->f", r, u)[:, None] * u
    e1n = np.linalg.norm(e1, axis=1)
    alt = r_other - np.einsum("fi,fi->f", r_other, u)[:, None] * u
    e1 = np.where((e1n < 0.2)[:, None], alt, e1)
    e1 = _unit(e1)[0]
    e2 = np.cross(u, e1)
    Q = np.stack([u, e1, e2], axis=-1)  # columns: long axis, ref axis, third axis
    semi = np.stack([half_len,
                     np.full(F, 0.5 * seg.width * H * k),
                     np.full(F, 0.5 * seg.depth * H * k)], axis=-1)
    return centre, Q, semi


# --------------------------------------------------------------------------- a standing subject
# Canonical joints in BVH order with their parents (End Sites named "<parent>_End").
CANONICAL_PARENTS = {
    "Hips": None, "LHipJoint": "Hips", "LeftUpLeg": "LHipJoint", "LeftLeg": "LeftUpLeg",
    "LeftFoot": "LeftLeg", "LeftToeBase": "LeftFoot", "LeftToeBase_End": "LeftToeBase",
    "RHipJoint": "Hips", "RightUpLeg": "RHipJoint", "RightLeg": "RightUpLeg",
    "RightFoot": "RightLeg", "RightToeBase": "RightFoot", "RightToeBase_End": "RightToeBase",
    "LowerBack": "Hips", "Spine": "LowerBack", "Spine1": "Spine", "Neck": "Spine1",
    "Neck1": "Neck", "Head": "Neck1", "Head_End": "Head",
    "LeftShoulder": "Spine1", "LeftArm": "LeftShoulder", "LeftForeArm": "LeftArm",
    "LeftHand": "LeftForeArm", "LeftFingerBase": "LeftHand", "LeftHandIndex1": "LeftFingerBase",
    "LeftHandIndex1_End": "LeftHandIndex1", "LThumb": "LeftHand", "LThumb_End": "LThumb",
    "RightShoulder": "Spine1", "RightArm": "RightShoulder", "RightForeArm": "RightArm",
    "RightHand": "RightForeArm", "RightFingerBase": "RightHand",
    "RightHandIndex1": "RightFingerBase", "RightHandIndex1_End": "RightHandIndex1",
    "RThumb": "RightHand", "RThumb_End": "RThumb",
}


def standing_pose(height: float = 1.75, arms: str = "down"):
    """A standing canonical skeleton built from Drillis & Contini proportions.

    Subject at the origin facing +x (REP 103: left is +y, up is +z), soles at z = 0, every joint
    unrotated (world-aligned frames). Heights (fractions of H, Winter 2009 Fig. 4.1): ankle
    0.039, knee 0.285, hip joint 0.530, shoulder 0.818, elbow 0.630, wrist 0.485, fingertips
    0.377, crown 1.0; the root and spine joints are placed as in the CMU skeleton (root about
    0.07H above the hip joints, Spine1 just below the shoulders, Neck1 at the chin).

    Parameters
    ----------
    height : float
    arms : {"down", "tpose"}

    Returns
    -------
    names : tuple of str, length J
    positions : ndarray of shape (1, J, 3)
    rotations : ndarray of shape (1, J, 3, 3)
    """
    H = float(height)
    p = {}
    p["Hips"] = p["LHipJoint"] = p["RHipJoint"] = p["LowerBack"] = (0.0, 0.0, 0.600)
    p["Spine"] = (0.0, 0.0, 0.690)
    p["Spine1"] = p["Neck"] = p["LeftShoulder"] = p["RightShoulder"] = (0.0, 0.0, 0.780)
    p["Neck1"] = (0.0, 0.0, 0.850)
    p["Head"] = (0.0, 0.0, 0.910)
    p["Head_End"] = (0.0, 0.0, 1.000)
    for s, y in (("Left", 1.0), ("Right", -1.0)):
        t = s[0]
        p[f"{s}UpLeg"] = (0.0, 0.050 * y, 0.530)
        p[f"{s}Leg"] = (0.0, 0.050 * y, 0.285)
        p[f"{s}Foot"] = (0.0, 0.050 * y, 0.039)
        # Ball of the foot ~0.48 foot length ahead of the ankle, toe tip ~0.75 (foot 0.152H).
        p[f"{s}ToeBase"] = (0.073, 0.050 * y, 0.012)
        p[f"{s}ToeBase_End"] = (0.114, 0.050 * y, 0.010)
        sh = 0.115  # glenohumeral joint ~ 0.115H lateral (biacromial breadth 0.259H)
        if arms == "tpose":
            p[f"{s}Arm"] = (0.0, sh * y, 0.818)
            p[f"{s}ForeArm"] = (0.0, (sh + 0.188) * y, 0.818)
            p[f"{s}Hand"] = (0.0, (sh + 0.333) * y, 0.818)
            p[f"{s}HandIndex1"] = (0.0, (sh + 0.393) * y, 0.818)
            p[f"{s}HandIndex1_End"] = (0.0, (sh + 0.441) * y, 0.818)
        else:
            # Arms hanging, a little abducted so that they clear the chest ellipsoid.
            p[f"{s}Arm"] = (0.0, sh * y, 0.818)
            p[f"{s}ForeArm"] = (0.0, (sh + 0.030) * y, 0.630)
            p[f"{s}Hand"] = (0.0, (sh + 0.050) * y, 0.485)
            p[f"{s}HandIndex1"] = (0.0, (sh + 0.055) * y, 0.425)
            p[f"{s}HandIndex1_End"] = (0.0, (sh + 0.058) * y, 0.377)
        p[f"{s}FingerBase"] = p[f"{s}Hand"]
        p[f"{t}Thumb"] = p[f"{s}Hand"]
        p[f"{t}Thumb_End"] = p[f"{s}HandIndex1"]
    names = tuple(CANONICAL_PARENTS)
    positions = np.array([p[n] for n in names], dtype=np.float64)[None] * H
    rotations = np.broadcast_to(np.eye(3), (1, len(names), 3, 3)).copy()
    return names, positions, rotations
