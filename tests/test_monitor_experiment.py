"""The residual monitor built from a calibrated Experiment (monitor.monitor_for)."""

import copy

import numpy as np
import pytest

from halfcar.analysis.residual_monitor import (
    OK,
    WARN,
    effect_signatures,
    monitor_for,
    predict_channels,
)
from halfcar.calibration.alignment import simulate_drive
from halfcar.calibration.measured_drive import drive_from_imu
from halfcar.effects import get_effect
from halfcar.loop.experiment import Experiment
from halfcar.roads.profiles import ParabolicBump
from halfcar.sim.imu import PHONE_NOISE
from halfcar.sim.solver import DEFAULT_SPEED
from halfcar.vehicle.params import VehicleParams

ROAD = ParabolicBump()
NOISE = {"gyro_y": PHONE_NOISE.gyro_std, "accel_z": PHONE_NOISE.accel_std,
         "accel_x": PHONE_NOISE.accel_std}
FRICTION = get_effect("coulomb_friction", force_front=300.0, force_rear=300.0)


def _imu(effects=(), seed=0):
    return simulate_drive(VehicleParams(), ROAD, DEFAULT_SPEED, effects, noise=PHONE_NOISE,
                          seed=seed)


def _experiment(effects=()):
    """A calibrated-looking experiment: the drive it was made from, its noise and speed."""
    d = drive_from_imu(_imu(effects, seed=9), DEFAULT_SPEED / 1.05, name="calibration")
    return Experiment(d, VehicleParams(), ROAD, effects=tuple(effects),
                      nuisance=({"t_bump": 2.0, "speed_scale": 1.05},), noise=(NOISE,))


def _feed(mon, imu):
    return [mon.update(t, {"gyro_y": g[1], "accel_z": a[2]})
            for t, g, a in zip(imu.t, imu.gyro, imu.accel, strict=True)]


def test_monitor_of_an_experiment_uses_its_model_and_alters_nothing():
    exp = _experiment()
    before = copy.deepcopy((exp.nuisance, exp.noise, exp.effects))
    mon = monitor_for(exp, candidates=["coulomb_friction"], mismatch_parameters=["bf"])
    assert copy.deepcopy((exp.nuisance, exp.noise, exp.effects)) == before
    # the effective speed (GPS speed times speed_scale) and the noise come from the experiment
    ref = predict_channels(VehicleParams(), ROAD, exp.effective_speed(), rate=500.0)
    assert exp.effective_speed() == pytest.approx(DEFAULT_SPEED)
    for k, v in ref.channels.items():
        np.testing.assert_allclose(mon.prediction.channels[k], v)
    assert mon.noise_std == {"gyro_y": NOISE["gyro_y"], "accel_z": NOISE["accel_z"]}
    # the samples fed in are not altered either
    imu = _imu(seed=0)
    values = [{"gyro_y": g[1], "accel_z": a[2]} for g, a in zip(imu.gyro, imu.accel,
                                                                strict=True)]
    kept = copy.deepcopy(values)
    st = [mon.update(t, v) for t, v in zip(imu.t, values, strict=True)]
    assert values == kept
    assert all(s.level == OK for s in st)  # the model's own car: noise only


def test_effects_in_the_experiment_are_in_the_monitors_model():
    """A car with 300 N of friction: the monitor of an experiment without it warns and names
    it; the monitor of an experiment that has it (e.g. a lab step's) stays quiet."""
    imu = _imu((FRICTION,), seed=2)
    plain = monitor_for(_experiment(), candidates=["coulomb_friction", "tire_damping"],
                        mismatch_parameters=["bf", "br"])
    warn = [s for s in _feed(plain, imu) if s.level == WARN]
    assert warn and warn[-1].suspected_effect == "coulomb_friction"
    with_it = monitor_for(_experiment((FRICTION,)), candidates=["tire_damping"])
    assert all(s.level == OK for s in _feed(with_it, imu))
    # its signatures are the change on top of the friction already in the model
    sig = effect_signatures(VehicleParams(), ROAD, DEFAULT_SPEED, [get_effect("tire_damping")],
                            base_effects=[FRICTION], rate=500.0)["tire_damping"]
    np.testing.assert_allclose(with_it.signatures["tire_damping"].channels["accel_z"],
                               sig.channels["accel_z"])


def test_an_experiment_without_noise_needs_one():
    exp = _experiment().with_values(noise=())
    with pytest.raises(ValueError, match="noise std"):
        monitor_for(exp)
    mon = monitor_for(exp, noise_std={"gyro_y": 0.01, "accel_z": 0.1})
    assert mon.noise_std == {"gyro_y": 0.01, "accel_z": 0.1}
