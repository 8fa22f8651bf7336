"""The plant: batch simulation and single steps of a configured shoulder model.

Inputs are motor-shaft torque commands (N m) per sample, held over the sample (zero-order hold);
outputs are named true signals (``<body>/<quantity>``, SI units, see ``layout.OUTPUT_NAMES``).
The sensor model (:mod:`sensors`) turns true signals into measurements.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

from . import layout as L
from .config import ModelConfig, load_model, parameter_vector
from .integrator import (derivative_kernel, inverse_dynamics_kernel, lawson_matrices, outputs_kernel,
                         simulate_kernel, substep_s)
from .kinematics import joint_to_pulley

__all__ = ["Plant", "PlantStream", "SimResult"]


@dataclass
class SimResult:
    """Result of a batch simulation: ``signals[name]`` has one value per input sample time."""

    t: np.ndarray
    signals: dict[str, np.ndarray]
    final_state: np.ndarray
    states: np.ndarray | None = None  # (N+1, nx) when requested
    info: dict = field(default_factory=dict)

    def as_columns(self) -> dict[str, np.ndarray]:
        return {"t": self.t, **self.signals}


class Plant:
    """A compiled shoulder plant for one model configuration."""

    def __init__(self, cfg: ModelConfig | str, max_substep_s: float | None = None):
        """``max_substep_s`` overrides the integrator's sub-step bound (see integrator.substep_s)."""
        self.cfg = load_model(cfg) if isinstance(cfg, str) else cfg
        self.P, self.tab = parameter_vector(self.cfg)
        self.flexible = self.cfg.flexible
        self.nx = L.NX_FLEX if self.flexible else L.NX_RIGID
        self.max_substep_s = max_substep_s or substep_s(self.flexible, self.cfg.electrical, self.P)
        self._torque_effects = [(self.cfg.library[n], v) for n, v in self.cfg.effects.items()
                                if self.cfg.library[n].has_torque]
        self._empty_idx = np.zeros(0, dtype=np.int64)
        self._empty_x = np.zeros((0, self.nx))
        self._noX = np.zeros((0, self.nx))
        self._no_el = np.zeros((0, 2, 2, 2))
        self._el_cache: dict[float, np.ndarray] = {}

    def _lawson(self, h_s: float) -> np.ndarray:
        """Current-loop propagators for sub-step ``h_s`` (empty when the drive is ideal)."""
        if not self.cfg.electrical:
            return self._no_el
        el = self._el_cache.get(h_s)
        if el is None:
            el = self._el_cache[h_s] = lawson_matrices(self.P, h_s)
        return el

    # ---------------------------------------------------------------- states ---------------------
    def rest_state(self, pitch_rad: float = 0.0, yaw_rad: float = 0.0, pitch_rate: float = 0.0,
                   yaw_rate: float = 0.0) -> np.ndarray:
        """State at the given posture and rates with unstretched cables and no current."""
        x = np.zeros(self.nx)
        if not self.flexible:
            x[L.R_PITCH], x[L.R_YAW], x[L.R_DPITCH], x[L.R_DYAW] = pitch_rad, yaw_rad, pitch_rate, yaw_rate
            return x
        return self.state_from_bodies(pitch_rad, yaw_rad, pitch_rate, yaw_rate)

    def state_from_bodies(self, pitch_rad, yaw_rad, pitch_rate=0.0, yaw_rate=0.0, motor_rad=None,
                          motor_rate=None) -> np.ndarray:
        """Flexible state from link (and optionally motor) angles; intermediate bodies by ratio.

        Without ``motor_rad`` the motors sit at the ideal ratio (unstretched cables). With it, the
        winch and pulley angles are put between motor and link in proportion to the compliances
        of the stages (a quasi-static guess, used to re-set a prediction from measurements).
        """
        x = np.zeros(self.nx)
        g = self.cfg.robot.geometry
        n1 = g.stage1_driven_radius_m / g.stage1_driver_radius_m
        n2 = g.stage2_driven_radius_m / g.stage2_driver_radius_m
        q1, q2 = joint_to_pulley(pitch_rad, yaw_rad)
        w1, w2 = joint_to_pulley(pitch_rate, yaw_rate)
        link_q = np.array([q1, q2], dtype=float)
        link_w = np.array([w1, w2], dtype=float)
        if motor_rad is None:
            mq, mw = n1 * n2 * link_q, n1 * n2 * link_w
        else:
            mq = np.asarray(motor_rad, dtype=float)
            mw = np.asarray(motor_rate if motor_rate is not None else n1 * n2 * link_w, dtype=float)
        # pulley-side equivalent compliances (rad per N m at the pulley) of the three elements
        ea = self.P[L.EA]
        c1 = self.P[L.LS1] / (2.0 * ea * g.stage1_driven_radius_m**2) * n2**2  # stage 1 seen at pulley
        c2 = self.P[L.LS2] / (2.0 * ea * g.stage2_driven_radius_m**2)
        cd = self.P[L.LSD] / (2.0 * ea * g.differential_pitch_radius_m**2)
        ctot = c1 + c2 + cd
        gap_q = mq / (n1 * n2) - link_q  # total pulley-side deflection
        gap_w = mw / (n1 * n2) - link_w
        pul_q = link_q + gap_q * cd / ctot
        pul_w = link_w + gap_w * cd / ctot
        win_q = n2 * (link_q + gap_q * (cd + c2) / ctot)
        win_w = n2 * (link_w + gap_w * (cd + c2) / ctot)
        x[L.X_MR], x[L.X_ML] = mq
        x[L.X_WR], x[L.X_WL] = win_q
        x[L.X_P1], x[L.X_P2] = pul_q
        x[L.X_PITCH], x[L.X_YAW] = pitch_rad, yaw_rad
        x[8 + L.X_MR], x[8 + L.X_ML] = mw
        x[8 + L.X_WR], x[8 + L.X_WL] = win_w
        x[8 + L.X_P1], x[8 + L.X_P2] = pul_w
        x[8 + L.X_PITCH], x[8 + L.X_YAW] = pitch_rate, yaw_rate
        return x

    # ---------------------------------------------------------------- inputs ---------------------
    @staticmethod
    def input_rows(motor_torque_nm: np.ndarray, enabled: np.ndarray | bool | None = None,
                   external_nm: np.ndarray | None = None) -> np.ndarray:
        """Input matrix U (N x NU) from torque commands (N x 2), enable flags and external torques."""
        tau = np.atleast_2d(np.asarray(motor_torque_nm, dtype=float))
        n = tau.shape[0]
        U = np.zeros((n, L.NU))
        U[:, L.U_CMD_R] = tau[:, 0]
        U[:, L.U_CMD_L] = tau[:, 1]
        U[:, L.U_ENABLED] = 1.0 if enabled is None else np.broadcast_to(np.asarray(enabled, dtype=float), (n,))
        if external_nm is not None:
            U[:, L.U_EXT_PITCH:L.U_EXT_ML + 1] = external_nm
        return U

    def _nsub(self, dt_s: float) -> int:
        return max(1, int(math.ceil(dt_s / self.max_substep_s - 1e-9)))

    # ---------------------------------------------------------------- stepping -------------------
    def step(self, x: np.ndarray, motor_torque_nm: Sequence[float], dt_s: float, enabled: bool = True,
             t_s: float = 0.0) -> np.ndarray:
        """Advance the state by ``dt_s`` under a held torque command (the simulator node's call)."""
        U = self.input_rows(np.asarray(motor_torque_nm, dtype=float).reshape(1, 2), bool(enabled))
        if self._torque_effects:
            U[0, L.U_EXT_PITCH:] = self._user_torque(t_s, x, U[0])
        Y = np.empty((L.NY, 1))
        nsub = self._nsub(dt_s)
        return simulate_kernel(np.asarray(x, dtype=float), U, float(dt_s), nsub, self.P, self.tab,
                               self.flexible, self._empty_idx, self._empty_x, Y, self._noX,
                               self._lawson(float(dt_s) / nsub))

    def signals(self, x: np.ndarray, motor_torque_nm: Sequence[float] = (0.0, 0.0), enabled: bool = True) -> dict[str, float]:
        """True signals at one state (the drive's torque depends on the command when ideal)."""
        U = self.input_rows(np.asarray(motor_torque_nm, dtype=float).reshape(1, 2), bool(enabled))
        Y = np.empty((1, L.NY))
        outputs_kernel(np.asarray(x, dtype=float).reshape(1, -1), U, self.P, self.tab, self.flexible, Y)
        return {n: float(Y[0, i]) for i, n in enumerate(L.OUTPUT_NAMES)}

    def derivative(self, x: np.ndarray, motor_torque_nm: Sequence[float] = (0.0, 0.0), enabled: bool = True) -> np.ndarray:
        """dx/dt at one state under a command (for equilibria and tests)."""
        U = self.input_rows(np.asarray(motor_torque_nm, dtype=float).reshape(1, 2), bool(enabled))
        return derivative_kernel(np.asarray(x, dtype=float), U[0], self.P, self.tab, self.flexible)

    def inverse_dynamics(self, q: np.ndarray, v: np.ndarray, a: np.ndarray, guess_nm: np.ndarray,
                         first: int = 0, stop: int | None = None, du_nm: float = 1e-3) -> np.ndarray:
        """(N, 2) motor torques (N m) the rigid plant needs for link angles ``q`` (rad), rates ``v``
        (rad/s) and accelerations ``a`` (rad/s^2), each (N, 2) pitch/yaw, at samples
        ``first <= k < stop`` (NaN elsewhere and where the torque-to-acceleration map is singular).

        Per sample: the rest state at (q, v) with no current, qdd = a(x) + B(x) tau linearised
        at ``guess_nm`` (N, 2) by forward differences of ``du_nm``, solved for tau (one compiled
        loop: :func:`integrator.inverse_dynamics_kernel`). Rigid structure with an ideal drive
        only (the motor angle is a function of the link angle there)."""
        if self.flexible:
            raise ValueError("inverse dynamics applies to the rigid structure only")
        n = len(q)
        stop = n if stop is None else min(int(stop), n)
        tau = np.full((n, 2), np.nan)
        f = lambda z: np.ascontiguousarray(z, dtype=float)  # noqa: E731
        inverse_dynamics_kernel(f(q), f(v), f(a), f(guess_nm), self.P, self.tab, max(int(first), 0), stop,
                                float(du_nm), tau)
        return tau

    def stream(self, dt_s: float) -> PlantStream:
        """A :class:`PlantStream`: one-sample steps of ``dt_s`` (s) with preallocated buffers."""
        return PlantStream(self, dt_s)

    def _user_torque(self, t_s: float, x: np.ndarray, u_row: np.ndarray) -> np.ndarray:
        Y = np.empty((1, L.NY))
        outputs_kernel(np.asarray(x, dtype=float).reshape(1, -1), u_row.reshape(1, -1), self.P, self.tab,
                       self.flexible, Y)
        sig = {n: float(Y[0, i]) for i, n in enumerate(L.OUTPUT_NAMES)}
        total = np.zeros(4)
        for eff, vals in self._torque_effects:
            total += np.asarray(eff.generalized_torque(t_s, sig, vals), dtype=float)
        return total

    # ---------------------------------------------------------------- batch ----------------------
    def simulate(self, t_s: np.ndarray, motor_torque_nm: np.ndarray, x0: np.ndarray,
                 enabled: np.ndarray | bool | None = None, *, store_states: bool = False,
                 reset_index: np.ndarray | None = None, reset_states: np.ndarray | None = None) -> SimResult:
        """Simulate over the uniform sample times ``t_s`` with torque commands (N x 2) held per sample.

        ``signals[name][k]`` is the true value at ``t_s[k]``; the final state is at
        ``t_s[-1] + dt``. ``reset_index``/``reset_states`` re-set the state at those samples.
        """
        t = np.asarray(t_s, dtype=float)
        if t.ndim != 1 or len(t) < 2:
            raise ValueError("t_s must be a 1-D array of at least two sample times")
        dts = np.diff(t)
        dt = float(np.median(dts))
        if dt <= 0 or np.max(np.abs(dts - dt)) > 1e-6 * max(dt, 1e-12) + 1e-9:
            raise ValueError("t_s must be uniformly spaced and increasing (resample first)")
        U = self.input_rows(motor_torque_nm, enabled)
        if U.shape[0] != len(t):
            raise ValueError(f"motor_torque_nm has {U.shape[0]} rows for {len(t)} sample times")
        if not np.all(np.isfinite(U)):
            raise ValueError("motor_torque_nm contains NaN or inf")
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (self.nx,):
            raise ValueError(f"initial state has shape {x0.shape}, expected ({self.nx},)")
        ridx = self._empty_idx if reset_index is None else np.asarray(reset_index, dtype=np.int64)
        rx = self._empty_x if reset_states is None else np.asarray(reset_states, dtype=float)
        n = len(t)
        Y = np.empty((L.NY, n))  # one contiguous row per signal (returned as views)
        nsub = self._nsub(dt)
        if self._torque_effects:
            X = np.empty((n + 1, self.nx))
            x = x0.copy()
            X[0] = x
            ri = 0
            yk = np.empty((L.NY, 1))
            for k in range(n):
                while ri < len(ridx) and ridx[ri] == k:
                    x = rx[ri].copy()
                    ri += 1
                U[k, L.U_EXT_PITCH:] = self._user_torque(t[k], x, U[k])
                x = simulate_kernel(x, U[k:k + 1], dt, nsub, self.P, self.tab, self.flexible, self._empty_idx,
                                    self._empty_x, yk, self._noX, self._lawson(dt / nsub))
                Y[:, k] = yk[:, 0]
                X[k + 1] = x
            xf = x
            states = X if store_states else None
        else:
            X = np.empty((n + 1, self.nx)) if store_states else self._noX
            xf = simulate_kernel(x0, U, dt, nsub, self.P, self.tab, self.flexible, ridx, rx, Y, X, self._lawson(dt / nsub))
            states = X if store_states else None
        sig = {name: Y[i] for i, name in enumerate(L.OUTPUT_NAMES)}
        return SimResult(t, sig, xf, states, {"dt_s": dt, "substeps": nsub, "flexible": self.flexible})

    # ---------------------------------------------------------------- convenience ----------------
    @property
    def state_names(self) -> tuple[str, ...]:
        if self.flexible:
            bodies = ("motor_right", "motor_left", "winch_right", "winch_left", "pulley_1", "pulley_2",
                      "shoulder_pitch", "shoulder_yaw")
            return (tuple(b + "/position" for b in bodies) + tuple(b + "/velocity" for b in bodies)
                    + ("motor_right/current", "motor_left/current", "motor_right/current_integral",
                       "motor_left/current_integral", "energy/input_work", "energy/dissipated"))
        return ("shoulder_pitch/position", "shoulder_yaw/position", "shoulder_pitch/velocity",
                "shoulder_yaw/velocity", "motor_right/current", "motor_left/current",
                "motor_right/current_integral", "motor_left/current_integral", "energy/input_work",
                "energy/dissipated")

    def describe(self) -> Mapping[str, object]:
        return {"model": self.cfg.name, "flexible": self.flexible, "effects": sorted(self.cfg.effects),
                "max_substep_s": self.max_substep_s}


