# Physical parameters of the 2-DOF cable-driven compound shoulder joint, SI units.
# Each entry: {value, source}. "Table 1" values are published in the paper; the rest are the
# stated assumptions of shared/DESIGN.md section 3.
geometry:
  stage1_driver_radius_m: {value: 0.0225, source: "Table 1: winch#1 45 mm diameter"}
  stage1_driven_radius_m: {value: 0.0675, source: "Table 1: winch#1/2 stage 135 mm diameter"}
  stage2_driver_radius_m: {value: 0.027, source: "Table 1: winch#2 54 mm diameter"}
  stage2_driven_radius_m: {value: 0.081, source: "Table 1: pulley drum 162 mm diameter"}
  differential_pitch_radius_m: {value: 0.057, source: "Table 1: mating step 114 mm (R_1)"}
  differential_yaw_radius_m: {value: 0.057, source: "Table 1: mating step 114 mm (R_3)"}
  link_length_m: {value: 0.315, source: "Table 1: distal link length 315 mm"}
  joint_limit_rad: {value: 1.1344640137963142, source: "Table 1: +-65 deg"}
cable:
  axial_stiffness_n: {value: 1.0e5, source: "assumed: 7x19 stainless rope EA"}
  pretension_n: {value: 200.0, source: "assumed"}
  stage1_span_m: {value: 0.12, source: "assumed"}
  stage2_span_m: {value: 0.14, source: "assumed"}
  differential_span_m: {value: 0.06, source: "assumed"}
  groove_friction: {value: 0.15, source: "assumed: mu of Eqs. 11-12"}
  effective_friction: {value: 0.15, source: "assumed: mu_eff of Eqs. 11-12"}
  stage_damping_s: {value: 2.5e-5, source: "assumed: beta, c = beta EA/L (stages 1-2)"}
  differential_damping_s: {value: 2.0e-4, source: "assumed: beta, c = beta EA/L (differential)"}
motor:
  torque_constant_nm_per_a: {value: 0.123, source: "assumed: 250 W brushed DC class"}
  back_emf_v_s_per_rad: {value: 0.123, source: "assumed: K_e = K_t (SI)"}
  resistance_ohm: {value: 0.365, source: "assumed"}
  inductance_h: {value: 1.61e-4, source: "assumed"}
  rotor_inertia_kg_m2: {value: 1.49e-4, source: "assumed: rotor + winch#1"}
  coulomb_friction_nm: {value: 0.01, source: "assumed"}
  viscous_friction_nm_s_per_rad: {value: 1.0e-5, source: "assumed"}
  friction_velocity_rad_s: {value: 0.05, source: "assumed: tanh smoothing velocity at the motor"}
  bus_voltage_v: {value: 48.0, source: "assumed"}
  current_limit_a: {value: 20.0, source: "assumed"}
  current_kp_v_per_a: {value: 2.02, source: "assumed: PI current loop, about 2 kHz"}
  current_ki_v_per_a_s: {value: 4587.0, source: "assumed: PI current loop"}
inertia:
  winch2_kg_m2: {value: 1.5e-3, source: "assumed"}
  pulley_kg_m2: {value: 4.0e-3, source: "assumed: pulley#1/#2 each"}
  pitch_aggregate_kg_m2: {value: 0.05, source: "assumed: I_a about X"}
  link_mass_kg: {value: 4.0, source: "assumed: m_l"}
  link_com_m: {value: 0.16, source: "assumed: l_c"}
  link_ixx_kg_m2: {value: 0.1355, source: "assumed"}
  link_iyy_kg_m2: {value: 0.1355, source: "assumed"}
  link_izz_kg_m2: {value: 0.005, source: "assumed"}
  payload_kg: {value: 0.0, source: "DESIGN default m_L = 0 (Table 1: up to 10 kg)"}
  gravity_m_s2: {value: 9.81, source: "standard gravity (as used for the design k)"}
spring:
  attach_m: {value: 0.05, source: "assumed: a"}
  anchor_m: {value: 0.10, source: "assumed: b"}
  stiffness_n_per_m: {value: 1255.68, source: "assumed: design k = m_l g l_c/(a b)"}
  initial_tension_n: {value: 20.0, source: "assumed: F_i of the real spring"}
bearings:
  winch2_shaft_m: {value: 0.010, source: "assumed: d at the winches"}
  pulley_shaft_m: {value: 0.015, source: "assumed: d at the pulleys"}
  link_shaft_m: {value: 0.020, source: "assumed: d at the link axes"}
  coefficient: {value: 0.0358125, source: "Eq. 18: 35812.5 H d/(n r) with H = tau n -> 0.0358125 |tau| d/r"}
end_stops:
  stiffness_nm_per_rad: {value: 5000.0, source: "assumed: stiff end stop"}
  damping_nm_s_per_rad: {value: 20.0, source: "assumed"}
sensors:
  motor_counts_per_rev: {value: 1000.0, source: "Table 1: 0.11 mm tip resolution = l_o 2pi/(1000*18)"}
  link_encoders: {value: 1.0, source: "assumed: optional link encoders fitted"}
  link_counts_per_rev: {value: 65536.0, source: "assumed: 16-bit absolute link encoders"}
  current_noise_a: {value: 0.02, source: "assumed: current sensor noise (1 sigma)"}
  position_noise_rad: {value: 0.0, source: "assumed: encoders are noise-free apart from quantization"}
  sample_period_s: {value: 0.001, source: "assumed: 1 kHz"}
  latency_s: {value: 0.0, source: "assumed: no measurement latency unless sensor_delay is on"}
