"""Shape from silhouette: LUTs, the visual hull of rendered ellipsoids, k-of-n, outside policy,
adaptive resolution l = h/60.

Silhouettes are rendered exactly here (ray/ellipsoid through ``Camera.pixel_rays``), so these
tests do not depend on ``voxpose_core.render``.
"""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from voxpose_core.camera import Camera, look_at
from voxpose_core.carve import (AdaptiveCarver, Carver, SilhouetteError, bounds_grid,
                                carve_frames, component_extent, largest_component,
                                projection_lut)
from voxpose_core.errors import VoxposeError


# ----------------------------------------------------------------------------- helpers
def make_camera(name, eye, target=(0.0, 0.0, 1.0), W=320, H=240, f=300.0, D=None):
    K = np.array([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1.0]])
    R, t = look_at(eye, target)
    return Camera(name, W, H, K, np.zeros(5) if D is None else D, R, t)


def ring(n, radius=3.0, z=1.0, target=(0.0, 0.0, 1.0), prefix="r", phase=0.0, **kw):
    return [make_camera(f"{prefix}{i}", (radius * np.cos(2 * np.pi * (i + phase) / n),
                                         radius * np.sin(2 * np.pi * (i + phase) / n), z),
                        target, **kw) for i in range(n)]


def render(cameras, centres, A):
    """Exact silhouettes: pixel on iff its (undistorted) ray meets an ellipsoid (x-c)'A(x-c)<=1."""
    sils = []
    for cam in cameras:
        d = cam.pixel_rays().reshape(-1, 3) @ cam.R  # world ray directions
        hit = np.zeros(d.shape[0], dtype=bool)
        for c, Ai in zip(centres, A):
            e = cam.centre - np.asarray(c)
            a = np.einsum("ni,ij,nj->n", d, Ai, d)
            b = d @ (Ai @ e)
            cc = e @ Ai @ e - 1.0
            hit |= (b * b - a * cc >= 0) & (-b > 0)  # camera outside: both roots ahead iff -b>0
        sils.append(np.where(hit.reshape(cam.height, cam.width), 255, 0).astype(np.uint8))
    return sils


def ellipsoid_q(points, c, A):
    d = points - c
    return np.einsum("...i,ij,...j->...", d, A, d)


ABC = np.array([0.30, 0.20, 0.50])
CENTRE = np.array([0.05, -0.03, 1.0])
A_ELL = np.diag(1.0 / ABC ** 2)
V_TRUE = 4.0 / 3.0 * np.pi * np.prod(ABC)


def ellipsoid_grid(l=0.01, margin=0.05):
    origin = CENTRE - ABC - margin + l / 2
    shape = tuple(int(n) for n in np.ceil((2 * ABC + 2 * margin) / l))
    return origin, l, shape


@pytest.fixture(scope="module")
def many_rig():
    """20 cameras: 12 around at the object's height, 8 above looking down."""
    kw = dict(W=640, H=480, f=600.0)
    return ring(12, **kw) + ring(8, radius=2.0, z=3.2, prefix="t", phase=0.5, **kw)


@pytest.fixture(scope="module")
def six_rig():
    return ring(6, W=640, H=480, f=600.0)


_HULLS = {}


def ellipsoid_hull(cams, key):
    """(grid, carved) of the test ellipsoid at l = 1 cm, rendered and carved once per rig."""
    if key not in _HULLS:
        _HULLS[key] = Carver(cams, *ellipsoid_grid()).carve(render(cams, [CENTRE], [A_ELL]))
    return _HULLS[key]


# ----------------------------------------------------------------------------- LUTs
def test_lut_matches_projection_and_marks_unseen():
    cam = make_camera("c", (3.0, 0.0, 1.0), D=[-0.2, 0.05, 0.001, -0.001, 0.0])
    origin, l, shape = np.array([-4.0, -1.0, 0.0]), 0.25, (33, 9, 9)  # spans behind the camera
    lut = projection_lut(cam, origin, l, shape, chunk=500)  # small chunks exercise the slabbing
    assert lut.dtype == np.int32 and lut.shape == shape
    X = origin + np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), -1) * l
    with np.errstate(all="ignore"):  # some centres lie on the camera plane
        uv, z = cam.project(X, return_depth=True)
    col, row = np.floor(uv[..., 0] + 0.5), np.floor(uv[..., 1] + 0.5)
    seen = (z > 0) & (col >= 0) & (col < cam.width) & (row >= 0) & (row < cam.height)
    assert np.all((lut >= 0) == seen)
    assert np.all(lut[seen] == (row * cam.width + col)[seen])
    assert np.all(lut[X[..., 0] > 3.0] == -1)  # behind the camera
    assert seen.any() and (~seen).any()


