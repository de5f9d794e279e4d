"""Surface voxels (an empty 6-neighbour) and basis voxels (deterministic down-sampling)."""

import numpy as np
from hypothesis import given, settings, strategies as st
from hypothesis.extra.numpy import arrays
from scipy import ndimage

from voxpose_core.surface import basis_voxels, surface_mask, surface_voxels


def ellipsoid_occupancy(abc=(12, 8, 30), pad=2):
    abc = np.asarray(abc, dtype=float)
    shape = tuple(int(n) for n in 2 * abc + 2 * pad + 1)
    ijk = np.indices(shape).transpose(1, 2, 3, 0) - (np.asarray(shape) - 1) / 2
    return np.sum((ijk / abc) ** 2, axis=-1) <= 1.0


def body_occupancy():
    """A crude person at about l = h/60: torso, head, two legs, one arm out."""
    occ = np.zeros((40, 60, 64), dtype=bool)
    ijk = np.indices(occ.shape).transpose(1, 2, 3, 0).astype(float)
    for c, s in [((20, 30, 42), (4, 7, 10)), ((20, 30, 57), (3.2, 3.2, 4.5)),
                 ((20, 27, 16), (2.5, 2.5, 16)), ((20, 33, 16), (2.5, 2.5, 16)),
                 ((20, 45, 48), (1.8, 11, 1.8))]:
        occ |= np.sum(((ijk - c) / s) ** 2, axis=-1) <= 1.0
    return occ


def test_box_surface_counts_grid_border_as_empty():
    occ = np.zeros((6, 7, 8), dtype=bool)
    occ[1:5, 1:6, 1:7] = True  # 4 x 5 x 6 box inside the grid
    assert surface_mask(occ).sum() == 4 * 5 * 6 - 2 * 3 * 4
    full = np.ones((4, 5, 6), dtype=bool)  # touches every grid face
    s = surface_mask(full)
    assert s.sum() == 4 * 5 * 6 - 2 * 3 * 4
    assert not s[1:-1, 1:-1, 1:-1].any()
    single = np.zeros((3, 3, 3), dtype=bool)
    single[1, 1, 1] = True
    assert surface_voxels(single).tolist() == [[1, 1, 1]]
    assert surface_voxels(np.zeros((2, 2, 2), bool)).shape == (0, 3)


@settings(max_examples=40, deadline=None)
@given(arrays(bool, st.tuples(st.integers(1, 9), st.integers(1, 9), st.integers(1, 9))))
def test_surface_equals_erosion_reference(occ):
    six = ndimage.generate_binary_structure(3, 1)
    ref = occ & ~ndimage.binary_erosion(occ, six, border_value=0)
    assert np.array_equal(surface_mask(occ), ref)
    idx = surface_voxels(occ)
    assert idx.shape == (int(ref.sum()), 3)
    assert np.array_equal(idx, np.argwhere(ref))


def test_basis_voxels_about_n_on_the_surface():
    for occ in (ellipsoid_occupancy(), body_occupancy()):
        S = surface_voxels(occ)
        assert S.shape[0] > 1000
        for n in (100, 200, 400):
            B = basis_voxels(S, n=n)
            assert abs(B.shape[0] - n) <= 0.05 * n, (B.shape[0], n)
            assert surface_mask(occ)[tuple(B.T)].all()            # basis voxels are on the surface
            assert np.unique(B, axis=0).shape[0] == B.shape[0]    # no repeats


def test_basis_voxels_cover_the_surface():
    S = surface_voxels(body_occupancy())
    B = basis_voxels(S, n=200)
    d = np.sqrt(((S[:, None, :] - B[None, :, :]) ** 2).sum(-1)).min(1)
    # cells are ~3.5 voxels: every surface voxel has a basis voxel within about a cell diagonal
    assert d.max() <= 7.0, d.max()


