"""A calibrated pinhole camera with OpenCV plumb_bob distortion.

Conventions (docs/interfaces.md): world frame REP 103, optical frame z forward, x right, y down,
``X_cam = R @ X_world + t``. Pixel coordinates have (0, 0) at the centre of the top-left pixel,
as in OpenCV.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Camera:
    """One calibrated camera.

    Parameters
    ----------
    name : str
        ``[A-Za-z0-9_]+``, unique in a rig.
    width, height : int
        Image size in pixels.
    K : ndarray of shape (3, 3)
        Intrinsics.
    D : ndarray of shape (5,)
        plumb_bob distortion ``k1, k2, p1, p2, k3`` (zeros for none).
    R : ndarray of shape (3, 3)
        Rotation world -> optical.
    t : ndarray of shape (3,)
        Translation in metres, ``X_cam = R @ X_world + t``.
    """

    name: str
    width: int
    height: int
    K: np.ndarray
    D: np.ndarray = field(default_factory=lambda: np.zeros(5))
    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    t: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self):
        self.width = int(self.width)
        self.height = int(self.height)
        self.K = np.asarray(self.K, dtype=np.float64).reshape(3, 3)
        D = np.asarray(self.D, dtype=np.float64).ravel()
        if D.size < 5:
            D = np.concatenate([D, np.zeros(5 - D.size)])
        self.D = D[:5]
        self.R = np.asarray(self.R, dtype=np.float64).reshape(3, 3)
        self.t = np.asarray(self.t, dtype=np.float64).reshape(3)

    # ------------------------------------------------------------------ geometry
    @property
    def centre(self) -> np.ndarray:
        """Camera centre in world coordinates, shape (3,)."""
        return -self.R.T @ self.t

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(self.D != 0.0))

    def world_to_camera(self, X: np.ndarray) -> np.ndarray:
        """World points (..., 3) -> optical-frame points (..., 3)."""
        X = np.asarray(X, dtype=np.float64)
        return X @ self.R.T + self.t

    def distort_normalized(self, x: np.ndarray, y: np.ndarray):
        """Apply plumb_bob distortion to normalized image coordinates (same as OpenCV)."""
        k1, k2, p1, p2, k3 = self.D
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return xd, yd

    def project(self, X: np.ndarray, return_depth: bool = False):
        """Project world points to pixels, lens distortion included.

        Parameters
        ----------
        X : ndarray of shape (..., 3)
            World points.
        return_depth : bool
            Also return the optical-frame depth z (points with z <= 0 are behind the camera;
            their pixel coordinates are meaningless).

        Returns
        -------
        uv : ndarray of shape (..., 2)
        z : ndarray of shape (...), only if ``return_depth``.
        """
        Xc = self.world_to_camera(X)
        z = Xc[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            x = Xc[..., 0] / z
            y = Xc[..., 1] / z
        if self.has_distortion:
            x, y = self.distort_normalized(x, y)
        K = self.K
        u = K[0, 0] * x + K[0, 1] * y + K[0, 2]
        v = K[1, 1] * y + K[1, 2]
        uv = np.stack([u, v], axis=-1)
        return (uv, z) if return_depth else uv

    def fold_radius2(self) -> float:
        """Squared ideal normalized radius where the radial lens polynomial folds back.

        ``r_d = r (1 + k1 r^2 + k2 r^4 + k3 r^6)`` stops increasing where its derivative
        ``1 + 3 k1 s + 5 k2 s^2 + 7 k3 s^3`` (``s = r^2``) first vanishes; beyond it the model
        maps two rays to one pixel and the real lens is not described. Strong calibrations
        (e.g. Utrecht's k1 = -0.36) fold inside the image corners. ``inf`` if it never folds.
        """
        k1, k2, _, _, k3 = self.D
        roots = np.roots([7.0 * k3, 5.0 * k2, 3.0 * k1, 1.0]) if (k1, k2, k3) != (0, 0, 0) \
            else np.array([])
        s = [r.real for r in np.atleast_1d(roots) if abs(r.imag) < 1e-12 and r.real > 0]
        return float(min(s)) if s else float("inf")

    def undistort_normalized(self, xd: np.ndarray, yd: np.ndarray, iterations: int = 8,
                             return_valid: bool = False):
        """Invert :meth:`distort_normalized`: distorted -> ideal normalized coordinates.

        OpenCV's ``undistortPoints`` (a fixed-point iteration) gives the start; Newton steps on
        the exact plumb_bob model then polish it, because the fixed-point iteration alone leaves
        errors of a fraction of a pixel towards the corners of strongly distorted lenses (and
        ``cv2.undistortPointsIter`` is gone from OpenCV 5). A point with no preimage inside the
        fold radius (see :meth:`fold_radius2`) gets the ideal point at the fold radius in its
        direction, and is flagged invalid.

        Parameters
        ----------
        xd, yd : ndarray of shape (N,)
            Distorted normalized coordinates.
        return_valid : bool
            Also return the mask of points that were inverted exactly.

        Returns
        -------
        x, y : ndarray of shape (N,)
        valid : ndarray of shape (N,), bool, only if ``return_valid``.
        """
        import cv2

        xd = np.asarray(xd, dtype=np.float64).ravel()
        yd = np.asarray(yd, dtype=np.float64).ravel()
        if not self.has_distortion:
            out = (xd.copy(), yd.copy())
            return out + (np.ones(xd.shape, dtype=bool),) if return_valid else out
        pts = np.stack([xd, yd], axis=-1).reshape(-1, 1, 2)
        start = cv2.undistortPoints(
            pts, np.eye(3), self.D, R=None, P=None,
            criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12),
        ).reshape(-1, 2)
        x, y = start[:, 0].copy(), start[:, 1].copy()
        s_fold = self.fold_radius2()
        # Start inside the fold, so Newton finds the physical (smaller) of the two preimages.
        r2 = x * x + y * y
        shrink = np.where(r2 > 0.95 * s_fold, np.sqrt(0.95 * s_fold / np.maximum(r2, 1e-300)), 1.0)
        x, y = x * shrink, y * shrink
        k1, k2, p1, p2, k3 = self.D
        for _ in range(iterations):
            fx, fy = self.distort_normalized(x, y)
            ex, ey = fx - xd, fy - yd
            r2 = x * x + y * y
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            dradial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d radial / d r2
            a = radial + 2.0 * x * x * dradial + 2.0 * p1 * y + 6.0 * p2 * x
            b = 2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y
            d = radial + 2.0 * y * y * dradial + 6.0 * p1 * y + 2.0 * p2 * x
            det = a * d - b * b  # the Jacobian is symmetric
            ok = np.abs(det) > 1e-12
            det = np.where(ok, det, 1.0)
            x = x - np.where(ok, (d * ex - b * ey) / det, 0.0)
            y = y - np.where(ok, (a * ey - b * ex) / det, 0.0)
        fx, fy = self.distort_normalized(x, y)
        valid = (np.hypot(fx - xd, fy - yd) < 1e-9) & (x * x + y * y <= s_fold)
        if not valid.all():
            bad = ~valid
            rd = np.maximum(np.hypot(xd[bad], yd[bad]), 1e-300)
            x[bad] = xd[bad] / rd * np.sqrt(s_fold)
            y[bad] = yd[bad] / rd * np.sqrt(s_fold)
        return (x, y, valid) if return_valid else (x, y)

    def pixel_rays(self, return_valid: bool = False):
        """Unit ray directions (optical frame) through every pixel centre, distortion undone.

        Parameters
        ----------
        return_valid : bool
            Also return which pixels the lens model reaches (see :meth:`fold_radius2`); the
            others get the ray at the fold radius in their direction.

        Returns
        -------
        rays : ndarray of shape (height, width, 3), float64
        valid : ndarray of shape (height, width), bool, only if ``return_valid``.
        """
        v, u = np.mgrid[0:self.height, 0:self.width].astype(np.float64)
        K = self.K
        # Invert the affine part exactly (skew included), then the lens.
        yn = (v.ravel() - K[1, 2]) / K[1, 1]
        xn = (u.ravel() - K[0, 2] - K[0, 1] * yn) / K[0, 0]
        x, y, valid = self.undistort_normalized(xn, yn, return_valid=True)
        d = np.stack([x, y, np.ones_like(x)], axis=-1)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        rays = d.reshape(self.height, self.width, 3)
        return (rays, valid.reshape(self.height, self.width)) if return_valid else rays


def look_at(eye, target, up=(0.0, 0.0, 1.0)):
    """World -> optical rotation and translation of a camera at ``eye`` looking at ``target``.

    Returns
    -------
    R : ndarray of shape (3, 3)
    t : ndarray of shape (3,)
    """
    eye = np.asarray(eye, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    up = np.asarray(up, dtype=np.float64)
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:  # looking straight up or down
        x = np.cross(z, np.array([1.0, 0.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])  # rows: optical axes in world coordinates
    return R, -R @ eye
