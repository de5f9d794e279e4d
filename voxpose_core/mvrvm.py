"""Multivariate Relevance Vector Machine (Sun et al. 2006 section 3; Thayananthan et al. 2006).

Model (eqs. 2-3): y = W phi(x) + xi, phi(x) = [1, G(x, x_1), ..., G(x, x_N)] with a Gaussian
kernel G centred on the training inputs, xi ~ N(0, diag(sigma_1^2, ..., sigma_M^2)). One ARD
precision alpha_i per basis function is shared by the M outputs, so all outputs keep the same
relevance set, and each output m has its own noise precision beta_m = 1 / sigma_m^2.

Prior, and why it avoids the polynomial
---------------------------------------
With the usual prior w_mi ~ N(0, 1/alpha_i) and a separate beta_m, output m's marginal
covariance C_m = beta_m^-1 I + Phi A^-1 Phi^T differs per output, the sparsity factor s_im
differs per output, and the stationary point of the marginal likelihood in alpha_i is the root
of a polynomial of degree 2M - 1. We instead put the prior on the weights *in units of each
output's noise*:

    w_mi ~ N(0, sigma_m^2 / alpha_i)          (noise-scaled ARD prior)

which is the same as whitening output m by its noise std (y_m / sigma_m has unit noise and
prior precision alpha_i on its weights), so that after whitening a common beta = 1 holds.
Then y_m ~ N(0, sigma_m^2 C) with ONE matrix C = I + Phi A^-1 Phi^T for all outputs, and:

* the posterior of w_m is N(mu_m, sigma_m^2 Sigma), Sigma = (A + Phi^T Phi)^-1, mu = Sigma Phi^T Y:
  a single Sigma serves every output and does not depend on the betas;
* s_i is common to all outputs; the quality factors q_im are per output; the marginal
  likelihood as a function of alpha_i alone is
      l(alpha_i) = M/2 log(alpha_i / (alpha_i + s_i)) + 1/2 sum_m beta_m q_im^2 / (alpha_i + s_i)
  whose maximiser is closed-form (the multivariate form of Tipping & Faul's eq. 20):
      alpha_i = M s_i^2 / (sum_m beta_m q_im^2 - M s_i)   if the denominator is > 0, else inf;
* beta_m = N / (y_m^T C^-1 y_m) is closed-form too, and costs O(K M) per step because Sigma,
  mu, s and q do not depend on beta.

So every step of the sequential algorithm (add / re-estimate / delete one basis function, then
re-estimate the betas) exactly maximises the marginal likelihood over the variables it
touches: the log marginal likelihood is non-decreasing. The price is a modelling assumption:
alpha_i measures a basis function's relevance relative to each output's noise level (its
signal-to-noise ratio) rather than in each output's raw units. That is what one wants for PCA
pose codes of very different variances, and makes the fit invariant to rescaling any output.

Algorithm (Tipping & Faul 2003): start from the single best basis function; at each step
evaluate the change in log marginal likelihood of the best action for every one of the N + 1
candidates from s_i, q_im, take the best, and update Sigma, mu and the factors S_i, Q_im of
all candidates by rank-one formulas (Tipping & Faul, appendix). A full refresh by Cholesky,
periodic and whenever the running quantities disagree (``drift_tol``), removes round-off
drift. Numerics are module-level functions below.

Cost, and what bounds it
------------------------
The data enter only through G = Phi^T Phi ``(Nc, Nc)`` and Phi^T Y, formed block by block
(O(N Nc^2), Phi never held whole). A step then costs O(Nc K) (K the model size), a refresh
O(Nc K^2): the N examples only cost the Gram matrix. So the candidate centres may be a subset
of the examples (``max_candidates``): every example still enters the likelihood, and the
sequential algorithm runs on Nc candidates. Refreshes are amortised (``refresh_every="auto"``:
at most one per max(200, K) steps, besides the drift-triggered ones). The tail of the run,
thousands of re-estimates and adds that each gain a millionth of what the run has gained,
can be cut by a relative stopping rule (``rtol``), which keeps the likelihood monotone: it
only stops earlier.
"""

from __future__ import annotations

import time
import warnings

import numpy as np
from scipy.linalg import cho_solve, cholesky, solve_triangular
from scipy.linalg.blas import dgemm, dger

_LOG2PI = np.log(2.0 * np.pi)


# --------------------------------------------------------------------------- kernels
def squared_distances(A, B, B_sq=None):
    """Squared Euclidean distances, ``A (n, d)``, ``B (m, d)`` -> ``(n, m)``, clipped >= 0.

    ``B_sq (m,)``, the squared norms of B's rows, may be passed when B is fixed (the relevance
    vectors at prediction time). A float32 ``B`` gives the cross products ``A B^T`` in float32
    (half the memory streamed; the norms and the result stay float64); any other B is float64."""
    A = np.asarray(A, dtype=float)
    B = np.asarray(B)
    if B.dtype != np.float32:
        B = B.astype(float, copy=False)
    if B_sq is None:
        Bd = B.astype(float, copy=False)
        B_sq = (Bd * Bd).sum(1)
    d2 = (A * A).sum(1)[:, None] + B_sq[None, :] - 2.0 * (A.astype(B.dtype, copy=False) @ B.T)
    return np.maximum(d2, 0.0)


def rbf_kernel(A, B, width):
    """Gaussian kernel G(a, b) = exp(-||a - b||^2 / (2 width^2)), ``(n, d), (m, d) -> (n, m)``."""
    return np.exp(-squared_distances(A, B) / (2.0 * width * width))


