"""The pitch estimator against simulated drives with known truth, and every bad input."""

import logging

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from halfcar import DEFAULT_SPEED, simulate, synthesize_imu
from halfcar.estimation import (
    EstimatorConfig,
    Flags,
    PitchEstimator,
    calibrate_mount,
    check_gravity_sign,
    compare_to_truth,
    detect_gravity_sign,
    to_rep103,
    vertical_acceleration,
)
from halfcar.sim.imu import IMU_NOISE, PHONE_NOISE, ImuMount, ImuNoise, ImuSeries

LEAD = 15.0  # s of level driving before the bump: calibration and bias convergence


def drive(speed=DEFAULT_SPEED, lead=LEAD, settle=5.0):
    """The paper's bump with ``lead`` s of level road before it."""
    return simulate(speed=speed, x0=5.0 - lead * speed, duration=lead + settle)


@pytest.fixture(scope="module")
def bump():
    return drive()


def window(truth):
    return (LEAD - 1.0, truth.t[-1])


def errors(out, truth):
    return compare_to_truth(out.t, out.pitch, out.vertical_acceleration, truth, window(truth))


# -- the meaning of "vertical acceleration" ----------------------------------------------


def test_vertical_acceleration_is_world_z_of_the_sensor_point(bump):
    # Independent closed form: the sensor point at lever arm (rx, 0, rz) rises by
    # heave + rx sin(phi) + rz (cos(phi) - 1); differentiate twice.
    rx, rz = 1.1, 0.35
    mount = ImuMount(position=(rx, 0.0, rz), rpy=(0.1, -0.15, 0.3))
    imu, truth = synthesize_imu(bump, 400, mount=mount)
    phi = np.interp(truth.t, bump.t, bump.pitch[0])
    w = np.interp(truth.t, bump.t, bump.pitch_rate[0])
    a = np.interp(truth.t, bump.t, bump.pitch_acceleration[0])
    zdd = (np.interp(truth.t, bump.t, bump.heave_acceleration[0])
           + rx * (np.cos(phi) * a - np.sin(phi) * w ** 2)
           + rz * (-np.sin(phi) * a - np.cos(phi) * w ** 2))
    np.testing.assert_allclose(truth.vertical_acceleration, zdd, atol=1e-6)
    # ... and our projection of the specific force with the true attitude reproduces it.
    f_vehicle = mount.rotation.apply(truth.accel)
    np.testing.assert_allclose(vertical_acceleration(f_vehicle, 0.0, -phi), zdd, atol=1e-6)
    assert np.max(np.abs(zdd)) > 3.0  # the bump is in the data


# -- accuracy on simulated drives --------------------------------------------------------


def test_phone_at_10hz_tracks_pitch_and_vertical_acceleration(bump):
    imu, truth = synthesize_imu(bump, 10, noise=PHONE_NOISE, seed=3)
    out = PitchEstimator().run(imu)
    e = errors(out, truth)
    peak = np.degrees(np.max(np.abs(truth.pitch)))
    assert peak > 1.0
    assert e.pitch_rms_deg < 0.1 and e.pitch_max_deg < 0.3
    # Vertical acceleration is limited by the accelerometer's own noise (0.03 m/s^2).
    assert e.vertical_acceleration_rms < 1.5 * PHONE_NOISE.accel_std
    # The gyro bias on the pitch axis is learnt from the accelerometer during the lead-in.
    assert abs(out.gyro_bias[-1, 1] - PHONE_NOISE.gyro_bias[1]) < 5e-4
    assert not np.any(np.isnan(out.pitch))


def test_gyro_alone_would_drift_so_the_fusion_matters(bump):
    imu, truth = synthesize_imu(bump, 10, noise=PHONE_NOISE, seed=3)
    dt = np.diff(imu.t)
    gyro_only = np.concatenate([[0.0], np.cumsum(dt * 0.5 * (imu.gyro[1:, 1] + imu.gyro[:-1, 1]))])
    out = PitchEstimator().run(imu)
    e_gyro = np.degrees(np.sqrt(np.mean((gyro_only - truth.pitch_rep103) ** 2)))
    assert e_gyro > 5 * errors(out, truth).pitch_rms_deg


