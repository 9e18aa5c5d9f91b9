"""Changing speed as an input of the fit: a braking drive made by the independent generator.

tests/indep brakes its car at a constant 1 m/s^2 (its own path, its own pitch moment from the
load transfer), 8 -> 5 m/s across the paper's bump; the bag holds the phone's /imu and a
wheel-speed-like /speed (geometry_msgs/TwistStamped, 10 Hz, 0.02 m/s noise), read back by
the project's readers.
"""

import argparse

import numpy as np
import pytest
from indep import CHAINS, Car, Effects, integrate, measure
from roadgen import ParabolaBump, write_drive_bag

from halfcar.calibration.fit import calibrate
from halfcar.calibration.measured_drive import FitError, drive_effects, drive_from_imu
from halfcar.calibration.speed_profile import SpeedProfile, read_speed_profile, speed_effect
from halfcar.io.bag_read import read_imu
from halfcar.roads.profiles import ParabolicBump
from halfcar.vehicle.params import VehicleParams

DECEL, T_BUMP, DURATION, V_BUMP = 1.0, 1.2, 3.0, 6.8
START = VehicleParams().replace(kfs=110_000.0, bf=4_500.0)
NOISE = {"accel_x": 0.02, "accel_z": 0.02, "gyro_y": 0.002}  # the phone's, stated


def _braking(tmp_path_factory, chain, noise):
    fx = Effects(decel=DECEL, cg_height=0.6)
    m = integrate(Car(), fx, ParabolaBump(), speed=V_BUMP, t_bump=T_BUMP, duration=DURATION,
                  rtol=1e-9, atol=1e-11)
    s = measure(m, fx, CHAINS[chain], seed=5)
    ts = np.arange(0.0, DURATION, 0.1)
    v = m.meta["v0"] - DECEL * ts + np.random.default_rng(1).normal(0, 0.02, ts.size)
    bag = write_drive_bag(tmp_path_factory.mktemp("brake") / "bag", s, ts, v)
    imu = read_imu(bag)
    prof = read_speed_profile(bag, offset_ns=imu.meta.get("time_offset_ns", 0))
    # the scenario's speed: a round guess of the mean
    return bag, imu, prof, drive_from_imu(imu, 6.5, name="braking", noise=noise)


@pytest.fixture(scope="module")
def braking(tmp_path_factory):
    return _braking(tmp_path_factory, "phone100_lpf40", NOISE)


def test_a_10hz_phone_under_braking_is_aligned_with_the_speed(tmp_path_factory):
    """At 10 Hz (below the wheel hop) the chi-square is sharp in t_bump: the arrival found at
    constant speed is refined on a fine grid with the measured speed."""
    _, _, prof, drive = _braking(tmp_path_factory, "phone10_lpf20",
                                 {"accel_x": 0.03, "accel_z": 0.03, "gyro_y": 0.003})
    flat = calibrate(drive, START, ParabolicBump(), ["kfs", "bf"])
    res = calibrate(drive.with_speed_profile(prof), START, ParabolicBump(), ["kfs", "bf"])
    assert res.chi2 <= 1.05 * flat.chi2 and res.s2 < 1.5
    assert res.estimates["t_bump[0]"] == pytest.approx(T_BUMP, abs=0.02)
    assert res.estimates["kfs"] == pytest.approx(100_000, rel=0.05)
    assert res.estimates["bf"] == pytest.approx(5_000, rel=0.05)


def test_the_bags_speed_is_read_on_the_imus_clock(braking):
    _, imu, prof, _ = braking
    assert prof is not None and len(prof) == 30
    assert prof.speed[0] == pytest.approx(8.0, abs=0.1) and prof.speed[-1] == pytest.approx(
        5.1, abs=0.1)
    assert abs(prof.t[0] - imu.t[0]) < 0.05  # one clock for both topics
    assert np.median(prof.acceleration(prof.t)) == pytest.approx(-DECEL, abs=0.03)


def test_braking_drive_fits_far_better_with_the_measured_speed(braking):
    _, _, prof, drive = braking
    flat = calibrate(drive, START, ParabolicBump(), ["kfs", "bf"])
    with_speed = calibrate(drive.with_speed_profile(prof), START, ParabolicBump(),
                           ["kfs", "bf"])
    # the noise is stated: both chi-squares are on the same weights
    assert with_speed.chi2 < flat.chi2 / 3
    assert with_speed.s2 < 1.6 < 4 < flat.s2
    # the deceleration is a model input now, not an accelerometer bias
    assert abs(with_speed.nuisance[0]["accel_bias_x"]) < 0.1
    assert flat.nuisance[0]["accel_bias_x"] == pytest.approx(-DECEL, abs=0.1)
    # heave at the bump is explained at the speed the car really had there
    az = [r.residual_ss[0]["accel_z"] for r in (flat, with_speed)]
    assert az[1] < az[0] / 4
    est = with_speed.estimates
    assert est["kfs"] == pytest.approx(100_000, rel=0.02)
    assert est["bf"] == pytest.approx(5_000, rel=0.03)
    assert est["t_bump[0]"] == pytest.approx(T_BUMP, abs=0.01)
    # the predictions use the same speed
    pred = with_speed.predictions()[0]["accel_x"]
    assert np.sqrt(np.mean((pred - drive.channels["accel_x"]) ** 2)) < 0.04


