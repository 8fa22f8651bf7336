"""Analysis engine on synthetic single-axis data (no ROS): metrics against hand-computed values,
whiteness band, effective sample size, hidden-effect recovery, the no-missing-effect verdict, user
effects loaded by path, requirements, the improve loop and the CLI on a CSV."""
from __future__ import annotations

import json
import textwrap

import numpy as np
import pytest

from shoulder_ros.analysis import metrics
from shoulder_ros.analysis.diagnose import NO_MISSING, diagnose, improve
from shoulder_ros.analysis.families import load_family
from shoulder_ros.analysis.single_axis import SingleAxisFamily, simulate_closed_loop

T = np.arange(0.0, 15.0, 1e-3)
REF = 0.1 * np.sin(2 * np.pi * 0.3 * T) + 0.03 * np.sin(2 * np.pi * 1.1 * T) + 0.01 * np.sin(2 * np.pi * 3.7 * T)
OPTS = {"id_filter_hz": 40.0}
BASE = {"inertia": {"mass_or_inertia": 5.0}, "viscous_friction": {"Fv": 10.0}, "offset": {"offset": 1.0}}
ROUGH = {"inertia": {"mass_or_inertia": 3.0}, "viscous_friction": {"Fv": 5.0}, "offset": {"offset": 0.0}}


def _record(effects, user=(), seed=0):
    truth = SingleAxisFamily(effects, options=OPTS, user_effects=user)
    return simulate_closed_loop(truth, T, REF, kp=2000.0, kv=100.0, force_noise_std=0.2,
                                position_quantum=1e-6, substeps=2, seed=seed)


# -- metrics -------------------------------------------------------------------------------------
def test_metrics_hand_computed():
    y = np.array([1.0, 2.0, 3.0, 4.0])
    yh = np.array([1.0, 2.0, 3.0, 2.0])
    # e = [0,0,0,2]; rms = 1; std(y) = sqrt(1.25); ||y - mean|| = sqrt(5); ||y|| = sqrt(30)
    assert metrics.nrmse(y, yh) == pytest.approx(1.0 / np.sqrt(1.25))
    assert metrics.fit_percent(y, yh) == pytest.approx(100 * (1 - 2 / np.sqrt(5)))
    assert metrics.relative_error(y, yh) == pytest.approx(2 / np.sqrt(30))
    assert metrics.nrmse(y, y) == 0.0
    # NaN samples are ignored
    assert metrics.nrmse(np.append(y, np.nan), np.append(yh, 5.0)) == pytest.approx(1.0 / np.sqrt(1.25))


def test_autocorrelation_and_cross_correlation_hand_computed():
    e = np.array([1.0, -1.0, 1.0, -1.0])
    rho = metrics.autocorrelation(e, 2)
    # biased estimator: rho_1 = sum e_t e_t-1 / sum e^2 = -3/4, rho_2 = 2/4
    assert rho == pytest.approx([1.0, -0.75, 0.5])
    u = np.roll(np.arange(8.0), 0)
    lags, r = metrics.cross_correlation(u.copy(), u, 1)
    assert r[lags == 0][0] == pytest.approx(1.0)


def test_whiteness_band_on_white_noise():
    rng = np.random.default_rng(3)
    inside = [metrics.whiteness(rng.standard_normal(5000), 100).fraction_inside for _ in range(20)]
    assert 0.92 <= np.mean(inside) <= 0.98
    # an AR(1) residual is not white
    e = np.zeros(5000)
    w = rng.standard_normal(5000)
    for k in range(1, 5000):
        e[k] = 0.8 * e[k - 1] + w[k]
    assert metrics.whiteness(e, 10).fraction_inside < 0.2 and not metrics.whiteness(e, 10).white


def test_effective_sample_size():
    rng = np.random.default_rng(4)
    n = 40000
    assert metrics.effective_sample_size(rng.standard_normal(n)) == pytest.approx(n, rel=0.1)
    a = 0.9
    e = np.zeros(n)
    w = rng.standard_normal(n)
    for k in range(1, n):
        e[k] = a * e[k - 1] + w[k]
    assert metrics.effective_sample_size(e) == pytest.approx(n * (1 - a) / (1 + a), rel=0.25)