def test_imu_at_100hz_is_an_order_of_magnitude_better(bump):
    imu, truth = synthesize_imu(bump, 100, noise=IMU_NOISE, seed=4)
    e = errors(PitchEstimator(EstimatorConfig.for_imu()).run(imu), truth)
    assert e.pitch_rms_deg < 0.01
    assert e.vertical_acceleration_rms < 1.5 * IMU_NOISE.accel_std


def test_covariance_is_consistent_with_the_actual_error(bump):
    errs, sig = [], []
    for seed in range(4):
        imu, truth = synthesize_imu(bump, 10, noise=PHONE_NOISE, seed=seed)
        out = PitchEstimator().run(imu)
        m = truth.t > LEAD - 5
        errs.append(out.pitch[m] - truth.pitch_rep103[m])
        sig.append(np.sqrt(out.pitch_var[m]))
    z = np.concatenate(errs) / np.concatenate(sig)
    assert 0.5 < np.sqrt(np.mean(z ** 2)) < 2.0


def test_phone_orientation_is_fused_when_present(bump):
    imu, truth = synthesize_imu(bump, 10, noise=PHONE_NOISE, seed=3, with_orientation=True)
    without = synthesize_imu(bump, 10, noise=PHONE_NOISE, seed=3)[0]
    out_q = PitchEstimator().run(imu)
    out = PitchEstimator().run(without)
    assert np.all(out_q.flags & Flags.ORIENTATION_USED)
    assert out_q.stats["orientation_used"] == len(imu)
    # The simulated orientation is exact, so it can only help.
    assert errors(out_q, truth).pitch_rms_deg < 0.85 * errors(out, truth).pitch_rms_deg


def test_signs_rep103_and_paper(bump):
    imu, truth = synthesize_imu(bump, 100, noise=IMU_NOISE, seed=1)
    out = PitchEstimator(EstimatorConfig.for_imu()).run(imu)
    k = np.argmax(np.abs(truth.pitch))
    assert np.sign(out.pitch_nose_up[k]) == np.sign(truth.pitch[k])
    assert np.sign(out.pitch[k]) == -np.sign(truth.pitch[k])
    j = np.argmax(np.abs(truth.pitch_rate))
    assert np.sign(out.pitch_rate_nose_up[j]) == np.sign(truth.pitch_rate[j])
    e = PitchEstimator().update(0.0, [9.81 * np.sin(0.1), 0, 9.81 * np.cos(0.1)], [0, 0, 0])
    assert e.pitch_nose_up == pytest.approx(0.1, abs=1e-9)  # + x reading = nose up


# -- braking and speed input -------------------------------------------------------------


def braking_profile(t, a=-3.0, t0=LEAD - 0.5, t1=LEAD + 2.5):
    return np.where((t >= t0) & (t <= t1), a, 0.0)


def test_braking_through_the_bump(bump):
    ax = braking_profile(bump.t)
    imu, truth = synthesize_imu(bump, 10, noise=PHONE_NOISE, seed=5, longitudinal_acceleration=ax)
    ax_imu = braking_profile(imu.t)
    plain = errors(PitchEstimator().run(imu), truth)
    # Uncorrected, the accelerometer tilt would be off by atan(3/9.81) = 17 deg during braking;
    # gating and de-weighting keep the estimate on the gyro.
    assert plain.pitch_max_deg < 1.0
    told = errors(PitchEstimator().run(imu, longitudinal_acceleration=ax_imu), truth)
    assert told.pitch_rms_deg < 0.1
    speed = DEFAULT_SPEED + np.concatenate([[0.0], np.cumsum(np.diff(imu.t) * ax_imu[1:])])
    from_speed = errors(PitchEstimator().run(imu, speed=speed), truth)
    assert from_speed.pitch_rms_deg < plain.pitch_rms_deg


def test_standstill_speed_pins_the_gyro_bias():
    r = drive(lead=4.0, settle=1.0)
    imu, _ = synthesize_imu(r, 10, noise=PHONE_NOISE, seed=2)
    n = np.count_nonzero(imu.t < 3.0)
    early = imu.slice(slice(0, n))
    free = PitchEstimator().run(early)
    still = PitchEstimator().run(early, speed=np.zeros(n))
    target = np.array(PHONE_NOISE.gyro_bias[:2])
    assert np.all(still.flags & Flags.STANDSTILL)
    assert (np.linalg.norm(still.gyro_bias[-1] - target)
            < 0.6 * np.linalg.norm(free.gyro_bias[-1] - target))