def test_the_speed_effect_moves_the_tyre_by_the_profiles_integral():
    prof = SpeedProfile.from_samples([0.0, 1.0, 2.0, 3.0], [8.0, 7.0, 6.0, 5.0])
    e = speed_effect(prof, t0=0.5, v_ref=6.5)
    from halfcar.effects import Context

    ctx = Context(p={"m3": np.array([[1749.0]])}, v=e.bind(1), batch=1, speed=6.5)
    t = np.array([0.0, 1.0, 2.0])
    # from recording time 0.5 s: 7.5 m/s falling by 1 m/s^2 -> x = 7.5 t - t^2 / 2
    assert np.allclose(e.front_position(ctx, t, 10.0, 6.5)[0], 10.0 + 7.5 * t - 0.5 * t**2)
    # speed_scale 1.1 scales the measured speed
    assert np.allclose(e.front_position(ctx, t, 0.0, 6.5 * 1.1)[0], 1.1 * (7.5 * t - 0.5 * t**2))
    # braking pitches the nose down (paper sign: + nose-up): m3 a h
    F = e.external_force(ctx, t, None, None)
    assert np.allclose(F[0, :, 3], 1749.0 * -1.0 * 0.6, rtol=0.02)
    # a batched copy keeps its profile
    b = type(e)(h_cg=np.array([0.5, 0.7]))
    assert b.profile is prof


def test_drive_effects_adds_the_speed_once_and_refuses_a_second_profile(braking):
    from halfcar.effects.library import BrakingPitch

    _, _, prof, drive = braking
    d = drive.with_speed_profile(prof)
    assert drive_effects(drive, []) == []
    effs = drive_effects(d, [])
    assert [e.name for e in effs] == ["measured_speed"]
    assert drive_effects(d, effs) == effs  # already in: unchanged
    # a copy of the drive keeps its speed
    assert d.window(0.5, 2.5).speed_profile is prof and d.with_noise(None).speed_profile is prof
    with pytest.raises(FitError, match="braking_pitch"):
        drive_effects(d, [BrakingPitch()])


def test_fit_and_compare_read_the_bags_speed(braking):
    from halfcar.cli._drives import _with_measured_speed

    bag, imu, prof, drive = braking
    got = _with_measured_speed(argparse.Namespace(), drive, bag, imu)
    assert got.speed_profile is not None and np.allclose(got.speed_profile.speed, prof.speed)
    off = _with_measured_speed(argparse.Namespace(constant_speed=True), drive, bag, imu)
    assert off.speed_profile is None


def test_compare_follows_the_measured_speed_given_its_effects(braking):
    """compare() on a drive with a measured speed: the model and the alignment both follow
    it (drive_effects inside compare; passing its effects too changes nothing)."""
    from halfcar.analysis.compare import compare

    _, _, prof, drive = braking
    d = drive.with_speed_profile(prof)
    truth = VehicleParams()
    flat = compare(drive, truth, ParabolicBump())
    followed = compare(d, truth, ParabolicBump())
    again = compare(d, truth, ParabolicBump(), effects=drive_effects(d, []))
    np.testing.assert_allclose(again.model["accel_z"], followed.model["accel_z"], rtol=0,
                               atol=1e-12)
    rms = [np.sqrt(np.mean((c.model["accel_z"] - c.measured["accel_z"]) ** 2))
           for c in (flat, followed)]
    assert rms[1] < rms[0] / 2
    assert rms[1] < 0.04


def test_auto_smoothing_keeps_the_differentiated_noise_small():
    from halfcar.calibration.speed_profile import ACCEL_NOISE, auto_smoothing

    rng = np.random.default_rng(4)
    t = np.arange(0.0, 30.0, 0.1)
    for sv in (0.0, 0.01, 0.02, 0.04):
        v = 8.0 - 0.1 * t + rng.normal(0, sv, t.size)
        span = auto_smoothing(t, v)
        prof = SpeedProfile.from_samples(t, v, smoothing="auto")
        assert prof.smoothing == span
        a = prof.acceleration(t[30:-30])  # inside: away from the ends
        assert np.std(a) < 1.6 * ACCEL_NOISE or span == 4.0
        assert np.mean(a) == pytest.approx(-0.1, abs=0.01)
    assert auto_smoothing(t, 8.0 - 0.1 * t) == 1.0  # a clean speed keeps the short span
    with pytest.raises(ValueError, match="auto"):
        SpeedProfile.from_samples(t, 8.0 - 0.1 * t, smoothing="smooth")
