"""The estimator pipeline (Sun et al. 2006, Fig. 1) and its commands.

occupancy grid --surface.py--> surface + basis voxels --shape_context.py--> 3DSC (B x 200)
--mppca.py (eq. 5) or kmeans_features.py--> feature x (K) --mvrvm.py (eqs. 2-3)--> pose PCA
codes (M) --pose_pca.py (eq. 1)--> 42 angles --FK of the template skeleton--> 14 joints.

One :class:`PoseEstimator` serves ``voxpose train``, ``estimate``, ``evaluate`` and the live
estimator node. Besides the pose codes, the regressor predicts where the root (hips) sits relative
to the centroid of the voxels, in units of the subject height, so that joint positions are
world positions.
"""

from __future__ import annotations

import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np

from . import names
from .errors import ModelError, VoxposeError

MODEL_FORMAT = "voxpose-model"
MODEL_VERSION = 1
DEFAULT_MODEL = Path(__file__).resolve().parent / "data" / "models" / "default.npz"


@dataclass
class EstimatorConfig:
    """Hyper-parameters; the paper's values are the defaults."""

    features: str = "mppca"          # "mppca" (section 5) or "kmeans" (Agarwal & Triggs)
    n_components: int = 200          # K
    n_latent: int = 10               # q of each PPCA
    mppca_max_iter: int = 60
    mppca_tol: float = 1e-4
    max_descriptors: int = 350_000   # descriptors kept (the paper: ~350,000 of 1,744 frames)
    em_samples: int = 100_000        # EM runs on this subset, then full steps on all kept
    float32: bool = True             # the projection product in float32 (mppca.py Notes)
    em_full_every: int = 5           # a full E-step every n iterations, sparse ones between
    n_basis: int = 200               # basis voxels per frame
    r_max_factor: float = 1.0 / 3.0  # R_max = h/3
    r_min_factor: float = 2.0        # R_min = 2 l
    n_r: int = 4
    n_e: int = 5
    n_a: int = 10
    soft: bool = True
    divisions: float = 60.0          # l = h / 60, so h = 60 l
    pose_variance: float = 0.90      # eq. 1
    encoding: str = "torso6d"
    keep_torso: bool = False
    width_factors: tuple = (0.5, 0.75, 1.0)  # kernel widths, times the median distance
    max_train_frames: int = 3000
    mvrvm_tol: float = 1e-2
    mvrvm_max_iter: int = 10000
    mvrvm_rtol: float | None = None          # MVRVM rtol: stop when no step gains this share
    mvrvm_max_candidates: int | None = None  # MVRVM max_candidates: basis centres considered
    seed: int = 0
    turns: int = 1                   # quarter-turn hypotheses at test time: 1, 2 or 4 (TURNS)
    moments: float = 0.0             # MPPCA latent moments beside eq. 5, this weight (MomentMap);
                                     # 0: eq. 5 alone, the paper's feature
    moment_components: int = 0       # PCA of the moments to this many (0: all K q)
    occupancy: float = 0.0           # the body-centred occupancy histogram beside them, this
                                     # weight (OccupancyMap; 0: none, the paper)
    occupancy_components: int = 0    # PCA of the histogram to this many (0: all its cells)
    refine: bool = False             # a second stage: pose-indexed hull features -> the pose's
                                     # correction (module refine; not in the paper)
    refine_components: int = 128     # its PCA of the hull features
    refine_width: float = 0.5        # its kernel width, times the median distance
    refine_candidates: int = 3000    # its MVRVM candidate centres
    refine_perturbations: int = 3    # training poses per frame beside the first stage's: the
    refine_perturbation_deg: float = 8.0  # truth perturbed by this many degrees per angle
    refine_perturbation_m: float = 0.03   # and this many metres on the root
    refine_iterations: int = 1       # corrections applied in turn, each from the hull at the
                                     # pose the one before gave
    refine_folds: int = 0            # the first stage's estimates it is trained at: 0 in-sample
                                     # (the model's own), k >= 2 cross-fitted, each trial's
                                     # frames by a regressor fitted without a k-th of the trials

    @classmethod
    def from_dict(cls, d: dict, source="config") -> "EstimatorConfig":
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise VoxposeError(f"{source}: unknown estimator parameter(s): {', '.join(unknown)}")
        d = dict(d)
        if "width_factors" in d:
            d["width_factors"] = tuple(float(w) for w in d["width_factors"])
        cfg = cls(**d)
        cfg.check(source)
        return cfg

    def check(self, source="config"):
        if self.features not in ("mppca", "kmeans"):
            raise VoxposeError(f"{source}: features must be 'mppca' or 'kmeans', got {self.features!r}")
        for k in ("n_components", "n_latent", "n_basis", "n_r", "n_e", "n_a", "max_train_frames"):
            if int(getattr(self, k)) < 1:
                raise VoxposeError(f"{source}: {k} must be >= 1")
        if int(self.turns) not in TURNS:
            raise VoxposeError(f"{source}: turns must be one of {sorted(TURNS)}, got {self.turns}")
        if not 0 < self.pose_variance <= 1:
            raise VoxposeError(f"{source}: pose_variance must be in (0, 1]")
        if not float(self.moments) >= 0 or int(self.moment_components) < 0:
            raise VoxposeError(f"{source}: moments and moment_components must be >= 0")
        if not float(self.occupancy) >= 0 or int(self.occupancy_components) < 0:
            raise VoxposeError(f"{source}: occupancy and occupancy_components must be >= 0")
        if int(self.refine_components) < 1 or not float(self.refine_width) > 0 or \
                int(self.refine_candidates) < 1 or int(self.refine_perturbations) < 0 or \
                int(self.refine_iterations) < 1 or \
                not float(self.refine_perturbation_deg) >= 0 or \
                not float(self.refine_perturbation_m) >= 0 or \
                int(self.refine_folds) < 0 or int(self.refine_folds) == 1:
            raise VoxposeError(f"{source}: refine_components, refine_width, "
                               "refine_candidates and refine_iterations must be positive, "
                               "the perturbations >= 0, refine_folds 0 or at least 2")
        if float(self.moments) > 0 and self.features != "mppca":
            raise VoxposeError(f"{source}: moments are MPPCA statistics: they need "
                               f"features 'mppca', not {self.features!r}")


# ----------------------------------------------------------------------------- features
def _pca_basis(Z: np.ndarray, mean: np.ndarray, n_components: int):
    """The first ``n_components`` principal directions of the rows of ``Z`` about ``mean`` as
    columns, rounded to float32 (what a model file keeps), or None when they would be all of
    them (``n_components`` 0 or at least the dimension)."""
    m = Z.shape[1] if n_components == 0 else min(n_components, *Z.shape)
    if m >= Z.shape[1]:
        return None
    _, _, Vt = np.linalg.svd(Z - mean, full_matrices=False)
    return Vt[:m].T.astype(np.float32).astype(np.float64)


def _centred_projection(Z: np.ndarray, mean: np.ndarray, basis) -> np.ndarray:
    """Rows of ``Z`` centred on ``mean`` and projected on ``basis`` (None: not projected)."""
    P = np.asarray(Z, dtype=np.float64) - mean
    return P if basis is None else P @ basis


def _map_arrays(prefix: str, mean, basis, scale) -> dict:
    """A centred, projected and scaled map's arrays in a model file (no basis: a 0 x 0 one)."""
    basis = np.zeros((0, 0)) if basis is None else basis
    return {f"{prefix}_mean": mean, f"{prefix}_basis": basis.astype(np.float32),
            f"{prefix}_scale": np.array(scale)}


def _read_map_arrays(a, prefix: str, dim: int, what: str):
    """``(mean, basis or None, scale)`` of :func:`_map_arrays` read back, checked against the
    input dimension ``dim`` (``what`` names the map and the dimension in the error)."""
    mean = np.asarray(a[f"{prefix}_mean"], dtype=np.float64)
    basis = np.asarray(a[f"{prefix}_basis"], dtype=np.float64)
    if mean.shape != (dim,) or basis.ndim != 2 or (basis.size and basis.shape[0] != dim):
        raise ModelError(f"{what} = {dim}: mean {mean.shape}, basis {basis.shape}")
    return mean, (basis if basis.size else None), float(a[f"{prefix}_scale"])