def median_distance(X, max_points=500, seed=0):
    """Median pairwise distance of (a subsample of) the rows of ``X (N, d)``: default width."""
    X = np.asarray(X, dtype=float)
    if len(X) > max_points:
        X = X[np.random.default_rng(seed).choice(len(X), max_points, replace=False)]
    d2 = squared_distances(X, X)[np.triu_indices(len(X), 1)]
    med = float(np.sqrt(np.median(d2))) if d2.size else 1.0
    return med if med > 0 else 1.0


def design_matrix(X, centres, width, bias=True):
    """Phi of eq. 3 evaluated at ``X (n, d)`` for basis centres ``(K, d)`` -> ``(n, K + bias)``;
    column 0 is the constant basis function when ``bias``."""
    K = rbf_kernel(X, centres, width)
    return np.concatenate([np.ones((len(K), 1)), K], axis=1) if bias else K


def gram_statistics(phi_rows, N, Y, Nc, block=2048):
    """G = Phi^T Phi ``(Nc, Nc)`` and Phi^T Y ``(Nc, M)`` without holding Phi ``(N, Nc)``.

    Phi is formed ``block`` rows at a time by ``phi_rows(a, b) -> (b - a, Nc)`` and G
    accumulates in place (BLAS gemm with beta = 1: no Nc x Nc temporary), so N may be much
    larger than Nc (every example in the likelihood, a subset of them as candidate centres).
    The result is symmetrised, (G + G^T) / 2, once at the end.

    Returns ``G`` (C-contiguous) and ``PhiTY``.
    """
    G = np.zeros((Nc, Nc), order="F")
    PhiTY = np.zeros((Nc, Y.shape[1]))
    for a in range(0, N, block):
        b = min(a + block, N)
        P = np.asarray(phi_rows(a, b), dtype=np.float64)   # (b - a, Nc), C order
        # P^T seen in Fortran order without a copy: G += P^T (P^T)^T
        G = dgemm(1.0, P.T, P.T, beta=1.0, c=G, trans_b=1, overwrite_c=1)
        PhiTY += P.T @ Y[a:b]
    for a in range(0, Nc, block):        # symmetrise a block of columns at a time
        b = min(a + block, Nc)
        avg = 0.5 * (G[a:b, a:] + G[a:, a:b].T)
        G[a:b, a:] = avg
        G[a:, a:b] = avg.T
    return G.T, PhiTY                    # symmetric: its transpose is the C-ordered G


# --------------------------------------------------------------------------- linear algebra
def posterior_statistics(G_AA, alpha, PhiTY_A):
    """Posterior of the weights for an active set, by Cholesky.

    Parameters
    ----------
    G_AA : ndarray ``(K, K)``, Phi_A^T Phi_A.
    alpha : ndarray ``(K,)``, ARD precisions of the active basis functions.
    PhiTY_A : ndarray ``(K, M)``, Phi_A^T Y.

    Returns
    -------
    Sigma : ``(K, K)`` = (A + Phi_A^T Phi_A)^-1 (posterior covariance of w_m over sigma_m^2).
    mu : ``(K, M)`` = Sigma Phi_A^T Y, the posterior means (columns are outputs).
    Linv : ``(K, K)`` inverse of the lower Cholesky factor L of Sigma^-1 (Sigma = Linv^T Linv).
    logdet_C : float, log|C| = log|Sigma^-1| - sum(log alpha), C = I + Phi A^-1 Phi^T.
    """
    P = G_AA + np.diag(alpha)
    try:
        L = cholesky(P, lower=True)
    except np.linalg.LinAlgError:  # nearly collinear basis: a tiny relative jitter
        L = cholesky(P + 1e-10 * np.trace(P) / len(P) * np.eye(len(P)), lower=True)
    Linv = solve_triangular(L, np.eye(len(P)), lower=True)
    Sigma = Linv.T @ Linv
    mu = cho_solve((L, True), PhiTY_A)
    logdet_C = 2.0 * np.sum(np.log(np.diag(L))) - np.sum(np.log(alpha))
    return Sigma, mu, Linv, logdet_C


def sparsity_quality_factors(G_diag, G_cA, PhiTY, Linv, mu):
    """S_i = phi_i^T C^-1 phi_i and Q_im = phi_i^T C^-1 y_m for every candidate, from scratch.

    Uses C^-1 = I - Phi_A Sigma Phi_A^T (Woodbury, unit noise after whitening), with the
    quadratic form as a sum of squares ||Linv g_i||^2 (one matrix product, no cancellation
    inside it).

    Parameters
    ----------
    G_diag : ``(Nc,)`` phi_i^T phi_i;  G_cA : ``(Nc, K)`` Phi^T Phi_A;  PhiTY : ``(Nc, M)``;
    Linv : ``(K, K)`` from ``posterior_statistics``;  mu : ``(K, M)``.

    Returns
    -------
    S : ``(Nc,)``, Q : ``(Nc, M)``.
    """
    Z = G_cA @ Linv.T
    return G_diag - np.sum(Z * Z, axis=1), PhiTY - G_cA @ mu


