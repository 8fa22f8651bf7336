"""Launch-free harness: compose shoulder_ros nodes in one process or as separate processes.

``one_process``: every node is constructed in ONE :class:`rclpy.context.Context`
(``rclpy.init(context=Context(), domain_id=N)``) and spun by ONE executor (the nodes' own,
:func:`~shoulder_ros.nodes.shutdown.make_executor`) with the loops driven by a
:class:`~shoulder_ros.nodes.loop.LoopDriver` (its round robin of ticks and callbacks); the
parameters files are passed as the context's global ``--params-file`` arguments (YAML keys are node
names or ``/**``), per-node overrides as ``parameter_overrides``.

``multi_process``: each node runs as ``python -m shoulder_ros.nodes.<name> --ros-args -p k:=v
--params-file F`` with the inherited environment plus ``ROS_DOMAIN_ID`` and
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (the project root is prepended to ``PYTHONPATH``). Output
goes to one log file per node. ``stop()`` sends SIGINT, then SIGTERM, then SIGKILL, each with a
timeout, and reaps every process. A local context/executor on the same domain is still available
(:meth:`Stack.add_node`) so a test or tool can talk to the processes.

Example::

    with Stack([NodeSpec("recorder", {"output": "bags/run"})], domain_id=42) as stack:
        stack.spin_for(5.0)
"""
from __future__ import annotations

import importlib
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

__all__ = ["NODE_REGISTRY", "NodeSpec", "Stack", "StackError", "default_domain_id", "format_ros_arg"]

#: executable name -> (module, class). Every class takes ``context=`` and ``parameter_overrides=``.
NODE_REGISTRY: dict[str, tuple[str, str]] = {
    "plant_sim": ("shoulder_ros.nodes.plant_sim", "PlantSim"),
    "motor_driver": ("shoulder_ros.nodes.motor_driver", "MotorDriver"),
    "kinematics": ("shoulder_ros.nodes.kinematics", "Kinematics"),
    "joint_controller": ("shoulder_ros.nodes.joint_controller", "JointController"),
    "teleop_keyboard": ("shoulder_ros.nodes.teleop_keyboard", "TeleopKeyboard"),
    "recorder": ("shoulder_ros.nodes.recorder", "Recorder"),
}

MODES = ("one_process", "multi_process")
PROJECT_ROOT = Path(__file__).resolve().parents[2]


class StackError(RuntimeError):
    """A node failed to start or a process died."""


@dataclass
class NodeSpec:
    """One node of a stack: registry name (or ``module:Class``) and its parameter values."""

    name: str
    parameters: dict[str, Any] = field(default_factory=dict)

    def target(self) -> tuple[str, str]:
        if ":" in self.name:
            mod, cls = self.name.split(":", 1)
            return mod, cls
        if self.name not in NODE_REGISTRY:
            raise StackError(f"unknown node {self.name!r}; known: {sorted(NODE_REGISTRY)}")
        return NODE_REGISTRY[self.name]

    @property
    def label(self) -> str:
        return self.name.split(":")[-1] if ":" in self.name else self.name


def default_domain_id(pid: int | None = None) -> int:
    """A domain id derived from the PID (140-229), away from the test ranges below 140."""
    return 140 + (os.getpid() if pid is None else pid) % 90


