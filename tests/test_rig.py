"""The voxpose-rig/1 file, its validation, the circular rig and the capture volume."""

import math

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from voxpose_core.camera import Camera
from voxpose_core.errors import RigError
from voxpose_core.rig import (
    FORMAT, Rig, capture_volume, circular_rig, format_float, in_view, load_rig,
    rig_from_yaml_text, rig_to_yaml_text, save_rig,
)


def two_camera_text(**overrides) -> str:
    """A valid two-camera rig as YAML text; ``overrides`` replace fields of camera 'cam1'."""
    rig = circular_rig(2, distortion=[-0.1, 0.01, 1e-5, -2e-5, 0.0])
    data = yaml.safe_load(rig_to_yaml_text(rig))
    cam = data["cameras"][1]
    for k, v in overrides.items():
        if v is KeyError:
            del cam[k]
        else:
            cam[k] = v
    return yaml.safe_dump(data, sort_keys=False)


# ------------------------------------------------------------------------------ round trip
def test_yaml_round_trip_is_exact(tmp_path):
    rng = np.random.default_rng(0)
    rig = circular_rig(5, distortion=rng.normal(0, 1e-3, 5), focal=512.25)
    path = tmp_path / "rig.yaml"
    save_rig(rig, path)
    back = load_rig(path)
    assert back.names == rig.names and back.source == str(path)
    for a, b in zip(rig, back):
        for f in "KDRt":
            assert np.array_equal(getattr(a, f), getattr(b, f)), f
        assert (a.width, a.height) == (b.width, b.height)
    assert back.allclose(rig, atol=0.0)


def test_yaml_text_is_the_contract():
    data = yaml.safe_load(rig_to_yaml_text(circular_rig(3)))
    assert data["format"] == FORMAT and data["world_frame"] == "world"
    cam = data["cameras"][0]
    assert set(cam) == {"name", "width", "height", "K", "D", "R", "t"}
    assert [len(cam[k]) for k in "KDRt"] == [9, 5, 9, 3]
    assert all(isinstance(v, float) for v in cam["D"] + cam["K"])


@pytest.mark.parametrize("x", [1e-5, -3.2e-300, 1e22, 0.1, -0.0, 5.0, 1 / 3])
def test_format_float_reads_back_as_the_same_float(x):
    assert yaml.safe_load(format_float(x)) == x


def test_numbers_written_by_yaml12_tools_are_accepted():
    text = two_camera_text(D=["1e-05", 0, 0, 0, 0])
    assert rig_from_yaml_text(text)["cam1"].D[0] == 1e-5


def test_rig_container():
    rig = circular_rig(4)
    assert len(rig) == 4 and rig.names == ("cam0", "cam1", "cam2", "cam3")
    assert [c.name for c in rig] == list(rig.names)
    assert rig["cam2"] is rig[2] and "cam3" in rig and "cam9" not in rig
    with pytest.raises(KeyError, match="cam9"):
        rig["cam9"]
    assert rig.centres.shape == (4, 3)


# ------------------------------------------------------------------------------ validation
BAD_CAMERA = [
    # (override of camera 'cam1', field named in the message, words in the message)
    (dict(K=KeyError), "K", "missing"),
    (dict(width=KeyError), "width", "missing"),
    (dict(t=KeyError), "t", "missing"),
    (dict(R=[1, 0, 0, 0, 1, 0, 0, 0, 1.1]), "R", "orthonormal"),
    (dict(R=[1, 0, 0, 0, 1, 0, 0, 0, -1]), "R", "reflection"),
    (dict(R=[1, 0, 0, 0, 1, 0, 0, 0]), "R", "expected 9"),
    (dict(K=[0, 0, 320, 0, 500, 240, 0, 0, 1]), "K", "positive"),
    (dict(K=[-500, 0, 320, 0, 500, 240, 0, 0, 1]), "K", "positive"),
    (dict(K=[500, 0, 320, 0, float("nan"), 240, 0, 0, 1]), "K", "non-finite"),
    (dict(K=[500, 0, 320, 0, 500, 240, 0, 0]), "K", "expected 9"),
    (dict(K=[500, 0, 320, 0, 500, 240, 0, 0, 2]), "K", "0, 0, 1"),
    (dict(K=[500, 3, 320, 0, 500, 240, 0, 0, 1]), "K", "skew"),
    (dict(D=[0, 0, 0, 0]), "D", "expected 5"),
    (dict(D=[0, 0, 0, 0, 0, 0]), "D", "expected 5"),
    (dict(D="none"), "D", "list"),
    (dict(t=[0, 0]), "t", "expected 3"),
    (dict(t=[0, 0, "x"]), "t", "not a number"),
    (dict(width=0), "width", "positive"),
    (dict(height=-480), "height", "positive"),
    (dict(height=480.5), "height", "integer"),
    (dict(width=True), "width", "integer"),
    (dict(name="cam 1"), "name", "A-Za-z0-9_"),
    (dict(name="cam0"), "name", "duplicate"),
]


