"""Plausible ranges of fitted parameters, and the flags a fit earns outside them.

A bounded fit can land anywhere inside its physical bounds; a value far from what the hardware can
be (a 1 V bus, a bearing coefficient 5x Eq. 18, a cable stiffness at its lower bound) means the fit
used the parameter to soak up something else. Such fits are flagged and the effect is not called
found on them.

Where the ranges come from:

- the shoulder family: the DESIGN.md / ``robot.yaml`` value d of the parameter (Table 1, Eq. 18,
  the stated assumptions). Constants of a known part (stiffness, inertia, gains, Eq. 18's
  coefficient, the groove friction) are plausible within a factor ``FACTOR`` (5) of d; losses whose
  design value is a rough assumption (motor Coulomb and viscous friction) from 0 to 10 d; the
  payload within Table 1's 0-10 kg; the drive-friction refinements (each level of the
  direction-dependent Coulomb friction, the Stribeck stiction excess, the motor viscous friction)
  as the motor friction's Coulomb and viscous terms; a sensor delay up to 20 ms (beyond that it is not a sensor
  but a link problem); a bus between 5 V (the lowest supply a 48 V drive runs from) and 100 V;
- any family: ``options: {plausible: {"effect.param": [low, high]}}`` in the model YAML overrides
  or adds ranges (the single-axis family has no priors of its own: its axes are anyone's);
- every family: a value at a bound of the fit (in the bound-mapped coordinate within 1e-6 of 0
  or 1) is flagged, except at the parameter's neutral value (0 for an additive effect that is
  simply absent).
"""
from __future__ import annotations

import math
from typing import Any, Mapping

__all__ = ["FACTOR", "plausible_ranges", "flag_params"]

FACTOR = 5.0


def _shoulder_priors(robot: Any) -> dict[str, tuple[float, float, str]]:
    m, c, b, s = robot.motor, robot.cable, robot.bearings, robot.spring
    out: dict[str, tuple[float, float, str]] = {}

    def factor(key: str, d: float, what: str) -> None:
        out[key] = (d / FACTOR, d * FACTOR, f"within {FACTOR:g}x of the design value {d:.4g} ({what})")

    factor("cable_compliance.axial_stiffness_n", c.axial_stiffness_n, "DESIGN: 7x19 rope EA")
    factor("rotor_inertia.rotor_inertia_kg_m2", m.rotor_inertia_kg_m2, "DESIGN: rotor + winch#1")
    factor("bearing_friction.coefficient", b.coefficient, "Eq. 18")
    factor("motor_electrical.current_kp_v_per_a", m.current_kp_v_per_a, "DESIGN: PI current loop")
    factor("cable_stiffness_nonlinear.friction_coefficient", c.groove_friction, "Eqs. 11-12")
    factor("cable_slack.pretension_n", c.pretension_n, "DESIGN: cable pretension T_0")
    out["motor_friction.coulomb_friction_nm"] = (0.0, 10 * m.coulomb_friction_nm,
                                                 f"0 to 10x the assumed {m.coulomb_friction_nm:.3g} N m")
    out["motor_friction.viscous_friction_nm_s_per_rad"] = (
        0.0, 10 * m.viscous_friction_nm_s_per_rad, f"0 to 10x the assumed {m.viscous_friction_nm_s_per_rad:.3g} N m s/rad")
    # the drive-friction refinements are the same losses split differently: each level of a
    # direction-dependent Coulomb friction and a Stribeck stiction excess are Coulomb levels, a
    # motor viscous friction is the motor's viscous term. Without these a one-motor Stribeck truth
    # (0.006 + 0.012 N m) was 'missing: motor_directional_friction' at 0.33 N m (right, forward)
    # and 0.16 N m (left, backward), 33x and 16x the assumed level, with no flag
    for m_side in ("right", "left"):
        for d_side in ("positive", "negative"):
            out[f"motor_directional_friction.{m_side}_{d_side}_nm"] = out["motor_friction.coulomb_friction_nm"]
    out["motor_stribeck_friction.stiction_excess_nm"] = out["motor_friction.coulomb_friction_nm"]
    out["motor_viscous_friction.viscous_friction_nm_s_per_rad"] = out["motor_friction.viscous_friction_nm_s_per_rad"]
    out["transmission_loss.loss_scale"] = (1.0 / FACTOR, FACTOR, f"within {FACTOR:g}x of Eq. 17 (scale 1)")
    out["payload.payload_kg"] = (0.0, 10.0, "Table 1: payload up to 10 kg")
    out["sensor_delay.delay_s"] = (0.0, 0.02, "a sensor delay up to 20 ms")
    out["motor_electrical.bus_voltage_v"] = (5.0, 100.0, "a supply between 5 V and 100 V")
    out["spring_initial_tension.initial_tension_n"] = (0.0, FACTOR * max(s.initial_tension_n, 1.0),
                                                       f"0 to {FACTOR:g}x the assumed F_i = {s.initial_tension_n:g} N")
    return out


def plausible_ranges(family: Any) -> dict[str, tuple[float, float, str]]:
    """``"effect.param"`` -> (low, high, where the range comes from) for ``family``."""
    out: dict[str, tuple[float, float, str]] = {}
    cfg = getattr(family, "cfg", None)
    if getattr(family, "kind", "") == "shoulder" and cfg is not None:
        out.update(_shoulder_priors(cfg.robot))
    opts = getattr(family, "options", {}) or {}
    for key, rng in dict(opts.get("plausible") or {}).items():
        lo, hi = (float(v) for v in rng)
        out[str(key)] = (lo, hi, "options.plausible in the model YAML")
    return out


def flag_params(params: list, ranges: Mapping[str, tuple[float, float, str]],
                neutral: Mapping[str, float] | None = None) -> list[str]:
    """One line per fitted parameter at a bound of the fit or outside its plausible range.

    ``params``: :class:`shoulder_ros.analysis.identify.ParamEstimate` objects; ``neutral``:
    ``"effect.param"`` -> the value at which the effect is absent (no flag at that bound)."""
    flags = []
    neutral = neutral or {}
    for p in params:
        key = f"{p.effect}.{p.name}"
        # at the bound that is the effect's neutral value: that part of the effect is simply absent
        # (the left motor's share of a one-motor directional friction fitted to 2e-6 of a 0..2 N m
        # range is u = 1e-6 from its bound, not 1e-12 N m from 0)
        at_neutral = key in neutral and (math.isclose(p.value, neutral[key], rel_tol=1e-9, abs_tol=1e-12)
                                         or getattr(p, "bound_value", None) == neutral[key])
        if p.at_bound and not at_neutral:
            flags.append(f"{key} = {p.value:.4g} {p.unit} is at a bound of the fit: the optimum lies outside the "
                         f"physical bounds, so the parameter absorbs something else")
        if key in ranges:
            lo, hi, src = ranges[key]
            if not (lo <= p.value <= hi):
                flags.append(f"{key} = {p.value:.4g} {p.unit} is outside its plausible range "
                             f"[{lo:.4g}, {hi:.4g}] ({src})")
    return flags
