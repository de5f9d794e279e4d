"""Camera geometry against OpenCV: projection, pixel rays, look_at."""

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from voxpose_core.camera import Camera, look_at

# Utrecht cam1 (studentA): strong barrel distortion, the hardest lens we meet.
UTRECHT_D = [-0.3648572788134014, 0.18331207495388777, 0.0004737582514724924,
             0.00022628285985917395, -0.0517166339208001]


def random_camera(rng, width=320, height=240, strong=False):
    f = rng.uniform(200, 600)
    K = [[f * rng.uniform(0.95, 1.05), 0, width / 2 + rng.uniform(-20, 20)],
         [0, f, height / 2 + rng.uniform(-20, 20)], [0, 0, 1]]
    if strong:
        D = UTRECHT_D
    else:
        D = rng.normal(0, [0.1, 0.05, 0.002, 0.002, 0.01])
    R = Rotation.random(random_state=rng.integers(1 << 31)).as_matrix()
    t = rng.normal(0, 2.0, 3)
    return Camera("c", width, height, K, D, R, t)


def points_in_front(cam, rng, n=500):
    """World points in front of the camera, inside a cone around the optical axis."""
    d = np.column_stack([rng.uniform(-0.6, 0.6, n), rng.uniform(-0.45, 0.45, n), np.ones(n)])
    Xc = d * rng.uniform(0.5, 10.0, (n, 1))
    return (Xc - cam.t) @ cam.R  # R^T (Xc - t)


def test_project_matches_cv2_projectPoints():
    rng = np.random.default_rng(0)
    for _ in range(40):
        cam = random_camera(rng, strong=bool(rng.integers(2)))
        X = points_in_front(cam, rng)
        rvec = cv2.Rodrigues(cam.R)[0]
        ref = cv2.projectPoints(X.reshape(-1, 1, 3), rvec, cam.t, cam.K, cam.D)[0].reshape(-1, 2)
        uv, z = cam.project(X, return_depth=True)
        assert np.all(z > 0)
        # cv2.Rodrigues round trip costs ~1e-15 rad; 1e-7 px leaves room for that at 10 m.
        np.testing.assert_allclose(uv, ref, atol=1e-7, rtol=0)


def test_project_shapes():
    rng = np.random.default_rng(1)
    cam = random_camera(rng)
    X = points_in_front(cam, rng, 12).reshape(3, 4, 3)
    uv, z = cam.project(X, return_depth=True)
    assert uv.shape == (3, 4, 2) and z.shape == (3, 4)
    assert cam.project(X[0, 0]).shape == (2,)


@pytest.mark.parametrize("strong", [False, True])
def test_pixel_rays_invert_project(strong):
    rng = np.random.default_rng(2 + strong)
    for _ in range(3):
        cam = random_camera(rng, 160, 120, strong=strong)
        rays, valid = cam.pixel_rays(return_valid=True)
        assert rays.shape == (120, 160, 3) and valid.mean() > 0.99
        np.testing.assert_allclose(np.linalg.norm(rays, axis=-1), 1.0, atol=1e-12)
        depth = rng.uniform(0.5, 8.0, rays.shape[:2] + (1,))
        X = (rays * depth) @ cam.R + cam.centre  # optical -> world: R^T d + C
        uv = cam.project(X)
        v, u = np.mgrid[0:120, 0:160]
        err = np.hypot(uv[..., 0] - u, uv[..., 1] - v)
        assert err[valid].max() < 1e-3, err[valid].max()


def test_pixel_rays_full_utrecht_size():
    """Utrecht cam1's polynomial folds back inside the image corners: those few pixels have no
    ray, are flagged invalid and get the fold-radius ray; every other pixel inverts exactly."""
    K = [[487.75546965188533, 0, 334.80161620414486], [0, 489.09279377337333, 222.86276034902014],
         [0, 0, 1]]
    R, t = look_at([4.0, 0.0, 1.5], [0.0, 0.0, 1.0])
    cam = Camera("u", 644, 486, K, UTRECHT_D, R, t)
    assert np.sqrt(cam.fold_radius2()) == pytest.approx(1.307, abs=1e-3)
    rays, valid = cam.pixel_rays(return_valid=True)
    assert 0 < np.count_nonzero(~valid) < 200  # 73: the bottom-left corner only
    assert valid[:, 100:-100].all()
    uv = cam.project((rays * 3.0) @ cam.R + cam.centre)
    v, u = np.mgrid[0:486, 0:644]
    err = np.hypot(uv[..., 0] - u, uv[..., 1] - v)
    assert err[valid].max() < 1e-3
    # Invalid pixels get rays at the fold radius, pointing their way.
    xy = rays[~valid][:, :2] / rays[~valid][:, 2:]
    np.testing.assert_allclose(np.sum(xy ** 2, axis=1), cam.fold_radius2(), rtol=1e-9)


def test_no_fold_for_mild_lenses():
    cam = Camera("m", 10, 10, np.diag([10.0, 10.0, 1.0]), [0.05, 0.01, 0, 0, 0])
    assert cam.fold_radius2() == float("inf")
    assert Camera("z", 10, 10, np.diag([10.0, 10.0, 1.0])).fold_radius2() == float("inf")


def test_undistort_inverts_distort():
    cam = Camera("u", 644, 486, np.diag([490.0, 490.0, 1.0]), UTRECHT_D)
    rng = np.random.default_rng(4)
    x, y = rng.uniform(-0.8, 0.8, (2, 1000))
    xd, yd = cam.distort_normalized(x, y)
    xu, yu = cam.undistort_normalized(xd, yd)
    np.testing.assert_allclose(xu, x, atol=1e-10)
    np.testing.assert_allclose(yu, y, atol=1e-10)


def test_pixel_rays_without_distortion_match_inverse_K():
    cam = Camera("p", 8, 6, [[10.0, 0, 3.5], [0, 12.0, 2.5], [0, 0, 1]])
    rays = cam.pixel_rays()
    np.testing.assert_allclose(rays[2, 3] / rays[2, 3, 2], [(3 - 3.5) / 10, (2 - 2.5) / 12, 1])


def test_look_at():
    rng = np.random.default_rng(5)
    K = [[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]]
    for _ in range(20):
        eye = rng.normal(0, 4, 3)
        target = rng.normal(0, 1, 3)
        R, t = look_at(eye, target)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        cam = Camera("l", 320, 240, K, R=R, t=t)
        np.testing.assert_allclose(cam.centre, eye, atol=1e-12)
        uv, z = cam.project(target, return_depth=True)
        np.testing.assert_allclose(uv, [160, 120], atol=1e-9)
        assert z == pytest.approx(np.linalg.norm(target - eye))
        # No roll: the world's up points up the image (v decreases), x axis horizontal.
        assert abs(R[0, 2]) < 1e-12
        up = cam.project(target + [0, 0, 0.01])
        assert up[1] < 120


def test_look_at_straight_down():
    R, t = look_at([0, 0, 5.0], [0, 0, 0])
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(R[2], [0, 0, -1])
