"""The residual monitor stays quiet on a right model and warns on a wrong one."""

import numpy as np

from halfcar import ImuNoise, VehicleParams, simulate, synthesize_imu
from halfcar.monitor import OK, WARN, ResidualMonitor, predict_channels
from halfcar.road import ParabolicBump
from halfcar.solver import DEFAULT_SPEED

NOISE = ImuNoise(accel_std=0.03, gyro_std=0.003)


def _run(truth_params, model_params, seed=0):
    road = ParabolicBump()
    r = simulate(truth_params, road, DEFAULT_SPEED, rate=1000.0)
    imu, _ = synthesize_imu(r, 10.0, noise=NOISE, seed=seed)
    pred = predict_channels(model_params, road, DEFAULT_SPEED)
    mon = ResidualMonitor(pred, {"gyro_y": NOISE.gyro_std, "accel_z": NOISE.accel_std})
    statuses = [mon.update(t, {"gyro_y": g[1], "accel_z": a[2]})
                for t, g, a in zip(imu.t, imu.gyro, imu.accel, strict=True)]
    return mon, statuses


def test_true_model_stays_ok_and_finds_the_bump_arrival():
    mon, statuses = _run(VehicleParams(), VehicleParams())
    assert all(s.level == OK for s in statuses)
    # simulate() puts the front tyre on the bump at LEAD_TIME = 0.5 s.
    assert abs(mon.arrival - 0.5) < 0.1


def test_wrong_damping_turns_warn():
    wrong = VehicleParams(bf=2500.0, br=2500.0)
    _, statuses = _run(VehicleParams(), wrong)
    assert any(s.level == WARN for s in statuses)
    assert "disagrees" in [s for s in statuses if s.level == WARN][0].message


def test_backward_timestamp_is_rejected_with_a_message():
    pred = predict_channels(VehicleParams(), ParabolicBump(), DEFAULT_SPEED)
    mon = ResidualMonitor(pred, {"gyro_y": 0.003, "accel_z": 0.03})
    mon.update(1.0, {"gyro_y": 0.0, "accel_z": 9.8})
    try:
        mon.update(0.5, {"gyro_y": 0.0, "accel_z": 9.8})
    except ValueError as exc:
        assert "timestamps must increase" in str(exc)
    else:  # pragma: no cover
        raise AssertionError("no error")
    assert np.isfinite(mon.samples)
