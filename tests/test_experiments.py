"""The experiment harness's pure helpers (experiments/common.py): cache keys, the cache,
aggregation and the Table 1 columns. Fast: no bags, no models."""

import json

import numpy as np
import pytest

from experiments.common import (ANGLE_AXES, Cache, config_key, file_fingerprint,
                                frame_weighted_mean, joint_error, pct_worse, pooled,
                                source_fingerprint, stride_indices, table1_row)
from voxpose_core.metrics import mean_rms_deg
from voxpose_core.names import ANGLE_NAMES


def test_config_key_stable_and_order_free():
    a = {"n_r": 4, "r_max_factor": 1 / 3, "div": (4, 5, 10)}
    b = {"div": [4, 5, 10], "r_max_factor": 1 / 3, "n_r": 4}  # other order, list for tuple
    assert config_key(a) == config_key(b)
    assert config_key(a, "x") != config_key("x", a)  # part order matters
    assert config_key(dict(a, n_r=5)) != config_key(a)
    assert config_key({"k": np.int64(3)}) == config_key({"k": 3})
    assert len(config_key(a)) == 16 and config_key(a, length=8) == config_key(a)[:8]


def test_file_and_source_fingerprints(tmp_path):
    p = tmp_path / "a.py"
    p.write_text("x = 1\n")
    f1, s1 = file_fingerprint(p), source_fingerprint([p])
    assert f1["name"] == "a.py" and f1["size"] == 6
    p.write_text("x = 22\n")
    assert file_fingerprint(p) != f1
    assert source_fingerprint([p]) != s1


def test_cache_json_or_computes_once(tmp_path):
    c = Cache(tmp_path / "cache")
    calls = []

    def compute():
        calls.append(1)
        return {"v": np.float64(1.5), "t": (1, 2)}

    k = config_key("x")
    assert c.json_or("res", k, compute) == {"v": 1.5, "t": [1, 2]}
    assert c.json_or("res", k, compute) == {"v": 1.5, "t": [1, 2]}
    assert len(calls) == 1 and c.hits == 1 and c.misses == 1
    assert json.loads(c.path("res", k, "json").read_text())["v"] == 1.5
    assert not list((tmp_path / "cache" / "res").glob("*.partial"))


def _metrics(frames, value, heading):
    per = {n: value for n in ANGLE_NAMES}
    return {"frames": frames, "mean_rms_deg": value, "heading_rms_deg": heading,
            "per_joint_rms_deg": per, "mpjpe_mm": 10.0 * value}


def test_frame_weighted_mean():
    m = frame_weighted_mean([_metrics(100, 2.0, 1.0), _metrics(300, 6.0, 5.0)])
    assert m["frames"] == 400
    assert m["mean_rms_deg"] == pytest.approx(5.0)
    assert m["heading_rms_deg"] == pytest.approx(4.0)
    assert m["mpjpe_mm"] == pytest.approx(50.0)
    assert m["per_joint_rms_deg"]["left_hip_x"] == pytest.approx(5.0)
    with pytest.raises(ValueError):
        frame_weighted_mean([])


def test_pooled_is_rms_over_all_frames():
    rng = np.random.default_rng(0)
    true = rng.uniform(-1, 1, (30, 42))
    est = true + np.radians(rng.normal(0, 3, (30, 42)))
    parts = [{"est": est[:10], "true": true[:10]}, {"est": est[10:], "true": true[10:]}]
    got = pooled(parts, lambda e, t, ej, tj: (mean_rms_deg(e, t), ej))
    assert got[0] == pytest.approx(mean_rms_deg(est, true))
    assert got[1] is None  # no joints in the parts


def test_table1_columns():
    per = {n: 1.0 for n in ANGLE_NAMES}
    per.update({f"left_shoulder_{a}": v for a, v in zip(ANGLE_AXES, (3.0, 6.0, 9.0))})
    m = {"frames": 5, "mean_rms_deg": 2.0, "heading_rms_deg": 7.0, "per_joint_rms_deg": per,
         "mpjpe_mm": 80.0}
    r = table1_row(m)
    assert r["left_shoulder"] == pytest.approx(6.0) == joint_error(per, "left_shoulder")
    assert r["right_hip"] == pytest.approx(1.0)
    assert (r["full_body"], r["heading"], r["frames"]) == (2.0, 7.0, 5)


