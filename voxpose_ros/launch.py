"""``voxpose launch [--config C.yaml]``: the node suite as separate processes, supervised.

The ros2 launch tool has no wheel; this is the small part of it we need. One YAML file lists
the nodes (default ``config/launch_default.yaml``)::

    stop_timeout: 10.0          # seconds a node gets to exit after SIGINT, then SIGKILL
    env: {VAR: value}           # for every node
    nodes:
      - name: player            # the ROS node name (-r __node:=player) and the log prefix
        module: voxpose_ros.player    # runs `python -c "...module.main()"`, or
        # executable: some-command    # a program on PATH (args follow)
        args: []                # extra command-line arguments
        parameters: {bag: in.mcap, rate: 1.0}   # a temporary ROS parameter file
        env: {}
        cpus: [1]               # optional: pin the node's process to these CPUs (affinity)
        restart: never          # never | on-failure
        max_restarts: 3
        shutdown_on_exit: false # when this node ends (any code), stop the suite

Every child gets ``FASTDDS_DEFAULT_PROFILES_FILE`` (the project's ``config/fastdds.xml``)
unless the user set it, and ``AMENT_PREFIX_PATH``. Ctrl-C or SIGTERM stops the suite: SIGINT
to each node in list order (upstream first, so that each drains into the next), waiting up to
``stop_timeout`` for each, then SIGKILL; a second Ctrl-C kills at once. Children run in their
own process group (the terminal's Ctrl-C reaches only the supervisor) and get SIGTERM if the
supervisor dies (Linux parent-death signal).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional

import yaml

from voxpose_core.errors import VoxposeError

from . import runtime

RESTART_POLICIES = ("never", "on-failure")
_NODE_KEYS = {"name", "module", "function", "executable", "args", "parameters", "env", "cpus",
              "restart", "max_restarts", "restart_delay", "shutdown_on_exit"}
_TOP_KEYS = {"nodes", "stop_timeout", "env"}


# How a `module:` node runs: its main() (with sys.argv as for `python -m`); a module that is not
# there is one line, not a traceback.
_RUN_MODULE = """import importlib, sys
sys.argv[0] = {module!r}
try:
    m = importlib.import_module({module!r})
except ModuleNotFoundError as e:
    if e.name and {module!r}.startswith(e.name):
        sys.exit(f"voxpose launch: no module {module!r} ({{e}})")
    raise
