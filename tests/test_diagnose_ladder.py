"""The diagnosis' verdict ladder and its evidence rules (docs/diagnose.md, issue 18).

The rules are tested on scored fakes (no simulation: each rule alone, fast); one real
diagnosis drives the base fit into a poor optimum and shows the verdict does not change.
"""

import math
from types import SimpleNamespace

import numpy as np
import pytest
from hidden_cases import hidden_cases, make_drive

from halfcar import VehicleParams
from halfcar.analysis import diagnose as dg
from halfcar.calibration.criterion import WEIGHT_TEMPERATURE
from halfcar.effects import get_effect
from halfcar.roads.profiles import ParabolicBump

N = 900
CELL = (0, "accel_z", "front-axle event")


def _score(red, fit=80.0, excess=None, white=None, tau=1.0):
    chi2 = red * N
    ex = (red - 1.0) * 100 if excess is None else excess
    return dg._Score(chi2, 5, N, 0.0, red, tau, max(red, 1.0) * tau,
                     {"accel_z": fit}, {CELL: (100, 100 + ex)}, (CELL, ex),
                     red < 1.3 if white is None else white)


def _base(red, fit=60.0):
    fit_res = SimpleNamespace(chi2=red * N, names=["kfs"] * 5, nuisance=[{"t_bump": 1.0}],
                              vehicle=VehicleParams(), specs=[], values=[])
    return dg._Base(fit_res, [], ParabolicBump(), _score(red, fit), 100, 1.25)


def _cand(name, dbic, red, fit=80.0, rejected=(), excess=None):
    c = dg.Candidate(name, {}, red * N, 7, 0.0, dbic, {"accel_z": fit}, fit,
                     result=SimpleNamespace())
    c.score, c.reduced_chi2, c.rejected = _score(red, fit, excess), red, list(rejected)
    return c


SETUP = dg._Setup([], (), None, 200.0, None, None, N, lambda m: None)


def test_an_effect_that_reaches_the_noise_is_named_adequate():
    d = dg._conclude(_base(5.0), [_cand("coulomb_friction", -300, 1.05)], SETUP, 10.0)
    assert (d.verdict, d.effect, d.partly, d.adequate) == ("coulomb_friction",
                                                           "coulomb_friction", False, True)
    assert d.remaining_reduced_chi2 == pytest.approx(1.05)
    # the calibrated weight of dBIC -300 against `none` (criterion.WEIGHT_TEMPERATURE)
    assert d.probabilities["coulomb_friction"] == pytest.approx(
        1 / (1 + math.exp(-300 / (2 * WEIGHT_TEMPERATURE))))
    assert "(larger than sensor noise)" not in dg.summarize(d)[1]


def test_an_effect_that_leaves_n_times_the_noise_is_partly_and_says_where():
    d = dg._conclude(_base(20.0), [_cand("damper_asymmetry", -500, 9.0, excess=800)], SETUP,
                     10.0)
    assert d.effect == "damper_asymmetry" and d.partly and not d.adequate
    assert d.remaining_noise_ratio == pytest.approx(3.0)
    text = "\n".join(dg.summarize(d))
    assert "3.0x the sensor noise" in text and "accel_z in the front-axle event" in text
    assert "reduced chi-square 20.00 -> 9.00 (larger than sensor noise)" in text
    assert dg.verdict_text(d) == "damper_asymmetry (partly)"


def test_two_candidates_within_the_stated_margin_are_ambiguous_and_both_named():
    ranked = [_cand("tire_enveloping", -100, 1.1), _cand("tire_damping", -100 + dg.AMBIGUITY / 2,
                                                         1.1)]
    d = dg._conclude(_base(3.0), ranked, SETUP, 10.0)
    assert d.verdict == "ambiguous" and d.effect is None
    assert d.ambiguous == ["tire_enveloping", "tire_damping"]
    assert "tire_enveloping" in dg.summarize(d)[1] and "tire_damping" in dg.summarize(d)[1]
    # beyond the margin the better one is named
    ranked[1].delta_bic = -100 + 2 * dg.AMBIGUITY
    assert dg._conclude(_base(3.0), ranked, SETUP, 10.0).verdict == "tire_enveloping"


def test_nothing_helps_far_above_the_noise_is_unexplained_and_near_it_none():
    rej = ["its parameters are within 2 standard errors of the effect switched off"]
    d = dg._conclude(_base(9.4), [_cand("braking_pitch", -53, 9.3, rejected=rej)], SETUP, 10.0)
    assert d.verdict == "unexplained" and d.effect is None and not d.adequate
    assert "within 2 standard errors" in "\n".join(dg.summarize(d))
    d = dg._conclude(_base(1.05), [_cand("sensor_tilt", 5, 1.04, rejected=["dBIC"])], SETUP,
                     10.0)
    assert d.verdict == "none" and d.noise_consistent


def test_a_model_that_explains_too_little_names_no_effect():
    # issue 21: a real drive whose base fit explains 7 % (reduced chi2 35) named an effect
    d = dg._conclude(_base(35.0, fit=7.0), [_cand("tire_enveloping", -200, 30.0, fit=9.0)],
                     SETUP, 10.0)
    assert d.verdict == "unexplained" and d.effect is None and d.refused
    assert "explains too little" in dg.verdict_text(d)
    out = d.to_dict()
    assert out["adequate"] is False and out["remaining_reduced_chi2"] == pytest.approx(35.0)


