"""Refining a regressed pose against the hull it came from: pose-indexed hull features.

The MVRVM maps a whole frame's feature vector to a pose, so a test pose that no training pose
resembles is blended from examples and misses (docs/RESULTS.md: the nearest-pose floor). A
second stage looks at the hull *where the estimate puts the body*: points laid out along and
around every bone of the estimated skeleton (:class:`PoseIndexedPoints`), at each point the
signed distance to the hull's boundary (:func:`hull_signed_distance`: negative inside, in voxels,
truncated), and a regressor from those distances to the correction of the pose (the residual of
the 42 angles and of the root, :class:`PoseRefiner`). An arm estimated too low finds hull above
its upper ring and none below; the correction is local to the bone, so it is learned from many
varied examples rather than from the test pose's neighbours -- the idea of cascaded pose
regression (Dollar, Welinder and Perona, CVPR 2010: features indexed by the current estimate,
a regressor of its error), not in Sun et al. 2006.

The points follow the estimated joint frames (forward kinematics of the template), so they turn
with a limb's twist as well as its direction. Everything is vectorized over frames and points:
one KD-tree of the hull's boundary voxels per frame, one query for all points.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.spatial import cKDTree

from .errors import ModelError

# Bones (BVH joint a, BVH joint b): a's position to b's, in the frame of b's parent, which is
# rigid with both for every pair here (tests/test_refine.py). The 13 edges of the 14 contract
# joints, then the hands, feet and head, whose directions carry the wrist, ankle and neck angles.
BONES = (
    ("Hips", "Neck"),
    ("Neck", "LeftArm"), ("LeftArm", "LeftForeArm"), ("LeftForeArm", "LeftHand"),
    ("Neck", "RightArm"), ("RightArm", "RightForeArm"), ("RightForeArm", "RightHand"),
    ("Hips", "LeftUpLeg"), ("LeftUpLeg", "LeftLeg"), ("LeftLeg", "LeftFoot"),
    ("Hips", "RightUpLeg"), ("RightUpLeg", "RightLeg"), ("RightLeg", "RightFoot"),
    ("LeftHand", "LeftHandIndex1"), ("RightHand", "RightHandIndex1"),
    ("LeftFoot", "LeftToeBase"), ("RightFoot", "RightToeBase"),
    ("Neck", "Head"),
)
FRACTIONS = (0.1, 0.3, 0.5, 0.7, 0.9, 1.1)   # along a bone, from a (0) to b (1)
RADII = (0.03, 0.06, 0.10)                    # rings around it, times the subject's height
TORSO_RADII = (0.06, 0.12, 0.18)              # the Hips -> Neck bone: the trunk is wider
N_AROUND = 8                                  # points per ring
CLIP = 6.0                                    # distances truncated at this many voxels


class PoseIndexedPoints:
    """World points laid out on the bones of poses of the template skeleton.

    Parameters
    ----------
    skeleton : Skeleton
        The estimator's template (cmu_mb); every joint of :data:`BONES` must be in it.

    ``points(angles, root, heights)`` gives (F, P, 3): per bone (in :data:`BONES` order), per
    fraction along it, the point on the bone and then ``N_AROUND`` points on each ring.
    """

    def __init__(self, skeleton):
        from .pipeline import _JointChain

        missing = sorted({j for ab in BONES for j in ab} - set(skeleton.names))
        if missing:
            raise ModelError(f"refine: the template lacks the joints {missing}")
        extra = tuple(dict.fromkeys(j for ab in BONES for j in ab))
        self.chain = _JointChain(skeleton, extra=extra)
        parents = np.asarray(skeleton.parents)
        self.a = [skeleton.index(a) for a, _ in BONES]
        self.b = [skeleton.index(b) for _, b in BONES]
        self.frame = [int(parents[b]) for b in self.b]
        # bone vectors and ring axes in the frame joint's axes, from the rest pose (BVH units)
        rest, _ = self.chain.transforms_bvh(np.zeros((1, 42)), None)
        d = np.stack([rest[b][0] - rest[a][0] for a, b in zip(self.a, self.b)])  # (B, 3)
        u = d / np.linalg.norm(d, axis=1, keepdims=True)
        ref = np.where(np.abs(u[:, [1]]) > 0.9, [[0.0, 0.0, 1.0]], [[0.0, 1.0, 0.0]])
        e1 = np.cross(u, ref)
        e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
        e2 = np.cross(u, e1)
        t = np.asarray(FRACTIONS)
        phi = 2 * np.pi * np.arange(N_AROUND) / N_AROUND
        ring = np.cos(phi)[None, :, None] * e1[:, None] + np.sin(phi)[None, :, None] * e2[:, None]
        radii = np.array([TORSO_RADII if ab == ("Hips", "Neck") else RADII for ab in BONES])
        unit = self.chain.unit  # template height in BVH units
        axial = t[None, :, None] * d[:, None]                                   # (B, T, 3)
        around = (axial[:, :, None, None] + radii[:, None, :, None, None] * unit
                  * ring[:, None, None])                                        # (B, T, R, N, 3)
        B, T = len(BONES), len(t)
        self.local = np.concatenate([axial[:, :, None], around.reshape(B, T, -1, 3)],
                                    axis=2).reshape(B, -1, 3)                   # (B, K, 3)
        self.n_points = self.local.shape[0] * self.local.shape[1]

    def points(self, angles, root, heights) -> np.ndarray:
        angles = np.atleast_2d(np.asarray(angles, dtype=np.float64))
        root = np.atleast_2d(np.asarray(root, dtype=np.float64))
        heights = np.atleast_1d(np.asarray(heights, dtype=np.float64))
        from .motion import bvh_to_world_points

        pos, rot = self.chain.transforms_bvh(angles, root, heights)
        P = np.stack([pos[a] for a in self.a], axis=1)                          # (F, B, 3)
        R = np.stack([rot[f] for f in self.frame], axis=1)                      # (F, B, 3, 3)
        pts = P[:, :, None] + np.einsum("fbij,bkj->fbki", R, self.local)       # (F, B, K, 3)
        scale = heights / self.chain.unit
        return bvh_to_world_points(pts.reshape(len(angles), -1, 3)) * scale[:, None, None]


class HullDistance:
    """Truncated signed distance to a carved hull's boundary, at any points.

    The boundary is the occupied voxels with an empty 6-neighbour; the distance of a point is
    to the nearest boundary voxel centre, in voxels, negative where the point's voxel is
    occupied, truncated at ``clip``. One KD-tree per grid, one query for all points.
    """

    def __init__(self, grid, clip: float = CLIP):
        self.origin = np.asarray(grid.origin, dtype=np.float64)
        self.l = float(grid.voxel_size)
        self.clip = float(clip)
        from .surface import occupied_box

        occ = grid.occupancy
        self.occ = occ
        box = occupied_box(occ)
        if box is None:
            self.tree = None
            return
        lo = np.array([b.start for b in box])
        sub = np.pad(occ[box], 1)
        c = sub[1:-1, 1:-1, 1:-1]
        interior = (c & sub[:-2, 1:-1, 1:-1] & sub[2:, 1:-1, 1:-1] & sub[1:-1, :-2, 1:-1]
                    & sub[1:-1, 2:, 1:-1] & sub[1:-1, 1:-1, :-2] & sub[1:-1, 1:-1, 2:])
        boundary = np.argwhere(c & ~interior) + lo
        self.tree = cKDTree(boundary.astype(np.float64))

    def __call__(self, points) -> np.ndarray:
        p = (np.asarray(points, dtype=np.float64) - self.origin) / self.l  # voxel units
        shape = p.shape[:-1]
        p = p.reshape(-1, 3)
        if self.tree is None:
            return np.full(shape, self.clip, dtype=np.float32)
        d, _ = self.tree.query(p, distance_upper_bound=self.clip)
        d = np.minimum(d, self.clip)
        v = np.rint(p).astype(np.int64)
        inb = np.all((v >= 0) & (v < np.array(self.occ.shape)), axis=1)
        inside = np.zeros(len(p), dtype=bool)
        inside[inb] = self.occ[v[inb, 0], v[inb, 1], v[inb, 2]]
        return np.where(inside, -d, d).astype(np.float32).reshape(shape)


def hull_features(grid, sampler: PoseIndexedPoints, angles, root, heights) -> np.ndarray:
    """(F, P) signed distances of one grid's hull at the points of F poses."""
    return HullDistance(grid)(sampler.points(angles, root, heights))


