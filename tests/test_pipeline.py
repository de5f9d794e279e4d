"""The estimator pipeline: training from bags, model files, estimate/evaluate commands."""

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from voxpose_core import names
from voxpose_core.bag import BagReader
from voxpose_core.cli import main
from voxpose_core.errors import ModelError
from voxpose_core.pipeline import (EstimatorConfig, PoseEstimator, observe_bag,
                                   train_from_bags)
from voxpose_core.rig import circular_rig
from voxpose_core.synth import resolve_bvh, synthesize

SMALL = dict(n_components=12, n_latent=3, mppca_max_iter=15, max_descriptors=20000,
             em_samples=20000, width_factors=(1.0,), max_train_frames=400)


def damaged_copy(path, out, edit):
    """A copy of model file ``path`` at ``out`` whose arrays ``edit(arrays)`` changed in place."""
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    edit(arrays)
    np.savez(out, **arrays)
    return out


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    d = tmp_path_factory.mktemp("pipe")
    rig = circular_rig(n=6)
    out = {}
    for name, trial, frames, yaw in (("a", "07_01", (0, 40), 0.0), ("b", "07_02", (0, 40), 90.0),
                                     ("t", "07_03", (0, 15), 0.0)):
        p = d / f"{name}.mcap"
        synthesize(resolve_bvh(trial), p, rig, frames=frames, yaw_deg=yaw, progress=False)
        out[name] = p
    return out


@pytest.fixture(scope="module")
def model(bags, tmp_path_factory):
    cfg = EstimatorConfig(**SMALL)
    est = train_from_bags([bags["a"], bags["b"]], cfg, log=lambda *a: None)
    path = tmp_path_factory.mktemp("model") / "m.npz"
    est.save(path)
    return est, path


def test_observations_follow_the_paper(bags):
    b = observe_bag(bags["t"], EstimatorConfig())
    assert len(b.observations) == 15 and b.gt_angles.shape == (15, 42)
    for o in b.observations:
        assert o.descriptors.shape[1] == 200          # 4 x 5 x 10 bins
        assert 150 <= len(o.descriptors) <= 250       # about 200 basis voxels
        assert 1.6 < o.height < 1.8                   # h = 60 l for a 1.75 m subject


def test_model_round_trip_predicts_identically(model, bags):
    est, path = model
    again = PoseEstimator.load(path)
    obs = observe_bag(bags["t"], est.config).observations
    a1, j1 = est.predict_observations(obs)
    a2, j2 = again.predict_observations(obs)
    np.testing.assert_allclose(a2, a1, atol=1e-10)
    np.testing.assert_allclose(j2, j1, atol=1e-10)
    assert a1.shape == (15, 42) and j1.shape == (15, 14, 3)


def test_training_fits_the_training_frames(model, bags):
    """On its own training frames the regressor is far better than predicting the mean pose."""
    from voxpose_core.metrics import mean_rms_deg

    est, _ = model
    b = observe_bag(bags["a"], est.config)
    a, j = est.predict_observations(b.observations)
    err = mean_rms_deg(a, b.gt_angles)
    mean_pose = np.repeat(b.gt_angles.mean(0, keepdims=True), len(a), axis=0)
    assert err < 0.6 * mean_rms_deg(mean_pose, b.gt_angles)
    # The root is placed from the voxels: joints land near the truth.
    assert np.median(np.linalg.norm(j - b.gt_joints, axis=-1)) < 0.15


