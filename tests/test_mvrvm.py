"""Tests of voxpose_core.mvrvm: sparsity, generalisation, the marginal likelihood, noise levels."""

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from voxpose_core import mvrvm as mv
from voxpose_core.mvrvm import MVRVM, select_width

NOISE = np.array([0.02, 0.1, 0.3])


def sinc_problem(n, seed, noise=NOISE):
    """Three outputs of one 1-D input: sinc, a shifted half-size sinc, a slow cosine."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-10, 10, (n, 1))
    t = x[:, 0]
    F = np.stack([np.sinc(t / np.pi), 0.5 * np.sinc((t - 2) / np.pi), np.cos(t / 2)], 1)
    return x, F, F + rng.normal(0, 1, F.shape) * noise


@pytest.fixture(scope="module")
def fitted():
    X, F, Y = sinc_problem(400, seed=0)
    return X, Y, MVRVM(width=1.5).fit(X, Y)


def test_sparse_fit_generalises_to_the_noise_level(fitted):
    X, Y, m = fitted
    assert m.converged_
    assert m.n_relevance_ < 0.15 * len(X)            # few relevance vectors (here ~10)
    Xt, Ft, Yt = sinc_problem(1000, seed=1)
    P = m.predict(Xt)
    assert P.shape == (1000, 3)
    rmse_true = np.sqrt(np.mean((P - Ft) ** 2, axis=0))   # against the noise-free function
    rmse_noisy = np.sqrt(np.mean((P - Yt) ** 2, axis=0))  # against fresh noisy targets
    assert np.all(rmse_true < 0.5 * NOISE)
    assert np.all(rmse_noisy < 1.1 * NOISE)
    assert np.all(rmse_noisy < 0.5 * Y.std(axis=0))


def test_noise_precision_per_output_close_to_truth(fitted):
    _, _, m = fitted
    sigma = 1.0 / np.sqrt(m.beta_)
    np.testing.assert_allclose(sigma, NOISE, rtol=0.15)


def test_log_marginal_likelihood_non_decreasing(fitted):
    _, _, m = fitted
    h = m.log_marginal_likelihood_history_
    assert len(h) == m.n_iter_ + 1 and h[-1] > h[0] + 100
    # each step maximises over the variables it touches; only round-off may go backwards
    assert np.diff(h).min() >= -1e-8 * np.abs(h).max()


def _dense_log_ml(X, Y, m):
    """sum_m log N(y_m | 0, sigma_m^2 (I + Phi_A A^-1 Phi_A^T)) from scratch, N x N."""
    Phi = m.design(X)
    keep = np.isfinite(m.alpha_)
    C = np.eye(len(X)) + (Phi[:, keep] / m.alpha_[keep]) @ Phi[:, keep].T
    _, logdet = np.linalg.slogdet(C)
    Ci_Y = np.linalg.solve(C, Y)
    N = len(X)
    return sum(-0.5 * N * np.log(2 * np.pi / b) - 0.5 * logdet - 0.5 * b * Y[:, k] @ Ci_Y[:, k]
               for k, b in enumerate(m.beta_)), C


def test_tracked_likelihood_and_beta_match_a_dense_computation(fitted):
    X, Y, m = fitted
    ll, C = _dense_log_ml(X, Y, m)
    assert m.log_marginal_likelihood_ == pytest.approx(ll, rel=1e-9, abs=1e-6)
    assert m.log_marginal_likelihood_history_[-1] == pytest.approx(ll, rel=1e-9, abs=1e-6)
    # beta_m is the closed-form maximiser N / (y_m^T C^-1 y_m)
    yCy = np.einsum("nm,nm->m", Y, np.linalg.solve(C, Y))
    np.testing.assert_allclose(m.beta_, len(X) / yCy, rtol=1e-8)


def test_rank_one_updates_track_the_exact_statistics():
    X, _, Y = sinc_problem(300, seed=2)
    m = MVRVM(width=1.5, refresh_every=0).fit(X, Y)  # no periodic refresh: pure rank-one
    h = m.log_marginal_likelihood_history_
    # the last entry is recomputed by Cholesky, the one before it by the running updates
    assert h[-1] == pytest.approx(h[-2], rel=1e-9, abs=1e-6)


def test_predictions_are_W_phi_on_the_shared_kept_set(fitted):
    X, Y, m = fitted
    Xt = np.linspace(-12, 12, 57)[:, None]
    R = m.n_relevance_
    assert m.weights_.shape == (3, 1 + R) and m.alpha_.shape == (1 + R,)
    assert m.relevance_vectors_.shape == (R,) and np.all(np.diff(m.relevance_vectors_) > 0)
    np.testing.assert_array_equal(m.relevance_X_, X[m.relevance_vectors_])
    d2 = (Xt[:, None, 0] - X[m.relevance_vectors_][None, :, 0]) ** 2
    Phi = np.concatenate([np.ones((len(Xt), 1)), np.exp(-d2 / (2 * 1.5**2))], axis=1)  # eq. 3
    np.testing.assert_allclose(m.predict(Xt), Phi @ m.weights_.T, atol=1e-12)       # eq. 2
    # and W is the posterior mean (A + Phi_A^T Phi_A)^-1 Phi_A^T Y on that kept set
    keep = np.isfinite(m.alpha_)
    PA = m.design(X)[:, keep]
    W = np.linalg.solve(np.diag(m.alpha_[keep]) + PA.T @ PA, PA.T @ Y)
    np.testing.assert_allclose(m.weights_[:, keep], W.T, rtol=1e-6, atol=1e-9)


def test_one_relevance_set_is_shared_and_smaller_than_separate_sets():
    # output 0 lives on x < 0, output 1 on x > 0: a shared set must cover both halves
    rng = np.random.default_rng(4)
    x = rng.uniform(-10, 10, (300, 1))
    t = x[:, 0]
    F = np.stack([np.where(t < 0, np.sin(2 * t), 0.0), np.where(t > 0, np.sin(2 * t), 0.0),
                  np.sin(2 * t)], 1)
    Y = F + rng.normal(0, 0.05, F.shape)
    joint = MVRVM(width=0.8).fit(x, Y)
    single = [MVRVM(width=0.8).fit(x, Y[:, k]) for k in range(3)]
    rv = x[joint.relevance_vectors_, 0]
    assert (rv < 0).sum() >= 3 and (rv > 0).sum() >= 3
    # one set serves all three outputs, smaller than the three separate sets together
    assert joint.n_relevance_ < sum(s.n_relevance_ for s in single)
    Xt = np.linspace(-9.5, 9.5, 400)[:, None]
    Ft = np.stack([np.where(Xt[:, 0] < 0, np.sin(2 * Xt[:, 0]), 0.0),
                   np.where(Xt[:, 0] > 0, np.sin(2 * Xt[:, 0]), 0.0), np.sin(2 * Xt[:, 0])], 1)
    assert np.sqrt(np.mean((joint.predict(Xt) - Ft) ** 2)) < 0.1


def test_output_scale_invariance_of_the_noise_scaled_prior():
    X, _, Y = sinc_problem(250, seed=3)
    a = MVRVM(width=1.5).fit(X, Y)
    c = np.array([1000.0, 1.0, 0.001])
    b = MVRVM(width=1.5).fit(X, Y * c)
    np.testing.assert_array_equal(a.relevance_vectors_, b.relevance_vectors_)
    Xt = np.linspace(-10, 10, 50)[:, None]
    np.testing.assert_allclose(b.predict(Xt) / c, a.predict(Xt), rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(b.beta_, a.beta_ / c**2, rtol=1e-6)


def test_closed_form_alpha_maximises_the_basis_likelihood():
    M = 3
    for s, q2 in [(2.0, 30.0), (0.3, 5.0), (10.0, 31.0)]:
        a = mv.optimal_alpha(np.array([s]), np.array([q2]), M)[0]
        num = minimize_scalar(lambda la: -mv.alpha_log_likelihood(np.exp(la), s, q2, M)[()],
                              bounds=(-20, 20), method="bounded", options={"xatol": 1e-10})
        assert np.log(a) == pytest.approx(num.x, abs=1e-4)
    # not relevant: q2 <= M s -> alpha = inf, and l(alpha) < 0 = l(inf) for every finite alpha
    assert mv.optimal_alpha(np.array([2.0]), np.array([5.9]), 3)[0] == np.inf
    assert np.all(mv.alpha_log_likelihood(np.logspace(-3, 6, 50), 2.0, 5.9, 3) < 0)


def test_predictive_std():
    X, _, Y = sinc_problem(200, seed=5)
    m = MVRVM(width=1.5).fit(X, Y)
    Xt = np.array([[0.0], [100.0]])
    mean, std = m.predict(Xt, return_std=True)
    assert mean.shape == std.shape == (2, 3)
    noise = 1 / np.sqrt(m.beta_)
    np.testing.assert_allclose(std[1], noise * np.sqrt(1 + m.sigma_[0, 0]), rtol=1e-9)
    assert np.all(std[0] > noise)


def test_select_width_and_array_state():
    X, _, Y = sinc_problem(300, seed=6)
    best, scores = select_width(X, Y, [0.05, 1.5, 30.0], val_fraction=0.25)
    assert best == 1.5 and len(scores) == 3
    assert scores[1]["val_rmse"] < min(scores[0]["val_rmse"], scores[2]["val_rmse"])
    m = MVRVM(width=best).fit(X, Y)
    m2 = MVRVM.from_arrays(dict(m.to_arrays()))
    Xt = np.linspace(-10, 10, 20)[:, None]
    np.testing.assert_allclose(m2.predict(Xt), m.predict(Xt), atol=1e-12)
    np.testing.assert_allclose(m2.predict(Xt, return_std=True)[1],
                               m.predict(Xt, return_std=True)[1])


def test_univariate_targets_and_bad_parameters():
    X, _, Y = sinc_problem(150, seed=7)
    m = MVRVM(gamma=0.5 / 1.5**2).fit(X, Y[:, 0])
    assert m.width_ == pytest.approx(1.5)
    assert m.predict(X[:5]).shape == (5,)
    with pytest.raises(ValueError):
        MVRVM(width=-1.0).fit(X, Y)
    with pytest.raises(ValueError):
        MVRVM().fit(X, Y[:10])
    with pytest.warns(RuntimeWarning):
        MVRVM(width=1.5, max_iter=3).fit(X, Y)


def _slow_trajectory(seed=0):
    """A slowly moving 3-D input at 30 fps (neighbouring frames near-duplicates), nearly
    noise-free outputs: with a wide kernel Sigma^-1 reaches condition numbers ~1e10."""
    rng = np.random.default_rng(seed)
    t = np.arange(600) / 30.0
    X = np.stack([np.sin(0.7 * t), np.cos(0.5 * t), np.sin(0.3 * t + 1)], 1)
    X = X + rng.normal(0, 0.002, X.shape)
    Y = np.stack([np.sin(2 * X[:, 0]) * 50, X[:, 1] ** 2, np.cos(3 * X[:, 2])], 1)
    return X, Y + rng.normal(0, 0.01, Y.shape)


def test_ill_conditioned_fit_stays_on_the_exact_path():
    import warnings
    X, Y = _slow_trajectory()
    with warnings.catch_warnings():
        warnings.simplefilter("error")            # no log of a negative, no overflow
        guarded = MVRVM(width=2.0).fit(X, Y)
        exact = MVRVM(width=2.0, refresh_every=1).fit(X, Y)   # Cholesky after every step
        blind = MVRVM(width=2.0, drift_tol=np.inf, refresh_every=0).fit(X, Y)
    L = guarded.log_marginal_likelihood_
    assert L == pytest.approx(exact.log_marginal_likelihood_, rel=1e-2)
    # without the drift check the rank-one updates alone end far lower
    assert blind.log_marginal_likelihood_ < L - 100
    h = guarded.log_marginal_likelihood_history_
    assert np.diff(h).min() > -1e-4 * abs(L)
    assert guarded.n_refresh_ > 0


def test_rank_one_update_in_place_and_fallback():
    rng = np.random.default_rng(8)
    A = rng.normal(size=(6, 4))
    x, y = rng.normal(size=6), rng.normal(size=4)
    want = A + 0.7 * np.outer(x, y)
    out = mv.rank_one_update(A, 0.7, x, y)
    assert out is A
    np.testing.assert_allclose(A, want, atol=1e-14)
    B = np.asfortranarray(rng.normal(size=(6, 4)))   # not C-contiguous: numpy fallback
    want = B + 0.7 * np.outer(x, y)
    mv.rank_one_update(B, 0.7, x, y)
    np.testing.assert_allclose(B, want, atol=1e-14)


def test_leave_one_out_factors_match_a_dense_computation():
    rng = np.random.default_rng(9)
    Phi = rng.normal(size=(40, 12))
    Y = rng.normal(size=(40, 2))
    act = np.array([1, 4, 7])
    alpha = np.full(12, np.inf)
    alpha[act] = [1e-4, 0.5, 30.0]        # one alpha far below its s_i: the cancelling case
    G = Phi.T @ Phi
    Sigma, mu, Linv, _ = mv.posterior_statistics(G[np.ix_(act, act)], alpha[act], Phi[:, act].T @ Y)
    S, Q = mv.sparsity_quality_factors(np.diag(G), G[:, act], Phi.T @ Y, Linv, mu)
    s, q = mv.sparsity_from_S(S, Q, alpha, act, np.diag(Sigma), mu)
    for i in range(12):
        others = [k for k in act if k != i]
        C = np.eye(40) + (Phi[:, others] / alpha[others]) @ Phi[:, others].T
        Ci = np.linalg.inv(C)
        assert s[i] == pytest.approx(Phi[:, i] @ Ci @ Phi[:, i], rel=1e-8)
        np.testing.assert_allclose(q[i], Phi[:, i] @ Ci @ Y, rtol=1e-7, atol=1e-10)


def test_constant_output_is_fitted_without_overflow():
    import warnings
    X, _, Y = sinc_problem(120, seed=10)
    for c in (0.0, 3.0):
        Yc = np.column_stack([Y[:, 0], np.full(len(Y), c)])
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            m = MVRVM(width=1.5).fit(X, Yc)
        np.testing.assert_allclose(m.predict(X[:5])[:, 1], c, atol=1e-6)
        assert np.all(np.isfinite(m.beta_))


def test_add_reestimate_delete_updates_equal_recomputation():
    rng = np.random.default_rng(11)
    Phi = rng.normal(size=(40, 12))
    Y = rng.normal(size=(40, 3))
    G, PhiTY = Phi.T @ Phi, Phi.T @ Y

    def exact(act, alpha):
        act = np.array(act)
        Sigma, mu, Linv, _ = mv.posterior_statistics(G[np.ix_(act, act)], alpha, PhiTY[act])
        S, Q = mv.sparsity_quality_factors(np.diag(G), G[:, act], PhiTY, Linv, mu)
        return Sigma, mu, S, Q

    def same(state, ref):
        for a, b in zip(state, ref):
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-11)

    Sigma, mu, S, Q = exact([1, 4], np.array([2.0, 0.3]))
    GA = G[:, [1, 4]].copy()
    Sigma, mu, GA = mv.add_basis(Sigma, mu, S, Q, GA, G[:, 7], 7, 5.0)
    same((Sigma, mu, S, Q), exact([1, 4, 7], np.array([2.0, 0.3, 5.0])))
    mv.reestimate_basis(Sigma, mu, S, Q, GA, 0, 2.0, 0.01)
    same((Sigma, mu, S, Q), exact([1, 4, 7], np.array([0.01, 0.3, 5.0])))
    Sigma, mu, GA = mv.delete_basis(Sigma, mu, S, Q, GA, 1)
    same((Sigma, mu, S, Q), exact([1, 7], np.array([0.01, 5.0])))
    np.testing.assert_array_equal(GA, G[:, [1, 7]])


def test_gram_statistics_equal_the_dense_products():
    rng = np.random.default_rng(12)
    P = rng.normal(size=(2500, 300))
    Y = rng.normal(size=(2500, 2))
    G, PhiTY = mv.gram_statistics(lambda a, b: P[a:b], 2500, Y, 300, block=700)
    np.testing.assert_allclose(G, P.T @ P, rtol=1e-12, atol=1e-10)
    np.testing.assert_array_equal(G, G.T)
    np.testing.assert_allclose(PhiTY, P.T @ Y, rtol=1e-12, atol=1e-10)


def test_updates_into_a_column_buffer_equal_the_copying_updates():
    rng = np.random.default_rng(13)
    Phi = rng.normal(size=(40, 12))
    Y = rng.normal(size=(40, 3))
    G, PhiTY = Phi.T @ Phi, Phi.T @ Y
    act = np.array([1, 4, 9])
    Sigma, mu, Linv, _ = mv.posterior_statistics(G[np.ix_(act, act)], np.array([2.0, 0.3, 1.0]),
                                                 PhiTY[act])
    S, Q = mv.sparsity_quality_factors(np.diag(G), G[:, act], PhiTY, Linv, mu)
    buf = np.full((12, 5), np.nan)
    buf[:, :3] = G[:, act]
    a = mv.add_basis(Sigma.copy(), mu.copy(), S.copy(), Q.copy(), G[:, act], G[:, 7], 7, 5.0)
    b = mv.add_basis(Sigma.copy(), mu.copy(), S.copy(), Q.copy(), buf[:, :3], G[:, 7], 7, 5.0,
                     out=buf)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert np.shares_memory(b[2], buf) and b[2].shape == (12, 4)
    c = mv.delete_basis(*[x.copy() for x in a[:2]], S.copy(), Q.copy(), a[2], 1)
    d = mv.delete_basis(*[x.copy() for x in b[:2]], S.copy(), Q.copy(), b[2], 1, out=buf)
    for x, y in zip(c, d):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(d[2], G[:, [1, 9, 7]])


def test_relative_stopping_rule_ends_near_the_full_run():
    X, _, Y = sinc_problem(800, seed=14)
    full = MVRVM(width=1.0).fit(X, Y)
    h = full.log_marginal_likelihood_history_
    gain = h[-1] - h[0]                      # ~2750 nats in 107 steps
    for rtol, steps, gap in [(1e-4, 0.6, 5e-3), (1e-5, 0.95, 5e-4)]:
        m = MVRVM(width=1.0, rtol=rtol).fit(X, Y)
        he = m.log_marginal_likelihood_history_
        assert m.converged_ and m.n_iter_ < steps * full.n_iter_
        # measured: 46 steps 0.29 % of the gain below the full run; 94 steps 0.01 %
        assert full.log_marginal_likelihood_ - m.log_marginal_likelihood_ < gap * gain
        assert np.diff(he).min() >= -1e-8 * np.abs(he).max()       # still monotone
        # every step taken gained more than rtol times what the steps before it had gained
        pred = np.array([a[2] for a in m.actions_])
        assert np.all(pred > rtol * (he[:-2] - he[0]))


def test_refresh_every_auto_matches_refreshing_after_every_step():
    X, _, Y = sinc_problem(400, seed=15)
    exact = MVRVM(width=1.5, refresh_every=1).fit(X, Y)
    auto = MVRVM(width=1.5).fit(X, Y)                  # default "auto"
    assert auto.n_refresh_ < 0.1 * exact.n_refresh_
    assert auto.log_marginal_likelihood_ == pytest.approx(exact.log_marginal_likelihood_,
                                                          rel=1e-9)
    np.testing.assert_array_equal(auto.relevance_vectors_, exact.relevance_vectors_)


def test_candidate_subset_keeps_every_example_in_the_likelihood():
    X, F, Y = sinc_problem(800, seed=14)
    full = MVRVM(width=1.0).fit(X, Y)
    m = MVRVM(width=1.0, max_candidates=100).fit(X, Y)
    assert len(m.candidates_) == 100 and np.all(np.diff(m.candidates_) > 0)
    assert m.candidates_[0] == 0 and m.candidates_[-1] == 799
    assert set(m.relevance_vectors_) <= set(m.candidates_)
    np.testing.assert_array_equal(m.relevance_X_, X[m.relevance_vectors_])
    # the tracked likelihood is that of all 800 examples (dense N x N computation)
    ll, _ = _dense_log_ml(X, Y, m)
    assert m.log_marginal_likelihood_ == pytest.approx(ll, rel=1e-9, abs=1e-6)
    # and generalises like the full candidate set (measured: 0.0034, 0.0145, 0.0404 against
    # 0.0039, 0.0144, 0.0373)
    Xt, Ft, _ = sinc_problem(1000, seed=1)
    rm = np.sqrt(np.mean((m.predict(Xt) - Ft) ** 2, axis=0))
    rf = np.sqrt(np.mean((full.predict(Xt) - Ft) ** 2, axis=0))
    assert np.all(rm < 1.2 * rf + 0.002) and np.all(rm < 0.5 * NOISE)
    # max_candidates >= N is the ordinary fit
    same = MVRVM(width=1.0, max_candidates=800).fit(X, Y)
    np.testing.assert_array_equal(same.relevance_vectors_, full.relevance_vectors_)
    assert same.log_marginal_likelihood_ == full.log_marginal_likelihood_
    with pytest.raises(ValueError):
        MVRVM(max_candidates=0).fit(X, Y)
    with pytest.raises(ValueError):
        MVRVM(rtol=-1.0).fit(X, Y)


def test_float32_exact_relevance_vectors_take_float32_products():
    """design(): relevance vectors that float32 holds exactly (a model file's, with moments or
    the occupancy histogram) give the cross products in float32, within float32 round-off of
    the float64 kernel (eq. 3); any others stay on the float64 path, to the last bit."""
    import copy

    rng = np.random.default_rng(5)
    X = rng.normal(size=(300, 40))
    Y = np.stack([np.sin(X[:, 0]), np.cos(X[:, 1]), X[:, 2] * X[:, 3]], 1)
    m = MVRVM(width=6.0).fit(X, Y)
    Xt = X[:20] + rng.normal(scale=0.3, size=(20, 40))
    assert m.relevance_X_.dtype == np.float64
    assert not np.array_equal(m.relevance_X_.astype(np.float32), m.relevance_X_)
    np.testing.assert_array_equal(m.design(Xt), mv.design_matrix(Xt, m.relevance_X_, m.width_))
    assert m.__dict__["_rv_sq"][2] is None  # the float64 path
    r = copy.deepcopy(m)
    r.relevance_X_ = m.relevance_X_.astype(np.float32).astype(np.float64)
    P = r.design(Xt)
    assert r.__dict__["_rv_sq"][2] is not None  # the float32 path
    P64 = mv.design_matrix(Xt, r.relevance_X_, r.width_)
    assert np.abs(P - P64).max() < 1e-5 and not np.array_equal(P, P64)
    np.testing.assert_allclose(r.predict(Xt), P64 @ r.weights_.T, rtol=0, atol=1e-4)
    # one row at a time (the live path) agrees with the batch
    np.testing.assert_allclose(np.vstack([r.design(x[None]) for x in Xt]), P, rtol=0, atol=1e-5)
