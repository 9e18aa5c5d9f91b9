"""The residual monitor stays quiet on a right model and warns on a wrong one."""

import numpy as np
import pytest

from halfcar import ImuNoise, VehicleParams, simulate, synthesize_imu
from halfcar.analysis.residual_monitor import OK, WARN, ResidualMonitor, predict_channels
from halfcar.roads.profiles import ParabolicBump
from halfcar.sim.solver import DEFAULT_SPEED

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


def test_repeated_timestamp_is_rejected_and_a_backward_one_resets():
    pred = predict_channels(VehicleParams(), ParabolicBump(), DEFAULT_SPEED)
    mon = ResidualMonitor(pred, {"gyro_y": 0.003, "accel_z": 0.03})
    mon.update(1.0, {"gyro_y": 0.0, "accel_z": 9.8})
    with pytest.raises(ValueError, match="timestamps must increase"):
        mon.update(1.0, {"gyro_y": 0.0, "accel_z": 9.8})
    with pytest.raises(ValueError, match="accel_z"):
        mon.update(1.1, {"gyro_y": 0.0, "accel_z": float("nan")})
    st = mon.update(0.5, {"gyro_y": 0.0, "accel_z": 9.8})
    assert "monitor reset" in st.message and mon.samples == 1 and mon.arrival is None


# -- signature matching on 10 Hz phone drives (bias, jitter) ---------------------------------
CANDIDATES = ("coulomb_friction", "tire_damping", "damper_asymmetry", "progressive_spring",
              "sensor_offset")


@pytest.fixture(scope="module")
def model():
    from halfcar.analysis.residual_monitor import effect_signatures, parameter_signatures
    from halfcar.effects import get_effect

    road, v = ParabolicBump(), VehicleParams()
    return {"pred": predict_channels(v, road, DEFAULT_SPEED, rate=500.0),
            "sigs": effect_signatures(v, road, DEFAULT_SPEED,
                                      [get_effect(n) for n in CANDIDATES], rate=500.0),
            "pars": parameter_signatures(v, road, DEFAULT_SPEED, rate=500.0)}


def _phone_run(model, truth_params, effects=(), seed=0, **kw):
    from halfcar.calibration.alignment import simulate_drive
    from halfcar.sim.imu import PHONE_NOISE

    imu = simulate_drive(truth_params, ParabolicBump(), DEFAULT_SPEED, effects,
                         noise=PHONE_NOISE, seed=seed)
    mon = ResidualMonitor(model["pred"], {"gyro_y": PHONE_NOISE.gyro_std,
                                          "accel_z": PHONE_NOISE.accel_std},
                          signatures=model["sigs"], parameters=model["pars"], **kw)
    st = [mon.update(t, {"gyro_y": g[1], "accel_z": a[2]})
          for t, g, a in zip(imu.t, imu.gyro, imu.accel, strict=True)]
    res = np.array([[r["gyro_y"], r["accel_z"]] for s in st for _, r in s.resolved])
    return mon, st, res


def test_phone_gyro_bias_is_removed_so_the_right_model_stays_quiet(model):
    from halfcar.sim.imu import PHONE_NOISE

    mon, st, res = _phone_run(model, VehicleParams(), seed=0)
    assert all(s.level == OK for s in st)
    assert abs(mon.arrival - 2.0) < 0.01  # simulate_drive puts the bump at t = 2 s
    # The pre-bump level of the gyro is the phone's bias (within 3 sigma of a 20-sample mean).
    bias = PHONE_NOISE.gyro_bias[1]
    assert abs(mon._offset["gyro_y"] - bias) < 3 * PHONE_NOISE.gyro_std / np.sqrt(20)
    np.testing.assert_allclose(np.sqrt(np.mean(res ** 2, axis=0)), 1.0, atol=0.2)
    # Without the level removed, the bias (-1 sigma) is all over the residual.
    _, _, raw = _phone_run(model, VehicleParams(), seed=0, remove_bias=False)
    assert abs(np.mean(raw[:, 0]) - bias / PHONE_NOISE.gyro_std) < 0.3


@pytest.mark.parametrize("seed", [0, 1])
def test_hidden_coulomb_friction_is_named(model, seed):
    from halfcar.effects import get_effect

    friction = get_effect("coulomb_friction", force_front=300.0, force_rear=300.0)
    mon, st, _ = _phone_run(model, VehicleParams(), (friction,), seed=seed)
    warn = [s for s in st if s.level == WARN]
    assert warn and warn[-1].suspected_effect == "coulomb_friction", warn[-1].message
    m = mon.match()
    assert m["suspect"] == "coulomb_friction" and m["amplitudes"]["coulomb_friction"] > 0
    # It explains most of what recalibrating the linear model cannot.
    assert m["share"]["coulomb_friction"] > 0.5


def test_damper_asymmetry_is_told_from_friction(model):
    from halfcar.effects import get_effect

    mon, st, _ = _phone_run(model, VehicleParams(), (get_effect("damper_asymmetry",
                                                                asymmetry=0.6),), seed=2)
    assert mon.match()["suspect"] == "damper_asymmetry"


def test_wrong_damping_is_a_parameter_mismatch_not_an_effect(model):
    # Half the damping the model has. Less dissipation is the opposite of friction: a plain
    # correlation names coulomb_friction (with a negative, unphysical amplitude).
    mon, st, _ = _phone_run(model, VehicleParams(bf=2500.0, br=2500.0), seed=0)
    warn = [s for s in st if s.level == WARN]
    # Early on (2 s of data) the parameter directions are barely separable from the
    # effects; by the end of the drive the verdict is a mismatch, not an effect.
    assert warn and warn[-1].suspected_effect is None
    assert "recalibrate" in warn[-1].message
    m = mon.match()
    assert m["parameters"]["bf"] < -2 and m["parameters"]["br"] < -2  # steps of -10 %
    corr = {n: mon._b[i] / np.sqrt(mon._G[i, i] * mon._rr) for i, n in enumerate(mon._names)
            if n in model["sigs"]}
    lead = max(corr, key=lambda k: abs(corr[k]))
    assert lead == "coulomb_friction" and corr[lead] < 0


def test_alignment_to_a_tenth_of_a_millisecond_on_a_jittered_noiseless_drive(model):
    # 10 Hz samples at jittered times (4 ms), no noise: the refined arrival is the true one
    # (2 s) to the fine grid's resolution, and the residual is only the prediction's
    # interpolation error (accel jumps where the road's curvature does).
    from halfcar.calibration.alignment import simulate_drive

    imu = simulate_drive(VehicleParams(), ParabolicBump(), DEFAULT_SPEED,
                         noise=ImuNoise(jitter_std=0.004), seed=3)
    mon = ResidualMonitor(model["pred"], {"gyro_y": 0.003, "accel_z": 0.03})
    st = [mon.update(t, {"gyro_y": g[1], "accel_z": a[2]})
          for t, g, a in zip(imu.t, imu.gyro, imu.accel, strict=True)]
    assert abs(mon.arrival - 2.0) < 2e-4
    res = np.array([[r["gyro_y"], r["accel_z"]] for s in st for _, r in s.resolved])
    assert np.max(np.abs(res)) < 0.5
