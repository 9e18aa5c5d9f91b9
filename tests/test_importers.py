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

from halfcar.cli import main
from halfcar.io.bag_read import read_imu
from halfcar.io.importers import (
    MOUNT_PRESETS,
    FormatError,
    device_rotation,
    matlab_mobile,
    phyphox,
    sensor_logger,
)
from halfcar.sim.imu import ImuMount, synthesize_imu
from halfcar.sim.solver import simulate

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
    from halfcar.io.importers import read_table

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


# -- phyphox 1.1.x ------------------------------------------------------------------------
from phone_samples import (  # noqa: E402
    androsensor_csv,
    gps_track,
    phyphox_export,
    sensorlog_csv,
)

from halfcar.io import bag_format, bag_read, bag_write  # noqa: E402
from halfcar.io.importers import androsensor, sensorlog  # noqa: E402
from halfcar.io.importers.tables import parse_header, unit_factor  # noqa: E402

START = 1765627200.5  # phyphox meta/time.csv system time of START (s since the epoch)


@pytest.mark.parametrize("sep,decimal", [(",", "."), (";", ","), ("\t", ","), ("\t", "."),
                                         (";", ".")])
@pytest.mark.parametrize("as_zip", [True, False])
def test_phyphox_11_export_recovers_the_vehicle_frame(tmp_path, vehicle, sep, decimal, as_zip):
    t, acc_v, gyr_v = vehicle
    acc_d, gyr_d = device_from_vehicle(acc_v, gyr_v, FWD)
    p = tmp_path / ("exp.zip" if as_zip else "exp")
    if not as_zip:
        p.mkdir()
    phyphox_export(p, t, acc_d, gyr_d, sep=sep, decimal=decimal, as_zip=as_zip)
    imu = phyphox.load(p)
    np.testing.assert_allclose(imu.accel, acc_v, rtol=1e-8, atol=1e-8)  # 10 digits written
    np.testing.assert_allclose(imu.gyro, gyr_v, rtol=1e-8, atol=1e-9)
    stamps = imu.meta["time_offset_ns"] + np.rint(imu.t * 1e9).astype(np.int64)
    np.testing.assert_array_equal(stamps, np.rint((START + t) * 1e9).astype(np.int64))
    rep = str(imu.meta["import_report"])
    assert "device: Google Pixel 7 Android 14, phyphox 1.1.16" in rep and "WARNING" not in rep


def test_phyphox_pauses_map_each_span_to_the_system_clock(tmp_path):
    t = np.arange(0.0, 10.0, 0.5)  # experiment time: paused at 5 s for 60 s
    acc = np.tile([0.0, 0.0, 9.81], (t.size, 1))
    p = phyphox_export(tmp_path / "p.zip", t, acc, np.zeros_like(acc),
                       events=[("START", 0.0, START), ("PAUSE", 5.0, START + 5.0),
                               ("START", 5.0, START + 65.0)])
    imu = phyphox.load(p)
    abs_t = imu.meta["time_offset_ns"] / 1e9 + imu.t
    want = START + t + np.where(t >= 5.0, 60.0, 0.0)
    np.testing.assert_allclose(abs_t, want, atol=1e-6)
    assert "2 START events" in str(imu.meta["import_report"])


def test_phyphox_location_gives_speed_and_fixes(tmp_path, vehicle):
    t, acc_v, gyr_v = vehicle
    acc_d, gyr_d = device_from_vehicle(acc_v, gyr_v, FWD)
    gps = gps_track(3.0, rate=2.0)
    gps["speed"][0] = np.nan  # no speed in the first fix
    p = phyphox_export(tmp_path / "p.zip", t, acc_d, gyr_d, location=gps, sep=";", decimal=",")
    imu = phyphox.load(p)
    spd, fix = imu.meta["speed"], imu.meta["fix"]
    np.testing.assert_allclose(spd.t - imu.t[0], gps["t"][1:], atol=1e-9)  # imu.t's base
    np.testing.assert_allclose(spd.speed, gps["speed"][1:], rtol=1e-9)
    np.testing.assert_allclose(fix.longitude, gps["lon"], rtol=1e-9)
    np.testing.assert_allclose(fix.position_covariance[:, [0, 4, 8]],
                               np.tile([16.0, 16.0, 36.0], (len(fix), 1)), rtol=1e-9)
    assert any("1 samples without a valid speed" in w for w in imu.meta["import_report"].warnings)


