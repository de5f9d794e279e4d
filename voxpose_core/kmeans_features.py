"""K-means soft-vote histograms: the feature baseline of Agarwal and Triggs (CVPR 2004).

Descriptors of the training set are clustered by k-means (k-means++ seeding); a frame's set of
descriptors becomes a histogram over the centres in which every descriptor votes softly for its
few nearest centres with Gaussian weights. The interface matches :class:`voxpose_core.mppca.MPPCA`
(``fit``, ``transform_set``, ``transform_sets``) so the two feature transformations of section 5
are interchangeable in front of the regressor (Table 1, third row).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = [
    "KMeansFeatures", "kmeans", "kmeans_plusplus", "nearest_centres", "squared_distances",
    "soft_votes", "frame_means", "frame_sums", "check_frame_index",
]

# Rows per block when distances to all centres are formed: bounds memory at ~16 MB per block
# for k = 200 whatever the number of samples.
_BLOCK = 8192


def _check_rng(random_state) -> np.random.Generator:
    if isinstance(random_state, np.random.Generator):
        return random_state
    return np.random.default_rng(random_state)


def squared_distances(X: np.ndarray, C: np.ndarray, x_sq: np.ndarray | None = None) -> np.ndarray:
    """Squared Euclidean distances, clipped at zero.

    Parameters
    ----------
    X : ndarray of shape (n, d)
    C : ndarray of shape (k, d)
    x_sq : ndarray of shape (n,), optional
        Precomputed ``(X ** 2).sum(1)``.

    Returns
    -------
    ndarray of shape (n, k)
    """
    if x_sq is None:
        x_sq = np.einsum("nd,nd->n", X, X)
    d2 = x_sq[:, None] - 2.0 * (X @ C.T) + np.einsum("kd,kd->k", C, C)[None, :]
    return np.maximum(d2, 0.0)  # round-off can make a tiny distance negative


def nearest_centres(X: np.ndarray, C: np.ndarray):
    """Index of and squared distance to the nearest centre, in blocks.

    Parameters
    ----------
    X : ndarray of shape (n, d)
    C : ndarray of shape (k, d)

    Returns
    -------
    labels : ndarray of shape (n,), int
    min_d2 : ndarray of shape (n,)
    """
    labels = np.empty(len(X), dtype=np.int64)
    min_d2 = np.empty(len(X))
    for a in range(0, len(X), _BLOCK):
        d2 = squared_distances(X[a:a + _BLOCK], C)
        labels[a:a + _BLOCK] = np.argmin(d2, axis=1)
        min_d2[a:a + _BLOCK] = d2[np.arange(len(d2)), labels[a:a + _BLOCK]]
    return labels, min_d2


def kmeans_plusplus(X: np.ndarray, k: int, rng: np.random.Generator, n_trials: int | None = None):
    """Greedy k-means++ seeding (Arthur and Vassilvitskii 2007).

    Each new centre is the best of ``n_trials`` candidates drawn with probability proportional
    to the squared distance to the nearest chosen centre (the best being the one that lowers the
    potential most), as in scikit-learn.

    Parameters
    ----------
    X : ndarray of shape (n, d)
    k : int
    rng : numpy.random.Generator
    n_trials : int, optional
        Candidates per centre; default ``2 + int(ln k)``.

    Returns
    -------
    ndarray of shape (k, d)
        Rows of X.
    """
    n = len(X)
    if n_trials is None:
        n_trials = 2 + int(np.log(k))
    x_sq = np.einsum("nd,nd->n", X, X)
    idx = [int(rng.integers(n))]
    closest = squared_distances(X, X[idx], x_sq)[:, 0]
    for _ in range(1, k):
        pot = closest.sum()
        if pot <= 0:  # fewer distinct points than k: pick any not yet chosen
            cand = rng.choice(np.setdiff1d(np.arange(n), idx), size=1)
        else:
            cand = np.searchsorted(np.cumsum(closest), rng.random(n_trials) * pot)
            cand = np.minimum(cand, n - 1)
        d2 = np.minimum(closest[None, :], squared_distances(X, X[cand], x_sq).T)
        best = int(np.argmin(d2.sum(axis=1)))
        idx.append(int(cand[best]))
        closest = d2[best]
    return X[np.array(idx)].copy()


def _centre_sums(X: np.ndarray, labels: np.ndarray, k: int):
    """Per-cluster sums (k, d) and counts (k,) through a one-hot sparse product."""
    onehot = sp.csr_matrix((np.ones(len(X)), labels, np.arange(len(X) + 1)), shape=(len(X), k))
    return np.asarray(onehot.T @ X), np.bincount(labels, minlength=k).astype(np.float64)


def kmeans(X: np.ndarray, k: int, rng=None, max_iter: int = 100, tol: float = 1e-4):
    """Lloyd's k-means from a k-means++ seeding.

    Parameters
    ----------
    X : ndarray of shape (n, d)
    k : int
        Number of clusters, ``1 <= k <= n``.
    rng : numpy.random.Generator or int or None
    max_iter : int
    tol : float
        Stop when the squared centre shift summed over centres falls below
        ``tol * mean per-dimension variance of X`` (scale-free), or labels stop changing.

    Returns
    -------
    centres : ndarray of shape (k, d)
    labels : ndarray of shape (n,), int
    inertia : float
        Sum of squared distances to the nearest centre.
    n_iter : int

    Notes
    -----
    An emptied cluster is moved to the point farthest from its centre, so all k centres stay
    in use.
    """
    X = np.asarray(X, dtype=np.float64)
    n = len(X)
    if not 1 <= k <= n:
        raise ValueError(f"k must be between 1 and the number of samples {n}, got {k}")
    rng = _check_rng(rng)
    centres = kmeans_plusplus(X, k, rng)
    threshold = tol * float(np.mean(np.var(X, axis=0)))
    labels = np.full(n, -1)
    n_iter = 0
    for n_iter in range(1, max_iter + 1):
        new_labels, d2 = nearest_centres(X, centres)
        sums, counts = _centre_sums(X, new_labels, k)
        empty = np.flatnonzero(counts == 0)
        if len(empty):
            far = np.argsort(d2)[::-1][: len(empty)]
            new_labels[far] = empty
            sums, counts = _centre_sums(X, new_labels, k)
        # a cluster still empty after the move (its only points were moved away) stays put
        new_centres = np.where(counts[:, None] > 0, sums / np.maximum(counts, 1)[:, None], centres)
        shift = float(((new_centres - centres) ** 2).sum())
        same = np.array_equal(new_labels, labels)
        centres, labels = new_centres, new_labels
        if same or shift <= threshold:
            break
    labels, d2 = nearest_centres(X, centres)
    return centres, labels, float(d2.sum()), n_iter


def soft_votes(X: np.ndarray, centres: np.ndarray, sigma: float, n_neighbors: int) -> sp.csr_matrix:
    """Gaussian soft votes of each descriptor for its nearest centres.

    Descriptor n gives centre j (one of its ``n_neighbors`` nearest) the weight
    ``exp(-(d2_nj - d2_n,min) / (2 sigma^2))``, normalised so that each descriptor casts one
    vote in total. Subtracting the nearest distance changes nothing after normalisation and
    keeps a far-away descriptor from underflowing to no vote at all.

    Parameters
    ----------
    X : ndarray of shape (n, d)
    centres : ndarray of shape (k, d)
    sigma : float
    n_neighbors : int

    Returns
    -------
    scipy.sparse.csr_matrix of shape (n, k)
        Rows sum to one.
    """
    k = len(centres)
    m = min(int(n_neighbors), k)
    cols = np.empty((len(X), m), dtype=np.int64)
    vals = np.empty((len(X), m))
    for a in range(0, len(X), _BLOCK):
        d2 = squared_distances(X[a:a + _BLOCK], centres)
        nn = np.argpartition(d2, m - 1, axis=1)[:, :m] if m < k else np.broadcast_to(np.arange(k), d2.shape)
        dn = np.take_along_axis(d2, nn, axis=1)
        w = np.exp(-(dn - dn.min(axis=1, keepdims=True)) / (2.0 * sigma ** 2))
        cols[a:a + _BLOCK], vals[a:a + _BLOCK] = nn, w / w.sum(axis=1, keepdims=True)
    return sp.csr_matrix((vals.ravel(), cols.ravel(), np.arange(len(X) + 1) * m), shape=(len(X), k))


def check_frame_index(frame_index: np.ndarray, n_rows: int, n_frames: int | None = None):
    """Validate the frame of every descriptor.

    Parameters
    ----------
    frame_index : ndarray of shape (n_rows,), int
    n_rows : int
    n_frames : int, optional
        Default ``frame_index.max() + 1``.

    Returns
    -------
    frame_index : ndarray of shape (n_rows,), int64
    n_frames : int
    """
    frame_index = np.asarray(frame_index, dtype=np.int64).ravel()
    if len(frame_index) != n_rows:
        raise ValueError(f"frame_index has {len(frame_index)} entries for {n_rows} descriptors")
    if n_frames is None:
        n_frames = int(frame_index.max()) + 1 if len(frame_index) else 0
    if len(frame_index) and (frame_index.min() < 0 or frame_index.max() >= n_frames):
        raise ValueError(f"frame_index must lie in [0, {n_frames})")
    return frame_index, int(n_frames)


def frame_sums(votes, frame_index: np.ndarray, n_frames: int) -> np.ndarray:
    """Sum per-descriptor rows (n, k), dense or sparse, over their frames: (n_frames, k)."""
    member = sp.csr_matrix((np.ones(len(frame_index)), frame_index, np.arange(len(frame_index) + 1)),
                           shape=(len(frame_index), n_frames))
    out = member.T @ votes
    return np.asarray(out.toarray() if sp.issparse(out) else out)


def frame_means(votes, frame_index: np.ndarray, n_frames: int | None = None) -> np.ndarray:
    """Average per-descriptor rows over the frames they belong to.

    Parameters
    ----------
    votes : ndarray or sparse matrix of shape (n, k)
    frame_index : ndarray of shape (n,), int
        Frame of each descriptor, in ``[0, n_frames)``.
    n_frames : int, optional
        Default ``frame_index.max() + 1``.

    Returns
    -------
    ndarray of shape (n_frames, k)
        Mean row of each frame; a frame with no descriptors gets a row of zeros.
    """
    frame_index, n_frames = check_frame_index(frame_index, votes.shape[0], n_frames)
    counts = np.bincount(frame_index, minlength=n_frames).astype(np.float64)
    return frame_sums(votes, frame_index, n_frames) / np.maximum(counts, 1.0)[:, None]


class KMeansFeatures:
    """Histogram of soft votes over k-means centres (Agarwal and Triggs 2004).

    Parameters
    ----------
    n_clusters : int
        K, the length of the feature vector.
    n_neighbors : int
        How many nearest centres share each descriptor's vote.
    sigma : float, optional
        Width of the Gaussian vote weights. Default: learned, the RMS distance of the training
        descriptors to their nearest centre, so that the softness follows the cluster scale.
    max_iter, tol : int, float
        Passed to :func:`kmeans`.
    max_samples : int, optional
        Cluster a random subset of at most this many descriptors (k-means cost is linear in n).
    random_state : int, numpy.random.Generator or None

    Attributes
    ----------
    cluster_centers_ : ndarray of shape (n_clusters, d)
    sigma_ : float
    inertia_ : float
        On the (sub)sample clustered.
    n_iter_ : int
    """

    def __init__(self, n_clusters: int = 200, n_neighbors: int = 5, sigma: float | None = None,
                 max_iter: int = 100, tol: float = 1e-4, max_samples: int | None = None,
                 random_state=None):
        self.n_clusters = n_clusters
        self.n_neighbors = n_neighbors
        self.sigma = sigma
        self.max_iter = max_iter
        self.tol = tol
        self.max_samples = max_samples
        self.random_state = random_state

    def _check_params(self, n_samples: int):
        if int(self.n_clusters) != self.n_clusters or not 1 <= self.n_clusters <= n_samples:
            raise ValueError(f"n_clusters must be an integer in [1, n_samples={n_samples}], "
                             f"got {self.n_clusters!r}")
        if int(self.n_neighbors) != self.n_neighbors or self.n_neighbors < 1:
            raise ValueError(f"n_neighbors must be a positive integer, got {self.n_neighbors!r}")
        if self.sigma is not None and not self.sigma > 0:
            raise ValueError(f"sigma must be positive or None, got {self.sigma!r}")

    def fit(self, X: np.ndarray) -> "KMeansFeatures":
        """Cluster the training descriptors.

        Parameters
        ----------
        X : ndarray of shape (n_samples, d)
            All descriptors of all training frames, stacked.
        """
        X = np.asarray(X, dtype=np.float64)
        self._check_params(len(X))
        rng = _check_rng(self.random_state)
        if self.max_samples is not None and len(X) > self.max_samples:
            X = X[rng.choice(len(X), int(self.max_samples), replace=False)]
        self.cluster_centers_, _, self.inertia_, self.n_iter_ = kmeans(
            X, int(self.n_clusters), rng, self.max_iter, self.tol)
        rms = np.sqrt(self.inertia_ / len(X))
        self.sigma_ = float(self.sigma) if self.sigma is not None else float(rms if rms > 0 else 1.0)
        return self

    def _check_fitted(self):
        if not hasattr(self, "cluster_centers_"):
            raise RuntimeError("this KMeansFeatures is not fitted yet: call fit(X) first")

    def predict(self, X: np.ndarray) -> np.ndarray:
        """Nearest centre of each descriptor, shape (n,)."""
        self._check_fitted()
        return nearest_centres(np.asarray(X, dtype=np.float64), self.cluster_centers_)[0]

    def votes(self, X: np.ndarray) -> sp.csr_matrix:
        """Per-descriptor soft votes, sparse (n, n_clusters), rows summing to one."""
        self._check_fitted()
        return soft_votes(np.asarray(X, dtype=np.float64), self.cluster_centers_, self.sigma_,
                          self.n_neighbors)

    def transform_set(self, descriptors: np.ndarray) -> np.ndarray:
        """Feature vector of one frame: the normalised histogram of soft votes.

        Parameters
        ----------
        descriptors : ndarray of shape (n_sc, d)

        Returns
        -------
        ndarray of shape (n_clusters,)
            Sums to one (all zeros for an empty set).
        """
        self._check_fitted()
        descriptors = np.asarray(descriptors, dtype=np.float64).reshape(-1, self.cluster_centers_.shape[1])
        if len(descriptors) == 0:
            return np.zeros(len(self.cluster_centers_))
        return np.asarray(self.votes(descriptors).mean(axis=0)).ravel()

    def transform_sets(self, descriptors: np.ndarray, frame_index: np.ndarray,
                       n_frames: int | None = None) -> np.ndarray:
        """Feature vectors of many frames at once.

        Parameters
        ----------
        descriptors : ndarray of shape (n, d)
            Descriptors of all frames, stacked.
        frame_index : ndarray of shape (n,), int
            Frame of each descriptor.
        n_frames : int, optional

        Returns
        -------
        ndarray of shape (n_frames, n_clusters)
            Rows sum to one (zeros for a frame without descriptors).
        """
        return frame_means(self.votes(descriptors), frame_index, n_frames)