def test_pct_worse_and_strides():
    assert pct_worse(11.5, 10.0) == pytest.approx(15.0)
    assert pct_worse(9.0, 10.0) == pytest.approx(-10.0)
    assert stride_indices(10, 4).tolist() == [0, 4, 8]
    assert stride_indices(10, 4, 1).tolist() == [1, 5, 9]
    with pytest.raises(ValueError):
        stride_indices(10, 0)


def test_obs_cache_keeps_the_turned_descriptors(tmp_path):
    """experiments.run's observation cache with ``turns`` in the descriptor settings stores the
    quarter-turn hypotheses' descriptors, and predictions from the cache equal predictions from
    the grids (the harness's ``turns`` variants rest on this)."""
    from pathlib import Path

    from experiments.run import DESC_FIELDS, grids_job, load_grids, load_obs, obs_job
    from voxpose_core.pipeline import PoseEstimator

    bag = str(Path(__file__).resolve().parents[1] / "bags" / "demo_09_12.mcap")
    est = PoseEstimator.load().set_turns(2)
    cfg = est.config  # the bundled model's descriptor settings (its basis voxels, its bins)
    desc = dict({k: getattr(cfg, k) for k in DESC_FIELDS}, turns=2)
    carve = {"divisions": 60.0, "min_views": None, "blank": None}
    path = obs_job((bag, carve, 50, desc, str(tmp_path)))
    d = load_obs(path)
    assert len(d["obs"]) == 6 and all(len(o.turned) == 1 for o in d["obs"])
    a_cache, _ = est.predict_observations(d["obs"])
    grids, _ = load_grids(grids_job((bag, carve, 50, str(tmp_path))))
    for g, a in zip(grids, a_cache):  # the cache holds float32 descriptors: near, not equal
        np.testing.assert_allclose(est.predict_angles(g)[0], a, atol=2e-3)
    plain = load_obs(obs_job((bag, carve, 50, {k: desc[k] for k in DESC_FIELDS}, str(tmp_path))))
    assert all(o.turned == () for o in plain["obs"])


def test_mirror_angles_reflect_the_skeleton():
    """experiments.bounds.mirror_angles: forward kinematics of the mirrored angles is the
    reflection (left and right swapped) of the original's joints, to within the canonical
    template's own left-right asymmetry, and mirroring twice is the identity."""
    from experiments.bounds import mirror_angles
    from voxpose_core.motion import from_angles, load_motion, mocap_path
    from voxpose_core.names import JOINT_NAMES
    from voxpose_core.retarget import canonical_template

    A = load_motion(mocap_path("07_01"), fps=30).angles()[:40]
    root = np.tile([0.3, 0.2, 1.0], (len(A), 1))
    tpl = canonical_template()
    P = from_angles(A, root_position=root, skeleton=tpl, height=1.75).joint_positions()
    root_m = root * [1.0, -1.0, 1.0]  # world y is the body's lateral axis at heading 0
    Pm = from_angles(mirror_angles(A), root_position=root_m, skeleton=tpl,
                     height=1.75).joint_positions()
    J = list(JOINT_NAMES)
    swap = [J.index(j.replace("left", "@").replace("right", "left").replace("@", "right"))
            for j in J]
    reflected = Pm[:, swap] * [1.0, -1.0, 1.0]
    assert np.abs(reflected - P).max() < 0.04  # m; a wrong sign or axis is off by 0.6 m or more
    wrong = Pm[:, swap] * [-1.0, 1.0, 1.0]
    assert np.abs(wrong - P).max() > 0.3
    np.testing.assert_array_equal(mirror_angles(mirror_angles(A)), A)


