"""What the live benchmarks share: the environment, node processes, the synthetic cameras.

- :func:`live_env` puts this process and its children on localhost discovery, a private ROS
  domain (``ROS_DOMAIN_ID`` if set) and a log directory in the run's temporary directory.
- :func:`start_node` / :func:`stop` run a node module (``python -m voxpose_ros.<node>``) with
  ``-p`` parameters and its log in the temporary directory, and end it with SIGINT.
- :func:`node_in_thread` is an rclpy node spun in a thread of this process (the receiver).
- :func:`cpu_seconds` reads a process's user+sys time from ``/proc``.
- :func:`start_publisher` runs ``bench_carver_node.py --publish``: the bundled bag's
  silhouettes, pre-decoded and looped, at a rate, stamped with the wall-clock time of sending
  (the capture stamp); :func:`wait_ready` reads its first line.
- :func:`write_rig` writes the bag's rig to a file for the carver's ``rig_file``.
- :func:`receive_outputs` subscribes a receiver node to ``/joint_states``, ``/voxels`` and
  ``/voxpose/status``; :func:`start_pipeline` starts the carver and the estimator and waits
  until both say they are ready.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))
DEMO = REPO / "bags" / "demo_09_12.mcap"
PUBLISHER = REPO / "bench" / "bench_carver_node.py"
CLK_TCK = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int) -> float:
    """utime + stime of a process, from /proc/<pid>/stat."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def live_env(prefix: str):
    """A temporary directory and the environment of the run's processes (also applied to this
    one, before rclpy starts)."""
    tmp = Path(tempfile.mkdtemp(prefix=prefix))
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               ROS_DOMAIN_ID=os.environ.get("ROS_DOMAIN_ID", str(150 + os.getpid() % 80)),
               PYTHONUNBUFFERED="1", ROS_LOG_DIR=str(tmp / "log"))
    os.environ.update({k: env[k] for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_DOMAIN_ID")})
    return tmp, env


def write_rig(bag, tmp: Path) -> Path:
    from voxpose_core.bag import BagReader

    path = tmp / "rig.yaml"
    path.write_text(BagReader(str(bag)).rig_yaml())
    return path


def _pinned(cpus):
    """A ``preexec_fn`` setting the child's CPU affinity (as ``voxpose launch``'s ``cpus``)."""
    return (lambda: os.sched_setaffinity(0, cpus)) if cpus else None


def start_node(module: str, params: dict, env: dict, tmp: Path, name: str, cpus=None):
    """``python -m module --ros-args -p k:=v ...``, output to ``tmp/<name>.log``, on ``cpus``
    (default: any)."""
    args = ["--ros-args"]
    for k, v in params.items():
        args += ["-p", f"{k}:={v}"]
    log = open(tmp / f"{name}.log", "wb")
    return subprocess.Popen([sys.executable, "-m", module, *args], env=env, stdout=log,
                            stderr=subprocess.STDOUT, cwd=tmp, preexec_fn=_pinned(cpus))


def stop(proc, timeout: float = 15.0):
    """SIGINT, then SIGKILL after ``timeout`` s; returns the child's rusage (None if killed or
    already reaped)."""
    import time

    if proc.returncode is not None:
        return None
    proc.send_signal(signal.SIGINT)
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
        if pid:
            proc.returncode = os.waitstatus_to_exitcode(status)
            return usage
        time.sleep(0.05)
    proc.kill()
    proc.wait()
    return None


def node_in_thread(name: str):
    """(node, close) of an rclpy node spun in a daemon thread."""
    from voxpose_ros import runtime

    spun = runtime.ThreadedNode(name)
    return spun.node, spun.close


def pinning(pin: bool) -> dict:
    """``--pin``: the estimator alone on the last CPU, the carver and the cameras on the
    others (``voxpose launch``'s ``cpus``); ``{}`` when not asked or on one CPU."""
    usable = sorted(os.sched_getaffinity(0))
    if not pin or len(usable) < 2:
        return {}
    return {"estimator": [usable[-1]], "carver": usable[:-1], "publisher": usable[:-1]}


def start_publisher(args, env: dict, tmp: Path, cpus=None):
    """The synthetic cameras (``bench_carver_node.py --publish``) with the run's ``seconds``,
    ``rate``, ``frames`` and ``bag``; their JSON lines on stdout."""
    return subprocess.Popen([sys.executable, str(PUBLISHER), "--publish", "--seconds",
                             str(args.seconds), "--rate", str(args.rate), "--frames",
                             str(args.frames), "--bag", str(args.bag)],
                            env=env, stdout=subprocess.PIPE, text=True, cwd=tmp,
                            preexec_fn=_pinned(cpus))


def wait_ready(pub) -> bool:
    """The publisher's first line: True once every camera has a subscriber."""
    line = pub.stdout.readline()
    ready = json.loads(line) if line else {"error": "the publisher ended"}
    if "error" in ready:
        print(ready["error"])
        return False
    return True


def receive_outputs(node, joint_states: list, voxels: list, on_status):
    """Subscribe ``node`` to the pipeline's outputs: (capture stamp, receipt ns) of every
    JointState into ``joint_states``, the stamp of every grid into ``voxels``, and each
    ``/voxpose/status`` message to ``on_status``."""
    import time

    from sensor_msgs.msg import JointState
    from std_msgs.msg import String
    from voxpose_msgs.msg import VoxelGrid

    from voxpose_ros import qos
    from voxpose_ros.convert import stamp_ns

    node.create_subscription(JointState, "/joint_states",
                             lambda m: joint_states.append((stamp_ns(m.header.stamp),
                                                            time.time_ns())),
                             qos.stream_qos(100))
    node.create_subscription(VoxelGrid, "/voxels",
                             lambda m: voxels.append(stamp_ns(m.header.stamp)),
                             qos.stream_qos(100))
    node.create_subscription(String, "/voxpose/status", on_status, qos.stream_qos(20))


def start_pipeline(status: dict, rig_file, env: dict, tmp: Path, queue_depth: int,
                   label: str, extra: dict | None = None, timeout: float = 60.0,
                   carver: dict | None = None, estimator: dict | None = None,
                   cpus: dict | None = None):
    """Start the carver (rig from ``rig_file``) and the estimator (``queue_depth``) with
    ``extra`` parameters for both (``carver``, ``estimator``: for one only; ``cpus``: node ->
    CPUs, as :func:`pinning`), and wait until their status (``status``, filled by the caller's
    status callback) says they are ready and linked (:func:`runtime.pipeline_linked`: /voxels
    to the estimator and the caller's receiver, /joint_states to the receiver). Returns the
    processes, or None (after stopping them, with a line naming ``label`` and the logs) when
    they do not come up within ``timeout`` seconds."""
    import time

    from voxpose_ros import runtime

    extra = {"summary_period": 0.0, **(extra or {})}
    procs = {
        "carver": start_node("voxpose_ros.carver",
                             {"rig_file": rig_file, **extra, **(carver or {})},
                             env, tmp, "carver", (cpus or {}).get("carver")),
        "estimator": start_node("voxpose_ros.estimator",
                                {"queue_depth": queue_depth, **extra, **(estimator or {})},
                                env, tmp, "estimator", (cpus or {}).get("estimator")),
    }
    end = time.monotonic() + timeout
    while not (runtime.pipeline_linked(status, voxels_readers=2, joint_state_readers=1)
               and all(status.get(n, {}).get("ready") for n in ("carver", "estimator"))):
        if time.monotonic() > end or any(p.poll() is not None for p in procs.values()):
            print(f"{label}: the nodes did not come up (logs in {tmp})")
            for p in procs.values():
                stop(p)
            return None
        time.sleep(0.05)
    return procs
