"""``shoulder-stack``: run shoulder_ros nodes together without ros2 launch.

    shoulder-stack [--multi-process] [--domain N | --isolated] [--duration S] [--health-period S]
                   [--params-file F] [-p node.param:=value ...] [--graph-json] node [node ...]

The domain is ``ROS_DOMAIN_ID`` from the environment (0, the ROS default, when unset), so other
tools in the same shell (``ros2 topic echo``, RViz) see the nodes; ``--domain N`` sets it,
``--isolated`` takes a domain of its own derived from the PID (140-229).

Runs until Ctrl-C (SIGINT/SIGTERM) or ``--duration`` seconds after every node is up (constructed
and spinning: it answers its parameter service), then stops every node cleanly. While running it prints a health summary every ``--health-period`` seconds (default
5; 0 = only at exit), and once more at exit, one line per node from the nodes' own ``diagnostics``
(achieved loop rate over the node's statistics window, and since the stack was up: ticks, missed
deadlines, dropped plant steps, stale-state ticks, watchdog trips; the watchdog state, recorded
message counts, the status level and message),
then each process's exit code. ``--graph-json`` adds the ROS graph (topics with publisher and
subscriber counts) as JSON. Exit code 0 only if every node process exited with 0.

Values after ``:=`` are YAML (``3.0`` is a double, ``3`` an int, ``true`` a bool, ``[a, b]`` a list).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import time
from dataclasses import dataclass, field
from typing import Any, Mapping

from shoulder_ros.model.yamlio import safe_load
from shoulder_ros.nodes.harness import NODE_REGISTRY, NodeSpec, Stack, StackError, default_domain_id

__all__ = ["main", "parse_overrides", "resolve_domain", "NodeHealth", "HealthMonitor", "health_line",
           "health_report"]

#: diagnostics levels (diagnostic_msgs/DiagnosticStatus) by value
LEVELS = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}


def parse_overrides(items: list[str], nodes: list[str]) -> dict[str, dict[str, Any]]:
    """``["node.param:=value", ...]`` -> {node: {param: value}} (value parsed as YAML)."""
    out: dict[str, dict[str, Any]] = {}
    for item in items:
        if ":=" not in item or "." not in item.split(":=", 1)[0]:
            raise ValueError(f"-p {item!r}: expected node.param:=value")
        key, raw = item.split(":=", 1)
        node, param = key.split(".", 1)
        if node not in nodes:
            raise ValueError(f"-p {item!r}: node {node!r} is not in the stack {nodes}")
        value = safe_load(raw) if raw.strip() else ""
        if value is None:
            value = raw
        out.setdefault(node, {})[param] = value
    return out


def resolve_domain(domain: int | None, isolated: bool, environ: Mapping[str, str]) -> tuple[int, str]:
    """(domain id, where it came from): ``--domain`` first, then ``--isolated`` (from the PID), then
    ``ROS_DOMAIN_ID`` of ``environ``, else 0 (the ROS default). A malformed ``ROS_DOMAIN_ID`` raises
    ValueError (rcl would refuse it too)."""
    if domain is not None and isolated:
        raise ValueError("--domain and --isolated exclude each other")
    if domain is not None:
        return int(domain), "--domain"
    if isolated:
        return default_domain_id(), "--isolated (from the PID)"
    raw = environ.get("ROS_DOMAIN_ID", "").strip()
    if raw:
        try:
            return int(raw), "ROS_DOMAIN_ID"
        except ValueError:
            raise ValueError(f"ROS_DOMAIN_ID={raw!r} is not an integer") from None
    return 0, "default (ROS_DOMAIN_ID unset)"


# ----------------------------------------------------------------------------------------------
@dataclass
class NodeHealth:
    """The newest diagnostics of one node: level (0-3), message, values (strings as published),
    receive time (monotonic s) and how many diagnostics arrays carried it."""

    level: int = -1
    message: str = ""
    values: dict[str, str] = field(default_factory=dict)
    received_s: float = math.nan
    reports: int = 0


def _num(values: Mapping[str, str], key: str) -> float | None:
    try:
        return float(values[key])
    except (KeyError, ValueError):
        return None


def _int(values: Mapping[str, str], key: str) -> str | None:
    v = _num(values, key)
    return None if v is None else str(int(v))


#: recorder values that are not per-topic counts
_RECORDER_META = {"output"}


#: cumulative counters of the nodes' diagnostics, shown as the increase since the stack was up
COUNTERS = (("loop_ticks", "ticks"), ("loop_missed_deadlines", "missed"), ("dropped_steps", "dropped steps"),
            ("stale_state_ticks", "stale-state ticks"))


def health_line(label: str, health: NodeHealth | None, now_s: float | None = None,
                baseline: Mapping[str, str] | None = None) -> str:
    """One line of the health summary for ``label``, from the fields its diagnostics carry.

    Counters (:data:`COUNTERS`, watchdog trips) are the increase over ``baseline`` (the node's
    values when the stack was up) when given, else the node's totals since it started ("total")."""
    if health is None or health.reports == 0:
        return f"  {label:<17} no diagnostics received"
    v = health.values
    parts = [f"{LEVELS.get(health.level, str(health.level)):<5}"]
    rate = _num(v, "window_rate_hz")
    if rate is not None:
        win = _num(v, "window_s")
        parts.append(f"rate {rate:7.1f} Hz" + (f" over {win:.0f} s" if win is not None else ""))
        target = _num(v, "rate_hz")
        if target:
            parts.append(f"({100.0 * rate / target:.1f} %)")

    def count(key: str) -> str | None:
        now = _num(v, key)
        if now is None:
            return None
        base = _num(baseline, key) if baseline is not None else None
        return f"{int(now - base)}" if base is not None else f"{int(now)} total"

    for key, name in COUNTERS:
        c = count(key)
        if c is not None:
            parts.append(f"{name} {c}")
    p99 = _num(v, "window_period_p99_ms")
    if p99 is not None:
        parts.append(f"period p99 {p99:.2f} ms")
    if "watchdog_expired" in v:
        wd = "EXPIRED" if v["watchdog_expired"].lower() == "true" else "ok"
        parts.append(f"watchdog {wd} (trips {count('watchdog_trips') or '?'})")
    if health.message and health.message != "ok":
        parts.append(f"| {health.message}")
    counts = {k: x for k, x in v.items() if k not in _RECORDER_META and x.isdigit()} if "output" in v else {}
    if counts:
        parts.append("recorded " + ", ".join(f"{k} {n}" for k, n in counts.items()))
    if now_s is not None and math.isfinite(health.received_s):
        parts.append(f"[{now_s - health.received_s:.1f} s ago]")
    return f"  {label:<17} " + "  ".join(parts)


