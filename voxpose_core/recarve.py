"""Re-carving a visual hull through a reference rig: what the training rig would have carved.

A visual hull depends on the cameras that carved it as well as on the body: every rig leaves its
own ghost volume (the parts of the intersected viewing cones that no camera sees empty), and a
rig with more cameras carves a tighter hull than the one a model was trained on. The estimator
describes the hull's shape, so a hull tighter than any in training is a new input to it
(docs/EXPERIMENTS.md: the default model on 8-camera hulls was 23 % worse than on the training
rig's 6-camera hulls).

:class:`ReferenceRecarver` carves the hull again as the reference rig would see it: each of the
reference cameras "photographs" the hull (the silhouette of its occupied voxels: their centres
projected and the gaps between neighbouring centres closed) and the hull's own lattice is carved
from those silhouettes. The re-carved hull contains the input hull (a set lies inside its own visual
hull); when the input came from a rig that sees the body at least as well as the reference from
every reference direction (more cameras), it is close to the reference rig's hull of the body.
Through the same rig a hull comes back as it was (to the silhouettes' pixel quantization:
tests/test_recarve.py). Through a rig with fewer or other cameras it only adds ghost volume, so
:func:`should_recarve` turns it on only for rigs with more cameras than the reference.
"""

from __future__ import annotations

import numpy as np

from .errors import VoxposeError
from .grid import VoxelGrid
from .names import RECARVE_POLICIES as POLICIES
from .rig import Rig


def check_policy(policy: str) -> str:
    if policy not in POLICIES:
        raise ValueError(f"recarve must be one of {', '.join(POLICIES)}, got {policy!r}")
    return policy


def should_recarve(rig: Rig | None, reference: Rig | None, policy: str = "auto") -> bool:
    """Whether frames of ``rig`` are re-carved through ``reference`` under ``policy``.

    ``auto``: only when the rig has more cameras than the reference (measured: 8 cameras -> 6
    gains 17 %, while re-carving 4-camera hulls, or a 6-camera rig standing elsewhere, through
    the reference adds ghost volume and loses 10-37 %; docs/RESULTS.md). Never without a
    reference (a model trained before the reference rig was recorded)."""
    check_policy(policy)
    if reference is None or policy == "never":
        return False
    if policy == "always":
        return True
    return rig is not None and len(rig) > len(reference)


def closing_radius(camera, voxel_size: float, depth: float) -> int:
    """Pixels of the morphological closing that fills a hull's silhouette between the projected
    centres of neighbouring voxels: 0.6 of a voxel's footprint at ``depth`` (at least 1)."""
    return max(1, int(round(0.6 * float(camera.K[0, 0]) * voxel_size / max(depth, 1e-6))))


def _pixels(cam, x, y, z):
    """Rounded pixel coordinates (u, v) of the world points (x, y, z) (arrays of one shape, or
    broadcasting to one: a lattice as three 1-D axes), whether each is in front of the camera,
    and its depth. The pinhole elementwise in the inputs' precision when the camera has no lens
    distortion (the split's rigs), :meth:`Camera.project` otherwise."""
    if cam.has_distortion:
        X = np.stack(np.broadcast_arrays(x, y, z), axis=-1).astype(np.float64)
        uv, d = cam.project(X, return_depth=True)
        u, v = uv[..., 0], uv[..., 1]
    else:
        dt = np.result_type(x, y, z)
        R, t = cam.R.astype(dt), cam.t.astype(dt)
        xc, yc, d = (R[r, 0] * x + R[r, 1] * y + (R[r, 2] * z + t[r]) for r in range(3))
        K = cam.K.astype(dt)
        with np.errstate(divide="ignore", invalid="ignore"):
            iz = 1 / d
            u = (K[0, 0] * xc + K[0, 1] * yc) * iz + K[0, 2]
            v = K[1, 1] * yc * iz + K[1, 2]
    with np.errstate(invalid="ignore"):
        return np.rint(u), np.rint(v), d > 0, d


def _silhouette(cam, pts: np.ndarray, voxel_size: float):
    """The silhouette of voxel centres ``pts (N, 3)`` in ``cam``, cropped to its box: (image
    uint8 0/1, u0, v0) with pixel (u, v) at image[v - v0, u - u0]; None when nothing is in
    view."""
    import cv2

    u, v, front, z = _pixels(cam, pts[:, 0], pts[:, 1], pts[:, 2])
    ok = front & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
    if not ok.any():
        return None
    u, v = u[ok].astype(np.int64), v[ok].astype(np.int64)
    r = closing_radius(cam, voxel_size, float(np.median(z[ok])))
    u0, v0 = max(int(u.min()) - r - 1, 0), max(int(v.min()) - r - 1, 0)
    u1, v1 = min(int(u.max()) + r + 2, cam.width), min(int(v.max()) + r + 2, cam.height)
    img = np.zeros((v1 - v0, u1 - u0), dtype=np.uint8)
    img[v - v0, u - u0] = 1
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    return cv2.morphologyEx(img, cv2.MORPH_CLOSE, k), u0, v0


