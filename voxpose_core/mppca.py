"""Mixture of probabilistic PCA by EM and the Bayesian feature vector (Sun et al. 2006, section 5).

Model (Tipping and Bishop 1999): ``p(t) = sum_i pi_i N(t; mu_i, C_i)`` with
``C_i = W_i W_i^T + sigma_i^2 I``, ``W_i`` of shape (d, q). A frame's shape-context descriptors
``t_1 .. t_Nsc`` become the feature vector of eq. 5, the mean posterior responsibility
``x_i = mean_n p(i | t_n)``.

Numerics
    No d x d matrix is ever inverted or factorised. With ``M_i = W_i^T W_i + sigma_i^2 I``
    (q x q) and its Cholesky factor ``L_i``:

    * Woodbury: ``C^-1 = (I - W M^-1 W^T) / sigma^2``, so the Mahalanobis distance is
      ``(|t - mu|^2 - |V^T (t - mu)|^2) / sigma^2`` with the "whitened loadings"
      ``V = W L^-T`` (``V V^T = W M^-1 W^T``);
    * determinant lemma: ``log|C| = (d - q) log sigma^2 + log|M|``.

    Responsibilities are normalised in the log domain (log-sum-exp). One pass over the data
    per iteration, in blocks of rows, forms the projections ``T V`` for all components with a
    single BLAS product, evaluates the E-step and accumulates the sufficient statistics of the
    M-step (``sum_n R_ni``, ``sum_n R_ni t_n``, ``sum_n R_ni |t_n|^2``,
    ``sum_n R_ni t_n (t_n^T V_i)``), from which ``S_i W_i`` follows without forming the d x d
    responsibility-weighted covariance ``S_i``. The data are centred on their global mean inside
    the estimator, which keeps ``sum R t t^T V - N mu mu^T V`` well conditioned.

M-step (Tipping and Bishop 1999, appendix C)
    ``pi_i = N_i / N``, ``mu_i = sum_n R_ni t_n / N_i``, then with ``S_i`` taken about the new
    mean, ``W_i' = S_i W_i (sigma_i^2 I + M_i^-1 W_i^T S_i W_i)^-1`` and
    ``sigma_i'^2 = tr(S_i - S_i W_i M_i^-1 W_i'^T) / d``. Both stages increase the likelihood,
    so the log-likelihood never decreases (up to the safeguards below).

Safeguards against a collapsing component
    * ``sigma_i^2`` is floored at ``reg`` times the mean per-dimension variance of the data
      (a relative floor: descriptors have no natural unit), which bounds the density of a
      component that has settled on a few points lying in a q-dimensional flat.
    * A component whose effective number of points ``N_i`` falls below ``n_latent + 1`` (too
      few to support a mean and q directions) is *reinitialised*, not dropped: it is moved onto
      the worst-explained training sample and takes half the weight, the loadings and the noise
      variance of the component most responsible for that sample (a split of the region that
      fits worst). ``n_reinit_`` counts these events; an iteration with one may lower the
      log-likelihood, and convergence is not declared on it.
"""

from __future__ import annotations

import warnings

import numpy as np
import scipy.sparse as sp

from .kmeans_features import (_check_rng, check_frame_index, frame_sums, kmeans, kmeans_plusplus,
                              nearest_centres)

__all__ = [
    "MPPCA", "ConvergenceWarning", "ppca_log_prob", "ppca_precompute", "ppca_m_step",
    "augmented_loadings", "responsibilities", "local_ppca",
]

_LOG_2PI = np.log(2.0 * np.pi)
# Elements per block of the (rows, K, q) projection array: ~64 MB in float64.
_BLOCK_ELEMENTS = 1 << 23
# Responsibilities below this are treated as zero in the M-step statistics. In 200 dimensions a
# descriptor is explained by a handful of components, so this makes the largest accumulation
# (sum R t t^T V) a sparse product; the dropped mass is below 1e-12 per sample and component.
_R_EPS = 1e-12
# k-means for the initialisation runs on at most this many rows per component (its cost, like
# that of k-means++ seeding, is linear in the rows; the clusters are then re-assigned on all).
_INIT_ROWS_PER_COMPONENT = 50
# Worst-explained samples remembered per pass as reinitialisation targets.
_N_WORST = 16
# Components whose responsibility for a row reaches this at a full E-step stay "active" for
# that row in the sparse E-steps that follow (Neal and Hinton 1998); the others are frozen at 0.
_ACTIVE_EPS = 1e-8


# Feature path (transform_set[s]): shifted log joints below this give a responsibility of 0.
_LOG_TINY = -700.0


class ConvergenceWarning(UserWarning):
    """EM stopped at ``max_iter`` before the relative change of the log-likelihood fell below ``tol``."""


# ---------------------------------------------------------------------------------------------
# Pure numerics


def ppca_precompute(W: np.ndarray, sigma2: np.ndarray):
    """Whitened loadings and log-determinants of the PPCA covariances (Woodbury, det lemma).

    Parameters
    ----------
    W : ndarray of shape (K, d, q)
        Loadings.
    sigma2 : ndarray of shape (K,)
        Isotropic noise variances.

    Returns
    -------
    V : ndarray of shape (K, d, q)
        ``W L^-T`` with ``L L^T = M = W^T W + sigma^2 I``, so that ``V V^T = W M^-1 W^T``.
    chol : ndarray of shape (K, q, q)
        Lower Cholesky factors L of M.
    log_det : ndarray of shape (K,)
        ``log|W W^T + sigma^2 I| = (d - q) log sigma^2 + log|M|``.
    """
    K, d, q = W.shape
    M = np.einsum("kdi,kdj->kij", W, W) + sigma2[:, None, None] * np.eye(q)[None]
    chol = np.linalg.cholesky(M)
    # V^T = L^-1 W^T: q x q solves, batched over components in one call (no Python loop, and
    # no per-call BLAS threading overhead)
    V = np.linalg.solve(chol, W.transpose(0, 2, 1)).transpose(0, 2, 1)
    log_det = (d - q) * np.log(sigma2) + 2.0 * np.log(np.diagonal(chol, axis1=1, axis2=2)).sum(1)
    return V, chol, log_det