def test_phyphox_accelerometer_only_and_without_g(tmp_path, vehicle):
    t, acc_v, _ = vehicle
    acc_d, _ = device_from_vehicle(acc_v, acc_v, FWD)
    p = phyphox_export(tmp_path / "a.zip", t, acc_d)
    imu = phyphox.load(p)
    assert imu.gyro is None
    np.testing.assert_allclose(imu.accel, acc_v, rtol=1e-8, atol=1e-8)
    lin = phyphox_export(tmp_path / "lin.zip", t, linear=acc_d - [0.0, 0.0, 9.81])
    with pytest.raises(FormatError, match="'Acceleration without g'.*linear='add-gravity'"):
        phyphox.load(lin)
    # a phone at rest, level: adding g back is exact, and the report says what was assumed
    rest = phyphox_export(tmp_path / "rest.zip", t, linear=np.zeros((t.size, 3)))
    back = phyphox.load(rest, linear="add-gravity", mount="flat-top-left")
    np.testing.assert_allclose(back.accel, np.tile([0.0, 0.0, G], (t.size, 1)), atol=1e-12)
    assert any("+g added" in w for w in back.meta["import_report"].warnings)


# -- Sensor Logger variants -------------------------------------------------------------------
@pytest.mark.parametrize("style,times", [("lower", "both"), ("upper", "ns"), ("unit", "both"),
                                         ("lower", "elapsed")])
def test_sensor_logger_header_variants(tmp_path, vehicle, style, times):
    t, acc_v, gyr_v = vehicle
    acc_d, gyr_d = device_from_vehicle(acc_v, gyr_v, FWD)
    z = sensor_logger_zip(tmp_path / "r.zip", T0, t, acc_d, t, gyr_d, style=style, times=times)
    imu = sensor_logger.load(z)
    np.testing.assert_allclose(imu.accel, acc_v, atol=1e-9)
    np.testing.assert_allclose(imu.gyro, gyr_v, atol=1e-12)
    if times == "elapsed":  # relative times only: seconds since the start tap
        np.testing.assert_allclose(imu.meta["time_offset_ns"] / 1e9 + imu.t, t + 0.25, atol=1e-9)


def test_sensor_logger_standardisation_column_decides_the_ios_sign(tmp_path, vehicle):
    t, acc_v, gyr_v = vehicle
    acc_d, gyr_d = device_from_vehicle(acc_v, gyr_v, FWD)
    for std in (True, False):
        z = sensor_logger_zip(tmp_path / f"s{std}.zip", T0, t, acc_d, t, gyr_d, platform="ios",
                              standardisation=std)
        imu = sensor_logger.load(z)
        np.testing.assert_allclose(imu.accel, acc_v, atol=1e-9)  # +g on z either way
        assert imu.meta["standardised"] is std
        assert "(from Metadata.csv)" in str(imu.meta["import_report"])
    # told otherwise: the user's word is used, and the conflict is reported
    wrong = sensor_logger.load(tmp_path / "sTrue.zip", standardised=False)
    assert np.median(wrong.accel[:, 2]) < 0
    assert any("Metadata.csv says standardisation=true" in w
               for w in wrong.meta["import_report"].warnings)


