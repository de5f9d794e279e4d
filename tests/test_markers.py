"""Markers for RViz/Foxglove and the human URDF.

- ``voxpose_core.markers``: bones between the right joints, surface voxels only.
- ``urdf/voxpose_human.urdf``: is what ``voxpose_core.urdf`` generates; parses; its revolute
  joints are exactly the contract's 42 angle names (all other joints fixed); the tree is
  connected from ``base_link``; forward kinematics of the URDF chain (numpy here, as
  robot_state_publisher composes ``origin * rotation(axis, q)``) at random poses puts the 14
  joints where ``voxpose_core.motion.from_angles`` does.
- The markers node as a real process: PoseArrays and a VoxelGrid in, MarkerArrays out.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from voxpose_core import names
from voxpose_core.grid import VoxelGrid
from voxpose_core.markers import BONES, bone_segments, surface_points
from voxpose_core.motion import from_angles
from voxpose_core.urdf import human_urdf

REPO = Path(__file__).resolve().parents[1]
URDF = REPO / "urdf" / "voxpose_human.urdf"


# ---------------------------------------------------------------------- pure geometry
def test_bone_segments_join_the_contract_joints():
    J = np.arange(42, dtype=float).reshape(14, 3)
    seg = bone_segments(J)
    assert seg.shape == (26, 3)
    pairs = {tuple(sorted((int(a[0]) // 3, int(b[0]) // 3))) for a, b in zip(seg[::2],
                                                                               seg[1::2])}
    idx = names.JOINT_NAMES.index
    assert (idx("left_elbow"), idx("left_wrist")) in pairs
    assert (idx("torso"), idx("right_hip")) in pairs
    assert len(pairs) == 13 and {j for p in pairs for j in p} == set(range(14))  # a tree
    with pytest.raises(ValueError, match="expected 14 joints"):
        bone_segments(J[:13])


def test_surface_points_are_the_shell_of_a_solid():
    occ = np.zeros((7, 7, 7), bool)
    occ[1:6, 1:6, 1:6] = True  # 125 voxels, 27 interior
    grid = VoxelGrid((1.0, 2.0, 3.0), 0.1, occ)
    pts = surface_points(grid)
    assert len(pts) == 125 - 27
    np.testing.assert_allclose(pts.min(0), [1.1, 2.1, 3.1])
    assert len(surface_points(grid, surface_only=False)) == 125
    assert len(surface_points(grid, max_points=10)) <= 10


# ---------------------------------------------------------------------- URDF
def rpy_matrix(r, p, y):
    def rot(axis, a):
        c, s = np.cos(a), np.sin(a)
        i, j = [(1, 2), (2, 0), (0, 1)][axis]
        R = np.eye(3)
        R[i, i] = R[j, j] = c
        R[i, j], R[j, i] = -s, s
        return R
    return rot(2, y) @ rot(1, p) @ rot(0, r)


def axis_rotation(axis, q):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(q) * K + (1 - np.cos(q)) * K @ K


def parse(text):
    root = ET.fromstring(text)
    links = [lk.get("name") for lk in root.findall("link")]
    joints = []
    for j in root.findall("joint"):
        o = j.find("origin")
        ax = j.find("axis")
        joints.append({
            "name": j.get("name"), "type": j.get("type"),
            "parent": j.find("parent").get("link"), "child": j.find("child").get("link"),
            "xyz": np.array([float(v) for v in o.get("xyz").split()]),
            "rpy": np.array([float(v) for v in o.get("rpy").split()]),
            "axis": None if ax is None else np.array([float(v) for v in ax.get("xyz").split()]),
        })
    return root, links, joints


def urdf_fk(joints, q):
    """World (base_link) position of every link for joint values q (name -> radians)."""
    T = {"base_link": np.eye(4)}
    pending = list(joints)
    while pending:
        rest = []
        for j in pending:
            if j["parent"] not in T:
                rest.append(j)
                continue
            local = np.eye(4)
            local[:3, :3] = rpy_matrix(*j["rpy"])
            local[:3, 3] = j["xyz"]
            if j["type"] == "revolute":
                rot = np.eye(4)
                rot[:3, :3] = axis_rotation(j["axis"], q[j["name"]])
                local = local @ rot
            T[j["child"]] = T[j["parent"]] @ local
        assert len(rest) < len(pending), "disconnected joints"
        pending = rest
    return {k: v[:3, 3] for k, v in T.items()}


def test_committed_urdf_is_the_generated_one():
    assert URDF.read_text() == human_urdf(), \
        "regenerate: python -m voxpose_core.urdf urdf/voxpose_human.urdf"


def test_urdf_names_joint_types_and_a_connected_tree():
    root, links, joints = parse(URDF.read_text())
    assert root.tag == "robot" and root.get("name") == "voxpose_human"
    revolute = [j["name"] for j in joints if j["type"] == "revolute"]
    assert sorted(revolute) == sorted(names.ANGLE_NAMES)  # the 42, once each
    assert {j["type"] for j in joints} == {"revolute", "fixed"}
    for j in joints:
        if j["type"] == "revolute":
            assert np.count_nonzero(j["axis"]) == 1
            lim = root.find(f"joint[@name='{j['name']}']/limit")
            assert float(lim.get("lower")) < 0 < float(lim.get("upper"))
    # a tree: unique links, every link but the root is the child of exactly one joint,
    # every joint's links exist, and everything hangs from base_link
    assert len(set(links)) == len(links)
    children = [j["child"] for j in joints]
    assert sorted(children) == sorted(set(links) - {"base_link"})
    assert all(j["parent"] in links for j in joints)
    assert set(urdf_fk(joints, {n: 0.0 for n in revolute})) == set(links)
    # the chain order of a BVH joint follows its channels (Z Y X on the CMU skeleton)
    by_child = {j["child"]: j for j in joints}
    chain, link = [], "LeftForeArm"
    while by_child[link]["type"] == "revolute":
        chain.append(by_child[link]["name"])
        link = by_child[link]["parent"]
    assert chain[::-1] == ["left_shoulder_z", "left_shoulder_y", "left_shoulder_x",
                           "left_elbow_z", "left_elbow_y", "left_elbow_x"]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_urdf_forward_kinematics_equals_from_angles(seed):
    rng = np.random.default_rng(seed)
    angles = rng.uniform(-1.2, 1.2, size=42)
    angles[names.ANGLE_NAMES.index("torso_y")] = rng.uniform(-np.pi, np.pi)
    _, _, joints = parse(URDF.read_text())
    pos = urdf_fk(joints, dict(zip(names.ANGLE_NAMES, angles)))
    from voxpose_core.names import CANONICAL_JOINT_MAP

    got = np.array([pos[CANONICAL_JOINT_MAP[j]] for j in names.JOINT_NAMES])
    want = from_angles(angles[None], height=1.75).joint_positions()[0]
    got, want = got - got[0], want - want[0]  # base_link sits at the torso
    np.testing.assert_allclose(got, want, atol=1e-6)
    # and not trivially: the pose is far from the rest pose
    rest = from_angles(np.zeros((1, 42)), height=1.75).joint_positions()[0]
    assert np.abs((rest - rest[0]) - want).max() > 0.2


# ---------------------------------------------------------------------- the node over DDS
def test_markers_node_publishes_skeletons_and_surface_voxels(tmp_path):
    pytest.importorskip("rclpy")
    from test_carver_node import Probe, node_env
    from visualization_msgs.msg import Marker, MarkerArray

    from voxpose_ros.convert import pose_array_msg, voxel_grid_to_msg

    probe = Probe()
    log = open(tmp_path / "markers.log", "wb")
    node = subprocess.Popen([sys.executable, "-m", "voxpose_ros.markers"],
                            env=node_env(tmp_path), stdout=log, stderr=subprocess.STDOUT,
                            cwd=tmp_path)
    try:
        from geometry_msgs.msg import PoseArray
        from voxpose_msgs.msg import VoxelGrid as VoxelGridMsg

        probe.subscribe("/voxpose/markers", MarkerArray)
        est = probe.publisher(names.JOINTS_TOPIC, PoseArray)
        gt = probe.publisher(names.GT_JOINTS_TOPIC, PoseArray)
        vox = probe.publisher(names.VOXELS_TOPIC, VoxelGridMsg)
        probe.wait_for(lambda: est.get_subscription_count() and gt.get_subscription_count()
                       and vox.get_subscription_count() and
                       probe.subs["/voxpose/markers"].get_publisher_count(),
                       what="the markers node")
        J = from_angles(np.zeros((1, 42))).joint_positions()[0]
        occ = np.zeros((6, 6, 6), bool)
        occ[1:5, 1:5, 1:5] = True  # 64 voxels, 8 interior
        stamp = 1_700_000_000_123_456_789
        est.publish(pose_array_msg(J, stamp))
        time.sleep(0.1)
        gt.publish(pose_array_msg(J + 0.1, stamp))
        time.sleep(0.1)
        vox.publish(voxel_grid_to_msg(VoxelGrid((0, 0, 0), 0.05, occ), stamp))
        time.sleep(0.1)
        est.publish(pose_array_msg(J[:13], stamp))  # bad: 13 joints
        probe.wait_for(lambda: len(probe.got["/voxpose/markers"]) >= 3, what="3 marker arrays")
        time.sleep(0.5)
    finally:
        node.send_signal(signal.SIGINT)
        node.wait(timeout=15)
        probe.close()
    arrays = probe.got["/voxpose/markers"]
    assert len(arrays) == 3
    by_ns = {m.ns: [] for a in arrays for m in a.markers}
    for a in arrays:
        for m in a.markers:
            by_ns[m.ns].append(m)
            assert m.header.frame_id == "world"
            assert m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == stamp
    assert set(by_ns) == {"joints", "ground_truth", "voxels"}
    for ns in ("joints", "ground_truth"):
        lines, spheres = by_ns[ns]
        assert lines.type == Marker.LINE_LIST and len(lines.points) == 2 * len(BONES)
        assert spheres.type == Marker.SPHERE_LIST and len(spheres.points) == 14
    p = by_ns["joints"][1].points[3]
    assert (p.x, p.y, p.z) == pytest.approx(tuple(J[3]))
    p = by_ns["ground_truth"][1].points[3]
    assert (p.x, p.y, p.z) == pytest.approx(tuple(J[3] + 0.1))
    assert by_ns["ground_truth"][0].color != by_ns["joints"][0].color
    (cubes,) = by_ns["voxels"]
    assert cubes.type == Marker.CUBE_LIST and len(cubes.points) == 64 - 8
    assert cubes.scale.x == pytest.approx(0.05)
    text = (tmp_path / "markers.log").read_text()
    assert "/joints: field 'poses' has 13 entries, expected 14" in text
    assert "published 3 marker arrays" in text
