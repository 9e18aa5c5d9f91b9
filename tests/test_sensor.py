"""The IMU's signal chain (halfcar.sim.sensor_chain) and a diagnosis that does not mistake it for a
tyre.

The diagnosis tests generate phone-like drives (a 2nd-order low-pass near 20 Hz, stamp
jitter and latency, dropped samples, a gyro bias) that the diagnosis is not told about:
controls (noise only, a mis-set vehicle) must give ``none``, where an ideal-sensor model
was fooled into ``tire_enveloping`` by effects that soften the wheel hop the way the
sensor's filter does; an effect drive must still be named.
"""

from dataclasses import replace

import numpy as np
import pytest
from hidden_cases import HiddenCase, make_drive

from halfcar import VehicleParams
from halfcar.analysis.diagnose import diagnose
from halfcar.calibration.alignment import simulate_drive
from halfcar.calibration.fit import calibrate
from halfcar.io.scenario import ScenarioError, scenario_from_dict
from halfcar.roads.profiles import ParabolicBump
from halfcar.sim.imu import PHONE_NOISE
from halfcar.sim.sensor_chain import SensorChain, SensorError, lowpass, sense

CHAIN = SensorChain(cutoff_hz=20.0, order=2, latency=0.01, gyro_bias=(0.0, 0.004, 0.0))
NOISE = replace(PHONE_NOISE, jitter_std=0.004, drop_probability=0.05)
#: the effects that soften wheel hop: the ones a sensor low-pass can be mistaken for
SOFTENING = ("tire_enveloping", "tire_damping", "wheel_liftoff")


def test_lowpass_has_the_butterworth_gain_and_phase_and_starts_at_rest():
    fs, fc = 4000.0, 20.0
    t = np.arange(0, 2.0, 1 / fs)
    for f in (5.0, 20.0, 40.0):
        y = lowpass(np.sin(2 * np.pi * f * t), fs, fc, order=2)
        tail = t > 1.0
        # steady-state gain of a 2nd-order Butterworth: 1 / sqrt(1 + (f / fc)^4)
        gain = np.sqrt(2 * np.mean(y[tail] ** 2))
        assert gain == pytest.approx(1 / np.sqrt(1 + (f / fc) ** 4), rel=0.01)
    # at the cutoff the phase lag is 90 degrees: the output crosses zero at the input's peak
    y = lowpass(np.sin(2 * np.pi * fc * t), fs, fc)
    peaks = np.flatnonzero((t > 1.0) & (np.abs(np.sin(2 * np.pi * fc * t)) > 0.99999))
    assert np.max(np.abs(y[peaks])) < 0.01
    # a constant in gives the constant out from the first sample (started in steady state)
    assert np.allclose(lowpass(np.full(100, 9.81), fs, fc), 9.81)
    # causal: nothing before an impulse
    x = np.zeros(400)
    x[200] = 1.0
    assert np.all(lowpass(x, fs, fc)[:200] == 0)
    # a cutoff the grid cannot represent leaves the signal alone
    assert np.array_equal(lowpass(x, 100.0, 60.0), x)


def test_sense_samples_late_stamps_and_applies_scale_and_bias():
    t = np.arange(0, 2.0, 0.001)
    ramp = np.stack([t, 2 * t, 9.81 + 0 * t], axis=1)
    chain = SensorChain(latency=0.02, accel_scale=(1.0, 1.0, 1.01), accel_bias=(0.1, 0, 0),
                        gyro_bias=(0, 0.004, 0))
    stamps = np.array([0.5, 1.0, 1.5])
    acc, gyr, _ = sense(t, ramp, ramp, stamps, chain)
    assert np.allclose(acc[:, 0], stamps - 0.02 + 0.1)  # measured at stamp - latency
    assert np.allclose(acc[:, 2], 1.01 * 9.81)
    assert np.allclose(gyr[:, 1], 2 * (stamps - 0.02) + 0.004)
    with pytest.raises(SensorError, match="cutoff_hz"):
        SensorChain(cutoff_hz=-3)
    with pytest.raises(SensorError, match="order"):
        SensorChain(cutoff_hz=20, order=0)


