"""Phone importers: units, axes and signs, merging, and malformed files."""

import io

import numpy as np
import pytest
import scipy.io
from phone_samples import (
    G,
    device_from_vehicle,
    matlab_csv,
    matlab_datetimes,
    phyphox_csv,
    sensor_logger_zip,
)

from halfcar.bagio import read_imu
from halfcar.cli import main
from halfcar.importers import (
    MOUNT_PRESETS,
    FormatError,
    device_rotation,
    matlab_mobile,
    phyphox,
    sensor_logger,
)
from halfcar.imu import ImuMount, synthesize_imu
from halfcar.solver import simulate

FWD = MOUNT_PRESETS["flat-top-forward"]
T0 = 1_765_627_200_123_456_789  # epoch ns of the first sample


@pytest.fixture(scope="module")
def vehicle():
    """Noiseless 50 Hz IMU over the bump in the vehicle frame (the truth to recover)."""
    r = simulate(duration=3.0)
    imu, _ = synthesize_imu(r, 50.0, mount=ImuMount(position=(0.5, 0.0, 0.2)), seed=None)
    return imu.t - imu.t[0], imu.accel, imu.gyro


def test_presets_map_the_device_axes_as_documented():
    # flat, screen up, top edge forward: x_v = y_d, y_v = -x_d, z_v = z_d
    np.testing.assert_allclose(device_rotation("flat-top-forward").apply([1.0, 2.0, 3.0]),
                               [2.0, -1.0, 3.0], atol=1e-12)
    np.testing.assert_allclose(device_rotation("flat-top-left").apply([1.0, 2.0, 3.0]),
                               [1.0, 2.0, 3.0], atol=1e-12)
    np.testing.assert_allclose(device_rotation("flat-top-backward").apply([1.0, 2.0, 3.0]),
                               [-2.0, 1.0, 3.0], atol=1e-12)
    # upright in a dash holder facing the driver: screen top up, screen normal to the rear
    R = device_rotation("upright-facing-rear")
    np.testing.assert_allclose(R.apply([0.0, G, 0.0]), [0.0, 0.0, G], atol=1e-12)
    np.testing.assert_allclose(R.apply([0.0, 0.0, 1.0]), [-1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(R.apply([1.0, 0.0, 0.0]), [0.0, -1.0, 0.0], atol=1e-12)
    with pytest.raises(ValueError, match="mount must be one of"):
        device_rotation("sideways")


# -- Sensor Logger ----------------------------------------------------------------------------
@pytest.mark.parametrize("platform", ["android", "ios"])
def test_sensor_logger_recovers_the_vehicle_frame_on_both_platforms(tmp_path, vehicle,
                                                                    platform):
    t, acc_v, gyr_v = vehicle
    acc_d, gyr_d = device_from_vehicle(acc_v, gyr_v, FWD)
    z = sensor_logger_zip(tmp_path / "rec.zip", T0, t, acc_d, t, gyr_d, platform=platform)
    imu = sensor_logger.load(z)
    np.testing.assert_allclose(imu.accel, acc_v, atol=1e-9)
    np.testing.assert_allclose(imu.gyro, gyr_v, atol=1e-12)
    assert imu.meta["platform"] == platform
    # epoch nanoseconds survive: offset + t gives the logged stamps
    ns = imu.meta["time_offset_ns"] + np.rint(imu.t * 1e9).astype(np.int64)
    np.testing.assert_array_equal(ns, T0 + np.rint(t * 1e9).astype(np.int64))
    rep = str(imu.meta["import_report"])
    assert ("TotalAcceleration" in rep) == (platform == "android")
    assert "Orientation.csv not imported" in rep and "WARNING" not in rep


SL_IOS_AT_REST = {  # literal rows as the iOS app writes them for a phone flat on a table
    "Metadata.csv": "version,device name,recording time,platform\n3,iPhone,x,ios\n",
    "Accelerometer.csv": "time,seconds_elapsed,z,y,x\n" + "".join(
        f"{T0 + k * 10**8},{0.1 * k},0.0,0.0,0.0\n" for k in range(5)),
    "Gravity.csv": "time,seconds_elapsed,z,y,x\n" + "".join(
        f"{T0 + k * 10**8},{0.1 * k},-9.80665,0.0,0.0\n" for k in range(5)),
    "Gyroscope.csv": "time,seconds_elapsed,z,y,x\n" + "".join(
        f"{T0 + k * 10**8},{0.1 * k},0.0,0.0,0.0\n" for k in range(5)),
}


def test_sensor_logger_ios_at_rest_reads_plus_g_on_vehicle_z(tmp_path):
    import zipfile

    p = tmp_path / "ios.zip"
    with zipfile.ZipFile(p, "w") as zf:
        for name, text in SL_IOS_AT_REST.items():
            zf.writestr(name, text)
    imu = sensor_logger.load(p)
    np.testing.assert_allclose(imu.accel, np.tile([0.0, 0.0, 9.80665], (5, 1)), atol=1e-12)
    # with the standardised setting the same numbers mean the Android sign: gravity below
    wrong = sensor_logger.load(p, standardised=True)
    assert np.all(wrong.accel[:, 2] < 0)
    assert "gravity is not on +z" in str(wrong.meta["import_report"])


def test_sensor_logger_merges_different_clocks_and_reports(tmp_path, vehicle):
    t, acc_v, _ = vehicle
    # gyro logged at 100 Hz on its own clock: a smooth known signal
    tg = np.arange(-0.1, t[-1] + 0.2, 0.01) + 0.003
    w = np.column_stack([0.1 * np.sin(2 * np.pi * tg), 0.2 * np.cos(3 * tg), 0.05 * tg])
    acc_d, _ = device_from_vehicle(acc_v, acc_v, FWD)
    _, gyr_d = device_from_vehicle(w, w, FWD)
    z = sensor_logger_zip(tmp_path / "rec.zip", T0, t, acc_d, tg, gyr_d)
    imu = sensor_logger.load(z)
    tt = (imu.meta["time_offset_ns"] + np.rint(imu.t * 1e9) - T0) / 1e9  # on the test's clock
    np.testing.assert_allclose(tt, t, atol=1e-9)
    want = np.column_stack([0.1 * np.sin(2 * np.pi * tt), 0.2 * np.cos(3 * tt), 0.05 * tt])
    # linear interpolation of a 10 ms grid: error <= h^2/8 max|w''| = 5e-4
    np.testing.assert_allclose(imu.gyro, want, atol=6e-4)
    assert len(imu) == len(t)  # the accelerometer base is kept whole (inside the gyro span)
    near = sensor_logger.load(z, method="nearest")
    assert np.max(np.abs(near.gyro - imu.gyro)) < 0.1 * 2 * np.pi * 0.005 + 1e-3
    rep = imu.meta["import_report"]
    assert any("resampled onto the accelerometer times" in m for m in rep.lines)
    assert any("logged faster" in m for m in rep.warnings)


def test_sensor_logger_duplicates_trims_and_malformed_cells(tmp_path, vehicle):
    t, acc_v, gyr_v = vehicle
    acc_d, gyr_d = device_from_vehicle(acc_v, gyr_v, FWD)
    td = t.copy()
    td[10] = td[9]  # a duplicated accelerometer timestamp
    z = sensor_logger_zip(tmp_path / "d.zip", T0, td, acc_d, t[5:], gyr_d[5:])
    imu = sensor_logger.load(z)
    rep = imu.meta["import_report"]
    assert rep.counts["accelerometer"]["duplicate_times"] == 1
    assert any("1 duplicated timestamps (first at rows 11 and 12" in w for w in rep.warnings)
    assert rep.counts["trimmed"] == {"before": 5, "after": 0}
    assert any("trimmed 5 accelerometer samples before" in w for w in rep.warnings)
    assert len(imu) == len(t) - 5  # and nothing else went missing

    bad = sensor_logger_zip(tmp_path / "bad.zip", T0, t, acc_d, t, gyr_d, extra={
        "Gyroscope.csv": "time,seconds_elapsed,z,y,x\n"
                         f"{T0},0,0,0,0\n{T0 + 10**8},0.1,0,0,0\n{T0 + 2 * 10**8},0.2,0,abc,0\n"})
    with pytest.raises(FormatError, match=r"bad\.zip:2026-12-13_12-00-00/Gyroscope\.csv, "
                                          r"row 4, column 'y': 'abc' is not a number"):
        sensor_logger.load(bad)
    short = sensor_logger_zip(tmp_path / "short.zip", T0, t, acc_d, t, gyr_d, extra={
        "Gyroscope.csv": f"time,seconds_elapsed,z,y,x\n{T0},0,0,0,0\n{T0},0,0,0\n"})
    with pytest.raises(FormatError, match=r"Gyroscope\.csv.*(row 3|malformed)"):
        sensor_logger.load(short)
    nogyro = sensor_logger_zip(tmp_path / "ng.zip", T0, t, acc_d, t, gyr_d)
    import zipfile

    with zipfile.ZipFile(nogyro) as zin, zipfile.ZipFile(tmp_path / "ng2.zip", "w") as zout:
        for n in zin.namelist():
            if not n.endswith(("Gyroscope.csv", "Metadata.csv")):
                zout.writestr(n, zin.read(n))
    with pytest.raises(FormatError, match="no Metadata.csv with a 'platform' column"):
        sensor_logger.load(tmp_path / "ng2.zip")
    acc_only = sensor_logger.load(tmp_path / "ng2.zip", platform="android")
    assert acc_only.gyro is None  # absent: neither NaN nor zeros
    np.testing.assert_allclose(acc_only.accel, acc_v, atol=1e-9)
    assert "no gyroscope in the recording" in str(acc_only.meta["import_report"])
    (tmp_path / "notzip.zip").write_text("hello")
    with pytest.raises(FormatError, match="notzip.zip: not a zip file"):
        sensor_logger.load(tmp_path / "notzip.zip")


# -- phyphox ----------------------------------------------------------------------------------
@pytest.mark.parametrize("sep,decimal", [(",", "."), (";", ","), ("\t", ".")])
def test_phyphox_two_experiments_recover_the_vehicle_frame(tmp_path, vehicle, sep, decimal):
    t, acc_v, gyr_v = vehicle
    acc_d, gyr_d = device_from_vehicle(acc_v, gyr_v, FWD)
    a = phyphox_csv(tmp_path / "acc.csv", t, acc=acc_d, sep=sep, decimal=decimal)
    g = phyphox_csv(tmp_path / "gyr.csv", t, gyr=gyr_d, sep=sep, decimal=decimal)
    imu = phyphox.load(a, gyro=g)
    np.testing.assert_allclose(imu.accel, acc_v, atol=1e-9)
    np.testing.assert_allclose(imu.gyro, gyr_v, atol=1e-12)
    both = phyphox.load(phyphox_csv(tmp_path / "both.csv", t, acc=acc_d, gyr=gyr_d))
    np.testing.assert_allclose(both.accel, acc_v, atol=1e-9)


def test_phyphox_at_rest_and_refusals(tmp_path):
    rest = tmp_path / "Raw Data.csv"
    rest.write_text('"Time (s)","Acceleration x (m/s^2)","Acceleration y (m/s^2)",'
                    '"Acceleration z (m/s^2)","Absolute acceleration (m/s^2)",'
                    '"Time (s)","Gyroscope x (rad/s)","Gyroscope y (rad/s)",'
                    '"Gyroscope z (rad/s)"\n'
                    "0.00,0.0,0.0,9.81,9.81,0.00,0,0,0\n0.10,0.0,0.0,9.81,9.81,0.10,0,0,0\n"
                    "0.20,0.0,0.0,9.81,9.81,0.20,0,0,0\n")
    imu = phyphox.load(rest)
    np.testing.assert_allclose(imu.accel, np.tile([0.0, 0.0, 9.81], (3, 1)))
    lin = tmp_path / "lin.csv"
    lin.write_text('"Time (s)","Linear Acceleration x (m/s^2)","Linear Acceleration y (m/s^2)",'
                   '"Linear Acceleration z (m/s^2)"\n0,0,0,0\n')
    with pytest.raises(FormatError, match="'Acceleration without g'"):
        phyphox.load(lin)
    acc_only = phyphox_csv(tmp_path / "a.csv", np.arange(3) * 0.1,
                           acc=np.tile([0.0, 0.0, 9.81], (3, 1)))
    a = phyphox.load(acc_only)
    assert a.gyro is None and len(a) == 3
    bad = tmp_path / "bad.csv"
    bad.write_text(rest.read_text().replace("0.10,0.0,0.0,9.81", "0.10,0.0,x9,9.81"))
    with pytest.raises(FormatError, match=r"bad\.csv, row 3, column 'Acceleration y \(m/s\^2\)'"):
        phyphox.load(bad)


def test_phyphox_zip_uses_the_start_time(tmp_path):
    import zipfile

    t = np.arange(4) * 0.1
    buf = phyphox_csv(tmp_path / "r.csv", t, acc=np.tile([0, 0, 9.81], (4, 1)),
                      gyr=np.zeros((4, 3))).read_text()
    p = tmp_path / "exp.zip"
    with zipfile.ZipFile(p, "w") as zf:
        zf.writestr("Raw Data.csv", buf)
        zf.writestr("meta/time.csv", '"event","experiment time","system time",'
                                     '"system time text"\n"START",0.0,1765627200.5,"x"\n')
    imu = phyphox.load(p)
    stamps = imu.meta["time_offset_ns"] + np.rint(imu.t * 1e9).astype(np.int64)
    np.testing.assert_array_equal(stamps, 1_765_627_200_500_000_000 + np.arange(4) * 10**8)


# -- MATLAB Mobile ----------------------------------------------------------------------------
def test_matlab_mobile_synchronized_csv_with_datetimes(tmp_path, vehicle):
    t, acc_v, gyr_v = vehicle
    t = np.round(t, 3)  # MATLAB's datetime display has milliseconds
    acc_d, gyr_d = device_from_vehicle(acc_v, gyr_v, FWD)
    p = matlab_csv(tmp_path / "log.csv", matlab_datetimes(t), acc_d, gyr_d)
    imu = matlab_mobile.load(p)
    np.testing.assert_allclose(imu.accel, acc_v, atol=1e-9)
    np.testing.assert_allclose(imu.gyro, gyr_v, atol=1e-12)
    np.testing.assert_allclose(imu.t, t, atol=1e-9)
    import pandas as pd

    assert imu.meta["time_offset_ns"] == pd.Timestamp("2026-12-13 12:00:00", tz="UTC").value


def test_matlab_mobile_two_csv_files_and_a_known_tilt(tmp_path, vehicle):
    t, acc_v, gyr_v = vehicle
    tilt = (4.0, -7.0, -70.0)  # lying tilted in a cup holder, turned 20 deg from forward
    acc_d, gyr_d = device_from_vehicle(acc_v, gyr_v, tilt)
    a = matlab_csv(tmp_path / "Acceleration.csv", t, acc=acc_d, style="single")
    g = matlab_csv(tmp_path / "AngularVelocity.csv", t + 0.004, gyr=gyr_d, style="single")
    imu = matlab_mobile.load(a, gyro=g, mount="4,-7,-70")
    np.testing.assert_allclose(imu.accel, acc_v[1:], atol=1e-9)  # t[0] precedes the gyro log
    # gyro stamped 4 ms late on a 20 ms grid: at t_k it is 0.2 g_{k-1} + 0.8 g_k
    np.testing.assert_allclose(imu.gyro, 0.2 * gyr_v[:-1] + 0.8 * gyr_v[1:], atol=1e-12)
    level = matlab_mobile.load(a, gyro=g)  # the preset ignores the tilt: gravity leaks to x, y
    assert np.max(np.abs(level.accel[:, :2] - acc_v[1:, :2])) > 1.0


def test_matlab_mobile_struct_mat_and_timetable_message(tmp_path, vehicle, monkeypatch):
    t, acc_v, gyr_v = vehicle
    acc_d, gyr_d = device_from_vehicle(acc_v, gyr_v, FWD)
    p = tmp_path / "sensorlog.mat"
    scipy.io.savemat(p, {"Acceleration": {"Timestamp": t, "X": acc_d[:, 0], "Y": acc_d[:, 1],
                                          "Z": acc_d[:, 2]},
                         "AngularVelocity": {"Timestamp": t, "Data": gyr_d}})
    imu = matlab_mobile.load(p)
    np.testing.assert_allclose(imu.accel, acc_v, atol=1e-9)
    np.testing.assert_allclose(imu.gyro, gyr_v, atol=1e-12)

    from scipy.io.matlab import MatlabOpaque

    opaque = MatlabOpaque(np.empty((1,), dtype=[("s0", "O"), ("s1", "O"), ("s2", "O"),
                                                ("arr", "O")]))
    monkeypatch.setattr(scipy.io, "loadmat", lambda *a, **k: {"Acceleration": opaque,
                                                              "AngularVelocity": opaque})
    with pytest.raises(FormatError, match=r"'Acceleration' is a MATLAB timetable.*"
                                          r"writetimetable\(Acceleration"):
        matlab_mobile.load(p)


def test_matlab_mobile_malformed(tmp_path):
    p = tmp_path / "log.csv"
    p.write_text("Timestamp,X_Acceleration,Y_Acceleration,Z_Acceleration,X_AngularVelocity,"
                 "Y_AngularVelocity,Z_AngularVelocity\n"
                 "13-Dec-2026 12:00:00.000,0,0,9.8,0,0,0\n"
                 "13-Dec-2026 12:00:00.100,0,0,9.8,0,0,0\n"
                 "yesterday,0,0,9.8,0,0,0\n")
    with pytest.raises(FormatError, match=r"log\.csv, row 4, column 'Timestamp': 'yesterday'"):
        matlab_mobile.load(p)
    p.write_text("Timestamp,X,Y,Z\n0,0,0,9.8\n")
    with pytest.raises(FormatError, match="cannot tell which sensor X, Y, Z belong to"):
        matlab_mobile.load(p)
    p.write_text("Timestamp,X_Acceleration,Y_Acceleration,Z_Acceleration,X_AngularVelocity,"
                 "Y_AngularVelocity,Z_AngularVelocity\n0,0,0,9.8,0,0,0\n0.1,0,0,9.8,0,0,oops\n")
    with pytest.raises(FormatError, match=r"row 3, column 'Z_AngularVelocity': 'oops'"):
        matlab_mobile.load(p)


# -- CLI --------------------------------------------------------------------------------------
def test_import_cli_writes_the_bag_and_reports(tmp_path, vehicle, capsys):
    t, acc_v, gyr_v = vehicle
    acc_d, gyr_d = device_from_vehicle(acc_v, gyr_v, FWD)
    a = phyphox_csv(tmp_path / "acc.csv", t, acc=acc_d)
    g = phyphox_csv(tmp_path / "gyr.csv", t, gyr=gyr_d)
    out = tmp_path / "drive"
    assert main(["import", "phyphox", str(a), "--gyro", str(g), "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "resampled" not in text and "share their timestamps" in text
    back = read_imu(out)
    np.testing.assert_allclose(back.accel, acc_v, atol=1e-9)
    assert back.frame_id == "base_link"
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n")
    assert main(["import", "phyphox", str(bad), "-o", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "bad.csv: no acceleration columns ('X (m/s^2)' or 'Acceleration x" in err
    assert not (tmp_path / "x").exists()


def test_read_table_names_a_ragged_row(tmp_path):
    from halfcar.importers import read_table

    p = tmp_path / "r.csv"
    p.write_text(io.StringIO("a,b\n1,2\n3,4,5\n").getvalue())
    with pytest.raises(FormatError, match=r"r\.csv, row 3"):
        read_table(p)


def test_matlab_mobile_at_rest_per_sensor_files(tmp_path):
    # face-up on a table, top edge forward: MATLAB Mobile reads Z = +9.81 m/s^2 (both OSes)
    t = np.arange(5) * 0.1
    a = tmp_path / "Acceleration.csv"
    a.write_text("Timestamp,X,Y,Z\n" + "".join(f"{v:.1f},0.02,-0.01,9.81\n" for v in t))
    g = tmp_path / "AngularVelocity.csv"
    g.write_text("Timestamp,X,Y,Z\n" + "".join(f"{v:.1f},0.1,0.2,0.3\n" for v in t))
    imu = matlab_mobile.load(a, gyro=g)
    # device (x right, y top) -> vehicle: x_v = y_d, y_v = -x_d
    np.testing.assert_allclose(imu.accel, np.tile([-0.01, -0.02, 9.81], (5, 1)), atol=1e-12)
    np.testing.assert_allclose(imu.gyro, np.tile([0.2, -0.1, 0.3], (5, 1)), atol=1e-12)
    assert "WARNING" not in str(imu.meta["import_report"])
