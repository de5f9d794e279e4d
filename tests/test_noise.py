"""Seeded segmentation noise (voxpose_core/noise.py)."""

import numpy as np
import pytest

from voxpose_core.errors import VoxposeError
from voxpose_core.noise import (
    Dilate, Erode, Holes, Jitter, SaltPepper, apply_noise, parse_noise_spec,
)


def blob(h=240, w=320, r=60, cx=160, cy=120):
    y, x = np.mgrid[0:h, 0:w]
    return np.where((x - cx) ** 2 + (y - cy) ** 2 <= r * r, 255, 0).astype(np.uint8)


def images(n=3):
    return [blob(cx=100 + 40 * i) for i in range(n)]


def test_parse_spec():
    m = parse_noise_spec("salt=0.01,erode=1,holes=3")
    assert m == [SaltPepper(0.01), Erode(1), Holes(3, 4.0)]
    assert parse_noise_spec(" dilate=2 , holes=2:7, jitter=1.5:4 ") == [
        Dilate(2), Holes(2, 7.0), Jitter(1.5, 4.0)]
    assert parse_noise_spec("") == parse_noise_spec(None) == parse_noise_spec("none") == []
    for bad in ("blur=2", "salt", "salt=x", "salt=2", "erode=-1"):
        with pytest.raises(VoxposeError, match="noise spec"):
            parse_noise_spec(bad)


def test_same_seed_same_images_different_seed_different():
    models = parse_noise_spec("salt=0.02,erode=1,holes=4:5,jitter=1.0")
    a = apply_noise(images(), models, np.random.default_rng(7))
    b = apply_noise(images(), models, np.random.default_rng(7))
    c = apply_noise(images(), models, 8)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not all(np.array_equal(x, y) for x, y in zip(a, c))
    for x in a:
        assert x.dtype == np.uint8 and set(np.unique(x)) <= {0, 255}


@pytest.mark.parametrize("rate", [0.002, 0.01, 0.05])
def test_salt_and_pepper_flip_rate(rate):
    imgs = np.stack(images(4))
    out = apply_noise(imgs, [SaltPepper(rate)], 3)
    assert out.shape == imgs.shape  # a stack in, a stack out
    flipped = np.count_nonzero(out != imgs)
    n = imgs.size
    sd = np.sqrt(n * rate * (1 - rate))
    assert abs(flipped - n * rate) < 5 * sd
    # Both kinds of errors: person pixels lost and background pixels gained.
    assert np.count_nonzero((imgs == 255) & (out == 0)) > 0
    assert np.count_nonzero((imgs == 0) & (out == 255)) > 0


def test_erosion_shrinks_and_dilation_grows_by_the_radius():
    img = blob(r=60)
    area = np.count_nonzero(img)
    for r in (1, 2, 4):
        er = apply_noise(img, [Erode(r)], 0)
        di = apply_noise(img, [Dilate(r)], 0)
        assert np.count_nonzero(er) < area < np.count_nonzero(di)
        assert not np.any((er > 0) & (img == 0))    # erosion only removes
        assert not np.any((di == 0) & (img > 0))    # dilation only adds
        # A disc of radius 60 becomes (about) a disc of radius 60 -+ r.
        assert np.count_nonzero(er) == pytest.approx(np.pi * (60 - r) ** 2, rel=0.03)
        assert np.count_nonzero(di) == pytest.approx(np.pi * (60 + r) ** 2, rel=0.03)
    assert np.array_equal(apply_noise(img, [Erode(0)], 0), img)


def test_holes_remove_discs_inside_the_person():
    img = blob(r=80)
    out = apply_noise(img, [Holes(5, 6.0)], 1)
    removed = (img > 0) & (out == 0)
    assert not np.any((img == 0) & (out > 0))
    assert 0 < np.count_nonzero(removed) <= 5 * np.pi * 6.0 ** 2 + 5 * 40
    assert np.count_nonzero(removed) > np.pi * 6.0 ** 2  # at least one whole disc
    # An empty image stays empty.
    assert not apply_noise(np.zeros((20, 30), np.uint8), [Holes(3)], 1).any()


def test_jitter_only_touches_the_outline():
    img = blob(r=60)
    out = apply_noise(img, [Jitter(1.5, 5.0)], 2)
    changed = out != img
    assert changed.any()
    y, x = np.nonzero(changed)
    dist = np.abs(np.hypot(x - 160, y - 120) - 60)
    assert dist.max() < 10  # several RMS amplitudes at most, never far from the outline
    assert np.count_nonzero(out) == pytest.approx(np.count_nonzero(img), rel=0.05)


def test_order_and_spec_string():
    img = blob()
    a = apply_noise(img, "erode=2,dilate=2", 0)   # opening
    b = apply_noise(img, "dilate=2,erode=2", 0)   # closing
    assert a.shape == img.shape
    # On a disc opening and closing both give back (nearly) the disc.
    assert np.count_nonzero(a != img) < 60 and np.count_nonzero(b != img) < 60
    assert np.array_equal(apply_noise(img, [], 0), img)
    assert np.array_equal(apply_noise(np.where(img > 0, 1, 0).astype(np.uint8), [], 0), img)