sys.exit(m.{func}())
"""


class LaunchError(VoxposeError):
    """A launch file that cannot be used; the message names the file, node and field."""


@dataclass
class NodeSpec:
    name: str
    command: List[str]  # without the parameter-file arguments
    parameters: Dict[str, object] = field(default_factory=dict)
    env: Dict[str, str] = field(default_factory=dict)
    restart: str = "never"
    max_restarts: int = 3
    restart_delay: float = 1.0
    shutdown_on_exit: bool = False
    cpus: Optional[List[int]] = None  # CPU affinity of the process; None: inherited


@dataclass
class LaunchConfig:
    nodes: List[NodeSpec]
    stop_timeout: float = 10.0


# ---------------------------------------------------------------------- the file
def load_config(path) -> LaunchConfig:
    """Read and check a launch file.

    Raises
    ------
    LaunchError
        Naming the file, the node (by index and name) and the field.
    """
    p = Path(path)
    try:
        doc = yaml.safe_load(p.read_text(encoding="utf-8"))
    except OSError as e:
        raise LaunchError(f"{p}: cannot read: {e.strerror or e}") from None
    except yaml.YAMLError as e:
        raise LaunchError(f"{p}: not valid YAML: {e}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("nodes"), list) or not doc["nodes"]:
        raise LaunchError(f"{p}: expected a mapping with a non-empty list 'nodes'")
    unknown = set(doc) - _TOP_KEYS
    if unknown:
        raise LaunchError(f"{p}: unknown key(s) {', '.join(sorted(map(str, unknown)))} "
                          f"(expected {', '.join(sorted(_TOP_KEYS))})")
    try:
        stop_timeout = float(doc.get("stop_timeout", 10.0))
    except (TypeError, ValueError):
        raise LaunchError(f"{p}: 'stop_timeout' must be a number of seconds") from None
    common_env = _env(doc.get("env") or {}, f"{p}: 'env'")
    nodes, seen = [], set()
    for i, n in enumerate(doc["nodes"]):
        where = f"{p}: nodes[{i}]"
        if not isinstance(n, dict):
            raise LaunchError(f"{where}: expected a mapping, got {type(n).__name__}")
        name = n.get("name")
        if not isinstance(name, str) or not name.replace("_", "").isalnum():
            raise LaunchError(f"{where}: 'name' must be a node name ([A-Za-z0-9_]+), "
                              f"got {name!r}")
        where = f"{p}: node {name}"
        if name in seen:
            raise LaunchError(f"{where}: duplicate name")
        seen.add(name)
        bad = set(n) - _NODE_KEYS
        if bad:
            raise LaunchError(f"{where}: unknown field(s) {', '.join(sorted(map(str, bad)))}")
        if ("module" in n) == ("executable" in n):
            raise LaunchError(f"{where}: give exactly one of 'module' or 'executable'")
        args = n.get("args") or []
        if not isinstance(args, list):
            raise LaunchError(f"{where}: 'args' must be a list")
        if "module" in n:
            command = [sys.executable, "-c", _RUN_MODULE.format(module=str(n["module"]),
                                                              func=str(n.get("function",
                                                                             "main")))]
        else:
            command = [str(n["executable"])]
        command += [str(a) for a in args]
        params = n.get("parameters") or {}
        if not isinstance(params, dict):
            raise LaunchError(f"{where}: 'parameters' must be a mapping")
        restart = str(n.get("restart", "never"))
        if restart not in RESTART_POLICIES:
            raise LaunchError(f"{where}: 'restart' must be one of {', '.join(RESTART_POLICIES)}, "
                              f"got {restart!r}")
        try:
            max_restarts = int(n.get("max_restarts", 3))
            restart_delay = float(n.get("restart_delay", 1.0))
        except (TypeError, ValueError):
            raise LaunchError(f"{where}: 'max_restarts'/'restart_delay' must be numbers") from None
        nodes.append(NodeSpec(name, command, params, {**common_env, **_env(n.get("env") or {},
                                                                            f"{where}: 'env'")},
                              restart, max_restarts, restart_delay,
                              bool(n.get("shutdown_on_exit", False)),
                              _cpus(n["cpus"], where) if "cpus" in n else None))
    return LaunchConfig(nodes, stop_timeout)


def _env(d, where) -> Dict[str, str]:
    if not isinstance(d, dict):
        raise LaunchError(f"{where} must be a mapping of variable -> value")
    return {str(k): "" if v is None else str(v) for k, v in d.items()}


def _cpus(value, where) -> List[int]:
    """A node's ``cpus``: a non-empty list of CPU numbers this process may run on."""
    if (not isinstance(value, list) or not value
            or not all(isinstance(c, int) and not isinstance(c, bool) for c in value)):
        raise LaunchError(f"{where}: 'cpus' must be a non-empty list of CPU numbers, "
                          f"got {value!r}")
    usable = sorted(os.sched_getaffinity(0))
    missing = sorted(set(value) - set(usable))
    if missing:
        raise LaunchError(f"{where}: 'cpus' {missing} not usable here (this process may run on "
                          f"CPUs {', '.join(map(str, usable))})")
    return sorted(set(value))


def default_config() -> Path:
    p = runtime.config_path("launch_default.yaml")
    if p is None:
        raise LaunchError("no config/launch_default.yaml installed; give --config")
    return p


# ---------------------------------------------------------------------- supervision
def _child_setup(cpus: Optional[List[int]]):
    """What a child does before exec: its CPU affinity (inherited by every thread it starts,
    DDS's included), then :func:`_set_parent_death_signal`."""

    def setup():
        if cpus:
            os.sched_setaffinity(0, cpus)
        _set_parent_death_signal()

    return setup


def _set_parent_death_signal():  # in the child, before exec
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except Exception:
        pass
    os.setpgrp()  # own process group: the terminal's Ctrl-C goes to the supervisor only


