"""Diagnosis on drives with one hidden effect names it; controls give ``none``.

Each case is a 10 Hz phone drive over the paper's bump simulated with an effect
the scenario does not mention (and a vehicle slightly off the scenario's); the
diagnosis sees only the drive, the Table 3 vehicle and the road. Every drive goes
through a phone's sensor chain (2nd-order 20 Hz low-pass, stamp latency) that the
diagnosis is not told (its cutoff is fitted), except where a case says the chain is
known (tyre damping at 10 Hz, which an unknown low-pass absorbs). The full set
(several magnitudes and speeds) runs in ``bench/bench_hidden_effects.py``, its
hit rate is in docs/hidden_effects.md.
"""

import pytest
from hidden_cases import diagnosis_sensor, hidden_cases, make_drive

from halfcar import VehicleParams
from halfcar.analysis.diagnose import diagnose
from halfcar.roads.profiles import ParabolicBump


@pytest.mark.parametrize("case", hidden_cases(), ids=lambda c: c.name)
def test_diagnosis_names_the_hidden_effect_and_the_error_falls(case):
    drive = make_drive(case, seed=11)  # through the phone's sensor chain (PHONE_SENSOR)
    d = diagnose(drive, VehicleParams(), ParabolicBump(), evidence=False,
                 sensor=diagnosis_sensor(case))
    assert d.verdict == case.expected, "\n".join(d.summary)
    if case.effect is None:
        # Calibration alone explains the drive: the residual is noise.
        assert d.noise_consistent, d.reduced_chi2
        return
    top = d.top
    assert top.name == case.effect and top.result is not None
    assert top.result.chi2 < d.base.chi2
    assert top.fit_percent_mean > d.to_dict()["base"]["fit_percent_mean"]
