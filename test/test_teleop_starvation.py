"""Teleop under CPU starvation, in-process (no DDS): the resolved-rate session of the kinematics node
(:class:`shoulder_ros.control.resolved_rate.TeleopIntegrator`) on adversarial schedules, and the
joint controller's reference rate limit on a far joint_command.

Schedule: the operator holds a key (a twist published every 0.05 s, stamped at publication) and
then publishes one stop; the receiving node stalls 0.2-2 s at random, and after a stall the queued
messages arrive in order in one burst with 50 ticks at the same instant; the stop arrives on time,
1 s late or never. Claims, each against a computation from the schedule and the model, not from
the integrator:

- the tip path of the commanded targets (forward kinematics, model.kinematics.tip_position) is at
  most |v| (T + P), T the time some accepted twist was in force (publication to publication +
  timeout, cut by the stop's arrival; twists older than the timeout on arrival excluded), P one
  teleop period; each joint's path at most max rate (T + P);
- every target lies within +-(limit - margin);
- after the last in-force instant (a lost stop: the last twist's publication + timeout) the
  target never changes;
- the final target is the flow of qd = J(q)^+ v (model.kinematics.joint_jacobian, numpy's pinv,
  scipy's solve_ivp) for the time the session says it integrated, and that time is <= T + P.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from shoulder_ros.control.resolved_rate import ResolvedRateController, TeleopIntegrator
from shoulder_ros.model.kinematics import joint_jacobian, tip_position
from shoulder_ros.model.parameters import load_robot_parameters

ROBOT = load_robot_parameters()
L = ROBOT.geometry.link_length_m
LIM = ROBOT.geometry.joint_limit_rad
MARGIN = math.radians(3.0)
P = 0.01  # teleop period (s), 100 Hz
TIMEOUT = 0.3
MAX_RATE = 1.5


def schedule(seed: int, stop: str, hold_s: float, t_on: float = 0.5, pub_period: float = 0.05,
             horizon_s: float = 6.0):
    """Receiver events [(time, kind, payload)] and the operator's publications.

    ``stop``: "on_time", "late" (arrives 1 s late) or "lost". Stalls of the receiver (0.2-2 s) are
    drawn at random; during a stall nothing is received and no tick runs; at its end the queue is
    delivered in order and 50 ticks run at the same instant."""
    rng = np.random.default_rng(seed)
    stalls = []
    t = 0.2
    while t < horizon_s:
        t += rng.uniform(0.05, 0.8)
        d = rng.uniform(0.2, 2.0)
        stalls.append((t, t + d))
        t += d

    def stalled_until(x: float) -> float:
        for a, b in stalls:
            if a <= x < b:
                return b
        return x

    pubs = [t_on + k * pub_period for k in range(int(hold_s / pub_period) + 1)]
    t_off = pubs[-1] + pub_period
    msgs = []  # (publication, arrival, is_stop)
    last_arrival = 0.0
    for tp in pubs:
        arr = max(last_arrival, stalled_until(tp + rng.uniform(0.0005, 0.003)))
        msgs.append((tp, arr, False))
        last_arrival = arr
    if stop != "lost":
        delay = 1.0 if stop == "late" else rng.uniform(0.0005, 0.003)
        msgs.append((t_off, max(last_arrival, stalled_until(t_off + delay)), True))
    events = [(arr, 0, "msg", (tp, is_stop)) for tp, arr, is_stop in msgs]
    tick = 0.0
    while tick < horizon_s:
        tick += P
        end = stalled_until(tick)
        if end != tick:  # a stall: the burst of 50 ticks at its end, then the grid again
            events += [(end, 1, "tick", None)] * 50
            tick = end
        else:
            events.append((tick + rng.uniform(0.0, 0.004), 1, "tick", None))
    events.sort(key=lambda e: (e[0], e[1]))
    return events, msgs


def in_force_time(msgs, timeout: float = TIMEOUT, until: float = math.inf) -> tuple[float, float]:
    """(measure, end) of the union of in-force windows of the accepted twists up to ``until``: from
    publication to publication + timeout, cut at the stop's arrival; a twist older than the
    timeout on arrival is refused."""
    stop_arrival = next((arr for tp, arr, s in msgs if s), math.inf)
    spans = sorted((tp, min(tp + timeout, stop_arrival, until)) for tp, arr, s in msgs
                   if not s and arr - tp <= timeout and arr < stop_arrival)
    total, end, cur_a, cur_b = 0.0, -math.inf, None, None
    for a, b in spans:
        if b <= a:
            continue
        if cur_b is None or a > cur_b:
            if cur_b is not None:
                total += cur_b - cur_a
            cur_a, cur_b = a, b
        else:
            cur_b = max(cur_b, b)
        end = max(end, b)
    if cur_b is not None:
        total += cur_b - cur_a
    return total, end


def flow(q0: np.ndarray, v: np.ndarray, tau: float) -> np.ndarray:
    """q(tau) of qd = pinv(J(q)) v, clamped at +-(limit - margin) (a joint at its bound stops)."""
    bound = LIM - MARGIN

    def rhs(_t, q):
        return np.linalg.pinv(joint_jacobian(q[0], q[1], L)) @ v

    if tau <= 0.0:
        return q0.copy()
    sol = solve_ivp(rhs, (0.0, tau), q0, rtol=1e-10, atol=1e-12)
    return np.clip(sol.y[:, -1], -bound, bound)


def run(events, v: np.ndarray, q0: np.ndarray):
    """Drive the integrator through the events; the measured posture follows the last target
    (ideal tracking) and is received only when the receiver runs. Returns [(t, command)], the
    integrator."""
    rr = ResolvedRateController(L, LIM, limit_margin_rad=MARGIN, max_joint_rate_rad_s=MAX_RATE)
    ti = TeleopIntegrator(rr, P, twist_timeout_s=TIMEOUT, state_timeout_s=0.25)
    measured = q0.copy()
    out = []
    for t, _, kind, payload in events:
        ti.on_state(t, measured)
        if kind == "msg":
            tp, is_stop = payload
            ti.on_twist(t, np.zeros(3) if is_stop else v, t - tp)
        else:
            cmd = ti.tick(t)
            out.append((t, cmd))
            if cmd is not None:
                measured = cmd.position_rad.copy()
    return out, ti


def tip_path(targets: list[np.ndarray]) -> float:
    pts = [tip_position(q[0], q[1], L) for q in targets]
    return float(sum(np.linalg.norm(b - a) for a, b in zip(pts, pts[1:])))


Q0 = np.radians([20.0, -10.0])
V = np.array([0.0, 0.05, 0.0])  # the demo's twist: 5 cm/s up


@pytest.mark.parametrize("stop", ["on_time", "late", "lost"])
@pytest.mark.parametrize("seed", range(6))
def test_starved_teleop_moves_no_more_than_the_twist_was_in_force(seed, stop):
    hold = 0.4 + 0.3 * seed
    events, msgs = schedule(seed, stop, hold)
    out, ti = run(events, V, Q0)
    t_force, t_end = in_force_time(msgs)
    targets = [Q0] + [c.position_rad for _, c in out if c is not None]
    bound = LIM - MARGIN
    assert all(np.all(np.abs(q) <= bound + 1e-12) for q in targets)
    speed = float(np.linalg.norm(V))
    # at every command: the motion so far against the in-force time so far (a burst after a stall
    # must not catch up the stalled time at once)
    pts = [(0.0, Q0)] + [(t, c.position_rad) for t, c in out if c is not None]
    tip = [tip_position(q[0], q[1], L) for _, q in pts]
    path, joint_path = 0.0, np.zeros(2)
    for k in range(1, len(pts)):
        path += float(np.linalg.norm(tip[k] - tip[k - 1]))
        joint_path += np.abs(pts[k][1] - pts[k - 1][1])
        t_so_far = in_force_time(msgs, until=pts[k][0])[0]
        assert path <= speed * (t_so_far + P) * (1 + 1e-9) + 1e-12, (pts[k][0], path, t_so_far)
        assert np.all(joint_path <= MAX_RATE * (t_so_far + P) + 1e-12)
    assert path == pytest.approx(tip_path(targets))
    # no change after the last in-force instant: one hold at most, then silence
    after = [(t, c) for t, c in out if t >= t_end]
    last = targets[-1]
    moved_after = [c for _, c in after if c is not None and not np.array_equal(c.position_rad, last)]
    assert not moved_after
    assert sum(1 for _, c in after if c is not None) <= 1
    # the motion is the flow of the twist through the Jacobian, for at most T + P
    assert ti.integrated_s <= t_force + P + 1e-12
    expect = flow(Q0, V, ti.integrated_s)
    assert targets[-1] == pytest.approx(expect, abs=2e-4), (np.degrees(targets[-1]), np.degrees(expect))


def test_unstarved_teleop_follows_the_twist_for_its_duration():
    """No stalls: the motion equals the flow for the hold (within a period), so the checks above
    are not met by a teleop that does nothing."""
    rr = ResolvedRateController(L, LIM, limit_margin_rad=MARGIN, max_joint_rate_rad_s=MAX_RATE)
    ti = TeleopIntegrator(rr, P, twist_timeout_s=TIMEOUT)
    hold = 1.5
    t, tw, q, last = 0.0, 0.5, Q0.copy(), None
    while t < 3.0:
        t = round(t + P, 9)
        ti.on_state(t - 0.001, q)
        if 0.5 <= t < 0.5 + hold and t >= tw - 1e-9:
            ti.on_twist(t, V, 0.001)
            tw += 0.05
        elif t >= 0.5 + hold and last is None:
            ti.on_twist(t, np.zeros(3), 0.001)
            last = t
        cmd = ti.tick(t)
        if cmd is not None:
            q = cmd.position_rad
    assert abs(ti.integrated_s - hold) <= 2 * P
    assert q == pytest.approx(flow(Q0, V, ti.integrated_s), abs=2e-4)
    assert math.degrees(q[0] - Q0[0]) > 10.0  # about 13.5 deg of pitch for 7.5 cm of tip travel


def test_old_twist_refused_and_stale_posture_does_not_start():
    rr = ResolvedRateController(L, LIM, limit_margin_rad=MARGIN)
    ti = TeleopIntegrator(rr, P, twist_timeout_s=TIMEOUT, state_timeout_s=0.25)
    ti.on_state(0.0, Q0)
    assert not ti.on_twist(1.0, V, age_s=TIMEOUT + 0.01)  # stamped longer ago than the timeout
    assert ti.tick(1.0) is None and ti.refused_old == 1
    assert ti.on_twist(1.0, V, age_s=0.0)
    assert ti.tick(1.01) is None and ti.stale_state_starts == 1  # the posture is 1 s old: no start
    ti.on_state(1.02, Q0)
    assert ti.tick(1.02) is not None
    # a twist published before a stop (delivered after it) does not restart the motion
    ti.on_twist(1.03, np.zeros(3), 0.0)
    assert ti.tick(1.04).hold
    assert not ti.on_twist(1.05, V, age_s=0.05)


def test_limit_reached_under_bursts_stays_inside():
    """A long twist towards a stop with bursts: the target stops at limit - margin."""
    q0 = np.radians([50.0, 0.0])
    events, msgs = schedule(3, "lost", 6.0, horizon_s=12.0)
    out, _ = run(events, np.array([0.0, 0.2, 0.0]), q0)
    targets = np.array([c.position_rad for _, c in out if c is not None])
    assert np.max(np.abs(targets)) <= LIM - MARGIN + 1e-12
    assert np.max(targets[:, 0]) == pytest.approx(LIM - MARGIN)


# --- the joint controller's side: a joint_command far from the posture ---------------------------
def _far_command(rate: float, seed: int, target_deg=(40.0, -60.0), n: int = 2000):
    """ClosedLoop (joint controller loop + driver + emulated nominal plant, 1 kHz, no DDS): a
    command far from the rest posture; (measured link angles, PD references, saturated ticks)."""
    from shoulder_ros.control.closed_loop import ClosedLoop
    from shoulder_ros.control.driver import DriverCore, DriverSettings
    from shoulder_ros.control.joint_loop import JointControlLoop
    from shoulder_ros.control.joint_pd import JointPDController
    from shoulder_ros.model import load_model
    from shoulder_ros.sim.emulator import EmulatorBackend

    cfg = load_model("nominal")
    b = EmulatorBackend(cfg, dt_s=1e-3, seed=seed, stepping="lockstep")
    b.configure()
    ctl = JointControlLoop(JointPDController(cfg.robot), excitation=None, max_reference_rate_rad_s=rate)
    dev = b.device
    loop = ClosedLoop(ctl, DriverCore(cfg.robot, b, DriverSettings()), lambda: dev.device_time_ns)
    for _ in range(200):
        loop.step()
    tgt = np.radians(target_deg)
    ctl.on_command({"shoulder_pitch": (tgt[0], None, None), "shoulder_yaw": (tgt[1], None, None)})
    q, ref, sat = [], [], 0
    for _ in range(n):
        c = loop.step()
        q.append(c.estimate.link_position_rad.copy())
        ref.append(ctl.last_target[0].copy())
        sat += bool(ctl.last_output.saturated)
    return np.array(q), np.array(ref), sat, tgt


@pytest.mark.parametrize("seed", [0, 1])
def test_far_joint_command_is_slewed_not_violent(seed):
    """A 40 / -60 deg command from rest: with the default slew limit the reference moves at most
    rate * 1 ms per tick, the link's speed (finite differences of the measured angles) stays
    below twice the slew rate, no tick saturates and the target is reached; without the limit the
    same command gives link speeds above that (about 10-12 rad/s measured) and saturation."""
    from shoulder_ros.control.joint_loop import DEFAULT_MAX_REFERENCE_RATE_RAD_S as RATE

    q, ref, sat, tgt = _far_command(RATE, seed)
    assert np.abs(np.diff(ref, axis=0)).max() <= RATE * 1e-3 * (1 + 1e-9)
    speed = np.abs(np.diff(q, axis=0)).max() / 1e-3
    assert speed < 2.0 * RATE, speed
    assert sat == 0
    assert np.abs(q[-1] - tgt).max() < math.radians(1.0)
    assert np.all(np.abs(q) < LIM)
    q0, _, sat0, _ = _far_command(0.0, seed)
    assert np.abs(np.diff(q0, axis=0)).max() / 1e-3 > 2.0 * RATE and sat0 > 0  # the hazard without it


def test_reference_limiter_stall_and_bounds():
    """A stalled controller (1 s between updates) moves the reference by at most rate * max_step;
    targets beyond the joint bound are slewed to the bound; a target within one step passes."""
    from shoulder_ros.control.safety import ReferenceRateLimiter

    lim = ReferenceRateLimiter(2.0, LIM - MARGIN, max_step_s=0.01)
    ref, vel, limited = lim.update(0.0, [1.0, -1.0], None, start_rad=[0.0, 0.0])
    assert limited and np.all(ref == 0.0)  # dt = 0 at the first update
    ref, vel, limited = lim.update(1.0, [1.0, -1.0], None)  # a 1 s stall
    assert limited and ref == pytest.approx([0.02, -0.02]) and vel == pytest.approx([2.0, -2.0])
    for k in range(2, 2000):
        ref, vel, limited = lim.update(1.0 + k * 1e-3, [5.0, -0.3], [0.0, 0.0])
    # the reference stops at the bound; the raw target then passes (the PD clamps and flags it)
    assert lim.reference == pytest.approx([LIM - MARGIN, -0.3]) and not limited and ref[0] == 5.0
    t = 1.0 + 1999e-3
    out, vel, limited = lim.update(t + 1e-3, [0.9, -0.3 + 1e-3], [9.0, 0.1])  # 0.18 rad away: slewed
    assert limited and out == pytest.approx([LIM - MARGIN - 2e-3, -0.3 + 1e-3])
    out, vel, limited = lim.update(t + 2e-3, [LIM - MARGIN - 3e-3, -0.3 + 1e-3], [9.0, 0.1])  # within a step
    assert not limited and vel == pytest.approx([2.0, 0.1])  # the commanded rate, capped