def test_sensor_logger_location_speed(tmp_path, vehicle):
    t, acc_v, gyr_v = vehicle
    acc_d, gyr_d = device_from_vehicle(acc_v, gyr_v, FWD)
    gps = gps_track(3.0)
    gps["speed"][1] = -1.0  # iOS: unknown speed
    z = sensor_logger_zip(tmp_path / "r.zip", T0, t, acc_d, t, gyr_d, platform="ios",
                          location=gps)
    imu = sensor_logger.load(z)
    spd = imu.meta["speed"]
    keep = np.arange(gps["t"].size) != 1
    np.testing.assert_allclose(spd.t - imu.t[0], gps["t"][keep], atol=1e-9)
    np.testing.assert_allclose(spd.speed, gps["speed"][keep])
    assert len(imu.meta["fix"]) == gps["t"].size
    assert any("1 samples without a valid speed" in w for w in imu.meta["import_report"].warnings)


# -- SensorLog (iOS) --------------------------------------------------------------------------
def test_sensorlog_g_units_ios_sign_and_clock(tmp_path, vehicle):
    t, acc_v, gyr_v = vehicle
    acc_d, gyr_d = device_from_vehicle(acc_v, gyr_v, FWD)
    gps = gps_track(3.0)
    gps["speed"][0] = -1.0
    p = sensorlog_csv(tmp_path / "log.csv", t, acc_d, gyr_d, location=gps)
    imu = sensorlog.load(p)
    np.testing.assert_allclose(imu.accel, acc_v, rtol=1e-8, atol=1e-8)  # g -> m/s^2, sign
    np.testing.assert_allclose(imu.gyro, gyr_v, rtol=1e-8, atol=1e-9)
    abs_t = imu.meta["time_offset_ns"] / 1e9 + imu.t
    np.testing.assert_allclose(np.diff(abs_t), np.diff(t), atol=1e-6)  # the sensor's own clock
    assert abs(abs_t[0] - (1765627200.25 + 0.005)) < 0.002  # on the wall clock, log delay 4-6 ms
    spd, fix = imu.meta["speed"], imu.meta["fix"]
    np.testing.assert_allclose(spd.speed, gps["speed"][1:])  # -1 (unknown) dropped
    assert len(fix) == gps["t"].size  # the repeated rows are one fix each
    np.testing.assert_allclose(fix.t + fix.meta["time_offset_ns"] / 1e9, 1765627200.25 + gps["t"])


def test_sensorlog_at_rest_and_malformed(tmp_path):
    # face up on a table: Core Motion reads z = -1 g; the specific force is +9.80665 on z
    p = tmp_path / "rest.csv"
    p.write_text("loggingTime(txt),accelerometerTimestamp_sinceReboot(s),"
                 "accelerometerAccelerationX(G),accelerometerAccelerationY(G),"
                 "accelerometerAccelerationZ(G)\n"
                 + "".join(f"2026-12-13T13:00:00.{k}00+01:00,{100 + 0.1 * k:.1f},0,0,-1\n"
                           for k in range(5)))
    imu = sensorlog.load(p)
    np.testing.assert_allclose(imu.accel, np.tile([0.0, 0.0, G], (5, 1)), atol=1e-12)
    assert imu.gyro is None
    bad = tmp_path / "bad.csv"
    bad.write_text(p.read_text().replace(",0,0,-1\n2026-12-13T13:00:00.200", ",0,O,-1\n"
                                         "2026-12-13T13:00:00.200"))
    with pytest.raises(FormatError, match=r"bad\.csv, row 3, column "
                                          r"'accelerometerAccelerationY\(G\)': 'O'"):
        sensorlog.load(bad)
    (tmp_path / "x.csv").write_text("loggingTime(txt),foo\n1,2\n")
    with pytest.raises(FormatError, match=r"x\.csv, row 2, column 'loggingTime\(txt\)'"):
        sensorlog.load(tmp_path / "x.csv")


# -- AndroSensor ------------------------------------------------------------------------------
@pytest.mark.parametrize("sep,decimal,gyro_unit,title,encoding", [
    (";", ",", "rad/s", True, "utf-8"), (",", ".", "°/s", False, "utf-8"),
    (";", ".", "rad/s", False, "cp1252")])
