"""A coarse, body-centred, world-aligned occupancy histogram of a carved frame.

Not in the paper: a supplementary feature beside its 3D shape contexts (``EstimatorConfig.
occupancy``). The shape contexts are pooled over the frame into one histogram (eq. 5), which
tells what local shapes occur but not where on the body they are; this feature keeps where.
The space around the frame's centroid, ``[-0.6 h, 0.6 h]`` along x and y and ``[-0.65 h,
0.55 h]`` along z (h the subject height, ``divisions`` voxels), is cut into ``CELLS`` cubes of
0.1 h a side; each occupied voxel votes for the eight cells around it with trilinear weights
(a soft histogram: a voxel moving across a cell boundary moves its vote gradually), and each
cell's total is divided by its volume in voxels: the share of the cell that is occupied.

Like the descriptor (section 4), the cells are aligned with the world, so the feature tells
orientations apart; it does not depend on where the subject stands, and turning the frame by
a quarter turn about the vertical turns the cell array exactly (:func:`turn_occupancy`), so the
quarter-turn hypotheses of ``PoseEstimator.set_turns`` cost no second histogram.

Computed from the occupied box as three small products, one per axis (the trilinear weights
are separable): no loop over voxels.
"""

from __future__ import annotations

import numpy as np

CELLS = (12, 12, 12)                                # along x, y, z
EXTENT = ((-0.6, 0.6), (-0.6, 0.6), (-0.65, 0.55))  # around the centroid, in heights h
N_FEATURES = int(np.prod(CELLS))


def _axis_weights(coords: np.ndarray, lo: float, n: int, cell: float) -> np.ndarray:
    """(len(coords), n) trilinear weights of voxel coordinates (in voxels, relative to the
    centroid) to the n cells of one axis starting at ``lo`` (in voxels), cell size ``cell``."""
    u = (coords - lo) / cell - 0.5          # cell-centre coordinates: centres at 0 .. n-1
    i0 = np.floor(u)
    f = u - i0
    i0 = i0.astype(np.int64)
    W = np.zeros((len(coords), n + 2))      # one spare column each side, cut off below
    rows = np.arange(len(coords))
    np.add.at(W, (rows, np.clip(i0 + 1, 0, n + 1)), 1.0 - f)
    np.add.at(W, (rows, np.clip(i0 + 2, 0, n + 1)), f)
    return W[:, 1:n + 1]


def body_occupancy(occ: np.ndarray, box, mean_ijk: np.ndarray, divisions: float) -> np.ndarray:
    """The feature of a frame: (N_FEATURES,) float64, cell shares in [0, 1] (x-major).

    Parameters
    ----------
    occ : ndarray (nx, ny, nz), bool, the occupancy grid
    box : tuple of 3 slices bounding its occupied voxels (``surface.occupied_box``)
    mean_ijk : ndarray (3,), the centroid of the occupied voxels in voxel indices
    divisions : float, voxels per subject height (h = divisions l)
    """
    inside = np.asarray(occ[box], dtype=np.float64)
    cell = 0.1 * float(divisions)
    out = inside
    # contract z, then y, then x: (bx, by, bz) -> (bx, by, cz) -> (bx, cy, cz) -> (cx, cy, cz)
    for ax in (2, 1, 0):
        s = box[ax]
        coords = np.arange(s.start, s.stop, dtype=np.float64) - float(mean_ijk[ax])
        W = _axis_weights(coords, EXTENT[ax][0] * divisions, CELLS[ax], cell)
        out = np.moveaxis(np.tensordot(out, W, axes=([ax], [0])), -1, ax)
    return (out / cell ** 3).reshape(-1)


def body_occupancy_reference(occ: np.ndarray, divisions: float) -> np.ndarray:
    """The same feature voxel by voxel (eight votes each, ``np.add.at``): the reference that
    the separable products are tested against."""
    ijk = np.argwhere(occ).astype(np.float64)
    rel = ijk - ijk.mean(axis=0)
    cell = 0.1 * float(divisions)
    lo = np.array([e[0] for e in EXTENT]) * divisions
    u = (rel - lo) / cell - 0.5
    i0 = np.floor(u).astype(np.int64)
    f = u - i0
    n = np.array(CELLS)
    out = np.zeros(CELLS)
    for corner in np.ndindex(2, 2, 2):
        c = np.array(corner)
        idx = i0 + c
        w = np.prod(np.where(c, f, 1.0 - f), axis=1)
        ok = np.all((idx >= 0) & (idx < n), axis=1)
        np.add.at(out, tuple(idx[ok].T), w[ok])
    return (out / cell ** 3).reshape(-1)


def turn_occupancy(feature: np.ndarray, k: int) -> np.ndarray:
    """The feature of the frame turned by ``k`` quarter turns about +z (x towards y), as
    ``pipeline.turn_grid`` turns a grid: the cell array rotated (the x and y cells are centred
    on the centroid, so this is exact)."""
    a = np.asarray(feature).reshape(CELLS)
    return np.ascontiguousarray(np.rot90(a, int(k), axes=(0, 1))).reshape(-1)
