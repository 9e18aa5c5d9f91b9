"""Calibration on known truth: estimates, honest standard errors, bump arrival, bad cases."""

from dataclasses import replace

import numpy as np
import pytest

from halfcar import ParabolicBump, VehicleParams, simulate
from halfcar.calibration.alignment import simulate_drive
from halfcar.calibration.fit import calibrate
from halfcar.calibration.measured_drive import Drive, FitError, drive_from_estimate, drive_from_imu
from halfcar.calibration.problem import FitProblem
from halfcar.sim.imu import PHONE_NOISE, synthesize_imu
from halfcar.sim.solver import DEFAULT_SPEED
from halfcar.vehicle.params import GRAVITY

TRUTH = VehicleParams()
ROAD = ParabolicBump()
START = TRUTH.replace(kfs=80_000, krs=240_000, bf=4_000, br=6_500)  # 20-30 % off
FITTED = ("kfs", "krs", "bf", "br")
T_BUMP = 2.0


def phone_drive(seed, truth=TRUTH, speed=DEFAULT_SPEED, t_bump=T_BUMP, duration=10.0):
    """10 Hz phone drive from the *solver's own* simulate + synthesize_imu (independent of
    the fitter's aligned simulation)."""
    x0 = ROAD.start - t_bump * speed
    r = simulate(truth, ROAD, speed, duration=duration, x0=x0)
    imu, truth_series = synthesize_imu(r, 10.0, noise=PHONE_NOISE, seed=seed)
    return drive_from_imu(imu, speed, name=f"seed{seed}"), truth_series


def z_scores(res, truth=TRUTH):
    est, se = res.estimates, res.errors
    return {p: (est[p] - float(getattr(truth, p))) / se[p] for p in FITTED}


def test_base_model_recovers_kfs_krs_bf_br_and_bump_time():
    drive, _ = phone_drive(seed=11)
    res = calibrate(drive, START, ROAD, FITTED)
    z = z_scores(res)
    assert all(abs(v) < 3 for v in z.values()), z
    # the standard errors are small compared with the 20-30 % start offsets
    assert all(res.errors[p] / float(getattr(TRUTH, p)) < 0.03 for p in FITTED)
    tb, tb_se = res.estimates["t_bump[0]"], res.errors["t_bump[0]"]
    assert abs(tb - T_BUMP) < 3 * tb_se + 1e-3
    # gyro bias of the phone noise model is recovered too
    gb = res.estimates["gyro_bias_y[0]"]
    assert abs(gb - PHONE_NOISE.gyro_bias[1]) < 3 * res.errors["gyro_bias_y[0]"]
    assert 0.7 < res.s2 < 1.4  # residual consistent with the noise
    assert not [w for w in res.warnings if "kfs" in w or "bf" in w]


def test_standard_errors_are_honest_over_seeds():
    zs = []
    for seed in range(6):
        drive, _ = phone_drive(seed=100 + seed)
        zs.extend(z_scores(calibrate(drive, START, ROAD, FITTED)).values())
    zs = np.array(zs)
    # 24 normalised errors: mean square is chi2(24)/24, 99 % range about [0.45, 1.8]
    assert 0.4 < np.mean(zs ** 2) < 2.0, zs
    assert np.max(np.abs(zs)) < 4


def test_batched_jacobian_matches_columnwise_central_differences():
    drive, _ = phone_drive(seed=5)
    prob = FitProblem([drive], START, ROAD, FITTED, t_bump0=[T_BUMP + 0.02])
    z = np.array([0.1, -0.05, 0.2, -0.1, 0.3, 0.1, -0.2, 0.1, 0.01])
    J = prob.jacobian(z)
    h = 1e-5
    for i in range(z.size):
        e = np.zeros_like(z)
        e[i] = h
        col = (prob.residuals(z + e) - prob.residuals(z - e)) / (2 * h)
        scale = np.linalg.norm(col)
        assert np.linalg.norm(J[:, i] - col) < 2e-3 * scale + 1e-9, prob.names[i]


def test_wrong_gps_speed_is_absorbed_by_speed_scale():
    drive, _ = phone_drive(seed=7)
    drive.speed = DEFAULT_SPEED * 1.04  # GPS reads 4 % high
    res = calibrate(drive, START, ROAD, FITTED)
    s, se = res.estimates["speed_scale[0]"], res.errors["speed_scale[0]"]
    assert abs(s - 1 / 1.04) < 3 * se + 1e-4
    assert all(abs(v) < 3 for v in z_scores(res).values())