class MomentMap:
    """MPPCA statistics of a frame -> its feature vector, when the latent moments are used.

    The input rows are ``MPPCA.transform_sets(..., moments=True)``: eq. 5's K responsibilities,
    then the K q latent first moments. The output keeps the responsibilities as they are and
    appends the moments, centred on their training mean, reduced by PCA to ``n_components``
    directions (0: all) and scaled so that their mean norm over the training frames is
    ``weight`` times that of the responsibilities: the Gaussian kernel of the MVRVM sees both.

    Why (measured, docs/RESULTS.md): the responsibilities of 200-dimensional descriptors are
    nearly hard (mean largest 0.99), so eq. 5 is a histogram that tells which components a
    frame's descriptors fall in, not where in them; the moments add where.

    Attributes
    ----------
    mean_ : ndarray (K q,)
    basis_ : ndarray (K q, m), float32-exact (stored in float32), or None (all K q kept)
    scale_ : float
    n_features_ : int, K + m
    """

    def __init__(self, n_components_mixture: int, weight: float = 1.0, n_components: int = 0):
        self.K = int(n_components_mixture)
        self.weight = float(weight)
        self.n_components = int(n_components)

    def fit(self, S: np.ndarray) -> "MomentMap":
        S = np.asarray(S, dtype=np.float64)
        H, Z = S[:, :self.K], S[:, self.K:]
        self.mean_ = Z.mean(axis=0)
        self.basis_ = _pca_basis(Z, self.mean_, self.n_components)  # None: all of them
        P = _centred_projection(Z, self.mean_, self.basis_)
        norm_h = float(np.linalg.norm(H, axis=1).mean())
        norm_p = float(np.linalg.norm(P, axis=1).mean())
        self.scale_ = self.weight * norm_h / norm_p if norm_p > 0 else 0.0
        self.n_features_ = self.K + P.shape[1]
        return self

    def transform(self, S: np.ndarray) -> np.ndarray:
        S = np.asarray(S, dtype=np.float64)
        P = _centred_projection(S[:, self.K:], self.mean_, self.basis_)
        P *= self.scale_
        return np.hstack([S[:, :self.K], P])

    def to_arrays(self) -> dict:
        return _map_arrays("moments", self.mean_, self.basis_, self.scale_)

    @classmethod
    def from_arrays(cls, a, cfg) -> "MomentMap":
        m = cls(cfg.n_components, cfg.moments, cfg.moment_components)
        kq = cfg.n_components * cfg.n_latent
        m.mean_, m.basis_, m.scale_ = _read_map_arrays(a, "moments", kq,
                                                       "moment arrays disagree with K q")
        m.n_features_ = cfg.n_components + (kq if m.basis_ is None else m.basis_.shape[1])
        return m


class OccupancyMap:
    """Occupancy histograms of frames (module ``occupancy``) -> the part of their feature
    vectors appended after eq. 5 (and the moments).

    The histograms are scaled so that their mean norm over the training frames is ``weight``
    times that of the rest of the feature vector, then centred on their training mean and, with
    ``n_components``, projected on their first principal directions (the kernel sees the same
    distances to the share of the variance kept; the regressor's relevance vectors shrink from
    1,728 occupancy numbers to ``n_components``).

    Attributes
    ----------
    mean_ : ndarray (N_FEATURES,)
    basis_ : ndarray (N_FEATURES, m), float32-exact, or None (all cells kept)
    scale_ : float
    n_features_ : int, m
    """

    def __init__(self, weight: float = 1.0, n_components: int = 0):
        self.weight = float(weight)
        self.n_components = int(n_components)

    def fit(self, O: np.ndarray, X: np.ndarray) -> "OccupancyMap":
        """``O`` (N, N_FEATURES) histograms of the training frames, ``X`` (N, D) the rest of
        their feature vectors."""
        O = np.asarray(O, dtype=np.float64)
        norm_o = float(np.linalg.norm(O, axis=1).mean())
        self.scale_ = (self.weight * float(np.linalg.norm(X, axis=1).mean()) / norm_o
                       if norm_o > 0 else 0.0)
        self.mean_ = O.mean(axis=0)
        self.basis_ = _pca_basis(O, self.mean_, self.n_components)  # None: every cell
        self.n_features_ = O.shape[1] if self.basis_ is None else self.basis_.shape[1]
        return self

    def transform(self, O: np.ndarray) -> np.ndarray:
        return self.scale_ * _centred_projection(O, self.mean_, self.basis_)

    def to_arrays(self) -> dict:
        return _map_arrays("occupancy", self.mean_, self.basis_, self.scale_)

    @classmethod
    def from_arrays(cls, a, cfg) -> "OccupancyMap":
        from .occupancy import N_FEATURES

        m = cls(cfg.occupancy, cfg.occupancy_components)
        m.mean_, m.basis_, m.scale_ = _read_map_arrays(
            a, "occupancy", N_FEATURES, "occupancy arrays disagree with its cells")
        m.n_features_ = N_FEATURES if m.basis_ is None else m.basis_.shape[1]
        return m


# ----------------------------------------------------------------------------- per frame
@dataclass
class FrameObservation:
    """What the estimator takes from one carved frame."""

    descriptors: np.ndarray  # (B, n_r n_e n_a)
    centroid: np.ndarray     # (3,) world centroid of the occupied voxels
    height: float            # subject height h = divisions * l
    turned: tuple = ()       # descriptors of the frame turned by TURNS[n][1:] quarter turns
    occupancy: np.ndarray | None = None  # (occupancy.N_FEATURES,) when the estimator uses it
    hull: object = None      # refine.CompactHull of the grid, when the estimator refines


# Quarter turns about +z (x towards y) of the hypotheses of ``turns`` = 1, 2, 4: the rotations
# that map the voxel lattice onto itself (module ``Describer``, ``PoseEstimator.predict_angles``).
TURNS = {1: (0,), 2: (0, 2), 4: (0, 1, 2, 3)}


def turn_descriptors(desc: np.ndarray, k: int, n_a: int):
    """Descriptors of the frame turned by ``k`` quarter turns about +z, when that is a roll of
    the azimuth axis (``k * n_a / 4`` an integer: 180 degrees for n_a = 10), else None.

    The 3DSC is equivariant under the grid-preserving rotations about z whose angle is a
    multiple of ``360 / n_a`` (shape_context module docstring): a voxel at azimuth phi moves to
    phi + k 90 degrees, its vote by ``k n_a / 4`` bins. The basis voxels turn with the frame.
    """
    if (k * n_a) % 4:
        return None
    shift = (k * n_a) // 4
    return np.roll(desc.reshape(len(desc), -1, n_a), shift, axis=-1).reshape(desc.shape)


def turn_grid(grid, k: int):
    """The grid turned by ``k`` quarter turns about +z (x towards y): the voxel array rotated,
    the same origin and voxel size (only shapes relative to the grid matter to a descriptor)."""
    from .grid import VoxelGrid

    occ = np.ascontiguousarray(np.rot90(grid.occupancy, k, axes=(0, 1)))
    return VoxelGrid(grid.origin, grid.voxel_size, occ)


class Describer:
    """Occupancy grid -> 3D shape contexts at the basis voxels (section 4)."""

    def __init__(self, config: EstimatorConfig, pool=None, threads: int = 1,
                 occupancy: bool | None = None):
        from .shape_context import ShapeContext3D

        self.config = config
        # the occupancy histogram too: when the configuration uses it, or when asked
        self.occupancy = float(config.occupancy) > 0 if occupancy is None else bool(occupancy)
        # describe the basis voxels in ``threads`` blocks, all but one on ``pool``
        self.pool, self.threads = pool, int(threads)
        self.sc = ShapeContext3D(r_max_factor=config.r_max_factor,
                                 r_min_factor=config.r_min_factor, n_r=config.n_r,
                                 n_e=config.n_e, n_a=config.n_a, soft=config.soft)

    def __call__(self, grid, method: str = "fast", turns: int = 1) -> FrameObservation:
        """``method="reference"`` runs the slow reference paths (sparse 3DSC product, the
        centroid over the whole grid); ``"fast"`` gives the same observation to round-off.

        ``turns`` (1, 2 or 4): also the descriptors of the frame turned by the other quarter
        turns of ``TURNS[turns]`` (``turned``): by rolling the azimuth bins where that is exact
        (180 degrees), else by describing the turned grid."""
        obs = self._describe(grid, method)
        if int(turns) == 1:
            return obs
        if int(turns) not in TURNS:
            raise ValueError(f"turns must be one of {sorted(TURNS)}, got {turns}")
        n_a = self.config.n_a
        turned = []
        for k in TURNS[int(turns)][1:]:
            d = turn_descriptors(obs.descriptors, k, n_a)
            turned.append(d if d is not None else self._describe(turn_grid(grid, k),
                                                                 method).descriptors)
        obs.turned = tuple(turned)
        return obs

    def _describe(self, grid, method: str) -> FrameObservation:
        from .surface import basis_voxels, occupied_box, surface_voxels

        occ = grid.occupancy
        # the occupied box serves the surface and the centroid: the grid is mostly empty
        box = occupied_box(occ)
        if box is None:
            raise VoxposeError("empty voxel grid: nothing was carved")
        surf = surface_voxels(occ, box=box)
        basis = basis_voxels(surf, n=self.config.n_basis)
        h = self.config.divisions * grid.voxel_size
        if method == "reference":
            from .occupancy import body_occupancy_reference

            desc = self.sc.describe(surf, basis, grid.voxel_size, h, method="sparse")
            o = (body_occupancy_reference(occ, self.config.divisions) if self.occupancy
                 else None)
            return FrameObservation(desc, grid.occupied_points().mean(axis=0), h, occupancy=o)
        desc = self.sc.describe(surf, basis, grid.voxel_size, h, pool=self.pool,
                                blocks=self.threads)
        # mean index of the occupied voxels from their counts per slab of the box (exact
        # integers), instead of the mean of all their world centres: the same to round-off
        inside = occ[box]
        sums = [np.arange(b.start, b.stop) @ inside.sum(axis=ax)
                for b, ax in zip(box, ((1, 2), (0, 2), (0, 1)))]
        mean_ijk = np.array(sums, dtype=np.float64) / np.count_nonzero(inside)
        o = None
        if self.occupancy:
            from .occupancy import body_occupancy

            o = body_occupancy(occ, box, mean_ijk, self.config.divisions)
        return FrameObservation(desc, grid.index_to_world(mean_ijk), h, occupancy=o)


