"""The estimator on the unusual drive, against an independently generated truth (tests/indep):
a car it was not told of, a phone tilted, lying sideways or upside down, a holder that
turns mid-drive, a car that brakes. The truth is the body's pitch, whatever the mount."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from estimator_drives import make_drive, rms_deg, vehicle_of
from indep.car import Car
from indep.effects import Effects

from halfcar.estimation import (
    CheckedEstimator,
    EstimatorConfig,
    Flags,
    ModelEstimator,
    ModelFilterConfig,
    PitchEstimator,
    calibrate_mount,
    lowpass_delay,
)

D = np.radians
#: A car the filter was not told of: springs twice, dampers half the Table 3 SUV's.
OTHER_CAR = Car().with_(kfs=2e5, krs=4e5, bf=2500.0, br=2500.0)


@functools.cache
def drive(name, **kw):
    kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in kw.items()}
    return make_drive(name, **kw)


def scored(d):
    return d.t > 2.0  # after the filters' start-up


def level(d, **kw):
    """The mount from the run-in before the bump (steady driving)."""
    run_in = d.t < d.t_bump - 0.3
    return calibrate_mount(d.imu().slice(run_in), **kw)


def test_nominal_drive_the_check_keeps_the_model_and_its_band_holds_the_truth():
    d = drive("nominal")
    m = scored(d)
    res = CheckedEstimator(vehicle_of(d.car), mount=level(d, forward="x").rotation).run(d.imu())
    assert res.fallback[m].mean() < 0.1
    err = rms_deg(res.pitch, d.pitch, m)
    kin = PitchEstimator(mount=level(d, forward="x").rotation).run(d.imu())
    assert err < 0.06 and err < 0.8 * rms_deg(kin.pitch, d.pitch, m)
    # The 95 % band (1.96 sd of the published variance) holds the truth about 95 % of the time.
    inside = np.abs(res.pitch - d.pitch)[m] < 1.96 * np.sqrt(res.pitch_var[m])
    assert 0.85 <= inside.mean() <= 0.99


def test_a_car_the_model_does_not_know_is_flagged_and_never_worse_than_kinematic():
    d = drive("other car", car=OTHER_CAR)
    m = scored(d)
    mount = level(d, forward="x").rotation
    model = ModelEstimator(None, mount=mount).run(d.imu())  # told the Table 3 SUV
    assert np.nanmax(model.consistency[m]) > 3.0  # the model filter says it does not fit
    res = CheckedEstimator(None, mount=mount).run(d.imu())
    kin = PitchEstimator(mount=mount).run(d.imu())
    assert res.fallback[m].mean() > 0.3
    assert np.all(res.flags[res.fallback] & Flags.FALLBACK)
    assert rms_deg(res.pitch, d.pitch, m) <= 1.05 * rms_deg(kin.pitch, d.pitch, m)


@pytest.mark.parametrize("name,kw", [
    ("tilted, not levelled", {"mount_rpy": (D(2), D(3), 0.0)}),
    ("braking, speed not given", {"effects": Effects(decel=1.0)}),
])
def test_a_degree_sized_error_is_never_published_silently(name, kw):
    d = drive(name, **kw)
    m = scored(d)
    res = CheckedEstimator(vehicle_of(d.car)).run(d.imu())
    big = m & (np.degrees(np.abs(res.pitch - d.pitch)) > 0.5)
    assert big.any()  # the drive is one the filters cannot get right as configured
    flagged = (res.flags & (Flags.MODEL_DISAGREES | Flags.FALLBACK | Flags.TILTED)) != 0
    assert flagged[big].mean() >= 0.95, f"{name}: {np.count_nonzero(big & ~flagged)} silent"


@pytest.mark.parametrize("rpy", [(D(10), 0, 0), (0, D(10), 0), (D(4), D(-7), 0),
                                 (D(90), 0, 0), (D(180), 0, 0), (D(-90), D(5), 0)],
                         ids=["roll10", "pitch10", "roll4pitch-7", "sideways", "upside down",
                              "sideways+pitch5"])
def test_mount_levelled_from_gravity_any_tilt(rpy):
    d = drive("tilted", mount_rpy=rpy)
    m = scored(d)
    cal = level(d, forward="x")  # the phone's x axis stays along the car in these holders
    res = ModelEstimator(vehicle_of(d.car), mount=cal.rotation).run(d.imu())
    assert rms_deg(res.pitch, d.pitch, m) < 0.06
    # The calibration's own doubt is stated, and its error is within the sensor's accel
    # bias (0.05 m/s^2 drawn per axis: ~0.3 deg of tilt) plus three of its sd.
    assert 0 < cal.tilt_std < D(0.2)
    err = (cal.rotation * d.mount.inv()).magnitude()
    assert err < D(0.6) + 3 * cal.tilt_std
    assert "pitch" in cal.describe() and "forward" in cal.describe()


def test_mount_yaw_from_braking_signed_by_the_speed():
    """A phone turned 10 deg about z: the forward axis from the braking's horizontal force,
    gravity from the standstill after the stop."""
    d = drive("yawed braking", mount_rpy=(0.0, 0.0, D(10)), effects=Effects(decel=1.0))
    la = np.gradient(d.speed, d.t)
    cal = calibrate_mount(d.imu(), longitudinal_acceleration=la)
    assert cal.yaw_source == "acceleration"
    assert abs(cal.rpy[2] - D(10)) < D(1.0) + 3 * cal.yaw_std


def test_braking_known_speed_in_the_model():
    """1 m/s^2 braking from before the record to a stop: the load transfer's pitch and the
    accelerometer's a_x are in the model; the mount levelled during braking (a_x taken out,
    the body's steady braking pitch put back)."""
    d = drive("braking", effects=Effects(decel=1.0))
    m = scored(d)
    la = np.gradient(d.speed, d.t)
    run_in = d.t < d.t_bump - 0.3
    vehicle = vehicle_of(d.car)
    cal = calibrate_mount(d.imu().slice(run_in), forward="x", longitudinal_acceleration=la[run_in],
                          body_pitch=ModelEstimator(vehicle).steady_pitch(la[run_in]))
    assert cal.longitudinal_removed
    est = ModelEstimator(vehicle, ModelFilterConfig(cg_height=d.effects.cg_height),
                         mount=cal.rotation)
    res = est.run(d.imu(), longitudinal_acceleration=la)
    assert rms_deg(res.pitch, d.pitch, m) < 0.1
    # The same from the speed alone (its filtered derivative).
    est2 = ModelEstimator(vehicle, ModelFilterConfig(cg_height=d.effects.cg_height),
                          mount=cal.rotation)
    assert rms_deg(est2.run(d.imu(), speed=d.speed).pitch, d.pitch, m) < 0.2
    # Without a_x in the model the same filter is degrees off.
    plain = ModelEstimator(vehicle, mount=cal.rotation).run(d.imu())
    assert rms_deg(plain.pitch, d.pitch, m) > 1.0


