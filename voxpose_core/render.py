"""Exact silhouettes of a body of ellipsoids in calibrated cameras, lens distortion included.

A pixel is foreground iff the ray through its centre (distortion undone, so the image is what a
real lens would record) meets an ellipsoid in front of the camera. In the optical frame a ray is
X = s d (s > 0, d = (x, y, 1) with x, y the undistorted normalized coordinates of the pixel) and
an ellipsoid is (X - c)^T A (X - c) <= 1 (c, A already in the optical frame). Substituting gives
s^2 d^T A d - 2 s d^T A c + (c^T A c - 1) <= 0, which has a real solution iff the discriminant

    q(d) = (d^T m)^2 - k d^T A d >= 0,     m = A c,  k = c^T A c - 1,

i.e. iff d lies in the quadric cone  d^T (m m^T - k A) d >= 0  (the ellipsoid's outline, a conic
in the normalized image). The hit is in front of the camera iff the larger root is positive:
always when the camera is inside (k < 0), otherwise iff d^T m > 0. When the whole ellipsoid is in
front of the camera (z > 0 everywhere) the back nappe of the cone never meets the image plane and
the sign test is skipped.

Per pixel and ellipsoid this is a handful of multiply-adds on precomputed per-pixel normalized
coordinates, restricted to a conservative pixel bounding box: the outline's exact bounding box
in normalized coordinates (planes through the camera centre tangent to the ellipsoid), turned
into pixel rows/columns through per-column and per-row ranges of the undistorted coordinates, so
that distortion (which bends straight lines) can only enlarge the box, never clip the outline.
"""

from __future__ import annotations

import numpy as np

from .camera import Camera

# Widen every normalized bounding box by this much (~0.005 px at f = 500): float32 round-off
# of the per-pixel test must never find a pixel the box excluded.
_BOX_MARGIN = 1e-5


class _Lens:
    """Per-intrinsics precomputation: normalized coordinates of every pixel and their ranges.

    Depends only on size, K and D, so the cameras of a rig sharing a lens model share one.
    """

    def __init__(self, cam: Camera):
        d = cam.pixel_rays()  # (H, W, 3), unit, optical frame
        x = d[..., 0] / d[..., 2]
        y = d[..., 1] / d[..., 2]
        # Separable (no distortion, no skew): x depends on the column only, y on the row only,
        # and the test becomes an outer sum, a third of the work.
        self.separable = bool(np.allclose(x, x[:1], atol=1e-9) and
                              np.allclose(y, y[:, :1], atol=1e-9))
        if self.separable:
            self.xr = np.ascontiguousarray(x[0], dtype=np.float32)      # (W,)
            self.yc = np.ascontiguousarray(y[:, 0], dtype=np.float32)   # (H,)
        self.x = x.astype(np.float32)
        self.y = y.astype(np.float32)
        # Column u can hold a pixel with x0 <= x <= x1 only if [colmin, colmax] meets [x0, x1].
        self.colmin, self.colmax = x.min(axis=0), x.max(axis=0)
        self.rowmin, self.rowmax = y.min(axis=1), y.max(axis=1)
        mono = lambda a: bool(np.all(np.diff(a) >= 0))  # noqa: E731
        self.col_sorted = mono(self.colmin) and mono(self.colmax)
        self.row_sorted = mono(self.rowmin) and mono(self.rowmax)

    @staticmethod
    def key(cam: Camera) -> tuple:
        return (cam.width, cam.height, cam.K.tobytes(), cam.D.tobytes())