@pytest.mark.parametrize("override,field,words", BAD_CAMERA,
                         ids=[f"{f}-{w}" for _, f, w in BAD_CAMERA])
def test_bad_camera_names_file_camera_and_field(override, field, words):
    with pytest.raises(RigError) as e:
        rig_from_yaml_text(two_camera_text(**override), source="bad.yaml")
    msg = str(e.value)
    assert msg.startswith("bad.yaml: "), msg
    assert f"field '{field}'" in msg, msg
    assert words in msg, msg
    # The camera is named (its name, or its position when the name itself is the problem).
    assert "'cam1'" in msg or "'cam 1'" in msg or "#1" in msg, msg
    assert "#1" in msg, msg


@pytest.mark.parametrize("text,words", [
    ("format: voxpose-rig/2\ncameras: []\n", "field 'format'"),
    ("cameras: []\n", "field 'format': missing"),
    ("format: voxpose-rig/1\n", "field 'cameras': missing"),
    ("format: voxpose-rig/1\ncameras: []\n", "no cameras"),
    ("format: voxpose-rig/1\ncameras: {a: 1}\n", "expected a list"),
    ("format: voxpose-rig/1\ncameras: [3]\n", "camera #0"),
    ("format: voxpose-rig/1\nworld_frame: [x]\ncameras: []\n", "world_frame"),
    ("- just a list\n", "not a voxpose-rig/1 mapping"),
    ("format: [unclosed\n", "not valid YAML"),
])
def test_bad_file(text, words):
    with pytest.raises(RigError, match="^f.yaml: ") as e:
        rig_from_yaml_text(text, source="f.yaml")
    assert words in str(e.value)


def test_unquoted_numeric_name_gets_a_hint():
    text = two_camera_text().replace("name: cam1", "name: 01")
    with pytest.raises(RigError, match=r"camera #1: field 'name': .*got 1 \(quote it"):
        rig_from_yaml_text(text, source="f.yaml")


def test_missing_name_is_reported_by_position():
    with pytest.raises(RigError, match=r"camera #1: field 'name': missing"):
        rig_from_yaml_text(two_camera_text(name=KeyError), source="f.yaml")


def test_load_rig_missing_file(tmp_path):
    with pytest.raises(RigError, match="nope.yaml"):
        load_rig(tmp_path / "nope.yaml")


def test_rig_constructor_validates_too():
    cam = circular_rig(1)[0]
    bad = Camera("x", 640, 480, cam.K, cam.D, cam.R * 2.0, cam.t)
    with pytest.raises(RigError, match=r"camera 'x' \(#1\): field 'R'"):
        Rig([cam, bad], source="mem")
    with pytest.raises(RigError, match="no cameras"):
        Rig([])


def test_check_image():
    rig = circular_rig(3, width=644, height=486)
    rig.check_image("cam1", 644, 486)
    with pytest.raises(RigError, match=r"camera 'cam1' \(#1\): field 'width': .*640x486.*644x486"):
        rig.check_image("cam1", 640, 486)
    with pytest.raises(RigError, match="field 'height'"):
        rig.check_image("cam2", 644, 480)
    with pytest.raises(RigError, match="'camX'"):
        rig.check_image("camX", 644, 486)


# ------------------------------------------------------------------------------ circular rig
def subject_volume():
    """Points a 2.0 m subject may occupy anywhere within 1 m of the centre with its arms out:
    a body cylinder of radius 1.25 m from the floor to 2.1 m, and an arm disc of radius 2.0 m
    at shoulder height (1.0 to 1.8 m). Shape (N, 3)."""
    def cylinder(r, z0, z1, n=90, nz=15):
        a, z = np.meshgrid(np.linspace(0, 2 * np.pi, n, endpoint=False), np.linspace(z0, z1, nz))
        return np.column_stack([r * np.cos(a).ravel(), r * np.sin(a).ravel(), z.ravel()])
    inner = np.random.default_rng(0).uniform([-0.8, -0.8, 0.0], [0.8, 0.8, 2.1], (500, 3))
    return np.concatenate([cylinder(1.25, 0.0, 2.1), cylinder(2.0, 1.0, 1.8), inner])