def test_androsensor_variants(tmp_path, vehicle, sep, decimal, gyro_unit, title, encoding):
    t, acc_v, gyr_v = vehicle
    acc_d, gyr_d = device_from_vehicle(acc_v, gyr_v, FWD)
    t_ms = np.rint(t * 1000).astype(int)
    gps = gps_track(3.0)
    p = androsensor_csv(tmp_path / "Sensor_record_AndroSensor.csv", t_ms, acc_d, gyr_d, sep=sep,
                        decimal=decimal, gyro_unit=gyro_unit, title=title, location=gps,
                        encoding=encoding)
    imu = androsensor.load(p)
    np.testing.assert_allclose(imu.accel, acc_v, atol=1e-7)  # 8 decimals written
    np.testing.assert_allclose(imu.gyro, gyr_v, atol=1e-7)
    abs_t = imu.meta["time_offset_ns"] / 1e9 + imu.t
    import pandas as pd

    np.testing.assert_allclose(abs_t, pd.Timestamp("2026-12-13 12:00", tz="UTC").value / 1e9 + t,
                               atol=1e-6)
    spd, fix = imu.meta["speed"], imu.meta["fix"]
    np.testing.assert_allclose(spd.speed, gps["speed"], atol=1e-6)  # km/h -> m/s
    np.testing.assert_allclose(spd.t, gps["t"], atol=0.021)  # seen at the next logging row
    assert len(fix) == gps["t"].size  # zeros before the first fix and repeats are not fixes


def test_androsensor_errors_name_the_cell(tmp_path):
    p = tmp_path / "a.csv"
    p.write_text("ACCELEROMETER X (m/s²);ACCELEROMETER Y (m/s²);ACCELEROMETER Z (m/s²);"
                 "Time since start in ms \n0;0;9,81;0\n0;0;9,81;20\n0;x;9,81;40\n")
    with pytest.raises(FormatError, match=r"a\.csv, row 4, column 'ACCELEROMETER Y \(m/s²\)': "
                                          r"'x'"):
        androsensor.load(p)
    p.write_text("ACCELEROMETER X (furlong);ACCELEROMETER Y (m/s²);ACCELEROMETER Z (m/s²);"
                 "Time since start in ms \n0;0;9,81;0\n")
    with pytest.raises(FormatError, match=r"column 'ACCELEROMETER X \(furlong\)': unit "
                                          r"'furlong' is not a known acceleration unit"):
        androsensor.load(p)
    p.write_text("ACCELEROMETER X (m/s²);ACCELEROMETER Y (m/s²);ACCELEROMETER Z (m/s²);"
                 "Time since start in ms \n0;0;9,81;0\n0;0;20\n")
    with pytest.raises(FormatError, match=r"a\.csv, row 3: malformed row: 3 fields"):
        androsensor.load(p)


# -- MATLAB Mobile writetable / timetable .mat -------------------------------------------------
def test_matlab_writetable_sensor_timestamp_columns(tmp_path, vehicle):
    t, acc_v, gyr_v = vehicle
    acc_d, gyr_d = device_from_vehicle(acc_v, gyr_v, FWD)
    import pandas as pd

    a = tmp_path / "log.csv"  # writetable(timetable2table(Acceleration)) style, any file name
    pd.DataFrame({"Acceleration_Timestamp": matlab_datetimes(np.round(t, 3)), "X": acc_d[:, 0],
                  "Y": acc_d[:, 1], "Z": acc_d[:, 2]}).to_csv(a, index=False,
                                                              float_format="%.17g")
    imu = matlab_mobile.load(a)
    assert imu.gyro is None  # accelerometer only
    np.testing.assert_allclose(imu.accel, acc_v, atol=1e-9)
    g = tmp_path / "gyr.csv"
    pd.DataFrame({"AngularVelocity_Timestamp": matlab_datetimes(np.round(t, 3)),
                  "X": gyr_d[:, 0], "Y": gyr_d[:, 1], "Z": gyr_d[:, 2]}).to_csv(
        g, index=False, float_format="%.17g")
    both = matlab_mobile.load(a, gyro=g)
    np.testing.assert_allclose(both.gyro, gyr_v, atol=1e-12)
    with pytest.raises(FormatError, match="looks like the AngularVelocity log"):
        matlab_mobile.load(g)