def test_steady_braking_pitch_is_the_load_transfer_closed_form():
    """m3 a h on the pitch equation; at steady state the pitch stiffness holds it:
    phi = -m3 a h / (kfs_eff lf^2 + krs_eff lr^2), with each axle's spring in series with its
    tyre (a pure moment: no heave)."""
    v = vehicle_of(Car())
    est = ModelEstimator(v, ModelFilterConfig(cg_height=0.7))
    kf = v.kfs * v.kft / (v.kfs + v.kft)
    kr = v.krs * v.krt / (v.krs + v.krt)
    # Heave and pitch decouple only for kf lf = kr lr; solve the 2x2 static balance instead.
    K = np.array([[kf + kr, kf * v.lf - kr * v.lr], [kf * v.lf - kr * v.lr,
                                                      kf * v.lf ** 2 + kr * v.lr ** 2]])
    x3, phi = np.linalg.solve(K, [0.0, v.m3 * (-1.0) * 0.7])
    assert est.steady_pitch(-1.0) == pytest.approx(-phi, rel=1e-9)


def test_kinematic_filter_starts_from_gravity_less_a_given_braking():
    d = drive("braking", effects=Effects(decel=1.0))
    la = np.gradient(d.speed, d.t)
    mount = level(d, forward="x", longitudinal_acceleration=la[d.t < d.t_bump - 0.3]).rotation
    res = PitchEstimator(EstimatorConfig(), mount=mount).run(d.imu(), longitudinal_acceleration=la)
    assert np.degrees(abs(res.pitch[0] - d.pitch[0])) < 0.5  # was 5.8 deg (a_x / g)


