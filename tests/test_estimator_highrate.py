"""The model filter at 100-400 Hz on the independent drives (tests/indep): what the sensor
does between the car and the samples, modelled rather than tuned per rate.

* levelling the mount on gravity cannot tell an accelerometer's x bias from a tilt; the
  levelled frame keeps a residual pitch through which the bump's heave acceleration leaks
  into x -- the filter's ``mount_pitch_residual`` state;
* the phone's own low-pass delays its samples by its group delay -- ``sensor_delay``;
* the per-sample noise is the phone's, measured on the run-in (``MountCalibration``);
* a mount levelled under a known braking takes the accelerometer's x scale error times the
  deceleration for a tilt -- the filter's ``accel_gain_x`` state, which the stop shows.
"""

from __future__ import annotations

import math
from dataclasses import replace

import estimator_drives
import numpy as np
import pytest
from estimator_drives import CHAINS, chain_at, make_drive, rms_deg, vehicle_of
from indep.effects import Effects
from scipy import signal
from scipy.spatial.transform import Rotation

from halfcar.estimation import ModelEstimator, ModelFilterConfig, calibrate_mount, lowpass_delay
from halfcar.estimation.model_filter import DM, KX


def _level(d):
    return calibrate_mount(d.imu().slice(d.t < d.t_bump - 0.3), forward="x")


def _run(d, cal, **over):
    cfg = ModelFilterConfig.for_imu(**{**cal.measured_noise(), **over})
    return ModelEstimator(vehicle_of(d.car), cfg, mount=cal.rotation).run(d.imu())


def test_the_residual_mount_pitch_is_the_accelerometer_bias_the_levelling_took_as_tilt():
    d = make_drive("nominal", rate=400.0, seed=0)
    cal = _level(d)
    # The levelled frame against the vehicle's: its pitch about y is what gravity could not
    # tell from the x bias (0.05 m/s^2 a drive: ~0.3 deg).
    resid = (cal.rotation * d.mount.inv()).inv()
    true_dm = resid.as_rotvec()[1]
    assert abs(true_dm) > math.radians(0.05)  # the case is there to be found
    res = _run(d, cal, sensor_delay=lowpass_delay(100.0))
    m = d.t > 2.0
    dm, sd = res.states[-1, DM], math.sqrt(res.covariance[-1, DM, DM])
    assert abs(dm - true_dm) < 3.0 * sd
    assert sd < 0.3 * ModelFilterConfig().mount_tilt_std0  # the bump made it observable
    without = _run(d, cal, sensor_delay=lowpass_delay(100.0), mount_tilt_std0=0.0)
    # Without the state the filter took the leak as pitch and x bias (0.1-0.14 deg).
    assert rms_deg(res.pitch, d.pitch, m) < 0.2 * rms_deg(without.pitch, d.pitch, m)


def test_lowpass_delay_is_the_group_delay_of_the_butterworth():
    b, a = signal.butter(2, 2 * np.pi * 40.0, analog=True)
    w = 2 * np.pi * np.array([0.01, 0.1])  # well below the cutoff
    h = signal.freqs(b, a, worN=w)[1]
    phase = np.unwrap(np.angle(h))
    delay = -(phase[1] - phase[0]) / (w[1] - w[0])
    assert lowpass_delay(40.0) == pytest.approx(delay, rel=1e-3)
    assert lowpass_delay(None) == 0.0
    with pytest.raises(ValueError, match="cutoff"):
        lowpass_delay(-1.0)


@pytest.mark.parametrize("rate,cutoff", [(100.0, 40.0), (400.0, 100.0)])
def test_modelling_the_sensor_lowpass_takes_its_lag_out_of_the_pitch(rate, cutoff):
    d = make_drive("nominal", rate=rate, seed=1)
    assert chain_at(rate).cutoff == cutoff
    cal = _level(d)
    m = d.t > 2.0
    with_delay = rms_deg(_run(d, cal, sensor_delay=lowpass_delay(cutoff)).pitch, d.pitch, m)
    without = rms_deg(_run(d, cal).pitch, d.pitch, m)
    assert with_delay < 0.85 * without


