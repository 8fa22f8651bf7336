# EMPS (Janot, Gautier, Brunot 2019) analyst's starting model: inertia + viscous friction + offset,
# rough initial values. `shoulder-analyze improve --fit` should find the missing Coulomb friction.
model: single_axis
axis: axis
options:
  id_filter_hz: 20.0      # zero-phase Butterworth low-pass for q', q'' and the force (parallel filtering)
  filter_order: 4
  input_hold: none        # the published method (no half-sample ZOH shift; 'zoh' gives 4.23 % instead of 4.15 %)
  gravity_form: prismatic # the EMPS axis is horizontal; a vertical prismatic axis's weight equals an offset
effects:
  inertia: {mass_or_inertia: 50.0}     # kg
  viscous_friction: {Fv: 100.0}        # N s/m
  offset: {offset: 0.0}                # N