# -- mount calibration -------------------------------------------------------------------


def test_tilted_phone_in_a_cup_holder(bump):
    mount = ImuMount(rpy=(0.35, -0.25, 0.0))
    imu, truth = synthesize_imu(bump, 10, mount=mount, noise=PHONE_NOISE, seed=6)
    cal = calibrate_mount(imu.slice(imu.t < LEAD - 2), forward="x")
    assert cal.yaw_source == "forward"
    np.testing.assert_allclose(cal.rpy, mount.rpy, atol=np.radians(0.3))
    e = errors(PitchEstimator(mount=cal).run(imu), truth)
    assert e.pitch_rms_deg < 0.1
    # Without the calibration the tilted phone's own pitch is reported: degrees off.
    raw = errors(PitchEstimator().run(imu), truth)
    assert raw.pitch_rms_deg > 5.0


def test_forward_axis_from_acceleration_and_braking():
    mount = ImuMount(rpy=(0.2, 0.1, 2.3))  # phone turned ~130 deg in the holder
    r = drive(lead=10.0, settle=1.0)
    ax = np.where((r.t > 2) & (r.t < 4), 2.0, 0.0) + np.where((r.t > 6) & (r.t < 7), -3.0, 0.0)
    imu, _ = synthesize_imu(r, 10, mount=mount, noise=PHONE_NOISE, seed=7,
                            longitudinal_acceleration=ax)
    lead = imu.slice(imu.t < 9.0)
    cal = calibrate_mount(lead, longitudinal_acceleration=np.interp(lead.t, r.t, ax))
    assert cal.yaw_source == "acceleration" and cal.n_accel > 10
    err = (cal.rotation * mount.rotation.inv()).magnitude()
    assert np.degrees(err) < 1.0


def test_calibration_rejects_wrong_units():
    imu, _ = synthesize_imu(drive(lead=2, settle=1), 10, noise=PHONE_NOISE)
    g_units = ImuSeries(imu.t, imu.accel / 9.81, imu.gyro)
    with pytest.raises(ValueError, match="m/s\\^2"):
        calibrate_mount(g_units)
    with pytest.raises(ValueError, match="forward axis"):
        calibrate_mount(imu, forward="w")


# -- conventions -------------------------------------------------------------------------


def test_gravity_sign_detection_and_ios_conversion():
    imu, truth = synthesize_imu(drive(lead=3, settle=2), 10, noise=PHONE_NOISE, seed=8)
    assert detect_gravity_sign(imu.accel, imu.gyro) == 1
    check_gravity_sign(imu)
    assert detect_gravity_sign(ImuSeries(imu.t, -imu.accel, imu.gyro)) == -1
    flipped = -imu.accel
    with pytest.raises(ValueError, match=r"reads -9\.8.*REP-103 expects \+9\.81"):
        check_gravity_sign(flipped, imu.gyro)
    with pytest.raises(ValueError, match="units of g"):
        detect_gravity_sign(imu.accel / 9.81)
    # iOS CoreMotion: g units, opposite sign. Converting gives back the same specific force.
    ios = -imu.accel / 9.80665
    np.testing.assert_allclose(to_rep103(ios, imu.gyro, "ios")[0], imu.accel)
    a = PitchEstimator(convention="ios").run(ImuSeries(imu.t, ios, imu.gyro))
    b = PitchEstimator().run(imu)
    np.testing.assert_allclose(a.pitch, b.pitch, atol=1e-12)
    with pytest.raises(ValueError, match="convention"):
        PitchEstimator(convention="android-ish")


def test_config_validation_names_the_field():
    with pytest.raises(ValueError, match="gyro_std"):
        EstimatorConfig(gyro_std=-1.0)
    with pytest.raises(ValueError, match="jerk_psd"):
        EstimatorConfig(jerk_psd=float("nan"))
    with pytest.raises(ValueError, match="lever_arm"):
        EstimatorConfig(lever_arm=(0.0, 1.0))
    with pytest.raises(ValueError, match="mount"):
        PitchEstimator(mount=np.ones((3, 3)))