def hull_silhouettes(grid: VoxelGrid, cameras) -> list:
    """Binary images (uint8, 0/1, each camera's full size) of the occupied voxels of ``grid``
    seen by each camera: the centres projected (lens distortion included), the gaps closed
    (:func:`closing_radius` at the median depth). Vectorized over voxels; one closing per
    camera, on the silhouette's box."""
    pts = grid.occupied_points()
    out = []
    for cam in cameras:
        img = np.zeros((cam.height, cam.width), dtype=np.uint8)
        s = _silhouette(cam, pts, grid.voxel_size) if len(pts) else None
        if s is not None:
            roi, u0, v0 = s
            img[v0:v0 + roi.shape[0], u0:u0 + roi.shape[1]] = roi
        out.append(img)
    return out


class ReferenceRecarver:
    """Grids -> the same hulls carved again through ``reference`` (module docstring).

    The hull is carved again on its own lattice (origin, voxel size, window): the candidate
    voxels are its occupied box widened by ``pad`` voxels across (x, y) and one along z, within
    the grid, and a candidate is kept when its centre falls inside every reference camera's
    silhouette of the hull (each camera projects only the candidates the ones before kept). The
    occupied voxels are always kept (they are inside their own silhouettes), so the result
    contains the input; what is added is the reference rig's ghost volume.

    Parameters
    ----------
    reference : Rig
        The rig the model's training frames were carved with (``PoseEstimator.reference_rig_``).
    pad : int
        Voxels the candidate box extends beyond the occupied box across (6: on the 8-camera
        test frames the ghost volume added with 4 and with 10 was the same to 5 digits).
    """

    def __init__(self, reference: Rig, pad: int = 6):
        self.reference = reference
        self.cameras = list(reference)
        self.pad = int(pad)

    def __call__(self, grid: VoxelGrid) -> VoxelGrid:
        from .surface import occupied_box

        occ = grid.occupancy
        box = occupied_box(occ)
        if box is None:
            raise VoxposeError("empty voxel grid: nothing to re-carve")
        l = grid.voxel_size
        blo = np.array([b.start for b in box])
        pts = grid.index_to_world(np.argwhere(occ[box]) + blo)  # the box only: faster
        lo = np.maximum(blo - np.array([self.pad, self.pad, 1]), 0)
        hi = np.minimum([b.stop for b in box] + np.array([self.pad, self.pad, 1]),
                        occ.shape)
        n = tuple(int(x) for x in hi - lo)
        # the candidates' centres as three axes (float32: a voxel is ~3 cm, float32 resolves
        # micrometres); the first camera sees the whole lattice by broadcasting, the others
        # only the candidates kept before them
        c0 = grid.index_to_world(lo)
        ax = [(c0[a] + l * np.arange(n[a])).astype(np.float32) for a in range(3)]
        ids = None
        for cam in self.cameras:
            s = _silhouette(cam, pts, l)
            if s is None:  # the hull out of this camera's view: it keeps no candidate
                ids = np.zeros(0, dtype=np.int64)
                break
            roi, u0, v0 = s
            if ids is None:
                u, v, front, _ = _pixels(cam, ax[0][:, None, None], ax[1][None, :, None],
                                         ax[2][None, None, :])
                u, v, front = u.reshape(-1), v.reshape(-1), front.reshape(-1)
                ids = np.arange(u.size)
            else:
                i, j, k = np.unravel_index(ids, n)
                u, v, front, _ = _pixels(cam, ax[0][i], ax[1][j], ax[2][k])
            u -= u0
            v -= v0
            ok = front & (u >= 0) & (u < roi.shape[1]) & (v >= 0) & (v < roi.shape[0])
            hit = np.zeros(len(ids), dtype=bool)
            hit[ok] = roi[v[ok].astype(np.int64), u[ok].astype(np.int64)] > 0
            ids = ids[hit]
        kept = np.zeros(int(np.prod(n)), dtype=bool)
        kept[ids] = True
        out = occ.copy()
        out[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] |= kept.reshape(n)
        return VoxelGrid(grid.origin, grid.voxel_size, out)
