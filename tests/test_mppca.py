"""Mixture of PPCA: Woodbury densities, EM monotonicity, recovery, safeguards, eq. 5 features."""

import warnings

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment
from scipy.stats import multivariate_normal

from voxpose_core.mppca import (MPPCA, ConvergenceWarning, local_ppca, responsibilities,
                                ppca_log_prob, ppca_precompute)


def _mixture(seed=0, K=3, d=10, q=2, n=6000, sep=12.0):
    """Samples of a known mixture of PPCA components."""
    rng = np.random.default_rng(seed)
    means = rng.normal(size=(K, d)) * sep
    W = rng.normal(size=(K, d, q)) * 1.5
    sigma2 = rng.uniform(0.05, 0.3, size=K)
    weights = rng.dirichlet(np.full(K, 5.0))
    labels = rng.choice(K, size=n, p=weights)
    z = rng.normal(size=(n, q))
    X = (means[labels] + np.einsum("ndq,nq->nd", W[labels], z)
         + rng.normal(size=(n, d)) * np.sqrt(sigma2[labels])[:, None])
    return X, labels, dict(means=means, W=W, sigma2=sigma2, weights=weights)


def test_woodbury_log_density_equals_direct_mvn():
    rng = np.random.default_rng(1)
    K, d, q = 4, 7, 3
    means = rng.normal(size=(K, d)) * 3
    W = rng.normal(size=(K, d, q)) * [[[3.0, 1.0, 0.1]]]  # strongly anisotropic
    sigma2 = np.array([1e-3, 0.1, 1.0, 4.0])
    X = rng.normal(size=(50, d)) * 3
    got = ppca_log_prob(X, means, W, sigma2)
    for k in range(K):
        cov = W[k] @ W[k].T + sigma2[k] * np.eye(d)
        assert np.allclose(got[:, k], multivariate_normal(means[k], cov).logpdf(X), rtol=1e-9, atol=1e-8)
        sign, logdet = np.linalg.slogdet(cov)
        assert ppca_precompute(W, sigma2)[2][k] == pytest.approx(logdet, rel=1e-10)


def test_whitened_loadings_reproduce_woodbury_term():
    rng = np.random.default_rng(2)
    W = rng.normal(size=(2, 6, 2))
    sigma2 = np.array([0.5, 2.0])
    V, chol, _ = ppca_precompute(W, sigma2)
    for k in range(2):
        M = W[k].T @ W[k] + sigma2[k] * np.eye(2)
        assert np.allclose(V[k] @ V[k].T, W[k] @ np.linalg.solve(M, W[k].T))
        assert np.allclose(chol[k] @ chol[k].T, M)


def test_responsibilities_are_stable():
    log_prob = np.array([[-1000.0, -1001.0], [5.0, -np.inf]])
    r, ln = responsibilities(log_prob, np.log([0.5, 0.5]))
    assert np.allclose(r.sum(1), 1.0)
    assert r[0, 0] == pytest.approx(1 / (1 + np.exp(-1))) and r[1, 1] == 0.0
    assert np.isfinite(ln).all() and ln[0] == pytest.approx(-1000 + np.log(0.5 * (1 + np.exp(-1))))


def test_local_ppca_is_the_ml_solution():
    X, _, p = _mixture(K=1, d=8, q=2, n=20000, seed=3)
    mean, W, s2 = local_ppca(X, 2, 1e-9)
    assert np.allclose(mean, p["means"][0], atol=0.05)
    assert s2 == pytest.approx(p["sigma2"][0], rel=0.05)
    C_true = p["W"][0] @ p["W"][0].T
    assert np.linalg.norm(W @ W.T - C_true) < 0.05 * np.linalg.norm(C_true)


def test_em_log_likelihood_never_decreases():
    rng = np.random.default_rng(4)
    # overlapping, non-Gaussian data so that EM has a long way to go from a poor start
    X = np.concatenate([rng.normal(size=(800, 5)) * [3, 1, 1, 0.5, 0.2],
                        rng.standard_t(3, size=(500, 5)) + 2.0,
                        rng.uniform(-4, 4, size=(400, 5))])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        m = MPPCA(n_components=5, n_latent=2, init="random", max_iter=80, tol=0.0,
                  random_state=0).fit(X)
    h = m.log_likelihood_history_
    assert m.n_reinit_ == 0
    assert len(h) == 81
    assert np.all(np.diff(h) >= -1e-8 * np.abs(h[1:]))
    assert h[-1] - h[0] > 0.05  # EM did real work: the check is not vacuous
    assert m.lower_bound_ == pytest.approx(m.score(X), rel=1e-12)