class _View:
    """One camera: its pose and (shared) lens tables."""

    def __init__(self, cam: Camera, lens: _Lens):
        self.cam = cam
        self.R = cam.R
        self.t = cam.t
        self.H, self.W = cam.height, cam.width
        self.lens = lens
        for name in ("separable", "x", "y", "colmin", "colmax", "rowmin", "rowmax"):
            setattr(self, name, getattr(lens, name))
        if lens.separable:
            self.xr, self.yc = lens.xr, lens.yc
        # Own copies of the flags, so that a test may force the scanning path on one view.
        self.col_sorted, self.row_sorted = lens.col_sorted, lens.row_sorted

    # ------------------------------------------------------------------ boxes
    def _range(self, lo, hi, vmin, vmax, sorted_):
        """Index ranges [a, b) of the columns (rows) whose coordinate range meets [lo, hi]."""
        if sorted_:
            a = np.searchsorted(vmax, lo, side="left")
            b = np.searchsorted(vmin, hi, side="right")
            return a, b
        a = np.empty(len(lo), dtype=np.int64)
        b = np.empty(len(lo), dtype=np.int64)
        for i, (l, h) in enumerate(zip(lo, hi)):
            hit = np.flatnonzero((vmax >= l) & (vmin <= h))
            a[i], b[i] = (hit[0], hit[-1] + 1) if hit.size else (0, 0)
        return a, b

    def render_mask(self, centres: np.ndarray, A: np.ndarray, Binv: np.ndarray,
                    out: np.ndarray | None = None) -> np.ndarray:
        """Boolean silhouette (H, W) of ellipsoids (E, 3), (E, 3, 3) with inverses Binv."""
        R, H, W = self.R, self.H, self.W
        if out is None:
            out = np.zeros((H, W), dtype=bool)
        c = centres @ R.T + self.t                      # (E, 3) optical frame
        Ac = np.einsum("ij,ejk,lk->eil", R, A, R)       # R A R^T
        B = np.einsum("ij,ejk,lk->eil", R, Binv, R)     # (R A R^T)^-1 = R A^-1 R^T
        m = np.einsum("eij,ej->ei", Ac, c)
        k = np.einsum("ei,ei->e", c, m) - 1.0
        Mq = m[:, :, None] * m[:, None, :] - k[:, None, None] * Ac   # the outline cone
        # Depth range of each ellipsoid: c_z -+ sqrt(B_zz).
        hz = np.sqrt(np.maximum(B[:, 2, 2], 0.0))
        front = c[:, 2] - hz > 1e-9 * (1.0 + np.abs(c[:, 2]))   # entirely in front
        behind = c[:, 2] + hz <= 0.0
        # Tangent planes through the centre, n = (1, 0, -x0): (c_x - x0 c_z)^2 = n^T B n, a
        # quadratic in x0 whose roots bound the outline (likewise y).
        box = np.zeros((len(c), 4))  # x0, x1, y0, y1
        ok = front & (k > 0)
        for axis in (0, 1):
            a2 = c[:, 2] ** 2 - B[:, 2, 2]
            b2 = c[:, axis] * c[:, 2] - B[:, axis, 2]
            c2 = c[:, axis] ** 2 - B[:, axis, axis]
            disc = np.sqrt(np.maximum(b2 * b2 - a2 * c2, 0.0))
            with np.errstate(divide="ignore", invalid="ignore"):
                r0 = (b2 - disc) / a2
                r1 = (b2 + disc) / a2
            box[:, 2 * axis] = np.where(ok, r0 - _BOX_MARGIN, -np.inf)
            box[:, 2 * axis + 1] = np.where(ok, r1 + _BOX_MARGIN, np.inf)
        u0, u1 = self._range(box[:, 0], box[:, 1], self.colmin, self.colmax, self.col_sorted)
        v0, v1 = self._range(box[:, 2], box[:, 3], self.rowmin, self.rowmax, self.row_sorted)
        for e in range(len(c)):  # a loop over ellipsoids; all pixel work is vectorized
            if behind[e]:
                continue
            if k[e] <= 0.0:  # the camera is inside this ellipsoid: every ray hits it
                out[:] = True
                return out
            a_, b_, c_, d_ = int(u0[e]), int(u1[e]), int(v0[e]), int(v1[e])
            if b_ <= a_ or d_ <= c_:
                continue
            # Scale the homogeneous cone to order one so that float32 keeps its precision.
            Mn = Mq[e] / np.abs(Mq[e]).max()
            M00, M01, M02 = float(Mn[0, 0]), float(2 * Mn[0, 1]), float(2 * Mn[0, 2])
            M11, M12, M22 = float(Mn[1, 1]), float(2 * Mn[1, 2]), float(Mn[2, 2])
            if front[e] and self.separable:
                xr = self.xr[a_:b_]
                yc = self.yc[c_:d_]
                qx = (M00 * xr + M02) * xr                       # (w,)
                qy = (M11 * yc + M12) * yc + M22                 # (h,)
                q = np.multiply.outer(yc * M01, xr)
                q += qx
                q += qy[:, None]
                out[c_:d_, a_:b_] |= q >= 0.0
                continue
            X = self.x[c_:d_, a_:b_]
            Y = self.y[c_:d_, a_:b_]
            q = X * M00
            q += Y * M01
            q += M02
            q *= X
            t = Y * M11
            t += M12
            t *= Y
            q += t
            hit = q >= -M22
            if not front[e]:  # straddles the camera plane: keep the nappe in front
                mn = m[e] / np.abs(m[e]).max()
                hit &= (X * float(mn[0]) + Y * float(mn[1]) + float(mn[2])) > 0.0
            out[c_:d_, a_:b_] |= hit
        return out


