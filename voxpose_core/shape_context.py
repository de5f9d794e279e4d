"""World-aligned 3D shape contexts on voxel data (Sun et al. 2006, section 4).

A descriptor is computed at every basis voxel over the surface voxels around it. Its support is
a sphere split into ``n_r`` log-spaced shells (eq. 4), ``n_e`` elevation divisions over 180
degrees and ``n_a`` azimuth divisions over 360 degrees: 4 * 5 * 10 = 200 bins by default. The
local frame is the world frame (z up, azimuth from +x towards +y), so the descriptor is
deliberately rotation-dependent.

Bin order
    Bin ``(i_r, i_e, i_a)`` is column ``(i_r * n_e + i_e) * n_a + i_a``, so
    ``descriptor.reshape(n_r, n_e, n_a)`` recovers the three axes. ``i_e = 0`` is the cap
    around +z (elevation measured as the polar angle from +z), ``i_a = 0`` starts at +x.

Support (what happens near the centre and beyond the rim)
    A surface voxel at distance ``r`` from the basis voxel votes if and only if
    ``R_min <= r <= R_max``. Voxels inside ``R_min`` (with ``R_min = 2 l``: the basis voxel
    itself and its 26 neighbours, all closer than 2 l) carry no shape information at the scale
    of the bins and are the most sensitive to carving noise, so they are dropped (the reason
    Frome et al. 2004 introduced R_min); voxels beyond ``R_max`` are outside the support.
    Every voxel in the support casts exactly one vote before weighting, soft or hard.

Soft voting kernel
    Each voxel's position is expressed in continuous bin coordinates
    ``u = n_r ln(r / R_min) / ln(R_max / R_min)`` in [0, n_r],
    ``v = n_e theta / pi`` in [0, n_e] and ``w = n_a phi / (2 pi)`` in [0, n_a). Its vote is a
    box of width ``soft_width`` (in bin units, default 1) centred on the voxel, spread over the
    bins it overlaps, independently along each axis (a separable, tensor-product kernel). With
    width 1 this is exactly linear interpolation between bin centres: a voxel at a bin centre
    votes only for that bin, one on a boundary splits its vote 50/50 between the bins on both
    sides. Azimuth wraps around. In radius and elevation the share that would fall outside the
    first or last division is given back to that edge bin, so the total vote stays one. Voxels
    straight above or below the basis voxel (dx = dy = 0) have no azimuth; they spread their
    vote evenly over the ``n_a`` azimuth bins. The descriptor is thus exactly equivariant under
    the grid-preserving rotations about z whose angle is a multiple of ``360 / n_a`` degrees
    (180 degrees for n_a = 10): they roll the azimuth axis.

Bin weights
    Every vote into bin ``b`` is multiplied by ``w_b = 1 / cbrt(V_b)``, with ``V_b`` the bin's
    volume measured in voxel volumes ``l**3``. Measuring in voxels makes the descriptor depend
    only on the shape in voxel units and the ratios ``R_max / l`` and ``R_min / l``, so it is
    scale invariant when ``l = h / 60`` (section 4).

Lookup table
    Voxels lie on a grid, so the (bin, weight) pairs of every integer offset within
    ``R_max / l`` are computed once per (``R_max / l``, ``R_min / l``, divisions, kernel) and
    cached (:func:`offset_table`). Descriptors are then gathered by "voxel -> offset -> bin"
    indexing as one sparse matrix product: a (B, n_rows) matrix of voxel-offset incidences
    (rows of a cube of offsets that holds every basis-surface pair) times the (n_rows, n_bins)
    table; no Python loop over voxels.

Speed
    ``describe(method="fast")`` (the default) runs the same product through SciPy's compiled
    CSR x CSR kernel straight into a preallocated (B, n_bins) output: the public ``@`` first
    runs a separate counting pass over every (incidence, table entry) pair to size its output,
    which is half of the cost and is not needed when the output is known to be at most dense.
    The kernel, its inputs and so its order of summation are those of ``method="sparse"``
    (``(incidences @ lookup).toarray()``, kept as the reference), so the two agree bit for bit;
    if that kernel is unavailable the reference path runs.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

try:  # the compiled kernel behind ``csr @ csr`` (SciPy >= 0.14 keeps it in _sparsetools)
    from scipy.sparse._sparsetools import csr_matmat as _csr_matmat
except ImportError:  # pragma: no cover - another SciPy layout: the reference product serves
    _csr_matmat = None

__all__ = [
    "ShapeContext3D", "OffsetTable", "offset_table", "shell_radii", "bin_volumes",
    "incidence_matrix",
]

# Relative slack on the support radii: R_max / l is usually an integer (20 for l = h / 60)
# computed in floating point, and offsets exactly on the rim must stay inside.
_RADIUS_SLACK = 1e-9


@dataclass(frozen=True)
class OffsetTable:
    """The offset -> (bin, weight) lookup table of one resolution.

    Attributes
    ----------
    reach : int
        Largest |offset| component that can be in the support, ``floor(R_max / l)``.
    offsets : ndarray of shape (P, 3), int
        The P integer offsets inside the support, in lexicographic (dx, dy, dz) order.
    matrix : scipy.sparse.csr_matrix of shape (P, n_bins)
        Row p holds the weighted soft votes of a surface voxel at ``offsets[p]`` from the basis
        voxel (at most 2 x 2 x 2 entries, 2 x 1 x n_a straight above or below).
    bin_weights : ndarray of shape (n_bins,)
        ``1 / cbrt(V_b)``, bin volumes in voxel units.
    radii : ndarray of shape (n_r + 1,)
        Shell boundaries ``R_i / l`` of eq. 4.
    """

    reach: int
    offsets: np.ndarray
    matrix: sp.csr_matrix
    bin_weights: np.ndarray
    radii: np.ndarray
    _embedded: dict = field(default_factory=dict, repr=False, compare=False)

    def embedded(self, half: tuple) -> sp.csr_matrix:
        """The table as a dense-indexed cube of offsets, ``|d_a| <= half[a]``, cached.

        Row ``((dx + hx) * sy + dy + hy) * sz + dz + hz`` (``s_a = 2 h_a + 1``) holds the votes
        of offset (dx, dy, dz), so the row of a voxel pair is a difference of two linear indices
        and needs no clipping; rows outside the support are empty. Only ``indptr`` is new: the
        lexicographic order of the offsets is the order of the rows.

        Parameters
        ----------
        half : tuple of 3 int, each >= reach

        Returns
        -------
        scipy.sparse.csr_matrix of shape (prod(2 * half + 1), n_bins)
        """
        half = tuple(int(h) for h in half)
        hit = self._embedded.get(half)
        if hit is None:
            sides = np.array(half) * 2 + 1
            rows = _linear(self.offsets + np.array(half), sides)
            counts = np.zeros(int(np.prod(sides)) + 1, dtype=np.int64)
            counts[rows + 1] = np.diff(self.matrix.indptr)
            indptr = np.cumsum(counts)
            hit = sp.csr_matrix((self.matrix.data, self.matrix.indices, indptr),
                                shape=(int(np.prod(sides)), self.matrix.shape[1]))
            if len(self._embedded) >= 16:  # a handful of extents per sequence; bound memory
                self._embedded.pop(next(iter(self._embedded)))  # the oldest
            self._embedded[half] = hit
        return hit


def _linear(idx: np.ndarray, sides: np.ndarray) -> np.ndarray:
    """C-order linear index of non-negative integer triples (..., 3) in a box of ``sides``."""
    return (idx[..., 0] * sides[1] + idx[..., 1]) * sides[2] + idx[..., 2]


def shell_radii(r_min: float, r_max: float, n_r: int) -> np.ndarray:
    """Log-spaced shell boundaries R_0 = R_min ... R_{n_r} = R_max (eq. 4), shape (n_r + 1,)."""
    i = np.arange(n_r + 1)
    return np.exp(np.log(r_min) + i / n_r * np.log(r_max / r_min))  # eq. 4


def bin_volumes(r_min: float, r_max: float, n_r: int, n_e: int, n_a: int) -> np.ndarray:
    """Volumes of the shell-sector bins, shape (n_r * n_e * n_a,) in (r, e, a) order.

    A bin spans [R_i, R_{i+1}] x [theta_j, theta_{j+1}] x [phi_k, phi_{k+1}], volume
    (R_{i+1}^3 - R_i^3) / 3 * (cos theta_j - cos theta_{j+1}) * (2 pi / n_a).
    """
    radii = shell_radii(r_min, r_max, n_r)
    shell = (radii[1:] ** 3 - radii[:-1] ** 3) / 3.0
    theta = np.linspace(0.0, np.pi, n_e + 1)
    cap = np.cos(theta[:-1]) - np.cos(theta[1:])
    vol = shell[:, None, None] * cap[None, :, None] * np.full((1, 1, n_a), 2 * np.pi / n_a)
    return vol.ravel()


def _box_shares(coord: np.ndarray, n: int, width: float, wrap: bool):
    """Split a box vote of ``width`` bins centred at ``coord`` over the (at most 2) bins it hits.

    Parameters
    ----------
    coord : ndarray of shape (P,)
        Continuous bin coordinates, in [0, n] (or [0, n) when ``wrap``).
    n : int
        Number of bins along this axis.
    width : float
        Box width in bin units, in (0, 1]; 0 means hard voting.
    wrap : bool
        True for azimuth (bin -1 is bin n - 1), False to give overflow back to the edge bin.

    Returns
    -------
    bins : ndarray of shape (P, 2), int
    shares : ndarray of shape (P, 2), float, rows summing to one
    """
    if width <= 0:
        b = np.floor(coord).astype(np.int64)
        b = np.mod(b, n) if wrap else np.clip(b, 0, n - 1)
        return np.stack([b, b], axis=1), np.stack([np.ones_like(coord), np.zeros_like(coord)], axis=1)
    lo = coord - width / 2.0
    b0 = np.floor(lo)
    f0 = np.minimum(b0 + 1.0 - lo, width) / width
    bins = np.stack([b0, b0 + 1.0], axis=1).astype(np.int64)
    bins = np.mod(bins, n) if wrap else np.clip(bins, 0, n - 1)
    return bins, np.stack([f0, 1.0 - f0], axis=1)


@functools.lru_cache(maxsize=16)
def offset_table(r_max_vox: float, r_min_vox: float = 2.0, n_r: int = 4, n_e: int = 5,
                 n_a: int = 10, soft_width: float = 1.0) -> OffsetTable:
    """Build (once, cached) the lookup table of every integer offset within ``r_max_vox``.

    Parameters
    ----------
    r_max_vox, r_min_vox : float
        R_max / l and R_min / l, the support radii in voxel units.
    n_r, n_e, n_a : int
        Radial, elevation and azimuth divisions.
    soft_width : float
        Width of the soft-voting box in bin units (1 = linear interpolation, 0 = hard voting).

    Returns
    -------
    OffsetTable
        Shared by every caller with the same arguments: treat it as read-only.
    """
    if not 0 < r_min_vox < r_max_vox:
        raise ValueError(f"need 0 < R_min < R_max, got R_min/l={r_min_vox}, R_max/l={r_max_vox}")
    reach = int(np.floor(r_max_vox * (1 + _RADIUS_SLACK)))
    ax = np.arange(-reach, reach + 1)
    d = np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), axis=-1).reshape(-1, 3)
    rho = np.sqrt((d.astype(np.float64) ** 2).sum(axis=1))
    keep = (rho >= r_min_vox * (1 - _RADIUS_SLACK)) & (rho <= r_max_vox * (1 + _RADIUS_SLACK))
    d, rho = d[keep], rho[keep]

    # Continuous bin coordinates (see the module docstring).
    u = n_r * np.log(np.maximum(rho, r_min_vox) / r_min_vox) / np.log(r_max_vox / r_min_vox)
    u = np.clip(u, 0.0, n_r)
    theta = np.arccos(np.clip(d[:, 2] / rho, -1.0, 1.0))
    v = n_e * theta / np.pi
    phi = np.mod(np.arctan2(d[:, 1], d[:, 0]), 2 * np.pi)
    w = n_a * phi / (2 * np.pi)

    br, sr = _box_shares(u, n_r, soft_width, wrap=False)
    be, se = _box_shares(v, n_e, soft_width, wrap=False)
    ba, sa = _box_shares(w, n_a, soft_width, wrap=True)
    # Dense azimuth shares (P, n_a): lets the on-axis voxels spread evenly over all azimuths.
    az = np.zeros((len(d), n_a))
    np.add.at(az, (np.arange(len(d))[:, None], ba), sa)
    on_axis = (d[:, 0] == 0) & (d[:, 1] == 0)
    az[on_axis] = 1.0 / n_a

    # Tensor product of the three separable kernels: (P, 2, 2, n_a) entries.
    share = sr[:, :, None, None] * se[:, None, :, None] * az[:, None, None, :]
    col = (br[:, :, None, None] * n_e + be[:, None, :, None]) * n_a + np.arange(n_a)[None, None, None, :]
    col = np.broadcast_to(col, share.shape)

    weights = 1.0 / np.cbrt(bin_volumes(r_min_vox, r_max_vox, n_r, n_e, n_a))
    row = np.broadcast_to(np.arange(len(d))[:, None, None, None], share.shape)
    nz = share > 0
    c = col[nz]
    matrix = sp.csr_matrix((share[nz] * weights[c], (row[nz], c)), shape=(len(d), n_r * n_e * n_a))
    matrix.sum_duplicates()  # clamped edge shares of one offset land in one bin
    return OffsetTable(reach=reach, offsets=d, matrix=matrix, bin_weights=weights,
                       radii=shell_radii(r_min_vox, r_max_vox, n_r))


def _incidence_arrays(surface_idx: np.ndarray, basis_idx: np.ndarray, table: OffsetTable):
    """CSR arrays of :func:`incidence_matrix` (without the all-ones data) and the lookup."""
    s = np.asarray(surface_idx, dtype=np.int64).reshape(-1, 3)
    b = np.asarray(basis_idx, dtype=np.int64).reshape(-1, 3)
    both = np.concatenate([s, b]) if len(s) and len(b) else np.zeros((1, 3), np.int64)
    lo = both.min(axis=0)
    extent = both.max(axis=0) - lo
    # Rounded up to a multiple of 16 so that the frames of a sequence share a few cached
    # embeddings (building one costs a pass over all its rows).
    half = tuple(int(max(table.reach, -(-e // 16) * 16)) for e in extent)
    lookup = table.embedded(half)
    sides = np.array(half) * 2 + 1
    # row(s - b) = L(s - lo) - L(b - lo) + L(half): one subtraction per pair, no clipping.
    ls = _linear(s - lo, sides)
    lb = _linear(b - lo, sides) - _linear(np.array(half), sides)
    n_b, n_s = len(b), len(s)
    # int32 indices when they fit, as scipy would otherwise copy them down to int32 itself
    idx_t = np.int32 if max(lookup.shape[0], n_b * n_s) < 2 ** 31 - 1 else np.int64
    rows = (ls.astype(idx_t)[None, :] - lb.astype(idx_t)[:, None]).ravel()
    indptr = np.arange(n_b + 1, dtype=idx_t) * idx_t(n_s)
    return indptr, rows, lookup


def incidence_matrix(surface_idx: np.ndarray, basis_idx: np.ndarray, table: OffsetTable):
    """Voxel-offset incidences: entry (b, row) = 1 if a surface voxel sits at that offset from b.

    Parameters
    ----------
    surface_idx : ndarray of shape (S, 3), int
    basis_idx : ndarray of shape (B, 3), int
    table : OffsetTable

    Returns
    -------
    incidences : scipy.sparse.csr_matrix of shape (B, n_rows)
        Built directly in CSR form (row b lists the S offsets to basis voxel b), no sort.
    lookup : scipy.sparse.csr_matrix of shape (n_rows, n_bins)
        The table embedded in a cube that holds every offset between the two sets, so that
        ``incidences @ lookup`` are the descriptors.
    """
    indptr, rows, lookup = _incidence_arrays(surface_idx, basis_idx, table)
    inc = sp.csr_matrix((np.ones(len(rows)), rows, indptr),
                        shape=(len(indptr) - 1, lookup.shape[0]))
    return inc, lookup


def _dense_product(indptr, rows, lookup) -> np.ndarray:
    """``(incidences @ lookup).toarray()`` by SciPy's CSR x CSR kernel, skipping its sizing pass.

    ``csr_matmat`` accumulates each output row over the row's incidences in order, exactly as
    the ``@`` operator does (it is the kernel ``@`` calls), but writes into buffers sized for a
    dense result instead of the exact count that ``@`` first computes in a separate pass.
    """
    n_b, n_bins = len(indptr) - 1, lookup.shape[1]
    idx_t = indptr.dtype
    lp = np.asarray(lookup.indptr, dtype=idx_t)
    lj = np.asarray(lookup.indices, dtype=idx_t)
    lx = np.asarray(lookup.data, dtype=np.float64)
    cp = np.empty(n_b + 1, dtype=idx_t)
    cj = np.empty(n_b * n_bins, dtype=idx_t)  # a row holds at most n_bins distinct columns
    cx = np.empty(n_b * n_bins, dtype=np.float64)
    _csr_matmat(n_b, n_bins, indptr, rows, _ones(len(rows)), lp, lj, lx, cp, cj, cx)
    nnz = int(cp[-1])
    out = np.zeros((n_b, n_bins))
    out[np.repeat(np.arange(n_b), np.diff(cp)), cj[:nnz]] = cx[:nnz]
    return out


def _describe_fast(surface_idx, basis_idx, table) -> np.ndarray:
    indptr, rows, lookup = _incidence_arrays(surface_idx, basis_idx, table)
    return _dense_product(indptr, rows, lookup)


_ONES = np.ones(0)


def _ones(n: int) -> np.ndarray:
    """A read-only all-ones float64 vector of length n (grown on demand, shared)."""
    global _ONES
    ones = _ONES  # a local reference: another thread may replace the shared one meanwhile
    if len(ones) < n:
        ones = np.ones(max(n, 2 * len(ones)))
        ones.flags.writeable = False
        _ONES = ones
    return ones[:n]


class ShapeContext3D:
    """World-aligned 3D shape context with soft voting and an offset lookup table (section 4).

    Parameters
    ----------
    r_max_factor : float
        R_max = r_max_factor * h (the paper's h / 3, chosen by cross-validation).
    r_min_factor : float
        R_min = r_min_factor * l (the paper's 2 l).
    n_r, n_e, n_a : int
        Radial (log-spaced, eq. 4), elevation (over 180 degrees) and azimuth (over 360 degrees)
        divisions; 4 * 5 * 10 = 200 bins.
    soft : bool
        Soft voting (True) or hard voting (False). See the module docstring for the kernel.
    soft_width : float
        Width in bins of the soft-voting box; 1 is linear interpolation between bin centres.

    Attributes
    ----------
    n_bins : int
        ``n_r * n_e * n_a``.
    """

    def __init__(self, r_max_factor: float = 1.0 / 3.0, r_min_factor: float = 2.0, n_r: int = 4,
                 n_e: int = 5, n_a: int = 10, soft: bool = True, soft_width: float = 1.0):
        self.r_max_factor = r_max_factor
        self.r_min_factor = r_min_factor
        self.n_r = n_r
        self.n_e = n_e
        self.n_a = n_a
        self.soft = soft
        self.soft_width = soft_width
        self._check()

    def _check(self):
        for name in ("n_r", "n_e", "n_a"):
            v = getattr(self, name)
            if int(v) != v or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        if not self.r_max_factor > 0:
            raise ValueError(f"r_max_factor must be positive, got {self.r_max_factor!r}")
        if not self.r_min_factor > 0:
            raise ValueError(f"r_min_factor must be positive, got {self.r_min_factor!r}")
        if not 0 < self.soft_width <= 1:
            raise ValueError(f"soft_width must be in (0, 1] bins, got {self.soft_width!r}")

    @property
    def n_bins(self) -> int:
        return self.n_r * self.n_e * self.n_a

    def table(self, voxel_size: float, height: float) -> OffsetTable:
        """The cached lookup table for voxel size l and subject height h (metres)."""
        if not voxel_size > 0 or not height > 0:
            raise ValueError(f"voxel_size and height must be positive, got {voxel_size!r}, {height!r}")
        r_max_vox = self.r_max_factor * height / voxel_size
        r_min_vox = float(self.r_min_factor)
        if not r_max_vox > r_min_vox:
            raise ValueError(
                f"R_max = {self.r_max_factor:g} h = {r_max_vox:g} voxels is not larger than "
                f"R_min = {r_min_vox:g} voxels: use a finer voxel size or a larger r_max_factor")
        # Rounded key so that h / l computed slightly differently frame to frame hits the cache.
        return offset_table(round(r_max_vox, 9), r_min_vox, int(self.n_r), int(self.n_e),
                            int(self.n_a), float(self.soft_width) if self.soft else 0.0)

    def describe(self, surface_idx: np.ndarray, basis_idx: np.ndarray, voxel_size: float,
                 height: float, method: str = "fast", pool=None, blocks: int = 2) -> np.ndarray:
        """3DSC descriptors at the basis voxels.

        Parameters
        ----------
        surface_idx : ndarray of shape (S, 3), int
            Integer grid indices of the surface voxels (unique rows).
        basis_idx : ndarray of shape (B, 3), int
            Integer grid indices of the basis voxels (centres of the supports), same grid.
        voxel_size : float
            l, metres.
        height : float
            Subject height h, metres.
        method : {"fast", "sparse"}
            ``"sparse"`` is the reference ``(incidences @ lookup).toarray()``; ``"fast"`` runs
            the same kernel without its sizing pass (module docstring, Speed): equal bit for bit.
        pool : concurrent.futures.Executor, optional
            With ``"fast"``: the basis voxels are split into ``blocks`` blocks, all but the
            first described on the pool while the calling thread does the first
            (SciPy's kernel releases the GIL: ~3.7 -> 2.5 ms a frame on two cores). Rows are
            independent, so the result is the same bit for bit.

        Returns
        -------
        ndarray of shape (B, n_bins), float64
            Weighted soft votes; ``(D / table.bin_weights).sum(1)`` is the number of surface
            voxels in each support.
        """
        if method not in ("fast", "sparse"):
            raise ValueError(f"method must be 'fast' or 'sparse', got {method!r}")
        table = self.table(voxel_size, height)
        if method == "fast" and _csr_matmat is not None:
            if pool is not None and blocks > 1 and len(basis_idx) >= 2 * blocks:
                parts = np.array_split(np.asarray(basis_idx), blocks)
                futures = [pool.submit(_describe_fast, surface_idx, b, table)
                           for b in parts[1:]]
                first = _describe_fast(surface_idx, parts[0], table)
                return np.concatenate([first] + [f.result() for f in futures])
            return _describe_fast(surface_idx, basis_idx, table)
        inc, lookup = incidence_matrix(surface_idx, basis_idx, table)
        return (inc @ lookup).toarray()

    def support_counts(self, surface_idx: np.ndarray, basis_idx: np.ndarray, voxel_size: float,
                       height: float) -> np.ndarray:
        """Number of surface voxels with R_min <= r <= R_max of each basis voxel, shape (B,)."""
        t = self.table(voxel_size, height)
        r_max_vox = self.r_max_factor * height / voxel_size
        s = np.asarray(surface_idx, dtype=np.float64)
        b = np.asarray(basis_idx, dtype=np.float64)
        rho = np.sqrt(((s[None] - b[:, None]) ** 2).sum(-1))
        inside = (rho >= t.radii[0] * (1 - _RADIUS_SLACK)) & (rho <= r_max_vox * (1 + _RADIUS_SLACK))
        return inside.sum(axis=1)