def test_matlab_real_timetable_mat_gets_the_export_hint(tmp_path, monkeypatch):
    from scipy.io.matlab import MatlabOpaque

    p = tmp_path / "sensorlog_20261213.mat"
    scipy.io.savemat(p, {"x": 1.0})
    opaque = MatlabOpaque(np.empty((1,), dtype=[("s0", "O"), ("s1", "O"), ("s2", "O"),
                                                ("arr", "O")]))
    # what scipy returns for MATLAB Mobile's timetables: one opaque value named None
    monkeypatch.setattr(scipy.io, "loadmat", lambda *a, **k: {
        "__header__": b"MATLAB 5.0", "None": opaque, "__function_workspace__": np.zeros(8)})
    with pytest.raises(FormatError, match=r"MATLAB objects .*writetimetable\(Acceleration, "
                                          r"'Acceleration.csv'\)"):
        matlab_mobile.load(p)


# -- shared parsing ---------------------------------------------------------------------------
def test_header_units():
    assert parse_header("X (m/s^2)") == parse_header("X (m/s^2)")
    assert parse_header("ACCELEROMETER Z (m/s²)").unit == "m/s²"
    assert parse_header("accelerometerAccelerationX(G)").label == "accelerometerAccelerationX"
    assert parse_header("LOCATION Speed ( Kmh)").unit == "Kmh"
    assert unit_factor("G", "acceleration") == G
    assert unit_factor("m/sÂ²", "acceleration") == 1.0  # UTF-8 read as Latin-1
    assert unit_factor("°/s", "angular_velocity") == pytest.approx(np.pi / 180)
    assert unit_factor(" Kmh", "speed") == pytest.approx(1 / 3.6)
    with pytest.raises(FormatError, match="unit 'm/s' is not a known acceleration unit"):
        unit_factor("m/s", "acceleration", source="f.csv", column="ax")