def test_estimator_channels_fit_recovers_parameters():
    _, tr = phone_drive(seed=8)
    rng = np.random.default_rng(8)
    pitch = tr.pitch + rng.normal(0, 2e-4, tr.pitch.shape)  # a good estimator
    vert = tr.vertical_acceleration + rng.normal(0, 0.03, tr.t.shape)
    drive = drive_from_estimate(tr.t, pitch, vert, DEFAULT_SPEED)
    assert drive.kind == "estimate"
    res = calibrate(drive, START, ROAD, FITTED,
                    nuisance=("t_bump", "accel_bias", "pitch_bias", "speed_scale"))
    assert all(abs(v) < 3 for v in z_scores(res).values()), z_scores(res)
    assert "pitch_bias[0]" in res.names and "gyro_bias_y[0]" not in res.names


def test_two_drives_at_two_speeds_fit_jointly_with_smaller_errors():
    d1, _ = phone_drive(seed=21)
    d2, _ = phone_drive(seed=22, speed=2.0, t_bump=3.0)
    one = calibrate(d1, START, ROAD, FITTED)
    both = calibrate([d1, d2], START, ROAD, FITTED)
    assert abs(both.estimates["t_bump[1]"] - 3.0) < 0.01
    assert all(both.errors[p] < one.errors[p] for p in FITTED)
    assert all(abs(v) < 3 for v in z_scores(both).values())


def test_simulate_drive_equals_solver_plus_synthesize_imu():
    # the fitter's aligned forward model and the solver's independent path agree
    imu = simulate_drive(TRUTH, ROAD, DEFAULT_SPEED, rate=10.0, t_bump=T_BUMP, duration=10.0)
    r = simulate(TRUTH, ROAD, DEFAULT_SPEED, duration=10.0, x0=ROAD.start - T_BUMP * DEFAULT_SPEED)
    ref, _ = synthesize_imu(r, 10.0)
    assert np.allclose(imu.t, ref.t)
    assert np.max(np.abs(imu.gyro - ref.gyro)) < 1e-6 * np.max(np.abs(ref.gyro))
    assert np.max(np.abs(imu.accel - ref.accel)) < 1e-6 * np.max(np.abs(ref.accel - [0, 0, 9.8]))


def test_correlated_nuisances_are_flagged():
    drive, _ = phone_drive(seed=9)
    res = calibrate(drive, TRUTH, ROAD, ("kfs",),
                    nuisance=("t_bump", "accel_bias", "gyro_bias", "mount_pitch"))
    assert any("mount_pitch" in w and "accel_bias_x" in w and "correlated" in w
               for w in res.warnings), res.warnings


def test_drive_that_never_crosses_the_bump_is_refused():
    # the bump comes 5 s after the recording ends: noise only
    drive, _ = phone_drive(seed=3, t_bump=15.0, duration=20.0)
    drive = drive.window(0, 10.0)
    with pytest.raises(FitError, match="never crosses the bump"):
        calibrate(drive, START, ROAD, FITTED)


def test_a_spent_budget_gives_the_best_so_far_result_marked_not_converged():
    drive, _ = phone_drive(seed=4)
    full = calibrate(drive, START, ROAD, FITTED, reweight=False)  # one weighting: chi2 compare
    assert full.converged and full.n_evaluations <= full.max_evaluations
    budget = full.n_evaluations // 2  # past the alignment stage, short of convergence
    res = calibrate(drive, START, ROAD, FITTED, max_evaluations=budget, reweight=False)
    assert not res.converged and res.status == "not converged"
    assert res.n_evaluations <= budget  # every model evaluation counts, Jacobian columns too
    assert "not converged" in res.warnings[0] and "max_evaluations" in res.warnings[0]
    assert full.chi2 <= res.chi2 < res.initial_chi2  # best so far: better than the start
    assert res.to_dict()["status"] == "not converged"
    fp0, fp1 = res.fit_percent_initial[0], full.fit_percent[0]
    assert set(fp0) == set(drive.channels) and all(fp1[c] >= fp0[c] for c in fp0)


def test_result_is_json_able_and_carries_the_calibrated_vehicle():
    import json

    drive, _ = phone_drive(seed=12)
    res = calibrate(drive, START, ROAD, FITTED)
    d = json.loads(json.dumps(res.to_dict()))
    names = [p["name"] for p in d["parameters"]]
    assert names[:4] == list(FITTED)
    assert d["vehicle"]["kfs"] == pytest.approx(res.estimates["kfs"])
    corr = np.array(d["correlation"]["matrix"])
    assert np.allclose(np.diag(corr), 1.0) and np.allclose(corr, corr.T)
    # untouched parameters are the starting vehicle's
    assert res.vehicle.I3 == START.I3 and res.vehicle.m3 == START.m3


