"""The Agarwal-Triggs single-silhouette baseline: 2D shape contexts, soft-vote histograms,
the regressor on the project's targets, model files and the command line."""

import json
import zipfile

import numpy as np
import pytest

from voxpose_core.agarwal_triggs import (AgarwalTriggs, contour_points, locate_root, main,
                                         shape_contexts, silhouette_geometry, train_from_bags)
from voxpose_core.errors import ModelError
from voxpose_core.metrics import mean_rms_deg
from voxpose_core.rig import circular_rig
from voxpose_core.synth import resolve_bvh, synthesize

SMALL = dict(n_points=120, n_clusters=20, kmeans_samples=4000, width_factors=(0.5, 1.0),
             max_train_frames=200, val_train_frames=120)


def _blob(shift=(0, 0)):
    """A person-like binary shape: a body, two legs with a gap (a hole edge), an arm."""
    import cv2

    img = np.zeros((240, 320), np.uint8)
    x, y = 150 + shift[0], 40 + shift[1]
    cv2.ellipse(img, (x, y), (14, 18), 0, 0, 360, 255, -1)
    cv2.rectangle(img, (x - 22, y + 18), (x + 22, y + 95), 255, -1)
    cv2.line(img, (x - 12, y + 95), (x - 30, y + 180), 255, 12)
    cv2.line(img, (x + 12, y + 95), (x + 25, y + 180), 255, 12)
    cv2.line(img, (x + 20, y + 25), (x + 70, y + 60), 255, 9)
    cv2.line(img, (x - 30, y + 120), (x + 25, y + 120), 255, 3)  # closes a hole between legs
    return img


def _random_points(n=150, seed=0):
    return np.random.default_rng(seed).normal(size=(n, 2)) * [30.0, 80.0] + [200.0, 150.0]


# ----------------------------------------------------------------------------- descriptors
def test_contour_points_lie_on_the_edge_and_cover_holes():
    img = _blob()
    p = contour_points(img, 400)
    assert p.shape == (400, 2)
    xi, yi = p[:, 0].astype(int), p[:, 1].astype(int)
    assert np.all(img[yi, xi] > 0)  # boundary pixels of the person
    # every sampled pixel has a background 4-neighbour: an edge point
    pad = np.pad(img, 1)
    nb = np.stack([pad[yi, xi + 1], pad[yi + 2, xi + 1], pad[yi + 1, xi], pad[yi + 1, xi + 2]])
    assert np.all((nb == 0).any(axis=0))
    # the hole between the legs contributes points (RETR_LIST)
    import cv2

    cs, hier = cv2.findContours((img > 0).astype(np.uint8), cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)[-2:]
    holes = [c.reshape(-1, 2) for c, h in zip(cs, hier[0]) if h[3] >= 0]
    assert holes
    hole = {tuple(q) for q in np.concatenate(holes).tolist()}
    assert sum(tuple(q) in hole for q in p.astype(int).tolist()) > 10
    assert contour_points(np.zeros((10, 10), np.uint8)) is None


def test_shape_context_is_translation_and_scale_invariant_not_rotation_invariant():
    pts = _random_points()
    d = shape_contexts(pts)
    assert d.shape == (150, 60)
    np.testing.assert_array_equal(shape_contexts(pts + [123.4, -56.7]), d)
    np.testing.assert_array_equal(shape_contexts(pts * 3.7), d)
    np.testing.assert_array_equal(shape_contexts((pts - 10.0) * 0.31 + 5.0), d)
    a = np.radians(40.0)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    rot = shape_contexts(pts @ R.T)
    assert np.abs(rot - d).sum() > 0.2 * d.sum()
    # the same on a real contour: an integer shift and doubling are exact in floating point
    c = contour_points(_blob(), 300)
    e = shape_contexts(c)
    np.testing.assert_array_equal(contour_points(_blob((17, 9)), 300) - [17, 9], c)
    np.testing.assert_array_equal(shape_contexts(c + [17, 9]), e)
    np.testing.assert_array_equal(shape_contexts(2.0 * c), e)
    # a batch gives the frames' descriptors
    np.testing.assert_array_equal(shape_contexts(np.stack([pts, pts * 2.0]))[1], d)


