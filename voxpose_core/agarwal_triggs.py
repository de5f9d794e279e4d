"""The peer the paper compares against: Agarwal and Triggs (CVPR 2004; PAMI 2006).

Pose from ONE camera's silhouette, no voxels:

silhouette --cv2.findContours--> contour points (``n_points`` ~ 400, evenly spaced along the
edges) --:func:`shape_contexts`--> 2D shape contexts (5 log-radial x 12 angular = 60 bins)
--k-means soft votes (:class:`~voxpose_core.kmeans_features.KMeansFeatures`, 100 centres)-->
histogram (100, sums to 1) --MVRVM (:mod:`voxpose_core.mvrvm`, Gaussian kernel, width by
validation on held-out trials)--> pose PCA codes (:mod:`voxpose_core.pose_pca`) --> 42 angles.

The targets, the pose PCA, the regressor and the metrics are the project's, so the numbers
compare with ``voxpose evaluate`` one for one (Sun et al. 2006, Table 1, second row).

Contour sampling
    Every contour of the silhouette (``cv2.RETR_LIST``: the outer boundary and the boundaries
    of holes, e.g. between the legs, which are edges of the silhouette too) with every boundary
    pixel (``CHAIN_APPROX_NONE``), concatenated; ``n_points`` positions evenly spaced in arc
    length over their total length pick the nearest following boundary pixel. No Python loop
    over points: one ``searchsorted``.

2D shape context (Belongie, Malik and Puzicha 2002, as Agarwal and Triggs use it)
    At every sampled point i, a histogram of the positions of the other points j relative to
    it: radial bins log-spaced between ``r_inner * s`` and ``r_outer * s`` and ``n_theta``
    angular bins over 360 degrees, with ``s`` the mean distance between pairs of distinct
    sampled points of that silhouette. Relative positions make it translation invariant and
    ``s`` makes it invariant to uniform scale (exactly, up to round-off at bin edges). The angle
    is measured in the image (from +x, the image's right, towards +y, down): deliberately NOT
    rotation invariant, as for the paper (the body's orientation is what is being estimated).

    Support: point j votes at i if and only if ``j != i`` and ``d_ij <= r_outer * s``; points
    closer than ``r_inner * s`` go to the innermost radial bin (as Belongie et al.'s code does).
    Hard votes: each supported point adds exactly 1, so a descriptor sums to the number of
    other points in its support. Bin (i_r, i_t) is column ``i_r * n_theta + i_t``.

Root position (only for ``mpjpe_mm``; Agarwal and Triggs recover joint angles only)
    A scale-invariant descriptor carries no depth. With the camera's calibration the root is
    placed geometrically: the ray through the lowest silhouette pixel meets the floor (z = 0)
    at the feet; the silhouette's centroid ray is cut by the vertical plane through that floor
    point facing the camera (:func:`locate_root`); the median training offset between that point and the true root (``root_offset_``, world
    frame) is added. Joint positions are the forward kinematics of the estimated angles at the
    training subjects' median height (``subject_height_``): a single uncalibrated-for-size
    silhouette cannot tell a tall subject far away from a short one close by.

Choices
    ``r_outer = 3`` (Belongie et al. use 2): on held-out training trials of a walking subset
    (24 bags, width search as below) 3 gave 7.35 degrees mean RMS, 2 gave 8.48. The
    histogram is :class:`~voxpose_core.kmeans_features.KMeansFeatures` (k-means++, each
    descriptor's unit vote shared by its 5 nearest centres with Gaussian weights, width the
    RMS distance to the nearest centre); k-means runs on ``kmeans_samples`` descriptors drawn
    evenly from all training frames. The kernel width is validated as in
    ``pipeline.PoseEstimator`` (whole trials held out) but each validation fit sees at most
    ``val_train_frames`` frames, to keep training near ten minutes on two shared cores.
    Only the Gaussian kernel is implemented (the papers' linear-kernel variant is not).

Known weakness (the peer's, not hidden)
    One silhouette is the same for a pose and its mirror image seen from behind (front/back
    with left/right swapped), and the sign of the heading relative to the camera is not
    observable from it: the regressor averages or picks between the two, and the heading error
    shows it (``heading_rms_deg``).

Command line::

    python -m voxpose_core.agarwal_triggs train --bag build/dataset/train/*.mcap --out M.npz
    python -m voxpose_core.agarwal_triggs evaluate --model M.npz --bag B.mcap [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from .errors import ModelError, VoxposeError

MODEL_FORMAT = "voxpose-agarwal-triggs"
MODEL_VERSION = 1
# Frames per block of soft votes (the k-means distances of 16 x 400 descriptors at once).
_BATCH = 16
EVALUATE_KEYS = ("frames", "mean_rms_deg", "per_joint_rms_deg", "heading_rms_deg",
                 "torso_rotation_rms_deg", "mpjpe_mm", "fps")

__all__ = ["AgarwalTriggs", "contour_points", "shape_contexts", "silhouette_geometry",
           "locate_root", "read_bag", "train_from_bags", "evaluate_bag", "main"]


# ----------------------------------------------------------------------------- numerics
def contour_points(silhouette, n_points: int = 400):
    """``n_points`` edge points of a silhouette, evenly spaced along its contours.

    Parameters
    ----------
    silhouette : ndarray (H, W), uint8 or bool; non-zero is the person.
    n_points : int

    Returns
    -------
    ndarray (n_points, 2) float64, pixel (x, y) of boundary pixels, or None when the
    silhouette is empty.
    """
    import cv2

    mask = (np.asarray(silhouette) != 0).astype(np.uint8)
    found = cv2.findContours(mask, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    contours = found[-2]  # OpenCV 3 returns (image, contours, hierarchy), 4 and 5 two values
    if not contours:
        return None
    pts = [c.reshape(-1, 2).astype(np.float64) for c in contours]
    xy = np.concatenate(pts)
    # Arc length: within a contour the steps to the next pixel (closing the loop), so each
    # pixel owns the segment that starts at it; no length is spent jumping between contours.
    seg = np.concatenate([np.linalg.norm(np.roll(p, -1, axis=0) - p, axis=1) for p in pts])
    seg = np.where(seg > 0, seg, 1.0)  # a one-pixel contour still gets a share
    ends = np.cumsum(seg)
    at = (np.arange(n_points) + 0.5) * (ends[-1] / n_points)
    return xy[np.minimum(np.searchsorted(ends, at, side="right"), len(xy) - 1)]


def shape_contexts(points, n_r: int = 5, n_theta: int = 12, r_inner: float = 0.125,
                   r_outer: float = 3.0, scale=None, return_scale: bool = False):
    """2D shape contexts of point sets (see the module docstring for the definition).

    Parameters
    ----------
    points : ndarray (P, 2) or (F, P, 2): one or F point sets of P points each.
    n_r, n_theta : int, radial and angular bins.
    r_inner, r_outer : float, radial range in units of the scale.
    scale : float or ndarray (F,), optional. Default: the mean distance between pairs of
        distinct points of each set.
    return_scale : bool, also return the scale used.

    Returns
    -------
    ndarray (P, n_r * n_theta) or (F, P, n_r * n_theta) float64 vote counts
    (and the scale, (F,) or a float).
    """
    pts = np.asarray(points, dtype=np.float64)
    single = pts.ndim == 2
    if single:
        pts = pts[None]
    if pts.ndim != 3 or pts.shape[-1] != 2 or pts.shape[1] < 2:
        raise ValueError(f"expected points of shape (P, 2) or (F, P, 2), P >= 2, got {np.shape(points)}")
    if not 0 < r_inner < r_outer:
        raise ValueError(f"need 0 < r_inner < r_outer, got {r_inner}, {r_outer}")
    F, P, _ = pts.shape
    dx = pts[:, None, :, 0] - pts[:, :, None, 0]        # (F, i, j): x_j - x_i
    dy = pts[:, None, :, 1] - pts[:, :, None, 1]
    dist = np.sqrt(dx * dx + dy * dy)
    if scale is None:
        s = dist.sum(axis=(1, 2)) / (P * (P - 1))       # mean over ordered pairs i != j
    else:
        s = np.broadcast_to(np.asarray(scale, dtype=np.float64), (F,)).copy()
    if not np.all(s > 0):
        raise ValueError("a point set has zero scale (all its points coincide)")
    rel = dist / s[:, None, None]
    inside = rel <= r_outer
    inside[:, np.arange(P), np.arange(P)] = False       # a point does not vote for itself
    # radial bin: how many of the inner log-spaced edges r_inner (r_outer / r_inner)^(k / n_r),
    # k = 1 .. n_r - 1, the distance reaches (closer than r_inner: bin 0)
    edges = r_inner * (r_outer / r_inner) ** (np.arange(1, n_r) / n_r)
    ir = np.searchsorted(edges, rel[inside], side="right")
    theta = np.mod(np.arctan2(dy[inside], dx[inside]), 2 * np.pi)
    it = np.minimum((theta * (n_theta / (2 * np.pi))).astype(np.int64), n_theta - 1)
    nb = n_r * n_theta
    owner = np.broadcast_to(np.arange(F * P).reshape(F, P, 1), inside.shape)[inside]
    desc = np.bincount(owner * nb + ir * n_theta + it, minlength=F * P * nb)
    desc = desc.astype(np.float64).reshape(F, P, nb)
    if single:
        return (desc[0], float(s[0])) if return_scale else desc[0]
    return (desc, s) if return_scale else desc


def silhouette_geometry(silhouette):
    """What :func:`locate_root` needs of a silhouette: (centroid u, v, lowest u, v) pixels.

    Returns ndarray (4,) float64, NaN for an empty silhouette. The lowest pixel is the mean
    column of the lowest foreground row, at the row's lower edge (v + 0.5).
    """
    mask = np.asarray(silhouette) != 0
    rows = np.flatnonzero(mask.any(axis=1))
    if not len(rows):
        return np.full(4, np.nan)
    v, u = np.nonzero(mask)
    low = rows[-1]
    return np.array([u.mean(), v.mean(), np.flatnonzero(mask[low]).mean(), low + 0.5])


def _pixel_rays(camera, uv):
    """Rays through pixels ``uv`` (N, 2), lens undone: optical-frame (z = 1) and world (N, 3)."""
    K = camera.K
    yn = (uv[:, 1] - K[1, 2]) / K[1, 1]
    xn = (uv[:, 0] - K[0, 2] - K[0, 1] * yn) / K[0, 0]
    x, y = camera.undistort_normalized(xn, yn)
    ray_cam = np.stack([x, y, np.ones_like(x)], axis=1)   # optical frame, unit depth
    return ray_cam, ray_cam @ camera.R                     # and in the world, R^T ray


def locate_root(camera, geometry):
    """Geometric root estimate (N, 3) from :func:`silhouette_geometry` rows (N, 4).

    The ray through the lowest pixel meets the floor z = 0 at G (the feet); the centroid
    pixel's ray is cut by the vertical plane through G facing the camera (normal: the
    horizontal direction from the camera centre to G), i.e. the body is taken to stand
    upright over its feet. NaN where the silhouette was empty or the floor ray does not go
    down.
    """
    g = np.atleast_2d(np.asarray(geometry, dtype=np.float64))
    out = np.full((len(g), 3), np.nan)
    ok = np.all(np.isfinite(g), axis=1)
    if not ok.any():
        return out
    C = camera.centre
    _, w_low = _pixel_rays(camera, g[ok, 2:4])
    _, w_c = _pixel_rays(camera, g[ok, 0:2])
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = -C[2] / w_low[:, 2]                        # C + lam w on z = 0
        G = C + lam[:, None] * w_low
        h = (G - C) * [1.0, 1.0, 0.0]
        h /= np.linalg.norm(h, axis=1, keepdims=True)
        mu = np.einsum("nk,nk->n", G - C, h) / np.einsum("nk,nk->n", w_c, h)
        X = C + mu[:, None] * w_c
    X[~((lam > 0) & (mu > 0))] = np.nan
    out[ok] = X
    return out


# ----------------------------------------------------------------------------- estimator
class AgarwalTriggs:
    """Single-silhouette pose regression (Agarwal and Triggs 2004/2006) on the project's targets.

    Parameters
    ----------
    n_points : int, contour points per silhouette (about 400 in the paper).
    n_r, n_theta, r_inner, r_outer : the 2D shape context (:func:`shape_contexts`).
    n_clusters : int, k-means centres = histogram length (100).
    n_neighbors : int, nearest centres sharing each descriptor's soft vote.
    kmeans_samples : int, descriptors (drawn evenly from all training frames) k-means runs on.
    pose_variance, encoding : the pose PCA (eq. 1; ``pose_pca.PosePCA``).
    width_factors : kernel widths to validate, times the median distance between histograms.
    max_train_frames : frames the final MVRVM is fitted on (evenly spaced), like the main model.
    val_train_frames : frames each validation MVRVM is fitted on (the training side of the
        held-out-trials split), fewer to keep the width search inside the time budget.
    mvrvm_tol, mvrvm_max_iter : passed to ``MVRVM``.
    camera : str or None, the rig camera used; None: the first camera of the training rig.
    seed : int.

    Attributes (after ``fit``)
    --------------------------
    features_ : KMeansFeatures;  pose_pca_ : PosePCA;  regressor_ : MVRVM;  width_ : float
    validation_ : list of dict, the width search;  n_train_ : int, frames the MVRVM saw
    mean_angles_ : ndarray (42,), the training mean pose (PCA mean decoded): the answer for a
        frame without a silhouette
    camera_ : str;  root_offset_ : ndarray (3,);  subject_height_ : float (metres)
    """

    def __init__(self, n_points=400, n_r=5, n_theta=12, r_inner=0.125, r_outer=3.0,
                 n_clusters=100, n_neighbors=5, kmeans_samples=100_000, pose_variance=0.90,
                 encoding="torso6d", width_factors=(0.5, 1.0), max_train_frames=3000,
                 val_train_frames=1000, mvrvm_tol=1e-2, mvrvm_max_iter=10000, camera=None,
                 seed=0):
        self.n_points = n_points
        self.n_r = n_r
        self.n_theta = n_theta
        self.r_inner = r_inner
        self.r_outer = r_outer
        self.n_clusters = n_clusters
        self.n_neighbors = n_neighbors
        self.kmeans_samples = kmeans_samples
        self.pose_variance = pose_variance
        self.encoding = encoding
        self.width_factors = tuple(float(w) for w in width_factors)
        self.max_train_frames = max_train_frames
        self.val_train_frames = val_train_frames
        self.mvrvm_tol = mvrvm_tol
        self.mvrvm_max_iter = mvrvm_max_iter
        self.camera = camera
        self.seed = seed

    # ---- parameters
    _PARAMS = ("n_points", "n_r", "n_theta", "r_inner", "r_outer", "n_clusters", "n_neighbors",
               "kmeans_samples", "pose_variance", "encoding", "width_factors",
               "max_train_frames", "val_train_frames", "mvrvm_tol", "mvrvm_max_iter", "camera",
               "seed")

    def get_params(self) -> dict:
        p = {k: getattr(self, k) for k in self._PARAMS}
        p["width_factors"] = list(p["width_factors"])
        return p

    def _check_params(self):
        for k in ("n_points", "n_r", "n_theta", "n_clusters", "n_neighbors", "kmeans_samples",
                  "max_train_frames", "val_train_frames"):
            if int(getattr(self, k)) < 1:
                raise ValueError(f"{k} must be >= 1, got {getattr(self, k)!r}")
        if self.n_points < 2:
            raise ValueError("n_points must be >= 2")
        if not 0 < self.r_inner < self.r_outer:
            raise ValueError(f"need 0 < r_inner < r_outer, got {self.r_inner}, {self.r_outer}")
        if not self.width_factors or min(self.width_factors) <= 0:
            raise ValueError("width_factors must be positive")

    # ---- stages
    def contours(self, silhouettes):
        """(N, n_points, 2) contour samples and (N,) mask of non-empty silhouettes."""
        out = np.zeros((len(silhouettes), self.n_points, 2))
        ok = np.zeros(len(silhouettes), dtype=bool)
        for k, s in enumerate(silhouettes):  # one cv2 call per image; the rest is vectorized
            p = contour_points(s, self.n_points)
            if p is not None:
                out[k], ok[k] = p, True
        return out, ok

    def descriptors(self, points):
        """(F, n_points, n_r n_theta) shape contexts of contour samples (F, n_points, 2)."""
        return shape_contexts(points, self.n_r, self.n_theta, self.r_inner, self.r_outer)

    def _batches(self, points):
        """(start, descriptors of ``_BATCH`` frames): computed a frame at a time (the pair
        arrays of one frame stay in cache, twice as fast as larger stacks), voted in blocks."""
        for a in range(0, len(points), _BATCH):
            yield a, np.stack([self.descriptors(p) for p in points[a:a + _BATCH]])

    def histograms(self, points):
        """(F, n_clusters) soft-vote histograms (each sums to 1) of contour samples."""
        self._check_fitted(features_only=True)
        points = np.asarray(points, dtype=np.float64)
        out = np.empty((len(points), self.features_.n_clusters))
        for a, D in self._batches(points):
            f, P, d = D.shape
            idx = np.repeat(np.arange(f), P)
            out[a:a + f] = self.features_.transform_sets(D.reshape(-1, d), idx, n_frames=f)
        return out

    # ---- training
    def fit(self, silhouettes, angles, groups=None, log=None):
        """Learn from silhouettes (N images of the one camera) and their angles (N, 42)."""
        pts, ok = self.contours(silhouettes)
        if not ok.all():
            raise ValueError(f"{int((~ok).sum())} empty silhouette(s) in the training set")
        return self.fit_contours(pts, angles, groups=groups, log=log)

    def fit_contours(self, points, angles, groups=None, log=None):
        """Learn from contour samples (N, n_points, 2) and angles (N, 42) radians.

        ``groups`` (N,): the trial of each frame; the kernel width is validated on whole
        held-out trials (``pipeline._holdout_groups``), never on neighbouring frames.
        """
        from .kmeans_features import KMeansFeatures
        from .mvrvm import MVRVM, median_distance
        from .pipeline import _angle_error, _cap, _holdout_groups
        from .pose_pca import PosePCA

        log = log or (lambda *a: None)
        self._check_params()
        t0 = time.perf_counter()
        points = np.asarray(points, dtype=np.float64)
        angles = np.asarray(angles, dtype=np.float64)
        N = len(points)
        if points.shape[1:] != (self.n_points, 2) or angles.shape != (N, 42):
            raise ValueError(f"expected points (N, {self.n_points}, 2) and angles (N, 42), got "
                             f"{points.shape} and {angles.shape}")
        rng = np.random.default_rng(self.seed)
        # k-means on descriptors drawn evenly from every training frame
        per = min(max(1, int(np.ceil(self.kmeans_samples / N))), int(self.n_points))
        sample = []
        for a, D in self._batches(points):
            # min(per, n_points) distinct points of each frame, drawn at random
            pick = np.argsort(rng.random((len(D), self.n_points)), axis=1)[:, :per]
            sample.append(np.take_along_axis(D, pick[:, :, None], axis=1).reshape(-1, D.shape[-1]))
        sample = np.concatenate(sample)
        if len(sample) > self.kmeans_samples:
            sample = sample[rng.choice(len(sample), self.kmeans_samples, replace=False)]
        self.features_ = KMeansFeatures(n_clusters=self.n_clusters, n_neighbors=self.n_neighbors,
                                        random_state=self.seed).fit(sample)
        t1 = time.perf_counter()
        X = self.histograms(points)
        t2 = time.perf_counter()
        log(f"  k-means: {self.n_clusters} centres on {len(sample)} shape contexts "
            f"({t1 - t0:.0f} s); histograms of {N} frames ({t2 - t1:.0f} s)")

        self.pose_pca_ = PosePCA(variance=self.pose_variance, encoding=self.encoding).fit(angles)
        Y = self.pose_pca_.transform(angles)
        self.mean_angles_ = self.pose_pca_.inverse_transform(np.zeros((1, Y.shape[1])))[0]
        log(f"  pose PCA: M={self.pose_pca_.n_components_} components")

        groups = np.asarray(groups) if groups is not None else np.arange(N) // 50
        med = median_distance(X, seed=self.seed)
        widths = [f * med for f in self.width_factors]
        self.validation_ = []
        if len(widths) > 1:
            val = _holdout_groups(groups, rng)
            trs = _cap(np.flatnonzero(~val), int(self.val_train_frames), rng)
            for w in widths:
                m = MVRVM(width=w, tol=self.mvrvm_tol, max_iter=self.mvrvm_max_iter).fit(X[trs], Y[trs])
                err = _angle_error(self, m.predict(X[val]), angles[val])
                self.validation_.append({"width": float(w), "val_mean_rms_deg": err,
                                         "n_relevance": int(m.n_relevance_),
                                         "n_train": int(len(trs)), "n_val": int(val.sum())})
                log(f"  width {w:.4g}: validation mean RMS {err:.2f} deg on {int(val.sum())} "
                    f"held-out frames, {m.n_relevance_} relevance vectors of {len(trs)}")
            self.width_ = min(self.validation_, key=lambda r: r["val_mean_rms_deg"])["width"]
        else:
            self.width_ = widths[0]
        keep = _cap(np.arange(N), int(self.max_train_frames), rng)
        self.regressor_ = MVRVM(width=self.width_, tol=self.mvrvm_tol,
                                max_iter=self.mvrvm_max_iter).fit(X[keep], Y[keep])
        self.n_train_ = int(len(keep))
        # defaults for the root placement (train_from_bags learns them from the bags)
        self.camera_ = self.camera if self.camera is not None else ""
        self.root_offset_ = np.zeros(3)
        self.subject_height_ = 1.75
        self.fit_seconds_ = time.perf_counter() - t0
        log(f"  MVRVM: {self.regressor_.n_relevance_} relevance vectors of {len(keep)} "
            f"({100 * self.regressor_.n_relevance_ / len(keep):.0f} %), width {self.width_:.4g}; "
            f"fit {self.fit_seconds_:.0f} s")
        return self

    # ---- inference
    def _check_fitted(self, features_only=False):
        if not hasattr(self, "features_" if features_only else "regressor_"):
            raise ModelError("the Agarwal-Triggs estimator is not trained (no model loaded)")

    def predict_contours(self, points, valid=None):
        """Angles (N, 42) radians from contour samples; frames not ``valid`` get the mean pose."""
        self._check_fitted()
        points = np.asarray(points, dtype=np.float64)
        valid = np.ones(len(points), bool) if valid is None else np.asarray(valid, bool)
        out = np.repeat(self.mean_angles_[None], len(points), axis=0)
        if valid.any():
            Y = self.regressor_.predict(self.histograms(points[valid]))
            out[valid] = self.pose_pca_.inverse_transform(Y)
        return out

    def predict(self, silhouettes):
        """Angles (N, 42) radians from silhouettes of the model's camera."""
        pts, ok = self.contours(silhouettes)
        return self.predict_contours(pts, ok)

    def joint_positions(self, angles, camera, geometry):
        """World joint positions (N, 14, 3): FK at ``subject_height_`` from the geometric root."""
        from .pipeline import _JointChain
        from .retarget import canonical_template

        self._check_fitted()
        root = locate_root(camera, geometry) + self.root_offset_
        bad = ~np.all(np.isfinite(root), axis=1)
        if bad.any():  # no silhouette (or no floor ray): the median of the other frames
            root[bad] = np.median(root[~bad], axis=0) if (~bad).any() else self.root_offset_
        chain = self.__dict__.get("_chain")
        if chain is None:
            chain = self.__dict__["_chain"] = _JointChain(canonical_template())
        h = np.full(len(angles), self.subject_height_)
        return chain.positions(np.asarray(angles, dtype=np.float64), root, h)

    # ---- model files
    def save(self, path):
        """Write a versioned ``.npz`` model (no pickles), atomically."""
        from .pipeline import _features_to_arrays

        self._check_fitted()
        arrays = {
            "format": np.array(MODEL_FORMAT), "version": np.array(MODEL_VERSION),
            "params_json": np.array(json.dumps(self.get_params())),
            "validation_json": np.array(json.dumps(getattr(self, "validation_", []))),
            "width": np.array(self.width_), "n_train": np.array(self.n_train_),
            "mean_angles": self.mean_angles_, "camera": np.array(self.camera_),
            "root_offset": self.root_offset_, "subject_height": np.array(self.subject_height_),
            "train_seconds": np.array(float(getattr(self, "train_seconds_", np.nan))),
        }
        arrays.update(_features_to_arrays(self.features_))
        arrays.update(self.pose_pca_.to_arrays())
        arrays.update(self.regressor_.to_arrays(include_sigma=False))
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".partial.npz")
        np.savez_compressed(tmp, **arrays)
        tmp.replace(path)
        return path

    @classmethod
    def load(cls, path) -> "AgarwalTriggs":
        """Read and validate a model file; any problem is a ModelError naming the file."""
        from types import SimpleNamespace

        from .pipeline import _features_from_arrays, model_read_error, read_regression

        path = Path(path)
        if not path.is_file():
            raise ModelError(f"{path}: no such model file")
        try:
            with np.load(path, allow_pickle=False) as z:
                a = {k: z[k] for k in z.files}
        except Exception as exc:  # zipfile, CRC, pickle refused, truncated ...
            raise ModelError(f"{path}: not a readable model file ({type(exc).__name__}: {exc})")
        if str(a.get("format", "")) != MODEL_FORMAT:
            raise ModelError(f"{path}: not a {MODEL_FORMAT} file")
        if "version" not in a or int(a["version"]) != MODEL_VERSION:
            raise ModelError(f"{path}: model format version {a.get('version')} "
                             f"(this voxpose reads version {MODEL_VERSION})")
        try:
            params = json.loads(str(a["params_json"]))
            unknown = sorted(set(params) - set(cls._PARAMS))
            if unknown:
                raise ModelError(f"{path}: unknown parameter(s) {', '.join(unknown)}")
            est = cls(**params)
            est._check_params()
            est.features_ = _features_from_arrays(
                SimpleNamespace(features="kmeans", n_components=est.n_clusters), a)
            est.features_.n_neighbors = est.n_neighbors
            read_regression(est, a)
            est.mean_angles_ = np.asarray(a["mean_angles"], dtype=np.float64)
            est.camera_ = str(a["camera"])
            est.root_offset_ = np.asarray(a["root_offset"], dtype=np.float64)
            est.subject_height_ = float(a["subject_height"])
            est.train_seconds_ = float(a["train_seconds"])
        except Exception as exc:
            raise model_read_error(path, exc) from None
        M = est.pose_pca_.n_components_
        R = est.regressor_
        nb = est.n_r * est.n_theta
        checks = [
            (est.features_.cluster_centers_.shape == (est.n_clusters, nb),
             f"k-means centres {est.features_.cluster_centers_.shape}, expected ({est.n_clusters}, {nb})"),
            (R.weights_.shape == (M, 1 + R.n_relevance_),
             f"regressor weights {R.weights_.shape}, expected ({M}, {1 + R.n_relevance_})"),
            (R.relevance_X_.shape == (R.n_relevance_, est.n_clusters),
             f"relevance vectors {R.relevance_X_.shape}, expected ({R.n_relevance_}, {est.n_clusters})"),
            (est.mean_angles_.shape == (42,), "mean_angles is not 42 angles"),
            (est.root_offset_.shape == (3,), "root_offset is not a 3-vector"),
            (est.width_ > 0 and est.subject_height_ > 0, "non-positive width or height"),
        ]
        for good, problem in checks:
            if not good:
                raise ModelError(f"{path}: {problem}")
        finite = [est.features_.cluster_centers_, R.weights_, R.relevance_X_, est.mean_angles_,
                  est.root_offset_, est.pose_pca_.components_, est.pose_pca_.mean_]
        if not all(np.all(np.isfinite(x)) for x in finite):
            raise ModelError(f"{path}: arrays hold NaN or infinite values")
        est.source_ = str(path)
        return est


