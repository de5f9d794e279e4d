"""The second stage: pose-indexed hull features and the refiner (voxpose_core/refine.py)."""

import numpy as np
import pytest

from voxpose_core.errors import ModelError
from voxpose_core.grid import VoxelGrid
from voxpose_core.metrics import mean_rms_deg
from voxpose_core.motion import bvh_to_world_points
from voxpose_core.pipeline import EstimatorConfig, PoseEstimator, observe_bag, train_from_bags
from voxpose_core.refine import (BONES, CLIP, FRACTIONS, CompactHull, HullDistance,
                                 PoseIndexedPoints, PoseRefiner, refinement_pairs)
from voxpose_core.retarget import canonical_template
from voxpose_core.rig import circular_rig
from voxpose_core.synth import resolve_bvh, synthesize

SMALL = dict(n_components=12, n_latent=3, mppca_max_iter=15, max_descriptors=20000,
             em_samples=20000, width_factors=(1.0,), max_train_frames=400)


@pytest.fixture(scope="module")
def sampler():
    return PoseIndexedPoints(canonical_template())


def test_bone_points_lie_on_the_bones_of_any_pose(sampler):
    """Every bone's axial points are a + t (b - a) of its two joints, whatever the pose: the
    frame each bone is laid out in (its end's parent) is rigid with both ends."""
    rng = np.random.default_rng(1)
    F = 5
    angles = rng.uniform(-0.8, 0.8, (F, 42))
    root = rng.uniform(-1, 1, (F, 3))
    heights = rng.uniform(1.5, 2.0, F)
    pts = sampler.points(angles, root, heights).reshape(F, len(BONES), len(FRACTIONS), -1, 3)
    pos, _ = sampler.chain.transforms_bvh(angles, root, heights)
    scale = (heights / sampler.chain.unit)[:, None]
    for k, (a, b) in enumerate(zip(sampler.a, sampler.b)):
        pa = bvh_to_world_points(pos[a]) * scale
        pb = bvh_to_world_points(pos[b]) * scale
        for i, t in enumerate(FRACTIONS):
            np.testing.assert_allclose(pts[:, k, i, 0], pa + t * (pb - pa), atol=1e-9)
    # the rings turn with the bone: their points stay at their radius from the axis
    ring = pts[:, 2, 2, 1:9] - pts[:, 2, 2, :1]   # the left upper arm's first ring
    r = np.linalg.norm(ring, axis=-1)
    np.testing.assert_allclose(r, np.broadcast_to(0.03 * heights[:, None], r.shape), rtol=1e-9)


def ball_grid(radius_vox=10.0, n=40, l=0.02):
    c = (n - 1) / 2
    ijk = np.indices((n, n, n)).reshape(3, -1).T
    occ = (np.linalg.norm(ijk - c, axis=1) <= radius_vox).reshape(n, n, n)
    return VoxelGrid(np.array([0.1, -0.2, 0.3]), l, occ), c


