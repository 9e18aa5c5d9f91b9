"""Issue 12, silent degradation: every repair of the input is said, with counts, and fit does
not write a vehicle from a drive with gaps or backward stamps unless told."""

import numpy as np
import pytest
import yaml

from halfcar import ParabolicBump, VehicleParams, simulate
from halfcar.analysis.compare import compare
from halfcar.calibration.measured_drive import drive_from_imu
from halfcar.cli import main
from halfcar.io.bag_write import write_imu_bag
from halfcar.sim.imu import PHONE_NOISE, ImuSeries, synthesize_imu
from halfcar.sim.solver import DEFAULT_SPEED

ROAD = ParabolicBump()


def _imu(duration=12.0, seed=1):
    r = simulate(VehicleParams(), ROAD, DEFAULT_SPEED, duration=duration,
                 x0=ROAD.start - 2.0 * DEFAULT_SPEED)
    imu, _ = synthesize_imu(r, 10.0, noise=PHONE_NOISE, seed=seed)
    return imu


def _with(imu, t=None, accel=None):
    return ImuSeries(imu.t if t is None else t, imu.accel if accel is None else accel,
                     imu.gyro, None, imu.frame_id, dict(imu.meta))


def test_nan_backward_and_duplicate_stamps_are_counted_and_said():
    imu = _imu()
    acc = imu.accel.copy()
    acc[[5, 40, 77], 2] = np.nan
    t = imu.t.copy()
    t[60:90:2], t[61:91:2] = imu.t[61:91:2].copy(), imu.t[60:90:2].copy()  # 15 swapped pairs
    t[100] = t[99]  # one repeated stamp
    given = t.copy()
    d = drive_from_imu(_with(imu, t, acc), DEFAULT_SPEED, name="messy")
    assert np.array_equal(t, given)  # the caller's arrays are untouched
    assert d.input_report == {"out_of_order": 15, "duplicates": 1, "non_finite": 3}
    notes = " ".join(d.input_notes())
    assert "3 samples with NaN" in notes and "15 stamps went backwards" in notes
    assert "1 samples repeated a stamp" in notes
    # copies (window, channels, noise) keep the account
    assert d.window(0.0, 11.0).input_report == d.input_report
    assert d.with_channels(["accel_z"]).input_report == d.input_report
    r = compare(d, VehicleParams(), ROAD)
    assert r.summary[0].startswith("Input: drive 'messy': 3 samples with NaN")
    assert r.extra["input"]["out_of_order"] == 15


def test_a_gap_is_said_by_compare():
    imu = _imu(duration=14.0)
    t = imu.t.copy()
    t[t > 9.0] += 10.0  # 10 s with no sample after the bump
    d = drive_from_imu(_with(imu, t), DEFAULT_SPEED, name="gappy")
    (start, length), = d.gaps()
    assert length == pytest.approx(10.1, abs=0.05)
    r = compare(d, VehicleParams(), ROAD)
    assert any("1 gap(s)" in s and "10.1 s" in s for s in r.summary), r.summary
    clean = drive_from_imu(imu, DEFAULT_SPEED)
    assert clean.gaps() == [] and clean.input_notes() == []


def test_fit_refuses_to_write_a_vehicle_from_a_gappy_drive(tmp_path, capsys):
    imu = _imu(duration=14.0)
    t = imu.t.copy()
    t[t > 9.0] += 10.0
    bag = write_imu_bag(tmp_path / "gappy", _with(imu, t))
    sc = tmp_path / "s.yaml"
    sc.write_text(yaml.safe_dump({"speed": DEFAULT_SPEED, "road": {"type": "bump"},
                                  "imu": {"rate": 10}}))
    out = tmp_path / "veh.yaml"
    assert main(["fit", str(bag), "--scenario", str(sc), "-o", str(out)]) == 2
    err = capsys.readouterr()
    assert "gap" in err.out and "--allow-gaps" in err.err and not out.exists()
    assert main(["fit", str(bag), "--scenario", str(sc), "-o", str(out), "--allow-gaps"]) == 0
    assert "kfs" in yaml.safe_load(out.read_text())["vehicle"]
