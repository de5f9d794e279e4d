"""Foreign calibration formats: every writer's output reads back as the same rig; the Utrecht data."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from voxpose_core.camera import Camera
from voxpose_core.errors import RigError
from voxpose_core.importers import detect_format, load_any_rig
from voxpose_core.importers.easymocap import load_easymocap_rig, save_easymocap_rig
from voxpose_core.importers.pose2sim import load_pose2sim_rig, save_pose2sim_rig
from voxpose_core.importers.ros_camera_info import load_ros_rig, save_ros_rig
from voxpose_core.importers.utrecht import load_utrecht_rig
from voxpose_core.rig import Rig, circular_rig, load_rig, save_rig


def random_rig(seed=0, n=5) -> Rig:
    """Cameras with random intrinsics, distortion and poses, one rotated by exactly 180 deg
    (the Rodrigues conversion's hard case)."""
    rng = np.random.default_rng(seed)
    cams = []
    for i in range(n):
        f = rng.uniform(300, 900)
        K = [[f, 0, rng.uniform(300, 340)], [0, f * rng.uniform(0.98, 1.02), rng.uniform(220, 260)],
             [0, 0, 1]]
        D = rng.normal(0, [0.2, 0.05, 1e-3, 1e-3, 0.01])
        R = Rotation.random(random_state=seed * 10 + i).as_matrix() if i else np.diag([1., -1, -1])
        cams.append(Camera(f"cam_{i:02d}", 640, 480, K, D, R, rng.normal(0, 3, 3)))
    return Rig(cams)


def write_voxpose(rig, d):
    save_rig(rig, d / "rig.yaml")
    return d / "rig.yaml"


WRITERS = {
    "voxpose": (write_voxpose, load_rig, "voxpose"),
    "ros": (lambda r, d: save_ros_rig(r, d), load_ros_rig, "ros"),
    "ros_rvec": (lambda r, d: save_ros_rig(r, d, rodrigues=True), load_ros_rig, "ros"),
    "easymocap_yml": (lambda r, d: save_easymocap_rig(r, d, "yml")[0], load_easymocap_rig,
                      "easymocap"),
    "easymocap_xml": (lambda r, d: save_easymocap_rig(r, d, "xml")[1], load_easymocap_rig,
                      "easymocap"),
    "pose2sim": (lambda r, d: save_pose2sim_rig(r, d / "Calib.toml"), load_pose2sim_rig,
                 "pose2sim"),
}


def assert_same_rig(a: Rig, b: Rig, atol=1e-9):
    assert a.names == b.names
    for ca, cb in zip(a, b):
        assert (ca.width, ca.height) == (cb.width, cb.height)
        for f in "KDRt":
            np.testing.assert_allclose(getattr(ca, f), getattr(cb, f), atol=atol, rtol=0,
                                       err_msg=f"{ca.name}.{f}")
    rng = np.random.default_rng(9)
    for ca, cb in zip(a, b):
        # Points in view of the camera: a cone about its optical axis, 0.5 to 10 m away.
        d = np.column_stack([rng.uniform(-0.5, 0.5, (200, 2)), np.ones(200)])
        X = (d * rng.uniform(0.5, 10.0, (200, 1)) - ca.t) @ ca.R
        np.testing.assert_allclose(ca.project(X), cb.project(X), atol=1e-6, rtol=0)


@pytest.mark.parametrize("fmt", sorted(WRITERS))
@pytest.mark.parametrize("make", [lambda: circular_rig(6, distortion=[-0.2, 0.05, 1e-4, -2e-4,
                                                                        3e-3]),
                                  lambda: random_rig(1)], ids=["circular", "random"])
def test_round_trip(fmt, make, tmp_path):
    rig = make()
    write, read, name = WRITERS[fmt]
    path = write(rig, tmp_path)
    assert_same_rig(rig, read(path))
    # ... and load_any_rig finds the format from the file and from its directory.
    assert detect_format(path) == name
    assert_same_rig(rig, load_any_rig(path))
    assert_same_rig(rig, load_any_rig(tmp_path))


@pytest.mark.parametrize("fmt", sorted(WRITERS))
def test_names_yaml_would_misread(fmt, tmp_path):
    """EasyMocap names cameras 01, 02, ...: every writer must keep such names strings."""
    base = circular_rig(4)
    rig = Rig([Camera(n, c.width, c.height, c.K, c.D, c.R, c.t)
               for n, c in zip(["01", "yes", "1_0", "null"], base)])
    write, read, _ = WRITERS[fmt]
    if fmt == "easymocap_yml":  # OpenCV's YAML writer does not quote null: refused, not lost
        with pytest.raises(RigError, match="camera 'null': field 'name'"):
            write(rig, tmp_path)
        rig = Rig([Camera(n, c.width, c.height, c.K, c.D, c.R, c.t)
                   for n, c in zip(["01", "yes", "1_0", "NUL"], base)])
        assert read(write(rig, tmp_path)).names == ("01", "yes", "1_0", "NUL")
        return
    assert read(write(rig, tmp_path)).names == ("01", "yes", "1_0", "null")


def test_chained_round_trip_through_every_format(tmp_path):
    rig = random_rig(2)
    cur = rig
    for i, fmt in enumerate(sorted(WRITERS)):
        d = tmp_path / str(i)
        d.mkdir()
        write, read, _ = WRITERS[fmt]
        cur = read(write(cur, d))
    assert_same_rig(rig, cur, atol=1e-9)


# ---------------------------------------------------------------------------------- ROS
def test_ros_missing_and_bad_fields(tmp_path):
    rig = circular_rig(2)
    ext = save_ros_rig(rig, tmp_path)
    good = (tmp_path / "cam1.yaml").read_text()
    (tmp_path / "cam1.yaml").write_text(good.replace("image_height", "image_h"))
    with pytest.raises(RigError, match=r"cam1.yaml: camera 'cam1': field 'image_height': missing"):
        load_ros_rig(ext)
    (tmp_path / "cam1.yaml").write_text(good.replace("plumb_bob", "equidistant"))
    with pytest.raises(RigError, match=r"cam1.yaml: camera 'cam1': field 'distortion_model'"):
        load_ros_rig(ext)
    (tmp_path / "cam1.yaml").write_text(good)
    ext_text = ext.read_text()
    ext.write_text(ext_text.replace("    t: ", "    q: ", 1))
    with pytest.raises(RigError, match=r"extrinsics.yaml: camera 'cam0' \(#0\): field 't'"):
        load_ros_rig(ext)
    ext.write_text(ext_text.replace("    R: [", "    R: [2.0, ", 1))
    with pytest.raises(RigError, match=r"extrinsics.yaml: camera 'cam0' \(#0\): field 'R'"):
        load_ros_rig(ext)
    ext.write_text(ext_text)
    (tmp_path / "cam1.yaml").unlink()
    with pytest.raises(RigError, match="cam1.yaml: cannot read"):
        load_ros_rig(ext)
    with pytest.raises(RigError, match="nothing.yaml: cannot read"):
        load_ros_rig(tmp_path / "nothing.yaml")


def test_lone_ros_camera_yaml_asks_for_extrinsics(tmp_path):
    save_ros_rig(circular_rig(1), tmp_path)
    assert detect_format(tmp_path / "cam0.yaml") == "ros_intrinsics"
    with pytest.raises(RigError, match="intrinsics only"):
        load_any_rig(tmp_path / "cam0.yaml")
    rig = load_any_rig(tmp_path / "cam0.yaml", extrinsics=tmp_path / "extrinsics.yaml")
    assert rig.names == ("cam0",)


# ---------------------------------------------------------------------------------- EasyMocap
def test_easymocap_without_size_needs_one(tmp_path):
    import cv2

    rig = circular_rig(2)
    fs = cv2.FileStorage(str(tmp_path / "intri.yml"), cv2.FILE_STORAGE_WRITE)
    fs.startWriteStruct("names", cv2.FileNode_SEQ)
    for c in rig:
        fs.write("", c.name)
    fs.endWriteStruct()
    for c in rig:
        fs.write(f"K_{c.name}", c.K)
        fs.write(f"dist_{c.name}", c.D[:4].reshape(1, 4))  # EasyMocap also writes 4
    fs.release()
    save_easymocap_rig(rig, tmp_path / "x")
    (tmp_path / "extri.yml").write_text((tmp_path / "x" / "extri.yml").read_text())
    with pytest.raises(RigError, match=r"intri.yml: camera 'cam0': field 'W_cam0/H_cam0'"):
        load_easymocap_rig(tmp_path)
    back = load_easymocap_rig(tmp_path, size=(640, 480))
    assert_same_rig(rig, back)


def test_easymocap_rodrigues_and_matrix_must_agree(tmp_path):
    rig = circular_rig(2)
    _, extri = save_easymocap_rig(rig, tmp_path)
    text = extri.read_text()
    i = text.index("R_cam1")
    j = text.index("data: [", i) + len("data: [ ")
    extri.write_text(text[:j] + "9" + text[j:])  # corrupt one Rodrigues component
    with pytest.raises(RigError, match=r"extri.yml: camera 'cam1': field 'R_cam1': disagrees"):
        load_easymocap_rig(tmp_path)


def test_easymocap_missing_matrix(tmp_path):
    intri, _ = save_easymocap_rig(circular_rig(2), tmp_path)
    intri.write_text(intri.read_text().replace("K_cam1", "Q_cam1"))
    with pytest.raises(RigError, match=r"intri.yml: camera 'cam1': field 'K_cam1': missing"):
        load_easymocap_rig(tmp_path)


# ---------------------------------------------------------------------------------- Pose2Sim
def test_pose2sim_four_coefficients_and_fisheye(tmp_path):
    rig = circular_rig(2)  # k3 = 0: Pose2Sim's own four coefficients
    path = save_pose2sim_rig(rig, tmp_path / "Calib.toml")
    text = path.read_text()
    assert "distortions = [ 0.0, 0.0, 0.0, 0.0,]" in text and "[metadata]" in text
    assert_same_rig(rig, load_pose2sim_rig(path))
    path.write_text(text.replace("fisheye = false", "fisheye = true", 1))
    with pytest.raises(RigError, match=r"Calib.toml: camera 'cam0': field 'fisheye'"):
        load_pose2sim_rig(path)
    path.write_text(text.replace("rotation = ", "rot = ", 1))
    with pytest.raises(RigError, match=r"Calib.toml: camera 'cam0': field 'rotation': missing"):
        load_pose2sim_rig(path)


def test_unknown_format(tmp_path):
    p = tmp_path / "x.yaml"
    p.write_text("hello: world\n")
    with pytest.raises(RigError, match="x.yaml: unknown calibration format"):
        load_any_rig(p)
    with pytest.raises(RigError, match="no such file"):
        load_any_rig(tmp_path / "absent.yaml")


# ---------------------------------------------------------------------------------- Utrecht
@pytest.fixture(scope="module")
def utrecht_rigs(utrecht_dir):
    return {s: load_utrecht_rig(utrecht_dir, s) for s in ("studentA", "studentB")}


def test_utrecht_cameras(utrecht_rigs, utrecht_dir):
    import cv2

    for rig in utrecht_rigs.values():
        assert rig.names == ("cam1", "cam2", "cam3", "cam4")
        for cam in rig:
            cap = cv2.VideoCapture(str(utrecht_dir / cam.name / "video.avi"))
            ok, frame = cap.read()
            cap.release()
            assert ok
            rig.check_image(cam.name, frame.shape[1], frame.shape[0])
            assert (cam.width, cam.height) == (644, 486)
            np.testing.assert_allclose(cam.R @ cam.R.T, np.eye(3), atol=1e-9)
            assert np.linalg.det(cam.R) == pytest.approx(1.0)
            assert 450 < cam.K[0, 0] < 550  # a focal length in pixels, not mm


def test_utrecht_world_is_rep103_metres(utrecht_rigs):
    for s, rig in utrecht_rigs.items():
        C = rig.centres
        # Cameras on tripods/walls: 1.3 to 1.5 m above the floor (the board plane, z = 0),
        # a few metres apart.
        assert np.all((C[:, 2] > 1.0) & (C[:, 2] < 2.5)), (s, C)
        assert 2.0 < np.linalg.norm(C[0] - C[1]) < 8.0
        # They look, on the whole slightly down, towards a common point above the floor.
        axes = np.stack([cam.R[2] for cam in rig])
        assert axes[:, 2].mean() < 0, s
        A = sum(np.eye(3) - np.outer(a, a) for a in axes)
        b = sum((np.eye(3) - np.outer(a, a)) @ c for a, c in zip(axes, C))
        p = np.linalg.solve(A, b)
        assert 0.0 < p[2] < 1.5, p


def test_utrecht_calibrations_agree(utrecht_rigs):
    CA, CB = utrecht_rigs["studentA"].centres, utrecht_rigs["studentB"].centres
    dA = np.linalg.norm(CA[:, None] - CA[None], axis=-1)[np.triu_indices(4, 1)]
    dB = np.linalg.norm(CB[:, None] - CB[None], axis=-1)[np.triu_indices(4, 1)]
    rel = np.abs(dA - dB) / dA
    assert rel.max() < 0.03, rel  # measured 1.9 %
    # Both are z-up: the rotation between the two worlds (Procrustes on the centres) is a
    # rotation about the vertical by a few degrees at most (the origins differ by a board length).
    H = (CA - CA.mean(0)).T @ (CB - CB.mean(0))
    U, _, Vt = np.linalg.svd(H)
    Q = Vt.T @ np.diag([1, 1, np.sign(np.linalg.det(Vt.T @ U.T))]) @ U.T
    assert np.degrees(np.arccos(np.clip((np.trace(Q) - 1) / 2, -1, 1))) < 3.0
    assert Q[2, 2] > 0.998


def test_utrecht_load_any_rig(utrecht_dir):
    rig = load_any_rig(utrecht_dir / "cam3" / "calib_studentB_Fergusdemari_config.xml")
    assert rig.source.endswith("[studentB]") and len(rig) == 4
    assert load_any_rig(utrecht_dir).source.endswith("[studentA]")
    with pytest.raises(RigError, match="studentC"):
        load_utrecht_rig(utrecht_dir, "studentC")


def test_utrecht_capture_volume_holds_the_chair(utrecht_rigs):
    # The person on the chair carves to a ~0.9 x 0.6 x 1.4 m blob at x 0..0.9 m (both
    # calibrations) and y -0.7..-0.1 m (studentA) / 0.15..0.75 m (studentB).
    blob = {"studentA": ([0.0, -0.7, 0.0], [0.9, -0.1, 1.4]),
            "studentB": ([0.0, 0.15, 0.0], [0.9, 0.75, 1.4])}
    for s, rig in utrecht_rigs.items():
        lo, hi = rig.capture_volume(ceiling=2.5)
        assert np.all(lo <= blob[s][0]) and np.all(hi >= blob[s][1]), (s, lo, hi)