def test_known_mixture_is_recovered():
    X, labels, p = _mixture(seed=5)
    m = MPPCA(n_components=3, n_latent=2, random_state=0).fit(X)
    assert m.converged_
    # match estimated to true components by their means
    cost = ((m.means_[:, None] - p["means"][None]) ** 2).sum(-1)
    est, true = linear_sum_assignment(cost)
    order = est[np.argsort(true)]
    # the ML means of separated components are the per-component sample means ...
    sample_means = np.stack([X[labels == k].mean(0) for k in range(3)])
    assert np.abs(m.means_[order] - sample_means).max() < 0.01
    # ... which are within sampling error (~0.05 per coordinate here) of the true means
    assert np.abs(m.means_[order] - p["means"]).max() < 0.3
    assert np.allclose(m.noise_variance_[order], p["sigma2"], rtol=0.1)
    assert np.allclose(m.weights_[order], p["weights"], atol=0.02)
    for k in range(3):
        C_est = m.loadings_[order[k]] @ m.loadings_[order[k]].T
        C_true = p["W"][k] @ p["W"][k].T
        assert np.linalg.norm(C_est - C_true) < 0.1 * np.linalg.norm(C_true)
    # responsibilities: the generating component takes (almost) all of each sample
    R = m.predict_proba(X)[:, order]
    assert np.allclose(R.sum(1), 1.0)
    assert np.mean(R[np.arange(len(X)), labels]) > 0.999
    assert np.mean(np.argmax(R, 1) == labels) > 0.999


def test_density_integrates_to_one_in_2d():
    rng = np.random.default_rng(6)
    X = np.concatenate([rng.normal(size=(300, 2)) * [2.0, 0.3] + [3, 0],
                        rng.normal(size=(300, 2)) * [0.5, 1.5] - [2, 1],
                        rng.normal(size=(200, 2)) * 0.4 + [0, 3]])
    m = MPPCA(n_components=3, n_latent=1, random_state=0).fit(X)
    g = np.linspace(-14, 14, 561)
    gx, gy = np.meshgrid(g, g, indexing="ij")
    dens = np.exp(m.score_samples(np.stack([gx.ravel(), gy.ravel()], 1)))
    integral = dens.sum() * (g[1] - g[0]) ** 2
    assert integral == pytest.approx(1.0, abs=2e-3)


def test_collapsing_components_stay_finite():
    rng = np.random.default_rng(7)
    blobs = [rng.normal(size=(60, 6)) * 0.5 + c for c in (0.0, 8.0, -8.0)]
    dup = np.tile(np.full((1, 6), 20.0), (25, 1))  # 25 identical samples: sigma^2 -> 0
    lone = np.full((1, 6), -40.0)  # one outlier: a component on it has N_k = 1 < q + 1
    X = np.concatenate(blobs + [dup, lone])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        m = MPPCA(n_components=5, n_latent=2, max_iter=50, reg=1e-6, random_state=0).fit(X)
    floor = 1e-6 * np.mean(np.var(X, axis=0))
    for a in (m.weights_, m.means_, m.loadings_, m.noise_variance_):
        assert np.all(np.isfinite(a))
    assert np.all(m.noise_variance_ >= floor * (1 - 1e-12))
    assert np.isclose(m.noise_variance_.min(), floor)  # the duplicate cluster hit the floor
    assert m.n_reinit_ >= 1  # the lone outlier's component was reinitialised
    assert np.all(np.isfinite(m.score_samples(X)))
    assert np.allclose(m.weights_.sum(), 1.0)


def test_transform_set_is_eq5_and_batched_version_agrees():
    X, labels, _ = _mixture(seed=8, n=1500)
    m = MPPCA(n_components=3, n_latent=2, random_state=0).fit(X)
    frames = np.random.default_rng(0).integers(0, 7, size=len(X))
    F = m.transform_sets(X, frames)
    assert F.shape == (7, 3)
    assert np.allclose(F.sum(1), 1.0)
    for f in range(7):
        x = m.transform_set(X[frames == f])
        assert np.allclose(x, m.predict_proba(X[frames == f]).mean(0))  # eq. 5
        assert np.allclose(F[f], x)
    assert np.allclose(m.transform_set(np.zeros((0, 10))), 0.0)


def test_subsampled_em_then_full_steps():
    X, _, _ = _mixture(seed=9, n=4000)
    m = MPPCA(n_components=3, n_latent=2, max_samples=800, final_full_steps=2, random_state=0).fit(X)
    # history: EM passes on the subset, 2 full EM passes, one full scoring pass
    assert len(m.log_likelihood_history_) == m.n_iter_ + 1 + 3
    assert m.lower_bound_ == pytest.approx(m.score(X), rel=1e-12)