# ----------------------------------------------------------------------------- estimator
class PoseEstimator:
    """Voxels -> 42 joint angles and 14 joint positions.

    Parameters
    ----------
    config : EstimatorConfig

    Attributes (after ``fit``)
    --------------------------
    features_ : MPPCA or KMeansFeatures
    pose_pca_ : PosePCA
    regressor_ : MVRVM
    width_ : float, the kernel width chosen by validation
    height_ratio_ : float, true subject height over the carved height h (learned)
    validation_ : list of dict, the width search
    reference_rig_ : Rig or None, the rig the training frames were carved with (set by
        :func:`train_from_bags` when every training bag has the same rig; kept in the model
        file). Frames of a rig with more cameras are re-carved through it (:meth:`set_recarve`,
        :mod:`voxpose_core.recarve`).
    refiner_ : refine.PoseRefiner or None, the second stage (``config.refine``): the pose
        corrected from the hull sampled along its estimated bones (:meth:`set_refine`).
    """

    def __init__(self, config: EstimatorConfig | None = None):
        self.config = config or EstimatorConfig()
        self.config.check()
        self._describer = None
        self._template = None
        self._sampler = None
        self._refine_on = True
        self.reference_rig_ = None
        self.refiner_ = None

    # ---- stages
    @property
    def describer(self) -> Describer:
        if self._describer is None:
            self._describer = Describer(self.config)
        return self._describer

    def set_threads(self, n: int) -> "PoseEstimator":
        """Describe each frame's basis voxels in ``n`` blocks on ``n`` threads (the caller's
        and ``n - 1`` pool threads; 1: no pool). Single-frame :meth:`predict` only; the
        results do not change. For a live node on two cores, where the carver is idle while a
        frame is estimated (on 2 vCPUs measured not faster live: the node's default is 1)."""
        from concurrent.futures import ThreadPoolExecutor

        n = int(n)
        if n < 1:
            raise ValueError(f"threads must be >= 1, got {n}")
        d = self.describer
        if d.pool is not None:
            d.pool.shutdown(wait=True)
        d.pool = None if n == 1 else ThreadPoolExecutor(max_workers=n - 1,
                                                        thread_name_prefix="describe")
        d.threads = n
        return self

    def _new_features(self):
        c = self.config
        if c.features == "mppca":
            from .mppca import MPPCA

            return MPPCA(n_components=c.n_components, n_latent=c.n_latent,
                         max_iter=c.mppca_max_iter, tol=c.mppca_tol,
                         max_samples=c.em_samples, full_e_step_every=c.em_full_every,
                         dtype=np.float32 if c.float32 else np.float64, random_state=c.seed)
        from .kmeans_features import KMeansFeatures

        return KMeansFeatures(n_clusters=c.n_components, max_samples=c.max_descriptors,
                              random_state=c.seed)

    def _new_regressor(self, width):
        from .mvrvm import MVRVM

        c = self.config
        return MVRVM(width=width, tol=c.mvrvm_tol, max_iter=c.mvrvm_max_iter, rtol=c.mvrvm_rtol,
                     max_candidates=c.mvrvm_max_candidates)

    @property
    def _moments(self) -> bool:
        return float(self.config.moments) > 0

    @property
    def _occupancy(self) -> bool:
        return float(self.config.occupancy) > 0

    def feature_vectors(self, observations) -> np.ndarray:
        """(N, D) feature vectors of many frames (eq. 5, and the moments: :class:`MomentMap`,
        and the occupancy histogram: module ``occupancy``)."""
        desc, idx = _stack(observations)
        return self._features(desc, idx, len(observations), occupancy=self._occupancies(
            observations))

    def _occupancies(self, observations, k: int = 0):
        """(N, N_FEATURES) occupancy histograms of observations, turned by ``k`` quarter
        turns, or None when the model does not use them."""
        if not self._occupancy:
            return None
        from .occupancy import turn_occupancy

        if any(o.occupancy is None for o in observations):
            raise ValueError("this model uses the occupancy histogram: describe the frames "
                             "with it (Describer(..., occupancy=True))")
        return np.stack([turn_occupancy(o.occupancy, k) if k else o.occupancy
                         for o in observations])

    def _features(self, desc, idx, n_frames, occupancy=None, **kw) -> np.ndarray:
        """Feature vectors of the frames of stacked descriptors ``desc`` (frame ``idx``), and
        their occupancy histograms (N, N_FEATURES) when the model uses them."""
        if not self._moments:
            X = self.features_.transform_sets(desc, idx, n_frames=n_frames, **kw)
        else:
            S = self.features_.transform_sets(desc, idx, n_frames=n_frames, moments=True, **kw)
            X = self.moment_map_.transform(S)
        return self._with_occupancy(X, occupancy)

    def _frame_features(self, descriptors, occupancy=None) -> np.ndarray:
        """The feature vector of one frame (single-frame path); ``occupancy`` (1, N_FEATURES)
        its histogram when the model uses it (:meth:`_occupancies` of the frame)."""
        if not self._moments:
            x = self.features_.transform_set(descriptors)  # eq. 5
        else:
            S = self.features_.transform_set(descriptors, moments=True)
            x = self.moment_map_.transform(S[None])[0]
        return self._with_occupancy(x[None], occupancy)[0]

    def _with_occupancy(self, X, occupancy):
        if not self._occupancy:
            return X
        if occupancy is None:
            raise ValueError("this model uses the occupancy histogram: none was given")
        return np.hstack([X, self.occupancy_map_.transform(occupancy)])

    # ---- training
    def fit(self, observations, angles, root_positions, true_heights=None, groups=None,
            log=print):
        """Learn every stage from frames with ground truth.

        Parameters
        ----------
        observations : list of FrameObservation, length N
        angles : ndarray (N, 42), radians
        root_positions : ndarray (N, 3), world position of the hips
        true_heights : ndarray (N,), optional, the subjects' real heights (for height_ratio_)
        groups : ndarray (N,), optional, trial of each frame: the width is validated on
            held-out trials, never on neighbouring frames of a training trial.

        Each observation's ``descriptors`` is re-pointed at its rows of one stacked array (same
        values), so that the training set's descriptors are held in memory once.
        """
        from .mvrvm import median_distance
        from .pose_pca import PosePCA

        c = self.config
        angles = np.asarray(angles, dtype=np.float64)
        N = len(observations)
        t0 = time.perf_counter()
        desc, idx = _stack(observations, release=True)  # the caller's frames now share it
        keep = _cap(np.arange(len(desc)), c.max_descriptors, rng=None)
        log(f"  features: {c.features} K={c.n_components} on {len(keep)} of {len(desc)} "
            f"descriptors of {N} frames")
        self.features_ = self._new_features().fit(desc[keep])
        if self._moments:
            S = self.features_.transform_sets(desc, idx, n_frames=N, moments=True)
            self.moment_map_ = MomentMap(c.n_components, c.moments,
                                         c.moment_components).fit(S)
            X = self.moment_map_.transform(S)
            log(f"  moments: {S.shape[1] - c.n_components} -> {X.shape[1] - c.n_components} "
                f"dimensions, weight {c.moments:g}")
        else:
            X = self.features_.transform_sets(desc, idx, n_frames=N)
        if self._occupancy:  # weighted against the rest as the moments are (MomentMap)
            O = self._occupancies(observations)
            self.occupancy_map_ = OccupancyMap(c.occupancy, c.occupancy_components).fit(O, X)
            X = self._with_occupancy(X, O)
            del O
            log(f"  occupancy: {self.occupancy_map_.mean_.size} cells -> "
                f"{self.occupancy_map_.n_features_} dimensions, weight {c.occupancy:g}")
        t1 = time.perf_counter()
        self.pose_pca_ = PosePCA(variance=c.pose_variance, encoding=c.encoding,
                                 keep_torso=c.keep_torso).fit(angles)
        Y = self._targets(angles, observations, root_positions)
        log(f"  pose PCA: M={self.pose_pca_.n_components_} components "
            f"({c.pose_variance:.0%} of the variance); features took {t1 - t0:.0f} s")

        rng = np.random.default_rng(c.seed)
        groups = np.asarray(groups) if groups is not None else np.arange(N) // 50
        med = median_distance(X, seed=c.seed)
        widths = [f * med for f in c.width_factors]
        self.validation_ = []
        if len(widths) > 1:
            val = _holdout_groups(groups, rng)
            tr = ~val
            trs = _cap(np.flatnonzero(tr), c.max_train_frames, rng)
            for w in widths:
                m = self._new_regressor(w).fit(X[trs], Y[trs])
                err = _angle_error(self, m.predict(X[val]), angles[val])
                self.validation_.append({"width": float(w), "val_mean_rms_deg": err,
                                         "n_relevance": int(m.n_relevance_)})
                log(f"  width {w:.4g}: validation mean RMS {err:.2f} deg, "
                    f"{m.n_relevance_} relevance vectors of {len(trs)}")
            best = min(self.validation_, key=lambda r: r["val_mean_rms_deg"])
            self.width_ = best["width"]
        else:
            self.width_ = widths[0]
        keep = _cap(np.arange(N), c.max_train_frames, rng)
        self.regressor_ = self._new_regressor(self.width_).fit(X[keep], Y[keep])
        if self._moments or self._occupancy:  # the file keeps them in float32: the model in
            R = self.regressor_                   # memory is the file's
            R.relevance_X_ = R.relevance_X_.astype(np.float32).astype(np.float64)
        self.n_train_ = len(keep)
        heights = np.array([o.height for o in observations])
        self.height_ratio_ = (float(np.median(np.asarray(true_heights) / heights))
                              if true_heights is not None else 1.0)
        log(f"  MVRVM: {self.regressor_.n_relevance_} relevance vectors of {len(keep)} "
            f"({100 * self.regressor_.n_relevance_ / len(keep):.0f} %), width {self.width_:.4g}; "
            f"total {time.perf_counter() - t0:.0f} s")
        if c.refine:
            self._fit_refiner(X, Y, observations, angles, np.asarray(root_positions),
                              groups, log)
        return self

    def _first_stage_estimates(self, X, Y, observations, angles, groups, log):
        """The first stage's angles, roots and heights of the training frames: its own
        (in-sample) or, with ``refine_folds`` k, each trial's from a regressor fitted at the
        chosen width without the k-th of the trials it is in (trials by ``groups``, in turn),
        so that the refiner learns the first stage's errors on trials it has not seen."""
        k = int(self.config.refine_folds)
        if k == 0:
            return self._pose_of(X[None], observations)
        trials = np.unique(groups)
        if len(trials) < k:
            raise VoxposeError(f"refine_folds {k}: only {len(trials)} training trials")
        fold = np.searchsorted(trials, groups) % k
        est_a, est_r = np.empty((len(X), 42)), np.empty((len(X), 3))
        scale = np.empty(len(X))
        for f in range(k):
            out = np.flatnonzero(fold == f)
            keep = _cap(np.flatnonzero(fold != f), self.config.max_train_frames, None)
            t0 = time.perf_counter()
            m = self._new_regressor(self.width_).fit(X[keep], Y[keep])
            est_a[out], est_r[out], scale[out] = self._pose_of(
                X[None, out], [observations[i] for i in out], regressor=m)
            from .metrics import mean_rms_deg

            log(f"  refine: fold {f + 1}/{k}: {len(out)} frames estimated by "
                f"{m.n_relevance_} relevance vectors of {len(keep)} (mean RMS "
                f"{mean_rms_deg(est_a[out], angles[out]):.2f} deg), "
                f"{time.perf_counter() - t0:.0f} s")
        return est_a, est_r, scale

    def _fit_refiner(self, X, Y, observations, angles, roots, groups, log):
        """The second stage (module ``refine``): trained on every frame's hull at the first
        stage's estimate of it (:meth:`_first_stage_estimates`) and at
        ``refine_perturbations`` perturbations of its truth."""
        from .refine import PoseRefiner, refinement_pairs

        c = self.config
        hulls = _hulls_of(observations, "the training frames")
        t0 = time.perf_counter()
        est_a, est_r, scale = self._first_stage_estimates(X, Y, observations, angles, groups, log)
        from .synth import _progress

        bar = _progress(len(hulls), "refine: hull features", True)
        Xr, Yr = refinement_pairs(hulls, self.sampler, angles, roots, scale, est_a, est_r,
                                  c.refine_perturbations, c.refine_perturbation_deg,
                                  c.refine_perturbation_m, np.random.default_rng(c.seed),
                                  progress=bar.update)
        bar.close()
        t1 = time.perf_counter()
        self.refiner_ = PoseRefiner(c.refine_components, c.refine_width, c.refine_candidates,
                                    rtol=c.mvrvm_rtol, seed=c.seed).fit(Xr, Yr)
        log(f"  refine: {len(Xr)} poses of {len(hulls)} frames, {Xr.shape[1]} hull features "
            f"-> {self.refiner_.basis_.shape[1]} directions, "
            f"{self.refiner_.regressor_.n_relevance_} relevance vectors; "
            f"{t1 - t0:.0f} s features, {time.perf_counter() - t1:.0f} s MVRVM")

    @property
    def sampler(self):
        """The pose-indexed points of the template (refine.PoseIndexedPoints)."""
        if self._sampler is None:
            from .refine import PoseIndexedPoints

            self._sampler = PoseIndexedPoints(self.template())
        return self._sampler

    @property
    def refine(self) -> bool:
        """True when frames are refined: the model has a refiner and it is not switched off."""
        return self.refiner_ is not None and self._refine_on

    def set_refine(self, on) -> "PoseEstimator":
        """Switch the second stage on (None or True: when the model has one) or off."""
        self._refine_on = True if on is None else bool(on)
        return self

    def _refined(self, angles, root, scale, hulls):
        """The first stage's angles (N, 42), roots (N, 3) and skeleton heights (N,) corrected
        by the refiner from the frames' hulls (grids or CompactHulls), ``refine_iterations``
        times, each time from the hull at the pose the correction before gave."""
        from .metrics import canonical_torso
        from .refine import HullDistance

        dist = [HullDistance(h) for h in hulls]  # one KD-tree per frame, for every iteration
        for _ in range(int(self.config.refine_iterations)):
            pts = self.sampler.points(angles, root, scale)
            d = self.refiner_.predict(np.stack([f(p) for f, p in zip(dist, pts)]))
            angles = canonical_torso(angles + d[:, :42])
            root = root + d[:, 42:45] * scale[:, None]
        return angles, root

    def _targets(self, angles, observations, root_positions):
        codes = self.pose_pca_.transform(angles)
        cent = np.stack([o.centroid for o in observations])
        h = np.array([o.height for o in observations])[:, None]
        offset = (np.asarray(root_positions) - cent) / h
        return np.concatenate([codes, offset], axis=1)

    # ---- inference
    def _check_fitted(self):
        if not hasattr(self, "regressor_"):
            raise ModelError("the estimator is not trained (no model loaded)")

    @property
    def turns(self) -> int:
        """Quarter-turn hypotheses per frame at prediction (1, 2 or 4): the model's
        ``config.turns`` unless :meth:`set_turns` chose another."""
        return int(getattr(self, "_turns", None) or self.config.turns)

    def set_turns(self, n) -> "PoseEstimator":
        """Predict each frame from ``n`` hypotheses (1, 2 or 4; 0 or None: the model's).

        The descriptor is world-aligned, so the regressor sees the frame as it stands; the
        lattice also maps onto itself under quarter turns about the vertical, so the frame
        turned by k 90 degrees is as real an input, whose pose is the frame's with the heading
        k 90 degrees on. ``turns`` hypotheses (k in ``TURNS[turns]``) are regressed, turned
        back (heading, root offset) and averaged (circular mean of every angle): the errors
        of a front/back confusion that one orientation makes are outvoted. Cost: the features
        and the regression ``turns`` times, the 3DSC once (2) or three times (4)."""
        n = int(n or 0)
        if n and n not in TURNS:
            raise ValueError(f"turns must be one of {sorted(TURNS)} (0: the model's), got {n}")
        self._turns = n or None
        return self

    @property
    def recarve(self) -> str:
        """When frames are re-carved through :attr:`reference_rig_` (``auto``, ``always``,
        ``never``; :func:`voxpose_core.recarve.should_recarve`). Default ``auto``."""
        return getattr(self, "_recarve", None) or "auto"

    def set_recarve(self, policy) -> "PoseEstimator":
        """``auto`` (the default; None or empty too): frames carved by a rig with more cameras
        than the model's reference rig are carved again through it, so that the hull is the kind
        the model was trained on; ``always``; ``never``."""
        from .recarve import check_policy

        self._recarve = check_policy(policy or "auto")
        return self

    def recarver_for(self, rig):
        """A :class:`~voxpose_core.recarve.ReferenceRecarver` for frames carved by ``rig``
        (None: unknown), or None when they are estimated as carved."""
        from .recarve import ReferenceRecarver, should_recarve

        ref = self.reference_rig_
        return ReferenceRecarver(ref) if should_recarve(rig, ref, self.recarve) else None

    def predict_observations(self, observations):
        """Angles (N, 42) and joint positions (N, 14, 3) of many frames (their ``turned``
        descriptors too: :meth:`set_turns`)."""
        self._check_fitted()
        angles, root, scale = self._angles_of(observations)
        return angles, self.joint_positions(angles, root, scale)

    def _angles_of(self, observations):
        """Angles (N, 42), roots (N, 3) and skeleton heights (N,) of observations, combining
        the quarter-turn hypotheses that every observation carries (``turned``)."""
        n_turned = len(observations[0].turned) if observations else 0
        if any(len(o.turned) != n_turned for o in observations):
            raise ValueError("observations described with different turns")
        X = [self.feature_vectors(observations)]
        for j in range(n_turned):
            desc, idx = _stack([FrameObservation(o.turned[j], o.centroid, o.height)
                                for o in observations])
            k = TURNS[n_turned + 1][j + 1]
            X.append(self._features(desc, idx, len(observations),
                                    occupancy=self._occupancies(observations, k)))
        return self._both_stages(np.stack(X), observations,
                                 lambda: _hulls_of(observations, "the observations"))

    def _both_stages(self, X, observations, hulls):
        """:meth:`_pose_of`, then the refiner's corrections when it is on (:attr:`refine`),
        from the frames' hulls: ``hulls()`` gives them (grids or CompactHulls)."""
        angles, root, scale = self._pose_of(X, observations)
        if self.refine:
            angles, root = self._refined(angles, root, scale, hulls())
        return angles, root, scale

    def _pose_of(self, X, observations, regressor=None):
        """Feature vectors ``X`` (H, N, K) of the ``TURNS[H]`` hypotheses of N observations ->
        angles (N, 42), roots (N, 3), skeleton heights (N,): regressed (by ``regressor``, the
        model's own by default), decoded, each hypothesis turned back by -k quarter turns
        (heading, root offset), averaged (circular mean)."""
        H, N = X.shape[:2]
        R = self.regressor_ if regressor is None else regressor
        Y = R.predict(X.reshape(H * N, -1)).reshape(H, N, -1)
        M = self.pose_pca_.n_components_
        angles = self.pose_pca_.inverse_transform(Y[:, :, :M].reshape(-1, M)).reshape(H, N, -1)
        offsets = Y[:, :, M:M + 3].copy()
        if H > 1:
            for j, k in enumerate(TURNS[H]):
                angles[j, :, names.HEADING_INDEX] -= k * np.pi / 2
                c, s_ = np.round(np.cos(k * np.pi / 2)), np.round(np.sin(k * np.pi / 2))
                x, y = offsets[j, :, 0].copy(), offsets[j, :, 1].copy()
                offsets[j, :, 0], offsets[j, :, 1] = c * x + s_ * y, -s_ * x + c * y
            angles = np.arctan2(np.sin(angles).sum(0), np.cos(angles).sum(0))
        else:
            angles = angles[0]
        h = np.array([o.height for o in observations])
        cent = np.stack([o.centroid for o in observations])
        root = cent + offsets.mean(axis=0) * h[:, None]
        return angles, root, h * self.height_ratio_

    def predict(self, grid, method: str = "fast"):
        """One grid -> angles (42,), joints (14, 3).

        ``method="reference"`` takes the batch path of :meth:`predict_observations` with every
        stage's reference implementation; the default single-frame path gives the same result
        to round-off (tests/test_pipeline.py).
        """
        if method == "reference":
            self._check_fitted()
            obs = [self.describer(grid, method="reference")]
            desc, idx = _stack(obs)
            from .mppca import MPPCA

            ref = {"method": "reference"} if isinstance(self.features_, MPPCA) else {}
            X = self._features(desc, idx, 1, occupancy=self._occupancies(obs), **ref)
            angles, root, scale = self._both_stages(X[None], obs, lambda: [grid])
            joints = self.joint_positions(angles, root, scale, method="reference")
            return angles[0], joints[0]
        angles, root, scale = self.predict_angles(grid)
        return angles, self.joint_positions(angles, root, scale)[0]

    def predict_angles(self, grid):
        """One grid -> angles (42,), the root position (3,) and the skeleton's height: the
        first part of :meth:`predict`, for a caller that publishes the angles before the
        joints. ``joint_positions(angles, root, height)[0]`` are :meth:`predict`'s joints."""
        self._check_fitted()
        obs = self.describer(grid, turns=self.turns)
        X = np.stack([self._frame_features(d, self._occupancies([obs], k))  # one per hypothesis
                      for d, k in zip((obs.descriptors,) + obs.turned, TURNS[self.turns])])
        angles, root, scale = self._both_stages(X[:, None], [obs], lambda: [grid])
        return angles[0], root[0], scale[0]

    def joint_positions(self, angles, root, heights, method: str = "fast"):
        """FK of the template skeleton scaled to each frame's height: (N, 14, 3).

        ``method="fast"`` chains only the joints above the 14 outputs with constants cached
        from the template (:class:`_JointChain`); ``"reference"`` builds the full BVH motion
        (:func:`motion.from_angles`). Both scale a frame by the same height: frames whose
        heights agree to 1e-6 m share one (the reference groups them that way).
        """
        angles = np.atleast_2d(np.asarray(angles, dtype=np.float64))
        root = np.atleast_2d(np.asarray(root, dtype=np.float64))
        heights = np.atleast_1d(np.asarray(heights, dtype=np.float64))
        if method == "fast":
            chain = getattr(self, "_chain", None)
            if chain is None:
                chain = self._chain = _JointChain(self.template())
            return chain.positions(angles, root, _grouped_heights(heights))
        from .motion import from_angles

        out = np.empty((len(angles), 14, 3))
        # Frames sharing a height (the usual case: l is fixed after the first frame) go together.
        for hv in np.unique(np.round(heights, 6)):
            sel = np.flatnonzero(np.isclose(heights, hv, atol=1e-6))
            m = from_angles(angles[sel], root_position=root[sel], skeleton=self.template(),
                            height=float(hv))
            out[sel] = m.joint_positions()
        return out

    def template(self):
        if self._template is None:
            from .retarget import canonical_template

            self._template = canonical_template()
        return self._template

    # ---- model files
    def save(self, path):
        """Write a versioned ``.npz`` model (no pickles)."""
        self._check_fitted()
        arrays = {
            "format": np.array(MODEL_FORMAT), "version": np.array(MODEL_VERSION),
            "config_json": np.array(json.dumps(asdict(self.config))),
            "width": np.array(self.width_), "height_ratio": np.array(self.height_ratio_),
            "n_train": np.array(self.n_train_),
            "validation_json": np.array(json.dumps(getattr(self, "validation_", []))),
        }
        arrays.update(_features_to_arrays(self.features_))
        if self._moments:
            arrays.update(self.moment_map_.to_arrays())
        if self._occupancy:
            arrays.update(self.occupancy_map_.to_arrays())
        arrays.update(self.pose_pca_.to_arrays())
        arrays.update(self.regressor_.to_arrays(include_sigma=False))
        if self._moments or self._occupancy:  # float32 (fit rounded them): the bulk of a model
            arrays["mvrvm_relevance_X"] = arrays["mvrvm_relevance_X"].astype(np.float32)
        t = self.template()
        arrays.update({"template_names": np.array(t.names), "template_parents": t.parents,
                       "template_offsets": t.offsets})
        if self.reference_rig_ is not None:
            from .rig import rig_to_yaml_text

            arrays["reference_rig"] = np.array(rig_to_yaml_text(self.reference_rig_))
        if self.refiner_ is not None:
            arrays.update(self.refiner_.to_arrays())
        from .outputs import atomic_output

        path = Path(path)
        with atomic_output(path) as tmp:  # disk full: an OutputError, no half-written model
            with open(tmp, "wb") as f:  # a file object: savez adds no .npz to the name
                np.savez_compressed(f, **arrays)
        return path

    @classmethod
    def load(cls, path=None) -> "PoseEstimator":
        """Read and validate a model file; any problem is a ModelError naming the file.

        Beyond the format, version and arrays, a model whose arrays hold non-finite numbers, or
        disagree in shape so that it cannot estimate a built-in test grid (a damaged or crafted
        file), is refused here rather than failing on the first frame.
        """
        path = Path(path) if path else DEFAULT_MODEL
        if not path.is_file():
            raise ModelError(f"{path}: no such model file")
        try:
            with np.load(path, allow_pickle=False) as z:
                a = {k: z[k] for k in z.files}
        except Exception as exc:  # zipfile, CRC, pickle refused, truncated ...
            raise ModelError(f"{path}: not a readable model file ({type(exc).__name__}: {exc})")
        try:
            est = cls._from_arrays(path, a)
            for k, v in a.items():
                if v.dtype.kind in "fc":
                    bad = ~np.isfinite(v)
                    if k.endswith("_alpha"):  # an MVRVM's pruned bias has precision +inf
                        bad &= ~np.isposinf(v)
                    if np.any(bad):
                        raise ModelError(f"{path}: array {k!r} holds non-finite numbers")
            angles, joints = est.predict(_self_test_grid())
            if not (np.all(np.isfinite(angles)) and np.all(np.isfinite(joints))):
                raise ModelError(f"{path}: invalid model (non-finite estimate of a test grid)")
        except ModelError:
            raise
        except Exception as exc:
            raise ModelError(f"{path}: invalid model ({type(exc).__name__}: {exc})") from None
        return est

    @classmethod
    def _from_arrays(cls, path, a) -> "PoseEstimator":
        if str(a.get("format", "")) != MODEL_FORMAT:
            raise ModelError(f"{path}: not a {MODEL_FORMAT} file")
        if "version" not in a or int(a["version"]) != MODEL_VERSION:
            raise ModelError(f"{path}: model format version {a.get('version')} "
                             f"(this voxpose reads version {MODEL_VERSION})")
        try:
            cfg = EstimatorConfig.from_dict(json.loads(str(a["config_json"])), source=str(path))
            est = cls(cfg)
            est.features_ = _features_from_arrays(cfg, a)
            if est._moments:
                est.moment_map_ = MomentMap.from_arrays(a, cfg)
            if est._occupancy:
                est.occupancy_map_ = OccupancyMap.from_arrays(a, cfg)
            read_regression(est, a)
            est.height_ratio_ = float(a["height_ratio"])
            if "reference_rig" in a:  # optional: models trained before it was recorded
                from .rig import rig_from_yaml_text

                est.reference_rig_ = rig_from_yaml_text(str(a["reference_rig"]),
                                                        source=f"{path}: reference_rig")
            if cfg.refine:
                from .refine import PoseRefiner

                est.refiner_ = PoseRefiner.from_arrays(a, est.sampler.n_points, source=str(path))
        except Exception as exc:
            raise model_read_error(path, exc) from None
        M = est.pose_pca_.n_components_
        W = est.regressor_.weights_
        if W.shape[0] != M + 3:
            raise ModelError(f"{path}: regressor has {W.shape[0]} outputs, expected {M + 3}")
        D = ((est.moment_map_.n_features_ if est._moments else cfg.n_components)
             + (est.occupancy_map_.n_features_ if est._occupancy else 0))
        d = est.regressor_.relevance_X_.shape[1] if est.regressor_.n_relevance_ else D
        if d != D:
            raise ModelError(f"{path}: regressor inputs ({d}) disagree with the {D} features "
                             f"(K={cfg.n_components}{', with moments' if est._moments else ''}"
                             f"{', with occupancy' if est._occupancy else ''})")
        if list(a["template_names"]) != list(est.template().names):
            raise ModelError(f"{path}: skeleton template is not the canonical CMU skeleton")
        est.source_ = str(path)
        return est