@pytest.mark.parametrize("rate", [10.0, 100.0, 400.0])
def test_the_calibration_measures_the_phones_noise(rate):
    d = make_drive("nominal", rate=rate, seed=2)
    cal = _level(d)
    chain = chain_at(rate)
    assert cal.accel_noise == pytest.approx(chain.accel_noise, rel=0.15)
    assert cal.gyro_noise == pytest.approx(chain.gyro_noise, rel=0.15)
    assert set(cal.measured_noise()) == {"accel_std", "gyro_std"}
    assert CHAINS  # the chains the drives use
    assert isinstance(cal.rotation, Rotation)


def _braking_with_a_known_x_gain(monkeypatch, gain):
    """The braking drive at 400 Hz with the chain's own scale errors off and the phone's x
    axis ``1 + gain`` (the mount is level and forward: the phone's x is the car's)."""
    chain = estimator_drives.chain_at
    monkeypatch.setattr(estimator_drives, "chain_at",
                        lambda rate: replace(chain(rate), accel_scale=0.0))
    d = make_drive("braking", rate=400.0, seed=0, effects=Effects(decel=1.0))
    d.accel[:, 0] *= 1.0 + gain
    la = np.gradient(d.speed, d.t)
    sel = d.t < d.t_bump - 0.3
    # No speed given: the distance that keys the rear road is the speed at the start carried
    # on by the known a_x (from the mean speed instead, the car "stopped" 0.75 m in).
    base = ModelFilterConfig.for_imu(cg_height=d.effects.cg_height,
                                     speed=float(d.speed[0]),
                                     sensor_delay=lowpass_delay(chain_at(400.0).cutoff))
    bp = ModelEstimator(vehicle_of(d.car), base).steady_pitch(la[sel])
    cal = calibrate_mount(d.imu().slice(sel), forward="x", longitudinal_acceleration=la[sel],
                          body_pitch=bp)
    return d, la, cal, ModelFilterConfig(**{**base.__dict__, **cal.measured_noise()})


def test_the_accel_gain_state_finds_a_1_percent_x_scale_on_a_braking_drive(monkeypatch):
    gain = 0.01
    d, la, cal, cfg = _braking_with_a_known_x_gain(monkeypatch, gain)
    assert cal.level_acceleration == pytest.approx(-1.0, abs=0.05)  # levelled braking
    res = ModelEstimator(vehicle_of(d.car), cfg, mount=cal).run(
        d.imu(), longitudinal_acceleration=la)
    without = ModelEstimator(vehicle_of(d.car), replace(cfg, accel_gain_bound=0.0),
                             mount=cal).run(d.imu(), longitudinal_acceleration=la)
    k, sd = res.states[-1, KX], math.sqrt(res.covariance[-1, KX, KX])
    assert abs(k - gain) < 3.0 * sd
    assert sd < 0.2 * 0.5 * cfg.accel_gain_bound  # the stop made it observable
    # After the stop (its 1 s transient over): without the state the gain's k a_x, levelled
    # away as tilt, is a pitch offset of about k a_x / g (0.06 deg).
    t_stop = d.meta["motion"].meta["v0"] / d.effects.decel
    m = d.t > t_stop + 1.0
    off = rms_deg(without.pitch, d.pitch, m)
    assert off > 0.5 * math.degrees(gain * d.effects.decel / 9.81)
    assert rms_deg(res.pitch, d.pitch, m) < 0.4 * off
    # Over the whole drive too (with the rear road keyed by time, not distance, its phantom
    # bump after the stop met the believed gain: 0.046 deg with the state, 0.031 without).
    whole = d.t > 2.0
    assert rms_deg(res.pitch, d.pitch, whole) < 0.7 * rms_deg(without.pitch, d.pitch, whole)