def health_report(labels: list[str], latest: Mapping[str, NodeHealth], now_s: float | None = None,
                  baselines: Mapping[str, Mapping[str, str]] | None = None) -> list[str]:
    """The health summary: one :func:`health_line` per node, in stack order."""
    baselines = baselines or {}
    return [health_line(lb, latest.get(lb), now_s, baselines.get(lb)) for lb in labels]


class HealthMonitor:
    """Listens to ``diagnostics`` with its own node in the stack's context and keeps the newest
    status of each stack node (matched by the node name before ': ' in the status name).

    A node is *up* when it answers its ``list_parameters`` service (rclpy serves it only while the
    node's executor spins, i.e. after the constructor finished) or has published diagnostics."""

    def __init__(self, stack: Stack, labels: list[str]) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.node import Node
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

        self.labels = labels
        self.latest: dict[str, NodeHealth] = {}
        self.up: set[str] = set()
        self.baselines: dict[str, dict[str, str]] = {}
        self.node = Node("shoulder_stack_health", context=stack.context)
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.RELIABLE)
        self.node.create_subscription(DiagnosticArray, "diagnostics", self._on_diagnostics, qos)
        self._clients: dict[str, Any] = {}
        self._futures: dict[str, Any] = {}
        stack.add_node(self.node)

    def _on_diagnostics(self, msg) -> None:
        now = time.monotonic()
        for st in msg.status:
            name = st.name.split(":", 1)[0].strip().lstrip("/").split("/")[-1]
            if name not in self.labels:
                continue
            h = self.latest.setdefault(name, NodeHealth())
            level = st.level[0] if isinstance(st.level, (bytes, bytearray)) else int(st.level)
            h.level, h.message = int(level), st.message
            h.values = {kv.key: kv.value for kv in st.values}
            h.received_s = now
            h.reports += 1
            self.up.add(name)

    def not_up(self) -> list[str]:
        """Nodes not up yet (see the class docstring); sends the service requests (call while spinning)."""
        from rcl_interfaces.srv import ListParameters

        for lb in self.labels:
            if lb in self.up:
                continue
            fut = self._futures.get(lb)
            if fut is not None and fut.done():
                if fut.exception() is None:
                    self.up.add(lb)
                    continue
                fut = None
            if fut is None:
                cli = self._clients.get(lb)
                if cli is None:
                    cli = self._clients[lb] = self.node.create_client(ListParameters, f"/{lb}/list_parameters")
                if cli.service_is_ready():
                    self._futures[lb] = cli.call_async(ListParameters.Request(depth=1))
        return [lb for lb in self.labels if lb not in self.up]

    def mark_baseline(self) -> None:
        """Counters are reported from here on as increases over the values received so far (a
        node without diagnostics yet starts from zero, i.e. its totals)."""
        self.baselines = {lb: dict(h.values) for lb, h in self.latest.items()}
        for lb in self.labels:
            self.baselines.setdefault(lb, {k: "0" for k, _ in COUNTERS} | {"watchdog_trips": "0"})

    def report(self) -> list[str]:
        return health_report(self.labels, self.latest, time.monotonic(), self.baselines)


