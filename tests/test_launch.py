"""``voxpose launch``: toy nodes started from a YAML file as real processes, supervised,
restarted, and all stopped on SIGINT (escalating to SIGKILL for one that ignores it)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

pytest.importorskip("rclpy")

from voxpose_ros.launch import LaunchError, load_config  # noqa: E402

REPO = Path(__file__).resolve().parents[1]

TOY = '''
"""A toy node: logs its parameter, writes a marker file when closed cleanly."""
import os, sys
from pathlib import Path
from rclpy.node import Node
from voxpose_ros import runtime


class Toy(Node):
    NODE_NAME = "toy"

    def __init__(self, **kw):
        super().__init__(self.NODE_NAME, **kw)
        self.p = runtime.declare(self, {"greeting": "none", "marker_dir": "."})
        print(f"{self.get_name()} says {self.p['greeting']} "
              f"profile={os.environ.get('FASTDDS_DEFAULT_PROFILES_FILE')}", flush=True)

    def close(self):
        Path(self.p["marker_dir"], self.get_name() + ".closed").write_text("ok")


def main():
    return runtime.run_node(Toy)
'''

STUBBORN = '''
import signal, time
signal.signal(signal.SIGINT, signal.SIG_IGN)
print("stubborn ready", flush=True)
while True:
    time.sleep(0.1)
'''


@pytest.fixture
def toys(tmp_path):
    (tmp_path / "toy_node.py").write_text(TOY)
    (tmp_path / "stubborn.py").write_text(STUBBORN)
    return tmp_path


def launch(tmp_path, config: dict):
    cfg = tmp_path / "launch.yaml"
    cfg.write_text(yaml.safe_dump(config, sort_keys=False))
    env = dict(os.environ)  # ROS_DOMAIN_ID and localhost discovery of conftest
    env.pop("FASTDDS_DEFAULT_PROFILES_FILE", None)
    env["PYTHONPATH"] = os.pathsep.join([str(tmp_path), str(REPO)])
    env["ROS_LOG_DIR"] = str(tmp_path / "ros_log")
    env["PYTHONUNBUFFERED"] = "1"
    return subprocess.Popen([sys.executable, "-m", "voxpose_core.cli", "launch", "--config",
                             str(cfg)], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, cwd=tmp_path)


def read_until(proc, needles, timeout=20.0):
    """Lines of proc's output until every needle was seen (or fail)."""
    import selectors

    lines, todo = [], set(needles)
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    end = time.monotonic() + timeout
    while todo and time.monotonic() < end:
        if not sel.select(timeout=0.2):
            continue
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        todo = {n for n in todo if not any(n in x for x in lines)}
    assert not todo, f"never saw {todo} in:\n{''.join(lines)}"
    return lines


def pid_of(line):
    """The pid of a ``started (pid N[, CPUs ...])`` line."""
    return int(line.split("(pid ")[1].split(")")[0].split(",")[0])


def pids(lines):
    return [pid_of(x) for x in lines if "started (pid" in x]


def interrupt(proc):
    """SIGINT to the supervisor; its remaining output (it is killed if it does not end)."""
    try:
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    return out


def alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_two_nodes_start_with_parameters_and_stop_on_sigint(toys):
    nodes = [{"name": n, "module": "toy_node", "restart": "never",
              "parameters": {"greeting": f"hello from {n}", "marker_dir": str(toys)}}
             for n in ("alpha", "beta")]
    proc = launch(toys, {"stop_timeout": 10.0, "nodes": nodes})
    try:
        lines = read_until(proc, ["[alpha] alpha says hello from alpha",
                                  "[beta] beta says hello from beta"])
        assert all(f"profile={REPO / 'config' / 'fastdds.xml'}" in x
                   for x in lines if " says " in x)  # the shipped Fast DDS profile
        children = pids(lines)
        assert len(children) == 2
    finally:
        out = interrupt(proc)
    assert proc.returncode == 0, out
    assert "[launch] stopping alpha, beta" in out
    assert "alpha: stopped (code 0)" in out and "beta: stopped (code 0)" in out
    assert (toys / "alpha.closed").exists() and (toys / "beta.closed").exists()  # clean exits
    assert not any(alive(p) for p in children)


