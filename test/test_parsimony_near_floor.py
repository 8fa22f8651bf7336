"""Of two candidates that both take the held-out error near the floor, the one with fewer
parameters is chosen (red-team case: a delay + Coulomb truth at magnitudes and a seed not in the
suite).

Truth: nominal + sensor_delay 2.2 ms + motor_friction 0.015 N m (10 s identification, seed 23);
analyst: nominal + the delay (the first improve step). The symmetric Coulomb friction left 0.6 %
of the base model's held-out error, the four-parameter direction-dependent friction 0.3 % (a few
windows re-set on a velocity reversal): 2x apart, outside the 1.25x ratio, so the directional one
was added (then a spurious 1e-4 rad backlash). The bigger model's extra parameters bought 0.3 % of
the base error, less than the 5 % any effect must gain held out to be added: equivalent, and the
simpler one is chosen.
"""
from __future__ import annotations

from shoulder_ros.analysis.diagnose import diagnose
from shoulder_ros.analysis.shoulder_family import ShoulderFamily
from shoulder_ros.analysis.virtual_experiment import run_experiment, to_recording
from shoulder_ros.model import load_model


def test_symmetric_coulomb_chosen_over_directional_when_both_reach_the_floor():
    nominal = load_model("nominal")
    with_delay = nominal.added("sensor_delay", {"delay_s": 0.0022})
    truth = with_delay.added("motor_friction", {"coulomb_friction_nm": 0.015})
    rec = to_recording(run_experiment(truth, "identification", 10.0, 23))
    d = diagnose(ShoulderFamily(with_delay), rec, refit=["sensor_delay"], with_clues=False)
    by = {c.effect: c for c in d.candidates}
    # both explain nearly all of it held out (the premise of the case)
    assert by["motor_friction"].heldout_gain > 0.95 and by["motor_directional_friction"].heldout_gain > 0.95
    assert d.verdict == "missing: motor_friction", (d.verdict, [(c.effect, c.heldout_gain) for c in d.candidates[:3]])
    est = {p.name: p.value for p in by["motor_friction"].params}["coulomb_friction_nm"]
    assert abs(est - 0.015) < 0.05 * 0.015, est