def test_corrupt_wrong_version_and_missing_arrays_are_refused(model, tmp_path):
    _, path = model
    raw = path.read_bytes()
    bad = tmp_path / "trunc.npz"
    bad.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ModelError, match="trunc.npz"):
        PoseEstimator.load(bad)

    z = dict(np.load(path, allow_pickle=False))
    v2 = tmp_path / "v2.npz"
    np.savez(v2, **{**z, "version": np.array(99)})
    with pytest.raises(ModelError, match="version 99"):
        PoseEstimator.load(v2)

    missing = tmp_path / "missing.npz"
    np.savez(missing, **{k: v for k, v in z.items() if k != "mppca_loadings"})
    with pytest.raises(ModelError, match="mppca_loadings"):
        PoseEstimator.load(missing)

    # A pickled object array is never loaded (no code execution from model files).
    evil = tmp_path / "evil.npz"
    np.savez(evil, **{**z, "config_json": np.array([{"x": 1}], dtype=object)})
    with pytest.raises(ModelError, match="evil.npz"):
        PoseEstimator.load(evil)

    not_zip = tmp_path / "x.npz"
    not_zip.write_text("hello")
    with pytest.raises(ModelError, match="x.npz"):
        PoseEstimator.load(not_zip)


def test_estimate_and_evaluate_commands(model, bags, tmp_path, capsys):
    _, path = model
    out = tmp_path / "out.mcap"
    assert main(["estimate", "--model", str(path), "--bag", str(bags["t"]), "--out", str(out)]) == 0
    r = BagReader(str(out), require_rig=False)
    stamps, angles = r.joint_states(names.JOINT_STATES_TOPIC)
    gt_stamps, _ = BagReader(str(bags["t"])).joint_states(names.GT_JOINT_STATES_TOPIC)
    np.testing.assert_array_equal(stamps, gt_stamps)  # one estimate per frame, same stamp
    capsys.readouterr()
    assert main(["evaluate", "--model", str(path), "--bag", str(bags["t"]), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert set(res) == {"frames", "mean_rms_deg", "per_joint_rms_deg", "heading_rms_deg",
                        "torso_rotation_rms_deg", "mpjpe_mm", "fps"}
    assert res["frames"] == 15 and len(res["per_joint_rms_deg"]) == 42
    assert 0 < res["mean_rms_deg"] < 45


def test_bad_model_is_one_line_error(bags, tmp_path, capsys):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"PK\x03\x04garbage")
    rc = main(["evaluate", "--model", str(bad), "--bag", str(bags["t"])])
    err = capsys.readouterr().err
    assert rc == 2 and "bad.npz" in err and "Traceback" not in err


def test_config_refuses_unknown_parameters():
    from voxpose_core.errors import VoxposeError

    with pytest.raises(VoxposeError, match="n_clusterz"):
        EstimatorConfig.from_dict({"n_clusterz": 3})
    with pytest.raises(VoxposeError, match="features"):
        EstimatorConfig.from_dict({"features": "deep"})


def test_fast_paths_equal_the_reference_on_the_bundled_model(bags):
    """Single-frame predict (fast 3DSC, fused eq. 5, cached FK) equals the reference paths."""
    from voxpose_core.carve import carve_bag

    est = PoseEstimator.load()  # voxpose_core/data/models/default.npz
    grids = carve_bag(str(bags["t"]))["grids"]
    for g in grids[::3]:
        fast, ref = est.describer(g), est.describer(g, method="reference")
        np.testing.assert_allclose(fast.descriptors, ref.descriptors, rtol=1e-9, atol=0)
        np.testing.assert_allclose(fast.centroid, ref.centroid, rtol=0, atol=1e-12)
        x = est.features_.transform_set(fast.descriptors)
        x_ref = est.features_.transform_sets(ref.descriptors, np.zeros(len(ref.descriptors), int),
                                             n_frames=1, method="reference")[0]
        np.testing.assert_allclose(x, x_ref, rtol=0, atol=1e-6)
        a, j = est.predict(g)
        a_ref, j_ref = est.predict(g, method="reference")
        # 1e-5 rad: the relevance vectors' float32 products (mvrvm.design) round per path
        np.testing.assert_allclose(a, a_ref, rtol=0, atol=1e-5)
        np.testing.assert_allclose(j, j_ref, rtol=0, atol=1e-6)
        from voxpose_core.refine import CompactHull

        ref.hull = CompactHull.of(g)  # the bundled model's second stage reads the hull
        a_batch, j_batch = est.predict_observations([ref])
        np.testing.assert_allclose(a, a_batch[0], rtol=0, atol=1e-5)
    # the basis described in blocks on threads (the live node's default): the same bit for bit
    threaded = PoseEstimator.load().set_threads(3)
    for g in grids[::7]:
        assert np.array_equal(threaded.describer(g).descriptors, est.describer(g).descriptors)
        a, j = threaded.predict(g)
        a1, j1 = est.predict(g)
        assert np.array_equal(a, a1) and np.array_equal(j, j1)
    threaded.set_threads(1)
    assert threaded.describer.pool is None
    with pytest.raises(ValueError, match="threads"):
        threaded.set_threads(0)
    # batch FK with heights that group (within 1e-6 m) and that do not
    rng = np.random.default_rng(0)
    angles = rng.uniform(-2.5, 2.5, size=(40, 42))
    root = rng.normal(size=(40, 3))
    heights = 1.7 + rng.choice([0.0, 4e-7, 3e-6, 0.05], size=40)
    np.testing.assert_allclose(est.joint_positions(angles, root, heights),
                               est.joint_positions(angles, root, heights, method="reference"),
                               rtol=0, atol=1e-9)


# ---------------------------------------------------------------------- quarter turns
def test_half_turn_rolls_the_azimuth_bins_exactly(bags):
    """The frame turned 180 degrees about z, described at the turned basis voxels, is the
    frame's descriptors with the azimuth axis rolled by n_a / 2 (what turns=2 uses)."""
    from voxpose_core.carve import carve_bag
    from voxpose_core.pipeline import turn_descriptors, turn_grid
    from voxpose_core.surface import basis_voxels, surface_voxels

    est = PoseEstimator.load()
    sc = est.describer.sc
    for g in carve_bag(str(bags["t"]))["grids"][::5]:
        l, h = g.voxel_size, 60 * g.voxel_size
        surf = surface_voxels(g.occupancy)
        basis = basis_voxels(surf, n=200)
        t_surf, t_basis = (np.column_stack([g.shape[0] - 1 - v[:, 0], g.shape[1] - 1 - v[:, 1],
                                            v[:, 2]]) for v in (surf, basis))
        want = sc.describe(t_surf, t_basis, l, h)
        np.testing.assert_allclose(turn_descriptors(sc.describe(surf, basis, l, h), 2, 10), want,
                                   rtol=1e-12, atol=1e-12)
        # and a quarter turn of the grid is a quarter turn of the surface
        q = surface_voxels(turn_grid(g, 1).occupancy)
        assert len(q) == len(surf)
    assert turn_descriptors(np.zeros((3, 200)), 1, 10) is None  # 90 deg is not a roll at n_a=10


def test_a_quarter_turn_of_the_frame_turns_the_estimated_heading(bags):
    """The regressor, shown the frame turned by k quarter turns (x towards y), estimates the
    heading k 90 degrees on: the sign that set_turns turns its hypotheses back by."""
    from voxpose_core.carve import carve_bag
    from voxpose_core.pipeline import turn_grid

    est = PoseEstimator.load()
    hi = names.HEADING_INDEX
    grids = carve_bag(str(bags["t"]))["grids"]
    for k in (1, 2, 3):
        d = [est.predict_angles(turn_grid(g, k))[0][hi] - est.predict_angles(g)[0][hi]
             for g in grids]
        d = np.degrees(np.angle(np.exp(1j * (np.array(d) - k * np.pi / 2))))
        assert np.median(np.abs(d)) < 20, (k, d)


@pytest.mark.parametrize("turns", [2, 4])
def test_turns_batch_path_equals_the_single_frame_path(bags, turns):
    from voxpose_core.carve import carve_bag

    est = PoseEstimator.load().set_turns(turns)
    assert est.turns == turns
    b = observe_bag(bags["t"], est.config, turns=turns)
    assert all(len(o.turned) == turns - 1 for o in b.observations)
    a_batch, j_batch = est.predict_observations(b.observations)
    grids = carve_bag(str(bags["t"]))["grids"]
    assert len(grids) == len(a_batch)
    for g, a, j in zip(grids, a_batch, j_batch):
        a1, j1 = est.predict(g)  # 1e-5 rad: float32 relevance-vector products, GEMV / GEMM
        np.testing.assert_allclose(a1, a, rtol=0, atol=1e-5)
        np.testing.assert_allclose(j1, j, rtol=0, atol=1e-5)  # metres
    one = PoseEstimator.load()
    a0, _ = one.predict_observations(observe_bag(bags["t"], one.config).observations)
    assert 0 < np.abs(np.angle(np.exp(1j * (a_batch - a0)))).max() < 1.0  # a change, not chaos


def test_turns_refused_when_not_a_lattice_symmetry(tmp_path, capsys):
    with pytest.raises(ValueError, match="turns"):
        PoseEstimator.load().set_turns(3)
    with pytest.raises(Exception, match="turns"):
        EstimatorConfig(turns=3).check()
    assert PoseEstimator.load().set_turns(0).turns == 1  # the bundled model's


def test_regressor_options_reach_the_mvrvm(bags):
    """mvrvm_rtol and mvrvm_max_candidates (the bundled model's: every frame in the likelihood,
    a subset of them as candidate centres) are what the fitted regressor used; they round-trip."""
    cfg = EstimatorConfig(**dict(SMALL, mvrvm_rtol=1e-5, mvrvm_max_candidates=30))
    est = train_from_bags([bags["a"], bags["b"]], cfg, log=lambda *a: None)
    R = est.regressor_
    assert R.rtol == 1e-5 and R.max_candidates == 30
    assert len(R.candidates_) == 30 < est.n_train_ == 80  # all 80 frames fitted, 30 candidates
    assert 0 < R.n_relevance_ <= 30
    cfg2 = EstimatorConfig.from_dict(json.loads(json.dumps(
        {k: v for k, v in vars(cfg).items()})))
    assert cfg2.mvrvm_rtol == 1e-5 and cfg2.mvrvm_max_candidates == 30


def test_bundled_default_was_trained_as_documented():
    """The bundled default carries experiments/default_model.yaml's settings (what `make model`
    trains it with), trained on the 24,952 frames of the 26 training trials each also turned
    7 times (docs/RESULTS.md)."""
    from voxpose_core.pipeline import load_config_file

    est = PoseEstimator.load()
    repo = Path(__file__).resolve().parents[1]
    assert est.config == load_config_file(repo / "experiments" / "default_model.yaml")
    assert est.n_train_ == 24952


@pytest.mark.parametrize("name", ["kmeans", "accurate"])
def test_bundled_alternative_models_load_and_estimate(bags, name):
    """The other bundled models (docs/RESULTS.md) are valid model files: k-means features, and
    the more accurate MPPCA model (10 latent dimensions, 200 basis voxels;
    experiments/accurate_model.yaml, whose settings it was trained with, on the default's
    24,952 frames)."""
    from voxpose_core.carve import carve_bag
    from voxpose_core.kmeans_features import KMeansFeatures
    from voxpose_core.mppca import MPPCA
    from voxpose_core.pipeline import DEFAULT_MODEL, load_config_file

    est = PoseEstimator.load(DEFAULT_MODEL.parent / f"{name}.npz")
    if name == "kmeans":
        assert isinstance(est.features_, KMeansFeatures) and est.config.features == "kmeans"
    else:
        assert isinstance(est.features_, MPPCA) and est.features_.n_latent == 10
        assert est.config.n_basis == 200 and est.n_train_ == 24952
        repo = Path(__file__).resolve().parents[1]
        assert est.config == load_config_file(repo / "experiments" / "accurate_model.yaml")
    g = carve_bag(str(bags["t"]))["grids"][0]
    angles, joints = est.predict(g)
    assert angles.shape == (42,) and joints.shape == (14, 3) and np.isfinite(joints).all()
    truth = next(iter(BagReader(str(bags["t"])).frames())).gt_joints
    assert np.mean(np.linalg.norm(joints - truth, axis=-1)) < 0.15  # metres, one frame


@pytest.mark.parametrize("components", [0, 8])
def test_moments_model_round_trips_and_paths_agree(bags, tmp_path, components):
    """A model with the MPPCA latent moments (MomentMap: all K q, or a PCA of them): its
    regressor takes K + m inputs, the file (moments and relevance vectors in float32)
    predicts exactly as the model in memory, the single-frame path equals the batch path, and
    a damaged moments array is refused by name."""
    from voxpose_core.carve import carve_bag

    cfg = EstimatorConfig(**SMALL, moments=1.0, moment_components=components)
    est = train_from_bags([bags["a"], bags["b"]], cfg, log=lambda *a: None)
    K, q = cfg.n_components, cfg.n_latent
    m = K * q if components == 0 else components
    assert est.moment_map_.n_features_ == K + m == est.regressor_.relevance_X_.shape[1]
    obs = observe_bag(bags["t"], cfg).observations
    X = est.feature_vectors(obs)
    # the moments part weighs like the responsibilities over the training frames, here
    # (test frames) within a factor of two
    ratio = np.linalg.norm(X[:, K:], axis=1).mean() / np.linalg.norm(X[:, :K], axis=1).mean()
    assert 0.5 < ratio < 2.0
    path = tmp_path / "m.npz"
    est.save(path)
    again = PoseEstimator.load(path)
    a1, j1 = est.predict_observations(obs)
    a2, j2 = again.predict_observations(obs)
    assert np.array_equal(a1, a2) and np.array_equal(j1, j2)
    grid = carve_bag(str(bags["t"]))["grids"][0]
    a3, _ = again.predict(grid)
    # the relevance vectors' products are float32 (mvrvm.design): one row (GEMV) and a batch
    # (GEMM) round apart, ~1e-6 rad
    np.testing.assert_allclose(a3, a1[0], rtol=0, atol=1e-5)
    bad = damaged_copy(path, tmp_path / "bad.npz",
                       lambda a: a.update(moments_mean=a["moments_mean"][:-1]))
    with pytest.raises(ModelError, match="moment arrays disagree"):
        PoseEstimator.load(bad)


def test_moments_need_mppca_features():
    from voxpose_core.errors import VoxposeError

    with pytest.raises(VoxposeError, match="moments are MPPCA statistics"):
        EstimatorConfig.from_dict({"features": "kmeans", "moments": 1.0})
    with pytest.raises(VoxposeError, match="moments and moment_components must be >= 0"):
        EstimatorConfig.from_dict({"moments": -1.0})


def test_stacking_for_training_holds_the_descriptors_once():
    """pipeline._stack(release=True), as fit uses it: the same array as a concatenation, and
    every frame's descriptors become a view of it (same values), so the training set's
    descriptors are not held twice."""
    from voxpose_core.pipeline import FrameObservation, _stack

    rng = np.random.default_rng(0)
    obs = [FrameObservation(rng.random((int(n), 7)), np.zeros(3), 1.75)
           for n in rng.integers(1, 9, 30)]
    copies = [o.descriptors.copy() for o in obs]
    ref, ref_idx = _stack(obs)
    desc, idx = _stack(obs, release=True)
    np.testing.assert_array_equal(desc, ref)
    np.testing.assert_array_equal(idx, ref_idx)
    for o, c, k in zip(obs, copies, range(len(obs))):
        assert np.shares_memory(o.descriptors, desc)
        np.testing.assert_array_equal(o.descriptors, c)
        np.testing.assert_array_equal(desc[idx == k], c)