# -- bad input ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def phone(bump):
    return synthesize_imu(bump, 10, noise=PHONE_NOISE, seed=9)


def test_nonfinite_samples_are_skipped_and_counted(phone, caplog):
    imu, truth = phone
    acc, gyr = imu.accel.copy(), imu.gyro.copy()
    bad = [20, 21, 150, 161]
    acc[20, 0] = np.nan
    gyr[21, 2] = np.inf
    acc[150, 2] = -np.inf
    gyr[161, 1] = np.nan
    with caplog.at_level(logging.WARNING, logger="halfcar.estimation"):
        out = PitchEstimator().run(ImuSeries(imu.t, acc, gyr))
    assert out.stats["nonfinite"] == 4 and out.stats["rejected"] == 4
    assert np.all(np.isfinite(out.pitch)) and np.all(np.isfinite(out.pitch_var))
    assert list(np.flatnonzero(~out.accepted)) == bad
    assert out.pitch[20] == out.pitch[19]  # a rejected sample repeats the last estimate
    assert "non-finite IMU sample" in caplog.text
    assert errors(out, truth).pitch_rms_deg < 0.1


def test_nonfinite_first_sample_gives_nan_without_crashing():
    est = PitchEstimator()
    e = est.update(0.0, [np.nan, 0, 9.8], [0, 0, 0])
    assert e.flags & Flags.REJECTED and np.isnan(e.pitch)
    e = est.update(0.1, [0, 0, 9.8], [0, 0, 0])
    assert not (e.flags & Flags.REJECTED) and e.pitch == pytest.approx(0.0)


def test_duplicate_and_backward_timestamps(phone, caplog):
    imu, truth = phone
    t = imu.t.copy()
    t[100] = t[99]  # duplicate
    t[200] = t[199] - 0.05  # out of order by 50 ms
    with caplog.at_level(logging.WARNING, logger="halfcar.estimation"):
        out = PitchEstimator().run(ImuSeries(t, imu.accel, imu.gyro))
    assert out.stats["duplicate"] == 1 and out.stats["out_of_order"] == 1
    assert out.stats["clock_resets"] == 0
    assert "duplicate timestamp" in caplog.text and "before the previous one" in caplog.text
    assert np.all(np.isfinite(out.pitch))
    out.t[:] = truth.t
    assert errors(out, truth).pitch_rms_deg < 0.1


def test_clock_jump_back_reanchors_and_keeps_estimating(phone, caplog):
    imu, truth = phone
    t = imu.t.copy()
    k = np.searchsorted(t, LEAD - 3.0)
    t[k:] -= 100.0  # e.g. a bag looping or a phone clock resync
    with caplog.at_level(logging.WARNING, logger="halfcar.estimation"):
        out = PitchEstimator().run(ImuSeries(t, imu.accel, imu.gyro))
    assert out.stats["clock_resets"] == 1 and out.stats["rejected"] == 0
    assert out.flags[k] & Flags.CLOCK_RESET
    assert "clock jumped back" in caplog.text
    out.t[:] = truth.t  # compare against the truth's clock
    assert errors(out, truth).pitch_rms_deg < 0.1


def test_dropped_samples_gap_inflates_covariance_and_recovers(phone, caplog):
    imu, truth = phone
    keep = ~((imu.t > LEAD - 6.0) & (imu.t < LEAD - 4.0))  # 2 s lost
    sub, sub_truth = imu.slice(keep), truth_slice(truth, keep)
    with caplog.at_level(logging.WARNING, logger="halfcar.estimation"):
        out = PitchEstimator().run(sub)
    assert out.stats["gaps"] == 1 and out.stats["max_dt"] > 2.0
    g = np.flatnonzero(out.flags & Flags.GAP)[0]
    assert out.pitch_var[g] > 5 * out.pitch_var[g - 1]
    assert "gap" in caplog.text
    assert errors(out, sub_truth).pitch_rms_deg < 0.1


