"""Shape from silhouette: voxel carving with per-rig lookup tables (Sun et al. 2006, section 4).

A voxel is kept when its centre projects inside the silhouette of every camera (the visual
hull), or, with ``min_views=k``, when at most ``n - k`` of the ``n`` cameras reject it, so that
one bad silhouette cannot erase a limb.

Speed comes from three things:

* the projection of every voxel centre into every camera is computed once per rig and grid and
  stored as a lookup table (LUT) of linear pixel indices, so a frame costs gathers only;
* early rejection: the first camera tests the whole grid, each following camera tests only the
  voxels that are still alive (a person fills ~10-20 % of the window, so the later cameras are
  cheap);
* ordering: cameras are tested in order of how much they rejected on the previous frame, so the
  most selective view runs first on the full grid.

:class:`AdaptiveCarver` adds the paper's adaptive resolution ``l = h / 60``: the subject height
``h`` is measured from a first carve at 0.05 m over the capture volume, then each frame is carved
at ``l`` in a fixed-size window that follows the subject.
"""

from __future__ import annotations

from typing import Iterable, Iterator, Sequence

import numpy as np
from scipy import ndimage

from .camera import Camera
from .errors import VoxposeError
from .grid import VoxelGrid

OUTSIDE_POLICIES = ("carve", "keep")

# 26-connectivity: limbs carved at a coarse resolution often touch only along an edge or corner.
_FULL_CONNECTIVITY = np.ones((3, 3, 3), dtype=bool)


class SilhouetteError(VoxposeError, ValueError):
    """Silhouettes that do not match the rig (count or size); the message names the camera."""


# ------------------------------------------------------------------------------ pure numerics
def lattice_centres(origin, voxel_size: float, shape) -> Sequence[np.ndarray]:
    """World coordinates of the voxel centres along each axis.

    Returns
    -------
    axes : tuple of 3 ndarrays of shapes (nx,), (ny,), (nz,)
    """
    origin = np.asarray(origin, dtype=np.float64).reshape(3)
    return tuple(origin[a] + np.arange(int(n)) * float(voxel_size) for a, n in enumerate(shape))


def projection_lut(camera: Camera, origin, voxel_size: float, shape,
                   chunk: int = 1 << 18) -> np.ndarray:
    """Linear pixel index of every voxel centre in one camera.

    A voxel centre projecting to ``(u, v)`` falls in pixel ``(round(v), round(u))`` (pixel
    centres are at integer coordinates); its index is ``row * width + col``.

    Parameters
    ----------
    camera : Camera
    origin : array_like of shape (3,)
        World centre of voxel (0, 0, 0).
    voxel_size : float
    shape : tuple (nx, ny, nz)
    chunk : int
        Voxels projected at a time (bounds the float64 temporaries; 2**18 keeps them in cache:
        0.09 s for 3.7 M voxels against 0.14 s with 2**20).

    Returns
    -------
    lut : ndarray of shape (nx, ny, nz), int32
        ``-1`` where the centre is behind the camera or outside the image.
    """
    shape = tuple(int(n) for n in shape)
    lut = np.empty(shape, dtype=np.int32)
    project_axes(camera, lattice_centres(origin, voxel_size, shape), lut, chunk)
    return lut


