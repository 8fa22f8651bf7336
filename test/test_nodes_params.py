"""A node as a process: ``python -m shoulder_ros.nodes.motor_driver --ros-args --params-file ... -p ...``;
its parameters (file values and -p overrides) read back through the rclpy parameter service client,
and its diagnostics; a clean exit on SIGINT."""
import signal
import subprocess
import sys

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.parameter_client import AsyncParameterClient

from node_helpers import Probe, make_executor, shutdown, spin_until
from shoulder_ros.model.parameters import config_dir
from shoulder_ros.model.yamlio import safe_load_file

pytestmark = pytest.mark.ros
ROS_DOMAIN_ID = 143

# Waits on a node process. Its parameter services are discovered as soon as the node object
# exists, but they answer only once the node spins, after its constructor built the backend (the
# emulator plant: numba kernels loaded from the cache, or compiled after a model edit, which took
# minutes with the two cores busy). So the first answer may legitimately take long; the waits stop
# early when the process exits.
START_TIMEOUT_S = 120.0  # the process appears on the graph (interpreter, rclpy, numpy imports)
FIRST_ANSWER_TIMEOUT_S = 240.0  # the node spins: its first parameter answer
RUNNING_TIMEOUT_S = 30.0  # a spinning node publishes diagnostics every 0.2 s


def _wait(ex, proc, predicate, timeout):
    """spin_until ``predicate`` or the process's exit (then False)."""
    return spin_until(ex, lambda: predicate() or proc.poll() is not None, timeout) and proc.poll() is None


def test_params_file_and_overrides_in_a_process(ros_env, ros_context, tmp_path):
    shipped = f"{config_dir()}/motor_driver.yaml"
    assert "/**" in safe_load_file(shipped)
    extra = tmp_path / "driver.yaml"
    extra.write_text("/**:\n  ros__parameters:\n    watchdog_timeout_s: 0.35\n    torque_limit_nm: 1.5\n")
    cmd = [sys.executable, "-m", "shoulder_ros.nodes.motor_driver", "--ros-args", "--params-file", shipped,
           "--params-file", str(extra), "-p", "backend:=emulator", "-p", "emulator_model:=nominal",
           "-p", "torque_limit_nm:=1.25", "-p", "rate_hz:=500", "-p", "diagnostics_period_s:=0.2",
           "-p", "realtime_priority:=5"]
    proc = subprocess.Popen(cmd, env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    probe = Probe(ros_context)
    probe.listen("diagnostics", DiagnosticArray)
    ex = make_executor(ros_context, probe)
    try:
        client = AsyncParameterClient(probe, "motor_driver")
        assert _wait(ex, proc, client.services_are_ready, START_TIMEOUT_S), \
            f"parameter services did not appear (exit status {proc.poll()})"
        fut = client.get_parameters(["backend", "emulator_model", "watchdog_timeout_s", "torque_limit_nm", "rate_hz",
                                     "start_enabled"])
        assert _wait(ex, proc, fut.done, FIRST_ANSWER_TIMEOUT_S), f"no parameter answer (exit status {proc.poll()})"
        vals = [v for v in fut.result().values]
        assert vals[0].string_value == "emulator" and vals[1].string_value == "nominal"
        assert vals[2].double_value == pytest.approx(0.35)  # second params file
        assert vals[3].double_value == pytest.approx(1.25)  # -p wins over both files
        assert vals[4].integer_value == 500  # -p rate_hz:=500 (int) accepted for a float parameter
        assert vals[5].bool_value is True  # shipped file
        # the running node uses them: its diagnostics report the effective values
        def diag():
            m = probe.last("diagnostics")
            return m is not None and any("driver" in s.name for s in m.status)
        assert _wait(ex, proc, diag, RUNNING_TIMEOUT_S), f"no driver diagnostics (exit status {proc.poll()})"
        kv = {v.key: v.value for v in probe.last("diagnostics").status[0].values}
        assert kv["backend"] == "emulator" and float(kv["torque_limit_nm"]) == pytest.approx(1.25)
        assert float(kv["rate_hz"]) == 500.0 and float(kv["watchdog_timeout_s"]) == pytest.approx(0.35)
        # SCHED_FIFO 5 for the process's threads, or the system's refusal reported (the node runs on)
        got = (kv["scheduling"], kv["realtime_setup"])
        assert (got[0] == "SCHED_FIFO 5" and got[1].startswith("SCHED_FIFO 5 (")) or "SCHED_FIFO 5 refused" in got[1], got
    finally:
        shutdown(ex, probe)
        proc.send_signal(signal.SIGINT)
        try:
            out, _ = proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate()
            pytest.fail("motor_driver did not exit on SIGINT")
    assert proc.returncode == 0, out.decode()[-2000:]


def test_three_node_processes_close_the_loop_and_exit_cleanly(ros_env, ros_context):
    """plant_sim, motor_driver (sim) and joint_controller as processes (their ``main``): the loop runs
    (joint_states flow, the driver applies non-zero torque) and SIGINT ends each with status 0."""
    from sensor_msgs.msg import JointState

    procs = {n: subprocess.Popen([sys.executable, "-m", f"shoulder_ros.nodes.{n}"], env=ros_env,
                                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
             for n in ("plant_sim", "motor_driver", "joint_controller")}
    probe = Probe(ros_context)
    probe.listen("joint_states", JointState)
    probe.listen("motor_driver/applied", JointState)
    ex = make_executor(ros_context, probe)
    try:
        def running():
            return (len(probe.msgs["joint_states"]) > 200
                    and any(any(e != 0.0 for e in m.effort) for _, m in probe.msgs["motor_driver/applied"][-50:]))

        exited = lambda: any(p.poll() is not None for p in procs.values())  # noqa: E731
        ok = spin_until(ex, lambda: running() or exited(), FIRST_ANSWER_TIMEOUT_S) and running()
        assert ok, {n: p.poll() for n, p in procs.items()}
        js = probe.last("joint_states")
        assert list(js.name) == ["shoulder_pitch", "shoulder_yaw", "motor_right", "motor_left"]
        assert abs(js.position[0]) < 0.05 and abs(js.position[1]) < 0.05  # holding the start posture
    finally:
        shutdown(ex, probe)
        for p in procs.values():
            p.send_signal(signal.SIGINT)
        outs = {}
        for n, p in procs.items():
            try:
                outs[n] = p.communicate(timeout=15)[0]
            except subprocess.TimeoutExpired:
                p.kill()
                outs[n] = p.communicate()[0]
    for n, p in procs.items():
        assert p.returncode == 0, (n, outs[n].decode()[-1500:])