def augmented_loadings(means: np.ndarray, V: np.ndarray, dtype=np.float64) -> np.ndarray:
    """``[[V_1 .. V_K], [-mu_1^T V_1 .. -mu_K^T V_K]]`` for one product ``[x, 1] @ V_aug``.

    Appending a 1 to every row lets a single BLAS product return the centred projections
    ``V_k^T (x - mu_k)`` of all components, with no separate subtraction pass.

    Parameters
    ----------
    means : ndarray of shape (K, d)
    V : ndarray of shape (K, d, q)
    dtype : numpy dtype
        Of the product (float32 halves its cost).

    Returns
    -------
    ndarray of shape (d + 1, K q)
    """
    K, d, q = V.shape
    top = V.transpose(1, 0, 2).reshape(d, K * q)
    return np.vstack([top, -np.einsum("kd,kdq->kq", means, V).reshape(1, K * q)]).astype(dtype)


def _log_prob_and_projections(X, x_sq, means, V, sigma2, log_det, V_aug=None):
    """Per-component log-densities of a block of rows, and the centred projections they used.

    Parameters
    ----------
    X : ndarray of shape (n, d)
    x_sq : ndarray of shape (n,)
        ``|x|^2`` of each row.
    means : ndarray of shape (K, d)
    V : ndarray of shape (K, d, q)
        Whitened loadings from :func:`ppca_precompute`.
    sigma2, log_det : ndarray of shape (K,)
    V_aug : ndarray of shape (d + 1, K q), optional
        :func:`augmented_loadings` (computed here if omitted). The projection product is the
        dominant cost; its dtype is the dtype of ``V_aug``, everything else is float64.

    Returns
    -------
    log_prob : ndarray of shape (n, K)
        ``log N(x; mu_k, W_k W_k^T + sigma_k^2 I)``.
    z : ndarray of shape (n, K, q)
        ``V_k^T (x - mu_k)``.
    """
    n, d = X.shape
    K, _, q = V.shape
    if V_aug is None:
        V_aug = augmented_loadings(means, V)
    Xa = np.empty((n, d + 1), dtype=V_aug.dtype)
    Xa[:, :d], Xa[:, d] = X, 1.0
    z = (Xa @ V_aug).reshape(n, K, q)  # one BLAS product for all components
    e2 = x_sq[:, None] - 2.0 * (X @ means.T) + np.einsum("kd,kd->k", means, means)[None]
    # Woodbury: (x-mu)^T C^-1 (x-mu) = (|x-mu|^2 - |V^T (x-mu)|^2) / sigma^2 >= 0
    z2 = np.einsum("nkq,nkq->nk", z, z, dtype=np.float64)
    maha = np.maximum(e2 - z2, 0.0) / sigma2[None]
    return -0.5 * (d * _LOG_2PI + log_det[None] + maha), z


def ppca_log_prob(X: np.ndarray, means: np.ndarray, W: np.ndarray, sigma2: np.ndarray) -> np.ndarray:
    """Log-density of every row under every PPCA component, without any d x d inverse.

    Parameters
    ----------
    X : ndarray of shape (n, d)
    means : ndarray of shape (K, d)
    W : ndarray of shape (K, d, q)
    sigma2 : ndarray of shape (K,)

    Returns
    -------
    ndarray of shape (n, K)
    """
    X = np.asarray(X, dtype=np.float64)
    V, _, log_det = ppca_precompute(W, sigma2)
    return _log_prob_and_projections(X, np.einsum("nd,nd->n", X, X), means, V, sigma2, log_det)[0]


def responsibilities(log_prob: np.ndarray, log_weights: np.ndarray):
    """Posterior responsibilities, normalised in the log domain (log-sum-exp).

    Parameters
    ----------
    log_prob : ndarray of shape (n, K)
        ``log p(x | k)``.
    log_weights : ndarray of shape (K,)
        ``log pi_k``.

    Returns
    -------
    resp : ndarray of shape (n, K)
        ``p(k | x)``, rows summing to one.
    log_norm : ndarray of shape (n,)
        ``log p(x)``.
    """
    joint = log_prob + log_weights[None]
    top = np.max(joint, axis=1, keepdims=True)  # shift by the row maximum: no overflow
    top = np.where(np.isfinite(top), top, 0.0)
    unnorm = np.exp(joint - top, out=joint)
    total = unnorm.sum(axis=1)
    resp = np.divide(unnorm, total[:, None], out=unnorm)  # reuses the exponentials
    return resp, np.log(total) + top[:, 0]


def _weighted_projection_sums(X: np.ndarray, R: sp.csr_matrix, z: np.ndarray,
                              offsets: np.ndarray) -> np.ndarray:
    """``sum_n R_nk x_n (x_n^T V_k)`` for every component, over the non-zero responsibilities.

    Parameters
    ----------
    X : ndarray of shape (n, d)
    R : scipy.sparse.csr_matrix of shape (n, K)
        Responsibilities, negligible ones dropped.
    z : ndarray of shape (n, K, q)
        Centred projections ``V_k^T (x_n - mu_k)``.
    offsets : ndarray of shape (K, q)
        ``V_k^T mu_k``, so that ``x_n^T V_k = z_nk + offsets_k``.

    Returns
    -------
    ndarray of shape (K, d, q)
    """
    n, K, q = z.shape
    if R.nnz > 0.25 * n * K:  # dense enough for one BLAS product
        proj = (z + offsets[None]) * R.toarray()[:, :, None]
        return (X.T @ proj.reshape(n, K * q)).reshape(-1, K, q).transpose(1, 0, 2)
    rows = np.repeat(np.arange(n), np.diff(R.indptr))
    comps = R.indices
    # A (n, K q) sparse with A[n, k q + j] = R_nk (x_n^T V_k)_j; the sums are A^T X.
    data = (R.data[:, None] * (z[rows, comps, :] + offsets[comps])).ravel()
    cols = (comps[:, None] * q + np.arange(q)[None, :]).ravel()
    A = sp.csr_matrix((data, cols, R.indptr * q), shape=(n, K * q))
    return np.asarray(A.T @ X).reshape(K, q, -1).transpose(0, 2, 1)