class CompactHull:
    """A carved frame kept for refinement: the occupied box of its grid, bits packed.

    A training set holds one per frame (a few KB each), so the refiner is trained on the
    frames' hulls without keeping their grids. ``occupancy``, ``origin`` and ``voxel_size``
    are those of a :class:`~voxpose_core.grid.VoxelGrid` of the box (:class:`HullDistance`
    takes either).
    """

    __slots__ = ("origin", "voxel_size", "shape", "bits")

    def __init__(self, origin, voxel_size, shape, bits):
        self.origin = np.asarray(origin, dtype=np.float64)
        self.voxel_size = float(voxel_size)
        self.shape = tuple(int(s) for s in shape)
        self.bits = bits

    @classmethod
    def of(cls, grid) -> "CompactHull":
        from .surface import occupied_box

        box = occupied_box(grid.occupancy)
        if box is None:
            return cls(grid.origin, grid.voxel_size, (1, 1, 1), np.packbits([False]))
        lo = np.array([b.start for b in box])
        crop = grid.occupancy[box]
        return cls(np.asarray(grid.origin) + lo * grid.voxel_size, grid.voxel_size,
                   crop.shape, np.packbits(crop, axis=None))

    @property
    def occupancy(self) -> np.ndarray:
        n = int(np.prod(self.shape))
        return np.unpackbits(self.bits, count=n).astype(bool).reshape(self.shape)

    def __getstate__(self):
        return (self.origin, self.voxel_size, self.shape, self.bits)

    def __setstate__(self, s):
        self.origin, self.voxel_size, self.shape, self.bits = s