# -- into a bag -------------------------------------------------------------------------------
@pytest.mark.parametrize("fmt", ["phyphox", "sensor-logger", "sensorlog", "androsensor"])
def test_import_cli_writes_imu_speed_and_fix(tmp_path, vehicle, capsys, fmt):
    t, acc_v, gyr_v = vehicle
    acc_d, gyr_d = device_from_vehicle(acc_v, gyr_v, FWD)
    gps = gps_track(3.0)
    if fmt == "phyphox":
        src = phyphox_export(tmp_path / "in.zip", t, acc_d, gyr_d, location=gps)
    elif fmt == "sensor-logger":
        src = sensor_logger_zip(tmp_path / "in.zip", T0, t, acc_d, t, gyr_d, location=gps)
    elif fmt == "sensorlog":
        src = sensorlog_csv(tmp_path / "in.csv", t, acc_d, gyr_d, location=gps)
    else:
        src = androsensor_csv(tmp_path / "in.csv", np.rint(t * 1000).astype(int), acc_d, gyr_d,
                              location=gps)
    out = tmp_path / "bag"
    assert main(["import", fmt, str(src), "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "geometry_msgs/TwistStamped speed on /speed" in text and "NavSatFix on /fix" in text
    info = {ti.name: ti.msgtype for ti in bag_read.bag_info(out).topics}
    assert info == {"/imu": bag_format.IMU_TYPE, "/speed": bag_format.TWIST_STAMPED,
                    "/fix": bag_format.NAV_SAT_FIX}
    imu = read_imu(out)
    np.testing.assert_allclose(imu.accel, acc_v, atol=1e-6)
    tv, v = bag_read.read_speed(out)
    # on the IMU's time base: speed interpolated at the samples is the track's
    np.testing.assert_allclose(np.interp(imu.t, tv, v),
                               np.interp(imu.t - imu.t[0] + t[0], gps["t"], gps["speed"]),
                               atol=0.02)
    fix = bag_read.read_fix(out)
    np.testing.assert_allclose(fix.latitude, gps["lat"], atol=1e-7)


def test_accelerometer_only_bag_marks_the_gyro_absent(tmp_path, vehicle, capsys):
    t, acc_v, _ = vehicle
    acc_d, _ = device_from_vehicle(acc_v, acc_v, FWD)
    src = phyphox_export(tmp_path / "a.zip", t, acc_d)
    out = tmp_path / "bag"
    assert main(["import", "phyphox", str(src), "-o", str(out)]) == 0
    assert "no gyroscope: angular_velocity_covariance[0] = -1" in capsys.readouterr().out
    back = read_imu(out)
    assert back.gyro is None
    np.testing.assert_allclose(back.accel, acc_v, rtol=1e-8, atol=1e-8)
    msgs = [bag_read.deserialize(d, c.msgtype) for c, _, d in bag_read.iter_messages(out, raw=True)]
    assert all(m.angular_velocity_covariance[0] == -1.0 for m in msgs)
    with pytest.raises(bag_format.BagError, match=r"no speed in the bag .*/speed.*topics present: "
                                             r"/imu \(sensor_msgs/msg/Imu\)"):
        bag_read.read_speed(out)


def test_unzipped_folders_read_like_the_zip_and_bad_cells_in_a_zip_are_named(tmp_path, vehicle):
    import zipfile

    t, acc_v, gyr_v = vehicle
    acc_d, gyr_d = device_from_vehicle(acc_v, gyr_v, FWD)
    z = sensor_logger_zip(tmp_path / "r.zip", T0, t, acc_d, t, gyr_d)
    folder = tmp_path / "unzipped"
    with zipfile.ZipFile(z) as zf:
        zf.extractall(folder)
    a, b = sensor_logger.load(z), sensor_logger.load(folder)
    np.testing.assert_array_equal(a.accel, b.accel)
    np.testing.assert_array_equal(a.t, b.t)
    p = phyphox_export(tmp_path / "p.zip", t, acc_d, gyr_d, sep=";", decimal=",")
    bad = tmp_path / "bad.zip"
    with zipfile.ZipFile(p) as zin, zipfile.ZipFile(bad, "w") as zout:
        for n in zin.namelist():
            text = zin.read(n).decode()
            if n == "Gyroscope.csv":
                lines = text.splitlines()
                lines[5] = lines[5].split(";")[0] + ";oops;0;0"
                text = "\n".join(lines) + "\n"
            zout.writestr(n, text)
    with pytest.raises(FormatError, match=r"bad\.zip:Gyroscope\.csv, row 6, column "
                                          r"'X \(rad/s\)': 'oops' is not a number"):
        phyphox.load(bad)


def test_relative_times_before_zero_still_make_a_bag(tmp_path, vehicle):
    # Sensor Logger's seconds_elapsed may be negative (samples before the start tap)
    t, acc_v, gyr_v = vehicle
    acc_d, gyr_d = device_from_vehicle(acc_v, gyr_v, FWD)
    z = sensor_logger_zip(tmp_path / "r.zip", T0, t - 0.75, acc_d, t - 0.75, gyr_d,
                          times="elapsed")  # seconds_elapsed = t - 0.5: starts at -0.5 s
    imu = sensor_logger.load(z)
    assert "shifted by +1 s" in str(imu.meta["import_report"])
    np.testing.assert_allclose(np.diff(imu.t), np.diff(t), atol=1e-9)
    back = read_imu(bag_write.write_imu_bag(tmp_path / "bag", imu))
    np.testing.assert_allclose(back.t - back.t[0], t - t[0], atol=1e-9)