def test_hull_distance_of_a_ball_is_its_signed_radial_distance():
    grid, c = ball_grid()
    rng = np.random.default_rng(2)
    u = rng.normal(size=(400, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    rho = rng.uniform(0, 20, 400)
    centre = grid.origin + c * grid.voxel_size
    pts = centre + (rho[:, None] * grid.voxel_size) * u
    d = HullDistance(grid)(pts)
    expect = np.clip(rho - 10.0, -CLIP, CLIP)
    # within 1.5 voxels of the analytic distance (the boundary voxels' centres lie up to about
    # a voxel inside the sphere), the sign exact away from the surface, the truncation exact
    assert np.max(np.abs(d - expect)) < 1.5
    assert np.mean(np.abs(d - expect)) < 0.6
    far = np.abs(rho - 10.0) > 1.0
    assert np.all(np.sign(d[far]) == np.sign(rho[far] - 10.0))
    assert np.all(d[rho > 17.0] == CLIP) and np.all(d[rho < 3.0] == -CLIP)
    # the compact hull of the grid gives the same distances
    np.testing.assert_array_equal(HullDistance(CompactHull.of(grid))(pts), d)


def test_compact_hull_keeps_the_occupied_box_exactly():
    grid, _ = ball_grid(radius_vox=7.5, n=30)
    h = CompactHull.of(grid)
    idx = np.argwhere(grid.occupancy)
    lo, hi = idx.min(0), idx.max(0) + 1
    assert h.shape == tuple(hi - lo) and h.bits.nbytes == -(-np.prod(hi - lo) // 8)
    np.testing.assert_array_equal(h.occupancy, grid.occupancy[lo[0]:hi[0], lo[1]:hi[1],
                                                              lo[2]:hi[2]])
    np.testing.assert_allclose(h.origin, grid.index_to_world(lo))
    empty = CompactHull.of(VoxelGrid(np.zeros(3), 0.02, np.zeros((4, 4, 4), bool)))
    assert np.all(HullDistance(empty)(np.zeros((3, 3))) == CLIP)


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    d = tmp_path_factory.mktemp("refine")
    rig = circular_rig(n=6)
    out = {}
    for name, trial, frames, yaw in (("a", "07_01", (0, 60), 0.0), ("b", "09_01", (0, 60), 120.0),
                                     ("t", "07_02", (0, 30), 45.0)):
        p = d / f"{name}.mcap"
        synthesize(resolve_bvh(trial), p, rig, frames=frames, yaw_deg=yaw, progress=False)
        out[name] = p
    return out


def test_refiner_corrects_perturbed_poses_of_unseen_frames(bags, sampler):
    """Trained on perturbed true poses of two trials (8 degrees per angle, 3 cm on the root),
    the refiner moves perturbed poses of a third trial's frames back towards the truth: the
    joints (what the hull shows) by more than a quarter, the trunk's pitch and roll (which a
    hull shows plainly) by more than a third. Twists about a limb's own axis barely change its
    hull, so the mean over all 42 angles moves less (7.97 -> 7.45 degrees, measured)."""
    cfg = EstimatorConfig(**SMALL)
    rng = np.random.default_rng(3)
    est = PoseEstimator(cfg)

    def data(name, n):
        b = observe_bag(bags[name], cfg, hulls=True)
        hulls = [o.hull for o in b.observations]
        h = np.array([o.height for o in b.observations])
        a, r = b.gt_angles, b.gt_joints[:, 0]
        pa = a + rng.normal(0, np.radians(8), a.shape)
        X, Y = refinement_pairs(hulls, sampler, a, r, h, pa, r, n, 8.0, 0.03, rng)
        rep = lambda v: np.repeat(v, n + 1, axis=0)
        return X, Y, rep(a), rep(r), rep(h)

    (X1, Y1, *_), (X2, Y2, *_) = data("a", 4), data("b", 4)
    ref = PoseRefiner(n_components=64, max_candidates=800).fit(np.concatenate([X1, X2]),
                                                               np.concatenate([Y1, Y2]))
    Xt, Yt, A, R, H = data("t", 1)
    D = ref.predict(Xt)
    start_a, start_r = A - Yt[:, :42], R - Yt[:, 42:] * H[:, None]
    truth = est.joint_positions(A, R, H)
    before = np.linalg.norm(est.joint_positions(start_a, start_r, H) - truth, axis=-1).mean()
    after = np.linalg.norm(est.joint_positions(start_a + D[:, :42], start_r + D[:, 42:]
                                               * H[:, None], H) - truth, axis=-1).mean()
    assert after < 0.75 * before, (before, after)
    rms = lambda e: np.sqrt(np.mean(e ** 2, axis=0))
    trunk = [0, 2]  # torso_x (pitch), torso_z (roll)
    assert np.all(rms(Yt[:, trunk] - D[:, trunk]) < 0.67 * rms(Yt[:, trunk]))


@pytest.fixture(scope="module")
def refined_model(bags, tmp_path_factory):
    cfg = EstimatorConfig(**SMALL, refine=True, refine_components=32, refine_candidates=400,
                          refine_perturbations=2)
    est = train_from_bags([bags["a"], bags["b"]], cfg, log=lambda *a: None)
    path = tmp_path_factory.mktemp("refined") / "m.npz"
    est.save(path)
    return est, path


def test_refined_model_round_trips_and_paths_agree(refined_model, bags):
    est, path = refined_model
    assert est.refine and est.refiner_.basis_.shape == (sampler_points(), 32)
    again = PoseEstimator.load(path)
    assert again.refine
    b = observe_bag(bags["t"], est.config)          # the model's config keeps the hulls
    assert all(o.hull is not None for o in b.observations)
    a1, j1 = est.predict_observations(b.observations)
    a2, j2 = again.predict_observations(b.observations)
    np.testing.assert_allclose(a2, a1, atol=1e-9)
    np.testing.assert_allclose(j2, j1, atol=1e-9)
    # the single-frame path (the live node's) gives the batch path's result
    from voxpose_core.bag import BagReader
    from voxpose_core.carve import AdaptiveCarver
    from voxpose_core.rig import capture_volume

    reader = BagReader(str(bags["t"]))
    rig = reader.rig()
    carver = AdaptiveCarver(list(rig), capture_volume(rig), divisions=est.config.divisions)
    for k, fr in enumerate(reader.frames()):
        if k % 10:
            continue
        grid = carver.carve([fr.silhouettes[c.name] for c in rig])
        a, j = again.predict(grid)
        np.testing.assert_allclose(a, a1[k], atol=1e-6)  # float32 features: round-off
        np.testing.assert_allclose(j, j1[k], atol=1e-6)
    # switched off, the first stage alone: a different estimate
    again.set_refine(False)
    a3, _ = again.predict_observations(b.observations)
    assert not np.allclose(a3, a1)
    assert mean_rms_deg(a1, b.gt_angles) < 60 and mean_rms_deg(a3, b.gt_angles) < 60


def sampler_points():
    return PoseIndexedPoints(canonical_template()).n_points


def test_damaged_refiner_arrays_are_refused(refined_model, tmp_path):
    _, path = refined_model
    z = dict(np.load(path, allow_pickle=False))
    missing = tmp_path / "missing.npz"
    np.savez(missing, **{k: v for k, v in z.items() if k != "refine_basis"})
    with pytest.raises(ModelError, match="missing.npz.*refine_basis"):
        PoseEstimator.load(missing)
    short = tmp_path / "short.npz"
    np.savez(short, **{**z, "refine_mean": z["refine_mean"][:-1]})
    with pytest.raises(ModelError, match="short.npz.*hull features"):
        PoseEstimator.load(short)
    nan = tmp_path / "nan.npz"
    np.savez(nan, **{**z, "refine_mvrvm_weights": z["refine_mvrvm_weights"] * np.nan})
    with pytest.raises(ModelError, match="nan.npz"):
        PoseEstimator.load(nan)


def test_observations_without_hulls_are_refused_by_a_refining_model(refined_model, bags):
    from voxpose_core.errors import VoxposeError

    est, _ = refined_model
    obs = observe_bag(bags["t"], est.config, hulls=False).observations
    with pytest.raises(VoxposeError, match="hulls"):
        est.predict_observations(obs)


def test_evaluate_command_refines_unless_told_never(refined_model, bags, capsys):
    import json

    from voxpose_core.cli import main

    _, path = refined_model
    out = {}
    for policy in ("auto", "never"):
        assert main(["evaluate", "--model", str(path), "--bag", str(bags["t"]), "--json",
                     "--refine", policy]) == 0
        out[policy] = json.loads(capsys.readouterr().out)
    est = PoseEstimator.load(path)
    b = observe_bag(bags["t"], est.config)
    a, _ = est.predict_observations(b.observations)
    assert out["auto"]["mean_rms_deg"] == pytest.approx(mean_rms_deg(a, b.gt_angles), abs=1e-9)
    a, _ = est.set_refine(False).predict_observations(b.observations)
    assert out["never"]["mean_rms_deg"] == pytest.approx(mean_rms_deg(a, b.gt_angles), abs=1e-9)
    assert out["auto"]["mean_rms_deg"] != out["never"]["mean_rms_deg"]


def test_cross_fitted_first_stage_estimates_never_see_their_own_trial(refined_model, bags):
    """``refine_folds``: each training trial's frames are estimated by a regressor fitted
    without it. Changing a trial's own targets leaves its estimates exactly as they were, the
    other trial's move; and the estimates err more than the model's in-sample ones, as on
    frames it has not seen (what the refiner meets at test time)."""
    from voxpose_core.errors import VoxposeError

    est, _ = refined_model
    obs, A, R, G = [], [], [], []
    for g, name in enumerate(("a", "b")):
        b = observe_bag(bags[name], est.config)
        obs += b.observations
        A.append(b.gt_angles)
        R.append(b.gt_joints[:, 0])
        G.append(np.full(len(b.observations), g))
    A, R, G = np.concatenate(A), np.concatenate(R), np.concatenate(G)
    X = est.feature_vectors(obs)
    Y = est._targets(A, obs, R)
    est.config.refine_folds = 2
    try:
        quiet = lambda *a: None
        a1, r1, s1 = est._first_stage_estimates(X, Y, obs, A, G, quiet)
        Y2 = Y.copy()
        Y2[G == 0] += np.random.default_rng(4).normal(0, 1.0, Y2[G == 0].shape)
        a2, r2, s2 = est._first_stage_estimates(X, Y2, obs, A, G, quiet)
        with pytest.raises(VoxposeError, match="refine_folds 3: only 2 training trials"):
            est.config.refine_folds = 3
            est._first_stage_estimates(X, Y, obs, A, G, quiet)
    finally:
        est.config.refine_folds = 0
    np.testing.assert_array_equal(a2[G == 0], a1[G == 0])
    np.testing.assert_array_equal(r2[G == 0], r1[G == 0])
    assert not np.allclose(a2[G == 1], a1[G == 1])
    np.testing.assert_array_equal(s1, est._pose_of(X[None], obs)[2])  # heights: the grids'
    inside, _, _ = est._pose_of(X[None], obs)
    assert mean_rms_deg(a1, A) > 1.2 * mean_rms_deg(inside, A), (mean_rms_deg(a1, A),
                                                                 mean_rms_deg(inside, A))
    with pytest.raises(VoxposeError, match="refine_folds 0 or at least 2"):
        EstimatorConfig.from_dict({"refine_folds": 1})