# ----------------------------------------------------------------------------------------------
def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="shoulder-stack", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="nodes: " + ", ".join(sorted(NODE_REGISTRY)))
    ap.add_argument("--multi-process", action="store_true", help="one OS process per node")
    ap.add_argument("--domain", type=int, default=None, help="ROS domain id (default: ROS_DOMAIN_ID, else 0)")
    ap.add_argument("--isolated", action="store_true", help="a domain of its own, derived from the PID")
    ap.add_argument("--duration", type=float, default=None,
                    help="stop S seconds after every node is up (default: until Ctrl-C)")
    ap.add_argument("--startup-timeout", type=float, default=60.0,
                    help="longest wait for every node to be up (s, default 60)")
    ap.add_argument("--health-period", type=float, default=5.0, help="health summary every S s (0: at exit only)")
    ap.add_argument("--graph-json", action="store_true", help="print the ROS graph as JSON at exit")
    ap.add_argument("--dds-only", action="store_true",
                    help="one process: every message through DDS (default: the loop topics between the stack's "
                         "nodes are delivered in process while nobody else subscribes; nodes/local_delivery.py)")
    ap.add_argument("--params-file", action="append", default=[], help="ROS parameters YAML (repeatable)")
    ap.add_argument("-p", dest="params", action="append", default=[], metavar="NODE.PARAM:=VALUE")
    ap.add_argument("nodes", nargs="+", help="node names (or module:Class)")
    return ap


def _say(text: str) -> None:
    print(f"shoulder-stack: {text}", file=sys.stderr, flush=True)


