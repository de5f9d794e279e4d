"""3D shape contexts: support, soft votes, weights, invariances (section 4)."""

import numpy as np
import pytest

from voxpose_core.shape_context import (ShapeContext3D, bin_volumes, offset_table, shell_radii)

L = 1.75 / 60
H = 1.75


def _ellipsoid_surface(a=9, b=6, c=30, shift=(0, 0, 0)):
    g = np.stack(np.meshgrid(*[np.arange(-40, 41)] * 3, indexing="ij"), -1).reshape(-1, 3)
    q = (g[:, 0] / a) ** 2 + (g[:, 1] / b) ** 2 + (g[:, 2] / c) ** 2
    return g[(q <= 1) & (q > 0.8)] + np.asarray(shift)


def _random_blob(seed, n=1500):
    """An irregular cloud of voxels (no symmetry to hide a wrong bin)."""
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(n, 3)) * [6, 4, 15] + rng.integers(-3, 4, size=(n, 3))
    pts = np.unique(np.round(pts).astype(np.int64), axis=0)
    return pts


def test_radii_follow_eq4():
    r = shell_radii(2.0, 20.0, 4)
    assert r[0] == pytest.approx(2.0) and r[-1] == pytest.approx(20.0)
    assert np.allclose(np.diff(np.log(r)), np.log(10) / 4)


def test_bin_volumes_fill_the_shell():
    v = bin_volumes(2.0, 20.0, 4, 5, 10)
    assert v.shape == (200,)
    assert v.sum() == pytest.approx(4 / 3 * np.pi * (20.0 ** 3 - 2.0 ** 3))


@pytest.mark.parametrize("soft", [True, False])
def test_total_vote_is_weighted_support_count(soft):
    sc = ShapeContext3D(soft=soft)
    s = _random_blob(0)
    b = s[::7]
    d = sc.describe(s, b, L, H)
    assert d.shape == (len(b), 200)
    w = sc.table(L, H).bin_weights
    counts = sc.support_counts(s, b, L, H)
    assert np.allclose((d / w).sum(axis=1), counts)
    # the support excludes the centre (r < R_min = 2 l) and everything beyond R_max = 20 l
    rho = np.sqrt(((s[None] - b[:, None]) ** 2).sum(-1))
    assert np.array_equal(counts, ((rho >= 2) & (rho <= 20)).sum(1))
    assert counts.min() < len(s)  # some voxels really lie outside some supports


def test_soft_and_hard_totals_agree_but_histograms_differ():
    s = _random_blob(1)
    b = s[::11]
    soft = ShapeContext3D(soft=True)
    hard = ShapeContext3D(soft=False)
    ds, dh = soft.describe(s, b, L, H), hard.describe(s, b, L, H)
    w = soft.table(L, H).bin_weights
    assert np.allclose((ds / w).sum(1), (dh / w).sum(1))
    assert not np.allclose(ds, dh)
    # soft votes spread: more occupied bins
    assert (ds > 0).sum() > (dh > 0).sum()


def test_single_voxel_votes_where_expected():
    sc = ShapeContext3D(soft=False)
    t = sc.table(L, H)
    # a voxel 5 l along +x: radius bin (ln(5/2)/ln(10)*4 = 1.59 -> 1), elevation pi/2 -> bin 2,
    # azimuth 0 -> bin 0
    d = sc.describe(np.array([[5, 0, 0]]), np.array([[0, 0, 0]]), L, H)
    (nz,) = np.nonzero(d[0])
    assert nz.tolist() == [(1 * 5 + 2) * 10 + 0]
    assert d[0, nz[0]] == pytest.approx(t.bin_weights[nz[0]])


def test_soft_kernel_is_linear_interpolation():
    sc = ShapeContext3D(soft=True)
    w = sc.table(L, H).bin_weights
    # offset (5, 0, 0): u = 4 ln(2.5)/ln(10) = 1.592 -> shares 0.908 bin 1, 0.092 bin 2 (centres
    # 1.5 and 2.5); v = 2.5 is a bin centre; w = 0 is the boundary of azimuth bins 9 and 0.
    d = sc.describe(np.array([[5, 0, 0]]), np.array([[0, 0, 0]]), L, H)[0] / w
    u = 4 * np.log(2.5) / np.log(10)
    f2 = u - 1.5
    expect = np.zeros(200)
    for ir, fr in ((1, 1 - f2), (2, f2)):
        for ia in (9, 0):
            expect[(ir * 5 + 2) * 10 + ia] = fr * 0.5
    assert np.allclose(d, expect)


def test_on_axis_voxel_spreads_over_all_azimuths():
    sc = ShapeContext3D(soft=False)
    w = sc.table(L, H).bin_weights
    d = sc.describe(np.array([[0, 0, 7]]), np.array([[0, 0, 0]]), L, H)[0] / w
    d = d.reshape(4, 5, 10)
    assert np.allclose(d[:, 0].sum(0), 0.1)  # top cap, every azimuth
    assert d.sum() == pytest.approx(1.0)


