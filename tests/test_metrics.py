"""Tests of voxpose_core.metrics against hand-computed values and the contract's definitions."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from voxpose_core import metrics as M
from voxpose_core.names import ANGLE_NAMES, HEADING_INDEX

D = np.deg2rad


def test_wrapped_difference_across_the_seam():
    assert M.wrapped_abs_deg(D(179), D(-179)) == pytest.approx(2.0)
    assert M.wrapped_abs_deg(179, -179, degrees=True) == pytest.approx(2.0)
    assert M.wrapped_abs_deg(10, 350, degrees=True) == pytest.approx(20.0)
    assert M.wrapped_abs_deg(0, 180, degrees=True) == pytest.approx(180.0)
    # several turns apart still wraps (a raw decoder may leave 3*360 + 5)
    assert M.wrapped_abs_deg(3 * 360 + 5, 0, degrees=True) == pytest.approx(5.0)
    assert M.wrapped_abs_deg(30, 20, degrees=True) == pytest.approx(10.0)


def test_rotation_helpers_hand_values():
    v = np.array([1.0, 0.0, 0.0])
    assert np.allclose(M.rot_z(np.pi / 2) @ v, [0, 1, 0])
    assert np.allclose(M.rot_y(np.pi / 2) @ v, [0, 0, -1])
    assert np.allclose(M.rot_x(np.pi / 2) @ np.array([0, 1.0, 0]), [0, 0, 1])
    R = M.torso_matrix(D(20), D(30), D(40))
    assert np.allclose(R, M.rot_y(D(30)) @ M.rot_x(D(20)) @ M.rot_z(D(40)))
    assert np.allclose(R @ R.T, np.eye(3)) and np.linalg.det(R) == pytest.approx(1.0)


def _vec(torso=(0.0, 0.0, 0.0), rest=0.0):
    a = np.full(42, rest, dtype=float)
    a[[M.TORSO_X, M.TORSO_Y, M.TORSO_Z]] = torso
    return a


def test_equivalent_torso_triples_score_zero_after_canonicalisation():
    p, h, r = D(25.0), D(170.0), D(-60.0)
    true = _vec((p, h, r), rest=0.3)[None]
    # the other decomposition of the same rotation: (h + pi, pi - p, r + pi)
    alt = _vec((np.pi - p, h + np.pi, r + np.pi), rest=0.3)[None]
    assert np.allclose(M.torso_matrix(*alt[0, :3]), M.torso_matrix(*true[0, :3]))
    # raw per-angle difference is large...
    assert M.wrapped_abs_deg(alt[0, 0], true[0, 0]) == pytest.approx(130.0)
    # ...but after canonicalisation everything scores 0
    assert M.mean_rms_deg(alt, true) == pytest.approx(0.0, abs=1e-9)
    assert M.heading_rms_deg(alt, true) == pytest.approx(0.0, abs=1e-9)
    assert M.torso_rotation_rms_deg(alt, true) == pytest.approx(0.0, abs=1e-5)
    c = M.canonical_torso(alt)
    assert np.allclose(c, true)


@settings(max_examples=200, deadline=None)
@given(st.floats(-10, 10), st.floats(-10, 10), st.floats(-10, 10))
def test_canonical_torso_is_same_rotation_in_canonical_ranges(p, h, r):
    c = M.canonical_torso(np.array([p, h, r]))
    assert -np.pi / 2 <= c[0] <= np.pi / 2
    assert -np.pi < c[1] <= np.pi and -np.pi < c[2] <= np.pi
    assert np.allclose(M.torso_matrix(*c), M.torso_matrix(p, h, r), atol=1e-9)
    # idempotent away from gimbal lock
    if np.cos(c[0]) > 1e-6:
        assert np.allclose(M.canonical_torso(c), c, atol=1e-9)


def test_gimbal_lock_decomposes_to_the_same_rotation():
    R = M.torso_matrix(np.pi / 2, D(40), D(10))  # only h - r... is defined
    p, h, r = M.torso_angles_from_matrix(R)
    assert p == pytest.approx(np.pi / 2) and r == 0.0
    assert np.allclose(M.torso_matrix(p, h, r), R)


def test_mean_rms_known_values():
    F = 4
    true = np.zeros((F, 42))
    est = np.zeros((F, 42))
    # one limb angle off by 10 deg in every frame -> RMS 10 for it, mean 10/42
    j = ANGLE_NAMES.index("left_knee_x")
    est[:, j] = D(10)
    # another off by 3 and 4 deg alternately -> RMS sqrt((9+16)/2)
    k = ANGLE_NAMES.index("right_elbow_z")
    est[:, k] = D(np.array([3, 4, 3, 4]))
    per = M.per_joint_rms_deg(est, true)
    assert set(per) == set(ANGLE_NAMES) and len(per) == 42
    assert per["left_knee_x"] == pytest.approx(10.0)
    assert per["right_elbow_z"] == pytest.approx(np.sqrt(12.5))
    assert M.mean_rms_deg(est, true) == pytest.approx((10.0 + np.sqrt(12.5)) / 42)


def test_heading_rms_wraps():
    true = np.zeros((2, 42))
    est = np.zeros((2, 42))
    true[:, HEADING_INDEX] = D([179.0, -170.0])
    est[:, HEADING_INDEX] = D([-179.0, 176.0])  # errors 2 and 14 degrees
    assert M.heading_rms_deg(est, true) == pytest.approx(np.sqrt((4 + 196) / 2))
    # a pure heading error: torso geodesic equals it
    assert M.torso_rotation_rms_deg(est, true) == pytest.approx(np.sqrt((4 + 196) / 2))


def test_torso_geodesic_of_a_roll_error_and_small_angles():
    true = _vec((D(10), D(50), D(0)))[None]
    est = _vec((D(10), D(50), D(7)))[None]
    # R_e = R_t Rz(7): geodesic is exactly 7 degrees
    assert M.torso_rotation_rms_deg(est, true) == pytest.approx(7.0, abs=1e-9)
    est2 = _vec((D(10), D(50), 1e-7))[None]
    assert M.torso_rotation_rms_deg(est2, true) == pytest.approx(np.degrees(1e-7), rel=1e-4)


def test_mpjpe_mm_hand_value():
    true = np.zeros((2, 14, 3))
    est = np.zeros((2, 14, 3))
    est[0, 0] = [0.003, 0.004, 0.0]  # 5 mm
    est[1, 5] = [0.0, 0.0, -0.028]   # 28 mm
    assert M.mpjpe_mm(est, true) == pytest.approx((5 + 28) / 28)
    with pytest.raises(ValueError):
        M.mpjpe_mm(est[:, :13], true)


def test_angle_metrics_dict_and_shape_errors():
    rng = np.random.default_rng(0)
    true = rng.uniform(-1, 1, (5, 42))
    d = M.angle_metrics(true + D(1.0), true)
    assert d["frames"] == 5
    assert d["mean_rms_deg"] == pytest.approx(1.0, abs=1e-6)
    assert len(d["per_joint_rms_deg"]) == 42
    with pytest.raises(ValueError):
        M.mean_rms_deg(np.zeros((3, 41)), np.zeros((3, 41)))
