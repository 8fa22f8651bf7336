"""``shoulder-stack``: domain choice, the health summary, and a clean multi-process run on the
domain of the environment (a listener of this test on that domain hears the stack's joint_states)."""
from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from shoulder_ros.nodes.stack import NodeHealth, health_line, health_report, resolve_domain


def test_resolve_domain_precedence():
    assert resolve_domain(None, False, {"ROS_DOMAIN_ID": "42"}) == (42, "ROS_DOMAIN_ID")
    assert resolve_domain(None, False, {}) == (0, "default (ROS_DOMAIN_ID unset)")
    assert resolve_domain(None, False, {"ROS_DOMAIN_ID": " "})[0] == 0
    assert resolve_domain(7, False, {"ROS_DOMAIN_ID": "42"}) == (7, "--domain")
    dom, src = resolve_domain(None, True, {"ROS_DOMAIN_ID": "42"})
    assert src.startswith("--isolated") and 140 <= dom <= 229 and dom == 140 + os.getpid() % 90
    with pytest.raises(ValueError, match="exclude"):
        resolve_domain(3, True, {})
    with pytest.raises(ValueError, match="not an integer"):
        resolve_domain(None, False, {"ROS_DOMAIN_ID": "abc"})


def _driver_health(**over) -> NodeHealth:
    values = {"window_rate_hz": "987.654", "window_s": "9.99", "rate_hz": "1000.0", "loop_ticks": "9876",
              "loop_missed_deadlines": "12", "window_period_p99_ms": "1.234", "watchdog_expired": "True",
              "watchdog_trips": "2"}
    values.update(over)
    return NodeHealth(level=1, message="watchdog: no valid command, zero torque", values=values,
                      received_s=10.0, reports=3)


def test_health_line_driver():
    line = health_line("motor_driver", _driver_health(), now_s=10.5)
    assert line.split()[:2] == ["motor_driver", "WARN"]
    for part in ("rate   987.7 Hz over 10 s", "(98.8 %)", "ticks 9876 total", "missed 12 total",
                 "period p99 1.23 ms", "watchdog EXPIRED (trips 2 total)", "| watchdog: no valid command, zero torque",
                 "[0.5 s ago]"):
        assert part in line, (part, line)
    base = {"loop_ticks": "876", "loop_missed_deadlines": "10", "watchdog_trips": "2"}
    ok = health_line("motor_driver", _driver_health(watchdog_expired="False"), baseline=base)
    assert "ticks 9000 " in ok and "missed 2 " in ok and "watchdog ok (trips 0)" in ok and "ago" not in ok


def test_health_line_plant_recorder_and_missing():
    plant = NodeHealth(level=0, message="ok", reports=1, values={
        "window_rate_hz": "1000.0", "dropped_steps": "3", "loop_missed_deadlines": "0", "steps": "5000"})
    line = health_line("plant_sim", plant)
    assert "OK" in line and "dropped steps 3 total" in line and "missed 0 total" in line and "|" not in line
    rec = NodeHealth(level=0, message="recording to b", reports=2,
                     values={"joint_states": "4000", "diagnostics": "12", "output": "b"})
    assert "recorded joint_states 4000, diagnostics 12" in health_line("recorder", rec)
    assert "no diagnostics received" in health_line("kinematics", None)
    assert "no diagnostics received" in health_line("kinematics", NodeHealth())
    lines = health_report(["plant_sim", "recorder", "kinematics"], {"plant_sim": plant, "recorder": rec})
    assert [ln.split()[0] for ln in lines] == ["plant_sim", "recorder", "kinematics"]


def _warm_plant_kernels() -> None:
    """Compile (or load from numba's cache) the kernel plant_sim steps with, in this process, so
    the node process loads it from the cache instead of compiling in its first tick."""
    import numpy as np

    from shoulder_ros.model import Plant, load_model

    plant = Plant(load_model("nominal"))
    plant.stream(1e-3).step(plant.rest_state(), 0.0, 0.0)
    assert np.all(np.isfinite(plant.rest_state()))