# ----------------------------------------------------------------------------- exactness
@st.composite
def random_scene(draw):
    seed = draw(st.integers(0, 2 ** 31 - 1))
    n = draw(st.integers(1, 5))
    k = draw(st.integers(1, n))
    outside = draw(st.sampled_from(["carve", "keep"]))
    return seed, n, k, outside


@settings(max_examples=25, deadline=None)
@given(random_scene())
def test_carve_equals_brute_force(scene):
    """Early rejection and camera reordering give exactly the per-voxel vote count."""
    seed, n, k, outside = scene
    rng = np.random.default_rng(seed)
    cams = [make_camera(f"c{i}", (*(2.5 * rng.normal(size=2)), rng.uniform(0.5, 2.5)),
                        target=rng.uniform(-0.3, 0.3, 3) + [0, 0, 1], W=40, H=30, f=30.0)
            for i in range(n)]
    origin, l, shape = np.array([-1.0, -1.0, 0.0]), 0.1, (20, 20, 20)
    sils = [np.where(rng.random((30, 40)) < 0.7, 255, 0).astype(np.uint8) for _ in cams]
    carver = Carver(cams, origin, l, shape, outside=outside, min_views=k)
    # brute force: count rejections per voxel
    rejections = np.zeros(shape, dtype=int)
    for cam, s, lut in zip(cams, sils, carver.luts):
        seen = lut >= 0
        ok = np.where(seen, s.reshape(-1)[np.where(seen, lut, 0)] > 0, outside == "keep")
        rejections += ~ok
    expected = rejections <= n - k
    for _ in range(3):  # the camera order adapts after each frame; the result must not
        assert np.array_equal(carver.carve(sils).occupancy, expected)


def test_silhouette_validation_names_the_camera():
    cams = ring(3, W=64, H=48, f=60.0)
    carver = Carver(cams, [-0.5, -0.5, 0.5], 0.1, (10, 10, 10))
    good = [np.zeros((48, 64), np.uint8)] * 3
    with pytest.raises(SilhouetteError, match="r1"):
        carver.carve([good[0], np.zeros((48, 63), np.uint8), good[2]])
    with pytest.raises(VoxposeError, match="2 silhouettes for a rig of 3"):
        carver.carve(good[:2])
    with pytest.raises(ValueError):
        Carver(cams, [0, 0, 0], 0.1, (2, 2, 2), outside="maybe")
    with pytest.raises(ValueError):
        Carver(cams, [0, 0, 0], 0.1, (2, 2, 2), min_views=4)
    assert carver.carve(good).count == 0


# ----------------------------------------------------------------------------- visual hull
def test_many_views_carve_the_ellipsoid_volume(many_rig):
    """20 views: visual hull volume within 2 % of 4/3 pi abc (measured 1.0001 at l = 1 cm)."""
    grid = ellipsoid_hull(many_rig, "many")
    ratio = grid.volume / V_TRUE
    assert abs(ratio - 1.0) < 0.02, ratio


def test_six_views_give_a_larger_hull(six_rig):
    """6 views on a ring: the hull is bigger than the object (measured +6.5 % at l = 1 cm)."""
    grid = ellipsoid_hull(six_rig, "six")
    ratio = grid.volume / V_TRUE
    assert 1.02 < ratio < 1.12, ratio


@pytest.mark.parametrize("rig_name", ["six_rig", "many_rig"])
def test_visual_hull_contains_the_object(rig_name, request):
    """No voxel inside the ellipsoid is carved, up to pixel quantization.

    A voxel centre within about one pixel footprint (5 mm here) of the surface can project into
    a boundary pixel whose centre ray misses the object; measured, every lost voxel had
    q = (x-c)'A(x-c) >= 0.977. Deeper voxels (q <= 0.95) are never lost.
    """
    grid = ellipsoid_hull(request.getfixturevalue(rig_name), rig_name[:-4])
    q = ellipsoid_q(grid.centres(), CENTRE, A_ELL)
    assert np.all(grid.occupancy[q <= 0.95])
    lost = (q <= 1.0) & ~grid.occupancy
    assert lost.sum() < 0.01 * (q <= 1.0).sum()


