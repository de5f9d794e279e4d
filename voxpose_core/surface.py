"""Surface voxels and basis voxels (Sun et al. 2006, section 4, figure 2).

Surface voxels are the occupied voxels with at least one empty 6-neighbour (about 2000 of the
~4000 voxels of a person at l = h/60). The 3DSC descriptors are computed only at ~200 *basis*
voxels, obtained by down-sampling the surface: the surface is binned into cubic cells whose size
is chosen so that about ``n`` cells are occupied, and in each cell the surface voxel nearest the
cell's centroid is kept. Everything is deterministic (no random sampling), so one voxel grid
always gives the same basis.
"""

from __future__ import annotations

import numpy as np


def surface_mask(occupancy: np.ndarray) -> np.ndarray:
    """Occupied voxels with at least one empty 6-neighbour (outside the grid counts as empty).

    Parameters
    ----------
    occupancy : ndarray (nx, ny, nz), bool

    Returns
    -------
    mask : ndarray (nx, ny, nz), bool
    """
    occ = np.asarray(occupancy, dtype=bool)
    if occ.ndim != 3:
        raise ValueError(f"occupancy must be 3-D, got shape {occ.shape}")
    out = np.zeros(occ.shape, dtype=bool)
    box = occupied_box(occ)
    if box is not None:
        # a person fills a few % of a carving window: test only its bounding box
        out[box] = _surface_of(occ[box])
    return out


def occupied_box(occ: np.ndarray):
    """Tuple of slices bounding the occupied voxels of a 3-D bool array, or None if empty."""
    occ = np.asarray(occ, dtype=bool)
    # one reduction over the whole array, along its first axis (element-wise ORs of contiguous
    # (ny, nz) slabs: vectorised), then small ones: the x extent within the (y, z) box only
    yz = occ.any(axis=0)
    ys, zs = np.flatnonzero(yz.any(axis=1)), np.flatnonzero(yz.any(axis=0))
    if ys.size == 0:
        return None
    sy, sz = slice(int(ys[0]), int(ys[-1]) + 1), slice(int(zs[0]), int(zs[-1]) + 1)
    xs = np.flatnonzero(occ[:, sy, sz].any(axis=(1, 2)))
    return slice(int(xs[0]), int(xs[-1]) + 1), sy, sz


def _surface_of(occ: np.ndarray) -> np.ndarray:
    """:func:`surface_mask` without cropping (outside the array counts as empty)."""
    p = np.pad(occ, 1, constant_values=False)
    c = p[1:-1, 1:-1, 1:-1]
    interior = (c & p[:-2, 1:-1, 1:-1] & p[2:, 1:-1, 1:-1] & p[1:-1, :-2, 1:-1]
                & p[1:-1, 2:, 1:-1] & p[1:-1, 1:-1, :-2] & p[1:-1, 1:-1, 2:])
    return occ & ~interior


def surface_voxels(occupancy: np.ndarray, box=None) -> np.ndarray:
    """Indices of the surface voxels, in C order.

    Parameters
    ----------
    occupancy : ndarray (nx, ny, nz), bool
    box : tuple of 3 slices, optional
        :func:`occupied_box` of ``occupancy`` if the caller has it already.

    Returns
    -------
    surface_idx : ndarray (S, 3), intp
    """
    occ = np.asarray(occupancy, dtype=bool)
    if occ.ndim != 3:
        raise ValueError(f"occupancy must be 3-D, got shape {occ.shape}")
    if box is None:
        box = occupied_box(occ)
    if box is None:
        return np.zeros((0, 3), dtype=np.intp)
    return np.argwhere(_surface_of(occ[box])) + [b.start for b in box]


def _cell_keys(idx: np.ndarray, cell: float, rel=None):
    """Linear key of the cubic cell (edge ``cell`` voxels, anchored at idx.min) of each voxel.

    ``rel`` is ``idx - idx.min(axis=0)`` if the caller has it. Returns the keys and the number
    of possible keys (the product of the cell grid's dimensions).
    """
    if rel is None:
        rel = idx - idx.min(axis=0)
    c = np.floor(rel / cell).astype(np.int64)
    dims = c.max(axis=0) + 1
    return (c[:, 0] * dims[1] + c[:, 1]) * dims[2] + c[:, 2], int(np.prod(dims))


# Above this many possible cell keys (sparse points over a huge extent) the counts sort instead.
_DENSE_KEYS = 1 << 24


def _count_keys(keys: np.ndarray, n_keys: int) -> int:
    """Number of distinct values of ``keys`` in [0, n_keys) (no sort)."""
    if n_keys > _DENSE_KEYS:
        return int(np.unique(keys).size)
    seen = np.zeros(n_keys, dtype=bool)
    seen[keys] = True
    return int(np.count_nonzero(seen))


