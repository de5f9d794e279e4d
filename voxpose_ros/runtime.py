"""What every voxpose node's ``main()`` shares: environment, rclpy start-up, parameters, spin.

- :func:`prepare_environment` gives ``AMENT_PREFIX_PATH`` a default (``sys.prefix``, where the
  ROS 2 wheels install their typesupport) and selects the project's Fast DDS profile
  (``config/fastdds.xml``: a 16 MB shared-memory segment, loopback UDP) unless the user chose
  one with ``FASTDDS_DEFAULT_PROFILES_FILE``. It must run before ``rclpy.init``.
- :func:`parse_args` reads ROS-style arguments: ``--params-file F`` (before or after
  ``--ros-args``), ``-p name:=value`` and ``-r __node:=name``; the remaining ROS arguments go
  to ``rclpy.init``.
- :func:`load_params_file` reads a ROS 2 parameter YAML file (``node: {ros__parameters: ...}``,
  ``/**`` wildcards, namespaced keys, nested names flattened with dots).
- :func:`declare` declares a node's parameters up front, refusing an override of the wrong
  type with a message naming the parameter and the file it came from.
- :func:`run_node` puts it together: init with our own SIGINT/SIGTERM handling (rclpy's can
  crash a shutdown on SIGTERM), build the node, spin a single-threaded executor (or the
  ``EventsExecutor`` with ``VOXPOSE_EXECUTOR=events``; ``MultiThreadedExecutor`` is slow and
  lossy on two cores; the carver and the estimator prefer the ``EventsExecutor``: a third less
  CPU per message), drain, close the node, shut down.

A node asks to end with :func:`request_exit`; :func:`run_node` then returns its exit code. A
node may define ``close()``, called once before it is destroyed (the recorder finishes its bag
there) and ``drain_sec``, how long to keep taking already received messages after a signal.

A node module, in full::

    class Carver(Node):
        NODE_NAME = "carver"

        def __init__(self, **kwargs):                 # kwargs: parameter_overrides
            super().__init__(self.NODE_NAME, **kwargs)
            self.params = runtime.declare(self, {"min_views": 0, "slop_ms": 1.0})
            ...

    def main(args=None) -> int:
        return runtime.run_node(Carver, args)
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, List, Optional, Tuple

import yaml

from voxpose_core import names
from voxpose_core.errors import VoxposeError

PACKAGE = "voxpose"
PROFILE_ENV = "FASTDDS_DEFAULT_PROFILES_FILE"
EXECUTOR_ENV = "VOXPOSE_EXECUTOR"
_REPO_CONFIG = Path(__file__).resolve().parents[1] / "config"
_SOURCES: Dict[str, str] = {}  # parameter name -> where its override came from (run_node)


class ParameterError(ValueError):
    """A parameter file or value that cannot be used; the message names file and parameter."""


# ---------------------------------------------------------------------- environment
def config_path(name: str) -> Optional[Path]:
    """A shipped config file: the source tree's ``config/``, else the installed share dir."""
    candidates = [_REPO_CONFIG / name, Path(sys.prefix) / "share" / PACKAGE / "config" / name]
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix:
            candidates.append(Path(prefix) / "share" / PACKAGE / "config" / name)
    for c in candidates:
        if c.is_file():
            return c
    return None


def fastdds_profile() -> Optional[Path]:
    """The project's Fast DDS profile (``config/fastdds.xml``), or None when not installed."""
    return config_path("fastdds.xml")


def prepare_environment(env=None) -> dict:
    """Fill in ``AMENT_PREFIX_PATH`` and ``FASTDDS_DEFAULT_PROFILES_FILE`` when unset.

    Works on ``os.environ`` by default, or on a given dict (the environment of a child process);
    returns that mapping.
    """
    env = os.environ if env is None else env
    if not env.get("AMENT_PREFIX_PATH"):
        env["AMENT_PREFIX_PATH"] = sys.prefix
    if not env.get(PROFILE_ENV):
        profile = fastdds_profile()
        if profile is not None:
            env[PROFILE_ENV] = str(profile)
    return env


# ---------------------------------------------------------------------- arguments
@dataclass
class NodeArgs:
    """Arguments of a node process, split by :func:`parse_args`."""

    params_files: List[str] = field(default_factory=list)
    overrides: Dict[str, object] = field(default_factory=dict)  # -p name:=value
    node_name: Optional[str] = None  # -r __node:=name
    namespace: Optional[str] = None  # -r __ns:=/ns
    ros_args: List[str] = field(default_factory=list)  # for rclpy.init (remappings, logging)
    rest: List[str] = field(default_factory=list)  # non-ROS arguments