# ----------------------------------------------------------------------------- bags
def read_bag(path, camera=None, n_points=400):
    """One camera's frames of a bag.

    Returns a dict: ``camera`` (name), ``cam`` (the Camera), ``stamps`` (F,), ``points``
    (F, n_points, 2), ``valid`` (F,) non-empty silhouettes, ``geometry`` (F, 4), ``angles``
    (F, 42) or None, ``joints`` (F, 14, 3) or None, ``seconds``.
    """
    from .bag import BagReader

    t0 = time.perf_counter()
    reader = BagReader(str(path))
    rig = reader.rig()
    name = camera if camera else rig.names[0]
    if name not in rig:
        raise VoxposeError(f"{path}: the rig has no camera {name!r} (it has {', '.join(rig.names)})")
    stamps, pts, ok, geo, ang, jts = [], [], [], [], [], []
    for fr in reader.frames(cameras=[name]):
        sil = fr.silhouettes.get(name)
        if sil is None:
            continue
        p = contour_points(sil, n_points)
        stamps.append(fr.stamp_ns)
        pts.append(p if p is not None else np.zeros((n_points, 2)))
        ok.append(p is not None)
        geo.append(silhouette_geometry(sil))
        ang.append(fr.gt_angles)
        jts.append(fr.gt_joints)
    if not stamps:
        raise VoxposeError(f"{path}: no frames of camera {name}")
    has_a = all(a is not None for a in ang)
    has_j = all(j is not None for j in jts)
    return {"path": str(path), "camera": name, "cam": rig[name],
            "stamps": np.asarray(stamps, dtype=np.int64), "points": np.stack(pts),
            "valid": np.asarray(ok), "geometry": np.stack(geo),
            "angles": np.stack(ang) if has_a else None, "joints": np.stack(jts) if has_j else None,
            "seconds": time.perf_counter() - t0}