def count_cells(idx: np.ndarray, cell: float, rel=None) -> int:
    """Number of occupied cells of edge ``cell`` (in voxels) over the points ``idx`` (N, 3)."""
    return _count_keys(*_cell_keys(idx, cell, rel))


def basis_cell_size(surface_idx: np.ndarray, n: int = 200, iterations: int = 30,
                    tol: float = 0.02) -> float:
    """Cell edge (in voxels) whose down-sampling keeps about ``n`` cells.

    A surface of S voxels covers about S / c**2 cells of edge c, so the search starts at
    ``c = sqrt(S / n)`` and rescales by ``sqrt(count / n)`` (a couple of steps for body-like
    shapes); when that stops improving it falls back to bisection on the bracket found (the
    count falls nearly monotonically as the cell grows). It stops once the count is within
    ``tol * n`` of ``n``; the evaluated size whose count is nearest ``n`` wins (ties: the larger
    cell). Deterministic.

    Parameters
    ----------
    surface_idx : ndarray (S, 3), int
    n : int
    iterations : int
        Most cell sizes evaluated.
    tol : float

    Returns
    -------
    cell : float, >= 1
    """
    idx = np.asarray(surface_idx)
    S = idx.shape[0]
    if S <= n:
        return 1.0
    lo, hi = 1.0, float(np.ptp(idx, axis=0).max() + 1)  # counts: S (> n) and 1 (<= n)
    cell = float(np.clip(np.sqrt(S / n), lo, hi))
    best = None
    rescale = True
    rel = idx - idx.min(axis=0)
    for _ in range(iterations):
        m = count_cells(idx, cell, rel)
        cand = (abs(m - n), -cell)
        improved = best is None or cand < best
        best = cand if improved else best
        if abs(m - n) <= tol * n:
            break
        if m > n:
            lo = max(lo, cell)
        else:
            hi = min(hi, cell)
        rescale = rescale and improved
        nxt = cell * np.sqrt(m / n) if rescale else 0.5 * (lo + hi)
        cell = nxt if lo < nxt < hi else 0.5 * (lo + hi)
    return -best[1]


def basis_voxels(surface_idx: np.ndarray, n: int = 200,
                 cell_size: float | None = None) -> np.ndarray:
    """Deterministic spatial down-sampling of the surface voxels to about ``n`` basis voxels.

    Parameters
    ----------
    surface_idx : ndarray (S, 3), int
        Surface voxel indices (e.g. from :func:`surface_voxels`).
    n : int
        Target number of basis voxels (the paper: about 200).
    cell_size : float, optional
        Cell edge in voxels; by default chosen with :func:`basis_cell_size`.

    Returns
    -------
    basis_idx : ndarray (B, 3), same dtype as ``surface_idx``
        One surface voxel per occupied cell, the one nearest the centroid of the cell's surface
        voxels (ties broken by C-order position), ordered by cell; invariant to the order of
        ``surface_idx`` and to integer translations. ``B`` is within a few % of
        ``n`` for body-like shapes; all voxels when ``S <= n``.
    """
    idx = np.asarray(surface_idx)
    if idx.ndim != 2 or idx.shape[1] != 3:
        raise ValueError(f"surface_idx must have shape (S, 3), got {idx.shape}")
    if idx.shape[0] == 0:
        return idx.copy()
    cell = basis_cell_size(idx, n) if cell_size is None else float(cell_size)
    rel = idx - idx.min(axis=0)
    keys, n_keys = _cell_keys(idx, cell, rel)
    # rank of each voxel's cell among the occupied cells in key order (np.unique's inverse)
    if n_keys > _DENSE_KEYS:
        _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
        inverse = inverse.ravel()
    else:
        full = np.bincount(keys, minlength=n_keys)
        occupied = full > 0
        inverse = (np.cumsum(occupied) - 1)[keys]
        counts = full[occupied]
    pts = idx.astype(np.float64)
    centroid = np.stack([np.bincount(inverse, pts[:, a]) for a in range(3)], axis=1)
    centroid /= counts[:, None]
    d2 = np.sum((pts - centroid[inverse]) ** 2, axis=1)
    # sort by cell, then distance, then C-order position (so the input order does not matter);
    # the first of each cell is its pick. The C-order key of ``rel`` orders as (i, j, k) does.
    span = rel.max(axis=0).astype(np.int64) + 1
    c_order = (rel[:, 0].astype(np.int64) * span[1] + rel[:, 1]) * span[2] + rel[:, 2]
    order = np.lexsort((c_order, d2, inverse))
    first = np.r_[True, inverse[order][1:] != inverse[order][:-1]]
    return idx[order[first]]
