"""Alignment, memory, partial sensors and overdamped vehicles: the measurement side holds up."""

import numpy as np
import pytest
from hidden_cases import HiddenCase, make_drive

from halfcar import VehicleParams
from halfcar.analysis.compare import compare, markdown_report, mode_table
from halfcar.analysis.diagnose import align
from halfcar.calibration.alignment import locate_bump, simulate_drive
from halfcar.calibration.fit import calibrate
from halfcar.calibration.measured_drive import AlignmentError, FitError, drive_from_imu
from halfcar.common.budget import BudgetError
from halfcar.roads.profiles import ParabolicBump
from halfcar.sim.imu import PHONE_NOISE, ImuSeries

ROAD = ParabolicBump()


def _imu(rate=10.0, duration=8.0, seed=1, speed=1.27, t_bump=2.0):
    return simulate_drive(VehicleParams(), ROAD, speed, noise=PHONE_NOISE, rate=rate,
                          t_bump=t_bump, duration=duration, seed=seed)


def test_locate_bump_is_linear_in_the_samples(monkeypatch):
    # 400 Hz for 60 s: an N x 4N shift grid would need ~18 GB; the FFT search fits in 150 MB
    monkeypatch.setenv("HALFCAR_MEMORY_BUDGET", "150MB")
    imu = _imu(rate=400.0, duration=60.0, t_bump=31.0)
    loc = locate_bump(drive_from_imu(imu, 1.27), VehicleParams(), ROAD)
    assert loc["t_bump"] == pytest.approx(31.0, abs=2.0 / 400)
    # and agrees with a direct evaluation of the detection statistic on a 10 Hz drive
    d10 = drive_from_imu(_imu(seed=2), 1.27)
    fast = locate_bump(d10, VehicleParams(), ROAD)
    assert fast["t_bump"] == pytest.approx(2.0, abs=0.03)
    assert fast["statistic"] == pytest.approx(np.max(fast["gain"]))


def test_a_huge_stamp_gap_is_refused_before_allocating(monkeypatch):
    monkeypatch.setenv("HALFCAR_MEMORY_BUDGET", "500MB")
    imu = _imu()
    t = imu.t.copy()
    t[-1] = t[-2] + 1e6  # one sample a million seconds later
    drive = drive_from_imu(ImuSeries(t, imu.accel, imu.gyro), 1.27)
    with pytest.raises(BudgetError, match="bump location over .* HALFCAR_MEMORY_BUDGET"):
        locate_bump(drive, VehicleParams(), ROAD)


def test_alignment_names_the_failed_criterion_and_a_candidate_aligns_a_strong_effect():
    # rebound three times compression at 6 m/s: the base model does not correlate
    case = HiddenCase("strong_asymmetry", "damper_asymmetry", {"asymmetry": 0.5}, speed=6.0)
    drive = make_drive(case, seed=5)
    with pytest.raises(AlignmentError) as info:
        locate_bump(drive, VehicleParams(), ROAD)
    msg = str(info.value)
    assert "correlation at the best alignment" in msg and "chi-square gain" in msg
    assert "passed" in msg  # the criterion that passed is not blamed
    assert info.value.correlation < 0.3
    t_bump, by = align([drive], VehicleParams(), ROAD, candidates=["damper_asymmetry",
                                                                   "tire_damping"])
    assert t_bump[0] == pytest.approx(1.5, abs=0.05)  # make_drive's arrival time
    assert by[0].name == "damper_asymmetry"


def test_noise_only_never_crosses_and_no_candidate_aligns_either():
    imu = _imu(t_bump=15.0, duration=20.0)
    drive = drive_from_imu(imu, 1.27).window(0, 10.0)
    with pytest.raises(FitError, match="never crosses the bump.*No candidate effect aligns"):
        align([drive], VehicleParams(), ROAD, candidates=["tire_damping"])


def test_accelerometer_only_and_zero_filled_gyro_drives_fit_without_a_gyro():
    imu = _imu(seed=4)
    vehicle_off = VehicleParams().replace(kfs=90_000.0)
    for gyro in (np.full_like(imu.gyro, np.nan), np.zeros_like(imu.gyro)):
        drive = drive_from_imu(ImuSeries(imu.t, imu.accel, gyro), 1.27, name="no gyro")
        assert list(drive.channels) == ["accel_x", "accel_z"] and "gyro_y" in drive.absent
        res = calibrate(drive, vehicle_off, ROAD, ["kfs"])
        assert "gyro_bias_y[0]" not in res.names  # no nuisance for a channel that is absent
        assert res.values[0] == pytest.approx(VehicleParams().kfs, rel=0.02)  # from 90 000
        r = compare(drive, res.vehicle, ROAD, nuisance=res.nuisance[0])
        assert set(r.channels) == {"accel_x", "accel_z"}
    # gyro only
    drive = drive_from_imu(ImuSeries(imu.t, np.full_like(imu.accel, np.nan), imu.gyro), 1.27)
    assert list(drive.channels) == ["gyro_y"]
    res = calibrate(drive, vehicle_off, ROAD, ["kfs"])
    assert res.values[0] == pytest.approx(VehicleParams().kfs, rel=0.03)
    # nothing usable: a message, not "0 samples"
    with pytest.raises(FitError, match="no usable IMU channel"):
        drive_from_imu(ImuSeries(imu.t, np.full_like(imu.accel, np.nan),
                                 np.full_like(imu.gyro, np.nan)), 1.27)


def test_compare_reports_an_overdamped_body_mode():
    stiff = VehicleParams().replace(bf=40000.0, br=40000.0)
    modes = mode_table(stiff)
    over = [m for m in modes if m["overdamped"]]
    assert over and all(m["damped_hz"] == 0 and np.isfinite(m["decay_time_s"]) for m in over)
    drive = drive_from_imu(_imu(seed=6), 1.27)
    r = compare(drive, stiff, ROAD)  # used to divide by the zero damped frequency
    assert "overdamped" in markdown_report(r)
