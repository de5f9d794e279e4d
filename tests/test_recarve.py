"""Re-carving a hull through a reference rig (voxpose_core.recarve).

The project body (T-pose) is rendered by the rigs and carved by the AdaptiveCarver, as the
pipeline does. Checked with numbers:

- the re-carved hull contains the input hull, voxel for voxel, and lies on its lattice;
- through the rig that carved it, a hull comes back within 3 % of its volume;
- an 8-camera hull is tighter than the 6-camera hull of the same body; re-carved through the
  6-camera rig it is close to that hull (IoU >= 0.85, above the raw 8-camera hull's by > 0.03;
  volume within 8 %);
- the hull silhouettes match the real silhouettes (IoU >= 0.75) with < 2 % outside them;
- the policy: only rigs with more cameras than the reference (auto), never without one;
- a model file keeps its reference rig; a damaged one is refused naming ``reference_rig``;
- ``observe_bag`` re-carves an 8-camera bag for the bundled model and not a 6-camera one.
"""

from __future__ import annotations

import numpy as np
import pytest

from voxpose_core.body import BodyModel, standing_pose
from voxpose_core.carve import AdaptiveCarver, Carver
from voxpose_core.errors import ModelError, VoxposeError
from voxpose_core.grid import VoxelGrid
from voxpose_core.recarve import (ReferenceRecarver, check_policy, closing_radius,
                                  hull_silhouettes, should_recarve)
from voxpose_core.render import SilhouetteRenderer
from voxpose_core.rig import capture_volume, circular_rig

H = 1.75


def _body(arms="tpose"):
    jn, pos, rot = standing_pose(H, arms=arms)
    return BodyModel(H).ellipsoids(jn, pos[0], rot[0])


def _carve(rig, body):
    sils = SilhouetteRenderer(rig).render(*body)
    return AdaptiveCarver(list(rig), capture_volume(rig)).carve(sils), sils


@pytest.fixture(scope="module")
def hulls():
    body = _body()
    six, eight = circular_rig(6), circular_rig(8)
    g6, s6 = _carve(six, body)
    g8, _ = _carve(eight, body)
    return {"six": six, "eight": eight, "g6": g6, "g8": g8, "s6": s6}


def test_recarved_hull_contains_the_input_on_its_lattice(hulls):
    g = hulls["g8"]
    out = ReferenceRecarver(hulls["six"])(g)
    assert out.shape == g.shape and np.array_equal(out.origin, g.origin)
    assert out.voxel_size == g.voxel_size
    assert np.all(out.occupancy[g.occupancy])  # every input voxel kept
    assert out.count > g.count  # the 6-camera rig's ghost volume added


def test_the_same_rig_gives_the_hull_back(hulls):
    g = hulls["g6"]
    out = ReferenceRecarver(hulls["six"])(g)
    assert out.count / g.count - 1 < 0.03, (out.count, g.count)


def test_an_eight_camera_hull_recarved_through_six_is_the_six_camera_hull(hulls):
    g8 = hulls["g8"]
    # the 6-camera hull of the body on the 8-camera grid's lattice, to compare voxel for voxel
    c6 = Carver(list(hulls["six"]), g8.origin, g8.voxel_size, g8.shape).carve(hulls["s6"])
    assert g8.count < 0.95 * c6.count  # more cameras, tighter hull
    out = ReferenceRecarver(hulls["six"])(g8)
    inter = np.count_nonzero(out.occupancy & c6.occupancy)
    iou = inter / np.count_nonzero(out.occupancy | c6.occupancy)
    iou_raw = (np.count_nonzero(g8.occupancy & c6.occupancy)
               / np.count_nonzero(g8.occupancy | c6.occupancy))
    print(f"IoU with the 6-camera hull: re-carved {iou:.3f}, as carved {iou_raw:.3f}; volume "
          f"{out.count} / {c6.count}")
    # measured 0.871 against 0.821, volume -5.4 %: the hull's silhouettes are the real ones less
    # about half a voxel's footprint at the border (centres projected), which thin limbs feel
    assert iou >= 0.85, iou
    assert iou > iou_raw + 0.03, (iou, iou_raw)
    assert abs(out.count / c6.count - 1) < 0.08, (out.count, c6.count)