def sparsity_from_S(S, Q, alpha, active=None, sigma_diag=None, mu=None):
    """Tipping & Faul eq. 23: s_i, q_im with basis i left out of C.

    Parameters
    ----------
    S : ``(Nc,)``, Q : ``(Nc, M)``: phi_i^T C^-1 phi_i, phi_i^T C^-1 y_m.
    alpha : ``(Nc,)``, inf for basis functions not in the model (then s = S, q = Q).
    active, sigma_diag, mu : optional ``(K,)`` candidate indices of the model's basis
        functions, diag(Sigma) ``(K,)`` and mu ``(K, M)`` in the same order. Where
        alpha_i < s_i, s_i = 1/Sigma_ii - alpha_i and q_im = mu_im / Sigma_ii (from
        Sigma_ii = 1/(alpha_i + s_i), mu_i = Sigma_ii q_i) instead: alpha S / (alpha - S)
        cancels catastrophically there (S -> alpha).

    Returns
    -------
    s ``(Nc,)``, q ``(Nc, M)``.
    """
    s = S.copy()
    q = Q.copy()
    act = np.isfinite(alpha)
    f = alpha[act] / (alpha[act] - S[act])
    s[act] = f * S[act]
    q[act] = f[:, None] * Q[act]
    if active is not None:
        active = np.asarray(active)
        small = alpha[active] * sigma_diag < 0.5      # alpha/(alpha + s) < 1/2 <=> alpha < s
        i = active[small]
        s[i] = 1.0 / sigma_diag[small] - alpha[i]
        q[i] = mu[small] / sigma_diag[small][:, None]
    return s, q


def optimal_alpha(s, q2, M):
    """Closed-form maximiser of l(alpha) for the noise-scaled prior.

    Parameters
    ----------
    s : ``(n,)`` sparsity factors; q2 : ``(n,)`` sum_m beta_m q_im^2; M : number of outputs.

    Returns
    -------
    ``(n,)``: M s^2 / (q2 - M s) where q2 > M s (the basis is relevant), else inf.
    """
    theta = q2 - M * s
    with np.errstate(divide="ignore"):
        return np.where(theta > 0, M * s * s / np.where(theta > 0, theta, 1.0), np.inf)


def alpha_log_likelihood(alpha, s, q2, M):
    """l(alpha_i): basis i's part of the log marginal likelihood (0 when alpha_i = inf).

    l = M/2 log(alpha / (alpha + s)) + 1/2 q2 / (alpha + s), elementwise on ``(n,)`` arrays.
    """
    alpha, s, q2 = np.broadcast_arrays(np.asarray(alpha, dtype=float), s, q2)
    out = np.zeros(alpha.shape)
    fin = np.isfinite(alpha)
    a, ss = alpha[fin], s[fin]
    out[fin] = 0.5 * (-M * np.log1p(ss / a) + q2[fin] / (a + ss))
    return out


def noise_precisions(N, yTy, PhiTY_A, mu, beta_max=np.inf):
    """beta_m = min(N / (y_m^T C^-1 y_m), beta_max_m), y^T C^-1 y = y^T y - (Phi_A^T y)^T mu.

    The likelihood is unimodal in each beta_m, so the clipped value is still the exact
    maximiser over beta_m <= beta_max_m (the sequential algorithm stays monotone).

    Returns ``beta (M,)`` and ``yCy (M,)``.
    """
    yCy = yTy - np.sum(PhiTY_A * mu, axis=0)
    yCy = np.maximum(yCy, 1e-300)
    return np.minimum(N / yCy, beta_max), yCy


def log_marginal_likelihood(N, yCy, logdet_C, beta):
    """log p(Y | alpha, beta) = sum_m log N(y_m | 0, beta_m^-1 C).

    Parameters
    ----------
    N : number of training examples; yCy : ``(M,)`` y_m^T C^-1 y_m; logdet_C : log|C|;
    beta : ``(M,)`` noise precisions.
    """
    M = len(beta)
    return float(-0.5 * N * M * _LOG2PI + 0.5 * N * np.sum(np.log(beta))
                 - 0.5 * M * logdet_C - 0.5 * np.sum(beta * yCy))


def rank_one_update(A, a, x, y):
    """A += a * outer(x, y) in place (BLAS ger: no n x m temporary), A float64 ``(n, m)``."""
    if A.flags.c_contiguous and A.dtype == np.float64:
        r = dger(a, y, x, a=A.T, overwrite_a=1)   # A.T is Fortran-ordered: updated in place
        if np.shares_memory(r, A):
            return A
    A += a * np.outer(x, y)
    return A


def reestimate_basis(Sigma, mu, S, Q, GA, k, alpha_old, alpha_new):
    """Re-estimate the k-th model basis function's alpha (Tipping & Faul, appendix).

    With kappa = 1 / (Sigma_kk + 1 / (alpha_new - alpha_old)) and Sigma_k the k-th column:
    Sigma -= kappa Sigma_k Sigma_k^T, mu -= kappa Sigma_k mu_k, and for every candidate
    e_i = phi_i^T Phi_A Sigma_k: S_i += kappa e_i^2, Q_i += kappa e_i mu_k.

    Parameters
    ----------
    Sigma ``(K, K)``, mu ``(K, M)``, S ``(Nc,)``, Q ``(Nc, M)``: updated in place.
    GA : ``(Nc, K)`` Phi^T Phi_A.  k : position in the model.  alpha_old, alpha_new : floats.
    """
    Sk = Sigma[:, k].copy()
    mk = mu[k].copy()
    kappa = 1.0 / (Sigma[k, k] + 1.0 / (alpha_new - alpha_old))
    rank_one_update(Sigma, -kappa, Sk, Sk)
    rank_one_update(mu, -kappa, Sk, mk)
    e = GA @ Sk
    S += kappa * e * e
    rank_one_update(Q, kappa, e, mk)