def _yaml_value(text: str):
    try:
        return yaml.safe_load(text) if text != "" else ""
    except yaml.YAMLError:
        return text


def parse_args(argv: List[str]) -> NodeArgs:
    """Split a node's command line (without the program name).

    ``--params-file F`` and ``-p name:=value`` are taken out (we apply them, so that a bad file
    is reported clearly instead of failing ``rclpy.init``); everything else between
    ``--ros-args`` and ``--`` is kept for rclpy.
    """
    out = NodeArgs()
    i, in_ros = 0, False
    while i < len(argv):
        a = argv[i]
        nxt = argv[i + 1] if i + 1 < len(argv) else None
        if a == "--ros-args":
            in_ros = True
        elif a == "--" and in_ros:
            in_ros = False
        elif a == "--params-file" or a.startswith("--params-file="):
            if "=" in a:
                out.params_files.append(a.split("=", 1)[1])
            else:
                if nxt is None:
                    raise ParameterError("--params-file needs a file name")
                out.params_files.append(nxt)
                i += 1
        elif in_ros and a in ("-p", "--param"):
            if nxt is None or ":=" not in nxt:
                raise ParameterError(f"{a} wants name:=value, got {nxt!r}")
            name, value = nxt.split(":=", 1)
            out.overrides[name] = _yaml_value(value)
            i += 1
        elif in_ros:
            if a in ("-r", "--remap") and nxt is not None:
                if nxt.startswith("__node:=") or nxt.startswith("__name:="):
                    out.node_name = nxt.split(":=", 1)[1]
                elif nxt.startswith("__ns:="):
                    out.namespace = nxt.split(":=", 1)[1]
                out.ros_args += [a, nxt]
                i += 1
            else:
                out.ros_args.append(a)
        else:
            out.rest.append(a)
        i += 1
    return out


# ---------------------------------------------------------------------- parameter files
def _flatten(d: dict, prefix: str = "") -> Dict[str, object]:
    out = {}
    for k, v in d.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, name + "."))
        else:
            out[name] = v
    return out


def _sections(doc: dict, path: str = ""):
    """(fully qualified key, ros__parameters dict) of every section of a parameter file."""
    for k, v in doc.items():
        if not isinstance(v, dict):
            continue
        key = f"{path}/{str(k).strip('/')}" if not str(k).startswith("/") else str(k)
        if "ros__parameters" in v:
            yield key, v["ros__parameters"]
        yield from _sections({kk: vv for kk, vv in v.items() if kk != "ros__parameters"}, key)


def _matches(key: str, node_name: str, namespace: str) -> bool:
    full = f"{namespace.rstrip('/')}/{node_name}"
    if key in ("/**", full):
        return True
    if key.endswith("/**"):  # /ns/** : every node below /ns
        return full.startswith(key[:-2])
    return key.startswith("/**/") and key[4:] == node_name