@pytest.mark.parametrize("kind", ["model", "checked"])
def test_the_node_pipeline_says_on_diagnostics_when_the_model_disagrees(kind):
    from halfcar_estimator.pipeline import WARN, EstimatorPipeline

    def diagnostics_after(d):
        pipe = EstimatorPipeline({"filter": kind})
        pipe.estimator.set_mount(level(d, forward="x").rotation)
        levels, values = [], []
        for i in range(len(d.t)):
            pipe.process(d.t[i], d.accel[i], d.gyro[i])
            if i % 10 == 9:
                lv, msg, val = pipe.diagnostics()
                levels.append((lv, msg))
                values.append(val)
        return levels, values

    levels, values = diagnostics_after(drive("other car", car=OTHER_CAR))
    assert any(v["model_disagrees"] for v in values)
    assert any(lv >= WARN and "model" in msg for lv, msg in levels)
    if kind == "checked":
        assert values[-1]["fallback_samples"] > 0
    levels, values = diagnostics_after(drive("nominal"))
    assert not any(v["model_disagrees"] for v in values)


@pytest.mark.parametrize("rate", [10.0, 100.0])
def test_a_mount_that_turns_mid_drive_is_detected_and_levelled_again(rate):
    """The holder turns 3 deg in pitch and 2 deg in roll at t = 6 s: within ~1.5 s the
    checked filter says so (MOUNT_SHIFT), levels the mount again and is back on the truth
    (it stayed ~1.8 deg off, every filter did)."""
    d = drive("mount turns", rate=rate, shift_at=6.0, shift_rpy=(D(2), D(3), 0.0))
    est = CheckedEstimator(vehicle_of(d.car), mount=level(d, forward="x").rotation)
    res = est.run(d.imu())
    assert est.counts["mount_shifts"] == 1
    t_flag = d.t[np.flatnonzero(res.flags & Flags.MOUNT_SHIFT)[0]]
    assert 6.0 < t_flag < 7.6
    after = d.t > t_flag + 1.5
    assert rms_deg(res.pitch, d.pitch, after) < 0.1
    # The mount in use is the turned one (to within the levelling's accel-bias share).
    turned = d.mount * __import__("scipy").spatial.transform.Rotation.from_euler(
        "xyz", (D(2), D(3), 0.0))
    assert (est.mount * turned.inv()).magnitude() < D(0.8)


def test_no_mount_shift_is_seen_on_a_bump_or_a_known_braking():
    for d, la in ((drive("nominal"), None),
                  (drive("braking", effects=Effects(decel=1.0)), "speed")):
        la = None if la is None else np.gradient(d.speed, d.t)
        mount = level(d, forward="x", **({} if la is None else {
            "longitudinal_acceleration": la[d.t < d.t_bump - 0.3]})).rotation
        est = CheckedEstimator(vehicle_of(d.car), mount=mount)
        est.run(d.imu(), longitudinal_acceleration=la)
        assert est.counts["mount_shifts"] == 0


def test_mount_from_gravity_of_an_accelerometer_only_phone():
    """REP-145 phone without a gyro (the importers' --level): the still test is |a| alone,
    and the levelling is the one with the gyro's to within the noise."""
    from halfcar.io import series

    d = drive("tilted", mount_rpy=(D(4), D(-7), 0.0))
    run_in = d.t < d.t_bump - 0.3
    acc_only = series.make_imu_series(d.t[run_in], d.accel[run_in], None, None, "phone", {})
    assert acc_only.gyro is None
    a = calibrate_mount(acc_only, forward="x")
    b = level(d, forward="x")
    assert (a.rotation * b.rotation.inv()).magnitude() < 3 * max(a.tilt_std, b.tilt_std) + D(0.05)
    assert (a.rotation * d.mount.inv()).magnitude() < D(0.6)