def delete_basis(Sigma, mu, S, Q, GA, k, out=None):
    """Delete the k-th model basis function (alpha -> inf; Tipping & Faul, appendix).

    The re-estimation formulas with kappa = 1 / Sigma_kk, then row/column k removed.
    S, Q are updated in place; returns the reduced ``Sigma (K-1, K-1)``, ``mu (K-1, M)``,
    ``GA (Nc, K-1)``. ``out``: optional ``(Nc, >= K)`` buffer whose first K columns are GA
    (``GA`` a view of it); column k is then removed in place and a view returned.
    """
    Sk = Sigma[:, k].copy()
    mk = mu[k].copy()
    skk = Sigma[k, k]
    rank_one_update(Sigma, -1.0 / skk, Sk, Sk)
    rank_one_update(mu, -1.0 / skk, Sk, mk)
    e = GA @ Sk
    S += e * e / skk
    rank_one_update(Q, 1.0 / skk, e, mk)
    if out is None:
        GA = np.delete(GA, k, 1)
    else:
        K = GA.shape[1]
        out[:, k:K - 1] = out[:, k + 1:K].copy()
        GA = out[:, :K - 1]
    return np.delete(np.delete(Sigma, k, 0), k, 1), np.delete(mu, k, 0), GA


def add_basis(Sigma, mu, S, Q, GA, g_j, j, alpha_j, out=None):
    """Add candidate j with precision alpha_j (Tipping & Faul, appendix).

    Sigma_jj = 1 / (alpha_j + S_j), mu_j = Sigma_jj Q_j; with v = Sigma Phi_A^T phi_j and
    e_i = phi_i^T (I - Phi_A Sigma Phi_A^T) phi_j: Sigma grows by a bordered block,
    mu -= v mu_j, S_i -= Sigma_jj e_i^2, Q_i -= e_i mu_j.

    Parameters
    ----------
    g_j : ``(Nc,)`` Phi^T phi_j (column j of the Gram matrix).  S, Q updated in place;
        Sigma is overwritten (workspace).
    out : optional ``(Nc, > K)`` buffer whose first K columns are GA (``GA`` a view of it):
        g_j is written into column K and a view returned, instead of copying GA (the
        O(Nc K) copy per step that dominated adds).

    Returns
    -------
    Sigma ``(K+1, K+1)``, mu ``(K+1, M)``, GA ``(Nc, K+1)`` with j last.
    """
    sjj = 1.0 / (alpha_j + S[j])
    mj = sjj * Q[j]
    v = Sigma @ GA[j]
    e = g_j - GA @ v
    K = len(Sigma)
    Sn = np.empty((K + 1, K + 1))
    # in place, then one copy: Sigma + sjj v v^T through temporaries cost three more passes
    # over K x K (and fresh pages), more than the rest of the step for K in the thousands
    Sn[:K, :K] = rank_one_update(Sigma, sjj, v, v)
    Sn[:K, K] = Sn[K, :K] = -sjj * v
    Sn[K, K] = sjj
    mu = np.vstack([mu - np.outer(v, mj), mj])
    S -= sjj * e * e
    rank_one_update(Q, -1.0, e, mj)
    if out is None:
        return Sn, mu, np.concatenate([GA, g_j[:, None]], axis=1)
    out[:, K] = g_j
    return Sn, mu, out[:, :K + 1]


def _spread(n, k):
    """At most k of range(n), evenly spaced (all of them when k is None or >= n)."""
    if k is None or k >= n:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, int(k)).round().astype(int))


