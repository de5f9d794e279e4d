"""Background subtraction for real cameras: silhouettes from colour frames and an empty room.

The paper leaves silhouette extraction out of scope ("simple background subtraction in
controlled environments, or an adaptive background model"). This module gives both:

* :class:`BackgroundModel`: per-pixel statistics of the empty room in HSV (circular mean and
  spread of hue, mean and spread of saturation and value), learned from background frames. A
  pixel is foreground when any channel departs from the background by more than that channel's
  threshold, ``max(abs_threshold, k_sigma * std)``. Hue is trusted only where the pixel is
  coloured (saturation above ``min_saturation`` in the frame or in the background), since hue is
  noise on grey pixels. Value alone responds to shadows, so its threshold is the largest.
* :class:`AdaptiveBackgroundModel`: the same, with a running average of the statistics updated
  on the pixels judged background (so a person standing still is not absorbed), for slow
  lighting changes.

Masks are cleaned by a morphological opening (specks), a closing (small gaps) and by keeping
only the large connected components.

Frames are BGR ``uint8 (H, W, 3)`` as OpenCV decodes them; masks are ``uint8 (H, W)``,
0 background, 255 person, the contract's silhouette format.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterable, Iterator

import cv2
import numpy as np

from .errors import VoxposeError

HUE_PERIOD = 180.0  # OpenCV's 8-bit hue is 0..179 (degrees / 2)


class SegmentationError(VoxposeError, ValueError):
    """A frame that does not fit the background model, or an unusable video."""


# ------------------------------------------------------------------------------ pure numerics
def to_hsv(frame_bgr: np.ndarray) -> np.ndarray:
    """BGR uint8 (H, W, 3) -> HSV float32 (H, W, 3), H in [0, 180), S and V in [0, 255]."""
    frame = np.asarray(frame_bgr)
    if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
        raise SegmentationError(f"expected a BGR uint8 (H, W, 3) frame, got {frame.dtype} "
                                f"{frame.shape}")
    return cv2.cvtColor(frame, cv2.COLOR_BGR2HSV).astype(np.float32)


def hue_difference(h1: np.ndarray, h2: np.ndarray) -> np.ndarray:
    """Circular absolute hue difference, in OpenCV hue units (0..90)."""
    d = np.abs(h1 - h2)
    return np.minimum(d, HUE_PERIOD - d)


def hsv_statistics(frames_hsv: np.ndarray):
    """Per-pixel background statistics.

    Parameters
    ----------
    frames_hsv : ndarray (F, H, W, 3), float32

    Returns
    -------
    mean : ndarray (H, W, 3), float32
        Circular mean of hue, plain mean of S and V.
    std : ndarray (H, W, 3), float32
        Circular spread of hue (in hue units), plain std of S and V.
    """
    f = np.asarray(frames_hsv, dtype=np.float32)
    ang = f[..., 0] * (2 * np.pi / HUE_PERIOD)
    c, s = np.cos(ang).mean(0), np.sin(ang).mean(0)
    hue = (np.arctan2(s, c) * (HUE_PERIOD / (2 * np.pi))) % HUE_PERIOD
    # circular std: sqrt(-2 ln R), R the mean resultant length
    R = np.clip(np.hypot(c, s), 1e-6, 1.0)
    hue_std = np.sqrt(-2.0 * np.log(R)) * (HUE_PERIOD / (2 * np.pi))
    mean = np.stack([hue, f[..., 1].mean(0), f[..., 2].mean(0)], axis=-1)
    std = np.stack([hue_std, f[..., 1].std(0), f[..., 2].std(0)], axis=-1)
    return mean.astype(np.float32), std.astype(np.float32)


def foreground_raw(hsv: np.ndarray, mean: np.ndarray, thresholds: np.ndarray,
                   min_saturation: float) -> np.ndarray:
    """Per-pixel foreground test before clean-up.

    Parameters
    ----------
    hsv : ndarray (H, W, 3) float32
    mean : ndarray (H, W, 3) float32
    thresholds : ndarray (H, W, 3) float32
        Per-pixel, per-channel thresholds.
    min_saturation : float
        Hue counts only where the frame or the background is at least this saturated.

    Returns
    -------
    mask : ndarray (H, W) bool
    """
    dh = hue_difference(hsv[..., 0], mean[..., 0])
    coloured = np.maximum(hsv[..., 1], mean[..., 1]) >= min_saturation
    return (((dh > thresholds[..., 0]) & coloured)
            | (np.abs(hsv[..., 1] - mean[..., 1]) > thresholds[..., 1])
            | (np.abs(hsv[..., 2] - mean[..., 2]) > thresholds[..., 2]))


def clean_mask(mask: np.ndarray, open_size: int = 3, close_size: int = 7,
               min_area: int = 500, keep_fraction: float = 0.1) -> np.ndarray:
    """Morphological clean-up and large-component selection.

    Parameters
    ----------
    mask : ndarray (H, W), bool or uint8 (non-zero = foreground)
    open_size : int
        Elliptical opening kernel (removes specks); 0 or 1 disables.
    close_size : int
        Elliptical closing kernel (bridges small gaps); 0 or 1 disables.
    min_area : int
        Components smaller than this many pixels are dropped.
    keep_fraction : float
        Components smaller than this fraction of the largest one are dropped.

    Returns
    -------
    mask : ndarray (H, W), uint8, 0 or 255
    """
    m = (np.asarray(mask) != 0).astype(np.uint8)
    if open_size > 1:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (open_size, open_size))
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, k)
    if close_size > 1:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (close_size, close_size))
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, k)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    if n <= 1:
        return np.zeros(m.shape, dtype=np.uint8)
    area = stats[1:, cv2.CC_STAT_AREA]
    keep = (area >= min_area) & (area >= keep_fraction * area.max())
    lut = np.zeros(n, dtype=np.uint8)
    lut[1:][keep] = 255
    return lut[labels]


def read_video(path, start: int = 0, count: int | None = None,
               step: int = 1) -> Iterator[np.ndarray]:
    """BGR frames ``start, start + step, ...`` (at most ``count``) of a video file."""
    path = Path(path)
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise SegmentationError(f"{path}: cannot open the video")
    try:
        i = yielded = 0
        while count is None or yielded < count:
            ok, frame = cap.read()
            if not ok:
                break
            if i >= start and (i - start) % step == 0:
                yielded += 1
                yield frame
            i += 1
    finally:
        cap.release()


# ------------------------------------------------------------------------------ models
class BackgroundModel:
    """Per-pixel HSV background model with per-channel thresholds.

    Parameters
    ----------
    thresholds : tuple of 3 float
        Absolute thresholds for hue (OpenCV units, 0..90), saturation and value (0..255).
    k_sigma : float
        Per-pixel thresholds are ``max(thresholds, k_sigma * std)``, so flickering pixels (a
        monitor, a fluorescent tube) need a larger departure.
    min_saturation : float
        Hue is used only where the frame or the background is at least this saturated.
    open_size, close_size, min_area, keep_fraction :
        Clean-up, see :func:`clean_mask`.

    Attributes
    ----------
    mean_ : ndarray (H, W, 3) float32
    std_ : ndarray (H, W, 3) float32
    thresholds_ : ndarray (H, W, 3) float32
    """

    def __init__(self, thresholds=(10.0, 40.0, 45.0), k_sigma: float = 4.0,
                 min_saturation: float = 40.0, open_size: int = 3, close_size: int = 7,
                 min_area: int = 500, keep_fraction: float = 0.1):
        self.thresholds = tuple(float(t) for t in thresholds)
        self.k_sigma = float(k_sigma)
        self.min_saturation = float(min_saturation)
        self.open_size = int(open_size)
        self.close_size = int(close_size)
        self.min_area = int(min_area)
        self.keep_fraction = float(keep_fraction)

    def fit(self, frames: Iterable[np.ndarray]) -> "BackgroundModel":
        """Learn the empty room from BGR frames (an iterable of (H, W, 3) uint8)."""
        hsv = np.stack([to_hsv(f) for f in frames])
        if hsv.shape[0] == 0:
            raise SegmentationError("no background frames to learn from")
        self.mean_, self.std_ = hsv_statistics(hsv)
        self._update_thresholds()
        return self

    def fit_video(self, path, count: int | None = None, step: int = 1) -> "BackgroundModel":
        """Learn from (at most ``count`` frames of) an empty-room video file."""
        frames = list(read_video(path, count=count, step=step))
        if not frames:
            raise SegmentationError(f"{path}: no frames")
        return self.fit(frames)

    def _update_thresholds(self):
        self.thresholds_ = np.maximum(np.asarray(self.thresholds, np.float32),
                                      self.k_sigma * self.std_).astype(np.float32)

    def _check(self, frame):
        if not hasattr(self, "mean_"):
            raise SegmentationError("the background model is not fitted")
        if frame.shape[:2] != self.mean_.shape[:2]:
            raise SegmentationError(
                f"frame is {frame.shape[1]}x{frame.shape[0]}, the background model is "
                f"{self.mean_.shape[1]}x{self.mean_.shape[0]}")

    def raw(self, frame: np.ndarray) -> np.ndarray:
        """Foreground before clean-up, bool (H, W)."""
        self._check(np.asarray(frame))
        return foreground_raw(to_hsv(frame), self.mean_, self.thresholds_, self.min_saturation)

    def apply(self, frame: np.ndarray) -> np.ndarray:
        """Silhouette of one BGR frame: uint8 (H, W), 0 background, 255 person."""
        return clean_mask(self.raw(frame), self.open_size, self.close_size, self.min_area,
                          self.keep_fraction)


class AdaptiveBackgroundModel(BackgroundModel):
    """:class:`BackgroundModel` whose statistics follow slow changes (running average).

    After each :meth:`apply`, the mean and variance move towards the frame by a fraction
    ``alpha`` on the pixels judged background and by the much smaller ``foreground_alpha`` on
    the silhouette (dilated by ``guard`` pixels, so the person's fringe does not leak in). The
    small foreground rate matters: with none, background pixels misjudged after a lighting change
    would never recover and the silhouette would grow without end; being small, a still person is
    absorbed only very slowly (about ``1 / foreground_alpha`` frames).

    Parameters
    ----------
    alpha : float
        Learning rate of the running average on background pixels (per frame).
    foreground_alpha : float
        Learning rate on the (dilated) silhouette.
    guard : int
        Dilation (pixels) of the silhouette learned at ``foreground_alpha``. 0 (the default)
        keeps a global lighting change from stalling in a ring around the person, which would
        then join the silhouette; a guard suits scenes with motion-blurred edges and steady light.
    **kwargs :
        As :class:`BackgroundModel`.
    """

    def __init__(self, alpha: float = 0.05, foreground_alpha: float = 0.002, guard: int = 0,
                 **kwargs):
        super().__init__(**kwargs)
        self.alpha = float(alpha)
        self.foreground_alpha = float(foreground_alpha)
        self.guard = int(guard)

    def apply(self, frame: np.ndarray) -> np.ndarray:
        self._check(np.asarray(frame))
        hsv = to_hsv(frame)
        mask = clean_mask(foreground_raw(hsv, self.mean_, self.thresholds_, self.min_saturation),
                          self.open_size, self.close_size, self.min_area, self.keep_fraction)
        self.update(hsv, mask)
        return mask

    def update(self, hsv: np.ndarray, mask: np.ndarray):
        """Running-average update of the statistics on the background pixels of ``mask``."""
        fg = mask != 0
        if self.guard > 1:
            k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (self.guard, self.guard))
            fg = cv2.dilate(fg.astype(np.uint8), k) != 0
        a = np.where(fg, np.float32(self.foreground_alpha), np.float32(self.alpha))[..., None]
        d = hsv - self.mean_
        # hue: step along the shorter way round the circle
        d[..., 0] = (d[..., 0] + HUE_PERIOD / 2) % HUE_PERIOD - HUE_PERIOD / 2
        var = self.std_ ** 2
        self.mean_ = self.mean_ + a * d
        self.mean_[..., 0] %= HUE_PERIOD
        # the spread learns on background pixels only: a person's departure would inflate it
        # (and the thresholds with it) far faster than the slow mean absorbs them
        bg = ~fg
        self.std_[bg] = np.sqrt((1 - a[bg]) * (var[bg] + a[bg] * d[bg] ** 2))
        self._update_thresholds()


def segment_frames(model: BackgroundModel, frames: Iterable[np.ndarray]) -> Iterator[np.ndarray]:
    """Silhouettes of a stream of BGR frames, one uint8 (H, W) mask each."""
    for f in frames:
        yield model.apply(f)