def test_drive_rejects_too_few_samples_and_sorts_time():
    with pytest.raises(FitError, match="at least 10 samples"):
        Drive(np.arange(5.0), {"gyro_y": np.zeros(5)}, 1.0)
    t = np.arange(20.0)[::-1]
    d = Drive(t, {"gyro_y": t.copy()}, 1.0)
    assert np.all(np.diff(d.t) > 0) and np.array_equal(d.channels["gyro_y"], d.t)


def test_long_drive_past_the_settled_response_is_fitted():
    # The fit simulates only until the body has settled after the bump; samples long after
    # it (a 30 s recording with the bump in the middle) see the response at rest.
    from halfcar import VehicleParams
    from halfcar.calibration.alignment import simulate_drive
    from halfcar.calibration.fit import calibrate
    from halfcar.calibration.measured_drive import drive_from_imu
    from halfcar.roads.profiles import ParabolicBump
    from halfcar.sim.imu import PHONE_NOISE

    truth = VehicleParams(kfs=115_000.0)
    imu = simulate_drive(truth, ParabolicBump(), 1.27, noise=PHONE_NOISE, t_bump=12.0,
                         duration=30.0, seed=4)
    res = calibrate(drive_from_imu(imu, 1.27), VehicleParams(), ParabolicBump(), ["kfs"],
                    reweight=False)
    kfs, se = res.estimates["kfs"], res.errors["kfs"]
    assert abs(kfs - 115_000.0) < 4 * se
    assert abs(res.nuisance[0]["t_bump"] - 12.0) < 0.02


def test_the_accelerometer_gain_scales_the_dynamics_apart_from_the_offset():
    # the z gain scaled gravity too, so gain and offset were one direction (correlation
    # -0.998: gain x g is a constant) and the gain could run to its bound traded against the
    # offset; about the at-rest reading they separate, and the offset takes the scale error
    # on gravity (0.03 x g here)
    r = simulate(TRUTH, ROAD, DEFAULT_SPEED, duration=8.0, x0=ROAD.start - T_BUMP * DEFAULT_SPEED)
    imu, _ = synthesize_imu(r, 100.0, noise=PHONE_NOISE, seed=31)
    imu = replace(imu, accel=imu.accel * np.array([1.0, 1.0, 1.03]))
    drive = drive_from_imu(imu, DEFAULT_SPEED, name="scaled")
    fit = calibrate(drive, START, ROAD, FITTED,
                    nuisance=("t_bump", "accel_bias", "gyro_bias", "speed_scale", "accel_gain"))
    i, j = fit.names.index("accel_gain_z[0]"), fit.names.index("accel_bias_z[0]")
    assert abs(fit.correlation[i, j]) < 0.5, fit.correlation[i, j]
    b, se = fit.estimates["accel_bias_z[0]"], fit.errors["accel_bias_z[0]"]
    assert abs(b - 0.03 * GRAVITY) < 3 * se + 0.01, (b, se)
    assert abs(fit.estimates["accel_gain_z[0]"] - 0.03) < 3 * fit.errors["accel_gain_z[0]"]


def test_accelerometer_scale_error_is_recovered_by_the_gain_nuisance():
    # a phone whose accelerometer reads 3 % high on z (gravity included), 100 Hz: the gain
    # nuisance finds the scale and leaves the vehicle unbiased; without it the fit is off
    r = simulate(TRUTH, ROAD, DEFAULT_SPEED, duration=8.0, x0=ROAD.start - T_BUMP * DEFAULT_SPEED)
    imu, _ = synthesize_imu(r, 100.0, noise=PHONE_NOISE, seed=31)
    imu = replace(imu, accel=imu.accel * np.array([1.0, 1.0, 1.03]))
    drive = drive_from_imu(imu, DEFAULT_SPEED, name="scaled")
    nuis = ("t_bump", "accel_bias", "gyro_bias", "speed_scale")
    with_gain = calibrate(drive, START, ROAD, FITTED, nuisance=nuis + ("accel_gain",))
    without = calibrate(drive, START, ROAD, FITTED, nuisance=nuis)
    g, se = with_gain.estimates["accel_gain_z[0]"], with_gain.errors["accel_gain_z[0]"]
    assert abs(g - 0.03) < 3 * se and se < 0.01, (g, se)
    # on x (1 +- 0 here) the gain is consistent with none
    gx, sex = with_gain.estimates["accel_gain_x[0]"], with_gain.errors["accel_gain_x[0]"]
    assert abs(gx) < 3 * sex + 1e-3, (gx, sex)
    assert all(abs(v) < 3 for v in z_scores(with_gain).values()), z_scores(with_gain)
    assert 0.7 < with_gain.s2 < 1.4
    # without it the suspension absorbs the scale: the vehicle is off by many standard errors
    assert max(abs(v) for v in z_scores(without).values()) > 4, z_scores(without)