def ppca_m_step(stats: dict, W: np.ndarray, V: np.ndarray, sigma2: np.ndarray, chol: np.ndarray,
                sigma2_floor: float):
    """Tipping-Bishop M-step from accumulated statistics (their appendix C).

    Parameters
    ----------
    stats : dict
        ``nk`` (K,) sum of responsibilities; ``sx`` (K, d) sum of ``R t``; ``sxx`` (K,) sum of
        ``R |t|^2``; ``sxv`` (K, d, q) sum of ``R t (t^T V)``; ``n`` the number of samples.
    W : ndarray of shape (K, d, q)
        Current loadings (the ones the E-step used).
    V : ndarray of shape (K, d, q)
        Their whitened form ``W L^-T`` (:func:`ppca_precompute`), the one ``sxv`` was formed with.
    sigma2 : ndarray of shape (K,)
    chol : ndarray of shape (K, q, q)
        Cholesky factors of the current ``M = W^T W + sigma^2 I``.
    sigma2_floor : float

    Returns
    -------
    weights : ndarray of shape (K,)
    means : ndarray of shape (K, d)
    W_new : ndarray of shape (K, d, q)
    sigma2_new : ndarray of shape (K,)

    Components with (nearly) no responsibility get finite but meaningless values; the caller
    reinitialises them.
    """
    K, d, q = W.shape
    nk = stats["nk"]
    safe = np.maximum(nk, 1e-300)
    weights = nk / stats["n"]
    means = stats["sx"] / safe[:, None]
    # S V = sum R t t^T V / N_k - mu (mu^T V); V = W L^-T, so S W = (S V) L^T
    SV = stats["sxv"] / safe[:, None, None] - np.einsum("kd,ke->kde", means,
                                                          np.einsum("kd,kdq->kq", means, V))
    SW = np.einsum("kdq,krq->kdr", SV, chol)
    trace_s = np.maximum(stats["sxx"] / safe - np.einsum("kd,kd->k", means, means), 0.0)
    WtSW = np.einsum("kdi,kdj->kij", W, SW)
    M = np.einsum("kij,kjl->kil", chol, chol.transpose(0, 2, 1))
    Minv_WtSW = np.linalg.solve(M, WtSW)  # q x q systems only
    A = sigma2[:, None, None] * np.eye(q)[None] + Minv_WtSW
    # W' = S W A^-1  <=>  A^T W'^T = (S W)^T
    W_new = np.linalg.solve(A.transpose(0, 2, 1), SW.transpose(0, 2, 1)).transpose(0, 2, 1)
    # sigma'^2 = (tr S - tr(M^-1 W'^T S W)) / d
    Minv_WnSW = np.linalg.solve(M, np.einsum("kdi,kdj->kij", W_new, SW))
    sigma2_new = (trace_s - np.trace(Minv_WnSW, axis1=1, axis2=2)) / d
    return weights, means, W_new, np.maximum(sigma2_new, sigma2_floor)


def local_ppca(X: np.ndarray, q: int, sigma2_floor: float):
    """Closed-form maximum-likelihood PPCA of one cluster (Tipping and Bishop 1999, section 2).

    Parameters
    ----------
    X : ndarray of shape (n, d)
    q : int
    sigma2_floor : float

    Returns
    -------
    mean : ndarray of shape (d,)
    W : ndarray of shape (d, q)
        ``U_q (Lambda_q - sigma^2 I)^{1/2}``; directions with no variance above the noise get
        a tiny loading so that EM can still grow them (W = 0 is a fixed point of EM).
    sigma2 : float
        Mean of the discarded eigenvalues, floored.
    """
    n, d = X.shape
    mean = X.mean(axis=0)
    Xc = X - mean
    # Eigen-decomposition of the smaller of the Gram (n x n) and covariance (d x d) matrices.
    lam = np.zeros(d)
    U = np.zeros((d, q))
    if n < d:
        ev, evec = np.linalg.eigh(Xc @ Xc.T / n)
        ev, evec = ev[::-1], evec[:, ::-1]
        lam[:n] = np.maximum(ev, 0.0)
        k = int(min(q, np.count_nonzero(ev > 1e-12 * max(ev[0], 1e-300))))
        U[:, :k] = (Xc.T @ evec[:, :k]) / np.sqrt(n * ev[:k])[None, :]
    else:
        ev, evec = np.linalg.eigh(Xc.T @ Xc / n)
        lam[:] = np.maximum(ev[::-1], 0.0)
        k = q
        U[:] = evec[:, ::-1][:, :q]
    if k < q:  # fewer informative points than directions: complete with orthogonal directions
        basis = np.linalg.qr(np.concatenate([U[:, :k], np.eye(d)[:, :q]], axis=1))[0]
        U[:, k:] = basis[:, k:q]
    sigma2 = max(float(lam[q:].sum() / (d - q)), sigma2_floor)
    scale = np.sqrt(np.maximum(lam[:q] - sigma2, 1e-3 * sigma2))
    return mean, U * scale[None, :], sigma2


# ---------------------------------------------------------------------------------------------
# Estimators