class _Child:
    def __init__(self, spec: NodeSpec, param_dir: Path, out):
        self.spec = spec
        self.restarts = 0
        self.proc: Optional[subprocess.Popen] = None
        self.finished = False  # exited and will not be restarted
        self.restart_at: Optional[float] = None
        self._out = out
        self._params_file = None
        if spec.parameters:
            self._params_file = param_dir / f"{spec.name}.yaml"
            self._params_file.write_text(yaml.safe_dump(
                {"/**": {"ros__parameters": spec.parameters}}, sort_keys=False))

    def command(self) -> List[str]:
        cmd = list(self.spec.command) + ["--ros-args", "-r", f"__node:={self.spec.name}"]
        if self._params_file is not None:
            cmd += ["--params-file", str(self._params_file)]
        return cmd

    def start(self, env: Dict[str, str]) -> None:
        child_env = {**env, **self.spec.env, "PYTHONUNBUFFERED": "1"}
        self.proc = subprocess.Popen(self.command(), env=child_env, stdin=subprocess.DEVNULL,
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     preexec_fn=_child_setup(self.spec.cpus))
        threading.Thread(target=self._pump, args=(self.proc,), daemon=True).start()
        pinned = f", CPUs {','.join(map(str, self.spec.cpus))}" if self.spec.cpus else ""
        self._say(f"started (pid {self.proc.pid}{pinned})")

    def _pump(self, proc) -> None:
        for line in iter(proc.stdout.readline, b""):
            self._out.write(f"[{self.spec.name}] {line.decode('utf-8', 'replace')}")
            self._out.flush()
        proc.stdout.close()

    def _say(self, text: str) -> None:
        self._out.write(f"[launch] {self.spec.name}: {text}\n")
        self._out.flush()

    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None


class Supervisor:
    """Starts, watches, restarts and stops the nodes of a :class:`LaunchConfig`."""

    def __init__(self, config: LaunchConfig, out=None, env=None):
        self.config = config
        self.out = out or sys.stdout
        self.env = runtime.prepare_environment(dict(os.environ if env is None else env))
        self._tmp = tempfile.TemporaryDirectory(prefix="voxpose-launch-")
        self.children = [_Child(s, Path(self._tmp.name), self.out) for s in config.nodes]
        self.signals = 0
        self.failed = False

    def _log(self, text: str) -> None:
        self.out.write(f"[launch] {text}\n")
        self.out.flush()

    def _on_signal(self, signum, frame) -> None:
        self.signals += 1

    def run(self) -> int:
        """Until every node has ended or a signal came; 0 when every node ended with 0 (or was
        stopped by us), else 1."""
        old = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            for c in self.children:
                c.start(self.env)
            while not self.signals:
                if self._watch():
                    break
                if all(c.finished for c in self.children):
                    break
                time.sleep(0.1)
            self.stop()
        finally:
            for s, h in old.items():
                signal.signal(s, h)
            self._tmp.cleanup()
        return 1 if self.failed else 0

    def _watch(self) -> bool:
        """Reap, report and restart; True when a node asks the suite to stop."""
        now = time.monotonic()
        for c in self.children:
            if c.finished:
                continue
            if c.restart_at is not None:
                if now >= c.restart_at:
                    c.restart_at = None
                    c.restarts += 1
                    c.start(self.env)
                continue
            rc = c.proc.poll()
            if rc is None:
                continue
            c._say(f"exited with code {rc}" if rc >= 0 else f"killed by signal {-rc}")
            if rc != 0:
                self.failed = True
            if c.spec.restart == "on-failure" and rc != 0 and c.restarts < c.spec.max_restarts:
                c._say(f"restarting in {c.spec.restart_delay:g} s "
                       f"({c.restarts + 1} of {c.spec.max_restarts})")
                c.restart_at = now + c.spec.restart_delay
                continue
            c.finished = True
            if c.spec.shutdown_on_exit:
                self._log(f"{c.spec.name} ended: stopping the suite")
                return True
        return False

    def stop(self) -> None:
        """SIGINT to each running node in list order, wait, SIGKILL after ``stop_timeout``."""
        running = [c for c in self.children if c.running()]
        if running:
            self._log(f"stopping {', '.join(c.spec.name for c in running)}")
        for c in running:
            if self.signals >= 2:
                break
            c.proc.send_signal(signal.SIGINT)
            end = time.monotonic() + self.config.stop_timeout
            while c.proc.poll() is None and time.monotonic() < end and self.signals < 2:
                time.sleep(0.05)
            if c.proc.poll() is None:
                c._say(f"did not stop within {self.config.stop_timeout:g} s: SIGKILL")
                c.proc.kill()
            rc = c.proc.wait()
            if rc not in (0, -signal.SIGINT, 130):
                self.failed = True
            c._say(f"stopped (code {rc})")
            c.finished = True
        for c in self.children:  # a second Ctrl-C: everything left at once
            if c.running():
                c._say("SIGKILL")
                c.proc.kill()
                c.proc.wait()
            c.finished = True


def run_launch(args) -> int:
    """``voxpose launch``: ``args.config`` (None: the shipped default)."""
    path = getattr(args, "config", None) or default_config()
    config = load_config(path)
    return Supervisor(config).run()


def main(argv=None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="voxpose-launch", description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=None)
    try:
        return run_launch(ap.parse_args(argv))
    except VoxposeError as e:
        print(f"voxpose launch: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
