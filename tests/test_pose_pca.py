"""Tests of voxpose_core.pose_pca: eq. 1, exact round trips, and the heading seam."""

import numpy as np
import pytest

from voxpose_core.metrics import (TORSO_X, TORSO_Y, TORSO_Z, canonical_torso, heading_rms_deg,
                                  mean_rms_deg, torso_matrix, wrapped_abs_deg)
from voxpose_core.pose_pca import (ENCODINGS, PosePCA, decode_angles, encode_angles,
                                   encoded_dim, n_components_for_variance)


def turning_walk(n=400, turns=2.0, heading0=0.9 * np.pi, period=40.0, seed=0, mix_seed=0):
    """A synthetic turning walk: gait angles from 5 latent harmonics of the gait phase,
    the heading sweeping ``turns`` full turns (through +-180 each turn).

    Returns angles ``(n, 42)`` (canonical torso) and features ``(n, 4)`` that a perfect
    observer would see: (cos h, sin h, cos phase, sin phase).
    """
    rng = np.random.default_rng(seed)
    t = np.arange(n)
    phase = 2 * np.pi * t / period + rng.uniform(0, 2 * np.pi)
    lat = np.stack([np.cos(phase), np.sin(phase), np.cos(2 * phase), np.sin(2 * phase),
                    np.cos(3 * phase)], 1)
    mrng = np.random.default_rng(100 + mix_seed)  # the same "person" across sequences
    mix = mrng.normal(0, 0.25, (5, 42)) * mrng.uniform(0.2, 1.0, 42)
    a = lat @ mix + rng.normal(0, 0.01, (n, 42))
    h = heading0 + 2 * np.pi * turns * t / n
    a[:, TORSO_Y] = h
    a[:, TORSO_X] = 0.1 * np.sin(phase)
    a[:, TORSO_Z] = 0.05 * np.cos(phase)
    x = np.stack([np.cos(h), np.sin(h), np.cos(phase), np.sin(phase)], 1)
    return canonical_torso(a), x


def known_spectrum(lam, n=500, seed=0):
    """Raw angle data whose sample covariance has exactly the eigenvalues ``lam`` (42,)."""
    rng = np.random.default_rng(seed)
    U, _ = np.linalg.qr(rng.normal(size=(n, 42)))
    U -= U.mean(axis=0)                        # centred columns...
    U, _ = np.linalg.qr(U)                     # ...re-orthonormalised (still centred)
    Q, _ = np.linalg.qr(rng.normal(size=(42, 42)))
    return (U * np.sqrt(np.asarray(lam) * (n - 1))) @ Q.T


LAM = 0.01 * 0.5 ** np.arange(42)  # 8:4:2:1:... -> cumulative 1/2, 3/4, 7/8, 15/16, ...


def test_eq1_picks_m_on_a_known_spectrum():
    X = known_spectrum(LAM)
    p = PosePCA(variance=0.90, encoding="raw").fit(X)
    np.testing.assert_allclose(p.eigenvalues_, LAM, rtol=1e-8, atol=1e-18)
    assert p.n_components_ == 4          # 0.875 < 0.90 < 0.9375
    np.testing.assert_allclose(p.explained_variance_ratio_, LAM[:4] / LAM.sum(), rtol=1e-8)
    # eq. 1 is a strict '>': exactly 7/8 is not enough, the 4th component is needed
    assert n_components_for_variance(LAM, 0.875) == 4
    assert n_components_for_variance(LAM, 0.87) == 3
    assert n_components_for_variance(LAM, 0.5) == 2
    assert n_components_for_variance(LAM, 0.49) == 1
    assert n_components_for_variance(LAM, 1.0) == 42
    assert PosePCA(n_components=7, encoding="raw").fit(X).n_components_ == 7


@pytest.mark.parametrize("enc", ENCODINGS)
def test_round_trip_is_exact_at_full_dimension(enc):
    a, _ = turning_walk(n=120)
    p = PosePCA(variance=1.0, encoding=enc).fit(a)
    assert p.n_components_ == encoded_dim(enc)
    Z = p.transform(a)
    assert Z.shape == (120, encoded_dim(enc))
    back = p.inverse_transform(Z)
    assert back.shape == (120, 42)
    assert np.max(wrapped_abs_deg(back, a)) < 1e-9
    if enc == "raw":  # limbs untouched; the torso only re-canonicalised (same angles mod 2 pi)
        limbs = [i for i in range(42) if i not in (TORSO_X, TORSO_Y, TORSO_Z)]
        np.testing.assert_allclose(back[:, limbs], a[:, limbs], atol=1e-12)
    # encode/decode alone is exact too
    assert np.max(wrapped_abs_deg(decode_angles(encode_angles(a, enc), enc), a)) < 1e-9


def test_decoder_returns_canonical_ranges_for_off_manifold_codes():
    rng = np.random.default_rng(3)
    for enc in ENCODINGS:
        out = decode_angles(rng.normal(0, 2, (50, encoded_dim(enc))), enc)
        assert np.all(np.abs(out[:, TORSO_X]) <= np.pi / 2 + 1e-12)
        assert np.all((out[:, TORSO_Y] > -np.pi) & (out[:, TORSO_Y] <= np.pi))
        assert np.all((out[:, TORSO_Z] > -np.pi) & (out[:, TORSO_Z] <= np.pi))