def _self_test_grid():
    """A crude standing figure (trunk, arms out, legs) at l = 1.74 m / 58: what
    :meth:`PoseEstimator.load` estimates to check a model's arrays fit together."""
    from .grid import VoxelGrid

    occ = np.zeros((20, 40, 58), dtype=bool)
    occ[7:13, 15:25, 26:50] = True   # trunk
    occ[8:12, 18:22, 50:57] = True   # head
    occ[8:12, 2:38, 44:48] = True    # arms
    occ[8:12, 15:19, 0:26] = True    # legs
    occ[8:12, 21:25, 0:26] = True
    return VoxelGrid((0.0, -0.6, 0.0), 0.03, occ)


def read_regression(est, a) -> None:
    """The arrays every voxpose model file has after its features: the pose PCA, the MVRVM,
    its kernel width, the training-frame count and the width search (``est``'s attributes).
    Raises what reading them raises (:func:`model_read_error` turns it into one line)."""
    from .mvrvm import MVRVM
    from .pose_pca import PosePCA

    est.pose_pca_ = PosePCA.from_arrays(a)
    est.regressor_ = MVRVM.from_arrays(a)
    est.width_ = float(a["width"])
    est.n_train_ = int(a["n_train"])
    est.validation_ = json.loads(str(a["validation_json"]))