def test_convex_fit_blends_the_nearest_poses():
    """experiments.bounds.convex_fit: with K = 1 it is the nearest training pose; a test pose
    halfway between two training poses (one of them across the +-pi seam) is recovered exactly
    with K = 2 though neither alone is close; more neighbours never fit worse; the heading is
    left as the test pose's own."""
    from experiments.bounds import convex_fit, nearest_pose
    from voxpose_core.names import HEADING_INDEX

    rng = np.random.default_rng(3)
    train = rng.uniform(-np.pi, np.pi, (200, 42))
    a, b = train[10].copy(), train[11].copy()
    a[5], b[5] = np.pi - 0.1, -np.pi + 0.1  # the midpoint is pi, the short way round
    train[10], train[11] = a, b
    mid = np.angle(np.exp(1j * (a + 0.5 * np.angle(np.exp(1j * (b - a))))))
    test = np.vstack([mid, rng.uniform(-np.pi, np.pi, (30, 42))])
    test[:, HEADING_INDEX] = 0.25
    one = convex_fit(test, train, 1)
    nn = nearest_pose(test, train)
    keep = np.arange(42) != HEADING_INDEX
    # (row 0 is equally near two training poses: either is its nearest)
    np.testing.assert_allclose(np.angle(np.exp(1j * (one[1:, keep] - train[nn[1:]][:, keep]))),
                               0, atol=1e-6)
    two = convex_fit(test[:1], train, 2)
    assert abs(np.angle(np.exp(1j * (two[0, 5] - np.pi)))) < 1e-6
    np.testing.assert_allclose(np.angle(np.exp(1j * (two[0, keep] - mid[keep]))), 0, atol=1e-5)
    assert mean_rms_deg(one[:1], test[:1]) > 10  # neither neighbour alone is close
    errs = [mean_rms_deg(convex_fit(test, train, k), test) for k in (1, 3, 10)]
    assert errs[0] >= errs[1] >= errs[2]
    assert np.all(convex_fit(test, train, 3)[:, HEADING_INDEX] == 0.25)


def test_filter_angles_across_the_wrap():
    """experiments.smoothing.filter_angles: a heading that turns through +-180 degrees is
    filtered in time, not torn at the wrap; noise shrinks; the output stays in (-pi, pi]."""
    from experiments.smoothing import butterworth, ema, filter_angles, gaussian

    t = np.arange(300) / 30.0
    true = np.angle(np.exp(1j * (1.0 * t)))[:, None]  # a turn of 1 rad/s: wraps twice
    rng = np.random.default_rng(0)
    noisy = np.angle(np.exp(1j * (true + rng.normal(0, 0.1, true.shape))))

    def err(a):
        return float(np.sqrt(np.mean(np.angle(np.exp(1j * (a - true))) ** 2)))

    for fn, gain in ((gaussian(2.0), 0.7), (butterworth(6.0), 0.8), (ema(0.5), 0.9)):  # EMA lags
        out = filter_angles(noisy, fn)
        assert np.all(np.abs(out) <= np.pi)
        assert err(out) < gain * err(noisy)  # a tear at the wrap would add ~pi somewhere


def test_dropout_carves():
    """experiments.dropout.dropout_carves: k dead cameras per bag (alternating for a range),
    distinct, inside the rig, carved k-of-n from the rest; seeded; impossible counts refused."""
    from experiments.dropout import dropout_carves

    c = dropout_carves(40, 6, "1-2", seed=3)
    assert [len(d["dead"]) for d in c[:4]] == [1, 2, 1, 2]
    for d in c:
        assert len(set(d["dead"])) == len(d["dead"]) and all(0 <= k < 6 for k in d["dead"])
        assert d["min_views"] == 6 - len(d["dead"])
    assert len({tuple(d["dead"]) for d in c if len(d["dead"]) == 2}) > 5  # varied pairs
    assert dropout_carves(40, 6, "1-2", seed=3) == c
    with pytest.raises(ValueError, match="between 1 and 5"):
        dropout_carves(3, 6, "6", seed=0)