def _read_job(args):
    return read_bag(*args)


def _read_bags(paths, camera, n_points, workers):
    jobs = [(str(p), camera, n_points) for p in paths]
    if workers <= 1 or len(jobs) == 1:
        return [_read_job(j) for j in jobs]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(_read_job, jobs))


def train_from_bags(paths, estimator: AgarwalTriggs | None = None, workers=2, log=print):
    """Read the chosen camera of every bag and fit; learn the root placement too."""
    from .pipeline import _true_height

    est = estimator or AgarwalTriggs()
    t0 = time.perf_counter()
    bags = _read_bags(paths, est.camera, est.n_points, workers)
    cams = {b["camera"] for b in bags}
    if len(cams) != 1:
        raise VoxposeError(f"training bags use different cameras: {sorted(cams)}")
    first = bags[0]["cam"]
    for b in bags[1:]:
        c = b["cam"]
        if not (np.allclose(c.K, first.K) and np.allclose(c.R, first.R) and np.allclose(c.t, first.t)):
            raise VoxposeError(f"{b['path']}: camera {c.name} differs from the first bag's: "
                               "a single-view regressor is tied to one viewpoint")
    trials = sorted({Path(b["path"]).stem.split("_yaw")[0] for b in bags})
    pts, ang, grp, geo, roots, heights = [], [], [], [], [], []
    for b in bags:
        if b["angles"] is None or b["joints"] is None:
            raise VoxposeError(f"{b['path']}: no ground truth to train on")
        v = b["valid"]
        pts.append(b["points"][v])
        ang.append(b["angles"][v])
        grp.append(np.full(int(v.sum()), trials.index(Path(b["path"]).stem.split("_yaw")[0])))
        geo.append(b["geometry"][v])
        roots.append(b["joints"][v, 0])
        heights.append(_true_height(b["joints"][v]))
    n_empty = sum(int((~b["valid"]).sum()) for b in bags)
    N = sum(len(p) for p in pts)
    log(f"agarwal_triggs train: {N} frames of camera {first.name} from {len(bags)} bags read "
        f"in {time.perf_counter() - t0:.0f} s ({n_empty} empty silhouettes skipped)")
    if N < 2:
        raise VoxposeError("no frames to train on")
    est.camera = first.name
    est.fit_contours(np.concatenate(pts), np.concatenate(ang), np.concatenate(grp), log=log)
    est.camera_ = first.name
    est_root = locate_root(first, np.concatenate(geo))
    resid = np.concatenate(roots) - est_root
    est.root_offset_ = np.nanmedian(resid, axis=0) if np.isfinite(resid).any() else np.zeros(3)
    est.subject_height_ = float(np.median(np.concatenate(heights)))
    est.train_seconds_ = time.perf_counter() - t0
    log(f"  root offset {np.round(est.root_offset_, 3).tolist()} m, subject height "
        f"{est.subject_height_:.3f} m; total {est.train_seconds_:.0f} s")
    return est


