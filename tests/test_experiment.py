"""The measurement model object: immutable, one definition of speed and time base, one way
through fit, compare and diagnose."""

import dataclasses

import numpy as np
import pytest

from halfcar import VehicleParams
from halfcar.calibration.alignment import simulate_drive
from halfcar.calibration.measured_drive import drive_from_imu
from halfcar.io.scenario import scenario_from_dict
from halfcar.loop.experiment import Experiment
from halfcar.roads.profiles import ParabolicBump
from halfcar.sim.imu import PHONE_NOISE
from halfcar.sim.sensor_chain import SensorChain

ROAD = ParabolicBump()
TRUTH = VehicleParams().replace(kfs=110_000.0, bf=4600.0)
CHAIN = SensorChain(cutoff_hz=20.0)


def _drive(seed=1):
    imu = simulate_drive(TRUTH, ROAD, 1.27, noise=PHONE_NOISE, rate=10.0, t_bump=2.0,
                         duration=9.0, seed=seed, sensor=CHAIN)
    return drive_from_imu(imu, 1.27 * 0.95, name="phone")  # GPS 5 % low


def test_fit_returns_a_calibrated_experiment_and_alters_nothing():
    exp = Experiment(_drive(), VehicleParams(), ROAD, sensor=CHAIN,
                     nuisance_terms=("t_bump", "gyro_bias", "speed_scale"))
    before = exp.vehicle
    res = exp.fit(["kfs", "bf"])
    cal = res.experiment
    assert exp.vehicle is before and exp.nuisance == ()  # the input is not altered
    # from Table 3 (kfs 100 000, bf 5000) to the truth (110 000, 4600)
    assert cal.vehicle.kfs == pytest.approx(TRUTH.kfs, rel=0.02)
    assert cal.vehicle.bf == pytest.approx(TRUTH.bf, rel=0.05)
    assert cal.effective_speed() == pytest.approx(1.27, rel=0.03)  # speed_scale applied
    # one prediction: the experiment's equals the fit's
    pred = cal.predict()
    ref = res.predictions()[0]
    for c in pred:
        np.testing.assert_allclose(pred[c], ref[c], atol=1e-9)
    # the time base puts the bump arrival at the simulation's t_ref
    tb = cal.time_base()
    i = int(np.argmin(np.abs(cal.drives[0].t - cal.nuisance[0]["t_bump"])))
    assert tb[i] == pytest.approx(cal.t_ref() + cal.drives[0].t[i] - cal.nuisance[0]["t_bump"])
    # with_values gives a new experiment; the old one keeps its vehicle
    stiff = cal.with_values(kfs=200_000.0)
    assert stiff.vehicle.kfs == 200_000.0 and cal.vehicle.kfs != 200_000.0
    assert not np.allclose(stiff.predict(["accel_z"])["accel_z"], pred["accel_z"])
    with pytest.raises(dataclasses.FrozenInstanceError):
        cal.vehicle = VehicleParams()


def test_from_scenario_honours_window_channels_and_an_unknown_sensor():
    sc = scenario_from_dict({"speed": 1.27, "road": {"type": "bump"},
                             "fit": {"channels": ["accel_z", "gyro_y"], "window": [0.5, 8.5],
                                     "parameters": ["kfs"], "bounds": {"kfs": [5e4, 3e5]}}})
    exp = Experiment.from_scenario(_drive(), sc)
    d = exp.drives[0]
    assert list(d.channels) == ["accel_z", "gyro_y"] and d.t[0] >= 0.5 and d.t[-1] <= 8.5
    assert any("fit.window" in u for u in exp.used) and any("kfs [50000" in u for u in exp.used)
    assert exp.sensor is None and "sensor_cutoff" in exp.terms  # unknown chain: fitted
    r = exp.compare()
    assert set(r.channels) == {"accel_z", "gyro_y"}