def test_on_failure_restarts_then_gives_up_and_sigkill_escalation(toys):
    nodes = [
        {"name": "crashy", "executable": sys.executable, "args": ["-c", "raise SystemExit(3)"],
         "restart": "on-failure", "max_restarts": 2, "restart_delay": 0.1},
        {"name": "stubborn", "executable": sys.executable, "args": [str(toys / "stubborn.py")]},
    ]
    proc = launch(toys, {"stop_timeout": 1.0, "nodes": nodes})
    try:
        lines = read_until(proc, ["[stubborn] stubborn ready",
                                  "crashy: restarting in 0.1 s (2 of 2)"])
        lines += read_until(proc, ["crashy: exited with code 3"] * 1, timeout=10)
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    out = "".join(lines) + out
    assert out.count("crashy: exited with code 3") == 3  # the first run and two restarts
    assert "stubborn: did not stop within 1 s: SIGKILL" in out
    assert proc.returncode == 1  # a node failed
    assert not any(alive(p) for p in pids(out.splitlines(True)))


def test_bad_launch_files_are_refused_naming_node_and_field(tmp_path):
    def bad(doc, match):
        f = tmp_path / "l.yaml"
        f.write_text(yaml.safe_dump(doc))
        with pytest.raises(LaunchError, match=match):
            load_config(f)

    bad({"nodes": []}, "non-empty list 'nodes'")
    bad({"nodes": [{"name": "a"}]}, "node a: give exactly one of 'module' or 'executable'")
    bad({"nodes": [{"name": "a", "module": "m", "restart": "always"}]}, "node a: 'restart'")
    bad({"nodes": [{"name": "a", "module": "m", "paramters": {}}]}, "unknown field.*paramters")
    bad({"nodes": [{"name": "a", "module": "m"}, {"name": "a", "module": "m"}]}, "duplicate")
    bad({"nodes": [{"name": "a", "module": "m", "cpus": "1"}]}, "node a: 'cpus' must be a")
    bad({"nodes": [{"name": "a", "module": "m", "cpus": []}]}, "node a: 'cpus' must be a")
    bad({"nodes": [{"name": "a", "module": "m", "cpus": [4096]}]}, r"node a: 'cpus' \[4096\] not usable")
    with pytest.raises(LaunchError, match="cannot read"):
        load_config(tmp_path / "missing.yaml")


def test_cpus_pin_the_node_process_and_its_threads(toys):
    """A node with ``cpus`` runs on those CPUs only, every thread of it (DDS's too); one
    without inherits the supervisor's affinity."""
    usable = sorted(os.sched_getaffinity(0))
    one = usable[-1]
    nodes = [{"name": "pinned", "module": "toy_node", "cpus": [one],
              "parameters": {"greeting": "hi", "marker_dir": str(toys)}},
             {"name": "free", "module": "toy_node",
              "parameters": {"greeting": "hi", "marker_dir": str(toys)}}]
    proc = launch(toys, {"stop_timeout": 10.0, "nodes": nodes})
    try:
        lines = read_until(proc, ["[pinned] pinned says hi", "[free] free says hi"])
        started = {x.split("[launch] ")[-1].split(":")[0]: x for x in lines if "started (pid" in x}
        assert f"CPUs {one})" in started["pinned"] and "CPUs" not in started["free"]
        pinned, free = pid_of(started["pinned"]), pid_of(started["free"])
        tasks = list((Path("/proc") / str(pinned) / "task").iterdir())
        assert len(tasks) > 1  # rclpy's and DDS's threads
        assert all(os.sched_getaffinity(int(t.name)) == {one} for t in tasks)
        assert os.sched_getaffinity(free) == set(usable)
    finally:
        out = interrupt(proc)
    assert proc.returncode == 0, out


def test_default_launch_file_loads():
    cfg = load_config(REPO / "config" / "launch_default.yaml")
    assert [n.name for n in cfg.nodes] == ["player", "carver", "estimator", "recorder"]
    assert cfg.nodes[0].shutdown_on_exit and cfg.nodes[0].parameters["bag"]


def test_pipeline_linked_needs_every_matched_end():
    """The nodes' status says which of their ends matched; a tool sends frames only when the
    carver reaches enough /voxels readers, the estimator hears the carver and reaches enough
    /joint_states readers (a carver still waiting for its rig is linked already)."""
    from voxpose_ros.runtime import pipeline_linked

    status = {"carver": {"ready": False, "subscribers": {"/voxels": 2}},
              "estimator": {"publishers": {"/voxels": 1}, "subscribers": {"/joint_states": 2}}}
    assert pipeline_linked(status, voxels_readers=2, joint_state_readers=2)
    assert not pipeline_linked(status, voxels_readers=3, joint_state_readers=2)
    assert not pipeline_linked(status, voxels_readers=2, joint_state_readers=3)
    status["estimator"]["publishers"]["/voxels"] = 0
    assert not pipeline_linked(status)
    assert not pipeline_linked({})
