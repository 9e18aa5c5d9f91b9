"""``calibrate``'s options object: the same fit as the keywords, never altered, bad keys named."""

import pytest
from hidden_cases import hidden_cases, make_drive

from halfcar import VehicleParams
from halfcar.calibration.fit import CalibrationOptions, calibrate
from halfcar.roads.profiles import ParabolicBump


def test_options_object_and_keywords_give_the_same_fit():
    case = next(c for c in hidden_cases() if c.name == "parameter_mismatch")
    drive = make_drive(case, seed=2)
    opts = CalibrationOptions(max_evaluations=400, reweight=False)
    a = calibrate(drive, VehicleParams(), ParabolicBump(), options=opts)
    b = calibrate(drive, VehicleParams(), ParabolicBump(), max_evaluations=400, reweight=False)
    assert a.chi2 == pytest.approx(b.chi2, rel=1e-12)
    assert a.estimates == pytest.approx(b.estimates, rel=1e-12)
    # a keyword overrides the object's field, on a copy
    c = calibrate(drive, VehicleParams(), ParabolicBump(), options=opts, max_evaluations=30)
    assert opts.max_evaluations == 400 and c.max_evaluations == 30 and not c.converged
    # the fit moved the stiffness towards the truth (kfs 125 kN/m)
    assert abs(a.estimates["kfs"] - 125_000.0) < abs(VehicleParams().kfs - 125_000.0)


def test_an_unknown_option_is_named():
    with pytest.raises(TypeError, match="max_evals"):
        calibrate([], VehicleParams(), ParabolicBump(), max_evals=3)
