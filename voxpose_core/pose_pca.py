"""Pose space parameterisation (Sun et al. 2006, section 2): PCA of an angle encoding, eq. 1.

The regressor predicts a low-dimensional PCA code of the pose, and the code is decoded back to
the contract's 42 angles (docs/interfaces.md). PCA is linear and so is the regressor's output
(a kernel-weighted combination of training codes), so the space they work in must not have
seams: the raw torso heading jumps from +180 to -180 degrees on every turn of a turning walk,
and any average of codes on both sides of the jump (what a smooth regressor outputs for a
pose near the seam) decodes to a heading near 0, 180 degrees wrong.

Encodings (``encoding=``):

``"torso6d"`` (default)
    The torso rotation R = Ry(torso_y) Rx(torso_x) Rz(torso_z) as its first two columns
    (6 numbers, Zhou et al. CVPR 2019: the smallest convenient representation of SO(3) that is
    continuous everywhere), the 39 limb angles as (cos, sin) pairs. 84 dimensions. No seam at
    the heading's +-180 and none at gimbal lock (pitch +-90 degrees, where the canonical
    heading and roll both jump by 180). Decoded by Gram-Schmidt and the canonical
    decomposition of R; limbs by atan2.
``"sincos"``
    Every angle as (cos, sin). 84 dimensions. No heading seam, but the torso still tears
    at gimbal lock.
``"heading"``
    Only the heading as (cos, sin), the other 41 angles raw. 43 dimensions.
``"raw"``
    The 42 angles as they are: the paper's y'. Tears at the heading seam.

All non-raw encodings are locally isometric to the angles in radians (|d(cos, sin)| = 2 sin(d/2)
~ d; a rotation by d moves the two 6-D columns by d to d sqrt 2), so PCA's least-squares
criterion is, to first order, the contract's metric on squared angle errors.

Per-dimension scaling (``scale=True``, off by default) is deliberately not the default: it gives
a wrist twist with 1 degree of jitter the same weight as the heading, spends components on
noise, and moves the PCA's criterion away from the metric, which weighs every angle equally in
degrees. ``whiten=True`` divides the codes by the square root of their eigenvalues.
"""

from __future__ import annotations

import numpy as np

from .metrics import (TORSO_X, TORSO_Y, TORSO_Z, canonical_torso, torso_angles_from_matrix,
                      torso_matrix, wrap_pi)
from .names import ANGLE_NAMES

ENCODINGS = ("torso6d", "sincos", "heading", "raw")
N_ANGLES = len(ANGLE_NAMES)
_TORSO = np.array([TORSO_X, TORSO_Y, TORSO_Z])
_LIMBS = np.array([i for i in range(N_ANGLES) if i not in _TORSO])


def encoded_dim(encoding):
    """Number of columns of ``encode_angles(..., encoding)``."""
    return {"torso6d": 6 + 2 * len(_LIMBS), "sincos": 2 * N_ANGLES,
            "heading": N_ANGLES + 1, "raw": N_ANGLES}[_check_encoding(encoding)]


def _check_encoding(encoding):
    if encoding not in ENCODINGS:
        raise ValueError(f"encoding must be one of {ENCODINGS}, got {encoding!r}")
    return encoding


def encode_angles(angles, encoding="torso6d"):
    """Map angle vectors to a seam-free Euclidean encoding.

    Parameters
    ----------
    angles : array_like, shape ``(N, 42)``, radians, contract order.
    encoding : one of ``ENCODINGS``.

    Returns
    -------
    ndarray, shape ``(N, encoded_dim(encoding))``. Column layout: ``torso6d`` = R[:, 0], R[:, 1]
    then (cos, sin) of each limb angle; ``sincos`` = (cos, sin) of each angle; ``heading`` =
    the 42 angles with torso_y replaced by cos and one appended sin column.
    """
    a = np.atleast_2d(np.asarray(angles, dtype=float))
    if a.shape[-1] != N_ANGLES:
        raise ValueError(f"expected angles of shape (N, 42), got {a.shape}")
    enc = _check_encoding(encoding)
    if enc == "raw":
        return a.copy()
    if enc == "heading":
        e = np.concatenate([a, np.sin(a[:, [TORSO_Y]])], axis=1)
        e[:, TORSO_Y] = np.cos(a[:, TORSO_Y])
        return e
    if enc == "sincos":
        return np.stack([np.cos(a), np.sin(a)], axis=-1).reshape(len(a), -1)
    R = torso_matrix(a[:, TORSO_X], a[:, TORSO_Y], a[:, TORSO_Z])
    limbs = a[:, _LIMBS]
    return np.concatenate([R[:, :, 0], R[:, :, 1],
                           np.stack([np.cos(limbs), np.sin(limbs)], -1).reshape(len(a), -1)],
                          axis=1)


