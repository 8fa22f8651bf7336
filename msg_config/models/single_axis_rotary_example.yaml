# Example single-axis model of a rotary joint (rad, N m): inertia, viscous and Coulomb friction
# (smoothed), gravity m g l sin(q) with q from the hanging-down vertical, and a 2 ms sensor delay.
# User-written effects (AxisEffect subclasses in files outside the package) load by path:
#   user_effects: [my_effects/cogging.py]    (relative to this file) or `--effect path.py` on the CLI
model: single_axis
axis: axis
options:
  id_filter_hz: 20.0
  gravity_form: rotary
  input_hold: zoh
effects:
  inertia: {mass_or_inertia: 0.05}          # kg m^2
  viscous_friction: {Fv: 0.01}              # N m s/rad
  coulomb_friction: {Fc: 0.2, v_s: 0.01}    # N m, rad/s
  gravity: {mgl: 1.5}                       # N m
  sensor_delay: {delay_s: 0.002}            # s
