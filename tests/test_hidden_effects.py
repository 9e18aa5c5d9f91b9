"""Diagnosis on drives with one hidden effect names it; controls give ``none``.

Each case is a 10 Hz phone drive over the paper's bump simulated with an effect
the scenario does not mention (and a vehicle slightly off the scenario's); the
diagnosis sees only the drive, the Table 3 vehicle and the road. The full set
(several magnitudes and speeds) runs in ``bench/bench_hidden_effects.py``, its
hit rate is in docs/hidden_effects.md.
"""

import pytest

from halfcar import VehicleParams
from halfcar.diagnose import diagnose
from halfcar.road import ParabolicBump
from halfcar.validation import hidden_cases, make_drive

KNOWN_MISSES = {
    # Braking from the start of the recording puts a constant on accel_x, as a tilted phone
    # does; the base calibration then misaligns the bump (the speed falls through it) and the
    # braking refit does not recover. See docs/hidden_effects.md.
    "braking_pitch": "braking is diagnosed as sensor_tilt (alignment of a decelerating drive)",
}


def _case_params():
    for c in hidden_cases():
        marks = ([pytest.mark.xfail(strict=True, reason=KNOWN_MISSES[c.name])]
                 if c.name in KNOWN_MISSES else [])
        yield pytest.param(c, id=c.name, marks=marks)


@pytest.mark.parametrize("case", list(_case_params()))
def test_diagnosis_names_the_hidden_effect_and_the_error_falls(case):
    drive = make_drive(case, seed=11)
    d = diagnose(drive, VehicleParams(), ParabolicBump(), evidence=False)
    assert d.verdict == case.expected, "\n".join(d.summary)
    if case.effect is None:
        # Calibration alone explains the drive: the residual is noise.
        assert d.noise_consistent, d.reduced_chi2
        return
    top = d.top
    assert top.name == case.effect and top.result is not None
    assert top.result.chi2 < d.base.chi2
    assert top.fit_percent_mean > d.to_dict()["base"]["fit_percent_mean"]