def model_read_error(path, exc: Exception) -> ModelError:
    """The one-line error of a model file whose arrays could not be read back: a ModelError as
    it is, a missing array (KeyError) by its name, anything else as an invalid model."""
    if isinstance(exc, ModelError):
        return exc
    if isinstance(exc, KeyError):
        return ModelError(f"{path}: missing array {exc}")
    return ModelError(f"{path}: invalid model ({type(exc).__name__}: {exc})")


def _stack(observations, release: bool = False):
    """All descriptors of the frames in one array, and the frame of each row.

    ``release``: re-point every observation's ``descriptors`` at its rows of the stacked array
    (the same values) as soon as they are copied, so that each frame's own array can be freed
    and a training set is held once, not twice (24,952 frames: ~8 GB of float64 descriptors).
    """
    counts = [len(o.descriptors) for o in observations]
    idx = np.repeat(np.arange(len(observations)), counts)
    if not release or not observations:
        return np.concatenate([o.descriptors for o in observations]), idx
    d = observations[0].descriptors.shape[1]
    desc = np.empty((sum(counts), d),
                    dtype=np.result_type(*{o.descriptors.dtype for o in observations}))
    a = 0
    for o, k in zip(observations, counts):  # per frame, a block copy each
        desc[a:a + k] = o.descriptors
        o.descriptors = desc[a:a + k]
        a += k
    return desc, idx