def load_params_file(path, node_name: str, namespace: str = "/") -> Tuple[dict, set]:
    """The parameters of one node in a ROS 2 parameter YAML file.

    Returns
    -------
    params : dict
        Parameter name -> value; a section naming the node wins over a ``/**`` wildcard.
    own : set
        Names that came from a section naming this node (unknown ones are worth a warning;
        wildcard sections are shared by every node).

    Raises
    ------
    ParameterError
        Missing or unreadable file, bad YAML, no mapping at the top, ``ros__parameters`` that is
        not a mapping.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise ParameterError(f"parameter file {p}: cannot read: {e.strerror or e}") from None
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" (line {mark.line + 1})" if mark is not None else ""
        raise ParameterError(f"parameter file {p}: not valid YAML{where}: "
                             f"{getattr(e, 'problem', None) or e}") from None
    if doc is None:
        return {}, set()
    if not isinstance(doc, dict):
        raise ParameterError(f"parameter file {p}: expected a mapping of node names, "
                             f"got {type(doc).__name__}")
    wild, own = {}, {}
    for key, params in _sections(doc):
        if not _matches(key, node_name, namespace):
            continue
        if not isinstance(params, dict):
            raise ParameterError(f"parameter file {p}: {key}: ros__parameters must be a "
                                 f"mapping, got {type(params).__name__}")
        (wild if "**" in key else own).update(_flatten(params))
    return {**wild, **own}, set(own)


# ---------------------------------------------------------------------- declaring
_KIND = {bool: "bool", int: "integer", float: "double", str: "string"}


def _kind(v) -> str:
    if isinstance(v, (list, tuple)):
        inner = {_kind(x) for x in v}
        return (inner.pop() + " array") if len(inner) == 1 else ("empty array" if not v else
                                                                  "mixed array")
    return _KIND.get(type(v), type(v).__name__)


def _coerce(name: str, default, value, source: str):
    """``value`` (from YAML or -p) as the type of ``default``, or ParameterError."""
    want = _kind(default)
    if isinstance(default, bool) or isinstance(value, bool):
        if isinstance(default, bool) and isinstance(value, bool):
            return value
    elif isinstance(default, float) and isinstance(value, (int, float)):
        return float(value)  # `rate: 1` for a double parameter
    elif isinstance(default, int) and isinstance(value, int):
        return value
    elif isinstance(default, str) and isinstance(value, str):
        return value
    elif isinstance(default, (list, tuple)) and isinstance(value, (list, tuple)):
        if not value:
            return list(default)[:0]
        elem = default[0] if default else value[0]
        try:
            return [_coerce(name, elem, v, source) for v in value]
        except ParameterError:
            pass
    article = "an" if want[0] in "aeiou" else "a"
    raise ParameterError(f"{source}: parameter '{name}' must be {article} {want}, got "
                         f"{_kind(value)} {value!r}")


def declare(node, defaults: Dict[str, object], descriptions: Optional[Dict[str, str]] = None
            ) -> Dict[str, object]:
    """Declare a node's parameters with their defaults; returns name -> value.

    Overrides (from :func:`run_node`'s files and ``-p``) are checked against the default's
    type first; an empty list default stands for a string array.

    Raises
    ------
    ParameterError
        Naming the parameter, the expected type and where the bad value came from.
    """
    from rcl_interfaces.msg import ParameterDescriptor
    from rclpy.exceptions import ParameterUninitializedException
    from rclpy.parameter import Parameter

    descriptions = descriptions or {}
    sources = _SOURCES  # set by run_node before it builds the node
    overrides = node._parameter_overrides  # rclpy keeps the overrides here, by name
    values = {}
    for name, default in defaults.items():
        if isinstance(default, (list, tuple)) and not default:
            ptype = Parameter.Type.STRING_ARRAY
            default = []
        else:
            ptype = None
        if name in overrides:
            given = overrides[name].value
            src = sources.get(name, "parameter override")
            proto = [""] if ptype is Parameter.Type.STRING_ARRAY else default
            value = _coerce(name, proto, given, src)
            typed = value if value != [] else (list(proto) or [""])  # [] alone is untyped
            overrides[name] = Parameter(name, Parameter.Type.from_parameter_value(typed), value)
        desc = ParameterDescriptor(description=descriptions.get(name, ""))
        if ptype is not None:
            node.declare_parameter(name, ptype, desc)
        else:
            node.declare_parameter(name, default, desc)
        try:
            v = node.get_parameter(name).value
        except ParameterUninitializedException:  # a typed empty array without override
            v = []
        values[name] = list(v) if isinstance(v, (list, tuple)) else v
    return values


# ---------------------------------------------------------------------- messages
def message_class(type_name: str):
    """``pkg/msg/Type`` -> the rclpy message class (the package's Python module)."""
    import importlib

    parts = type_name.split("/")
    if len(parts) != 3 or parts[1] != "msg":
        raise ValueError(f"message type {type_name!r} is not of the form pkg/msg/Type")
    try:
        return getattr(importlib.import_module(f"{parts[0]}.msg"), parts[2])
    except (ImportError, AttributeError):
        raise ValueError(f"message type {type_name} is not installed (no Python module "
                         f"{parts[0]}.msg.{parts[2]})") from None


def rig_from_message(node, msg, consequence: str):
    """The rig of a ``/rig`` message (std_msgs/String, the rig file's text), or None after
    logging the problem on ``node``, naming the topic, followed by ``consequence`` (what the
    node does instead)."""
    from voxpose_core.rig import rig_from_yaml_text

    from .qos import RIG_TOPIC

    try:
        return rig_from_yaml_text(msg.data, source=RIG_TOPIC)
    except VoxposeError as e:
        node.get_logger().error(f"{RIG_TOPIC}: {e}; {consequence}")
        return None


# ---------------------------------------------------------------------- running
def request_exit(node, code: int = 0) -> None:
    """Ask :func:`run_node` to stop spinning and return ``code`` (thread-safe)."""
    node._voxpose_exit = int(code)


def executor_kind(preferred: Optional[str] = None) -> str:
    """The executor :func:`run_node` uses: ``$VOXPOSE_EXECUTOR`` (the user's choice), else the
    node's ``preferred`` one, else single.

    Nodes may need to know: rclpy 9.1's EventsExecutor fails ("null argument to internal
    routine") on subscription callbacks that take a MessageInfo.
    """
    return (os.environ.get(EXECUTOR_ENV) or preferred or "single").lower()


def make_executor(kind: Optional[str] = None, context=None):
    """``single`` (default) or ``events`` (rclpy.experimental.EventsExecutor); ``None``: as
    :func:`executor_kind`."""
    kind = (kind or executor_kind()).lower()
    if kind == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor(context=context)
    if kind == "single":
        from rclpy.executors import SingleThreadedExecutor

        return SingleThreadedExecutor(context=context)
    raise ParameterError(f"{EXECUTOR_ENV}={kind!r}: expected 'single' or 'events'")


class _Signals:
    """SIGINT/SIGTERM set a flag (the spin loop polls it); a second one skips the drain."""

    def __init__(self):
        self.count = 0
        self.event = threading.Event()
        self._old = {}

    def install(self):
        for s in (signal.SIGINT, signal.SIGTERM):
            self._old[s] = signal.signal(s, self._handle)

    def _handle(self, signum, frame):
        self.count += 1
        self.event.set()

    def restore(self):
        for s, h in self._old.items():
            signal.signal(s, h)


def _collect_overrides(name: str, namespace: str, nargs: NodeArgs):
    """Parameter values and their sources from the files, then -p (later wins)."""
    values, sources, own = {}, {}, set()
    for f in nargs.params_files:
        params, mine = load_params_file(f, name, namespace)
        for k, v in params.items():
            values[k], sources[k] = v, f"parameter file {f}"
        own |= {k for k in mine}
    for k, v in nargs.overrides.items():
        values[k], sources[k] = v, "-p on the command line"
        own.add(k)
    return values, sources, own


def run_node(node_factory: Callable, args: Optional[List[str]] = None, name: Optional[str] = None,
             executor: Optional[str] = None) -> int:
    """Run one node until a signal or :func:`request_exit`; returns the exit code.

    Parameters
    ----------
    node_factory : callable
        ``node_factory(parameter_overrides=[rclpy.parameter.Parameter, ...])`` -> Node; a Node
        subclass whose ``__init__`` takes ``**kwargs`` and passes them to ``Node.__init__``.
    args : list of str, optional
        The command line without the program name (default ``sys.argv[1:]``).
    name : str, optional
        The node's default name, for matching parameter file sections (default:
        ``node_factory.NODE_NAME``); ``-r __node:=other`` renames.
    executor : {"single", "events"}, optional
        The node's preferred executor; ``$VOXPOSE_EXECUTOR`` overrides it. Default ``single``.

    Returns
    -------
    int
        0 after a signal or a clean end, 2 for a refused parameter or a node that could not
        start, or the code given to :func:`request_exit`.
    """
    prepare_environment()
    import rclpy
    from rclpy.logging import get_logger
    from rclpy.parameter import Parameter
    from rclpy.signals import SignalHandlerOptions

    argv = sys.argv[1:] if args is None else list(args)
    default_name = name or getattr(node_factory, "NODE_NAME", None) or "voxpose_node"
    log = get_logger(default_name)
    try:
        nargs = parse_args(argv)
        node_name = nargs.node_name or default_name
        log = get_logger(node_name)
        values, sources, own = _collect_overrides(node_name, nargs.namespace or "/", nargs)
    except ParameterError as e:
        log.error(str(e))
        return 2
    overrides = []
    for k, v in values.items():
        try:
            overrides.append(Parameter(k, value=v))
        except Exception:
            log.error(f"{sources[k]}: parameter '{k}': unsupported value {v!r} "
                      f"({_kind(v)}; use a bool, integer, double, string or a list of one)")
            return 2

    kind = executor_kind(executor)
    if kind not in ("single", "events"):
        log.error(f"{EXECUTOR_ENV}={kind!r}: expected 'single' or 'events'")
        return 2
    os.environ[EXECUTOR_ENV] = kind  # nodes that care (the recorder) see the same choice
    _SOURCES.clear()
    _SOURCES.update(sources)
    signals = _Signals()
    signals.install()
    try:
        rclpy.init(args=["--ros-args", *nargs.ros_args] if nargs.ros_args else None,
                   signal_handler_options=SignalHandlerOptions.NO)
    except Exception as e:  # e.g. a malformed --ros-args argument
        log.error(f"cannot initialize ROS with arguments {nargs.ros_args}: {e}")
        signals.restore()
        return 2
    node, code = None, 0
    try:
        try:
            node = node_factory(parameter_overrides=overrides)
        except TypeError as e:
            if "parameter_overrides" not in str(e):
                raise
            node = node_factory()
    except (ParameterError, VoxposeError) as e:
        log.error(str(e))
        code = 2
    except Exception as e:  # a node that cannot start says why in one line
        from rclpy.exceptions import ParameterException

        if isinstance(e, ParameterException):
            log.error(f"parameter refused: {e}")
        else:
            log.error(f"cannot start: {type(e).__name__}: {e}")
        code = 2
    if node is None:
        signals.restore()
        rclpy.try_shutdown()
        return code

    declared = set(node._parameters) if hasattr(node, "_parameters") else set()
    for k in sorted(own - declared):
        node.get_logger().warning(f"{sources[k]}: '{k}' is not a parameter of node "
                                  f"{node.get_name()}; ignored")
    ex = make_executor(kind)
    ex.add_node(node)
    try:
        while getattr(node, "_voxpose_exit", None) is None and not signals.event.is_set():
            ex.spin_once(timeout_sec=0.1)
        code = getattr(node, "_voxpose_exit", None) or 0
        drain = float(getattr(node, "drain_sec", 0.0) or 0.0)
        end = time.monotonic() + drain
        while signals.count < 2 and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.02)  # messages already received before the signal
    except Exception as e:
        node.get_logger().error(f"stopped by an error: {type(e).__name__}: {e}")
        code = 1
    finally:
        close = getattr(node, "close", None)
        if callable(close):
            try:
                close()
            except Exception as e:
                node.get_logger().error(f"close failed: {type(e).__name__}: {e}")
                code = code or 1
        try:
            ex.remove_node(node)
            ex.shutdown(timeout_sec=1.0)
        except Exception:
            pass
        node.destroy_node()
        rclpy.try_shutdown()
        signals.restore()
    return code


def matched(ends) -> dict:
    """``{resolved topic: matched count}`` of publishers (subscriptions matched) and
    subscriptions (publishers matched), for a node's status: what it really reaches, which a
    tool's own view of the graph does not tell (each participant discovers the others on its
    own, seconds apart at times)."""
    out = {}
    for e in ends:
        if e is None:
            continue
        n = e.get_subscription_count() if hasattr(e, "get_subscription_count") \
            else e.get_publisher_count()
        out[e.topic_name] = int(n)
    return out


def pipeline_linked(status: dict, voxels_readers: int = 2, joint_state_readers: int = 2) -> bool:
    """From the nodes' latest status dicts (``{node name: status}``): the carver's and the
    estimator's own ends have matched: the carver's /voxels writer at least ``voxels_readers``
    readers, the estimator's reader the carver, its /joint_states writer at least
    ``joint_state_readers`` readers. What a tool waits for before it sends frames (a carver
    that waits for the rig on /rig is not ``ready`` yet, but linked)."""
    carver, est = status.get("carver", {}), status.get("estimator", {})
    return bool(carver.get("subscribers", {}).get(names.VOXELS_TOPIC, 0) >= voxels_readers
                and est.get("publishers", {}).get(names.VOXELS_TOPIC, 0) >= 1
                and est.get("subscribers", {}).get(names.JOINT_STATES_TOPIC, 0)
                >= joint_state_readers)


class ThreadedNode:
    """An rclpy node in its own context, spun by a single-threaded executor in a daemon thread.

    For processes that are not nodes themselves but need to watch the graph (``voxpose demo``,
    tests, benchmarks). ``close()`` stops the thread and shuts the context down.
    """

    def __init__(self, name: str):
        prepare_environment()
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx)
        self.node = rclpy.create_node(name, context=self.ctx)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self):
        while not self._stop.is_set():
            self.ex.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.node.destroy_node()
        self.ctx.try_shutdown()