# -- diagnosis on synthetic data ------------------------------------------------------------------
def test_hidden_coulomb_ranked_first_recovered_and_error_falls():
    rec = _record({**BASE, "coulomb_friction": {"Fc": 3.0}})
    res = improve(SingleAxisFamily(ROUGH, options=OPTS), rec, fit_base=True)
    first = res.diagnoses[0]
    assert first.verdict == "missing: coulomb_friction"
    assert first.candidates[0].effect == "coulomb_friction"
    fc = first.candidates[0].params[0]
    assert fc.name == "Fc" and fc.value == pytest.approx(3.0, rel=0.25)
    assert fc.ci_low < fc.value < fc.ci_high
    errs = [s["metrics"]["nrmse"] for s in res.steps]
    assert res.steps[1]["effect"] == "coulomb_friction"
    assert errs[1] < 0.5 * errs[0]
    assert res.diagnoses[-1].verdict == NO_MISSING


def test_hidden_offset_ranked_first():
    rec = _record({"inertia": {"mass_or_inertia": 5.0}, "viscous_friction": {"Fv": 10.0}, "offset": {"offset": 2.0}})
    d = diagnose(SingleAxisFamily({k: ROUGH[k] for k in ("inertia", "viscous_friction")}, options=OPTS), rec,
                 fit_base=True)
    assert d.verdict == "missing: offset"
    assert d.candidates[0].params[0].value == pytest.approx(2.0, rel=0.25)


def test_hidden_sensor_delay_ranked_first():
    rec = _record({**BASE, "sensor_delay": {"delay_s": 0.005}})
    d = diagnose(SingleAxisFamily(ROUGH, options=OPTS), rec, fit_base=True)
    assert d.verdict == "missing: sensor_delay"
    assert d.candidates[0].params[0].value == pytest.approx(0.005, rel=0.25)


def test_data_from_the_analyst_model_has_no_missing_effect():
    rec = _record(BASE, seed=1)
    d = diagnose(SingleAxisFamily(BASE, options=OPTS), rec, fit_base=True)
    assert d.verdict == NO_MISSING
    assert d.best is None
    assert all(not c.significant for c in d.candidates)
    # without the effective sample size every tiny gain would look like information
    assert d.base.n_eff < 0.2 * d.base.n


def test_requirement_absent_is_skipped_with_a_note():
    rec = _record(BASE, seed=2)
    d = diagnose(SingleAxisFamily(BASE, options=OPTS), rec, fit_base=False)
    st = next(c for c in d.candidates if c.effect == "stribeck_friction")
    assert st.status == "skipped" and "coulomb_friction" in st.note
    with pytest.raises(ValueError, match="requires"):
        SingleAxisFamily({**BASE, "stribeck_friction": {}})


def test_unidentifiable_pair_is_reported_with_its_excitation():
    rec = _record(BASE, seed=5)
    fam = SingleAxisFamily(BASE, options={**OPTS, "gravity_form": "prismatic"})
    d = diagnose(fam, rec, fit_base=True)
    g = next(c for c in d.candidates if c.effect == "gravity")
    assert not g.identifiable and "cannot be identified" in g.note and "load change" in g.note


USER_EFFECT = textwrap.dedent('''
    import numpy as np
    from shoulder_ros.analysis.family import EffectInfo, ParamSpec
    from shoulder_ros.analysis.single_axis import AxisEffect

    class Cogging(AxisEffect):
        """Position-periodic force of a permanent-magnet motor (user effect, outside the package)."""
        info = EffectInfo("cogging", (ParamSpec("amplitude", 0.5, 0.0, 50.0, "N"),
                                      ParamSpec("period", 0.02, 1e-4, 1.0, "m", fit=False)),
                          signature="sin(2 pi q / period)", reveal="slow constant-speed moves", builtin=False)

        def force(self, q, v, p, **kw):
            return p["amplitude"] * np.sin(2 * np.pi * np.asarray(q) / p["period"])
''')


