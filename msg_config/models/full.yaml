model: shoulder
name: full
description: Every effect of DESIGN.md section 4 on, at the DESIGN defaults (robot.yaml).
effects:
  rotor_inertia: {rotor_inertia_kg_m2: 1.49e-4}
  cable_compliance: {axial_stiffness_n: 1.0e5, stage_damping_s: 2.5e-5, differential_damping_s: 2.0e-4}
  cable_stiffness_nonlinear: {friction_coefficient: 0.15, pretension_n: 200.0}
  cable_slack: {pretension_n: 200.0}
  transmission_loss: {loss_scale: 1.0}
  bearing_friction: {coefficient: 0.0358125}
  motor_friction: {coulomb_friction_nm: 0.01, viscous_friction_nm_s_per_rad: 1.0e-5, friction_velocity_rad_s: 0.05}
  motor_electrical: {current_kp_v_per_a: 2.02, current_ki_v_per_a_s: 4587.0, bus_voltage_v: 48.0, resistance_ohm: 0.365, inductance_h: 1.61e-4}
  spring_initial_tension: {initial_tension_n: 20.0}
  payload: {payload_kg: 0.0}
  joint_limits: {limit_rad: 1.1344640137963142, stiffness_nm_per_rad: 5000.0, damping_nm_s_per_rad: 20.0}
  sensor_delay: {delay_s: 0.001}