def test_each_descriptor_votes_once_per_other_point_in_the_support():
    pts = _random_points(120, seed=3)
    for r_outer in (0.5, 1.0, 3.0):
        d, s = shape_contexts(pts, r_outer=r_outer, return_scale=True)
        dist = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
        assert s == pytest.approx(dist.sum() / (120 * 119))
        expect = ((dist <= r_outer * s).sum(axis=1) - 1)  # minus the point itself
        np.testing.assert_array_equal(d.sum(axis=1), expect)
    # the bins: one neighbour straight to the right at 1.5 scale units -> angle bin 0; the
    # radial bin is the log-spaced one holding it
    two = np.array([[0.0, 0.0], [1.0, 0.0]])
    d = shape_contexts(two, scale=1.0 / 1.5).reshape(2, 5, 12)
    edges = 0.125 * 24.0 ** (np.arange(6) / 5)
    ir = int(np.searchsorted(edges, 1.5, side="right")) - 1
    assert d[0, ir, 0] == 1 and d[0].sum() == 1
    assert d[1, ir, 6] == 1 and d[1].sum() == 1  # seen from the other point: 180 degrees


def test_soft_vote_histograms_sum_to_one():
    est = AgarwalTriggs(n_points=100, n_clusters=8, kmeans_samples=2000)
    from voxpose_core.kmeans_features import KMeansFeatures

    pts = np.stack([_random_points(100, seed=k) for k in range(6)])
    D = np.concatenate([shape_contexts(p) for p in pts])
    est.features_ = KMeansFeatures(n_clusters=8, random_state=0).fit(D)
    H = est.histograms(pts)
    assert H.shape == (6, 8)
    np.testing.assert_allclose(H.sum(axis=1), 1.0, atol=1e-12)
    assert np.all(H >= 0) and np.count_nonzero(H) > 6  # soft: several centres per frame


def test_root_is_placed_by_the_calibrated_camera():
    """A point set on the floor and its centroid at a known height are recovered."""
    cam = circular_rig(n=6)[0]
    # a vertical segment of 1.0 m at (0.3, -0.2): its lowest pixel on the floor
    X = np.array([[0.3, -0.2, z] for z in np.linspace(0.0, 1.0, 400)])
    uv = cam.project(X)
    geo = np.array([[uv[:, 0].mean(), uv[:, 1].mean(), uv[0, 0], uv[0, 1]]])
    r = locate_root(cam, geo)[0]
    assert np.linalg.norm(r[:2] - [0.3, -0.2]) < 0.01 and 0.4 < r[2] < 0.6
    assert np.isnan(locate_root(cam, silhouette_geometry(np.zeros((4, 4)))[None])).all()


# ----------------------------------------------------------------------------- estimator
@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    """Two training walks (one turned) and a held-out walk of another trial, 2 cameras."""
    d = tmp_path_factory.mktemp("at")
    rig = circular_rig(n=2)  # (one camera would place the subject at its own centre)
    out = {}
    for name, trial, frames, yaw in (("a", "07_01", (0, 150), 0.0), ("b", "07_02", (0, 150), 0.0),
                                     ("t", "07_03", (0, 60), 0.0)):
        p = d / f"{name}.mcap"
        synthesize(resolve_bvh(trial), p, rig, frames=frames, yaw_deg=yaw, progress=False)
        out[name] = p
    return out


@pytest.fixture(scope="module")
def model(bags, tmp_path_factory):
    est = train_from_bags([bags["a"], bags["b"]], AgarwalTriggs(**SMALL), workers=1,
                          log=lambda *a: None)
    path = tmp_path_factory.mktemp("atm") / "m.npz"
    est.save(path)
    return est, path