def _grouped_heights(heights: np.ndarray) -> np.ndarray:
    """The height each frame is scaled by in the reference FK loop of ``joint_positions``.

    It visits the heights rounded to 1e-6 m in increasing order and gives each the frames
    ``np.isclose`` to it, so a frame takes the last such value (nearly always its own, rounded).
    """
    uniq = np.unique(np.round(heights, 6))
    if len(uniq) == 1:
        return np.full(len(heights), uniq[0])
    out = np.round(heights, 6)
    for hv in uniq:
        out[np.isclose(heights, hv, atol=1e-6)] = hv
    return out


class _JointChain:
    """Forward kinematics of the 14 contract joints, with the template's constants cached.

    The result is that of ``motion.from_angles(...).joint_positions()``: the joints above the
    outputs are chained in BVH axes from the torso rotation (heading, pitch, roll) and the X, Y,
    Z rotations of the 13 other contract joints in each joint's channel order, every other
    joint's rotation being the identity (its channels are zero), then scaled to the height.
    The reference's round trips (torso matrix -> Euler channels -> matrix, radians -> degrees
    -> radians) are skipped: they cost round-off only.
    """

    def __init__(self, skeleton, extra=()):
        from .kinematics import _AXIS
        from .motion import CANONICAL_JOINT_MAP, JOINT_NAMES, canonical_height

        self.unit = float(canonical_height(skeleton))
        parents = np.asarray(skeleton.parents)
        self.outputs = [skeleton.index(CANONICAL_JOINT_MAP[j]) for j in JOINT_NAMES]
        needed = set()
        for j in self.outputs + [skeleton.index(n) for n in extra]:  # extra: chained too
            while j >= 0 and j not in needed:
                needed.add(j)
                j = int(parents[j])
        self.order = sorted(needed)  # parents come before children in a BVH hierarchy
        has_child = {int(parents[j]) for j in self.order}
        angle_of = {skeleton.index(CANONICAL_JOINT_MAP[n]): i for i, n in enumerate(JOINT_NAMES)}
        self.root = self.order[0]
        if parents[self.root] >= 0:
            raise ValueError("the template's outputs do not hang from its root")
        # Rotating joints: those with a child in the chain and contract angles (not the torso).
        self.rotating, cols, axes = [], [], []
        for j in self.order:
            i = angle_of.get(j)
            if j == self.root or j not in has_child or i is None:
                continue
            _, order = skeleton.rotation_columns(j)
            if sorted(order) != ["X", "Y", "Z"]:
                raise ValueError(f"joint {skeleton.names[j]} lacks X, Y, Z rotation channels")
            self.rotating.append(j)
            cols.append([3 * i + "XYZ".index(a) for a in order])
            axes.append([_AXIS[a] for a in order])
        self.angle_cols = np.array(cols, dtype=int).reshape(-1, 3)
        self.axes = np.array(axes, dtype=int).reshape(-1, 3)
        self.offsets = np.asarray(skeleton.offsets, dtype=np.float64)
        self.parents = parents
        _, pax = skeleton.position_columns(self.root)
        self.root_axes = [_AXIS[a] for a in pax]  # the root channels set these translations

    def _local(self, angles):
        """(F, R, 3, 3) local rotations of the rotating joints (``kinematics.euler_to_matrix``)."""
        F, n = len(angles), len(self.rotating)
        a = angles[:, self.angle_cols]  # (F, R, 3) in channel order
        c, s = np.cos(a), np.sin(a)
        R = None
        for k in range(3):  # R = R_order[0](a0) R_order[1](a1) R_order[2](a2)
            Rk = np.zeros((F, n, 9))
            i = self.axes[:, k]
            j, l = (i + 1) % 3, (i + 2) % 3
            r = np.arange(n)
            Rk[:, r, 4 * i] = 1.0
            Rk[:, r, 4 * j] = c[:, :, k]
            Rk[:, r, 4 * l] = c[:, :, k]
            Rk[:, r, 3 * j + l] = -s[:, :, k]
            Rk[:, r, 3 * l + j] = s[:, :, k]
            Rk = Rk.reshape(F, n, 3, 3)
            R = Rk if R is None else R @ Rk
        return R

    def transforms_bvh(self, angles, root, heights=None):
        """Positions and rotations of every chained joint, in BVH axes and the template's
        units (before scaling to the height): two dicts joint index -> (F, 3), (F, 3, 3).
        ``root`` None: the root at its rest offset."""
        from .kinematics import heading_pitch_roll_to_matrix
        from .motion import world_to_bvh_points

        F = len(angles)
        local = dict(zip(self.rotating, np.moveaxis(self._local(angles), 1, 0)))
        pos, rot = {}, {}
        r0 = self.root
        root_t = np.broadcast_to(self.offsets[r0], (F, 3)).copy()
        if root is not None:
            t = world_to_bvh_points(root) / (heights / self.unit)[:, None]
            root_t[:, self.root_axes] = t[:, self.root_axes]
        pos[r0] = root_t
        rot[r0] = heading_pitch_roll_to_matrix(angles[:, 0:3])
        for j in self.order[1:]:
            p = int(self.parents[j])
            pos[j] = pos[p] + rot[p] @ self.offsets[j]
            rot[j] = rot[p] @ local[j] if j in local else rot[p]
        return pos, rot

    def positions(self, angles, root, heights):
        from .motion import bvh_to_world_points

        pos, _ = self.transforms_bvh(angles, root, heights)
        out = np.stack([pos[j] for j in self.outputs], axis=1)  # (F, 14, 3) BVH axes
        return bvh_to_world_points(out) * (heights / self.unit)[:, None, None]