def test_float32_projections_agree_with_float64():
    X, _, _ = _mixture(seed=10, n=2000)
    m64 = MPPCA(n_components=3, n_latent=2, random_state=0).fit(X)
    m32 = MPPCA(n_components=3, n_latent=2, random_state=0, dtype=np.float32).fit(X)
    assert np.abs(m32.score_samples(X) - m64.score_samples(X)).max() < 1e-2
    assert np.abs(m32.predict_proba(X) - m64.predict_proba(X)).max() < 1e-3


def test_parameter_errors_say_what_to_change():
    X = np.random.default_rng(0).normal(size=(20, 4))
    with pytest.raises(ValueError, match="n_latent"):
        MPPCA(n_components=2, n_latent=4).fit(X)
    with pytest.raises(ValueError, match="n_components"):
        MPPCA(n_components=30, n_latent=1).fit(X)
    with pytest.raises(ValueError, match="reg"):
        MPPCA(n_components=2, n_latent=1, reg=0).fit(X)
    with pytest.raises(ValueError, match="init"):
        MPPCA(n_components=2, n_latent=1, init="pca").fit(X)
    with pytest.raises(ValueError, match="NaN"):
        MPPCA(n_components=2, n_latent=1).fit(np.full((5, 4), np.nan))
    m = MPPCA(n_components=2, n_latent=1, random_state=0).fit(X)
    with pytest.raises(ValueError, match="features"):
        m.score_samples(np.zeros((3, 5)))


def test_non_convergence_warns():
    X, _, _ = _mixture(seed=11, n=500)
    with pytest.warns(ConvergenceWarning, match="max_iter"):
        m = MPPCA(n_components=3, n_latent=2, max_iter=1, tol=0.0, init="random",
                  random_state=0).fit(X)
    assert not m.converged_ and m.n_iter_ == 1


def test_blocked_passes_match_a_single_block(monkeypatch):
    import voxpose_core.mppca as mppca
    X, _, _ = _mixture(seed=12, n=1000)
    frames = np.arange(len(X)) // 37
    one = MPPCA(n_components=3, n_latent=2, random_state=0).fit(X)
    monkeypatch.setattr(mppca, "_BLOCK_ELEMENTS", 1)  # 64-row blocks: 16 of them
    assert len(one._blocks(len(X))[0]) == 16
    many = MPPCA(n_components=3, n_latent=2, random_state=0).fit(X)
    assert np.allclose(many.log_likelihood_history_, one.log_likelihood_history_, rtol=1e-12)
    assert np.allclose(many.means_, one.means_)
    assert np.allclose(many.transform_sets(X, frames), one.transform_sets(X, frames))
    assert np.allclose(many.score_samples(X), one.score_samples(X))


def test_unfitted_model_says_so():
    with pytest.raises(RuntimeError, match="not fitted"):
        MPPCA().transform_set(np.zeros((3, 200)))


def test_end_to_end_from_shape_contexts():
    """3DSC descriptors of two different shapes -> MPPCA -> eq. 5 features that tell them apart."""
    from voxpose_core.shape_context import ShapeContext3D

    sc = ShapeContext3D()
    rng = np.random.default_rng(13)
    descs, frames, kinds = [], [], []
    for f in range(12):
        kind = f % 2
        scale = [8, 3, 15] if kind == 0 else [3, 8, 15]  # elongated along x or along y
        pts = np.unique(np.round(rng.normal(size=(600, 3)) * scale).astype(int), axis=0)
        d = sc.describe(pts, pts[::6], 1.75 / 60, 1.75)
        descs.append(d)
        frames.append(np.full(len(d), f))
        kinds.append(kind)
    X, frame_index, kinds = np.concatenate(descs), np.concatenate(frames), np.array(kinds)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        m = MPPCA(n_components=4, n_latent=3, max_iter=30, random_state=0).fit(X)
    F = m.transform_sets(X, frame_index)
    assert F.shape == (12, 4) and np.allclose(F.sum(1), 1.0)
    # frames of one kind are closer to each other than to frames of the other kind
    dist = np.abs(F[:, None] - F[None]).sum(-1)
    same = kinds[:, None] == kinds[None]
    assert dist[same].max() < dist[~same].min()


