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


@pytest.mark.parametrize("case", hidden_cases(), ids=lambda c: c.name)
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