def _hulls_of(observations, what: str) -> list:
    """The observations' hulls (``FrameObservation.hull``), for the refiner; a VoxposeError
    naming ``what`` when any is missing."""
    hulls = [o.hull for o in observations]
    if any(h is None for h in hulls):
        raise VoxposeError(f"refine: {what} carry no hulls (observe_bag(..., hulls=True))")
    return hulls


def _cap(indices, n, rng):
    """At most n of the indices, evenly spaced (keeps every trial represented)."""
    if len(indices) <= n:
        return indices
    return indices[np.linspace(0, len(indices) - 1, n).round().astype(int)]


def _holdout_groups(groups, rng, fraction=0.2):
    """A mask holding out about ``fraction`` of the frames, whole groups at a time."""
    uniq = np.unique(groups)
    rng.shuffle(uniq)
    counts = {g: int(np.sum(groups == g)) for g in uniq}
    target, held, chosen = fraction * len(groups), 0, []
    for g in uniq:
        if held >= target:
            break
        chosen.append(g)
        held += counts[g]
    return np.isin(groups, chosen)


def _angle_error(est, Y, angles):
    from .metrics import mean_rms_deg

    M = est.pose_pca_.n_components_
    return float(mean_rms_deg(est.pose_pca_.inverse_transform(Y[:, :M]), angles))


def _features_to_arrays(f) -> dict:
    from .mppca import MPPCA

    if isinstance(f, MPPCA):
        return {"mppca_weights": f.weights_, "mppca_means": f.means_,
                "mppca_loadings": f.loadings_, "mppca_noise_variance": f.noise_variance_,
                "mppca_shift": getattr(f, "_shift", np.zeros(f.means_.shape[1]))}
    return {"kmeans_centres": f.cluster_centers_, "kmeans_sigma": np.array(f.sigma_)}


def _features_from_arrays(cfg, a):
    if cfg.features == "mppca":
        from .mppca import MPPCA

        f = MPPCA(n_components=cfg.n_components, n_latent=cfg.n_latent,
                  dtype=np.float32 if cfg.float32 else np.float64)
        params = tuple(np.asarray(a[k], dtype=np.float64) for k in (
            "mppca_weights", "mppca_means", "mppca_loadings", "mppca_noise_variance"))
        K = cfg.n_components
        if params[0].shape != (K,) or params[1].shape[0] != K or params[2].shape[0] != K:
            raise ModelError(f"MPPCA arrays disagree with K={K}")
        if not all(np.all(np.isfinite(p)) for p in params):
            raise ModelError("MPPCA arrays hold NaN or infinite values")
        # The shift only centres the arithmetic (it cancels in every density): the mixture mean
        # serves when a file does not carry the one EM used.
        f._shift = (np.asarray(a["mppca_shift"], dtype=np.float64) if "mppca_shift" in a
                    else params[0] @ params[1])
        f._set_parameters(params)
        return f
    from .kmeans_features import KMeansFeatures

    f = KMeansFeatures(n_clusters=cfg.n_components)
    f.cluster_centers_ = np.asarray(a["kmeans_centres"], dtype=np.float64)
    f.sigma_ = float(a["kmeans_sigma"])
    if f.cluster_centers_.shape[0] != cfg.n_components:
        raise ModelError(f"k-means centres disagree with K={cfg.n_components}")
    return f


# ----------------------------------------------------------------------------- bags
@dataclass
class BagObservations:
    path: str
    stamps: np.ndarray
    observations: list
    gt_angles: np.ndarray | None
    gt_joints: np.ndarray | None
    carve_ms: np.ndarray = field(default_factory=lambda: np.zeros(0))
    describe_ms: np.ndarray = field(default_factory=lambda: np.zeros(0))
    rig: object = None        # the bag's rig (its attachment), None when it has none
    recarved: bool = False    # every grid carved again through a reference rig


def observe_bag(path, config: EstimatorConfig, min_views=None, turns: int = 1,
                recarver_for=None, hulls: bool | None = None) -> BagObservations:
    """Carve (or read ``/voxels`` of) every frame of a bag and describe it (``turns``: with
    the quarter-turn hypotheses, :meth:`Describer.__call__`). ``recarver_for(rig)``: a
    callable giving a re-carver of the grids for the bag's rig, or None
    (:meth:`PoseEstimator.recarver_for`); its time counts as carving. ``hulls`` (default
    ``config.refine``): every observation keeps its grid's hull for the refiner."""
    from .refine import CompactHull

    from .bag import BagReader
    from .carve import AdaptiveCarver
    from .rig import capture_volume

    describer = Describer(config)
    keep_hulls = bool(config.refine) if hulls is None else bool(hulls)
    reader = BagReader(str(path), require_rig=False)
    topics = reader.topics()
    stamps, obs, angles, joints, tc, td = [], [], [], [], [], []
    from_silhouettes = any(t.endswith("/silhouette") for t in topics)
    # the rig: needed to carve, and to choose a re-carver (a /voxels bag's may be absent)
    rig = (reader.rig() if from_silhouettes or (recarver_for is not None and reader.has_rig())
           else None)
    recarver = recarver_for(rig) if recarver_for is not None else None
    if from_silhouettes:
        carver = AdaptiveCarver(list(rig), capture_volume(rig), divisions=config.divisions,
                                min_views=min_views)
        for fr in reader.frames():
            missing = [c.name for c in rig if c.name not in fr.silhouettes]
            if missing:
                continue  # an incomplete frame (k-of-n is the live carver's business)
            t0 = time.perf_counter()
            grid = carver.carve([fr.silhouettes[c.name] for c in rig])
            if grid.count == 0:
                continue
            if recarver is not None:
                grid = recarver(grid)
            t1 = time.perf_counter()
            obs.append(describer(grid, turns=turns))
            if keep_hulls:
                obs[-1].hull = CompactHull.of(grid)
            t2 = time.perf_counter()
            tc.append(1e3 * (t1 - t0))
            td.append(1e3 * (t2 - t1))
            stamps.append(fr.stamp_ns)
            angles.append(fr.gt_angles)
            joints.append(fr.gt_joints)
    elif names.VOXELS_TOPIC in topics:
        gt = {}
        if names.GT_JOINT_STATES_TOPIC in topics:
            s, a = reader.joint_states(names.GT_JOINT_STATES_TOPIC)
            gt = dict(zip(s.tolist(), a))
        for stamp, grid in reader.voxel_grids(names.VOXELS_TOPIC):
            t1 = time.perf_counter()
            if recarver is not None and grid.count:
                grid = recarver(grid)
            obs.append(describer(grid, turns=turns))
            if keep_hulls:
                obs[-1].hull = CompactHull.of(grid)
            td.append(1e3 * (time.perf_counter() - t1))
            stamps.append(stamp)
            angles.append(gt.get(stamp))
            joints.append(None)
    else:
        raise VoxposeError(f"{path}: neither silhouettes nor /voxels to estimate from")
    has_a = bool(angles) and all(a is not None for a in angles)
    has_j = bool(joints) and all(j is not None for j in joints)
    return BagObservations(str(path), np.asarray(stamps, dtype=np.int64), obs,
                           np.stack(angles) if has_a else None,
                           np.stack(joints) if has_j else None,
                           np.asarray(tc), np.asarray(td), rig=rig,
                           recarved=recarver is not None)