def test_basis_voxels_deterministic_and_invariant():
    S = surface_voxels(body_occupancy())
    B = basis_voxels(S)
    assert np.array_equal(B, basis_voxels(S.copy()))
    perm = np.random.default_rng(0).permutation(S.shape[0])
    assert np.array_equal(B, basis_voxels(S[perm]))
    shift = np.array([7, -3, 11])
    assert np.array_equal(B + shift, basis_voxels(S + shift))


def test_basis_small_inputs():
    S = np.array([[0, 0, 0], [1, 2, 3], [4, 4, 4]])
    assert np.array_equal(basis_voxels(S, n=200), S)  # fewer than n: all of them
    assert basis_voxels(np.zeros((0, 3), int)).shape == (0, 3)
    B = basis_voxels(np.argwhere(np.ones((10, 10, 10))), n=8, cell_size=5)
    assert B.shape == (8, 3)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2 ** 31 - 1), st.integers(1, 3000), st.integers(1, 400))
def test_basis_is_a_subset_one_per_cell(seed, S, n):
    rng = np.random.default_rng(seed)
    idx = np.unique(rng.integers(0, rng.integers(2, 80), size=(S, 3)), axis=0)
    B = basis_voxels(idx, n=n)
    assert 1 <= B.shape[0] <= idx.shape[0]
    assert np.unique(B, axis=0).shape[0] == B.shape[0]
    as_set = {tuple(r) for r in idx.tolist()}
    assert all(tuple(r) in as_set for r in B.tolist())
    assert np.array_equal(B, basis_voxels(idx[::-1], n=n))


def _basis_by_sorting(idx, n):
    """The sort-based down-sampling that basis_voxels replaced (np.unique, 5-key lexsort)."""
    from voxpose_core.surface import basis_cell_size

    idx = np.asarray(idx)
    if len(idx) == 0:
        return idx.copy()
    cell = basis_cell_size(idx, n)
    c = np.floor((idx - idx.min(axis=0)) / cell).astype(np.int64)
    dims = c.max(axis=0) + 1
    keys = (c[:, 0] * dims[1] + c[:, 1]) * dims[2] + c[:, 2]
    _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    pts = idx.astype(np.float64)
    centroid = np.stack([np.bincount(inverse, pts[:, a]) for a in range(3)], axis=1)
    centroid /= counts[:, None]
    d2 = np.sum((pts - centroid[inverse]) ** 2, axis=1)
    order = np.lexsort((idx[:, 2], idx[:, 1], idx[:, 0], d2, inverse))
    first = np.r_[True, inverse[order][1:] != inverse[order][:-1]]
    return idx[order[first]]


def test_dense_key_counting_equals_sorting():
    """basis_voxels and count_cells count cells without sorting: same picks, same counts."""
    from voxpose_core.surface import count_cells, occupied_box

    rng = np.random.default_rng(5)
    for occ in (body_occupancy(), ellipsoid_occupancy()):
        s = surface_voxels(occ)
        for n in (50, 200, 400):
            assert np.array_equal(basis_voxels(s, n), _basis_by_sorting(s, n))
        for cell in (1.0, 2.5, 3.7, 9.0):
            c = np.floor((s - s.min(0)) / cell).astype(np.int64)
            assert count_cells(s, cell) == len(np.unique(c, axis=0))
        box = occupied_box(occ)
        hit = np.argwhere(occ)
        assert box == tuple(slice(int(a), int(b) + 1) for a, b in zip(hit.min(0), hit.max(0)))
        assert np.array_equal(surface_voxels(occ, box=box), s)
    for _ in range(30):  # scattered points, shuffled
        pts = np.unique(rng.integers(-60, 60, size=(int(rng.integers(1, 2000)), 3)), axis=0)
        pts = pts[rng.permutation(len(pts))]
        n = int(rng.integers(1, 300))
        assert np.array_equal(basis_voxels(pts, n), _basis_by_sorting(pts, n))
    assert occupied_box(np.zeros((3, 4, 5), dtype=bool)) is None