def _print_health(title: str, lines: list[str]) -> None:
    print(f"shoulder-stack: health {title}:", file=sys.stderr)
    print("\n".join(lines), file=sys.stderr, flush=True)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(sys.argv[1:] if argv is None else argv)
    labels = [NodeSpec(n).label for n in args.nodes]
    try:
        domain, source = resolve_domain(args.domain, args.isolated, os.environ)
        overrides = parse_overrides(args.params, labels)
        stack = Stack([NodeSpec(n) for n in args.nodes], mode="multi_process" if args.multi_process else "one_process",
                      domain_id=domain, params_files=args.params_file, parameter_overrides=overrides,
                      local_delivery=not args.dds_only)
    except (ValueError, StackError, FileNotFoundError) as exc:
        _say(str(exc))
        return 2

    # SIGINT/SIGTERM only set a flag that the spin loop below reads: an exception raised inside a
    # callback of the (C++) EventsExecutor would be logged as [FATAL] and swallowed, not stop us
    stop_signal: list[int] = []
    previous = {s: signal.signal(s, lambda signum, _frame: stop_signal.append(signum))
                for s in (signal.SIGINT, signal.SIGTERM)}
    delivery = ("" if stack.mode != "one_process" else
                "; loop topics delivered in process while nobody else subscribes (--dds-only: all through DDS)"
                if stack.local_delivery else "; every message through DDS (--dds-only)")
    _say(f"{stack.mode}, ROS domain {stack.domain_id} ({source}), nodes {labels}{delivery}")
    rc = 0
    graph: dict[str, Any] = {}
    monitor: HealthMonitor | None = None
    t_up = None
    run_s = math.nan
    try:
        stack.start()
        if stack.log_dir is not None:
            _say(f"logs in {stack.log_dir}")
        monitor = HealthMonitor(stack, labels)
        t0 = time.monotonic()
        missing = labels
        while not stop_signal and missing and time.monotonic() - t0 < args.startup_timeout:
            stack.spin_for(0.1)
            missing = monitor.not_up()
        if missing and not stop_signal:
            _say(f"not up after {args.startup_timeout:g} s: {missing}")
        elif not stop_signal:
            _say(f"all nodes up after {time.monotonic() - t0:.1f} s")
        t_up = time.monotonic()
        monitor.mark_baseline()
        deadline = None if args.duration is None else t_up + args.duration
        next_health = t_up + args.health_period if args.health_period > 0 else math.inf
        while not stop_signal and (deadline is None or time.monotonic() < deadline):
            until = min(next_health, deadline if deadline is not None else math.inf)
            stack.spin_for(max(0.0, min(0.2, until - time.monotonic())))
            if not stack.context.ok():
                break
            if time.monotonic() >= next_health:
                _print_health(f"at {time.monotonic() - t_up:.1f} s", monitor.report())
                next_health += args.health_period
        run_s = time.monotonic() - t_up
        if stop_signal:
            _say(f"{signal.Signals(stop_signal[0]).name}, stopping")
    except StackError as exc:  # a node process died
        _say(f"error: {exc}")
        rc = 1
    except Exception as exc:  # noqa: BLE001 - report, stop cleanly, non-zero exit
        _say(f"error: {type(exc).__name__}: {exc}")
        rc = 1
    finally:
        final = monitor.report() if monitor is not None else []
        try:
            if args.graph_json and stack.context is not None and stack.context.ok():
                graph = stack.summary()
        except Exception as exc:  # noqa: BLE001 - the graph is best effort
            _say(f"no graph: {exc}")
        try:
            codes = stack.stop()
        except StackError as exc:
            _say(f"stop: {exc}")
            codes, rc = dict(stack.returncodes), 1
        for s, h in previous.items():
            signal.signal(s, h)
    if final:
        _print_health("at exit" + (f" (after {run_s:.1f} s up)" if math.isfinite(run_s) else " (during startup)"),
                      final)
    if codes:
        _say("exit codes: " + ", ".join(f"{k} {v}" for k, v in codes.items()))
        if any(v != 0 for v in codes.values()):
            rc = rc or 1
    if args.graph_json:
        graph = graph or {"mode": stack.mode, "domain_id": stack.domain_id}
        graph["returncodes"] = codes
        print(json.dumps(graph, indent=2, default=str), file=sys.stderr)
    return rc


if __name__ == "__main__":
    sys.exit(main())
