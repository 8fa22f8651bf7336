model: shoulder
name: nominal
description: >
  Rigid transmission (ideal 3:1 stages and differential), rotor inertia reflected, gravity, ideal
  counterbalance (spring with zero initial tension), ideal current-mode drive. End stops are kept:
  they only act at the +-65 deg limits (the real robot has them).
effects:
  rotor_inertia: {}
  joint_limits: {}