def test_torso6d_decodes_through_gimbal_lock():
    a = np.zeros((3, 42))
    a[:, TORSO_X] = [np.pi / 2, np.pi / 2 - 1e-7, -np.pi / 2]
    a[:, TORSO_Y] = 0.4
    a[:, TORSO_Z] = 0.1
    back = decode_angles(encode_angles(a, "torso6d"), "torso6d")
    for f in range(3):
        assert np.allclose(torso_matrix(*back[f, :3]), torso_matrix(*a[f, :3]), atol=1e-6)


def _smooth(Z, k=5):
    """Centred moving average of the codes: the averaging any smooth regressor does."""
    return np.stack([np.convolve(Z[:, j], np.ones(k) / k, mode="same")
                     for j in range(Z.shape[1])], 1)


def test_heading_seam_tears_raw_codes_but_not_the_encoding():
    a, _ = turning_walk(n=400, turns=2.0)
    errs = {}
    for enc in ("raw", "torso6d"):
        p = PosePCA(variance=0.90, encoding=enc).fit(a)
        Z = p.transform(a)
        rec = p.inverse_transform(Z)
        sm = p.inverse_transform(_smooth(Z))[5:-5]
        errs[enc] = (heading_rms_deg(rec, a), heading_rms_deg(sm, a[5:-5]),
                     wrapped_abs_deg(sm[:, TORSO_Y], a[5:-5, TORSO_Y]).max(),
                     mean_rms_deg(rec, a))
    # plain reconstruction of the training poses: the heading is the top principal axis
    # in raw angles, so both encodings reconstruct it (the seam is not a PCA-only problem)
    assert errs["raw"][0] < 2.0 and errs["torso6d"][0] < 2.0
    assert errs["torso6d"][3] < 1.2 * errs["raw"][3]
    # ...but averaging codes across the seam: raw jumps by ~180 degrees there
    assert errs["raw"][2] > 90.0 and errs["raw"][1] > 5.0
    assert errs["torso6d"][2] < 1.0 and errs["torso6d"][1] < 0.5


def _kernel_ridge(Xtr, Ytr, Xte, gamma=0.5, lam=0.1):
    def k(A, B):
        return np.exp(-gamma * ((A[:, None, :] - B[None, :, :]) ** 2).sum(-1))
    return k(Xte, Xtr) @ np.linalg.solve(k(Xtr, Xtr) + lam * np.eye(len(Xtr)), Ytr)


def test_heading_seam_in_a_regression_from_features():
    a_tr, x_tr = turning_walk(n=400, turns=2.0, seed=0)
    a_te, x_te = turning_walk(n=300, turns=1.5, heading0=-2.0, seed=1)
    rng = np.random.default_rng(5)
    x_tr = x_tr + rng.normal(0, 0.02, x_tr.shape)
    x_te = x_te + rng.normal(0, 0.02, x_te.shape)
    res = {}
    for enc in ("raw", "torso6d"):
        p = PosePCA(variance=0.90, encoding=enc).fit(a_tr)
        est = p.inverse_transform(_kernel_ridge(x_tr, p.transform(a_tr), x_te))
        res[enc] = heading_rms_deg(est, a_te), mean_rms_deg(est, a_te)
    # the regressor averages training codes from both sides of the seam in raw angles
    assert res["raw"][0] > 20.0
    assert res["torso6d"][0] < 3.0
    assert res["torso6d"][1] < res["raw"][1]


def test_whiten_and_scale_options_and_array_state():
    a, _ = turning_walk(n=200)
    p = PosePCA(variance=0.95, whiten=True).fit(a)
    Z = p.transform(a)
    np.testing.assert_allclose(Z.var(axis=0, ddof=1), 1.0, rtol=1e-8)
    q = PosePCA.from_arrays(p.to_arrays())
    np.testing.assert_allclose(q.inverse_transform(Z), p.inverse_transform(Z), atol=1e-12)
    s = PosePCA(variance=0.90, scale=True).fit(a)
    assert s.scale_.shape == (encoded_dim("torso6d"),)
    assert wrapped_abs_deg(s.inverse_transform(s.transform(a)), a).max() < 180.0
    with pytest.raises(ValueError):
        PosePCA(encoding="quaternion").fit(a)
    with pytest.raises(ValueError):
        PosePCA(variance=1.5).fit(a)


def test_keep_torso_stops_eq1_from_dropping_the_heading():
    # a weaving walk: the heading swings +-23 degrees, less than 10% of the total variance
    a, _ = turning_walk(n=400, turns=0.0, heading0=0.0)
    a[:, TORSO_Y] = 0.4 * np.sin(2 * np.pi * np.arange(400) / 200)
    p = PosePCA(variance=0.90).fit(a)
    k = PosePCA(variance=0.90, keep_torso=True).fit(a)
    assert k.n_components_ > 6
    h_drop = heading_rms_deg(p.inverse_transform(p.transform(a)), a)
    h_keep = heading_rms_deg(k.inverse_transform(k.transform(a)), a)
    assert h_drop > 10.0          # eq. 1 spent its 90% on the limbs: heading ~ constant
    assert h_keep < 1e-6          # the torso rows are identity: exact
    assert np.allclose(k.components_ @ k.components_.T, np.eye(k.n_components_))
    # full dimension with keep_torso is still an exact round trip
    f = PosePCA(variance=1.0, keep_torso=True).fit(a)
    assert f.n_components_ == encoded_dim("torso6d")
    assert wrapped_abs_deg(f.inverse_transform(f.transform(a)), a).max() < 1e-9
    q = PosePCA.from_arrays(k.to_arrays())
    np.testing.assert_allclose(q.transform(a), k.transform(a), atol=1e-12)