def format_ros_arg(value: Any) -> str:
    """A value as written after ``-p name:=`` (YAML): floats keep a '.', strings are quoted."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        r = repr(value)
        return r if any(c in r for c in ".eEn") else r + ".0"
    if isinstance(value, str):
        return "'" + value.replace("'", "''") + "'"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(format_ros_arg(v) for v in value) + "]"
    raise TypeError(f"cannot pass {type(value).__name__} {value!r} as a ROS parameter")


def _check_domain(domain_id: int) -> int:
    if not 0 <= int(domain_id) <= 232:
        raise ValueError(f"ROS_DOMAIN_ID must be in 0..232, not {domain_id}")
    return int(domain_id)


class Stack:
    """A set of nodes run together (see module docstring).

    Args:
        nodes: node specs (or bare registry names).
        mode: ``one_process`` or ``multi_process``.
        domain_id: ROS domain; default :func:`default_domain_id`.
        params_files: ``--params-file`` YAML files given to every node.
        parameter_overrides: node label -> {parameter: value}, merged over ``NodeSpec.parameters``.
        log_dir: where multi-process output goes (default: a temporary directory).
        loop_thread: one_process: tick the nodes' loops in a thread of their own (True), in the
            spinning thread (False), or (None, default) as :meth:`LoopDriver.auto_threaded` decides
            (the spinning thread: the driver's round robin serves loops, callbacks and timers in turn).
        local_delivery: one_process: the loop topics between the stack's nodes are delivered in
            process while nobody else subscribes to them (:mod:`~shoulder_ros.nodes.local_delivery`,
            default True); False: every message through DDS.
    """

    def __init__(self, nodes: Sequence[NodeSpec | str], mode: str = "one_process", domain_id: int | None = None,
                 params_files: Sequence[str | Path] = (), parameter_overrides: Mapping[str, Mapping[str, Any]] | None = None,
                 log_dir: str | Path | None = None, loop_thread: bool | None = None, local_delivery: bool = True):
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, not {mode!r}")
        self.specs = [NodeSpec(n) if isinstance(n, str) else n for n in nodes]
        labels = [s.label for s in self.specs]
        if len(set(labels)) != len(labels):
            raise ValueError(f"duplicate nodes in {labels}")
        overrides = {k: dict(v) for k, v in (parameter_overrides or {}).items()}
        unknown = set(overrides) - set(labels)
        if unknown:
            raise ValueError(f"parameter overrides for nodes not in the stack: {sorted(unknown)}")
        self.params = {s.label: {**s.parameters, **overrides.get(s.label, {})} for s in self.specs}
        for s in self.specs:
            s.target()  # validate names early
        self.mode = mode
        self.domain_id = _check_domain(default_domain_id() if domain_id is None else domain_id)
        self.params_files = [Path(p).resolve() for p in params_files]
        for p in self.params_files:
            if not p.exists():
                raise FileNotFoundError(f"params file {p} does not exist")
        self._log_dir_arg = log_dir
        self.loop_thread = loop_thread
        self.local_delivery = bool(local_delivery)
        self.log_dir: Path | None = None
        self.context = None
        self.executor = None
        self._driver = None  # LoopDriver of the in-process nodes' loops (one_process)
        self.nodes: dict[str, Any] = {}  # label -> Node (one_process)
        self.processes: dict[str, subprocess.Popen] = {}  # label -> process (multi_process)
        self.returncodes: dict[str, int] = {}
        self._local_nodes: list[Any] = []
        self._logs: dict[str, Any] = {}
        self._started = False
        self._stopped = False
        self.started_at = 0.0

    # ------------------------------------------------------------------------------------------
    def _init_context(self) -> None:
        import rclpy
        from rclpy.context import Context
        os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        args = ["--ros-args"] + [a for p in self.params_files for a in ("--params-file", str(p))] \
            if self.params_files and self.mode == "one_process" else None
        self.context = Context()
        rclpy.init(args=args, context=self.context, domain_id=self.domain_id)
        if self.mode == "one_process" and self.local_delivery:
            from .local_delivery import LocalDelivery

            LocalDelivery.attach(self.context)  # before the nodes: they pick it up when created
        # the executor the node processes use (EventsExecutor): with SingleThreadedExecutor and the
        # loops on rcl timers, six nodes in one process ran their 1 kHz loops at 250-500 Hz
        from .shutdown import make_executor

        self.executor = make_executor([], context=self.context)

    def start(self) -> "Stack":
        """Construct (one_process) or spawn (multi_process) every node."""
        if self._started:
            raise StackError("stack already started")
        self._started = True
        self.started_at = time.monotonic()
        try:
            self._init_context()
            if self.mode == "one_process":
                self._start_in_process()
            else:
                self._start_processes()
        except BaseException:
            self.stop()
            raise
        return self

    def _start_in_process(self) -> None:
        from rclpy.parameter import Parameter

        for spec in self.specs:
            mod, cls_name = spec.target()
            cls = getattr(importlib.import_module(mod), cls_name)
            overrides = [Parameter(k, value=list(v) if isinstance(v, tuple) else v)
                         for k, v in self.params[spec.label].items()]
            node = cls(context=self.context, parameter_overrides=overrides)
            self.nodes[spec.label] = node
            self.executor.add_node(node)
        # the nodes' deadline loops ticked from the spinning thread, as in a node process
        from .loop import LoopDriver, rate_loops

        # the loops and the executor's callbacks and timers served in turn, so neither starves the
        # other (nodes/loop.py, LoopDriver's round robin); loop_thread=True: a loop thread instead
        loops = rate_loops(self.nodes.values())
        self._driver = LoopDriver(self.executor, loops, threaded=self.loop_thread)

    def command(self, spec: NodeSpec) -> list[str]:
        """The command line that runs ``spec`` as a process."""
        mod, _cls = spec.target()
        cmd = [sys.executable, "-m", mod, "--ros-args"]
        for k, v in self.params[spec.label].items():
            cmd += ["-p", f"{k}:={format_ros_arg(v)}"]
        for p in self.params_files:
            cmd += ["--params-file", str(p)]
        return cmd

    def environment(self) -> dict[str, str]:
        """The inherited environment plus domain, localhost discovery and the project on PYTHONPATH."""
        env = dict(os.environ)  # never strip LD_LIBRARY_PATH (ROS_WHEELS.md)
        env["ROS_DOMAIN_ID"] = str(self.domain_id)
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        env["PYTHONPATH"] = os.pathsep.join([str(PROJECT_ROOT)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
        env["PYTHONUNBUFFERED"] = "1"
        return env

    def _start_processes(self) -> None:
        self.log_dir = Path(self._log_dir_arg) if self._log_dir_arg else Path(tempfile.mkdtemp(prefix="shoulder_stack_"))
        self.log_dir.mkdir(parents=True, exist_ok=True)
        env = self.environment()
        from rclpy.node import Node

        self.add_node(Node("shoulder_stack_probe", context=self.context))  # sees the graph
        for spec in self.specs:
            log = open(self.log_dir / f"{spec.label}.log", "wb")
            self._logs[spec.label] = log
            self.processes[spec.label] = subprocess.Popen(
                self.command(spec), env=env, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                start_new_session=True)  # our own SIGINT handling decides when children stop

    # ------------------------------------------------------------------------------------------
    def add_node(self, node) -> None:
        """Spin an extra node (created with ``context=stack.context``) in the stack's executor."""
        if self.executor is None:
            raise StackError("stack not started")
        self._local_nodes.append(node)
        self.executor.add_node(node)

    def log_tail(self, label: str, chars: int = 2000) -> str:
        """The end of a process's output (multi_process)."""
        if self.log_dir is None:
            return ""
        path = self.log_dir / f"{label}.log"
        return path.read_text(errors="replace")[-chars:] if path.exists() else ""

    def check_processes(self) -> None:
        """Raise :class:`StackError` if a node process has exited (with its output)."""
        for label, proc in self.processes.items():
            rc = proc.poll()
            if rc is not None:
                raise StackError(f"node {label} exited with {rc}:\n{self.log_tail(label)}")

    def spin_once(self, timeout_sec: float = 0.01) -> None:
        if self.executor is None:
            raise StackError("stack not started")
        if self._driver is not None:
            self._driver.spin_once(timeout_sec=timeout_sec)
        else:
            self.executor.spin_once(timeout_sec=timeout_sec)

    def spin_for(self, seconds: float) -> None:
        """Spin the local executor for ``seconds`` (processes: also check they are alive)."""
        self.spin_until(lambda: False, seconds)

    def spin_until(self, predicate: Callable[[], bool], timeout: float) -> bool:
        """Spin until ``predicate()`` is true (returns True) or ``timeout`` s pass (returns False)."""
        deadline = time.monotonic() + timeout
        while True:
            if predicate():
                return True
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            self.spin_once(timeout_sec=min(remaining, 0.02))
            if self.processes:
                self.check_processes()

    # ------------------------------------------------------------------------------------------
    def stop(self, sigint_timeout: float = 10.0, sigterm_timeout: float = 5.0) -> dict[str, int]:
        """Stop everything cleanly (idempotent); returns process return codes (multi_process)."""
        if self._stopped:
            return dict(self.returncodes)
        self._stopped = True
        import rclpy

        errors: list[str] = []
        for sig, timeout in ((signal.SIGINT, sigint_timeout), (signal.SIGTERM, sigterm_timeout),
                             (signal.SIGKILL, 5.0)):
            live = {k: p for k, p in self.processes.items() if p.poll() is None}
            if not live:
                break
            for p in live.values():
                try:
                    p.send_signal(sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + timeout
            for label, p in live.items():
                try:
                    p.wait(timeout=max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    if sig == signal.SIGKILL:
                        errors.append(f"{label} survived SIGKILL")
            if sig != signal.SIGINT:
                for label, p in live.items():
                    if p.returncode is not None:
                        print(f"shoulder-stack: {label} needed {sig.name}", file=sys.stderr)
        for label, p in self.processes.items():
            if p.returncode is None:
                p.wait()
            self.returncodes[label] = p.returncode
        for log in self._logs.values():
            log.close()
        if self._driver is not None:
            self._driver.close()
            self._driver = None
        if self.executor is not None:
            self.executor.shutdown(timeout_sec=1.0)
        # the loop nodes' last diagnostics (the device gaps since their last period: a busy
        # executor ran the periodic timer late), delivered before the recorder closes; then the
        # local nodes and the stack's in reverse order: consumers (the recorder, last in a stack)
        # are destroyed, and take what is still queued for them, before their publishers go
        if any([n.publish_final_diagnostics() for n in self.nodes.values()
                if hasattr(n, "publish_final_diagnostics")]):  # a list: every node publishes
            time.sleep(0.2)  # in-process delivery to the recorder's queue (DDS threads; ms)
        for node in self._local_nodes[::-1] + list(self.nodes.values())[::-1]:
            try:
                node.destroy_node()
            except Exception as exc:  # noqa: BLE001 - destroy the others, report at the end
                errors.append(f"destroy {node.get_name()}: {exc!r}")
        if self.context is not None:
            rclpy.try_shutdown(context=self.context)
        if errors:
            raise StackError("; ".join(errors))
        return dict(self.returncodes)

    def __enter__(self) -> "Stack":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # ------------------------------------------------------------------------------------------
    def summary(self) -> dict[str, Any]:
        """Mode, domain, run time, node status and the ROS graph (topics with publisher and
        subscriber counts) as seen from the stack's context."""
        out: dict[str, Any] = {"mode": self.mode, "domain_id": self.domain_id,
                               "run_time_s": round(time.monotonic() - self.started_at, 3) if self.started_at else 0.0}
        if self.mode == "one_process":
            out["nodes"] = {k: {"node": n.get_fully_qualified_name()} for k, n in self.nodes.items()}
        else:
            out["nodes"] = {k: {"pid": p.pid, "returncode": p.poll(), "log": str(self.log_dir / f"{k}.log")}
                            for k, p in self.processes.items()}
        probe = next(iter(self.nodes.values()), None) or next(iter(self._local_nodes), None)
        if probe is None and self.context is not None and self.context.ok():
            from rclpy.node import Node

            probe = Node("shoulder_stack_probe", context=self.context)
            self.add_node(probe)
            self.spin_for(0.5)  # discovery
        if probe is not None and self.context is not None and self.context.ok():
            out["topics"] = {name: {"types": types, "publishers": probe.count_publishers(name),
                                    "subscribers": probe.count_subscribers(name)}
                             for name, types in probe.get_topic_names_and_types()}
        return out
