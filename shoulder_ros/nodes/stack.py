"""``shoulder-stack``: run shoulder_ros nodes together without ros2 launch.

    shoulder-stack [--multi-process] [--domain N] [--duration S] [--params-file F]
                   [-p node.param:=value ...] node [node ...]

Runs until Ctrl-C (SIGINT/SIGTERM) or ``--duration`` seconds, stops every node cleanly and prints
a summary (JSON) to stderr. Values after ``:=`` are YAML (``3.0`` is a double, ``3`` an int,
``true`` a bool, ``[a, b]`` a list).
"""
from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from typing import Any

from shoulder_ros.model.yamlio import safe_load
from shoulder_ros.nodes.common import context_outlives
from shoulder_ros.nodes.harness import NODE_REGISTRY, NodeSpec, Stack, StackError

__all__ = ["main", "parse_overrides"]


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


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="shoulder-stack", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="nodes: " + ", ".join(sorted(NODE_REGISTRY)))
    ap.add_argument("--multi-process", action="store_true", help="one OS process per node")
    ap.add_argument("--domain", type=int, default=None, help="ROS_DOMAIN_ID (default: derived from the PID)")
    ap.add_argument("--duration", type=float, default=None, help="stop after S seconds (default: until Ctrl-C)")
    ap.add_argument("--params-file", action="append", default=[], help="ROS parameters YAML (repeatable)")
    ap.add_argument("-p", dest="params", action="append", default=[], metavar="NODE.PARAM:=VALUE")
    ap.add_argument("nodes", nargs="+", help="node names (or module:Class)")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(sys.argv[1:] if argv is None else argv)
    labels = [NodeSpec(n).label for n in args.nodes]
    try:
        overrides = parse_overrides(args.params, labels)
        stack = Stack([NodeSpec(n) for n in args.nodes], mode="multi_process" if args.multi_process else "one_process",
                      domain_id=args.domain, params_files=args.params_file, parameter_overrides=overrides)
    except (ValueError, StackError, FileNotFoundError) as exc:
        print(f"shoulder-stack: {exc}", file=sys.stderr)
        return 2

    def _term(_signum, _frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, _term)
    print(f"shoulder-stack: {stack.mode}, domain {stack.domain_id}, nodes {labels}", file=sys.stderr)
    rc = 0
    summary: dict[str, Any] = {}
    try:
        stack.start()
        if stack.log_dir is not None:
            print(f"shoulder-stack: logs in {stack.log_dir}", file=sys.stderr)
        deadline = None if args.duration is None else time.monotonic() + args.duration
        while deadline is None or time.monotonic() < deadline:
            stack.spin_for(0.2 if deadline is None else max(0.0, min(0.2, deadline - time.monotonic())))
            if not stack.context.ok():
                break
    except KeyboardInterrupt:
        print("shoulder-stack: interrupted, stopping", file=sys.stderr)
    except Exception as exc:  # noqa: BLE001 - report, stop cleanly, non-zero exit
        if type(exc).__name__ == "ExternalShutdownException":
            pass
        elif stack.context is not None and not context_outlives(stack.context):
            # SIGINT shuts the context down; a callback then failing is the shutdown, not an error
            print(f"shoulder-stack: during shutdown: {type(exc).__name__}: {exc}", file=sys.stderr)
        else:
            print(f"shoulder-stack: error: {exc}", file=sys.stderr)
            rc = 1
    finally:
        try:
            if stack.context is not None and stack.context.ok():
                summary = stack.summary()
        except Exception as exc:  # noqa: BLE001 - the summary is best effort
            print(f"shoulder-stack: no summary: {exc}", file=sys.stderr)
        try:
            codes = stack.stop()
        except StackError as exc:
            print(f"shoulder-stack: stop: {exc}", file=sys.stderr)
            codes, rc = dict(stack.returncodes), 1
        signal.signal(signal.SIGTERM, previous)
    summary = summary or {"mode": stack.mode, "domain_id": stack.domain_id}
    summary["returncodes"] = codes
    print(json.dumps(summary, indent=2, default=str), file=sys.stderr)
    return rc


if __name__ == "__main__":
    sys.exit(main())