def torso_columns(encoding):
    """Indices of the columns of ``encode_angles(..., encoding)`` that encode the torso."""
    enc = _check_encoding(encoding)
    if enc == "torso6d":
        return np.arange(6)
    if enc == "sincos":
        return np.sort(np.concatenate([2 * _TORSO, 2 * _TORSO + 1]))
    if enc == "heading":
        return np.sort(np.append(_TORSO, N_ANGLES))
    return np.sort(_TORSO)


def rotation_from_6d(c1, c2, eps=1e-12):
    """Nearest-by-Gram-Schmidt rotation from two approximate columns.

    Parameters
    ----------
    c1, c2 : ndarrays, shape ``(N, 3)``; need not be unit or orthogonal (a PCA reconstruction
        or a regressor's average is neither).

    Returns
    -------
    ndarray, shape ``(N, 3, 3)``, proper rotations whose first column is c1's direction.
    """
    b1 = c1 / np.maximum(np.linalg.norm(c1, axis=1, keepdims=True), eps)
    u2 = c2 - np.sum(b1 * c2, axis=1, keepdims=True) * b1
    b2 = u2 / np.maximum(np.linalg.norm(u2, axis=1, keepdims=True), eps)
    b3 = np.cross(b1, b2)
    return np.stack([b1, b2, b3], axis=-1)


def decode_angles(encoded, encoding="torso6d"):
    """Inverse of ``encode_angles``, also for codes that are off the encoding's manifold.

    Parameters
    ----------
    encoded : array_like, shape ``(N, encoded_dim(encoding))``.
    encoding : one of ``ENCODINGS``.

    Returns
    -------
    ndarray, shape ``(N, 42)``, radians: the torso triple canonical (torso_x in
    [-pi/2, pi/2], torso_y and torso_z in (-pi, pi]); angles decoded from (cos, sin) pairs in
    (-pi, pi] (atan2 ignores the pair's length, which averaging shrinks).
    """
    e = np.atleast_2d(np.asarray(encoded, dtype=float))
    enc = _check_encoding(encoding)
    if e.shape[-1] != encoded_dim(enc):
        raise ValueError(f"expected codes with {encoded_dim(enc)} columns for {enc!r}, "
                         f"got {e.shape}")
    if enc == "raw":
        return canonical_torso(e)
    if enc == "heading":
        a = e[:, :N_ANGLES].copy()
        a[:, TORSO_Y] = np.arctan2(e[:, N_ANGLES], e[:, TORSO_Y])
        return canonical_torso(a)
    if enc == "sincos":
        cs = e.reshape(len(e), N_ANGLES, 2)
        return canonical_torso(np.arctan2(cs[..., 1], cs[..., 0]))
    a = np.empty((len(e), N_ANGLES))
    R = rotation_from_6d(e[:, 0:3], e[:, 3:6])
    a[:, TORSO_X], a[:, TORSO_Y], a[:, TORSO_Z] = torso_angles_from_matrix(R)
    cs = e[:, 6:].reshape(len(e), len(_LIMBS), 2)
    a[:, _LIMBS] = wrap_pi(np.arctan2(cs[..., 1], cs[..., 0]))
    return a


def n_components_for_variance(eigenvalues, variance):
    """Eq. 1: the smallest M whose leading eigenvalues hold more than ``variance`` of the total.

    Parameters
    ----------
    eigenvalues : array_like, shape ``(D,)``, sorted in decreasing order, >= 0.
    variance : float in (0, 1]; 1.0 (or more) keeps every component.

    Returns
    -------
    int in [1, D].
    """
    lam = np.asarray(eigenvalues, dtype=float)
    if variance >= 1.0:
        return len(lam)
    frac = np.cumsum(lam) / np.sum(lam)
    # strict '>' as in eq. 1; the relative tolerance stops round-off from adding a component
    # when a fraction equals the threshold exactly
    return int(min(np.searchsorted(frac, variance * (1 + 1e-12), side="right") + 1, len(lam)))


