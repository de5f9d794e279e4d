"""The body-centred occupancy histogram (voxpose_core/occupancy.py) and models that use it."""

import numpy as np
import pytest

from voxpose_core.errors import ModelError
from voxpose_core.grid import VoxelGrid
from voxpose_core.occupancy import (CELLS, N_FEATURES, body_occupancy,
                                    body_occupancy_reference, turn_occupancy)
from voxpose_core.pipeline import (Describer, EstimatorConfig, PoseEstimator, observe_bag,
                                   train_from_bags, turn_grid)
from voxpose_core.surface import occupied_box

from test_pipeline import SMALL, bags, damaged_copy  # noqa: F401  (bags: its synthetic bags)

DIV = 60.0


def _blob(seed=0, shape=(70, 64, 80), at=(30, 28, 36)):
    """A lumpy figure: a trunk, a head and random limbs of balls, off the grid centre."""
    rng = np.random.default_rng(seed)
    ijk = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), -1)
    occ = np.zeros(shape, bool)
    c = np.array(at, float)
    for off, r in [((0, 0, 0), 7), ((0, 0, 14), 5)] + [
            (tuple(rng.uniform(-18, 18, 3)), rng.uniform(2, 5)) for _ in range(12)]:
        occ |= np.linalg.norm(ijk - (c + off), axis=-1) <= r
    return occ


def _feature(occ):
    box = occupied_box(occ)
    return body_occupancy(occ, box, np.argwhere(occ).mean(axis=0), DIV)


def test_separable_products_equal_the_voxel_by_voxel_reference():
    occ = _blob(1)
    f = _feature(occ)
    assert f.shape == (N_FEATURES,) == (int(np.prod(CELLS)),)
    np.testing.assert_allclose(f, body_occupancy_reference(occ, DIV), rtol=0, atol=1e-12)


def test_total_vote_is_the_voxel_count_and_shares_lie_in_0_1():
    """Every voxel well inside the extent votes weight 1 in all (trilinear weights sum to
    one); a cell's share is its vote over its volume: a solid block's inner cells are full."""
    occ = _blob(2)
    f = _feature(occ)
    cell_volume = (0.1 * DIV) ** 3
    assert abs(f.sum() * cell_volume - occ.sum()) < 1e-6 * occ.sum()
    assert f.min() >= 0 and f.max() <= 1 + 1e-12
    solid = np.zeros((80, 80, 80), bool)
    solid[10:70, 10:70, 10:70] = True           # 60 voxels = h a side: beyond the extent
    g = _feature(solid).reshape(CELLS)
    # cells whose trilinear support lies inside the block: every one exactly full
    inner = g[3:9, 3:9, 3:9]
    np.testing.assert_allclose(inner, 1.0, atol=1e-12)
    assert g.max() <= 1 + 1e-12


def test_translating_the_figure_leaves_the_feature_unchanged():
    a = _feature(_blob(3, at=(30, 28, 36)))
    b = _feature(_blob(3, at=(37, 23, 41)))
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)


def test_a_quarter_turn_of_the_frame_turns_the_cells_exactly_and_changes_the_feature():
    g = VoxelGrid((0.1, -0.2, 0.0), 0.03, _blob(4))
    f = _feature(g.occupancy)
    for k in (1, 2, 3):
        t = turn_grid(g, k).occupancy
        np.testing.assert_allclose(_feature(t), turn_occupancy(f, k), rtol=0, atol=1e-12)
        assert np.abs(turn_occupancy(f, k) - f).max() > 0.05  # world-aligned: it tells
    np.testing.assert_array_equal(turn_occupancy(turn_occupancy(f, 1), 3), f)


def test_describer_computes_it_only_when_used_or_asked():
    g = VoxelGrid((0.0, 0.0, 0.0), 1.75 / DIV, _blob(5))
    assert Describer(EstimatorConfig())(g).occupancy is None  # the paper's features
    o = Describer(EstimatorConfig(occupancy=2.0))(g)
    np.testing.assert_allclose(o.occupancy, _feature(g.occupancy), atol=1e-12)
    r = Describer(EstimatorConfig(), occupancy=True)(g, method="reference")
    np.testing.assert_allclose(r.occupancy, o.occupancy, atol=1e-12)
    with pytest.raises(Exception, match="occupancy and occupancy_components must be >= 0"):
        EstimatorConfig.from_dict({"occupancy": -1.0})