def test_irregular_and_frequent_drops_at_low_rate(bump):
    noise = ImuNoise(**{**PHONE_NOISE.__dict__, "jitter_std": 0.02, "drop_probability": 0.2})
    imu, truth = synthesize_imu(bump, 10, noise=noise, seed=10)
    assert np.ptp(np.diff(imu.t)) > 0.1
    e = errors(PitchEstimator().run(imu), truth)
    assert e.pitch_rms_deg < 0.15


def test_bursts_of_tiny_steps(phone):
    imu, truth = phone
    # Insert a burst of 50 copies of one sample 10 us apart (a driver flushing its FIFO).
    k = np.searchsorted(imu.t, LEAD - 2.0)
    tb = imu.t[k] + 1e-5 * np.arange(1, 51)
    t = np.concatenate([imu.t[:k + 1], tb, imu.t[k + 1:]])
    rep = np.repeat(imu.accel[k:k + 1], 50, 0)
    acc = np.concatenate([imu.accel[:k + 1], rep, imu.accel[k + 1:]])
    gyr = np.concatenate([imu.gyro[:k + 1], np.repeat(imu.gyro[k:k + 1], 50, 0), imu.gyro[k + 1:]])
    out = PitchEstimator().run(ImuSeries(t, acc, gyr))
    assert out.stats["burst"] == 50 and out.stats["rejected"] == 0
    assert np.all(np.isfinite(out.pitch)) and np.all(out.pitch_var > 0)
    keep = np.ones(len(t), dtype=bool)
    keep[k + 1:k + 51] = False
    out.t = out.t[keep]
    out.pitch = out.pitch[keep]
    out.vertical_acceleration = out.vertical_acceleration[keep]
    assert errors(out, truth).pitch_rms_deg < 0.1


def test_invalid_orientation_is_ignored_not_fatal(bump):
    imu, truth = synthesize_imu(bump, 10, noise=PHONE_NOISE, seed=3, with_orientation=True)
    q = imu.orientation.copy()
    q[30] = np.nan
    q[31] = 0.0
    out = PitchEstimator().run(ImuSeries(imu.t, imu.accel, imu.gyro, q))
    assert out.stats["orientation_rejected"] == 2 and out.stats["rejected"] == 0
    assert not (out.flags[30] & Flags.ORIENTATION_USED)


def test_bad_shapes_name_the_field():
    with pytest.raises(ValueError, match="3 components"):
        PitchEstimator().update(0.0, [0, 9.8], [0, 0, 0])


def truth_slice(truth, keep):
    from halfcar.sim.imu import ImuTruth

    return ImuTruth(*(getattr(truth, f)[keep] for f in (
        "t", "pitch", "pitch_rate", "heave_acceleration", "vertical_acceleration", "accel",
        "gyro")))


def test_rotation_helpers_agree_with_scipy():
    rng = np.random.default_rng(0)
    for _ in range(5):
        roll, pitch = rng.uniform(-0.5, 0.5, 2)
        R = Rotation.from_euler("ZYX", [rng.uniform(-3, 3), pitch, roll])
        f = R.inv().apply([0, 0, 9.81])
        e = PitchEstimator().update(0.0, f, [0, 0, 0])
        assert e.roll == pytest.approx(roll, abs=1e-9) and e.pitch == pytest.approx(pitch, abs=1e-9)
        assert e.vertical_acceleration == pytest.approx(9.81 - 9.80665, abs=1e-9)


def test_offline_smoother_beats_the_filter_and_ends_on_it(phone):
    imu, truth = phone
    acc = imu.accel.copy()
    acc[150, 0] = np.nan  # a rejected row inside the bump window
    fed = ImuSeries(imu.t, acc, imu.gyro)
    filt = PitchEstimator().run(fed)
    smooth = PitchEstimator().run(fed, smooth=True)
    # The last sample has no future: the smoother equals the filter there.
    assert smooth.pitch[-1] == pytest.approx(filt.pitch[-1], abs=1e-12)
    assert smooth.pitch[150] == smooth.pitch[149]
    np.testing.assert_array_equal(smooth.flags, filt.flags)
    assert np.all(smooth.pitch_var <= filt.pitch_var * (1 + 1e-9))
    e_f, e_s = errors(filt, truth), errors(smooth, truth)
    assert e_s.pitch_rms_deg < 0.8 * e_f.pitch_rms_deg