@pytest.mark.parametrize("name,kw", [("nominal", {}), ("other car", {"car": OTHER_CAR})])
def test_the_published_band_holds_the_truth_at_100_hz(name, kw):
    """At 100 Hz neither filter's covariance holds the error of a model or sensor chain that
    is not quite the data's (the band held the truth 36-42 % of the time); the published
    variance adds what the two covariances do not explain of the filters' windowed squared
    difference. The filters get the phone's noise measured on the run-in."""
    d = drive(name, rate=100.0, **kw)
    m = scored(d)
    cal = level(d, forward="x")
    noise = cal.measured_noise()  # the phone's own noise, measured on the run-in
    res = CheckedEstimator(vehicle_of(d.car) if name == "nominal" else None,
                           ModelFilterConfig.for_imu(**noise, sensor_delay=lowpass_delay(40.0)),
                           EstimatorConfig.for_imu(**noise), mount=cal.rotation).run(d.imu())
    inside = np.abs(res.pitch - d.pitch)[m] < 1.96 * np.sqrt(res.pitch_var[m])
    # One seed: the model's own band is a little wide here (98-99.6 %); the whole
    # disagreement added to it held the truth 100 % of the time, which this catches.
    assert 0.88 <= inside.mean() <= 0.998


@pytest.mark.parametrize("rate", [10.0, 100.0, 400.0])
def test_braking_to_a_stop_the_rear_tyre_never_meets_the_bump(rate):
    """1 m/s^2 braking, the speed known (a GPS's): the car stops 0.8 m past the bump, so its
    rear tyre (a wheelbase behind) never reaches it. The rear road is the front road a
    wheelbase of *travel* earlier: keyed by the mean speed's delay instead, the rear tyre
    "met" the bump 2.4 s after the front, after the stop (a 4 cm phantom under the rear
    axle, the checked filter at 0.034 / 0.041 deg and its band at 79 / 59 % at 100 / 400 Hz,
    falling back 30 % of the time at 400 Hz). And the kinematic filter's standstill (zero
    rates) must wait for the car to stop rocking, or the check takes its error for the
    model's."""
    d = drive("braking", rate=rate, effects=Effects(decel=1.0))
    m = scored(d)
    la = np.gradient(d.speed, d.t)
    run_in = d.t < d.t_bump - 0.3
    vehicle = vehicle_of(d.car)
    mcfg = ModelFilterConfig(cg_height=d.effects.cg_height)
    cal = calibrate_mount(d.imu().slice(run_in), forward="x", longitudinal_acceleration=la[run_in],
                          body_pitch=ModelEstimator(vehicle, mcfg).steady_pitch(la[run_in]))
    noise = cal.measured_noise()
    phone = rate <= 10
    base = ModelFilterConfig() if phone else ModelFilterConfig.for_imu()
    mcfg = ModelFilterConfig(**{**base.__dict__, **noise, "cg_height": d.effects.cg_height,
                                "speed": float(np.mean(d.speed)),
                                "sensor_delay": lowpass_delay(20.0 if phone else
                                                              40.0 if rate <= 100 else 100.0)})
    kin = EstimatorConfig() if phone else EstimatorConfig.for_imu()
    kcfg = EstimatorConfig(**{**kin.__dict__, **noise})
    model = ModelEstimator(vehicle, mcfg, mount=cal).run(d.imu(), speed=d.speed,
                                                        longitudinal_acceleration=la)
    t_stop = d.meta["motion"].meta["v0"] / d.effects.decel
    after = d.t > t_stop
    assert np.max(np.abs(model.road[after, 1])) < 0.25 * 0.04  # the bump is 4 cm
    assert np.max(np.abs(model.road[:, 0])) > 0.5 * 0.04  # the front tyre did cross it
    res = CheckedEstimator(vehicle, mcfg, kcfg, mount=cal).run(
        d.imu(), speed=d.speed, longitudinal_acceleration=la)
    assert res.fallback[m].mean() < 0.05
    err = rms_deg(res.pitch, d.pitch, m)
    assert err < (0.045 if phone else 0.025)
    inside = np.abs(res.pitch - d.pitch)[m] < 1.96 * np.sqrt(res.pitch_var[m])
    assert inside.mean() >= 0.9


