"""Diagnosis on drives with one hidden effect names it; controls give ``none``.

Each case is a 10 Hz phone drive over the paper's bump simulated with an effect
the scenario does not mention (and a vehicle slightly off the scenario's); the
diagnosis sees only the drive, the Table 3 vehicle and the road. Every drive goes
through a phone's sensor chain (2nd-order 20 Hz low-pass, stamp latency) that the
diagnosis is not told (its cutoff is fitted), except where a case says the chain is
known (tyre damping at 10 Hz, which an unknown low-pass absorbs). The full set
(several magnitudes and speeds) runs in ``bench/bench_hidden_effects.py``, its
hit rate is in docs/hidden_effects.md.

The suite runs :data:`SUITE_CASES` (a control and one effect, the cheapest; each case is a
whole diagnosis over the library, 1-5 min on a loaded machine); every case of
``hidden_cases()`` goes through the same check, :func:`check_case`, in
``bench/bench_hidden_suite.py`` (``make bench``).
"""

import pytest
from hidden_cases import diagnosis_sensor, hidden_cases, make_drive

from halfcar import VehicleParams
from halfcar.analysis.diagnose import diagnose
from halfcar.roads.profiles import ParabolicBump

#: The cases the suite runs: a control and an effect of the phone's mount (``sensor_tilt``, the
#: other mount effect and the slowest case, runs with the rest in ``make bench``).
SUITE_CASES = ("noise_only", "sensor_offset")


@pytest.mark.parametrize("case", [c for c in hidden_cases() if c.name in SUITE_CASES],
                         ids=lambda c: c.name)
def test_diagnosis_names_the_hidden_effect_and_the_error_falls(case):
    check_case(case)


def check_case(case):
    """The diagnosis of ``case``'s drive names its effect (or none) and the error falls."""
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