class PoseRefiner:
    """Pose-indexed hull features -> the correction of a pose (its 42 angles and its root).

    The features are standardised, projected on their first ``n_components`` principal
    directions, and regressed by an MVRVM (module ``mvrvm``, the pose regressor's algorithm)
    with a Gaussian kernel of ``width_factor`` times the median distance between projected
    training features. Targets: the wrapped angle residuals (42, radians) and the root's
    residual divided by the skeleton's height (3).

    Parameters
    ----------
    n_components : int
    width_factor : float
    max_candidates : int or None
        MVRVM candidate centres (``MVRVM.max_candidates``).
    rtol : float or None
        MVRVM stopping rule (``MVRVM.rtol``).
    seed : int
    """

    def __init__(self, n_components: int = 128, width_factor: float = 0.5,
                 max_candidates: int | None = 3000, rtol: float | None = 1e-5, seed: int = 0):
        self.n_components = int(n_components)
        self.width_factor = float(width_factor)
        self.max_candidates = max_candidates
        self.rtol = rtol
        self.seed = int(seed)

    def fit(self, X, Y) -> "PoseRefiner":
        from .mvrvm import MVRVM, median_distance

        X = np.asarray(X, dtype=np.float64)
        Y = np.asarray(Y, dtype=np.float64)
        if X.ndim != 2 or Y.ndim != 2 or len(X) != len(Y) or len(X) < 2:
            raise ValueError(f"refiner: expected X (N, P) and Y (N, 45), got {X.shape}, {Y.shape}")
        self.mean_ = X.mean(axis=0)
        self.scale_ = X.std(axis=0) + 1e-3
        Z = (X - self.mean_) / self.scale_
        step = max(1, len(Z) // 20000)  # the directions from at most ~20,000 rows
        _, _, Vt = np.linalg.svd(Z[::step], full_matrices=False)
        # the file keeps the directions in float32: the model in memory (and fitted) is it
        self.basis_ = Vt[:min(self.n_components, len(Vt))].T.astype(np.float32).astype(np.float64)
        P = Z @ self.basis_
        self.width_ = self.width_factor * median_distance(P, seed=self.seed)
        self.regressor_ = MVRVM(width=self.width_, max_candidates=self.max_candidates,
                                rtol=self.rtol).fit(P, Y)
        R = self.regressor_  # the file keeps the centres in float32: the model in memory is it
        R.relevance_X_ = R.relevance_X_.astype(np.float32).astype(np.float64)
        return self

    def transform(self, X) -> np.ndarray:
        return ((np.asarray(X, dtype=np.float64) - self.mean_) / self.scale_) @ self.basis_

    def predict(self, X) -> np.ndarray:
        """(N, P) features -> (N, 45) corrections."""
        return self.regressor_.predict(self.transform(X))

    def to_arrays(self) -> dict:
        a = {"refine_mean": self.mean_, "refine_scale": self.scale_,
             "refine_basis": self.basis_.astype(np.float32)}
        a.update(self.regressor_.to_arrays(prefix="refine_mvrvm_", include_sigma=False))
        a["refine_mvrvm_relevance_X"] = a["refine_mvrvm_relevance_X"].astype(np.float32)
        return a

    @classmethod
    def from_arrays(cls, a, n_points: int, n_outputs: int = 45,
                    source: str = "model") -> "PoseRefiner":
        """Inverse of :meth:`to_arrays`; a missing array is a KeyError naming it, arrays that
        disagree a ModelError naming ``source``."""
        from .mvrvm import MVRVM

        r = cls()
        r.mean_ = np.asarray(a["refine_mean"], dtype=np.float64)
        r.scale_ = np.asarray(a["refine_scale"], dtype=np.float64)
        r.basis_ = np.asarray(a["refine_basis"], dtype=np.float64)
        r.regressor_ = MVRVM.from_arrays(a, prefix="refine_mvrvm_")
        r.width_ = r.regressor_.width_
        if r.mean_.shape != (n_points,) or r.scale_.shape != (n_points,) or \
                r.basis_.ndim != 2 or r.basis_.shape[0] != n_points:
            raise ModelError(f"{source}: refiner arrays disagree with its {n_points} hull "
                             "features")
        if not np.all(r.scale_ > 0):
            raise ModelError(f"{source}: refiner feature scales must be positive")
        R = r.regressor_
        if R.weights_.shape[0] != n_outputs or (R.n_relevance_ and
                                                 R.relevance_X_.shape[1] != r.basis_.shape[1]):
            raise ModelError(f"{source}: refiner regressor shapes disagree with "
                             f"{r.basis_.shape[1]} inputs and {n_outputs} outputs")
        r.n_components = r.basis_.shape[1]
        return r


def wrap(a):
    """Angles wrapped into (-pi, pi]."""
    return np.angle(np.exp(1j * np.asarray(a, dtype=np.float64)))


def refinement_pairs(hulls, sampler: PoseIndexedPoints, angles, roots, heights, est_angles,
                     est_roots, n_perturbations: int = 3, deg: float = 8.0,
                     root_m: float = 0.03, rng=None, progress=None):
    """Training pairs for :class:`PoseRefiner`: per frame the features at the first stage's
    estimate and at ``n_perturbations`` perturbations of the true pose (Gaussian, ``deg``
    degrees per angle, ``root_m`` metres on the root), each with the residual that would
    correct it. Returns X (N (1 + n), P) float32 and Y (N (1 + n), 45)."""
    rng = np.random.default_rng(0) if rng is None else rng
    F = len(hulls)
    n = int(n_perturbations)
    X = np.empty((F * (1 + n), sampler.n_points), dtype=np.float32)
    Y = np.empty((F * (1 + n), 45))
    for i in range(F):  # per frame: one KD-tree, every pose's points in one query
        a = np.vstack([est_angles[i][None],
                       angles[i] + rng.normal(0.0, np.radians(deg), (n, 42))])
        r = np.vstack([est_roots[i][None], roots[i] + rng.normal(0.0, root_m, (n, 3))])
        h = np.full(1 + n, heights[i])
        s = slice(i * (1 + n), (i + 1) * (1 + n))
        X[s] = HullDistance(hulls[i])(sampler.points(a, r, h))
        Y[s, :42] = wrap(angles[i] - a)
        Y[s, 42:] = (roots[i] - r) / heights[i]
        if progress is not None:
            progress(1)
    return X, Y