@pytest.mark.parametrize("components", [0, 16])
def test_occupancy_model_round_trips_and_paths_agree(bags, tmp_path, components):  # noqa: F811
    """A model with the occupancy histogram beside eq. 5 and the moments (all 1,728 cells, or
    a PCA of them): its regressor takes K + m + cells inputs, the histograms weigh
    ``occupancy`` times the rest over the training frames (before centring), the file predicts
    as the model in memory, the single-frame path (also with quarter-turn hypotheses) equals
    the batch path, and a file without its scale is refused by name."""
    from voxpose_core.carve import carve_bag

    cfg = EstimatorConfig(**SMALL, moments=1.0, moment_components=8, occupancy=2.0,
                          occupancy_components=components)
    est = train_from_bags([bags["a"], bags["b"]], cfg, log=lambda *a: None)
    K, m = cfg.n_components, components or N_FEATURES
    assert est.occupancy_map_.n_features_ == m
    assert est.regressor_.relevance_X_.shape[1] == K + 8 + m
    train = observe_bag(bags["a"], cfg).observations + observe_bag(bags["b"], cfg).observations
    X = est.feature_vectors(train)
    O = np.stack([o.occupancy for o in train])
    ratio = (est.occupancy_map_.scale_ * np.linalg.norm(O, axis=1).mean()
             / np.linalg.norm(X[:, :K + 8], axis=1).mean())
    assert abs(ratio - 2.0) < 1e-6
    # centred (and projected): the training frames' occupancy parts average to zero
    assert np.abs(X[:, K + 8:].mean(axis=0)).max() < 1e-6 * np.abs(X[:, K + 8:]).max()
    if components:  # the leading directions: most of the spread of the histograms is kept
        full = est.occupancy_map_.scale_ * (O - O.mean(axis=0))
        kept = (X[:, K + 8:] ** 2).sum() / (full ** 2).sum()
        assert 0.5 < kept <= 1 + 1e-6
    path = tmp_path / "m.npz"
    est.save(path)
    again = PoseEstimator.load(path)
    grids = carve_bag(str(bags["t"]))["grids"]
    for turns in (1, 2, 4):
        again.set_turns(turns)
        obs = observe_bag(bags["t"], cfg, turns=turns).observations
        a1, j1 = again.predict_observations(obs)
        if turns == 1:
            a0, j0 = est.predict_observations(obs)
            assert np.array_equal(a0, a1) and np.array_equal(j0, j1)
        for g, a in zip(grids[:4], a1):  # 1e-5 rad: float32 relevance-vector products
            np.testing.assert_allclose(again.predict(g)[0], a, rtol=0, atol=1e-5)
    # the reference path agrees with the fast one
    again.set_turns(1)
    np.testing.assert_allclose(again.predict(grids[0], method="reference")[0],
                               again.predict(grids[0])[0], rtol=0, atol=1e-5)
    bad = damaged_copy(path, tmp_path / "bad.npz", lambda a: a.pop("occupancy_scale"))
    with pytest.raises(ModelError, match="occupancy_scale"):
        PoseEstimator.load(bad)
    short = damaged_copy(path, tmp_path / "short.npz",
                         lambda a: a.update(occupancy_mean=a["occupancy_mean"][:-1]))
    with pytest.raises(ModelError, match="occupancy arrays disagree with its cells = 1728"):
        PoseEstimator.load(short)


def test_occupancy_changes_the_estimate_and_is_required(bags):  # noqa: F811
    """The histogram is an input the regressor uses (the same frames with it zeroed estimate
    otherwise), and frames described without it are refused clearly."""
    cfg = EstimatorConfig(**SMALL, occupancy=2.0)
    est = train_from_bags([bags["a"], bags["b"]], cfg, log=lambda *a: None)
    obs = observe_bag(bags["t"], cfg).observations
    a1, _ = est.predict_observations(obs)
    for o in obs:
        o.occupancy = np.zeros_like(o.occupancy)
    a2, _ = est.predict_observations(obs)
    assert np.abs(a1 - a2).max() > 1e-3
    bare = observe_bag(bags["t"], EstimatorConfig(**SMALL)).observations
    with pytest.raises(ValueError, match="occupancy histogram"):
        est.predict_observations(bare)