def test_user_effect_loaded_by_path_and_ranked(tmp_path):
    path = tmp_path / "cogging_effect.py"
    path.write_text(USER_EFFECT)
    cfg = tmp_path / "model.yaml"
    cfg.write_text("model: single_axis\noptions: {id_filter_hz: 40.0}\neffects:\n"
                   "  inertia: {mass_or_inertia: 3.0}\n  viscous_friction: {Fv: 5.0}\n  offset: {offset: 0.0}\n"
                   "user_effects: [cogging_effect.py]\n")
    fam = load_family(cfg)
    assert "cogging" in fam.library() and not fam.library()["cogging"].builtin
    cls = type(fam._instances["cogging"])
    rec = _record({**BASE, "cogging": {"amplitude": 2.0, "period": 0.02}}, user=[cls], seed=6)
    d = diagnose(fam, rec, fit_base=True)
    assert d.verdict == "missing: cogging"
    assert d.candidates[0].params[0].value == pytest.approx(2.0, rel=0.25)
    assert fam.to_config()["user_effects"] == [str(path.resolve())]


def test_cli_improve_on_csv(tmp_path):
    bag_io = pytest.importorskip("shoulder_ros.io.bag_io")
    from shoulder_ros.analysis.cli import main

    rec = _record({**BASE, "coulomb_friction": {"Fc": 3.0}}, seed=7)
    csv = tmp_path / "rec.csv"
    bag_io.write_csv(rec, csv)
    cfg = tmp_path / "m.yaml"
    cfg.write_text("model: single_axis\noptions: {id_filter_hz: 40.0}\neffects: [inertia, viscous_friction, offset]\n")
    out_json, out_model = tmp_path / "r.json", tmp_path / "improved.yaml"
    assert main(["improve", str(csv), "--model", str(cfg), "--fit", "--json", str(out_json),
                 "--out-model", str(out_model), "--quiet"]) == 0
    res = json.loads(out_json.read_text())
    assert res["verdict"] == NO_MISSING
    assert res["steps"][1]["effect"] == "coulomb_friction"
    assert res["metrics"]["after"]["nrmse"] < res["metrics"]["before"]["nrmse"]
    assert {"effect", "explained_fraction", "delta_bic", "params"} <= set(res["first_ranking"][0])
    assert "coulomb_friction" in load_family(out_model).effects()
    assert main(["diagnose", str(csv), "--model", str(cfg), "--fit", "--json", str(out_json), "--quiet"]) == 0
    assert json.loads(out_json.read_text())["verdict"] == "missing: coulomb_friction"


# -- significance and search helpers ----------------------------------------------------------------
def test_block_consistency_rejects_a_few_windows_and_accepts_a_skewed_real_gain():
    from types import SimpleNamespace

    from shoulder_ros.analysis.identify import Scorer
    rng = np.random.default_rng(3)
    nb, per = 40, 50
    blocks = np.repeat(np.arange(nb), per)
    fake = SimpleNamespace(blocks=blocks)
    base = rng.standard_normal(nb * per)
    # spurious: one window's error removed, every other window a little worse
    spur = base * 1.02
    spur[:per] = 0.1 * base[:per]
    t, p, n = Scorer.block_consistency(fake, base, spur)
    assert n == nb and t < 1.7 and p > 0.5, (t, p)
    # real but skewed: every window better, by very different amounts (a few strongly excited)
    gain = np.repeat(rng.lognormal(0.0, 2.0, nb), per)
    real = base / np.sqrt(1.0 + gain)
    t, p, _ = Scorer.block_consistency(fake, base, real)
    assert p < 1e-6, (t, p)


def test_plateau_of_a_screened_table():
    from shoulder_ros.analysis.diagnose import _plateau
    # rss flat from 16.3 V up (a saturation limit never reached), higher below
    table = [(6.0, 5719.5), (11.0, 34.9), (14.0, 1.69), (15.5, 1.464), (16.3, 1.462), (18.0, 1.462),
             (31.0, 1.462), (1000.0, 1.462)]
    assert _plateau(table, 1.462) == (15.5, 1000.0)  # the edge lies between 15.5 and 16.3
    assert _plateau(table[:-1] + [(1000.0, 1.5)], 1.462) == (15.5, 1000.0)
    # a proper minimum has no plateau
    assert _plateau([(1.0, 3.0), (2.0, 1.0), (3.0, 2.0)], 1.0) is None
