"""Background subtraction: synthetic scenes, then the real Utrecht 4-camera data carved at 40 mm."""

import cv2
import numpy as np
import pytest

from voxpose_core.carve import (AdaptiveCarver, Carver, bounds_grid, component_extent,
                                largest_component)
from voxpose_core.segment import (AdaptiveBackgroundModel, BackgroundModel, SegmentationError,
                                  clean_mask, hsv_statistics, hue_difference, read_video)

H, W = 120, 160


def room(rng, n=20, brightness=0):
    """Noisy frames of a textured empty room (BGR uint8): green floor, grey wall."""
    base = np.zeros((H, W, 3), np.float32)
    base[: H // 2] = (170, 175, 170)  # grey-white wall
    base[H // 2:] = (90, 140, 30)     # green floor (BGR)
    base += 20 * np.sin(np.arange(W) / 7.0)[None, :, None]  # texture
    return [np.clip(base + brightness + rng.normal(0, 2.0, base.shape), 0, 255).astype(np.uint8)
            for _ in range(n)]


def add_person(frame, shadow=True):
    f = frame.copy()
    if shadow:  # a darker patch of floor beside the feet (a shadow keeps hue and saturation)
        hsv = cv2.cvtColor(f, cv2.COLOR_BGR2HSV)
        hsv[95:110, 100:140, 2] = (hsv[95:110, 100:140, 2] * 0.75).astype(np.uint8)
        f = cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)
    f[30:100, 60:90] = (40, 40, 160)  # red-shirted person
    f[5, 5] = f[60, 150] = (0, 0, 255)  # isolated specks
    truth = np.zeros((H, W), np.uint8)
    truth[30:100, 60:90] = 255
    return f, truth


def iou(a, b):
    a, b = a > 0, b > 0
    return (a & b).sum() / max(1, (a | b).sum())


def test_hue_is_circular():
    assert np.allclose(hue_difference(np.float32(178), np.float32(2)), 4)
    f = np.zeros((3, 1, 1, 3), np.float32)
    f[:, 0, 0, 0] = (178, 179, 2)
    mean, std = hsv_statistics(f)
    assert hue_difference(mean[0, 0, 0], np.float32(179.67)) < 0.1
    assert std[0, 0, 0] < 3


def test_static_model_segments_person_not_shadow_or_specks():
    rng = np.random.default_rng(0)
    model = BackgroundModel(min_area=50).fit(room(rng))
    frame, truth = add_person(room(rng, 1)[0])
    mask = model.apply(frame)
    assert mask.dtype == np.uint8 and set(np.unique(mask)) <= {0, 255}
    assert iou(mask, truth) > 0.95
    assert mask[95:110, 100:140].mean() < 5  # the shadow stays background
    assert mask[5, 5] == 0 and mask[60, 150] == 0
    assert model.apply(room(rng, 1)[0]).max() == 0  # empty room -> empty mask
    with pytest.raises(SegmentationError, match="160x120"):
        model.apply(np.zeros((10, 10, 3), np.uint8))


def test_clean_mask_keeps_large_components():
    m = np.zeros((100, 100), np.uint8)
    m[10:60, 10:40] = 1      # 1500 px
    m[70:90, 70:90] = 1      # 400 px, >= 10 % of the largest
    m[5:8, 80:83] = 1        # 9 px
    m[30, 25] = 0            # a pinhole, closed
    out = clean_mask(m, min_area=100)
    assert out[30, 25] == 255 and out[80, 80] == 255 and out[6, 81] == 0
    out = clean_mask(m, min_area=100, keep_fraction=0.5)
    assert out[80, 80] == 0
    assert clean_mask(np.zeros((5, 5), np.uint8)).max() == 0


def test_adaptive_model_follows_slow_lighting_change():
    rng = np.random.default_rng(1)
    bg = room(rng)
    static = BackgroundModel(min_area=50).fit(bg)
    adaptive = AdaptiveBackgroundModel(alpha=0.1, min_area=50).fit(bg)
    ious_a, ious_s = [], []
    for step in range(40):  # the light rises by 1.5 grey levels a frame: 60 in all
        frame, truth = add_person(room(rng, 1, brightness=1.5 * (step + 1))[0], shadow=False)
        ious_a.append(iou(adaptive.apply(frame), truth))
        ious_s.append(iou(static.apply(frame), truth))
    assert min(ious_a) > 0.9
    assert ious_s[-1] < 0.5  # the static model floods once the change passes its threshold
    # the person, standing still, is never absorbed into the adaptive background
    assert adaptive.apply(frame)[40:90, 65:85].min() == 255


# ----------------------------------------------------------------------------- real data
@pytest.fixture(scope="module")
def utrecht(utrecht_dir):
    """Background models and 3 frames (0, 150, 300) of each camera; calibration-independent."""
    importers = pytest.importorskip("voxpose_core.importers.utrecht")
    names = [f"cam{i}" for i in range(1, 5)]
    models = {n: BackgroundModel().fit_video(utrecht_dir / n / "background.avi", count=15, step=8)
              for n in names}
    frames = {n: list(read_video(utrecht_dir / n / "video.avi", start=0, count=3, step=150))
              for n in names}
    return utrecht_dir, importers.load_utrecht_rig, models, frames


def room_box(cams, floor):
    """The cameras' footprint plus 0.5 m, from ``floor`` to 2.5 m."""
    centres = np.stack([c.centre for c in cams])
    return [np.r_[centres[:, :2].min(0) - 0.5, floor], np.r_[centres[:, :2].max(0) + 0.5, 2.5]]


@pytest.mark.parametrize("calibration,measured", [("studentA", (0.92, 0.64, 1.56)),
                                                  ("studentB", (0.88, 0.60, 1.56))])
def test_utrecht_silhouettes_and_40mm_blob(utrecht, calibration, measured):
    """One dominant blob at the chair; asserted within 2 voxels (80 mm) of the README's
    0.88 x 0.60 x 1.56 m (``measured`` is what this lattice gives, for the record).

    The room box starts 0.2 m below the floor: four cameras all above the subject leave a
    visual hull that continues under the feet and chair legs, which is where the README's
    1.56 m comes from (the blob spans z = -0.16 .. 1.40 m).
    """
    root, load_rig, models, frames = utrecht
    cams = list(load_rig(root, calibration=calibration))
    origin, shape = bounds_grid(room_box(cams, floor=-0.2), 0.04)
    carver = Carver(cams, origin, 0.04, shape)
    for f in range(3):
        sils = [models[c.name].apply(frames[c.name][f]) for c in cams]
        for s, c in zip(sils, cams):
            frac = np.count_nonzero(s) / s.size
            assert 0.01 < frac < 0.15, (c.name, frac)          # a person, not a flood
            n, _ = cv2.connectedComponents(s)
            assert n - 1 <= 3, (c.name, n - 1)                   # clean: a few blobs at most
        grid = carver.carve(sils)
        blob = largest_component(grid.occupancy)
        assert blob.sum() >= 0.98 * grid.count                  # one dominant blob
        ext = component_extent(blob, 0.04)
        assert np.all(np.abs(ext - [0.88, 0.60, 1.56]) <= 0.08 + 1e-9), ext
        assert np.all(np.abs(ext - measured) <= 0.04 + 1e-9), ext  # within a voxel of record
        centre = grid.index_to_world(np.argwhere(blob).mean(0))
        assert 0.2 < centre[2] < 1.0  # seated: its mass is low


def test_utrecht_adaptive_carving(utrecht):
    """From the floor up, the seated subject with the chair is ~1.40 m tall: l = h/60 ~ 23 mm."""
    root, load_rig, models, frames = utrecht
    cams = list(load_rig(root, calibration="studentA"))
    ac = AdaptiveCarver(cams, room_box(cams, floor=0.0))
    for f in range(3):
        grid = ac.carve([models[c.name].apply(frames[c.name][f]) for c in cams])
        blob = largest_component(grid.occupancy)
        assert blob.sum() >= 0.98 * grid.count
        top = grid.index_to_world(np.argwhere(blob).max(0))[2] + grid.voxel_size / 2
        assert abs(ac.height_ - top) < 2 * grid.voxel_size   # h measured from the floor
    assert 1.3 < ac.height_ < 1.5, ac.height_
    assert np.isclose(ac.voxel_size_, ac.height_ / 60)
    assert ac.reacquisitions_ == 0


def test_utrecht_adaptive_model_agrees_with_static(utrecht):
    root, _, models, frames = utrecht
    adaptive = AdaptiveBackgroundModel().fit_video(root / "cam1" / "background.avi", count=15,
                                                   step=8)
    for f in frames["cam1"]:
        a, s = adaptive.apply(f), models["cam1"].apply(f)
    assert iou(a, s) > 0.9