class _BaseMixtureEM:
    """The EM loop shared by mixture estimators (after scikit-learn's ``BaseMixture``).

    Subclasses implement ``_check_params(X)``, ``_initialize(X, rng)``, ``_e_pass(X, stats)``
    (returns the mean log-likelihood of the current parameters and, if ``stats``, the
    sufficient statistics of the M-step), ``_m_step(stats)`` (returns whether a component was
    reinitialised) and ``_get_parameters`` / ``_set_parameters``.
    """

    def fit(self, X: np.ndarray):
        """Estimate the parameters by EM.

        Parameters
        ----------
        X : ndarray of shape (n_samples, n_features)

        Returns
        -------
        self
        """
        X = self._validate_data(X, reset=True)
        self._check_params(X)
        rng = _check_rng(self.random_state)
        X_em = X
        if self.max_samples is not None and len(X) > self.max_samples:
            X_em = X[np.sort(rng.choice(len(X), int(self.max_samples), replace=False))]
        best, best_ll = None, -np.inf
        for _ in range(int(self.n_init)):
            self.n_reinit_ = 0
            self._initialize(X_em, rng)
            history, converged, n_iter, prev = [], False, 0, None
            every, since_full = max(int(getattr(self, "full_e_step_every", 1)), 1), 0
            for n_iter in range(1, int(self.max_iter) + 1):
                full = since_full % every == 0
                ll, stats = self._e_pass(X_em, stats=True, sparse=not full, record_active=every > 1)
                history.append(ll)
                since_full += 1
                if full:
                    # convergence is judged between full E-steps only (sparse ones give a bound)
                    if prev is not None and abs(ll - prev) <= self.tol * every * max(abs(ll), 1e-12):
                        converged = True
                        n_iter -= 1  # no M-step in this pass
                        break
                    prev = ll
                if self._m_step(stats, rng):
                    prev = None  # never declare convergence across a restart
                    since_full = 0  # and give the moved component rows at once
            if not converged:
                # the last M-step was not scored yet
                history.append(self._e_pass(X_em, stats=False)[0])
            for _ in range(int(self.final_full_steps) if X_em is not X else 0):
                ll, stats = self._e_pass(X, stats=True)
                history.append(ll)
                self._m_step(stats, rng)
            if X_em is not X and int(self.final_full_steps):
                history.append(self._e_pass(X, stats=False)[0])
            if history[-1] > best_ll or best is None:
                best_ll = history[-1]
                best = (self._get_parameters(), history, converged, n_iter, self.n_reinit_)
        params, history, converged, n_iter, n_reinit = best
        self._set_parameters(params)
        self.log_likelihood_history_ = np.asarray(history)
        self.lower_bound_ = float(history[-1])
        self.converged_ = converged
        self.n_iter_ = n_iter
        self.n_reinit_ = n_reinit
        if not converged:
            warnings.warn(f"EM did not converge in max_iter={self.max_iter} iterations "
                          f"(tol={self.tol}); raise max_iter or tol", ConvergenceWarning, stacklevel=2)
        return self