@pytest.mark.parametrize("n", [4, 6, 8])
def test_circular_rig_geometry(n):
    rig = circular_rig(n)
    assert len(rig) == n
    for i, cam in enumerate(rig):
        np.testing.assert_allclose(cam.R @ cam.R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(cam.R) == pytest.approx(1.0)
        c = cam.centre
        assert math.hypot(c[0], c[1]) == pytest.approx(4.0)
        assert c[2] == pytest.approx(2.0)
        assert math.atan2(c[1], c[0]) % (2 * np.pi) == pytest.approx(2 * np.pi * i / n, abs=1e-12)
        # Every camera looks at the centre of the capture volume: it projects to the
        # principal point, in front of the camera.
        uv, z = cam.project(np.array([0.0, 0.0, 1.0]), return_depth=True)
        np.testing.assert_allclose(uv, cam.K[:2, 2], atol=1e-9)
        assert z > 0
        assert cam.K[0, 0] == pytest.approx(320 / math.tan(math.radians(35)))


@pytest.mark.parametrize("n", [4, 6, 8])
def test_circular_rig_sees_subject_volume(n):
    rig = circular_rig(n)
    X = subject_volume()
    for cam in rig:
        assert in_view(cam, X, margin=40).all(), cam.name


def test_circular_rig_options():
    rig = circular_rig(3, radius=5.0, camera_height=1.2, target=(1.0, 2.0, 0.9), width=320,
                       height=200, focal=250.0, distortion=[0.01, 0, 0, 0, 0], names="c_{i}")
    assert rig.names == ("c_0", "c_1", "c_2")
    cam = rig["c_1"]
    assert (cam.width, cam.height) == (320, 200) and cam.K[0, 0] == 250.0 and cam.D[0] == 0.01
    assert cam.centre[2] == pytest.approx(1.2)
    assert np.hypot(*(cam.centre[:2] - [1.0, 2.0])) == pytest.approx(5.0)
    np.testing.assert_allclose(cam.project(np.array([1.0, 2.0, 0.9])), [159.5, 99.5], atol=1e-9)
    wide = circular_rig(2, fov=90.0)
    assert wide[0].K[0, 0] == pytest.approx(320.0)


# ------------------------------------------------------------------------------ capture volume
def test_capture_volume_bounds_the_commonly_seen_region():
    rig = circular_rig(6)
    lo, hi = capture_volume(rig)
    assert lo[2] == 0.0
    X = subject_volume()
    assert np.all(X >= lo) and np.all(X <= hi)
    # Contains every point seen by all cameras (above the floor) ...
    rng = np.random.default_rng(1)
    P = rng.uniform(lo - 1.0, hi + 1.0, (40_000, 3))
    P = P[P[:, 2] >= 0]
    seen = np.logical_and.reduce([in_view(c, P) for c in rig])
    assert seen.sum() > 1000
    assert np.all(P[seen] >= lo - 1e-9) and np.all(P[seen] <= hi + 1e-9)
    # ... and is tight: by symmetry the highest such point is on the axis, where the top image
    # edges of the cameras (2 m high, 4 m out, looking at z = 1) meet.
    pitch = np.arctan2(1.0, 4.0)
    half_fov = np.arctan((rig[0].K[1, 2] + 0.5) / rig[0].K[1, 1])
    top = 2.0 + 4.0 * np.tan(half_fov - pitch)
    assert top <= hi[2] < top + 0.05, (top, hi[2])
    assert rig.capture_volume(ceiling=2.5)[1][2] == 2.5


def test_in_view_refuses_points_behind_and_folded():
    cam = circular_rig(1)[0]
    behind = 2 * cam.centre  # beyond the camera, opposite the target
    assert not in_view(cam, behind[None])[0]
    # A strongly barrel-distorted lens folds far off-axis points back into the image.
    strong = Camera("s", 640, 480, cam.K, [-0.4, 0.0, 0, 0, 0], cam.R, cam.t)
    far = (cam.centre + 3.0 * np.array([1.5, 0.0, 1.0]) @ cam.R)[None]  # normalized r = 1.5
    uv = strong.project(far)[0]
    assert 0 <= uv[0] < 640 and 0 <= uv[1] < 480  # folded into the image ...
    assert not in_view(strong, far)[0]           # ... but not in view


# ------------------------------------------------------------------------------ properties
finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@settings(max_examples=60, deadline=None)
@given(D=st.lists(finite, min_size=5, max_size=5),
       t=st.lists(finite, min_size=3, max_size=3),
       f=st.floats(min_value=1e-3, max_value=1e6),
       c=st.lists(finite, min_size=2, max_size=2))
def test_yaml_round_trip_any_finite_numbers(D, t, f, c):
    cam = circular_rig(1)[0]
    K = [[f, 0, c[0]], [0, f, c[1]], [0, 0, 1]]
    rig = Rig([Camera("c", 10, 10, K, D, cam.R, t)])
    back = rig_from_yaml_text(rig_to_yaml_text(rig))
    for name in "KDRt":
        assert np.array_equal(getattr(back[0], name), getattr(rig[0], name))