@pytest.mark.ros
def test_multi_process_stack_clean_run_on_env_domain(ros_env, ros_context):
    """exit 0, the health summary with a rate for each loop node, no FATAL or traceback in the
    stack's output or the node logs, and the nodes on ROS_DOMAIN_ID of the environment."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    _warm_plant_kernels()
    domain = int(ros_env["ROS_DOMAIN_ID"])
    node = Node("stack_cli_listener", context=ros_context)
    heard: list[float] = []
    node.create_subscription(JointState, "joint_states", lambda m: heard.append(time.monotonic()), 10)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    nodes = ["plant_sim", "motor_driver", "joint_controller"]
    cmd = [sys.executable, "-m", "shoulder_ros.nodes.stack", "--multi-process", "--duration", "4",
           "--health-period", "2", "--startup-timeout", "240", *nodes]
    proc = subprocess.Popen(cmd, env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        end = time.monotonic() + 400.0
        while proc.poll() is None and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        if proc.poll() is None:
            proc.kill()
        out = proc.communicate(timeout=30)[0]
    finally:
        ex.shutdown()
        node.destroy_node()
    assert proc.returncode == 0, out
    assert f"ROS domain {domain} (ROS_DOMAIN_ID)" in out, out
    assert "all nodes up after" in out, out
    assert "health at 2." in out and "health at exit" in out, out
    final = out[out.index("health at exit"):]
    for label in nodes:
        line = next((ln for ln in final.splitlines() if ln.split()[:1] == [label]), None)
        assert line is not None and re.search(r"rate +\d+\.\d Hz", line) and "missed" in line, (label, out)
    assert "watchdog" in next(ln for ln in final.splitlines() if ln.split()[:1] == ["motor_driver"])
    assert "dropped steps" in next(ln for ln in final.splitlines() if ln.split()[:1] == ["plant_sim"])
    assert "exit codes: plant_sim 0, motor_driver 0, joint_controller 0" in out, out
    assert '"topics"' not in out  # no graph JSON unless --graph-json
    logs = Path(re.search(r"logs in (\S+)", out).group(1))
    texts = {p.name: p.read_text(errors="replace") for p in logs.glob("*.log")}
    assert sorted(texts) == sorted(f"{n}.log" for n in nodes)
    for name, text in [("stack output", out), *texts.items()]:
        assert "FATAL" not in text and "Traceback" not in text, (name, text[-3000:])
    # the stack's nodes were on the environment's domain: this test's listener heard them
    assert len(heard) > 100, len(heard)


@pytest.mark.parametrize("dds_only", [False, True], ids=["local_delivery", "dds_only"])
def test_one_process_stack_cli_says_how_messages_travel(ros_env, dds_only):
    """The one-process stack says whether the loop topics travel in process (default) or through
    DDS (``--dds-only``), and runs its loops either way: health summary with a rate per loop node,
    exit 0, no FATAL or traceback."""
    _warm_plant_kernels()
    nodes = ["plant_sim", "motor_driver", "joint_controller"]
    cmd = [sys.executable, "-m", "shoulder_ros.nodes.stack", "--duration", "3", "--health-period", "0",
           "--startup-timeout", "240", *(["--dds-only"] if dds_only else []), *nodes]
    res = subprocess.run(cmd, env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=400)
    out = res.stdout
    assert res.returncode == 0, out
    assert ("every message through DDS (--dds-only)" if dds_only
            else "loop topics delivered in process while nobody else subscribes") in out, out
    final = out[out.index("health at exit"):]
    for label in nodes:
        line = next((ln for ln in final.splitlines() if ln.split()[:1] == [label]), None)
        assert line is not None and re.search(r"rate +[1-9]\d*\.\d Hz", line), (label, out)
    assert "FATAL" not in out and "Traceback" not in out, out