def test_an_effect_at_its_off_value_or_away_from_the_residual_is_rejected():
    eff = get_effect("braking_pitch")
    b = _base(93.0, fit=29.0)
    c = _cand("braking_pitch", math.nan, 1.2)
    c.chi2 = 1.2 * N
    c.parameters = {"decel": {"value": 4.5e-5, "std_error": 0.01, "unit": "m/s^2"},
                    "h_cg": {"value": 0.0024, "std_error": 2.29, "unit": "m"}}
    dg._judge_candidate(c, eff, b)
    assert c.delta_bic < -dg.THRESHOLD  # the criterion alone would name it ...
    assert any("standard errors" in r for r in c.rejected)  # ... its parameters do not
    c.parameters["decel"] = {"value": 2.0, "std_error": 0.05, "unit": "m/s^2"}
    dg._judge_candidate(c, eff, b)
    assert c.rejected == []
    # a gain elsewhere than where the base residual is
    c.score.cells = {CELL: (100, b.score.cells[CELL][1] - 0.01 * b.score.worst[1])}
    dg._judge_candidate(c, eff, b)
    assert any("where the base residual is" in r for r in c.rejected)


def test_a_base_fit_in_a_poor_optimum_does_not_change_the_verdict(monkeypatch):
    """The issue's noise-only drive: the base stopped far from its optimum and a candidate's
    refit escaped it (braking at its off value "won"). Here the base fits get a budget too
    small to leave a start far off (kfs x 1.6, bf x 0.5); the candidates' refits do not."""
    case = next(c for c in hidden_cases() if c.name == "noise_only")
    drive = make_drive(case, seed=3)
    real = dg.calibrate

    def starved(*a, **kw):
        if kw.get("max_evaluations") == 4000:  # the base model's two fits only
            kw["max_evaluations"] = 12
        return real(*a, **kw)

    monkeypatch.setattr(dg, "calibrate", starved)
    start = VehicleParams().replace(kfs=1.6 * VehicleParams().kfs, bf=0.5 * VehicleParams().bf)
    d = dg.diagnose(drive, start, ParabolicBump(), candidates=["braking_pitch", "sensor_tilt"],
                    evidence=False, second=False)
    assert d.verdict == "none", "\n".join(d.summary)
    assert d.restarted_from is not None  # the base was refitted from a candidate's fit
    refitted = [c for c in d.ranked if c.result is not None]
    assert refitted and all(c.chi2 > d.base.chi2 - 2 * np.log(d.n) for c in refitted)


def test_partly_is_never_adequate_even_under_a_loose_noise_limit():
    # a short drive: the F limit of "consistent with noise" (2.4) above NEAR_NOISE
    b = _base(6.0)
    b = dg._Base(b.fit, [], ParabolicBump(), _score(6.0, white=True), 100, 2.4)
    friction = _cand("coulomb_friction", -80, 1.9)
    friction.score = _score(1.9, white=True)
    d = dg._conclude(b, [friction], SETUP, 10.0)
    assert d.effect == "coulomb_friction" and d.partly and d.adequate is False


def test_a_candidate_the_gates_refuse_gets_no_probability():
    # a refit that only escaped the base's minimum: a large dBIC, refused by the gates
    refused = _cand("braking_pitch", -600, 1.0, rejected=["z_off"])
    named = _cand("coulomb_friction", -40, 1.05)
    d = dg._conclude(_base(5.0), [refused, named], SETUP, 10.0)
    assert d.effect == "coulomb_friction"
    assert math.isnan(d.probabilities.get("braking_pitch", math.nan))
    assert math.isnan(refused.probability)
    assert d.probabilities["coulomb_friction"] == pytest.approx(
        1 / (1 + math.exp(-40 / (2 * WEIGHT_TEMPERATURE))))
    assert sum(d.probabilities.values()) == pytest.approx(1.0)


def test_a_fitted_cutoff_below_the_wheel_hop_is_said_to_stand_in_for_tyre_effects():
    """Held-out drive tyre damping (3000 N s/m, 6 m/s, 10 Hz, cutoff unknown): the base fit
    takes a 12 Hz low-pass and reaches the noise (reduced chi-square 1.07); the true effect
    seen through the true 20 Hz low-pass fits no better (248 against 240). `none` is then
    the fit's answer, and the doubt is said: the low-pass damps the hop as tyre damping does."""
    car = VehicleParams()
    # the axle hop of Table 3's car, uncoupled: sqrt((k_s + k_t) / m_axle) / 2 pi
    hop = min(np.sqrt((car.kfs + car.kft) / car.m1), np.sqrt((car.krs + car.krt) / car.m2))
    hop /= 2 * np.pi
    names = ["tire_damping", "coulomb_friction", "tire_enveloping"]

    def fit(**nu):
        return SimpleNamespace(vehicle=car, nuisance=[{"t_bump": 1.0, **nu}])

    low = dg.cutoff_confounds(fit(sensor_cutoff=0.75 * hop), names)
    assert low["effects"] == ["tire_damping", "tire_enveloping"]
    assert low["wheel_hop_hz"] == pytest.approx(hop, rel=0.05)
    assert dg.cutoff_confounds(fit(sensor_cutoff=1.3 * hop), names) is None
    assert dg.cutoff_confounds(fit(), names) is None  # the chain was stated: no cutoff fitted
    assert dg.cutoff_confounds(fit(sensor_cutoff=0.75 * hop), ["coulomb_friction"]) is None
