"""k-means (k-means++) and the soft-vote histogram baseline (Agarwal and Triggs)."""

import numpy as np
import pytest

from voxpose_core.kmeans_features import (KMeansFeatures, frame_means, kmeans, kmeans_plusplus,
                                          soft_votes, squared_distances)


def _blobs(seed=0, k=6, n_per=200, d=8, spread=0.3):
    rng = np.random.default_rng(seed)
    centres = rng.normal(size=(k, d)) * 5
    labels = np.repeat(np.arange(k), n_per)
    return centres[labels] + rng.normal(size=(k * n_per, d)) * spread, labels, centres


def test_squared_distances_match_direct():
    rng = np.random.default_rng(0)
    x, c = rng.normal(size=(30, 5)), rng.normal(size=(7, 5))
    assert np.allclose(squared_distances(x, c), ((x[:, None] - c[None]) ** 2).sum(-1))


def test_kmeans_recovers_separated_blobs():
    x, labels, centres = _blobs()
    c, lab, inertia, n_iter = kmeans(x, 6, np.random.default_rng(1))
    # one found centre per true centre
    match = np.argmin(squared_distances(centres, c), axis=1)
    assert sorted(match) == list(range(6))
    assert np.abs(c[match] - centres).max() < 0.1
    # the partition is the true one up to relabelling
    assert np.array_equal(match[labels], lab)
    assert inertia == pytest.approx(((x - c[lab]) ** 2).sum())
    assert 1 <= n_iter < 100


def test_kmeans_plusplus_spreads_seeds():
    x, labels, _ = _blobs(seed=2)
    seeds = kmeans_plusplus(x, 6, np.random.default_rng(0))
    # D^2 seeding with well-separated blobs puts one seed in every blob
    seed_blob = labels[[int(np.flatnonzero((x == s).all(1))[0]) for s in seeds]]
    assert sorted(seed_blob) == list(range(6))


def test_kmeans_handles_duplicates_and_k_equal_n():
    x = np.repeat(np.eye(3), 4, axis=0)
    c, lab, inertia, _ = kmeans(x, 3, np.random.default_rng(0))
    assert inertia == pytest.approx(0.0)
    assert len(np.unique(lab)) == 3
    c, lab, inertia, _ = kmeans(np.arange(5.0)[:, None], 5, 0)
    assert inertia == pytest.approx(0.0)
    with pytest.raises(ValueError, match="k must be"):
        kmeans(x, 13, 0)


def test_soft_votes_rows_sum_to_one_and_favour_the_nearest():
    x, _, centres = _blobs(seed=3)
    v = soft_votes(x, centres, sigma=2.0, n_neighbors=3).toarray()
    assert np.allclose(v.sum(1), 1.0)
    assert np.all((v > 0).sum(1) <= 3)
    assert np.array_equal(v.argmax(1), squared_distances(x, centres).argmin(1))
    # a far-away descriptor still votes (no underflow)
    far = soft_votes(np.full((1, 8), 1e4), centres, sigma=0.01, n_neighbors=3).toarray()
    assert far.sum() == pytest.approx(1.0)


def test_features_sum_to_one_per_frame():
    x, labels, _ = _blobs(seed=4)
    f = KMeansFeatures(n_clusters=6, n_neighbors=3, random_state=0).fit(x)
    assert f.cluster_centers_.shape == (6, 8) and f.sigma_ > 0
    frames = np.random.default_rng(0).integers(0, 10, size=len(x))
    h = f.transform_sets(x, frames)
    assert h.shape == (10, 6)
    assert np.allclose(h.sum(1), 1.0)
    one = f.transform_set(x[frames == 3])
    assert np.allclose(one, h[3]) and one.sum() == pytest.approx(1.0)
    # a frame made of one blob votes (almost) only for that blob's centre
    pure = f.transform_set(x[labels == 2])
    assert pure.max() > 0.95
    # a frame index with a gap gives an all-zero row, not NaN
    h = f.transform_sets(x[:5], np.array([0, 0, 2, 2, 2]))
    assert np.allclose(h[1], 0) and np.allclose(h[[0, 2]].sum(1), 1)


def test_frame_means_checks_indices():
    with pytest.raises(ValueError, match="frame_index"):
        frame_means(np.ones((3, 2)), np.array([0, 1]))
    with pytest.raises(ValueError, match="frame_index"):
        frame_means(np.ones((2, 2)), np.array([0, 5]), n_frames=2)


def test_max_samples_and_bad_parameters():
    x, _, _ = _blobs(seed=5)
    f = KMeansFeatures(n_clusters=6, max_samples=300, random_state=0).fit(x)
    assert f.cluster_centers_.shape == (6, 8)
    with pytest.raises(ValueError, match="n_clusters"):
        KMeansFeatures(n_clusters=0).fit(x)
    with pytest.raises(ValueError, match="sigma"):
        KMeansFeatures(n_clusters=3, sigma=-1.0).fit(x)


def test_unfitted_model_says_so():
    with pytest.raises(RuntimeError, match="not fitted"):
        KMeansFeatures().transform_set(np.zeros((3, 200)))