class SilhouetteRenderer:
    """Renders ellipsoid bodies into every camera of a rig.

    Parameters
    ----------
    cameras : iterable of Camera
        A list of cameras or a ``Rig`` (anything iterating cameras). The per-pixel rays are
        computed once, here, and shared by cameras with the same size, K and D.
    """

    def __init__(self, cameras):
        self.cameras = list(cameras)
        lenses = {}
        for cam in self.cameras:
            if _Lens.key(cam) not in lenses:
                lenses[_Lens.key(cam)] = _Lens(cam)
        self._views = [_View(cam, lenses[_Lens.key(cam)]) for cam in self.cameras]

    def __len__(self) -> int:
        return len(self.cameras)

    def render_masks(self, centres, A) -> list:
        """Boolean silhouettes of one frame.

        Parameters
        ----------
        centres : ndarray of shape (E, 3)
            World ellipsoid centres.
        A : ndarray of shape (E, 3, 3)
            World shape matrices (x inside iff (x - c)^T A (x - c) <= 1).

        Returns
        -------
        masks : list of ndarray of shape (H, W), bool, one per camera
        """
        centres = np.asarray(centres, dtype=np.float64)
        A = np.asarray(A, dtype=np.float64)
        if centres.ndim != 2 or A.ndim != 3 or A.shape != centres.shape + (3,):
            raise ValueError(f"render: one frame of centres (E, 3) and A (E, 3, 3) expected, "
                             f"got {centres.shape} and {A.shape} (use render_sequence)")
        Binv = np.linalg.inv(A) if len(A) else A
        return [v.render_mask(centres, A, Binv) for v in self._views]

    def render(self, centres, A) -> list:
        """Silhouettes of one frame as the contract's images.

        Parameters
        ----------
        centres : ndarray of shape (E, 3)
        A : ndarray of shape (E, 3, 3)

        Returns
        -------
        images : list of ndarray of shape (H, W), uint8, 0 background, 255 person
        """
        out = []
        for mask in self.render_masks(centres, A):
            img = mask.view(np.uint8)
            img *= 255  # in place: bool True (1) -> 255
            out.append(img)
        return out

    def render_sequence(self, centres, A):
        """Yield :meth:`render` of every frame of (F, E, 3), (F, E, 3, 3)."""
        for c, a in zip(centres, A):
            yield self.render(c, a)


def outline_conic(cam: Camera, centre, A) -> np.ndarray:
    """The ellipsoid's outline as a conic in undistorted *pixel* coordinates.

    Returns C (3, 3) with the outline {p = (u, v, 1): p^T C p >= 0} (for an ellipsoid entirely in
    front of the camera, in the absence of distortion it is exactly the rendered region).
    """
    c = cam.R @ np.asarray(centre, float) + cam.t
    Ac = cam.R @ np.asarray(A, float) @ cam.R.T
    m = Ac @ c
    k = c @ m - 1.0
    Kinv = np.linalg.inv(cam.K)
    return Kinv.T @ (np.outer(m, m) - k * Ac) @ Kinv