def project_axes(camera: Camera, axes, out: np.ndarray, chunk: int = 1 << 18) -> None:
    """:func:`projection_lut` of the lattice whose centres have coordinates ``axes``, into
    ``out``.

    Element-wise in the axes: a sub-box of a lattice, given the slices of its axes, gets
    exactly (bit for bit) the values of the whole lattice's LUT there.

    Parameters
    ----------
    axes : 3 ndarrays (nx,), (ny,), (nz,)
        World coordinates of the voxel centres along each axis.
    out : ndarray (nx, ny, nz), int32
        Filled in place (it may be a view of a larger LUT).
    """
    shape = tuple(len(a) for a in axes)
    # X_cam = R X + t is separable over the lattice axes: sum three broadcast outer terms
    # instead of a (N, 3) @ (3, 3) product over a meshgrid (about 10x faster, no (N, 3) array)
    cols = [camera.R[:, a][:, None] * axes[a][None, :] for a in range(3)]  # (3, n_a) each
    nyz = shape[1] * shape[2]
    yz = (cols[1][:, :, None] + cols[2][:, None, :]).reshape(3, nyz) + camera.t[:, None]
    slabs_per_chunk = max(1, chunk // max(nyz, 1))
    K = camera.K
    for i0 in range(0, shape[0], slabs_per_chunk):
        i1 = min(shape[0], i0 + slabs_per_chunk)
        xc, yc, zc = (cols[0][:, i0:i1, None] + yz[:, None, :]).reshape(3, -1)
        # the same pinhole + plumb_bob model as Camera.project
        with np.errstate(all="ignore"):  # centres on the camera plane give inf, marked -1
            x, y = xc / zc, yc / zc
            if camera.has_distortion:
                x, y = camera.distort_normalized(x, y)
            u = K[0, 0] * x + K[0, 1] * y + K[0, 2]
            v = K[1, 1] * y + K[1, 2]
        out[i0:i1] = _pixel_index_uv(u, v, zc, camera.width, camera.height).reshape(
            i1 - i0, shape[1], shape[2])


def _pixel_index(uv: np.ndarray, z: np.ndarray, width: int, height: int) -> np.ndarray:
    """(N, 2) pixel coordinates and (N,) depths -> (N,) int32 linear indices, -1 if not seen."""
    with np.errstate(invalid="ignore"):
        col = np.floor(uv[:, 0] + 0.5)
        row = np.floor(uv[:, 1] + 0.5)
        seen = (z > 0) & (col >= 0) & (col < width) & (row >= 0) & (row < height)
    idx = np.full(z.shape, -1, dtype=np.int32)
    idx[seen] = (row[seen] * width + col[seen]).astype(np.int32)
    return idx


def _pixel_index_uv(u: np.ndarray, v: np.ndarray, z: np.ndarray, width: int,
                    height: int) -> np.ndarray:
    """:func:`_pixel_index` of separate (N,) u and v, in place on them (no (N, 2) stack, no
    masked scatter): the same values, about twice as fast."""
    with np.errstate(invalid="ignore"):
        col = np.floor(np.add(u, 0.5, out=u), out=u)
        row = np.floor(np.add(v, 0.5, out=v), out=v)
        seen = z > 0
        seen &= col >= 0
        seen &= col < width
        seen &= row >= 0
        seen &= row < height
        row *= width
        row += col
    return np.where(seen, row, -1.0).astype(np.int32)


def extended_silhouette(silhouette: np.ndarray, outside_value: int) -> np.ndarray:
    """Flatten a silhouette and append one sentinel pixel read by LUT entries of -1.

    Python's negative indexing makes ``flat[-1]`` the sentinel, so "outside the image" needs no
    separate mask: the policy is just the sentinel's value (0 carves, 1 keeps).

    Returns
    -------
    flat : ndarray of shape (H * W + 1,), uint8
    """
    flat = np.empty(silhouette.size + 1, dtype=np.uint8)
    np.not_equal(silhouette.reshape(-1), 0, out=flat[:-1].view(bool))
    flat[-1] = outside_value
    return flat


def carve_flat(flat_sils: Sequence[np.ndarray], flat_luts: Sequence[np.ndarray],
               order: Sequence[int], max_rejections: int = 0,
               first_pixels: np.ndarray | None = None, first_ids=None):
    """Early-rejection carving on flattened LUTs.

    Parameters
    ----------
    flat_sils : list of ndarray (H_c * W_c + 1,), uint8
        From :func:`extended_silhouette`, in camera order.
    flat_luts : list of ndarray (N,), int32
        Per camera, linear pixel index of every voxel of the (flattened) grid.
    order : sequence of int
        Cameras in the order they are tested.
    max_rejections : int
        ``n - k``: a voxel survives while at most this many cameras have rejected it.
    first_pixels : ndarray of int32, any shape (M0 elements), optional
        The first camera's LUT over the voxels to test (e.g. a strided window slice of a volume
        LUT). Default: ``flat_luts[order[0]]``, all N voxels.
    first_ids : callable, optional
        Maps positions in ``first_pixels.ravel()`` to indices into ``flat_luts`` (default:
        identity).

    Returns
    -------
    survivors : ndarray (M,), intp
        Positions (in the first camera's tested set) of the kept voxels, ascending.
    rejected : ndarray (n_cameras,), int
        How many voxels each camera rejected (for the ordering heuristic).
    tested : ndarray (n_cameras,), int
        How many voxels each camera tested.
    """
    test = EarlyRejection(len(flat_luts), max_rejections)
    first = order[0]
    test.add(first, flat_sils[first], flat_luts[first], first_pixels, first_ids)
    for c in order[1:]:
        test.add(c, flat_sils[c], flat_luts[c])  # nothing to test once no voxel is left
    return test.pos, test.rejected, test.tested


class EarlyRejection:
    """The state of :func:`carve_flat` between cameras: one camera tested at a time.

    The first camera added tests the whole set (``first_pixels``); each following one tests the
    voxels still alive. The survivors do not depend on the order the cameras come in (a voxel is
    kept when at most ``max_rejections`` cameras reject it), only the work does, so a frame can
    be carved camera by camera as its images arrive (:class:`FrameCarve`).

    Attributes
    ----------
    pos : ndarray (M,), intp, or None
        Positions (in the first camera's tested set) of the voxels alive; None before the first
        camera.
    ids : ndarray (M,), intp, or None
        Their indices into the flat LUTs.
    rejected, tested : ndarray (n_cameras,), int
        As returned by :func:`carve_flat`.
    """

    def __init__(self, n_cameras: int, max_rejections: int = 0):
        self.max_rejections = int(max_rejections)
        self.rejected = np.zeros(n_cameras, dtype=np.int64)
        self.tested = np.zeros(n_cameras, dtype=np.int64)
        self.pos = self.ids = self._strikes = None

    def add(self, c: int, flat_sil: np.ndarray, flat_lut: np.ndarray,
            first_pixels: np.ndarray | None = None, first_ids=None) -> None:
        """Test camera ``c`` (its extended silhouette and flat LUT); ``first_pixels`` and
        ``first_ids`` as for :func:`carve_flat`, used when ``c`` is the first camera."""
        if self.pos is None:
            pix = flat_lut if first_pixels is None else first_pixels
            ok = np.take(flat_sil, pix).reshape(-1)
            self.tested[c] = ok.size
            if self.max_rejections == 0:
                # the silhouettes hold 0/1, so a bool view is free; nonzero on bool is ~4x faster
                pos = np.flatnonzero(ok.view(bool))
                self.rejected[c] = ok.size - pos.size
            else:
                # no voxel can be rejected by one camera alone: all stay, with a strike count
                pos = np.arange(ok.size)
                self._strikes = 1 - ok
                self.rejected[c] = int(np.count_nonzero(self._strikes))
            self.pos, self.ids = pos, (pos if first_ids is None else first_ids(pos))
            return
        if self.pos.size == 0:
            return
        ok = np.take(flat_sil, np.take(flat_lut, self.ids))
        self.tested[c] = ok.size
        if self._strikes is None:
            keep = np.flatnonzero(ok.view(bool))
            self.rejected[c] = ok.size - keep.size
        else:
            self.rejected[c] = ok.size - int(np.count_nonzero(ok))
            self._strikes += 1 - ok
            keep = np.flatnonzero(self._strikes <= self.max_rejections)
            self._strikes = self._strikes[keep]
        self.pos = self.pos[keep]
        self.ids = self.ids[keep]


def largest_component(occupancy: np.ndarray) -> np.ndarray:
    """The largest 26-connected component of an occupancy grid.

    Parameters
    ----------
    occupancy : ndarray (nx, ny, nz), bool

    Returns
    -------
    mask : ndarray (nx, ny, nz), bool (all False for an empty grid)
    """
    labels, count = ndimage.label(occupancy, structure=_FULL_CONNECTIVITY)
    if count == 0:
        return np.zeros_like(occupancy, dtype=bool)
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    return labels == int(np.argmax(sizes))


def component_extent(mask: np.ndarray, voxel_size: float) -> np.ndarray:
    """Edge-to-edge extent (metres) of the occupied voxels along x, y, z.

    Returns
    -------
    extent : ndarray (3,) float, zeros for an empty mask
    """
    idx = np.argwhere(mask)
    if idx.size == 0:
        return np.zeros(3)
    return (idx.max(axis=0) - idx.min(axis=0) + 1) * float(voxel_size)


# ------------------------------------------------------------------------------ carvers
def _check_policy(outside: str, min_views, n_cameras: int) -> int:
    """Validate the options; return ``max_rejections = n - k``."""
    if outside not in OUTSIDE_POLICIES:
        raise ValueError(f"outside must be one of {OUTSIDE_POLICIES}, got {outside!r}")
    if n_cameras == 0:
        raise ValueError("a carver needs at least one camera")
    k = n_cameras if min_views is None else int(min_views)
    if not 1 <= k <= n_cameras:
        raise ValueError(f"min_views must be in 1..{n_cameras}, got {min_views}")
    return n_cameras - k


def check_silhouettes(cameras: Sequence[Camera], silhouettes) -> list:
    """Validate silhouettes against the rig; return them as a list of 2-D arrays.

    Raises
    ------
    SilhouetteError
        Wrong count, or a silhouette whose size is not the camera's ``(height, width)``.
    """
    sils = list(silhouettes)
    if len(sils) != len(cameras):
        raise SilhouetteError(
            f"got {len(sils)} silhouettes for a rig of {len(cameras)} cameras "
            f"({', '.join(c.name for c in cameras)})")
    out = []
    for cam, s in zip(cameras, sils):
        s = np.asarray(s)
        if s.ndim == 3 and s.shape[2] == 1:
            s = s[..., 0]
        if s.shape != (cam.height, cam.width):
            raise SilhouetteError(
                f"camera {cam.name}: silhouette is {s.shape[1] if s.ndim > 1 else '?'}x"
                f"{s.shape[0]} (shape {s.shape}), the camera is {cam.width}x{cam.height}")
        out.append(s)
    return out


class _OrderedCameras:
    """Camera test order from an exponential average of each camera's rejection rate."""

    def __init__(self, n: int, decay: float = 0.5):
        self.rate = np.zeros(n)
        self.decay = decay

    def order(self) -> list:
        # stable sort: ties keep the rig order, so the first frame is deterministic
        return list(np.argsort(-self.rate, kind="stable"))

    def update(self, rejected: np.ndarray, tested: np.ndarray):
        m = tested > 0
        self.rate[m] = self.decay * self.rate[m] + (1 - self.decay) * rejected[m] / tested[m]


class Carver:
    """Carve a fixed grid from one rig's silhouettes.

    Parameters
    ----------
    cameras : iterable of Camera
        The rig, in the order the silhouettes will be given.
    origin : array_like (3,)
        World centre of voxel (0, 0, 0).
    voxel_size : float
        Edge length l in metres.
    shape : tuple (nx, ny, nz)
    outside : {"carve", "keep"}
        A voxel whose centre is outside a camera's image (or behind it): ``"carve"`` counts it
        as rejected by that camera, ``"keep"`` as accepted (the camera has no say).
    min_views : int, optional
        k of k-of-n: a voxel survives when at most ``n - k`` cameras reject it. Default ``n``
        (the plain intersection of the silhouette cones).

    Attributes
    ----------
    luts : list of ndarray (nx, ny, nz), int32
        Per camera, linear pixel index of each voxel centre, -1 outside the image or behind.
    """

    def __init__(self, cameras: Iterable[Camera], origin, voxel_size: float, shape,
                 outside: str = "carve", min_views: int | None = None):
        self.cameras = list(cameras)
        self.outside = outside
        self.max_rejections = _check_policy(outside, min_views, len(self.cameras))
        self.min_views = len(self.cameras) - self.max_rejections
        self.origin = np.asarray(origin, dtype=np.float64).reshape(3)
        self.voxel_size = float(voxel_size)
        self.shape = tuple(int(n) for n in shape)
        self.luts = [projection_lut(c, self.origin, self.voxel_size, self.shape)
                     for c in self.cameras]
        self._flat_luts = [lut.reshape(-1) for lut in self.luts]
        self._order = _OrderedCameras(len(self.cameras))

    @property
    def outside_value(self) -> int:
        return 1 if self.outside == "keep" else 0

    def carve_indices(self, silhouettes) -> np.ndarray:
        """Flat (C-order) indices of the surviving voxels, ascending, shape (M,)."""
        sils = check_silhouettes(self.cameras, silhouettes)
        flat = [extended_silhouette(s, self.outside_value) for s in sils]
        surv, rej, tested = carve_flat(flat, self._flat_luts, self._order.order(),
                                       self.max_rejections)
        self._order.update(rej, tested)
        return surv

    def carve(self, silhouettes) -> VoxelGrid:
        """Carve one synchronized frame.

        Parameters
        ----------
        silhouettes : list of ndarray (H_c, W_c), uint8
            In camera order; non-zero = person.

        Returns
        -------
        VoxelGrid
        """
        occ = np.zeros(int(np.prod(self.shape)), dtype=bool)
        occ[self.carve_indices(silhouettes)] = True
        return VoxelGrid(self.origin, self.voxel_size, occ.reshape(self.shape))


def bounds_grid(bounds, voxel_size: float):
    """The lattice covering an axis-aligned box.

    Parameters
    ----------
    bounds : array_like (2, 3)
        ``[[xmin, ymin, zmin], [xmax, ymax, zmax]]`` in metres.

    Returns
    -------
    origin : ndarray (3,)
        Centre of voxel (0, 0, 0) (half a voxel inside the lower corner).
    shape : tuple (nx, ny, nz)
    """
    b = np.asarray(bounds, dtype=np.float64).reshape(2, 3)
    if np.any(b[1] <= b[0]):
        raise ValueError(f"capture bounds must have max > min on every axis, got {b.tolist()}")
    shape = tuple(int(n) for n in np.maximum(1, np.ceil((b[1] - b[0]) / voxel_size - 1e-9)))
    return b[0] + 0.5 * voxel_size, shape


class AdaptiveCarver:
    """The paper's adaptive resolution: ``l = h / divisions`` and a window that follows the subject.

    On the first frame (and whenever the subject is lost) the whole capture volume is carved at
    ``coarse_size``; the largest connected component gives the subject's position and, on the
    very first frame, its height ``h`` (z-extent). From then on each frame is carved at
    ``l = h / divisions`` in a fixed-size window centred on the previous frame's blob. The fine
    LUTs cover the whole capture volume and are sliced per frame, when they fit in
    ``max_lut_bytes``; otherwise the window's LUTs are computed when the window moves.

    The volume's LUTs are projected lazily, by columns (all z of one (x, y)): a frame projects
    the columns of its window not projected yet (the first fine frame its whole window, later
    ones the face the subject moved into), and :meth:`prepare` projects the rest when the
    caller has time (a live node between frames). Projecting the whole volume on the first
    frame took ~1 s, which a live pipeline pays as a second of queued frames. The values do
    not depend on the order columns are projected in (:func:`project_axes`), so results are
    the same whether ``prepare`` is called or not.

    Parameters
    ----------
    cameras : iterable of Camera
    capture_bounds : array_like (2, 3)
        ``[[xmin, ymin, zmin], [xmax, ymax, zmax]]``, metres.
    coarse_size : float
        Voxel size of the acquisition carve (the paper: 0.05 m).
    divisions : float
        ``l = h / divisions`` (the paper: 60).
    window_heights : tuple of 3 float
        Window size in units of ``h``; the default fits a person with arms and legs out plus a
        frame's motion.
    outside, min_views :
        As :class:`Carver`.
    refine_height : bool
        Re-measure ``h`` once on a first-frame carve at ``l`` (quantization of the 0.05 m carve
        is up to +-3 % of ``h``; this brings it to the fine voxel size).
    min_voxels_fraction : float
        The subject is lost when a fine carve keeps fewer than this fraction of the voxels of the
        first fine carve; the frame is then re-acquired coarsely.
    max_lut_bytes : int
        Budget for the precomputed fine LUTs over the capture volume.

    Attributes
    ----------
    height_ : float or None
        Measured subject height h (metres).
    voxel_size_ : float or None
        l = h / divisions.
    """

    def __init__(self, cameras: Iterable[Camera], capture_bounds, coarse_size: float = 0.05,
                 divisions: float = 60, window_heights=(1.25, 1.25, 1.3), outside: str = "carve",
                 min_views: int | None = None, refine_height: bool = True,
                 min_voxels_fraction: float = 0.2, max_lut_bytes: int = 512 << 20):
        self.cameras = list(cameras)
        self.capture_bounds = np.asarray(capture_bounds, dtype=np.float64).reshape(2, 3)
        self.coarse_size = float(coarse_size)
        self.divisions = float(divisions)
        self.window_heights = np.asarray(window_heights, dtype=np.float64).reshape(3)
        self.outside = outside
        self.min_views = min_views
        self.max_rejections = _check_policy(outside, min_views, len(self.cameras))
        self.refine_height = bool(refine_height)
        self.min_voxels_fraction = float(min_voxels_fraction)
        self.max_lut_bytes = int(max_lut_bytes)
        o, s = bounds_grid(self.capture_bounds, self.coarse_size)
        self.coarse = Carver(self.cameras, o, self.coarse_size, s, outside, min_views)
        self.height_ = None
        self.voxel_size_ = None
        self._projected = None  # volume LUT columns projected (_setup_fine)
        self.reacquisitions_ = 0
        self._centre = None
        self._ref_count = None
        self._order = _OrderedCameras(len(self.cameras))

    # ------------------------------------------------------------------ set-up
    def _setup_fine(self, height: float, precompute: bool = True):
        """Fix h, l, the window shape and the fine LUTs (precomputed over the volume if they fit
        and ``precompute``; the provisional first-frame set-up before the height is refined
        projects its one window instead)."""
        self.height_ = float(height)
        self.voxel_size_ = self.height_ / self.divisions
        l = self.voxel_size_
        self.fine_origin, self.fine_shape = bounds_grid(self.capture_bounds, l)
        self.window_shape = tuple(int(n) for n in np.ceil(self.window_heights * self.divisions))
        n_vox = int(np.prod(self.fine_shape))
        if precompute and n_vox * 4 * len(self.cameras) <= self.max_lut_bytes:
            # filled lazily by columns (class docstring): _project_columns, prepare
            self._volume_luts = [np.empty(self.fine_shape, np.int32) for _ in self.cameras]
            self._fine_axes = lattice_centres(self.fine_origin, l, self.fine_shape)
            self._projected = np.zeros(self.fine_shape[:2], dtype=bool)
        else:
            self._volume_luts = None
            self._projected = None
        # window flat position -> offset in the volume's flat index, for any window corner
        w = np.indices(self.window_shape).reshape(3, -1)
        strides = np.array([self.fine_shape[1] * self.fine_shape[2], self.fine_shape[2], 1])
        self._window_rel = (strides @ w).astype(np.intp)
        self._window_cache = (None, None)

    def _project_columns(self, xs: slice, ys: slice) -> None:
        """Project the volume LUTs' columns ``[xs, ys, :]`` that are not projected yet.

        A window that moved projects the face it moved into: the x-rows missing entirely, then
        the y-columns missing entirely, then the bounding box of what is left (an L-shaped face
        would otherwise cost its whole bounding box, the window).
        """
        for axis in (1, 0, None):
            todo = ~self._projected[xs, ys]
            if not todo.any():
                return
            if axis is None:
                ix, iy = np.flatnonzero(todo.any(1)), np.flatnonzero(todo.any(0))
            elif axis == 1:
                ix, iy = np.flatnonzero(todo.all(1)), np.arange(todo.shape[1])
            else:
                ix, iy = np.arange(todo.shape[0]), np.flatnonzero(todo.all(0))
            if ix.size and iy.size:
                self._project_box(slice(xs.start + ix[0], xs.start + ix[-1] + 1),
                                  slice(ys.start + iy[0], ys.start + iy[-1] + 1))

    def _project_box(self, bx: slice, by: slice) -> None:
        axes = (self._fine_axes[0][bx], self._fine_axes[1][by], self._fine_axes[2])
        for cam, lut in zip(self.cameras, self._volume_luts):
            project_axes(cam, axes, lut[bx, by])
        self._projected[bx, by] = True

    @property
    def prepared(self) -> bool:
        """True when nothing is left for :meth:`prepare` to do (the subject's height is known
        and the volume LUTs are complete, or there are none to build)."""
        return self.height_ is not None and (self._projected is None or
                                             bool(self._projected.all()))

    def prepare(self, max_voxels: int = 1 << 15) -> bool:
        """Project some of the volume LUTs not projected yet: at most about ``max_voxels``
        voxels per camera (whole x-rows of columns, at least one). For a caller with time
        between frames; a frame then never waits for a column. Returns :attr:`prepared`.

        About 4 ms for 6 cameras and the default ``max_voxels``, on one core.
        """
        if self.height_ is None or self._projected is None:
            return self.prepared
        rows = np.flatnonzero(~self._projected.all(axis=1))
        if rows.size:
            nyz = self.fine_shape[1] * self.fine_shape[2]
            x0 = int(rows[0])
            self._project_columns(slice(x0, min(self.fine_shape[0],
                                                x0 + max(1, int(max_voxels) // nyz))),
                                  slice(0, self.fine_shape[1]))
        return self.prepared

    def _window_corner(self, centre) -> np.ndarray:
        """Lattice index of the window's first voxel for a window centred at ``centre`` (world).

        The window is kept inside the capture volume when it fits (so its LUTs are slices of the
        precomputed ones); a window larger than the volume is centred and projected on demand.
        """
        ws = np.asarray(self.window_shape)
        corner = np.round((np.asarray(centre) - self.fine_origin) / self.voxel_size_
                          - (ws - 1) / 2.0).astype(int)
        room = np.asarray(self.fine_shape) - ws
        return np.where(room >= 0, np.clip(corner, 0, np.maximum(room, 0)), corner)

    def _window_luts(self, corner):
        """LUT access for the window whose first voxel is at lattice index ``corner``.

        Returns
        -------
        flat_luts : list of ndarray (N,), int32
            Per camera, LUTs that ``ids`` index.
        first : list of ndarray (wx, wy, wz), int32
            Per camera, the LUT over the window (a strided view when sliced from the volume).
        first_ids : callable or None
            Window flat positions -> indices into ``flat_luts``.
        """
        corner = np.asarray(corner, dtype=int)
        key, cached = self._window_cache
        if key is not None and np.array_equal(key, corner):
            return cached
        ws = np.asarray(self.window_shape)
        inside = np.all(corner >= 0) and np.all(corner + ws <= np.asarray(self.fine_shape))
        if self._volume_luts is not None and inside:
            sl = tuple(slice(a, a + n) for a, n in zip(corner, ws))
            self._project_columns(sl[0], sl[1])
            first = [v[sl] for v in self._volume_luts]  # views, no copy
            flat_luts = [v.reshape(-1) for v in self._volume_luts]
            offset = int(np.ravel_multi_index(tuple(corner), self.fine_shape))
            rel = self._window_rel

            def first_ids(pos, offset=offset, rel=rel):
                return np.take(rel, pos) + offset
        else:
            # the window pokes out of the volume (or the volume LUTs did not fit): project it
            origin = self.fine_origin + corner * self.voxel_size_
            first = [projection_lut(c, origin, self.voxel_size_, self.window_shape)
                     for c in self.cameras]
            flat_luts = [f.reshape(-1) for f in first]
            first_ids = None
        cached = (flat_luts, first, first_ids)
        self._window_cache = (corner.copy(), cached)
        return cached

    # ------------------------------------------------------------------ per frame
    def _acquire(self, sils) -> np.ndarray | None:
        """Coarse carve of the whole volume; the largest blob, or None when there is none."""
        grid = self.coarse.carve(sils)
        blob = largest_component(grid.occupancy)
        if not blob.any():
            return None
        if self.height_ is None:
            self._setup_fine(component_extent(blob, self.coarse_size)[2],
                             precompute=not self.refine_height)
        idx = np.argwhere(blob)
        # centre of the blob's bounding box: with arms or legs out the box, not the mass, is
        # what the window must contain
        return self.coarse.origin + 0.5 * (idx.min(0) + idx.max(0)) * self.coarse_size

    def _fine(self, sils, centre):
        """Carve the window around ``centre``; return (grid, surviving flat indices)."""
        corner = self._window_corner(centre)
        flat_luts, first, first_ids = self._window_luts(corner)
        flat = [extended_silhouette(s, 1 if self.outside == "keep" else 0) for s in sils]
        order = self._order.order()
        surv, rej, tested = carve_flat(flat, flat_luts, order, self.max_rejections,
                                       first_pixels=first[order[0]], first_ids=first_ids)
        self._order.update(rej, tested)
        return self._window_grid(corner, surv), surv

    def _window_grid(self, corner, surv) -> VoxelGrid:
        occ = np.zeros(int(np.prod(self.window_shape)), dtype=bool)
        occ[surv] = True
        origin = self.fine_origin + corner * self.voxel_size_
        return VoxelGrid(origin, self.voxel_size_, occ.reshape(self.window_shape))

    def carve(self, silhouettes) -> VoxelGrid:
        """Carve one frame at ``l = h / divisions`` in the window that follows the subject.

        Returns
        -------
        VoxelGrid
            The window (shape ``window_shape``); an empty coarse grid of the capture volume
            when no subject is found.
        """
        sils = check_silhouettes(self.cameras, silhouettes)
        if self._centre is None:
            self._centre = self._acquire(sils)
            if self._centre is None:
                return VoxelGrid(self.coarse.origin, self.coarse_size,
                                 np.zeros(self.coarse.shape, dtype=bool))
            if self.refine_height and self._ref_count is None:
                grid, _ = self._fine(sils, self._centre)
                blob = largest_component(grid.occupancy)
                h = component_extent(blob, self.voxel_size_)[2]
                if h > 0:
                    self._setup_fine(h)
        grid, surv = self._fine(sils, self._centre)
        return self._settle(sils, grid, surv)

    def _settle(self, sils, grid: VoxelGrid, surv: np.ndarray) -> VoxelGrid:
        """The end of a fine carve: the lost-subject check (re-acquire and carve again) and the
        next frame's window."""
        if self._ref_count is None:
            self._ref_count = max(1, surv.size)
        if surv.size < self.min_voxels_fraction * self._ref_count:
            # lost (left the window, or occluded): re-acquire coarsely and carve again
            self.reacquisitions_ += 1
            centre = self._acquire(sils)
            if centre is None:
                self._centre = None
                return grid
            self._centre = centre
            grid, surv = self._fine(sils, centre)
        self._centre = self._next_centre(grid, surv)
        return grid

    def begin(self) -> "FrameCarve | None":
        """Start carving the next frame camera by camera, as its images arrive.

        The window is the one :meth:`carve` would use now (around the last frame's subject), so
        ``begin()``, :meth:`FrameCarve.add` for each camera in any order, then
        :meth:`FrameCarve.finish` give exactly what :meth:`carve` gives on the same
        silhouettes, and leave the carver in the same state; what changes is when the work is
        done: most of it (the first camera tests the whole window) while the other images
        are still on their way, so the frame's latency after its last image is one camera's
        test on the survivors.

        Returns
        -------
        FrameCarve, or None
            None when the next frame needs the whole set at once (no subject acquired yet, or
            its height not measured): use :meth:`carve`.
        """
        if self._centre is None or self._ref_count is None:
            return None
        corner = self._window_corner(self._centre)
        return FrameCarve(self, corner, *self._window_luts(corner))

    def _next_centre(self, grid: VoxelGrid, surv: np.ndarray) -> np.ndarray:
        """Window centre for the next frame: the middle of the occupied voxels' bounding box.

        A bounding box over all survivors (not the largest component) keeps this O(M); the
        box uses the 1st/99th percentiles so that a few stray voxels do not drag the window.
        """
        if surv.size == 0:
            return self._centre
        ijk = np.stack(np.unravel_index(surv, grid.shape), axis=-1)
        lo, hi = np.percentile(ijk, [1, 99], axis=0)
        return grid.origin + 0.5 * (lo + hi) * grid.voxel_size

    def reset(self, keep_height: bool = True):
        """Forget the subject's position (and, unless ``keep_height``, its height)."""
        self._centre = None
        if not keep_height:
            self.height_ = None
            self.voxel_size_ = None
            self._ref_count = None


class FrameCarve:
    """One frame of an :class:`AdaptiveCarver` being carved camera by camera
    (:meth:`AdaptiveCarver.begin`).

    Cameras come in any order (arrival order); each is tested when added. :meth:`finish`
    adds those not added yet (e.g. the empty silhouette of a camera missing from a k-of-n
    frame) and completes the frame exactly as :meth:`AdaptiveCarver.carve` would.
    """

    def __init__(self, carver: AdaptiveCarver, corner, flat_luts, first, first_ids):
        self._carver = carver
        self._corner = corner
        self._luts = (flat_luts, first, first_ids)
        self._test = EarlyRejection(len(carver.cameras), carver.max_rejections)
        self._sils = [None] * len(carver.cameras)
        self._outside = 1 if carver.outside == "keep" else 0

    @property
    def added(self) -> int:
        """Number of cameras added so far."""
        return sum(s is not None for s in self._sils)

    def add(self, index: int, silhouette) -> None:
        """Test camera ``index`` (rig order) against its silhouette (H, W), non-zero = person.

        Raises
        ------
        SilhouetteError
            A silhouette whose size is not the camera's.
        ValueError
            A camera added twice, or an index outside the rig.
        """
        cameras = self._carver.cameras
        if not 0 <= index < len(cameras):
            raise ValueError(f"camera index {index} outside the rig of {len(cameras)} cameras")
        if self._sils[index] is not None:
            raise ValueError(f"camera {cameras[index].name}: added twice to one frame")
        sil = check_silhouettes([cameras[index]], [silhouette])[0]
        self._sils[index] = sil
        flat_luts, first, first_ids = self._luts
        self._test.add(index, extended_silhouette(sil, self._outside), flat_luts[index],
                       first[index], first_ids)

    def finish(self, silhouettes=None) -> VoxelGrid:
        """Complete the frame.

        Parameters
        ----------
        silhouettes : list of ndarray, optional
            In rig order: used for the cameras not added yet (required when there are any).

        Returns
        -------
        VoxelGrid
            What :meth:`AdaptiveCarver.carve` returns for the same silhouettes.
        """
        for i, s in enumerate(self._sils):
            if s is None:
                if silhouettes is None:
                    raise ValueError(f"camera {self._carver.cameras[i].name} was not added "
                                     f"and no silhouettes were given")
                self.add(i, silhouettes[i])
        c, t = self._carver, self._test
        c._order.update(t.rejected, t.tested)
        return c._settle(self._sils, c._window_grid(self._corner, t.pos), t.pos)


def carve_frames(carver, silhouette_iter: Iterable) -> Iterator[VoxelGrid]:
    """Carve a stream of synchronized frames.

    Parameters
    ----------
    carver : Carver or AdaptiveCarver
    silhouette_iter : iterable of list of ndarray (H_c, W_c), uint8

    Yields
    ------
    VoxelGrid, one per frame
    """
    for sils in silhouette_iter:
        yield carver.carve(sils)


# --------------------------------------------------------------------------- bags and the CLI
def carve_bag(bag_path, out_path=None, min_views=None, progress=False):
    """Carve every synchronized frame of a contract bag with the adaptive carver.

    Parameters
    ----------
    bag_path : str
        A bag with silhouettes and the ``rig.yaml`` attachment.
    out_path : str, optional
        Write the carved grids as ``/voxels`` (voxpose_msgs/msg/VoxelGrid) to this MCAP,
        with the rig attached.
    min_views : int, optional
        k-of-n tolerance.

    Returns
    -------
    dict
        ``frames``, ``stamps`` (F,), ``grids`` (list of VoxelGrid), ``carve_ms`` (F,),
        ``voxels`` (F,), ``height`` and ``voxel_size`` of the adaptive carver,
        ``gt_joints`` (F, 14, 3) or None.
    """
    import time

    from .bag import BagReader, BagWriter
    from .names import VOXELS_TOPIC
    from .rig import capture_volume, rig_to_yaml_text

    reader = BagReader(str(bag_path))
    rig = reader.rig()
    carver = AdaptiveCarver(list(rig), capture_volume(rig), min_views=min_views)
    writer = BagWriter(str(out_path)) if out_path else None
    if writer:
        writer.add_rig(rig_to_yaml_text(rig))
    stamps, grids, times, gt = [], [], [], []
    try:
        for fr in reader.frames():
            missing = [c.name for c in rig if c.name not in fr.silhouettes]
            if missing:
                raise SilhouetteError(f"{bag_path}: frame {fr.stamp_ns} lacks camera(s) "
                                      f"{', '.join(missing)}")
            sils = [fr.silhouettes[c.name] for c in rig]
            t0 = time.perf_counter()
            grid = carver.carve(sils)
            times.append((time.perf_counter() - t0) * 1e3)
            stamps.append(fr.stamp_ns)
            grids.append(grid)
            gt.append(fr.gt_joints)
            if writer:
                writer.write_voxel_grid(VOXELS_TOPIC, fr.stamp_ns, grid)
    finally:
        if writer:
            writer.close()
    has_gt = bool(gt) and all(g is not None for g in gt)
    return {
        "frames": len(grids), "stamps": np.asarray(stamps, dtype=np.int64), "grids": grids,
        "carve_ms": np.asarray(times), "voxels": np.array([g.count for g in grids]),
        "height": carver.height_, "voxel_size": carver.voxel_size_, "rig": rig,
        "gt_joints": np.stack(gt) if has_gt else None,
    }


def joints_inside_fraction(grids, joints) -> float:
    """Fraction of ground-truth joints (F, 14, 3) that fall in an occupied voxel (or its
    26-neighbourhood): the visual hull must contain the body."""
    hit = total = 0
    for grid, J in zip(grids, joints):
        ijk = np.rint((J - grid.origin) / grid.voxel_size).astype(int)
        occ = np.pad(grid.occupancy, 1)
        ok = np.zeros(len(J), dtype=bool)
        valid = np.all((ijk >= 0) & (ijk < np.array(grid.shape)), axis=1)
        for d in np.ndindex(3, 3, 3):
            q = ijk + np.array(d)  # padded index of the neighbour (offset -1..1)
            ok[valid] |= occ[q[valid, 0], q[valid, 1], q[valid, 2]]
        hit += int(ok.sum())
        total += len(J)
    return hit / max(total, 1)


def run_carve(args) -> int:
    r = carve_bag(args.bag, getattr(args, "out", None), min_views=args.min_views)
    ms = r["carve_ms"]
    print(f"voxpose carve: {args.bag}: {r['frames']} frames, subject height "
          f"{r['height']:.3f} m, voxel size {r['voxel_size'] * 1e3:.1f} mm (h/60), "
          f"{int(np.median(r['voxels']))} voxels per frame (median); carving "
          f"{np.median(ms):.2f} ms median, {np.percentile(ms, 99):.2f} ms p99 "
          f"({1e3 / np.median(ms):.0f} frames/s)")
    if r["gt_joints"] is not None:
        print(f"  ground-truth joints inside the visual hull: "
              f"{100 * joints_inside_fraction(r['grids'], r['gt_joints']):.1f} %")
    return 0
