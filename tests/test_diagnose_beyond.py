"""Beyond the library (issue 18, items 3 and 5): the rung of the ladder, the rule between
"<effect> (partly)" and "not a library effect", and the probe step's output.

On scored fakes, as tests/test_diagnose_ladder.py (no simulation): the generic probe's fit
and the residual description are stood in for, so each rule is tested alone. The numbers
are those of real drives (the last session's out-of-library drives and the held-out set's
partly verdicts, docs/diagnose.md).
"""

import math
from types import SimpleNamespace

import pytest
from test_diagnose_ladder import SETUP, _base, _cand

from halfcar.analysis import diagnose as dg
from halfcar.analysis import residual_description as rd


def test_every_rung_of_the_ladder_has_its_kind():
    kinds = {
        "effect": dg._conclude(_base(5.0), [_cand("coulomb_friction", -300, 1.05)], SETUP, 10),
        "partly": dg._conclude(_base(20.0), [_cand("damper_asymmetry", -500, 9.0)], SETUP, 10),
        "ambiguous": dg._conclude(_base(3.0), [_cand("tire_enveloping", -100, 1.1),
                                               _cand("tire_damping", -99.5, 1.1)], SETUP, 10),
        "unexplained": dg._conclude(_base(9.4), [_cand("braking_pitch", -53, 9.3,
                                                       rejected=["x"])], SETUP, 10),
        "none": dg._conclude(_base(1.05), [_cand("sensor_tilt", 5, 1.04, rejected=["x"])],
                             SETUP, 10),
        "refusal": dg._conclude(_base(35.0, fit=7.0),
                                [_cand("tire_enveloping", -200, 30.0, fit=9.0)], SETUP, 10),
    }
    for kind, d in kinds.items():
        assert d.verdict_kind == kind and d.to_dict()["verdict_kind"] == kind
    # the share of the base's excess the named effect removes: (20 - 9) / (20 - 1)
    assert kinds["partly"].explained_share == pytest.approx(11 / 19)
    assert kinds["effect"].explained_share == pytest.approx((5 - 1.05) / 4)


@pytest.mark.parametrize("base, lib, probe, gain, passes, equiv, outside", [
    # a digressive damper: friction leaves 1.98 of 6.39, a damper curve reaches the noise
    (6.39, 1.98, 1.05, -900.0, True, False, True),
    # the same, but the probe's fit is a shape the library has (knee at its bound)
    (6.39, 1.98, 1.05, -900.0, True, True, False),
    # ... or the probe fails the diagnosis' gates
    (6.39, 1.98, 1.05, -900.0, False, False, False),
    # a bump stop: the library's best removes 55 % and leaves 37 (6x the noise RMS)
    (80.7, 37.2, 60.0, 400.0, True, False, True),
    # ... or 66 % and leaves 13.5 (its 10 Hz drive)
    (37.4, 13.5, 12.5, -400.0, False, False, True),
    # the held-out R=3 asymmetry: 4.66 -> 2.33 (91 %), a damper curve no better
    (4.66, 2.33, 2.20, -30.0, True, False, False),
    # the held-out braking drive: 491 -> 2.14, no probe fitted
    (491.0, 2.14, None, None, False, False, False),
    # removes half, but what is left is near the noise: partly, not outside
    (5.0, 3.0, None, None, False, False, False),
])
def test_the_rule_between_partly_and_not_a_library_effect(base, lib, probe, gain, passes,
                                                          equiv, outside):
    got, why = dg.beyond_library(base, lib, probe, gain, passes, equiv)
    assert got is outside, why


def _probe(name, red, dbic, params, rejected=()):
    c = _cand(name, dbic, red, rejected=rejected)
    c.parameters = params
    return c


CURVE = {"r_compression": {"value": 0.35, "std_error": 0.03, "unit": "1"},
         "r_rebound": {"value": 0.3, "std_error": 0.03, "unit": "1"},
         "v_knee": {"value": 0.08, "std_error": 0.01, "unit": "m/s"}}
DESCRIPTION = {"text": ["channel: 80 % of the excess is in the vertical acceleration "
                        "(accel_z)"], "channel": {"channel": "accel_z"}}


def _with_context(d, base):
    base.drives = [SimpleNamespace()]
    d.context = dg._ProbeContext(base, SETUP)
    return d


def test_a_generic_probe_that_explains_much_more_makes_it_not_a_library_effect(monkeypatch):
    base = _base(6.39)
    d = _with_context(dg._conclude(base, [_cand("coulomb_friction", -461, 1.98)], SETUP, 10),
                      base)
    assert d.verdict_kind == "partly"
    monkeypatch.setattr(dg, "_probe_candidates",
                        lambda b, s, names: [_probe("damper_curve", 1.05, -1500, CURVE)])
    monkeypatch.setattr(rd, "describe_residual", lambda *a: DESCRIPTION)
    dg.probe_beyond_library(d)
    assert (d.verdict, d.verdict_kind, d.effect, d.closest) == (
        "outside_library", "outside_library", None, "coulomb_friction")
    assert d.adequate is False and d.named == []  # the lab adds nothing
    share = (6.39 - 1.98) / 5.39
    assert dg.verdict_text(d) == (f"not a library effect (closest: coulomb_friction, explains "
                                  f"{100 * share:.0f} % of the excess)")
    out = d.to_dict()
    assert out["probe"]["effect"] == "damper_curve"
    assert out["probe"]["explained_share"] == pytest.approx((6.39 - 1.05) / 5.39)
    assert "65 % lower than linear in compression" in out["probe"]["describes"]
    assert "digressive" in out["probe"]["describes"]
    assert out["residual_description"] == DESCRIPTION
    text = "\n".join(d.summary)
    assert "not a library effect" in text and "what the base model misses" in text