# ----------------------------------------------------------------------------- k-of-n, outside
def person(offset=(0.0, 0.0, 0.0), arm_out=1.2, arm=True):
    """A 1.75 m person of ellipsoids with the left arm raised sideways (+y) by ``arm_out`` rad."""
    parts = [((0.0, 0.0, 1.62), (0.09, 0.10, 0.13)), ((0.0, 0.0, 1.25), (0.12, 0.20, 0.28)),
             ((0.0, 0.0, 0.92), (0.11, 0.17, 0.12)), ((0.0, 0.09, 0.45), (0.07, 0.07, 0.45)),
             ((0.0, -0.09, 0.45), (0.07, 0.07, 0.45))]
    centres = [np.array(c) for c, _ in parts]
    A = [np.diag(1.0 / np.square(s)) for _, s in parts]
    if arm:
        a = arm_out
        Rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
        centres.append(np.array([0.0, 0.22, 1.45]) + Rx @ [0, 0, -0.33])
        A.append(Rx @ np.diag(1.0 / np.square([0.05, 0.05, 0.33])) @ Rx.T)
    return np.asarray(centres) + np.asarray(offset), np.asarray(A)


@pytest.fixture(scope="module")
def person_rig():
    return ring(6, radius=4.0, z=2.0, W=320, H=240, f=280.0)


def test_k_of_n_keeps_a_limb_when_one_silhouette_loses_it(person_rig):
    cams = person_rig
    full = render(cams, *person())
    bad = list(full)
    bad[2] = render([cams[2]], *person(arm=False))[0]  # camera 2's segmentation lost the arm
    origin, shape = bounds_grid([[-0.6, -1.0, 0.0], [0.6, 1.0, 1.9]], 0.03)
    centres, A = person()
    grid_pts = Carver(cams[:1], origin, 0.03, shape).carve(full[:1]).centres()
    in_arm = ellipsoid_q(grid_pts, centres[-1], A[-1]) <= 0.6
    assert in_arm.sum() > 20

    strict = Carver(cams, origin, 0.03, shape).carve(bad)
    tolerant = Carver(cams, origin, 0.03, shape, min_views=5).carve(bad)
    reference = Carver(cams, origin, 0.03, shape).carve(full)
    assert strict.occupancy[in_arm].mean() < 0.2           # intersection erases the arm
    assert tolerant.occupancy[in_arm].all()                # 5-of-6 keeps all of its core
    assert np.all(tolerant.occupancy >= reference.occupancy)  # k-of-n only ever adds


def test_outside_policy(person_rig):
    cams = person_rig
    origin, shape = bounds_grid([[-6.0, -6.0, -1.0], [6.0, 6.0, 4.0]], 0.25)  # beyond the views
    everything = [np.full((c.height, c.width), 255, np.uint8) for c in cams]
    nothing = [np.zeros((c.height, c.width), np.uint8) for c in cams]
    carve_c = Carver(cams, origin, 0.25, shape, outside="carve")
    keep_c = Carver(cams, origin, 0.25, shape, outside="keep")
    seen_by = np.stack([lut >= 0 for lut in carve_c.luts])
    assert seen_by.all(0).any() and (~seen_by.all(0)).any() and (~seen_by.any(0)).any()
    # carve: a voxel outside any image is carved; keep: that camera has no say
    assert np.array_equal(carve_c.carve(everything).occupancy, seen_by.all(0))
    assert keep_c.carve(everything).occupancy.all()
    assert np.array_equal(keep_c.carve(nothing).occupancy, ~seen_by.any(0))
    assert carve_c.carve(nothing).count == 0
    # keep with 5-of-6: survives iff at most one camera that sees it rejects it
    half = [np.where(np.arange(c.width) < c.width // 2, 255, 0).astype(np.uint8)[None].repeat(
        c.height, 0) for c in cams]
    k5 = Carver(cams, origin, 0.25, shape, outside="keep", min_views=5)
    rej = sum((lut >= 0) & (s.reshape(-1)[np.maximum(lut, 0)] == 0)
              for lut, s in zip(k5.luts, half))
    assert np.array_equal(k5.carve(half).occupancy, rej <= 1)