def _observe_job(args):
    path, cfg_dict = args
    return observe_bag(path, EstimatorConfig.from_dict(cfg_dict))


def observe_bags(paths, config, workers=None):
    workers = workers or min(2, len(paths))
    if workers <= 1 or len(paths) == 1:
        return [observe_bag(p, config) for p in paths]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(_observe_job, [(str(p), asdict(config)) for p in paths]))


def _true_height(joints: np.ndarray) -> np.ndarray:
    """A subject's height from ground-truth joints, by the template's proportions.

    The template's 14-joint bone lengths at height 1 are compared with the measured ones
    (least squares on the lengths), frame by frame.
    """
    from .viz import SKELETON_EDGES

    t = _template_joints_unit()
    a, b = np.array(SKELETON_EDGES).T
    Lt = np.linalg.norm(t[a] - t[b], axis=-1)
    Lg = np.linalg.norm(joints[:, a] - joints[:, b], axis=-1)
    return (Lg @ Lt) / (Lt @ Lt)


_UNIT = None


def _template_joints_unit():
    global _UNIT
    if _UNIT is None:
        from .motion import from_angles

        _UNIT = from_angles(np.zeros((1, 42)), height=1.0).joint_positions()[0]
    return _UNIT


# ----------------------------------------------------------------------------- commands
def train_from_bags(paths, config: EstimatorConfig, log=print) -> PoseEstimator:
    t0 = time.perf_counter()
    bags = observe_bags(paths, config)
    obs, angles, roots, heights, groups = [], [], [], [], []
    # Validation holds out whole trials: a turned copy (<trial>_yaw<deg>.mcap) is its trial.
    trials = sorted({Path(b.path).stem.split("_yaw")[0] for b in bags})
    for b in bags:
        g = trials.index(Path(b.path).stem.split("_yaw")[0])
        if b.gt_angles is None or b.gt_joints is None:
            raise VoxposeError(f"{b.path}: no ground truth (/ground_truth/joint_states and "
                               "/ground_truth/joints) to train on")
        obs += b.observations
        angles.append(b.gt_angles)
        roots.append(b.gt_joints[:, 0])
        heights.append(_true_height(b.gt_joints))
        groups.append(np.full(len(b.observations), g))
    log(f"voxpose train: {len(obs)} frames from {len(bags)} bags carved and described in "
        f"{time.perf_counter() - t0:.0f} s")
    if not obs:
        raise VoxposeError("no frames to train on")
    ref = common_rig([b.rig for b in bags])
    est = PoseEstimator(config).fit(obs, np.concatenate(angles), np.concatenate(roots),
                                    np.concatenate(heights), np.concatenate(groups), log=log)
    est.reference_rig_ = ref
    log(f"  reference rig: {len(ref)} cameras" if ref is not None else
        "  reference rig: none (the training bags' rigs differ): frames are never re-carved")
    est.train_seconds_ = time.perf_counter() - t0
    return est


def common_rig(rigs):
    """The rig every one of ``rigs`` is (to 1e-9), or None (one missing, or they differ)."""
    rigs = list(rigs)
    if not rigs or any(r is None for r in rigs):
        return None
    first = rigs[0]
    same = all(len(r) == len(first) and r.allclose(first) for r in rigs[1:])
    return first if same else None


def load_config_file(path) -> EstimatorConfig:
    import yaml

    if path is None:
        return EstimatorConfig()
    try:
        d = yaml.safe_load(Path(path).read_text()) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise VoxposeError(f"{path}: cannot read estimator config: {exc}")
    if not isinstance(d, dict):
        raise VoxposeError(f"{path}: estimator config must be a mapping")
    return EstimatorConfig.from_dict(d, source=str(path))


def run_train(args) -> int:
    from .outputs import check_output

    cfg = load_config_file(args.config)
    check_output(args.out)  # before the training, not after it
    est = train_from_bags(args.bag, cfg)
    out = est.save(args.out)
    print(f"voxpose train: wrote {out} ({out.stat().st_size / 1e6:.1f} MB) in "
          f"{est.train_seconds_:.0f} s")
    return 0


def estimate_bag(est: PoseEstimator, path):
    """Run the estimator over a bag: (BagObservations, angles (F,42), joints (F,14,3), seconds)."""
    t0 = time.perf_counter()
    b = observe_bag(path, est.config, turns=est.turns, recarver_for=est.recarver_for,
                    hulls=est.refine)
    if not b.observations:
        raise VoxposeError(f"{path}: no frames could be carved")
    t1 = time.perf_counter()
    angles, joints = est.predict_observations(b.observations)
    t2 = time.perf_counter()
    return b, angles, joints, {"observe_s": t1 - t0, "regress_s": t2 - t1}


def run_estimate(args) -> int:
    from .bag import BagWriter
    from .outputs import atomic_output, check_output

    est = PoseEstimator.load(args.model).set_turns(getattr(args, "turns", 0))
    est.set_recarve(getattr(args, "recarve", None))
    est.set_refine(getattr(args, "refine", "auto") != "never")
    out = check_output(args.out)
    b, angles, joints, t = estimate_bag(est, args.bag)
    with atomic_output(out) as tmp, BagWriter(str(tmp), name=out) as w:
        for s, a, j in zip(b.stamps, angles, joints):
            w.write_joint_state(names.JOINT_STATES_TOPIC, int(s), names.ANGLE_NAMES, a)
            w.write_pose_array(names.JOINTS_TOPIC, int(s), j, frame_id=names.WORLD_FRAME)
    n = len(b.stamps)
    print(f"voxpose estimate: {n} frames of {args.bag} -> {out} "
          f"({n / (t['observe_s'] + t['regress_s']):.0f} frames/s)")
    return 0


def evaluate(est: PoseEstimator, path) -> dict:
    from .metrics import angle_metrics, mpjpe_mm

    b, angles, joints, t = estimate_bag(est, path)
    if b.gt_angles is None:
        raise VoxposeError(f"{path}: no /ground_truth/joint_states to evaluate against")
    m = angle_metrics(angles, b.gt_angles)
    out = {"frames": int(len(angles))}
    out.update(m)
    out["mpjpe_mm"] = float(mpjpe_mm(joints, b.gt_joints)) if b.gt_joints is not None else None
    per_frame = 1e3 * (t["observe_s"] + t["regress_s"]) / len(angles)
    out["fps"] = float(1e3 / per_frame)
    out["ms_per_frame"] = {"carve": float(np.median(b.carve_ms)) if len(b.carve_ms) else None,
                           "describe": float(np.median(b.describe_ms)),
                           "features_and_regression": 1e3 * t["regress_s"] / len(angles)}
    return out


def run_evaluate(args) -> int:
    est = PoseEstimator.load(args.model).set_turns(getattr(args, "turns", 0))
    est.set_recarve(getattr(args, "recarve", None))
    est.set_refine(getattr(args, "refine", "auto") != "never")
    r = evaluate(est, args.bag)
    if args.json:
        keys = ("frames", "mean_rms_deg", "per_joint_rms_deg", "heading_rms_deg",
                "torso_rotation_rms_deg", "mpjpe_mm", "fps")
        print(json.dumps({k: r[k] for k in keys}))
    else:
        print(f"voxpose evaluate: {args.bag}: {r['frames']} frames, mean RMS "
              f"{r['mean_rms_deg']:.2f} deg, heading {r['heading_rms_deg']:.2f} deg, torso "
              f"rotation {r['torso_rotation_rms_deg']:.2f} deg, MPJPE {r['mpjpe_mm']:.0f} mm, "
              f"{r['fps']:.0f} frames/s")
    return 0