def pca_eigh(E):
    """Principal axes of rows ``E (N, D)``: mean ``(D,)``, eigenvalues ``(D,)`` decreasing,
    eigenvectors ``(D, D)`` as columns. Uses the SVD of the centred data (no covariance
    matrix is formed, so tiny eigenvalues keep their digits)."""
    mean = E.mean(axis=0)
    _, s, vt = np.linalg.svd(E - mean, full_matrices=False)
    lam = s**2 / max(len(E) - 1, 1)
    V = vt.T
    if V.shape[1] < E.shape[1]:  # fewer samples than dimensions: pad with null directions
        q, _ = np.linalg.qr(np.concatenate([V, np.eye(E.shape[1])], axis=1))
        V = np.concatenate([V, q[:, V.shape[1]:E.shape[1]]], axis=1)
        lam = np.concatenate([lam, np.zeros(E.shape[1] - len(lam))])
    # sign convention: largest |entry| of each axis positive, so refits are reproducible
    sgn = np.sign(V[np.argmax(np.abs(V), axis=0), np.arange(V.shape[1])])
    return mean, lam, V * np.where(sgn == 0, 1.0, sgn)


class PosePCA:
    """Low-dimensional pose space: PCA (eq. 1) of a seam-free encoding of the 42 angles.

    Parameters
    ----------
    variance : float, default 0.90
        Eq. 1's threshold: keep the smallest M whose eigenvalue fraction exceeds it.
    n_components : int or None
        If given, overrides ``variance``.
    encoding : {"torso6d", "sincos", "heading", "raw"}, default "torso6d"
        See the module docstring.
    scale : bool, default False
        Divide each encoded dimension by its std before the PCA.
    whiten : bool, default False
        Divide the codes by sqrt(eigenvalue) so each has unit variance.
    keep_torso : bool, default False
        Pass the torso's encoded columns (6 for torso6d) through unreduced, ahead of the PCA
        codes of the other columns, to which eq. 1 (and ``n_components``) then applies. Eq. 1
        on everything drops the heading whenever it holds less than 1 - ``variance`` of the
        total variance (e.g. limb-heavy data with little turning), and the heading is the
        angle whose errors matter most.

    Attributes
    ----------
    n_components_ : int, M (including the kept torso columns if ``keep_torso``).
    mean_ : ndarray ``(D,)``, the encoded mean (D = ``encoded_dim(encoding)``).
    scale_ : ndarray ``(D,)``, per-dimension divisor (ones unless ``scale``).
    components_ : ndarray ``(M, D)``, orthonormal rows: the principal axes (after unit rows
        on the torso columns if ``keep_torso``).
    eigenvalues_ : ndarray, the full spectrum of the PCA'd columns, decreasing.
    explained_variance_ : ndarray ``(M,)``.
    explained_variance_ratio_ : ndarray ``(M,)``, each kept eigenvalue over the total.
    """

    def __init__(self, variance=0.90, n_components=None, encoding="torso6d",
                 scale=False, whiten=False, keep_torso=False):
        self.keep_torso = keep_torso
        self.variance = variance
        self.n_components = n_components
        self.encoding = encoding
        self.scale = scale
        self.whiten = whiten

    def _check_params(self):
        _check_encoding(self.encoding)
        if self.n_components is None and not (0.0 < float(self.variance) <= 1.0):
            raise ValueError(f"variance must be in (0, 1], got {self.variance!r}")
        if self.n_components is not None and int(self.n_components) < 1:
            raise ValueError(f"n_components must be >= 1, got {self.n_components!r}")

    def encode(self, angles):
        """``(N, 42)`` radians -> ``(N, D)`` encoding (before centring)."""
        return encode_angles(angles, self.encoding)

    def decode(self, encoded):
        """``(N, D)`` encoding -> ``(N, 42)`` radians, canonical torso."""
        return decode_angles(encoded, self.encoding)

    def fit(self, angles, y=None):
        """Fit the pose space to training poses ``angles (N, 42)`` (radians)."""
        self._check_params()
        E = self.encode(angles)
        if len(E) < 2:
            raise ValueError("PosePCA.fit needs at least 2 poses")
        sd = E.std(axis=0) if self.scale else np.ones(E.shape[1])
        self.scale_ = np.where(sd > 1e-12, sd, 1.0)
        Es = E / self.scale_
        D = Es.shape[1]
        kept = torso_columns(self.encoding) if self.keep_torso else np.zeros(0, dtype=int)
        rest = np.setdiff1d(np.arange(D), kept)
        mean_r, lam, V = pca_eigh(Es[:, rest])
        self.eigenvalues_ = lam
        if self.n_components is not None:
            M = min(int(self.n_components), len(lam))
        else:
            M = n_components_for_variance(lam, float(self.variance))  # eq. 1
        # One orthonormal map for both cases: rows = unit vectors on the kept torso columns
        # (which bypass eq. 1), then the principal axes of the remaining columns.
        B = np.zeros((len(kept) + M, D))
        B[np.arange(len(kept)), kept] = 1.0
        B[len(kept):, rest] = V[:, :M].T
        mean = np.empty(D)
        mean[rest] = mean_r
        mean[kept] = Es[:, kept].mean(axis=0)
        self.mean_ = mean * self.scale_
        self.components_ = B
        self.n_components_ = len(B)
        var_kept = Es[:, kept].var(axis=0, ddof=1)
        self.explained_variance_ = np.concatenate([var_kept, lam[:M]])
        self.explained_variance_ratio_ = self.explained_variance_ / (var_kept.sum() + lam.sum())
        return self

    def _code_scale(self):
        if not self.whiten:
            return np.ones(self.n_components_)
        return np.sqrt(np.maximum(self.explained_variance_, 1e-300))

    def transform(self, angles):
        """Pose codes: ``(N, 42)`` radians -> ``(N, M)``."""
        E = (self.encode(angles) - self.mean_) / self.scale_
        return (E @ self.components_.T) / self._code_scale()

    def fit_transform(self, angles, y=None):
        return self.fit(angles).transform(angles)

    def inverse_transform(self, codes):
        """Codes ``(N, M)`` -> angles ``(N, 42)`` radians (canonical torso)."""
        Z = np.atleast_2d(np.asarray(codes, dtype=float)) * self._code_scale()
        if Z.shape[-1] != self.n_components_:
            raise ValueError(f"expected codes of shape (N, {self.n_components_}), got {Z.shape}")
        return self.decode(Z @ self.components_ * self.scale_ + self.mean_)

    # --- plain-array state, for model files read with allow_pickle=False
    def to_arrays(self, prefix="pose_pca_"):
        """Learned state as a dict of numpy arrays (strings as 0-d unicode arrays)."""
        return {prefix + "encoding": np.array(self.encoding),
                prefix + "whiten": np.array(bool(self.whiten)),
                prefix + "mean": self.mean_, prefix + "scale": self.scale_,
                prefix + "components": self.components_,
                prefix + "eigenvalues": self.eigenvalues_,
                prefix + "explained_variance": self.explained_variance_,
                prefix + "explained_variance_ratio": self.explained_variance_ratio_,
                prefix + "n_components": np.array(self.n_components_)}

    @classmethod
    def from_arrays(cls, arrays, prefix="pose_pca_"):
        """Inverse of ``to_arrays``; raises KeyError naming a missing array."""
        p = cls(encoding=str(arrays[prefix + "encoding"]),
                whiten=bool(arrays[prefix + "whiten"]))
        p.mean_ = np.asarray(arrays[prefix + "mean"], dtype=float)
        p.scale_ = np.asarray(arrays[prefix + "scale"], dtype=float)
        p.components_ = np.asarray(arrays[prefix + "components"], dtype=float)
        p.eigenvalues_ = np.asarray(arrays[prefix + "eigenvalues"], dtype=float)
        p.n_components_ = int(arrays[prefix + "n_components"])
        p.n_components = p.n_components_
        p.explained_variance_ = np.asarray(arrays[prefix + "explained_variance"], dtype=float)
        p.explained_variance_ratio_ = np.asarray(arrays[prefix + "explained_variance_ratio"],
                                                 dtype=float)
        return p