# --------------------------------------------------------------------------- estimator
class MVRVM:
    """Multivariate RVM regression with one relevance set shared by all outputs.

    Parameters
    ----------
    kernel : "rbf" or callable ``k(A (n, d), B (m, d)) -> (n, m)``
    width : float or None
        Gaussian kernel width: G = exp(-||x - x'||^2 / (2 width^2)). None: the median pairwise
        distance of the training inputs. See ``select_width`` for choosing it by validation.
    gamma : float or None
        Alternative to ``width``: G = exp(-gamma ||x - x'||^2) (overrides ``width``).
    bias : bool, default True
        Include the constant basis function of eq. 3 as a candidate.
    max_iter : int, default 5000
        Maximum number of sequential updates.
    tol : float, default 1e-2
        Converged when no single step (adding, re-estimating or deleting any one basis
        function) would raise the log marginal likelihood by more than ``tol`` nats. (Tipping
        & Faul's test on changes of log alpha keeps re-estimating for thousands of steps that
        each gain less than 1e-3 nats; on CMU mocap codes, tol 1e-1, 1e-2 and 1e-3 gave test
        errors equal to 0.01 degrees, at 1162, 1984 and 3640 steps.)
    rtol : float or None, default None
        Relative stopping rule: also stop when no single step would gain more than
        ``rtol * (L_t - L_0)``, the fraction rtol of what the steps so far have gained
        (L_0 the log marginal likelihood of the one-basis start). On the voxpose training
        features (N = 3000, 31 outputs) rtol 1e-5 stops after 2,400 instead of 8,000 steps,
        4.5 times sooner, 1.2 % of the gain below the full run, with validation errors
        equal to 0.01 degrees; 1e-4 stops after 900 steps with 0.09 degrees more.
    refresh_every : int or "auto", default "auto"
        Recompute Sigma and the factors from scratch (Cholesky) every so many steps; "auto":
        whenever max(200, K) steps have passed since the last refresh, so that refreshes,
        O(Nc K^2) each, cost about as much as the O(Nc K) steps between them. Refreshes
        triggered by ``drift_tol`` happen in either case.
    max_candidates : int or None, default None
        At most this many training inputs (evenly spaced in the order given, like consecutive
        frames of sequences) serve as candidate basis centres; every example is still a row
        of Phi, so the likelihood, the weights and the noise levels use all N. The
        sequential algorithm's cost depends on the candidates only; the Gram matrix costs
        O(N max_candidates^2). None: every training input is a candidate (the RVM proper).
        On the voxpose features (rtol 1e-5, one core): all 12,476 training frames with 3000
        candidates fit in 34 s CPU, 2,201 relevance vectors, test error 11.14 degrees, against
        3000 frames as candidates and rows: 22 s and 11.39 degrees (the exact run, rtol None
        and the old periodic refresh: about 120 s and 11.34 degrees).
    align_tol : float, default 1e-3
        Never add a basis function whose cosine with an active one exceeds 1 - align_tol
        (near-duplicate training inputs make Sigma^-1 singular without adding information).
    span_tol : float, default 1e-10
        Never add a candidate with S_i < span_tol * ||phi_i||^2: numerically in the span of the
        model, where S_i is mostly round-off.
    drift_tol : float, default 1e-3
        Recompute everything from scratch as soon as Sigma and S, which are updated by separate
        rank-one formulas, disagree on some gamma_i = 1 - alpha_i Sigma_ii = S_i / alpha_i by
        more than this: with near-duplicate inputs and wide kernels Sigma^-1 reaches condition
        numbers of 1e10 and the updates alone drift until the steps they choose lower the
        likelihood.
    noise_floor : float, default 1e-3
        Lower bound on each output's noise std as a fraction of that output's std (an upper
        bound on beta_m). Keeps Sigma^-1 well conditioned for nearly noise-free outputs;
        the likelihood is maximised exactly under the bound.
    verbose : bool

    Attributes
    ----------
    relevance_vectors_ : ndarray of int ``(R,)``, indices of kept training examples, sorted.
    relevance_X_ : ndarray ``(R, d)``, those training inputs.
    n_relevance_ : int, R.
    bias_relevant_ : bool, whether the constant basis function was kept.
    weights_ : ndarray ``(M, 1 + R)``, W restricted to the kept basis; column 0 multiplies the
        constant basis function (0 if it was pruned), column 1 + j multiplies
        G(x, relevance_X_[j]). ``predict(X) = Phi(X) @ weights_.T``.
    alpha_ : ndarray ``(1 + R,)``, ARD precisions in the same layout (inf for a pruned bias).
    beta_ : ndarray ``(M,)``, noise precisions 1 / sigma_m^2.
    sigma_ : ndarray ``(1 + R, 1 + R)``, Sigma: the weights of output m have posterior
        covariance sigma_ / beta_[m].
    width_ : float, kernel width used (nan for a callable kernel).
    log_marginal_likelihood_history_ : ndarray ``(n_iter_ + 1,)``, after each step.
    log_marginal_likelihood_ : float.
    n_iter_ : int;  converged_ : bool;  fit_seconds_ : float.
    n_refresh_ : int, full recomputations (periodic and drift-triggered).
    candidates_ : ndarray of int ``(Nc',)``, the training examples that were candidate centres.
    timings_ : dict, seconds spent in the Gram matrix ("gram"), choosing steps ("score"),
        each kind of step ("add", "re-estimate", "delete"), refreshes and noise updates.
    actions_ : list of ``(kind, candidate, predicted gain)`` per step, kind "add",
        "re-estimate" or "delete"; candidate 0 is the bias (when ``bias``), i + 1 example
        ``candidates_[i]`` (example i when every example is a candidate).
    """

    def __init__(self, kernel="rbf", width=None, gamma=None, bias=True, max_iter=5000,
                 tol=1e-2, refresh_every="auto", align_tol=1e-3, noise_floor=1e-3,
                 span_tol=1e-10, drift_tol=1e-3, verbose=False, rtol=None,
                 max_candidates=None):
        self.rtol = rtol
        self.max_candidates = max_candidates
        self.drift_tol = drift_tol
        self.noise_floor = noise_floor
        self.span_tol = span_tol
        self.kernel = kernel
        self.width = width
        self.gamma = gamma
        self.bias = bias
        self.max_iter = max_iter
        self.tol = tol
        self.refresh_every = refresh_every
        self.align_tol = align_tol
        self.verbose = verbose

    # ----------------------------------------------------------------- helpers
    def _check_params(self):
        if not (self.kernel == "rbf" or callable(self.kernel)):
            raise ValueError(f"kernel must be 'rbf' or a callable, got {self.kernel!r}")
        if self.width is not None and not self.width > 0:
            raise ValueError(f"width must be > 0, got {self.width!r}")
        if self.gamma is not None and not self.gamma > 0:
            raise ValueError(f"gamma must be > 0, got {self.gamma!r}")
        if int(self.max_iter) < 1:
            raise ValueError(f"max_iter must be >= 1, got {self.max_iter!r}")
        if self.rtol is not None and not self.rtol >= 0:
            raise ValueError(f"rtol must be >= 0 or None, got {self.rtol!r}")
        if self.max_candidates is not None and int(self.max_candidates) < 1:
            raise ValueError(f"max_candidates must be >= 1 or None, got {self.max_candidates!r}")
        if not (self.refresh_every == "auto" or int(self.refresh_every) >= 0):
            raise ValueError(f"refresh_every must be 'auto' or >= 0, got {self.refresh_every!r}")

    def _kernel(self, A, B):
        if callable(self.kernel):
            return self.kernel(A, B)
        return rbf_kernel(A, B, self.width_)

    def _phi(self, X, centres, bias):
        K = self._kernel(X, centres)
        return np.concatenate([np.ones((len(K), 1)), K], axis=1) if bias else K

    # ----------------------------------------------------------------- fit
    def fit(self, X, Y):
        """Learn the relevance set, weights and noise levels.

        Parameters
        ----------
        X : array_like ``(N, d)`` inputs (feature vectors).
        Y : array_like ``(N, M)`` or ``(N,)`` targets (pose codes).
        """
        t0 = time.perf_counter()
        self._check_params()
        X = np.asarray(X, dtype=float)
        Y = np.asarray(Y, dtype=float)
        self._y_1d = Y.ndim == 1
        if Y.ndim == 1:
            Y = Y[:, None]
        if X.ndim != 2 or len(X) != len(Y) or len(X) < 2:
            raise ValueError("expected X (N, d) and Y (N, M) with N >= 2, "
                             f"got {X.shape} and {Y.shape}")
        N, M = Y.shape
        if callable(self.kernel):
            self.width_ = float("nan")
        elif self.gamma is not None:
            self.width_ = float(np.sqrt(0.5 / self.gamma))
        else:
            self.width_ = float(self.width) if self.width is not None else median_distance(X)
        timings = dict.fromkeys(("gram", "score", "add", "re-estimate", "delete", "refresh",
                                 "noise"), 0.0)

        # Candidates: column 0 the bias (if any), then one kernel column per candidate centre
        # (every training input, or max_candidates of them evenly spaced); every example is a
        # row of Phi. G = Phi^T Phi and Phi^T Y are all the data the algorithm needs.
        centres = _spread(N, self.max_candidates)
        off = 1 if self.bias else 0
        Xc = X[centres]
        Nc = len(centres) + off
        if callable(self.kernel):
            def phi_rows(a, b):
                return self._phi(X[a:b], Xc, self.bias)
        else:
            c_sq = (Xc * Xc).sum(1)
            inv2w2 = 1.0 / (2.0 * self.width_ * self.width_)

            def phi_rows(a, b):
                Kab = np.exp(-inv2w2 * squared_distances(X[a:b], Xc, c_sq))
                return np.concatenate([np.ones((b - a, 1)), Kab], axis=1) if off else Kab
        tg = time.perf_counter()
        G, PhiTY = gram_statistics(phi_rows, N, Y, Nc)
        timings["gram"] = time.perf_counter() - tg
        G_diag = np.diag(G).copy()
        G_sqrt = np.sqrt(np.maximum(G_diag, 1e-300))
        yTy = np.sum(Y * Y, axis=0)

        # Initial noise: 10% of each output's variance (Tipping & Faul); a constant output
        # (zero variance) gets a tiny reference variance instead of a division by zero.
        var = np.var(Y, axis=0)
        var = np.maximum(var, 1e-12 * (var.max() if var.max() > 0 else 1.0))
        beta = 1.0 / (0.1 * var)
        # Noise floor: sigma_m >= noise_floor * std(y_m). Without it a nearly noise-free output
        # drives alpha to ~1e-8 and Sigma^-1 to a condition number past double precision.
        beta_max = 1.0 / np.maximum(self.noise_floor**2 * var, 1e-300)

        # Initial basis: the largest beta-weighted normalised projection.
        proj = (beta * PhiTY**2).sum(1) / G_diag
        i0 = int(np.argmax(proj))
        q2_0 = proj[i0] * G_diag[i0]
        a0 = optimal_alpha(np.array([G_diag[i0]]), np.array([q2_0]), M)[0]
        if not np.isfinite(a0):
            a0 = M * G_diag[i0] ** 2 / max(1e-3 * q2_0, 1e-300)

        alpha = np.full(Nc, np.inf)
        alpha[i0] = a0
        act = [i0]
        maxcos = np.abs(G[:, i0]) / (G_sqrt * G_sqrt[i0])
        # GA = Phi^T Phi_A, the active columns of G in model order, lives in the first K
        # columns of a buffer that grows by doubling: adding a column copies nothing.
        GA_buf = np.empty((Nc, min(Nc, 64)))
        GA_buf[:, 0] = G[:, i0]
        GA = GA_buf[:, :1]

        def refresh():
            tr = time.perf_counter()
            A = np.array(act)
            Sigma, mu, Linv, logdet_C = posterior_statistics(GA[A], alpha[A], PhiTY[A])
            S, Q = sparsity_quality_factors(G_diag, GA, PhiTY, Linv, mu)
            timings["refresh"] += time.perf_counter() - tr
            return Sigma, mu, S, Q, logdet_C

        def drift(S, alpha, act, sigma_diag):
            # gamma_i = 1 - alpha_i Sigma_ii = S_i / alpha_i for every model basis function:
            # Sigma and S are updated by separate rank-one formulas, and their disagreement
            # measures the round-off the updates have accumulated (ill-conditioned Sigma^-1).
            a = alpha[act]
            return float(np.max(np.abs(S[act] / a - (1.0 - a * sigma_diag)))) if len(act) else 0.0

        Sigma, mu, S, Q, logdet_C = refresh()
        beta, yCy = noise_precisions(N, yTy, PhiTY[act], mu, beta_max)
        history = [log_marginal_likelihood(N, yCy, logdet_C, beta)]
        converged = False
        actions = []
        n_refresh = 0
        last_refresh = 0
        it = 0
        while it < self.max_iter:
            it += 1
            ts = time.perf_counter()
            s, q = sparsity_from_S(S, Q, alpha, act, np.diag(Sigma), mu)
            q2 = (q * q) @ beta
            a_new = optimal_alpha(s, q2, M)
            is_act = np.isfinite(alpha)
            with np.errstate(invalid="ignore", divide="ignore"):
                l_old = alpha_log_likelihood(alpha, s, q2, M)
                l_new = alpha_log_likelihood(a_new, s, q2, M)
            delta = l_new - l_old
            delta[~np.isfinite(delta)] = -np.inf
            # actions that are not allowed: adding a near-duplicate or a candidate numerically
            # in the span of the model (S_i ~ 0), deleting the last basis function
            addable = (~is_act & np.isfinite(a_new) & (maxcos < 1.0 - self.align_tol)
                       & (S > self.span_tol * G_diag))
            delta[~is_act & ~addable] = -np.inf
            deleting = is_act & ~np.isfinite(a_new)
            if len(act) == 1:
                delta[deleting] = -np.inf
            j = int(np.argmax(delta))
            # stop when no single step gains more than tol nats, or (rtol) more than the
            # fraction rtol of what the steps so far have gained
            thresh = self.tol
            if self.rtol:
                thresh = max(thresh, self.rtol * (history[-1] - history[0]))
            timings["score"] += time.perf_counter() - ts
            if not delta[j] > thresh:
                # No single add / re-estimate / delete step gains more than thresh: converged.
                # Confirm on exact statistics (a refresh removes rank-one drift).
                Sigma, mu, S, Q, logdet_C = refresh()
                beta, yCy = noise_precisions(N, yTy, PhiTY[act], mu, beta_max)
                history.append(log_marginal_likelihood(N, yCy, logdet_C, beta))
                converged = True
                break

            kind = (("re-estimate" if np.isfinite(a_new[j]) else "delete")
                    if np.isfinite(alpha[j]) else "add")
            tk = time.perf_counter()
            actions.append((kind, j, float(delta[j])))
            if kind == "re-estimate":
                reestimate_basis(Sigma, mu, S, Q, GA, act.index(j), alpha[j], a_new[j])
                logdet_C += np.log1p(s[j] / a_new[j]) - np.log1p(s[j] / alpha[j])
                alpha[j] = a_new[j]
            elif kind == "delete":
                k = act.index(j)
                Sigma, mu, GA = delete_basis(Sigma, mu, S, Q, GA, k, out=GA_buf)
                logdet_C -= np.log1p(s[j] / alpha[j])
                act.pop(k)
                alpha[j] = np.inf
                maxcos = np.max(np.abs(GA) / G_sqrt[:, None] / G_sqrt[act][None, :], axis=1)
            else:
                if len(act) == GA_buf.shape[1]:                     # grow the buffer
                    buf = np.empty((Nc, min(Nc, 2 * GA_buf.shape[1])))
                    buf[:, :len(act)] = GA
                    GA_buf, GA = buf, buf[:, :len(act)]
                Sigma, mu, GA = add_basis(Sigma, mu, S, Q, GA, G[:, j], j, a_new[j], out=GA_buf)
                logdet_C += np.log1p(s[j] / a_new[j])   # |C| grows by (1 + s/alpha)
                act.append(j)
                alpha[j] = a_new[j]
                maxcos = np.maximum(maxcos, np.abs(G[:, j]) / (G_sqrt * G_sqrt[j]))
            timings[kind] += time.perf_counter() - tk

            if self.refresh_every == "auto":    # amortised: a refresh costs about K steps
                periodic = it - last_refresh >= max(200, len(act))
            else:
                periodic = bool(self.refresh_every) and it % self.refresh_every == 0
            if periodic or drift(S, alpha, act, np.diag(Sigma)) > self.drift_tol:
                Sigma, mu, S, Q, logdet_C = refresh()
                n_refresh += 1
                last_refresh = it
            tn = time.perf_counter()
            beta, yCy = noise_precisions(N, yTy, PhiTY[act], mu, beta_max)
            history.append(log_marginal_likelihood(N, yCy, logdet_C, beta))
            timings["noise"] += time.perf_counter() - tn
            if self.verbose and it % 100 == 0:
                print(f"MVRVM it {it}: K={len(act)} logML={history[-1]:.6g}")

        if not converged:
            warnings.warn(f"MVRVM did not converge in max_iter={self.max_iter} steps; "
                          "raise max_iter or tol", RuntimeWarning, stacklevel=2)
            Sigma, mu, S, Q, logdet_C = refresh()
            beta, yCy = noise_precisions(N, yTy, PhiTY[act], mu, beta_max)

        self.candidates_ = centres
        self._store(X, np.array(act), alpha, Sigma, mu, beta, off, M, centres)
        self.log_marginal_likelihood_history_ = np.array(history)
        self.log_marginal_likelihood_ = log_marginal_likelihood(N, yCy, logdet_C, beta)
        self.n_iter_ = it
        self.converged_ = converged
        self.actions_ = actions
        self.n_refresh_ = n_refresh
        self.fit_seconds_ = time.perf_counter() - t0
        self.timings_ = timings
        return self

    def _store(self, X, act, alpha, Sigma, mu, beta, off, M, centres):
        """Lay the learned state out as [bias, relevance vectors sorted by index]."""
        order = np.argsort(act)
        act, Sigma, mu = act[order], Sigma[np.ix_(order, order)], mu[order]
        has_bias = bool(off and act.size and act[0] == 0)
        rv_pos = np.arange(1 if has_bias else 0, len(act))
        R = len(rv_pos)
        self.bias_relevant_ = has_bias
        self.relevance_vectors_ = centres[act[rv_pos] - off]
        self.relevance_X_ = X[self.relevance_vectors_].copy()
        self.n_relevance_ = R
        lay = np.arange(len(act)) + (0 if has_bias else 1)  # position in the [bias, rv] layout
        W = np.zeros((M, 1 + R))
        W[:, lay] = mu.T
        self.weights_ = W
        a = np.full(1 + R, np.inf)
        a[lay] = alpha[act]
        self.alpha_ = a
        sg = np.zeros((1 + R, 1 + R))
        sg[np.ix_(lay, lay)] = Sigma
        self.sigma_ = sg
        self.beta_ = np.asarray(beta, dtype=float).copy()

    # ----------------------------------------------------------------- predict
    def design(self, X):
        """Phi(X) ``(n, 1 + R)`` on the kept basis: [1, G(x, relevance_X_[0]), ...]."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        if callable(self.kernel):
            return self._phi(X, self.relevance_X_, True)
        cache = self.__dict__.get("_rv_sq")
        if cache is None or cache[0] is not self.relevance_X_:
            R = self.relevance_X_
            R32 = R.astype(np.float32)
            # float32-exact relevance vectors (what a model file with moments or the occupancy
            # histogram keeps, and what such a fit rounds them to) give the cross products in
            # float32 too: half the memory streamed per frame, the bulk of a large model
            R32 = R32 if np.array_equal(R32, R) else None
            cache = (R, (R ** 2).sum(1), R32)
            self.__dict__["_rv_sq"] = cache  # the relevance vectors' norms, once per model
        R32 = cache[2]
        d2 = squared_distances(X, cache[0] if R32 is None else R32, cache[1])
        K = np.exp(-d2 / (2.0 * self.width_ * self.width_))
        return np.concatenate([np.ones((len(K), 1)), K], axis=1)

    def predict(self, X, return_std=False):
        """Predictive mean W phi(x) (eq. 2), optionally the predictive std.

        Parameters
        ----------
        X : array_like ``(n, d)``.
        return_std : bool
            Also return ``std (n, M)``: sqrt(sigma_m^2 (1 + phi^T Sigma phi)).

        Returns
        -------
        mean ``(n, M)`` (``(n,)`` if fitted on 1-D targets), and std of the same shape.
        """
        P = self.design(X)
        mean = P @ self.weights_.T
        if return_std and self.sigma_ is None:
            raise ValueError("predict(return_std=True): this model was stored without its "
                             "posterior covariance (to_arrays(include_sigma=False))")
        if not return_std:
            return mean[:, 0] if getattr(self, "_y_1d", False) else mean
        v = 1.0 + np.einsum("ij,jk,ik->i", P, self.sigma_, P)
        std = np.sqrt(v[:, None] / self.beta_[None, :])
        if getattr(self, "_y_1d", False):
            return mean[:, 0], std[:, 0]
        return mean, std

    # ----------------------------------------------------------------- state
    def to_arrays(self, prefix="mvrvm_", include_sigma=True):
        """Learned state as a dict of numpy arrays (for ``allow_pickle=False`` model files).

        ``include_sigma=False`` leaves out the posterior covariance (R+1 x R+1, the bulk of a
        model with many relevance vectors); the loaded model then predicts means only.
        """
        if callable(self.kernel):
            raise ValueError("to_arrays: a callable kernel cannot be stored; use kernel='rbf'")
        out = {prefix + "width": np.array(self.width_),
               prefix + "relevance_vectors": self.relevance_vectors_,
               prefix + "relevance_X": self.relevance_X_,
               prefix + "weights": self.weights_, prefix + "alpha": self.alpha_,
               prefix + "beta": self.beta_}
        if include_sigma:
            out[prefix + "sigma"] = self.sigma_
        return out

    @classmethod
    def from_arrays(cls, arrays, prefix="mvrvm_"):
        """Inverse of ``to_arrays`` (predicts identically); raises KeyError on a missing array."""
        m = cls(width=float(arrays[prefix + "width"]))
        m.width_ = float(arrays[prefix + "width"])
        m.relevance_vectors_ = np.asarray(arrays[prefix + "relevance_vectors"], dtype=int)
        m.relevance_X_ = np.asarray(arrays[prefix + "relevance_X"], dtype=float)
        m.n_relevance_ = len(m.relevance_vectors_)
        m.weights_ = np.asarray(arrays[prefix + "weights"], dtype=float)
        m.alpha_ = np.asarray(arrays[prefix + "alpha"], dtype=float)
        m.bias_relevant_ = bool(np.isfinite(m.alpha_[0]))
        m.beta_ = np.asarray(arrays[prefix + "beta"], dtype=float)
        m.sigma_ = (np.asarray(arrays[prefix + "sigma"], dtype=float)
                    if prefix + "sigma" in arrays else None)
        m._y_1d = False
        return m


def select_width(X, Y, widths, val_fraction=0.25, split="random", random_state=0, **params):
    """Choose the kernel width by hold-out validation.

    Parameters
    ----------
    X : ``(N, d)``;  Y : ``(N, M)``.
    widths : sequence of float, candidate widths.
    val_fraction : float in (0, 1), share of examples held out.
    split : "random" (a seeded permutation) or "tail" (the last examples: for time series,
        where neighbouring frames are near-duplicates and a random split flatters small widths).
    random_state : int seed for "random".
    **params : passed on to ``MVRVM`` (e.g. ``max_iter``).

    Returns
    -------
    best_width : float, the width with the lowest validation RMSE.
    scores : list of dicts ``{"width", "val_rmse", "n_relevance"}``, one per width; val_rmse
        is sqrt(mean over examples and outputs of the squared error), which for unwhitened
        PosePCA codes is the angle-space RMS error of the encoding.
    """
    X = np.asarray(X, dtype=float)
    Y = np.asarray(Y, dtype=float)
    if Y.ndim == 1:
        Y = Y[:, None]
    N = len(X)
    n_val = int(round(val_fraction * N))
    if not 0 < n_val < N:
        raise ValueError(f"val_fraction={val_fraction} leaves no training or no validation data")
    if split == "random":
        perm = np.random.default_rng(random_state).permutation(N)
    elif split == "tail":
        perm = np.arange(N)
    else:
        raise ValueError(f"split must be 'random' or 'tail', got {split!r}")
    tr, va = perm[:N - n_val], perm[N - n_val:]
    scores = []
    for w in widths:
        m = MVRVM(width=float(w), **params).fit(X[tr], Y[tr])
        err = m.predict(X[va]) - Y[va]
        scores.append({"width": float(w), "val_rmse": float(np.sqrt(np.mean(err**2))),
                       "n_relevance": int(m.n_relevance_)})
    best = min(scores, key=lambda r: r["val_rmse"])
    return best["width"], scores