def test_translation_invariance():
    sc = ShapeContext3D()
    s = _random_blob(2)
    b = s[::9]
    shift = np.array([17, -5, 40])
    assert np.allclose(sc.describe(s, b, L, H), sc.describe(s + shift, b + shift, L, H))


@pytest.mark.parametrize("soft", [True, False])
def test_rotation_by_180_about_z_shifts_azimuth_by_five_bins(soft):
    sc = ShapeContext3D(soft=soft)
    s = _random_blob(3)
    b = s[::9]
    rot = np.diag([-1, -1, 1])  # 180 degrees = 5 x 36 degrees
    d = sc.describe(s, b, L, H).reshape(-1, 4, 5, 10)
    dr = sc.describe(s @ rot.T, b @ rot.T, L, H).reshape(-1, 4, 5, 10)
    assert np.allclose(dr, np.roll(d, 5, axis=3))
    assert not np.allclose(dr, d)


def test_rotation_by_90_about_z_changes_descriptors():
    sc = ShapeContext3D()
    s = _random_blob(4)
    b = s[::9]
    rot = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]])
    d = sc.describe(s, b, L, H)
    dr = sc.describe(s @ rot.T, b @ rot.T, L, H)
    assert np.abs(dr - d).max() > 0.1 * np.abs(d).max()
    # the weighted counts per shell are rotation invariant (only azimuth moves mass)
    w = sc.table(L, H).bin_weights
    per_shell = lambda x: (x / w).reshape(-1, 4, 50).sum(-1)  # noqa: E731
    assert np.allclose(per_shell(d), per_shell(dr))


def test_scale_invariance_with_adaptive_voxel_size():
    sc = ShapeContext3D()
    s = _ellipsoid_surface()
    b = s[::13]
    # the same voxels for a subject twice as tall carved at l = h / 60: same descriptors
    assert np.allclose(sc.describe(s, b, L, H), sc.describe(s, b, 2 * L, 2 * H))


def test_table_is_cached_per_resolution():
    sc = ShapeContext3D()
    assert sc.table(L, H) is sc.table(L, H)
    assert sc.table(L, H) is ShapeContext3D().table(2 * L, 2 * H)
    assert sc.table(L, H) is not sc.table(L / 2, H)
    t = offset_table(20.0)
    assert t.reach == 20
    assert np.sqrt((t.offsets.astype(float) ** 2).sum(1)).max() <= 20


def test_empty_inputs_and_bad_parameters():
    sc = ShapeContext3D()
    assert sc.describe(np.zeros((0, 3), int), np.array([[0, 0, 0]]), L, H).shape == (1, 200)
    assert np.all(sc.describe(np.zeros((0, 3), int), np.array([[0, 0, 0]]), L, H) == 0)
    with pytest.raises(ValueError, match="R_max"):
        sc.describe(np.zeros((1, 3), int), np.zeros((1, 3), int), 1.0, 2.0)
    with pytest.raises(ValueError, match="n_e"):
        ShapeContext3D(n_e=0)


from hypothesis import given, settings, strategies as st  # noqa: E402


@settings(max_examples=25, deadline=None)
@given(pts=st.lists(st.tuples(*[st.integers(-22, 22)] * 3), min_size=1, max_size=60, unique=True),
       centre=st.tuples(*[st.integers(-5, 5)] * 3), shift=st.tuples(*[st.integers(-50, 50)] * 3),
       soft=st.booleans())
def test_any_point_set_votes_once_per_support_voxel(pts, centre, shift, soft):
    sc = ShapeContext3D(soft=soft)
    s = np.array(pts)
    b = np.array([centre])
    d = sc.describe(s, b, L, H)
    w = sc.table(L, H).bin_weights
    rho = np.sqrt(((s - b) ** 2).sum(1))
    assert (d / w).sum() == pytest.approx(((rho >= 2) & (rho <= 20)).sum(), abs=1e-9)
    assert np.all(d >= 0)
    assert np.allclose(sc.describe(s + shift, b + shift, L, H), d)


@pytest.mark.parametrize("soft", [True, False])
@pytest.mark.parametrize("seed", [0, 3])
def test_fast_describe_equals_the_sparse_reference(soft, seed):
    """method="fast" (the sparse kernel without its sizing pass) is the reference bit for bit."""
    sc = ShapeContext3D(soft=soft)
    for s in (_random_blob(seed), _ellipsoid_surface(shift=(5, -3, 40))):
        for b in (s[::7], s[:1], s[::3] + 1):  # basis voxels on and off the surface
            fast = sc.describe(s, b, L, H)
            ref = sc.describe(s, b, L, H, method="sparse")
            assert fast.shape == ref.shape == (len(b), 200)
            assert np.array_equal(fast, ref)
    # empty surface, and a different resolution (another table and embedding)
    assert np.array_equal(sc.describe(np.zeros((0, 3), int), s[:4], L, H),
                          sc.describe(np.zeros((0, 3), int), s[:4], L, H, method="sparse"))
    assert np.array_equal(sc.describe(s, s[::5], L / 1.5, H),
                          sc.describe(s, s[::5], L / 1.5, H, method="sparse"))
    with pytest.raises(ValueError, match="method"):
        sc.describe(s, s[:3], L, H, method="dense")