class MPPCA(_BaseMixtureEM):
    """Mixture of probabilistic principal component analysers (Tipping and Bishop 1999).

    Parameters
    ----------
    n_components : int
        K, the number of PPCA components, i.e. the length of the feature vector (200 in the
        paper, Figure 4 right).
    n_latent : int
        q, the latent dimension of every component (the paper does not give it). Default 10,
        a compromise measured with ``bench/bench_features.py --q-sweep`` (K = 200, 40k training
        and 10k held-out descriptors of synthetic bodies, 30 EM iterations): the held-out
        log-likelihood keeps rising with q (-211, -187, -162, -134 nats per descriptor for
        q = 2, 5, 10, 20: neighbouring 3DSC bins are strongly correlated), but the gap to the
        training likelihood widens faster (10, 19, 30, 52 nats: with ~200 descriptors per
        component q = 20 starts to fit noise, each component having
        ``d (q + 1) + 1 - q (q - 1) / 2`` = 2156 free parameters at q = 10 and 4011 at q = 20),
        and the cost of an iteration grows with q (1.2, 1.6, 2.2, 3.0 s there). The posteriors
        that eq. 5 averages are nearly hard at every q (mean largest responsibility 0.99), so
        the feature vector changes little beyond q = 10. Re-run the sweep on real descriptors
        when they exist: with 350k descriptors (1750 per component) a larger q may pay off.
    max_iter : int
        Maximum number of EM iterations on the (sub)sample.
    tol : float
        Convergence when the relative change of the mean log-likelihood per sample between two
        iterations is at most ``tol``.
    reg : float
        Floor of every ``sigma_i^2``, relative to the mean per-dimension variance of the data.
    init : {"kmeans", "random"}
        "kmeans": k-means (k-means++ seeding, at most ``kmeans_iter`` Lloyd iterations), then a
        closed-form PPCA of every cluster. "random": the same with k-means++ seeds only.
    kmeans_iter : int
    max_samples : int, optional
        Run EM on a random subset of at most this many rows (the cost of an iteration is linear
        in the number of rows).
    final_full_steps : int
        After EM on the subset has stopped, this many EM steps on all rows (then one scoring
        pass, so ``lower_bound_`` refers to all rows). Ignored without subsampling.
    n_init : int
        Restarts from different initialisations; the best log-likelihood is kept.
    dtype : {numpy.float64, numpy.float32}
        Precision of the projection product ``T V``, the dominant cost of an iteration
        (d x K q multiply-adds per row). float32 runs it ~3.5x faster (single-threaded
        OpenBLAS, ~1.9x for the whole iteration) at an error of ~1e-4 nats in the
        log-densities, so the log-likelihood is then monotone only to about that precision;
        recommended for training on hundreds of thousands of descriptors. Every accumulation,
        the distances ``|t - mu|^2`` and all q x q algebra stay float64.
    full_e_step_every : int
        1 (default): exact EM, a full E-step at every iteration. m > 1: a full E-step every m
        iterations and sparse E-steps in between (Neal and Hinton 1998), which re-evaluate for
        every row only the components that had a responsibility of at least 1e-8 at the last
        full E-step: in 200 dimensions that is one to a few of the K, so a sparse iteration
        costs a fraction of a full one. The log-likelihood at full E-steps still never
        decreases; sparse passes record a lower bound of it, and convergence is tested between
        full E-steps with tolerance ``m * tol``.
    random_state : int, numpy.random.Generator or None

    Attributes
    ----------
    weights_ : ndarray of shape (K,)
        Mixing proportions pi_i.
    means_ : ndarray of shape (K, d)
    loadings_ : ndarray of shape (K, d, q)
        W_i.
    noise_variance_ : ndarray of shape (K,)
        sigma_i^2.
    lower_bound_ : float
        Mean log-likelihood per sample of the final parameters (on all rows if
        ``final_full_steps`` ran, otherwise on the EM subset).
    log_likelihood_history_ : ndarray of shape (n_passes,)
        Mean log-likelihood per sample at every pass, the last one being ``lower_bound_``.
    converged_ : bool
    n_iter_ : int
        EM steps on the (sub)sample.
    n_reinit_ : int
        Components reinitialised because they collapsed.

    Notes
    -----
    Cost at the paper's scale (350,000 descriptors, d = 200, K = 200, q = 10; measured with
    ``bench/bench_features.py --full`` on one OpenBLAS thread of a loaded 2-core machine): one
    full EM iteration on all rows takes ~12 s in float64 and ~10 s with ``dtype=np.float32``;
    a sparse one (``full_e_step_every > 1``) a fraction of that. Measured recipes, 100 EM
    iterations each, log-likelihood per descriptor on all rows:

    * ``MPPCA(dtype=np.float32, full_e_step_every=5)`` on all rows: 354 s, -141.8;
    * ``MPPCA(max_samples=100_000, dtype=np.float32, full_e_step_every=5)``: 96 s, -143.75;
    * ``MPPCA(max_samples=100_000, dtype=np.float32)``: 274 s, -143.70;
    * ``MPPCA(max_samples=50_000, dtype=np.float32)``: 188 s, -146.6.
    """

    def __init__(self, n_components: int = 200, n_latent: int = 10, max_iter: int = 100,
                 tol: float = 1e-5, reg: float = 1e-6, init: str = "kmeans", kmeans_iter: int = 30,
                 max_samples: int | None = None, final_full_steps: int = 1, n_init: int = 1,
                 dtype=np.float64, full_e_step_every: int = 1, random_state=None):
        self.n_components = n_components
        self.n_latent = n_latent
        self.max_iter = max_iter
        self.tol = tol
        self.reg = reg
        self.init = init
        self.kmeans_iter = kmeans_iter
        self.max_samples = max_samples
        self.final_full_steps = final_full_steps
        self.n_init = n_init
        self.dtype = dtype
        self.full_e_step_every = full_e_step_every
        self.random_state = random_state

    # -- checks -------------------------------------------------------------------------------

    def _check_fitted(self):
        if not hasattr(self, "means_"):
            raise RuntimeError(f"this {type(self).__name__} is not fitted yet: call fit(X) first")

    def _validate_data(self, X, reset=False):
        if not reset:
            self._check_fitted()
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2:
            raise ValueError(f"X must be 2-D (n_samples, n_features), got shape {X.shape}")
        if not np.all(np.isfinite(X)):
            raise ValueError("X contains NaN or infinity")
        if not reset and X.shape[1] != self.means_.shape[1]:
            raise ValueError(f"X has {X.shape[1]} features, the model was fit with {self.means_.shape[1]}")
        return X

    def _check_params(self, X):
        n, d = X.shape
        def positive_int(name, v, low=1):
            if int(v) != v or v < low:
                raise ValueError(f"{name} must be an integer >= {low}, got {v!r}")
        positive_int("n_components", self.n_components)
        positive_int("n_latent", self.n_latent, 1)
        positive_int("max_iter", self.max_iter)
        positive_int("n_init", self.n_init)
        positive_int("final_full_steps", self.final_full_steps, 0)
        positive_int("full_e_step_every", self.full_e_step_every)
        if self.n_latent >= d:
            raise ValueError(f"n_latent must be smaller than the {d} features, got {self.n_latent}")
        n_em = n if self.max_samples is None else min(n, int(self.max_samples))
        if self.n_components > n_em:
            raise ValueError(f"n_components={self.n_components} exceeds the {n_em} samples used for EM")
        if not self.tol >= 0:
            raise ValueError(f"tol must be >= 0, got {self.tol!r}")
        if not self.reg > 0:
            raise ValueError(f"reg must be positive (it floors sigma^2), got {self.reg!r}")
        if np.dtype(self.dtype) not in (np.float32, np.float64):
            raise ValueError(f"dtype must be numpy.float32 or numpy.float64, got {self.dtype!r}")
        if self.init not in ("kmeans", "random"):
            raise ValueError(f"init must be 'kmeans' or 'random', got {self.init!r}")

    # -- parameters ---------------------------------------------------------------------------

    def _get_parameters(self):
        return (self.weights_.copy(), self.means_.copy(), self.loadings_.copy(),
                self.noise_variance_.copy())

    def _set_parameters(self, params):
        self.weights_, self.means_, self.loadings_, self.noise_variance_ = params
        self._refresh()

    def _refresh(self):
        """Cache what the E-step needs: centred means, whitened loadings, log-determinants."""
        self._V, self._chol, self._log_det = ppca_precompute(self.loadings_, self.noise_variance_)
        self._means_c = self.means_ - self._shift
        self._offsets = np.einsum("kd,kdq->kq", self._means_c, self._V)  # V^T mu, centred frame
        self._V_aug = augmented_loadings(self._means_c, self._V, self.dtype)
        with np.errstate(divide="ignore"):
            self._log_weights = np.log(self.weights_)

    def _initialize(self, X, rng):
        self.n_reinit_ = 0
        self._shift = X.mean(axis=0)
        self._sigma2_floor = self.reg * max(float(np.mean(np.var(X, axis=0))), 1e-300)
        Xc = X - self._shift
        K, q = int(self.n_components), int(self.n_latent)
        Xk = Xc
        if len(Xc) > _INIT_ROWS_PER_COMPONENT * K:
            Xk = Xc[rng.choice(len(Xc), _INIT_ROWS_PER_COMPONENT * K, replace=False)]
        iters = int(self.kmeans_iter) if self.init == "kmeans" else 0
        centres = kmeans(Xk, K, rng, max_iter=iters)[0] if iters else kmeans_plusplus(Xk, K, rng)
        labels = nearest_centres(Xc, centres)[0]
        d = X.shape[1]
        means, W, s2 = np.empty((K, d)), np.empty((K, d, q)), np.empty(K)
        counts = np.bincount(labels, minlength=K)
        for k in range(K):
            members = Xc[labels == k]
            if len(members) == 0:
                members = centres[k:k + 1]
            means[k], W[k], s2[k] = local_ppca(members, q, self._sigma2_floor)
        self.weights_ = np.maximum(counts, 1) / np.maximum(counts, 1).sum()
        self.means_ = means + self._shift
        self.loadings_, self.noise_variance_ = W, s2
        self._refresh()

    # -- E and M steps ------------------------------------------------------------------------

    def _blocks(self, n):
        K, q, d = len(self.weights_), self.loadings_.shape[2], self.means_.shape[1]
        rows = max(64, _BLOCK_ELEMENTS // max(K * (q + 2) + d, 1))
        return range(0, n, rows), rows

    def _e_pass(self, X, stats=False, sparse=False, record_active=False):
        """One pass: mean log-likelihood of the current parameters and M-step statistics.

        ``sparse``: a sparse E-step over the active components of every row (recorded by the
        last full pass with ``record_active``); the likelihood returned is then the lower bound
        ``mean_n log sum_{k active} pi_k p(t_n | k)``.
        """
        if sparse:
            return self._e_pass_sparse(X)
        n, d = X.shape
        active_rows, active_comps = [], []
        K, q = len(self.weights_), self.loadings_.shape[2]
        acc = dict(n=n, nk=np.zeros(K), sx=np.zeros((K, d)), sxx=np.zeros(K), sxv=np.zeros((K, d, q)))
        worst_ll, worst_x, worst_k = np.full(0, np.inf), np.zeros((0, d)), np.zeros(0, int)
        total = 0.0
        starts, rows = self._blocks(n)
        for a in starts:
            Xb = X[a:a + rows] - self._shift
            x_sq = np.einsum("nd,nd->n", Xb, Xb)
            log_prob, z = _log_prob_and_projections(Xb, x_sq, self._means_c, self._V,
                                                       self.noise_variance_, self._log_det, self._V_aug)
            R, log_norm = responsibilities(log_prob, self._log_weights)
            total += log_norm.sum()
            if not stats:
                continue
            if record_active:
                r_idx, c_idx = np.nonzero(R >= _ACTIVE_EPS)  # row-major: sorted by row
                active_rows.append(r_idx + a)
                active_comps.append(c_idx)
            R[R < _R_EPS] = 0.0
            Rs = sp.csr_matrix(R)  # a handful of components per row
            acc["nk"] += np.asarray(Rs.sum(axis=0)).ravel()
            acc["sx"] += np.asarray(Rs.T @ Xb)
            acc["sxx"] += Rs.T @ x_sq
            acc["sxv"] += _weighted_projection_sums(Xb, Rs, z, self._offsets)
            # remember the worst-explained rows: targets for reinitialising a component
            m = min(_N_WORST, len(Xb))
            idx = np.argpartition(log_norm, m - 1)[:m]
            worst_ll = np.concatenate([worst_ll, log_norm[idx]])
            worst_x = np.concatenate([worst_x, Xb[idx]])
            worst_k = np.concatenate([worst_k, np.argmax(R[idx], axis=1)])
            keep = np.argsort(worst_ll)[:_N_WORST]
            worst_ll, worst_x, worst_k = worst_ll[keep], worst_x[keep], worst_k[keep]
        if record_active and stats:
            rows = np.concatenate(active_rows)
            self._active = (rows, np.concatenate(active_comps),
                            np.concatenate([[0], np.cumsum(np.bincount(rows, minlength=n))]))
        if stats:
            acc["worst_x"], acc["worst_k"] = worst_x, worst_k
            return total / n, acc
        return total / n, None

    def _e_pass_sparse(self, X):
        """Sparse E-step (Neal and Hinton 1998) and M-step statistics over the active pairs.

        Every row's responsibilities are renormalised among its active components only; the
        others stay at zero. Such a partial E-step still increases the free energy, so the
        log-likelihood at the following full E-step is not lower than at the previous one.
        """
        rows, comps, indptr = self._active
        n, d = X.shape
        K, q = len(self.weights_), self.loadings_.shape[2]
        order = np.argsort(comps, kind="stable")
        bounds = np.searchsorted(comps[order], np.arange(K + 1))
        joint = np.empty(len(rows))
        z = np.empty((len(rows), q))
        for k in range(K):  # one small product per component over the rows it is active for
            sel = order[bounds[k]:bounds[k + 1]]
            if len(sel) == 0:
                continue
            e = X[rows[sel]] - self._shift - self._means_c[k]
            z[sel] = e @ self._V[k]
            maha = np.maximum(np.einsum("nd,nd->n", e, e) - np.einsum("nq,nq->n", z[sel], z[sel]),
                              0.0) / self.noise_variance_[k]
            joint[sel] = self._log_weights[k] - 0.5 * (d * _LOG_2PI + self._log_det[k] + maha)
        starts, counts = indptr[:-1], np.diff(indptr)
        top = np.maximum.reduceat(joint, starts)  # every row has >= 1 active component
        ex = np.exp(joint - np.repeat(top, counts))
        total = np.add.reduceat(ex, starts)
        log_norm = np.log(total) + top
        R = ex / np.repeat(total, counts)
        acc = dict(n=n, nk=np.bincount(comps, R, minlength=K), sx=np.zeros((K, d)),
                   sxx=np.zeros(K), sxv=np.zeros((K, d, q)))
        for k in range(K):
            sel = order[bounds[k]:bounds[k + 1]]
            if len(sel) == 0:
                continue
            xk, rk = X[rows[sel]] - self._shift, R[sel]
            acc["sx"][k] = rk @ xk
            acc["sxx"][k] = rk @ np.einsum("nd,nd->n", xk, xk)
            acc["sxv"][k] = xk.T @ (rk[:, None] * (z[sel] + self._offsets[k]))  # x^T V = z + mu^T V
        worst = np.argsort(log_norm)[:_N_WORST]
        acc["worst_x"] = X[worst] - self._shift
        acc["worst_k"] = np.array([comps[indptr[i] + np.argmax(R[indptr[i]:indptr[i + 1]])]
                                   for i in worst], dtype=int)
        return float(log_norm.mean()), acc

    def _m_step(self, stats, rng) -> bool:
        weights, means_c, W, s2 = ppca_m_step(stats, self.loadings_, self._V, self.noise_variance_,
                                              self._chol, self._sigma2_floor)
        collapsed = np.flatnonzero(stats["nk"] < self.n_latent + 1)
        for j, k in enumerate(collapsed):
            # reinitialise on the j-th worst-explained sample, splitting its component's weight
            if j < len(stats["worst_x"]):
                target, donor = stats["worst_x"][j], int(stats["worst_k"][j])
            else:
                donor = int(np.argmax(weights))
                target = means_c[donor] + rng.normal(size=means_c.shape[1]) * np.sqrt(s2[donor])
            if donor == k:
                donor = int(np.argmax(np.where(np.arange(len(weights)) == k, -1.0, weights)))
            means_c[k] = target
            W[k], s2[k] = W[donor], s2[donor]
            weights[donor] *= 0.5
            weights[k] = weights[donor]
        weights = weights / weights.sum()
        self.n_reinit_ += len(collapsed)
        self.weights_, self.means_, self.loadings_, self.noise_variance_ = weights, means_c + self._shift, W, s2
        self._refresh()
        return len(collapsed) > 0

    # -- public inference ---------------------------------------------------------------------

    def _resp_blocks(self, X, with_start=False):
        X = self._validate_data(X)
        starts, rows = self._blocks(len(X))
        for a in starts:
            Xb = X[a:a + rows] - self._shift
            log_prob, _ = _log_prob_and_projections(Xb, np.einsum("nd,nd->n", Xb, Xb), self._means_c,
                                                    self._V, self.noise_variance_, self._log_det,
                                                    self._V_aug)
            out = responsibilities(log_prob, self._log_weights)
            yield (a, out) if with_start else out

    def score_samples(self, X: np.ndarray) -> np.ndarray:
        """Log-density ``log p(t)`` of every row, shape (n,)."""
        return np.concatenate([ln for _, ln in self._resp_blocks(X)] or [np.zeros(0)])

    def score(self, X: np.ndarray) -> float:
        """Mean log-likelihood per row."""
        return float(np.mean(self.score_samples(X)))

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """Responsibilities ``p(i | t_n)``, shape (n, K), rows summing to one."""
        K = len(self.weights_)
        return np.concatenate([r for r, _ in self._resp_blocks(X)] or [np.zeros((0, K))])

    def predict(self, X: np.ndarray) -> np.ndarray:
        """Most responsible component of every row, shape (n,)."""
        return np.argmax(self.predict_proba(X), axis=1)

    def _inference_constants(self):
        """Per-component constants of the feature path, cached until the parameters change."""
        c = getattr(self, "_feature_cache", None)
        if c is None or c[0] is not self._V_aug:
            d = self.means_.shape[1]
            K, q = self.loadings_.shape[0], self.loadings_.shape[2]
            with np.errstate(divide="ignore"):
                const = self._log_weights - 0.5 * (d * _LOG_2PI + self._log_det)
            # the columns of V_aug latent-major (column j K + k is column k q + j), in V_aug's
            # own memory layout: the product then gives the same numbers, (n, q, K)-ordered
            perm = np.arange(K * q).reshape(K, q).T.ravel()
            V_lat = self._V_aug[:, perm]
            V_lat = np.asfortranarray(V_lat) if self._V_aug.flags.f_contiguous else V_lat
            c = (self._V_aug, V_lat, np.ascontiguousarray(self._means_c.T),
                 np.einsum("kd,kd->k", self._means_c, self._means_c), const,
                 0.5 / self.noise_variance_)
            self._feature_cache = c
        return c

    def _block_exp(self, X: np.ndarray, keep_z: bool = False):
        """``exp(log pi_k p(x_n | k) - max_k)`` of a block of rows and the row sums (and, with
        ``keep_z``, the projections ``z[n, j, k] = (V_k^T (x_n - mu_k))_j``, float32 for a
        float32 model).

        The responsibilities of :meth:`predict_proba` are ``ex / total[:, None]``. The projection
        product is the one :func:`_log_prob_and_projections` forms (same operands and dtype, its
        columns permuted to latent-major order, so the same float32 values: the float32 error of
        the projections is ~1e-7 of the features, so it must not change); the rest is float64
        in place on (n, K) arrays.
        """
        _, V_lat, means_t, means_sq, const, half_prec = self._inference_constants()
        n, d = X.shape
        K, q = len(const), self.loadings_.shape[2]
        Xb = X - self._shift
        Xa = np.empty((n, d + 1), dtype=V_lat.dtype)
        Xa[:, :d], Xa[:, d] = Xb, 1.0
        z = (Xa @ V_lat).reshape(n, q, K)  # one BLAS product for all components
        z2 = np.einsum("njk,njk->nk", z, z, dtype=np.float64)  # |z|^2, summed in float64
        r = Xb @ means_t  # -> |x - mu|^2 - |V^T (x - mu)|^2 (Woodbury), then the log joint
        r *= -2.0
        r += np.einsum("nd,nd->n", Xb, Xb)[:, None]
        r += means_sq
        r -= z2
        np.maximum(r, 0.0, out=r)
        r *= half_prec
        np.subtract(const, r, out=r)
        top = r.max(axis=1, keepdims=True)  # log-sum-exp shift by the row maximum
        top[~np.isfinite(top)] = 0.0
        r -= top
        # exp is ~100 times slower where it underflows to subnormals (x < -708); those terms,
        # below 1e-304 of the row's largest, are zero here (the reference keeps them).
        tiny = r < _LOG_TINY
        np.maximum(r, _LOG_TINY, out=r)
        np.exp(r, out=r)
        np.putmask(r, tiny, 0.0)
        return (r, r.sum(axis=1), z) if keep_z else (r, r.sum(axis=1))

    def _moment_set(self, X: np.ndarray):
        """Sums over the rows of one set: responsibilities (K,) and latent moments (K q,).

        ``sum_n R_nk z_nk``, contracted straight from the projections that the responsibilities
        were computed from (one einsum over n, summed in float64): the arithmetic of the E-step
        (:meth:`_reference_moments`, which forms ``R z`` (n, K q) first) but for the order of
        the sums.
        """
        ex, total, z = self._block_exp(X, keep_z=True)
        ex /= total[:, None]
        m = np.einsum("nk,njk->kj", ex, z, dtype=np.float64)
        return ex.sum(axis=0), m.reshape(-1)

    def _reference_moments(self, X: np.ndarray):
        """Per block of rows: responsibilities (n, K) and their latent moments
        ``R[n, k] z[n, k, :]`` as (n, K q), component-major (column ``k q + j``), by the E-step's
        own arithmetic (:func:`_log_prob_and_projections`, :func:`responsibilities`): the
        reference for :meth:`_moment_set`."""
        K, q = self.loadings_.shape[0], self.loadings_.shape[2]
        Xb = X - self._shift
        log_prob, z = _log_prob_and_projections(Xb, np.einsum("nd,nd->n", Xb, Xb), self._means_c,
                                                self._V, self.noise_variance_, self._log_det,
                                                self._V_aug)
        resp, _ = responsibilities(log_prob, self._log_weights)
        rz = resp[:, :, None] * z.astype(np.float64)
        return resp, rz.reshape(len(X), K * q)

    def n_features(self, moments: bool = False) -> int:
        """Length of a frame's feature vector: K, or K (1 + q) with ``moments``."""
        K, q = int(self.n_components), int(self.n_latent)
        return K * (1 + q) if moments else K

    def transform_set(self, descriptor_set: np.ndarray, method: str = "fast",
                      moments: bool = False) -> np.ndarray:
        """Feature vector of one frame, eq. 5: the mean responsibility over its descriptors.

        Parameters
        ----------
        descriptor_set : ndarray of shape (n_sc, d)
        method : {"fast", "reference"}
            ``"reference"`` averages :meth:`predict_proba`; ``"fast"`` (:meth:`_block_exp`)
            forms the same float32 projections and differs by float64 round-off only.
        moments : bool
            Also the latent first moments (beyond the paper's eq. 5): for each component k the
            mean over the descriptors of ``p(k | t_n) V_k^T (t_n - mu_k)``, where
            ``V_k^T (t - mu_k) = L_k^T E[z | t, k]`` is the posterior mean of the latent
            coordinates in the whitened frame of the Woodbury identity: where in its subspace
            each component sees the frame's descriptors, not only how many it explains. The
            same projections as the responsibilities, so almost free.

        Returns
        -------
        ndarray of shape (K,), or (K (1 + q),) with ``moments``
            The responsibilities sum to one (all zeros for an empty set); then the moments,
            component-major (entry ``K + k q + j``).
        """
        _check_method(method)
        self._check_fitted()
        d = self.means_.shape[1]
        descriptor_set = np.asarray(descriptor_set, dtype=np.float64).reshape(-1, d)
        if len(descriptor_set) == 0:
            return np.zeros(self.n_features(moments))
        if moments:
            X = self._validate_data(descriptor_set)
            if method == "reference":
                resp, rz = self._reference_moments(X)
                return np.concatenate([resp.mean(axis=0), rz.mean(axis=0)])
            r, m = self._moment_set(X)
            return np.concatenate([r, m]) / len(X)
        if method == "reference":
            return self.predict_proba(descriptor_set).mean(axis=0)  # eq. 5
        X = self._validate_data(descriptor_set)
        starts, rows = self._blocks(len(X))
        out = np.zeros(len(self.weights_))
        for a in starts:
            ex, total = self._block_exp(X[a:a + rows])
            out += (1.0 / total) @ ex  # sum of the responsibilities of the block's rows
        return out / len(X)  # eq. 5

    def transform_sets(self, descriptors: np.ndarray, frame_index: np.ndarray,
                       n_frames: int | None = None, method: str = "fast",
                       moments: bool = False) -> np.ndarray:
        """Feature vectors (eq. 5) of many frames at once.

        Parameters
        ----------
        descriptors : ndarray of shape (n, d)
            Descriptors of all frames, stacked.
        frame_index : ndarray of shape (n,), int
            Frame of each descriptor, in ``[0, n_frames)``.
        n_frames : int, optional
            Default ``frame_index.max() + 1``.
        method : {"fast", "reference"}
        moments : bool
            As for :meth:`transform_set`.

        Returns
        -------
        ndarray of shape (n_frames, K), or (n_frames, K (1 + q)) with ``moments``
            Rows sum to one (zeros for a frame without descriptors).
        """
        _check_method(method)
        X = self._validate_data(descriptors)
        frame_index, n_frames = check_frame_index(frame_index, len(X), n_frames)
        # block by block, so that the (n, K) responsibilities of a whole sequence never coexist
        out = np.zeros((n_frames, self.n_features(moments)))
        if moments and method == "fast":
            # frame by frame, as transform_set (the same numbers bit for bit): a frame's
            # ~200 rows are a good block, and the moments need per-frame products anyway
            order = np.argsort(frame_index, kind="stable")
            bounds = np.searchsorted(frame_index[order], np.arange(n_frames + 1))
            for f in np.flatnonzero(np.diff(bounds)):
                r, m = self._moment_set(X[order[bounds[f]:bounds[f + 1]]])
                out[f] = np.concatenate([r, m])
        elif moments:
            K = len(self.weights_)
            starts, rows = self._blocks(len(X))
            rows = max(1, rows // (1 + int(self.n_latent)))  # the (n, K q) moments too
            for a in range(0, len(X), rows):
                resp, rz = self._reference_moments(X[a:a + rows])
                f = frame_index[a:a + len(resp)]
                lo, hi = int(f.min()), int(f.max()) + 1  # the block's frames only: a sum into
                part = out[lo:hi]                         # all n_frames rows costs (n_frames, K q)
                part[:, :K] += frame_sums(resp, f - lo, hi - lo)
                part[:, K:] += frame_sums(rz, f - lo, hi - lo)
        elif method == "reference":
            for a, (resp, _) in self._resp_blocks(X, with_start=True):
                out += frame_sums(resp, frame_index[a:a + len(resp)], n_frames)
        else:
            starts, rows = self._blocks(len(X))
            for a in starts:
                ex, total = self._block_exp(X[a:a + rows])
                ex /= total[:, None]
                out += frame_sums(ex, frame_index[a:a + len(ex)], n_frames)
        counts = np.bincount(frame_index, minlength=n_frames)
        return out / np.maximum(counts, 1)[:, None]  # eq. 5 per frame


def _check_method(method):
    if method not in ("fast", "reference"):
        raise ValueError(f"method must be 'fast' or 'reference', got {method!r}")