def evaluate_bag(est: AgarwalTriggs, path) -> dict:
    """The contract's metrics (as ``voxpose evaluate``) of the model on a bag."""
    from .metrics import angle_metrics, mpjpe_mm

    t0 = time.perf_counter()
    b = read_bag(path, est.camera_ or None, est.n_points)
    if b["angles"] is None:
        raise VoxposeError(f"{path}: no /ground_truth/joint_states to evaluate against")
    angles = est.predict_contours(b["points"], b["valid"])
    joints = est.joint_positions(angles, b["cam"], b["geometry"])
    seconds = time.perf_counter() - t0
    out = {"frames": int(len(angles))}
    out.update(angle_metrics(angles, b["angles"]))
    out["mpjpe_mm"] = float(mpjpe_mm(joints, b["joints"])) if b["joints"] is not None else None
    out["fps"] = float(len(angles) / seconds)
    out["camera"] = b["camera"]
    out["empty_silhouettes"] = int((~b["valid"]).sum())
    return out


# ----------------------------------------------------------------------------- commands
def _parser():
    p = argparse.ArgumentParser(prog="python -m voxpose_core.agarwal_triggs",
                                description="Agarwal-Triggs single-silhouette baseline")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    t = sub.add_parser("train", help="learn from bags with ground truth")
    t.add_argument("--bag", nargs="+", required=True)
    t.add_argument("--out", required=True)
    t.add_argument("--camera", default=None, help="rig camera (default: the first)")
    t.add_argument("--workers", type=int, default=2, help="processes reading bags")
    t.add_argument("--max-train-frames", type=int, default=3000)
    t.add_argument("--val-train-frames", type=int, default=1000,
                   help="frames each validation MVRVM is fitted on")
    t.add_argument("--width-factors", default="0.5,1.0",
                   help="kernel widths to validate, times the median distance (comma list)")
    e = sub.add_parser("evaluate", help="score a model on a bag with ground truth")
    e.add_argument("--model", required=True)
    e.add_argument("--bag", required=True)
    e.add_argument("--json", action="store_true")
    return p


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.command == "train":
            try:
                factors = tuple(float(w) for w in args.width_factors.split(","))
            except ValueError:
                raise VoxposeError(f"--width-factors wants numbers, got {args.width_factors!r}")
            est = AgarwalTriggs(camera=args.camera, max_train_frames=args.max_train_frames,
                                val_train_frames=args.val_train_frames, width_factors=factors)
            est = train_from_bags(args.bag, est, workers=args.workers)
            out = est.save(args.out)
            print(f"agarwal_triggs train: wrote {out} ({out.stat().st_size / 1e6:.1f} MB) in "
                  f"{est.train_seconds_:.0f} s; {est.regressor_.n_relevance_} relevance vectors "
                  f"of {est.n_train_}")
        else:
            est = AgarwalTriggs.load(args.model)
            r = evaluate_bag(est, args.bag)
            if args.json:
                print(json.dumps({k: r[k] for k in EVALUATE_KEYS}))
            else:
                print(f"agarwal_triggs evaluate: {args.bag} (camera {r['camera']}): "
                      f"{r['frames']} frames, mean RMS {r['mean_rms_deg']:.2f} deg, heading "
                      f"{r['heading_rms_deg']:.2f} deg, torso rotation "
                      f"{r['torso_rotation_rms_deg']:.2f} deg, MPJPE {r['mpjpe_mm']:.0f} mm, "
                      f"{r['fps']:.0f} frames/s")
    except VoxposeError as exc:
        print(f"agarwal_triggs {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