def test_a_library_effect_no_probe_beats_stays_partly_with_its_residual_described(monkeypatch):
    base = _base(4.66)
    d = _with_context(dg._conclude(base, [_cand("damper_asymmetry", -130, 2.33)], SETUP, 10),
                      base)
    mode = {"mass": {"value": 30.0, "std_error": 9.0, "unit": "kg"},
            "freq": {"value": 9.1, "std_error": 0.4, "unit": "Hz"},
            "zeta": {"value": 0.2, "std_error": 0.05, "unit": "1"},
            "x": {"value": -0.6, "std_error": 0.2, "unit": "m"}}
    monkeypatch.setattr(dg, "_probe_candidates",
                        lambda b, s, names: [_probe("mounted_mass", 2.25, -140, mode)])
    monkeypatch.setattr(rd, "describe_residual", lambda *a: DESCRIPTION)
    dg.probe_beyond_library(d)
    assert (d.verdict, d.verdict_kind, d.effect) == ("damper_asymmetry", "partly",
                                                     "damper_asymmetry")
    assert dg.verdict_text(d) == "damper_asymmetry (partly)"
    assert "an extra mode at 9.10" in d.probe["describes"]
    assert "0.60 m behind the CG" in d.probe["describes"]
    assert d.residual_description == DESCRIPTION
    assert "what remains after damper_asymmetry" in "\n".join(d.summary)


def test_no_probe_runs_when_the_library_is_enough(monkeypatch):
    base = _base(5.0)
    d = _with_context(dg._conclude(base, [_cand("coulomb_friction", -300, 1.05)], SETUP, 10),
                      base)

    def boom(*a):
        raise AssertionError("a probe ran on an adequate verdict")

    monkeypatch.setattr(dg, "_probe_candidates", boom)
    dg.probe_beyond_library(d)
    assert d.probe is None and d.residual_description is None
    assert d.verdict_kind == "effect"


def test_unexplained_with_a_probe_that_passes_is_outside_the_library(monkeypatch):
    base = _base(9.4)
    d = _with_context(dg._conclude(base, [_cand("braking_pitch", -53, 9.3, rejected=["x"])],
                                   SETUP, 10), base)
    monkeypatch.setattr(dg, "_probe_candidates",
                        lambda b, s, names: [_probe("damper_curve", 1.3, -800, CURVE)])
    monkeypatch.setattr(rd, "describe_residual", lambda *a: DESCRIPTION)
    dg.probe_beyond_library(d)
    assert d.verdict_kind == "outside_library" and d.closest == "braking_pitch"
    assert math.isfinite(d.explained_share) and d.explained_share < 0.05


def test_a_probe_that_diverges_fails_alone_not_the_diagnosis(monkeypatch):
    # a stiff mount the force step does not resolve diverges (FloatingPointError): the probe
    # is then absent, the library's verdict stands
    base = _base(6.39)
    d = _with_context(dg._conclude(base, [_cand("coulomb_friction", -461, 1.98)], SETUP, 10),
                      base)

    def diverge(*a, **k):
        raise FloatingPointError("simulate_effects: the integration diverged")

    monkeypatch.setattr(dg, "best_start", diverge)
    monkeypatch.setattr(dg, "bic", lambda rss, k: 0.0)
    monkeypatch.setattr(dg, "_rss_result", lambda drives, fit: {})
    monkeypatch.setattr(rd, "describe_residual", lambda *a: DESCRIPTION)
    dg.probe_beyond_library(d)
    assert d.probe is None and d.verdict_kind == "partly" and d.effect == "coulomb_friction"
    assert d.residual_description == DESCRIPTION


def test_the_report_and_the_json_carry_the_verdict_beyond_the_library(monkeypatch):
    from halfcar.reports.lab_report import diagnosis_json, diagnosis_markdown

    base = _base(6.39)
    d = _with_context(dg._conclude(base, [_cand("coulomb_friction", -461, 1.98)], SETUP, 10),
                      base)
    monkeypatch.setattr(dg, "_probe_candidates",
                        lambda b, s, names: [_probe("damper_curve", 1.05, -1500, CURVE)])
    monkeypatch.setattr(rd, "describe_residual", lambda *a: DESCRIPTION)
    dg.probe_beyond_library(d)
    md = "\n".join(diagnosis_markdown(d))
    assert "What remains, in physical terms" in md and "not a library effect" in md
    assert "a generic probe leaves 1.05" in md  # the rule's reason
    out = diagnosis_json(d)
    assert out["verdict"] == "outside_library" and out["closest"] == "coulomb_friction"