def test_hull_silhouettes_match_the_real_ones(hulls):
    sims = hull_silhouettes(hulls["g6"], list(hulls["six"]))
    for sim, real in zip(sims, hulls["s6"]):
        sim, real = sim > 0, real > 0
        assert sim.shape == real.shape
        # measured 0.82-0.83 (T-pose, 640x480): the border less half a voxel's footprint
        assert (sim & real).sum() / (sim | real).sum() >= 0.75
        assert (sim & ~real).sum() < 0.02 * real.sum()  # tight: barely outside


def test_closing_radius_follows_the_voxel_footprint():
    cam = circular_rig(6)[0]
    f = cam.K[0, 0]
    assert closing_radius(cam, 0.03, 4.0) == round(0.6 * f * 0.03 / 4.0)
    assert closing_radius(cam, 0.001, 10.0) == 1


def test_policy():
    six, eight, four = circular_rig(6), circular_rig(8), circular_rig(4)
    assert should_recarve(eight, six) and not should_recarve(six, six)
    assert not should_recarve(four, six) and not should_recarve(None, six)
    assert not should_recarve(eight, None, "always")  # no reference: nothing to re-carve by
    assert should_recarve(four, six, "always") and not should_recarve(eight, six, "never")
    with pytest.raises(ValueError, match="recarve must be one of"):
        check_policy("sometimes")


def test_empty_grid_is_refused():
    g = VoxelGrid(np.zeros(3), 0.03, np.zeros((4, 4, 4), dtype=bool))
    with pytest.raises(VoxposeError, match="empty voxel grid"):
        ReferenceRecarver(circular_rig(6))(g)


def test_bundled_model_keeps_its_reference_rig(tmp_path):
    from voxpose_core.pipeline import PoseEstimator

    est = PoseEstimator.load()
    assert est.reference_rig_ is not None and est.reference_rig_.allclose(circular_rig(6))
    assert est.recarver_for(circular_rig(8)) is not None
    assert est.recarver_for(circular_rig(6)) is None
    assert est.set_recarve("never").recarver_for(circular_rig(8)) is None
    with pytest.raises(ValueError):
        est.set_recarve("sometimes")
    # round trip, and a damaged reference rig is refused naming it
    est.set_recarve("auto").reference_rig_ = circular_rig(5)
    p = est.save(tmp_path / "m.npz")
    assert PoseEstimator.load(p).reference_rig_.allclose(circular_rig(5))
    with np.load(p, allow_pickle=False) as z:
        a = {k: z[k] for k in z.files}
    a["reference_rig"] = np.array("format: voxpose-rig/1\ncameras: [{name: a}]\n")
    bad = tmp_path / "bad.npz"
    np.savez_compressed(bad, **a)
    with pytest.raises(ModelError, match="reference_rig"):
        PoseEstimator.load(bad)


def test_observe_bag_recarves_only_a_rig_with_more_cameras(tmp_path):
    from voxpose_core.pipeline import PoseEstimator, observe_bag
    from voxpose_core.synth import resolve_bvh, synthesize

    est = PoseEstimator.load()
    for n in (6, 8):
        bag = tmp_path / f"{n}.mcap"
        synthesize(resolve_bvh("07_01"), bag, circular_rig(n), frames=(0, 3), progress=False)
        b = observe_bag(bag, est.config, recarver_for=est.recarver_for)
        assert b.recarved == (n == 8) and len(b.rig) == n
        plain = observe_bag(bag, est.config)
        assert not plain.recarved
    # (8 cameras) re-carving adds volume evenly enough that the centroid stays within 2 voxels
    shift = np.array([o.centroid for o in b.observations]) - [o.centroid for o in plain.observations]
    assert np.max(np.abs(shift)) < 2 * H / 60


def test_a_distorted_reference_rig_gives_its_hull_back():
    """The lens-distortion path (Camera.project) of the silhouettes and the candidates."""
    rig = circular_rig(6, distortion=[-0.25, 0.08, 0.0, 0.0, 0.0])
    g, _ = _carve(rig, _body())
    out = ReferenceRecarver(rig)(g)
    assert np.all(out.occupancy[g.occupancy])
    assert out.count / g.count - 1 < 0.03, (out.count, g.count)