def test_levelled_at_rest_after_the_stop_the_check_allows_the_kinematic_gain_error():
    """The same braking at 100 Hz, the mount levelled over the whole drive: with the known
    acceleration, gravity comes from the standing samples after the stop (``a0 = 0``), so
    the kinematic filter, which has no x-gain state, is ``k a / g`` off *during* the braking.
    The check must count that (``kinematic_mount_var`` from ``a - a0``): counting ``a0``
    alone, the output fell back to the kinematic filter on 73 % of the drive, the braking
    included. (Still left: the kinematic filter takes ~1.5 s after the stop to shed the
    braking's error, which the allowance, dropping to 0 at the stop, does not cover; the
    output may fall back there.)"""
    d = drive("braking", rate=100.0, effects=Effects(decel=1.0))
    m = scored(d)
    la = np.gradient(d.speed, d.t)
    vehicle = vehicle_of(d.car)
    h = {"cg_height": d.effects.cg_height}
    cal = calibrate_mount(d.imu(), forward="x", longitudinal_acceleration=la,
                          body_pitch=ModelEstimator(vehicle, ModelFilterConfig(**h)
                                                    ).steady_pitch(la))
    assert abs(cal.level_acceleration) < 0.05  # levelled standing
    noise = cal.measured_noise()
    mcfg = ModelFilterConfig(**{**ModelFilterConfig.for_imu().__dict__, **noise, **h,
                                "sensor_delay": lowpass_delay(40.0)})
    kcfg = EstimatorConfig(**{**EstimatorConfig.for_imu().__dict__, **noise})
    est = CheckedEstimator(vehicle, mcfg, kcfg, mount=cal)
    res = est.run(d.imu(), speed=d.speed, longitudinal_acceleration=la)
    braking = m & (d.t < d.meta["motion"].meta["v0"] / d.effects.decel)
    assert res.fallback[braking].mean() < 0.05
    assert rms_deg(res.model_pitch, d.pitch, m) < 0.025  # the model itself is right


def test_after_a_mount_turn_at_10_hz_the_new_level_averages_enough_samples():
    """The holder turns 3 deg at 6 s, a 10 Hz phone. The first re-levelling (0.3 s of
    gravity: ~3 samples of a phone's noise) is refined on every still sample that follows
    until its stated doubt is under ``relevel_std`` or ``relevel_max`` is up; the new mount's
    pitch is then within three of its stated doubts of the truth (it was 0.1 deg off on
    3 samples), and the estimate after the refinement stays on the truth."""
    from scipy.spatial.transform import Rotation

    d = drive("mount turns", shift_at=6.0, shift_rpy=(0.0, D(3), 0.0))
    cal = level(d, forward="x")
    est = CheckedEstimator(vehicle_of(d.car), mount=cal.rotation)
    res = est.run(d.imu())
    assert est.counts["mount_shifts"] == 1
    assert est.relevel_samples >= 20 and 0 < est.relevel_std < D(0.1)
    assert est.check_summary()["relevel_std_rad"] == est.relevel_std
    # The calibration's own error (the accelerometer's bias taken for tilt) stays in both.
    turned = Rotation.from_euler("xyz", (0.0, D(3), 0.0)) * d.mount
    before = (cal.rotation * d.mount.inv()).as_rotvec()[1]
    after = (est.mount * turned.inv()).as_rotvec()[1]
    assert abs(after - before) < 3 * est.relevel_std / np.sqrt(2)
    assert rms_deg(res.pitch, d.pitch, d.t > 8.0) < 0.08


def test_the_distance_that_keys_the_rear_road_is_the_speed_integrated():
    """Given the speed, the distance is its integral; given only a_x, the speed at the start
    (the config's) carried on by it, stopping at 0: a braking from v0 at a stops at
    v0^2 / (2 a) (closed form). Neither: the config's speed throughout."""
    t = np.arange(0.0, 8.0, 0.01)
    acc = np.tile([0.0, 0.0, 9.81], (len(t), 1))
    gyro = np.zeros((len(t), 3))
    v0, a = 3.0, 1.0
    for speed, la, expect in ((np.full(len(t), 2.0), None, 2.0 * t[-1]),
                              (None, np.full(len(t), -a), v0 ** 2 / (2 * a)),
                              (None, None, v0 * t[-1])):
        est = ModelEstimator(None, ModelFilterConfig(speed=v0))
        for i in range(len(t)):
            est.update(t[i], acc[i], gyro[i], speed=None if speed is None else speed[i],
                       longitudinal_acceleration=None if la is None else la[i])
        assert est.distance == pytest.approx(expect, rel=1e-3)
    assert est.travel_speed == v0
