"""Excitation trajectories: analytic velocities, band, seeds, limits, rest at the ends."""
import math

import numpy as np
import pytest

from shoulder_ros.control.excitation import EXCITATIONS, Multisine, make_excitation

LIM = math.radians(65)


@pytest.mark.parametrize("name", sorted(EXCITATIONS))
@pytest.mark.parametrize("axis", ["pitch", "yaw", "both"])
def test_velocity_is_the_derivative_and_ends_at_rest(name, axis):
    ex = make_excitation(name, axis=axis, duration_s=12.0)
    t = np.linspace(0, ex.duration_s, 120001)
    pos, vel = ex(t)
    assert pos.shape == (t.size, 2)
    num = np.gradient(pos, t, axis=0)
    assert np.abs(num - vel).max() < 2e-3 * max(1.0, np.abs(vel).max())
    assert np.abs(vel[0]).max() < 1e-6 and np.abs(vel[-1]).max() < 1e-6
    assert pos[0] == pytest.approx([0, 0], abs=1e-9) and pos[-1] == pytest.approx([0, 0], abs=1e-9)
    other = {"pitch": 1, "yaw": 0}.get(axis)
    if other is not None:
        assert np.all(pos[:, other] == 0.0)
    ex.check_limits(LIM)


def test_multisine_band_seed_and_peak():
    a = Multisine(amplitude_rad=0.2, duration_s=10.0, f_min_hz=0.5, f_max_hz=3.0, seed=3, fade_s=0.0)
    b = Multisine(amplitude_rad=0.2, duration_s=10.0, f_min_hz=0.5, f_max_hz=3.0, seed=3, fade_s=0.0)
    c = Multisine(amplitude_rad=0.2, duration_s=10.0, f_min_hz=0.5, f_max_hz=3.0, seed=4, fade_s=0.0)
    t = np.arange(0, 10.0, 1e-3)
    pa, pb, pc = a(t)[0][:, 0], b(t)[0][:, 0], c(t)[0][:, 0]
    assert np.array_equal(pa, pb) and not np.allclose(pa, pc)
    assert np.abs(pa).max() == pytest.approx(0.2, rel=1e-3)
    spec = np.abs(np.fft.rfft(pa))
    f = np.fft.rfftfreq(t.size, 1e-3)
    inband = (f >= 0.5 - 1e-9) & (f <= 3.0 + 1e-9)
    assert spec[~inband].max() < 1e-6 * spec[inband].max()
    both = Multisine(duration_s=10.0, f_min_hz=0.5, f_max_hz=3.0, axis="both")
    fr = both.frequencies_hz
    assert not set(np.round(fr[0], 6)) & set(np.round(fr[1], 6))


def test_limits_and_bad_parameters_raise():
    with pytest.raises(ValueError):
        make_excitation("pitch_excursion", amplitude_rad=math.radians(70)).check_limits(LIM)
    with pytest.raises(ValueError):
        make_excitation("nope")
    with pytest.raises(ValueError):
        make_excitation("chirp", bogus=1)
    with pytest.raises(ValueError):
        make_excitation("multisine", axis="roll")


@pytest.mark.parametrize("name", ["multisine", "chirp", "sweep"])
@pytest.mark.parametrize("axis", ["pitch", "both"])
def test_one_sample_path_equals_the_array_path(name, axis):
    # the per-tick (scalar) evaluation has its own fast path; it must give the array values,
    # including inside both fades and outside [0, duration]
    kw = {"multisine": {"f_min_hz": 0.2, "f_max_hz": 3.0, "seed": 3}, "chirp": {"f_min_hz": 0.2, "f_max_hz": 3.0},
          "sweep": {}}[name]
    e = make_excitation(name, amplitude_rad=math.radians(7.0), duration_s=12.0, axis=axis, **kw)
    ts = np.concatenate([np.linspace(-0.5, 12.5, 1301), [0.0, 0.5, 1.0, 11.0, 11.5, 12.0]])
    pos, vel = e(ts)
    for i, t in enumerate(ts):
        p1, v1 = e(float(t))
        assert p1.shape == (2,) and v1.shape == (2,)
        np.testing.assert_allclose(p1, pos[i], rtol=0, atol=1e-12)
        np.testing.assert_allclose(v1, vel[i], rtol=0, atol=1e-11)
