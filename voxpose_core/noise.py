"""Seeded segmentation noise for synthetic silhouettes.

Real background subtraction is imperfect: isolated wrong pixels (salt and pepper), a silhouette
that is systematically too thin or too fat (erosion/dilation), holes where the clothes match the
background, and a ragged outline (boundary jitter). Each model here is a small frozen dataclass
with ``apply(image, rng) -> image``; all randomness comes from a ``numpy.random.Generator``, so
the same seed gives the same images.

Specification strings, for the command line (``voxpose synth --noise ...``)::

    salt=0.01            flip each pixel with probability 0.01 (0 <-> 255)
    erode=1  dilate=2    morphological erosion / dilation by a disc of that radius (pixels)
    holes=3  holes=3:6   remove 3 random discs (radius 4 px, or 6) centred inside the person
    jitter=1.5  jitter=1.5:8
                         move the outline by a smooth random displacement field of that RMS
                         amplitude (pixels) and correlation length (default 6 px)

joined by commas and applied in the order written: ``"salt=0.01,erode=1,holes=3"``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import VoxposeError


def _disc(radius: int) -> np.ndarray:
    """A disc structuring element of the given pixel radius, uint8 (2r+1, 2r+1)."""
    r = int(radius)
    y, x = np.mgrid[-r:r + 1, -r:r + 1]
    return (x * x + y * y <= r * r + r).astype(np.uint8)  # "+ r": the usual digital disc


def _binary(img: np.ndarray) -> np.ndarray:
    """A silhouette as 0/255 uint8 (any non-zero is person, as the contract says)."""
    return np.where(np.asarray(img) != 0, np.uint8(255), np.uint8(0))


@dataclass(frozen=True)
class SaltPepper:
    """Flip every pixel independently with probability ``rate``."""

    rate: float

    def apply(self, img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        flip = rng.random(img.shape) < self.rate
        return np.where(flip, 255 - _binary(img), _binary(img)).astype(np.uint8)


@dataclass(frozen=True)
class Erode:
    """Morphological erosion by a disc of ``radius`` pixels (a thinner silhouette)."""

    radius: int

    def apply(self, img, rng=None):
        import cv2

        if self.radius <= 0:
            return _binary(img)
        # Outside the image counts as background, so a person cut by the border is eroded there.
        return cv2.erode(_binary(img), _disc(self.radius), borderType=cv2.BORDER_CONSTANT,
                         borderValue=0)


@dataclass(frozen=True)
class Dilate:
    """Morphological dilation by a disc of ``radius`` pixels (a fatter silhouette)."""

    radius: int

    def apply(self, img, rng=None):
        import cv2

        if self.radius <= 0:
            return _binary(img)
        return cv2.dilate(_binary(img), _disc(self.radius), borderType=cv2.BORDER_CONSTANT,
                          borderValue=0)


@dataclass(frozen=True)
class Holes:
    """Remove ``count`` discs of ``radius`` pixels centred on random person pixels."""

    count: int
    radius: float = 4.0

    def apply(self, img, rng):
        out = _binary(img)
        fg = np.flatnonzero(out)
        if fg.size == 0 or self.count <= 0:
            return out
        centres = fg[rng.integers(0, fg.size, size=int(self.count))]
        cy, cx = np.divmod(centres, out.shape[1])
        r = float(self.radius)
        ri = int(np.ceil(r))
        dy, dx = np.mgrid[-ri:ri + 1, -ri:ri + 1]
        keep = dx * dx + dy * dy <= r * r
        dy, dx = dy[keep], dx[keep]
        yy = (cy[:, None] + dy[None]).ravel()
        xx = (cx[:, None] + dx[None]).ravel()
        ok = (yy >= 0) & (yy < out.shape[0]) & (xx >= 0) & (xx < out.shape[1])
        out[yy[ok], xx[ok]] = 0
        return out


@dataclass(frozen=True)
class Jitter:
    """Warp the silhouette by a smooth random displacement field (a ragged outline).

    Each pixel takes the value at its position displaced by (dx, dy), two independent Gaussian
    fields smoothed over ``scale`` pixels and scaled to an RMS of ``amplitude`` pixels; away from
    the outline this changes nothing.
    """

    amplitude: float
    scale: float = 6.0

    def apply(self, img, rng):
        import cv2

        out = _binary(img)
        if self.amplitude <= 0:
            return out
        h, w = out.shape
        field = rng.standard_normal((2, h, w)).astype(np.float32)
        k = int(2 * np.ceil(3 * self.scale) + 1)
        for i in range(2):
            field[i] = cv2.GaussianBlur(field[i], (k, k), self.scale,
                                        borderType=cv2.BORDER_REFLECT)
            rms = float(np.sqrt(np.mean(field[i] ** 2)))
            field[i] *= self.amplitude / max(rms, 1e-12)
        v, u = np.mgrid[0:h, 0:w].astype(np.float32)
        return cv2.remap(out, u + field[0], v + field[1], interpolation=cv2.INTER_NEAREST,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def _number(key: str, text: str, kind=float, minimum=0.0):
    try:
        value = kind(text)
    except ValueError:
        raise VoxposeError(f"noise spec: '{key}' needs a number, got '{text}'") from None
    if not value >= minimum:
        raise VoxposeError(f"noise spec: '{key}' must be >= {minimum}, got {text}")
    return value


def parse_noise_spec(spec: str | None) -> list:
    """Noise models from a specification string such as ``"salt=0.01,erode=1,holes=3"``.

    Empty, None or "none" give no models. Unknown names and bad values raise VoxposeError.

    Returns
    -------
    models : list of noise models, in the order written
    """
    if spec is None or not spec.strip() or spec.strip().lower() == "none":
        return []
    models = []
    for item in spec.split(","):
        item = item.strip()
        if not item:
            continue
        key, sep, value = item.partition("=")
        key = key.strip().lower()
        if not sep:
            raise VoxposeError(f"noise spec: '{item}' is not name=value")
        parts = value.split(":")
        if key in ("salt", "saltpepper"):  # both ways: salt AND pepper
            rate = _number(key, parts[0])
            if rate > 1:
                raise VoxposeError(f"noise spec: '{key}' is a probability, got {parts[0]}")
            models.append(SaltPepper(rate))
        elif key in ("erode", "dilate"):
            r = _number(key, parts[0], int)
            models.append(Erode(r) if key == "erode" else Dilate(r))
        elif key == "holes":
            n = _number(key, parts[0], int)
            r = _number(key, parts[1]) if len(parts) > 1 else 4.0
            models.append(Holes(n, r))
        elif key == "jitter":
            a = _number(key, parts[0])
            s = _number(key, parts[1], minimum=0.5) if len(parts) > 1 else 6.0
            models.append(Jitter(a, s))
        else:
            raise VoxposeError(f"noise spec: unknown model '{key}' "
                               "(known: salt, erode, dilate, holes, jitter)")
    return models


def apply_noise(images, models, rng=None):
    """Apply noise models, in order, to every image.

    Parameters
    ----------
    images : ndarray of shape (H, W) or (N, H, W), or a list of (H, W) arrays
        uint8 silhouettes (non-zero = person).
    models : sequence of noise models (from :func:`parse_noise_spec`) or a spec string
    rng : numpy.random.Generator or int, optional
        The source of randomness (an int is a seed). Images are processed in order, so the same
        generator state gives the same output.

    Returns
    -------
    Same kind as ``images``: uint8 0/255 silhouettes.
    """
    if isinstance(models, str):
        models = parse_noise_spec(models)
    rng = np.random.default_rng(rng)
    single = isinstance(images, np.ndarray) and images.ndim == 2
    stacked = isinstance(images, np.ndarray) and images.ndim == 3
    seq = [images] if single else list(images)
    out = []
    for img in seq:
        img = _binary(img)
        for m in models:
            img = m.apply(img, rng)
        out.append(img)
    if single:
        return out[0]
    if stacked:
        return np.stack(out)
    return out