def test_scenario_declares_the_sensor_chain_and_names_bad_keys():
    base = {"speed": 1.27, "road": {"type": "bump"}}
    s = scenario_from_dict({**base, "imu": {"sensor": {"cutoff_hz": 18, "order": 2,
                                                       "latency_s": 0.004}}})
    assert s.imu.sensor == SensorChain(cutoff_hz=18.0, order=2, latency=0.004)
    assert scenario_from_dict(s.to_dict()).imu.sensor == s.imu.sensor
    assert scenario_from_dict(base).imu.sensor is None
    assert any("sensor chain not given" in n for n in scenario_from_dict(base).notes())
    with pytest.raises(ScenarioError, match="imu.sensor.cutoff"):
        scenario_from_dict({**base, "imu": {"sensor": {"cutoff": 18}}})
    with pytest.raises(ScenarioError, match="cutoff_hz"):
        scenario_from_dict({**base, "imu": {"sensor": {"cutoff_hz": "fast"}}})


def test_simulated_drive_goes_through_the_chain():
    veh, road = VehicleParams(), ParabolicBump()
    ideal = simulate_drive(veh, road, 4.0, rate=100.0, t_bump=1.0, duration=4.0)
    phone = simulate_drive(veh, road, 4.0, rate=100.0, t_bump=1.0, duration=4.0,
                           sensor=SensorChain(cutoff_hz=15.0))
    # at rest the filter changes nothing; over the bump it removes wheel-hop content
    rest = ideal.t < 0.9
    assert np.allclose(ideal.accel[rest], phone.accel[rest], atol=1e-9)
    hf = np.diff(ideal.accel[:, 2], 2), np.diff(phone.accel[:, 2], 2)
    assert np.sum(hf[1] ** 2) < 0.5 * np.sum(hf[0] ** 2)


def test_unknown_cutoff_is_estimated_as_a_nuisance():
    drive = make_drive(HiddenCase("noise_only", None, truth={}, rate=100.0, speed=2.0),
                       seed=4, sensor=CHAIN, noise=NOISE, duration=5.0)
    res = calibrate(drive, VehicleParams(), ParabolicBump(), [],
                    nuisance=("t_bump", "gyro_bias", "speed_scale", "sensor_cutoff"),
                    reweight=False, sim_rate=400.0)
    fc = res.nuisance[0]["sensor_cutoff"]
    # the fit starts at CUTOFF_START (25 Hz): it must move to the chain's 20 Hz
    assert fc == pytest.approx(CHAIN.cutoff_hz, rel=0.05), fc
    assert "sensor_cutoff[0]" in res.names  # a fitted coordinate: counted in BIC's k


def _phone_drive(case, seed):
    return make_drive(replace(case, rate=100.0), seed=seed, sensor=CHAIN, noise=NOISE,
                      duration=5.0)


@pytest.mark.parametrize("case", [
    HiddenCase("noise_only", None, truth={}),
    HiddenCase("parameter_mismatch", None, truth={"kfs": 125_000.0, "krs": 170_000.0,
                                                  "bf": 4000.0, "br": 6000.0}),
], ids=lambda c: c.name)
def test_controls_through_a_phone_sensor_give_none(case):
    drive = _phone_drive(case, seed=3)
    d = diagnose(drive, VehicleParams(), ParabolicBump(), candidates=SOFTENING, evidence=False)
    assert d.verdict == "none", "\n".join(d.summary)
    # and when the chain is known, it is used as stated (no cutoff nuisance)
    known = diagnose(drive, VehicleParams(), ParabolicBump(), candidates=SOFTENING,
                     evidence=False, sensor=CHAIN)
    assert known.verdict == "none", "\n".join(known.summary)
    assert "sensor_cutoff" not in known.base.nuisance[0]


def test_effect_through_a_phone_sensor_is_still_named():
    case = HiddenCase("tire_damping", "tire_damping", {"c_front": 3000.0, "c_rear": 3000.0})
    drive = _phone_drive(case, seed=3)
    before = {k: v.copy() for k, v in drive.channels.items()}
    d = diagnose(drive, VehicleParams(), ParabolicBump(), candidates=SOFTENING, evidence=False)
    assert d.verdict == "tire_damping", "\n".join(d.summary)
    # the caller's drive is not altered by the diagnosis
    assert drive.noise is None
    assert all(np.array_equal(before[k], drive.channels[k]) for k in before)