# ----------------------------------------------------------------------------- adaptive
def test_adaptive_resolution_tracks_and_reacquires(person_rig):
    cams = person_rig
    bounds = [[-2.0, -2.0, 0.0], [2.0, 2.0, 2.3]]
    ac = AdaptiveCarver(cams, bounds)
    g0 = ac.carve(render(cams, *person()))
    h_true = 1.75
    assert abs(ac.voxel_size_ / (h_true / 60) - 1) < 0.03, ac.height_
    assert g0.voxel_size == ac.voxel_size_ and g0.shape == ac.window_shape
    blob = largest_component(g0.occupancy)
    assert abs(component_extent(blob, g0.voxel_size)[2] - h_true) < 2 * g0.voxel_size
    n0 = g0.count
    # walk 6 cm a frame along x, then jump across the room: the window follows, then re-acquires
    frames = [render(cams, *person(offset=(0.06 * i, 0.0, 0.0))) for i in range(1, 4)]
    frames.append(render(cams, *person(offset=(-1.2, 1.0, 0.0))))
    grids = list(carve_frames(ac, frames))
    for g in grids:
        assert 0.85 < g.count / n0 < 1.15
        pts = g.occupied_points()
        assert pts[:, 2].min() < 0.1 and pts[:, 2].max() > 1.65  # the whole person is inside
    assert ac.reacquisitions_ == 1
    assert abs(grids[-1].occupied_points()[:, 0].mean() - (-1.2)) < 0.1
    ac.reset()
    assert ac.carve(frames[0]).count > 0.85 * n0


def test_adaptive_empty_scene(person_rig):
    cams = person_rig
    empty = [np.zeros((c.height, c.width), np.uint8) for c in cams]
    ac = AdaptiveCarver(cams, [[-2.0, -2.0, 0.0], [2.0, 2.0, 2.3]])
    g = ac.carve(empty)
    assert g.count == 0 and ac.height_ is None


def test_render_module_agrees_if_present(person_rig):
    render_mod = pytest.importorskip("voxpose_core.render")
    cams = person_rig
    centres, A = person()
    theirs = render_mod.SilhouetteRenderer(cams).render(centres, A)
    ours = render(cams, centres, A)
    for a, b in zip(theirs, ours):
        assert np.mean((a > 0) != (b > 0)) < 1e-3


@pytest.mark.parametrize("min_views", [None, 5])
def test_adaptive_window_equals_a_plain_carver(person_rig, min_views):
    """The sliced volume LUTs give exactly what a Carver on the same window gives."""
    cams = person_rig
    sils = render(cams, *person(offset=(0.2, -0.1, 0.0)))
    ac = AdaptiveCarver(cams, [[-2.0, -2.0, 0.0], [2.0, 2.0, 2.3]], min_views=min_views)
    ac.carve(sils)
    g = ac.carve(sils)  # second frame: the tracked window, sliced from the volume LUTs
    assert ac._volume_luts is not None
    ref = Carver(cams, g.origin, g.voxel_size, g.shape, min_views=min_views).carve(sils)
    assert np.array_equal(g.occupancy, ref.occupancy)
    assert np.allclose(g.origin, ref.origin)


def test_paper_pipeline_numbers_on_the_project_body():
    """circular_rig + BodyModel + SilhouetteRenderer -> AdaptiveCarver -> surface -> basis: the
    paper's figure 2 orders of magnitude (about 4000 voxels, 2000 surface, 200 basis)."""
    body = pytest.importorskip("voxpose_core.body")
    rig_mod = pytest.importorskip("voxpose_core.rig")
    render_mod = pytest.importorskip("voxpose_core.render")
    from voxpose_core.surface import basis_voxels, surface_voxels

    rig = rig_mod.circular_rig(6)
    names, pos, rot = body.standing_pose(1.75, arms="tpose")
    centres, A = body.BodyModel(1.75).ellipsoids(names, pos[0], rot[0])
    sils = render_mod.SilhouetteRenderer(rig).render(centres, A)
    ac = AdaptiveCarver(rig, [[-2.0, -2.0, 0.0], [2.0, 2.0, 2.4]])
    grid = ac.carve(sils)
    assert abs(ac.voxel_size_ / (1.75 / 60) - 1) < 0.03, ac.height_
    S = surface_voxels(grid.occupancy)
    B = basis_voxels(S, n=200)
    assert 2000 < grid.count < 8000, grid.count
    assert 1000 < len(S) < 4000, len(S)
    assert abs(len(B) - 200) <= 10
    # arms included; at l = h/60 the body model's thin wrists (and one shoulder, depending on
    # how the lattice falls) can come apart under 26-connectivity, so no single-blob claim
    assert component_extent(grid.occupancy, grid.voxel_size)[1] > 1.7
    assert largest_component(grid.occupancy).sum() > 0.85 * grid.count