def test_sparse_e_steps_keep_full_pass_likelihood_monotone():
    X, _, _ = _mixture(seed=14, K=4, d=12, q=2, n=3000, sep=3.0)  # overlapping: real sharing
    every = 3
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        exact = MPPCA(n_components=4, n_latent=2, init="random", max_iter=30, tol=0.0,
                      random_state=0).fit(X)
        sparse = MPPCA(n_components=4, n_latent=2, init="random", max_iter=30, tol=0.0,
                       full_e_step_every=every, random_state=0).fit(X)
    h = sparse.log_likelihood_history_
    full = h[:-1][::every]  # passes 0, 3, 6, ... were full E-steps
    assert sparse.n_reinit_ == 0 and len(full) == 10
    assert np.all(np.diff(full) >= -1e-8 * np.abs(full[1:]))
    assert full[-1] - full[0] > 0.01  # not vacuous
    # sparse passes record a bound that also rises, pass after pass (the responsibilities
    # dropped below 1e-8 when a sparse phase starts cost at most ~1e-8 nats)
    assert np.all(np.diff(h) >= -1e-7)
    # the dropped responsibilities are below 1e-8, so the sparse passes follow exact EM closely:
    # a check of the sparse E-step and of its M-step statistics
    assert hasattr(sparse, "_active") and not hasattr(exact, "_active")
    assert np.allclose(h, exact.log_likelihood_history_, rtol=0, atol=1e-6)
    assert np.allclose(sparse.means_, exact.means_, atol=1e-5)
    # and the sparse variant ends where exact EM ends
    assert sparse.lower_bound_ == pytest.approx(exact.lower_bound_, abs=2e-3)
    assert sparse.lower_bound_ == pytest.approx(sparse.score(X), rel=1e-12)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_fast_feature_path_equals_the_reference(dtype):
    """transform_set[s] (one fused pass) equals eq. 5 through predict_proba to round-off."""
    X, _, _ = _mixture(seed=12, n=3000, sep=4.0)
    m = MPPCA(n_components=3, n_latent=2, random_state=0, dtype=dtype).fit(X)
    rng = np.random.default_rng(1)
    frames = rng.integers(0, 9, size=len(X))
    fast = m.transform_sets(X, frames)
    ref = m.transform_sets(X, frames, method="reference")
    assert np.abs(fast - ref).max() < 1e-12
    for f in (0, 4):
        x = X[frames == f]
        assert np.abs(m.transform_set(x) - m.transform_set(x, method="reference")).max() < 1e-12
        assert np.abs(m.transform_set(x) - m.predict_proba(x).mean(0)).max() < 1e-12
    # far outliers: log joints thousands below the row maximum give exact zeros
    far = X[:5] + 1e3
    assert np.abs(m.transform_set(far) - m.transform_set(far, method="reference")).max() < 1e-12
    with pytest.raises(ValueError, match="method"):
        m.transform_set(X[:3], method="slow")


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_latent_moments_are_the_posterior_latent_means(dtype):
    """moments=True appends, per component k, the mean over a frame's descriptors of
    p(k | t) L_k^T E[z | t, k], with E[z | t, k] = M_k^-1 W_k^T (t - mu_k) (Tipping and Bishop)
    and L_k L_k^T = M_k: computed here from W, mu and sigma^2 directly; the fast path, the
    reference path and the batched path agree, and the first K entries are eq. 5."""
    X, _, _ = _mixture(seed=13, n=2400, sep=5.0)
    m = MPPCA(n_components=3, n_latent=2, random_state=0, dtype=dtype).fit(X)
    K, q = 3, 2
    W, mu, s2 = m.loadings_, m.means_, m.noise_variance_
    x = X[:300]
    R = m.predict_proba(x)
    want = np.zeros((K, q))
    for k in range(K):
        M = W[k].T @ W[k] + s2[k] * np.eye(q)
        L = np.linalg.cholesky(M)
        Ez = np.linalg.solve(M, W[k].T @ (x - mu[k]).T).T  # (n, q)
        want[k] = (R[:, k, None] * (Ez @ L)).mean(0)        # L^T E[z], row-wise
    tol = 1e-5 if dtype == np.float32 else 1e-10
    got = m.transform_set(x, moments=True)
    assert got.shape == (K * (1 + q),) == (m.n_features(moments=True),)
    assert np.abs(got[:K] - m.transform_set(x)).max() < 1e-12
    assert np.abs(got[K:] - want.ravel()).max() < tol * max(1.0, np.abs(want).max())
    # the reference forms the projections in the model's dtype, the fast path does not
    ref_tol = 1e-6 if dtype == np.float32 else 1e-12
    assert np.abs(got - m.transform_set(x, moments=True, method="reference")).max() < ref_tol
    frames = np.random.default_rng(2).integers(0, 5, size=len(X))
    F = m.transform_sets(X, frames, moments=True)
    Fr = m.transform_sets(X, frames, moments=True, method="reference")
    assert F.shape == (5, K * (1 + q)) and np.abs(F - Fr).max() < ref_tol
    for f in (0, 3):  # the batch path is the single-frame path, bit for bit
        assert np.array_equal(F[f], m.transform_set(X[frames == f], moments=True))
    assert np.array_equal(m.transform_set(np.zeros((0, 10)), moments=True), np.zeros(K * (1 + q)))