def test_fits_and_beats_the_mean_pose_on_held_out_frames(model, bags):
    from voxpose_core.agarwal_triggs import read_bag

    est, _ = model
    assert est.n_train_ <= 200 and 0 < est.regressor_.n_relevance_ <= est.n_train_
    assert est.camera_ == "cam0" and len(est.validation_) == 2
    b = read_bag(bags["t"], n_points=est.n_points)
    pred = est.predict_contours(b["points"], b["valid"])
    base = np.repeat(est.mean_angles_[None], len(pred), axis=0)
    err, err0 = mean_rms_deg(pred, b["angles"]), mean_rms_deg(base, b["angles"])
    assert err < 0.8 * err0, (err, err0)
    # the image path gives the same answer as the contour path
    from voxpose_core.bag import BagReader

    sils = [f.silhouettes["cam0"] for f in BagReader(str(bags["t"])).frames()][:5]
    np.testing.assert_allclose(est.predict(sils), pred[:5], atol=1e-12)


def test_save_load_round_trip_and_refusals(model, bags, tmp_path):
    from voxpose_core.agarwal_triggs import read_bag

    est, path = model
    again = AgarwalTriggs.load(path)
    b = read_bag(bags["t"], n_points=est.n_points)
    np.testing.assert_allclose(again.predict_contours(b["points"]),
                               est.predict_contours(b["points"]), atol=1e-12)
    assert again.get_params() == est.get_params() and again.camera_ == est.camera_
    np.testing.assert_allclose(again.joint_positions(est.mean_angles_[None], b["cam"], b["geometry"][:1]),
                               est.joint_positions(est.mean_angles_[None], b["cam"], b["geometry"][:1]))
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}

    def write(name, **change):
        a = dict(arrays, **change)
        for k in [k for k, v in change.items() if v is None]:
            a.pop(k)
        p = tmp_path / name
        np.savez(p, **a)
        return p

    raw = path.read_bytes()
    bad = tmp_path / "corrupt.npz"
    bad.write_bytes(raw[: len(raw) // 2])
    cases = {bad: "not a readable model file",
             write("v.npz", version=np.array(99)): "version 99",
             write("f.npz", format=np.array("voxpose-model")): "not a voxpose-agarwal-triggs",
             write("m.npz", kmeans_centres=None): "missing array",
             write("s.npz", kmeans_centres=arrays["kmeans_centres"][:, :10]): "k-means centres",
             write("n.npz", mvrvm_weights=arrays["mvrvm_weights"] * np.nan): "NaN",
             tmp_path / "absent.npz": "no such model file"}
    for p, message in cases.items():
        with pytest.raises(ModelError, match=message):
            AgarwalTriggs.load(p)
    # a flipped byte in the compressed payload is caught by the zip CRC
    flipped = bytearray(raw)
    with zipfile.ZipFile(path) as zf:
        info = zf.infolist()[len(zf.infolist()) // 2]
    flipped[info.header_offset + 30 + len(info.filename) + info.compress_size // 2] ^= 0xFF
    (tmp_path / "flip.npz").write_bytes(bytes(flipped))
    with pytest.raises(ModelError):
        AgarwalTriggs.load(tmp_path / "flip.npz")


def test_command_line_evaluate_json(model, bags, capsys):
    _, path = model
    assert main(["evaluate", "--model", str(path), "--bag", str(bags["t"]), "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert list(r) == ["frames", "mean_rms_deg", "per_joint_rms_deg", "heading_rms_deg",
                       "torso_rotation_rms_deg", "mpjpe_mm", "fps"]
    assert r["frames"] == 60 and len(r["per_joint_rms_deg"]) == 42 and r["mpjpe_mm"] > 0
    assert main(["evaluate", "--model", str(path) + ".nope", "--bag", str(bags["t"])]) == 2
    assert "no such model file" in capsys.readouterr().err