class PlantStream:
    """Sample-by-sample stepping of a :class:`Plant` at a fixed sample time (the simulator node's path).

    The same compiled calls as :meth:`Plant.step` and :meth:`Plant.signals`, with the same results
    bit for bit, without their per-call set-up: the sub-step count and current-loop propagators
    for ``dt_s`` are computed once, the input rows and the output row are preallocated, and the
    outputs are written into an array (:attr:`y`) instead of a dict. Torque commands are the two
    motor-shaft torques (N m), held over the sample; ``enabled`` is the amplifiers' enable flag.
    Create it with :meth:`Plant.stream`. The parameter vector is read at each call; the
    propagators are those computed at creation (as cached by :meth:`Plant.step` too).
    """

    def __init__(self, plant: Plant, dt_s: float) -> None:
        """``dt_s``: the sample time (s) every :meth:`step` advances by."""
        self.plant = plant
        self.dt_s = float(dt_s)
        if not self.dt_s > 0:
            raise ValueError(f"dt_s must be positive, got {dt_s!r}")
        self.nsub = plant._nsub(self.dt_s)
        self._el = plant._lawson(self.dt_s / self.nsub)
        self._user = bool(plant._torque_effects)
        self._u_step = np.zeros((1, L.NU))  # input row of a step (external torques of user effects)
        self._u_out = np.zeros((1, L.NU))  # input row of the outputs (no external torques, as signals())
        self._y_step = np.empty((L.NY, 1))  # the kernel's own sample-start outputs (not used)
        self._y_out = np.empty((1, L.NY))
        #: the outputs of the latest :meth:`outputs` call, in ``layout.OUTPUT_NAMES`` order (SI units)
        self.y: np.ndarray = self._y_out[0]

    def step(self, x: np.ndarray, tau_right_nm: float, tau_left_nm: float, enabled: bool = True,
             t_s: float = 0.0) -> np.ndarray:
        """The state ``dt_s`` later under the held motor torques (N m): :meth:`Plant.step`'s value.

        ``x``: float64 state vector (not modified; a new array is returned); ``t_s``: the sample's
        time (s), read only by user effects with a generalised torque.
        """
        p = self.plant
        u = self._u_step
        u[0, L.U_CMD_R] = tau_right_nm
        u[0, L.U_CMD_L] = tau_left_nm
        u[0, L.U_ENABLED] = 1.0 if enabled else 0.0
        if self._user:
            u[0, L.U_EXT_PITCH:] = 0.0  # the effects see the command row as in Plant.step
            u[0, L.U_EXT_PITCH:] = p._user_torque(t_s, x, u[0])
        return simulate_kernel(x, u, self.dt_s, self.nsub, p.P, p.tab, p.flexible, p._empty_idx, p._empty_x,
                               self._y_step, p._noX, self._el)

    def outputs(self, x: np.ndarray, tau_right_nm: float = 0.0, tau_left_nm: float = 0.0,
                enabled: bool = True) -> np.ndarray:
        """True signals at state ``x`` under the command (N m) into :attr:`y`, which is returned.

        The values of :meth:`Plant.signals` in ``layout.OUTPUT_NAMES`` order (SI units); the
        buffer is overwritten by the next call (copy it, or take ``y.tolist()``, to keep them).
        """
        p = self.plant
        u = self._u_out
        u[0, L.U_CMD_R] = tau_right_nm
        u[0, L.U_CMD_L] = tau_left_nm
        u[0, L.U_ENABLED] = 1.0 if enabled else 0.0
        outputs_kernel(x.reshape(1, -1), u, p.P, p.tab, p.flexible, self._y_out)
        return self.y

    @staticmethod
    def as_signals(y: Sequence[float]) -> dict[str, float]:
        """The dict of :meth:`Plant.signals` (``<body>/<quantity>`` -> value) from an output row."""
        return {n: float(v) for n, v in zip(L.OUTPUT_NAMES, y)}