def test_lazy_volume_luts_equal_the_whole_volume_projected(person_rig):
    """The fine LUTs are projected by columns, on demand and by prepare(): once complete they
    are the whole volume's projection_lut bit for bit, and carving a moving subject gives the
    same grids whether prepare() ran between frames or not."""
    from voxpose_core.carve import projection_lut

    cams = person_rig
    bounds = [[-2.0, -2.0, 0.0], [2.0, 2.0, 2.3]]
    seq = [render(cams, *person(offset=(0.05 * i, -0.04 * i, 0.0))) for i in range(4)]
    lazy, eager = AdaptiveCarver(cams, bounds), AdaptiveCarver(cams, bounds)
    assert not lazy.prepared and lazy.prepare() is False  # no subject yet: nothing to do
    for sils in seq:
        a, b = lazy.carve(sils), eager.carve(sils)
        while not eager.prepare(max_voxels=1 << 14):
            pass
        assert np.array_equal(a.occupancy, b.occupancy) and np.allclose(a.origin, b.origin)
    done = lazy._projected.mean()
    assert 0 < done < 1  # only the windows' columns so far
    n = 0
    while not lazy.prepare():
        n += 1
    assert lazy.prepared and n > 1
    for cam, lut in zip(cams, lazy._volume_luts):
        assert np.array_equal(lut, projection_lut(cam, lazy.fine_origin, lazy.voxel_size_,
                                                  lazy.fine_shape))


@pytest.mark.parametrize("min_views", [None, 5])
def test_camera_by_camera_equals_carving_the_frame(person_rig, min_views):
    """begin() / add() in any camera order / finish() gives what carve() gives on the same
    frames, bit for bit, and leaves the carver in the same state: a walking subject, a camera
    missing from a k-of-n frame, a jump that loses the window (re-acquired), an empty scene."""
    from voxpose_core.carve import FrameCarve

    cams = person_rig
    bounds = [[-2.0, -2.0, 0.0], [2.0, 2.0, 2.3]]
    empty = [np.zeros((c.height, c.width), np.uint8) for c in cams]
    seq = [render(cams, *person(offset=(0.05 * i, -0.04 * i, 0.0))) for i in range(4)]
    seq.append(render(cams, *person(offset=(-1.2, 1.0, 0.0))))  # out of the window
    seq += [empty, seq[0], seq[1]]
    if min_views:
        seq[2] = [empty[0]] + list(seq[2][1:])  # camera 0 lost for a frame
    batch, stream = (AdaptiveCarver(cams, bounds, min_views=min_views) for _ in range(2))
    rng = np.random.default_rng(7)
    streamed = 0
    for k, sils in enumerate(seq):
        want = batch.carve(sils)
        part = stream.begin()
        if part is None:  # nothing acquired yet: the whole set at once
            assert stream._centre is None or stream._ref_count is None
            got = stream.carve(sils)
        else:
            assert isinstance(part, FrameCarve)
            order = rng.permutation(len(cams))
            for i in order[:-1]:  # in arrival order; the last one through finish()
                part.add(int(i), sils[i])
            assert part.added == len(cams) - 1
            got = part.finish(sils)
            streamed += 1
        assert np.array_equal(got.occupancy, want.occupancy), k
        assert np.allclose(got.origin, want.origin) and got.voxel_size == want.voxel_size
        assert np.allclose(stream._centre if stream._centre is not None else 0,
                           batch._centre if batch._centre is not None else 0)
    assert streamed >= 5 and stream.reacquisitions_ == batch.reacquisitions_ >= 1


def test_camera_by_camera_refuses_bad_input(person_rig):
    cams = person_rig
    ac = AdaptiveCarver(cams, [[-2.0, -2.0, 0.0], [2.0, 2.0, 2.3]])
    sils = render(cams, *person())
    assert ac.begin() is None
    ac.carve(sils)
    part = ac.begin()
    part.add(0, sils[0])
    with pytest.raises(ValueError, match="added twice"):
        part.add(0, sils[0])
    with pytest.raises(SilhouetteError, match=cams[1].name):
        part.add(1, sils[1][:-1])
    with pytest.raises(ValueError, match="outside the rig"):
        part.add(len(cams), sils[0])
    with pytest.raises(ValueError, match="not added"):
        part.finish()
