"""SensorLog (Bernd Thomas, iOS) CSV -> ImuSeries (vehicle frame), with speed and GPS.

What the app writes: one CSV (``,`` by default; ``;``, tab or ``|`` when chosen),
one row per logging tick, a column per value with its unit in brackets:
``loggingTime(txt)`` (wall clock, ISO 8601 with the zone offset),
``loggingSample(N)``, ``locationTimestamp_since1970(s)``,
``locationLatitude(WGS84)``, ``locationLongitude(WGS84)``, ``locationAltitude(m)``,
``locationSpeed(m/s)`` (-1 when unknown), ``locationHorizontalAccuracy(m)``,
``locationVerticalAccuracy(m)``, ``accelerometerTimestamp_sinceReboot(s)``,
``accelerometerAccelerationX(G)``..., ``motionTimestamp_sinceReboot(s)``,
``motionRotationRateX(rad/s)``..., ``motionUserAccelerationX(G)``,
``motionGravityX(G)``..., ``gyroTimestamp_sinceReboot(s)``,
``gyroRotationX(rad/s)``... (only the sensors switched on; empty cells before
a sensor's first value).

Units and signs: Core Motion's, **in g** (``(G)``): a phone flat on a table,
screen up, reads accelerometer z = **-1** (iOS sign convention, the opposite of
Android's). Specific force here = ``-9.80665 * accelerometerAcceleration``
(else ``-(motionUserAcceleration + motionGravity)``); angular velocity =
``motionRotationRate`` (bias-corrected by Core Motion; else the raw
``gyroRotation``), rad/s, right-handed: the same on every platform.

Times: the sensor timestamps (s since reboot) are the sample times; they are
put on the wall clock by the median of ``loggingTime - timestamp`` (reported).
Without them, ``loggingTime`` is used. Location fixes are the distinct
``locationTimestamp_since1970`` rows.
"""

from __future__ import annotations

import numpy as np

from halfcar.io.importers import (
    DEFAULT_MOUNT,
    FormatError,
    ImportReport,
    Stream,
    finish,
    header_list,
    location,
    merge_streams,
    numeric_column,
)
from halfcar.io.importers.tables import datetime_ns_column, parse_header, read_table, unit_factor

#: Core Motion's accelerations (g, z = -1 at rest screen up) -> specific force (m/s^2).
IOS_SIGN = -1.0


def _cols(df):
    return {parse_header(c).label.lower(): c for c in df.columns}


def _xyz(df, cols, prefix, quantity):
    """``(values (N, 3) SI, column names)`` of ``<prefix>X(unit)`` etc., or None."""
    names = [cols.get(f"{prefix}{a}") for a in "xyz"]
    if not any(names):
        return None
    if not all(names):
        raise FormatError(f"{df.attrs['source']}: {prefix}X/Y/Z incomplete; the header has "
                          f"{header_list(df)}")
    src = df.attrs["source"]
    vals = np.column_stack([numeric_column(df, c) * unit_factor(parse_header(c).unit, quantity,
                                                                source=src, column=c)
                            for c in names])
    return vals, names


def _clock(df, cols, stamp_key, wall_ns, report, what):
    """Sample times (epoch ns) of one sensor: its own timestamps on the wall clock."""
    c = cols.get(stamp_key)
    if c is None:
        if wall_ns is None:
            raise FormatError(f"{df.attrs['source']}: no {stamp_key} and no loggingTime(txt) "
                              f"column for the {what} times; the header has {header_list(df)}")
        report.note(f"{what}: no {stamp_key} column; loggingTime(txt) used as sample time")
        return wall_ns.astype(float), None
    ts = numeric_column(df, c)
    if wall_ns is None:
        return np.rint(ts * 1e9), c
    ok = np.isfinite(ts)
    if not ok.any():
        return np.full(ts.shape, np.nan), c
    shift = np.median(wall_ns[ok] - np.rint(ts[ok] * 1e9))
    report.note(f"{what}: {c} put on the wall clock (loggingTime - timestamp: median "
                f"{shift / 1e9:.3f} s, spread "
                f"{np.ptp(wall_ns[ok] - np.rint(ts[ok] * 1e9)) / 1e6:.1f} ms)")
    return np.rint(ts * 1e9) + shift, c


def _sensor(df, ns, vals, name, report):
    """A Stream of the rows that hold a sample (rows before a sensor's first value dropped)."""
    have = np.isfinite(ns) & np.any(np.isfinite(vals), axis=1)
    empty = int(np.sum(~have))
    if empty:
        report.note(f"{name}: {empty} rows without a {name} sample skipped")
    ns = ns[have].astype(np.int64)
    return ns, vals[have], np.asarray(df.index)[have]


def load(path, *, mount=DEFAULT_MOUNT, base: str = "accel", method: str = "linear",
         accel_scale: float = 1.0):
    """Read a SensorLog CSV into an ImuSeries (speed and fixes in ``meta``)."""
    df, src = read_table(path)
    report = ImportReport(src)
    cols = _cols(df)
    wall = None
    if "loggingtime" in cols:
        wall = datetime_ns_column(df, cols["loggingtime"])
    acc = _xyz(df, cols, "accelerometeracceleration", "acceleration")
    if acc is not None:
        a_ns, a_stamp = _clock(df, cols, "accelerometertimestamp_sincereboot", wall, report,
                               "accelerometer")
        a_vals = IOS_SIGN * acc[0]
        report.note("specific force = -accelerometerAcceleration (g -> m/s^2, iOS sign)")
    else:
        user = _xyz(df, cols, "motionuseracceleration", "acceleration")
        grav = _xyz(df, cols, "motiongravity", "acceleration")
        if user is None or grav is None:
            raise FormatError(f"{src}: no accelerometerAccelerationX(G) (or motionUserAcceleration"
                              f" + motionGravity) columns; switch on the accelerometer in "
                              f"SensorLog; the header has {header_list(df)}")
        a_ns, a_stamp = _clock(df, cols, "motiontimestamp_sincereboot", wall, report,
                               "accelerometer")
        a_vals = IOS_SIGN * (user[0] + grav[0])
        report.note("specific force = -(motionUserAcceleration + motionGravity) (g -> m/s^2, "
                    "iOS sign)")
    ns, vals, rows = _sensor(df, a_ns, a_vals, "accelerometer", report)
    streams = {"accel": (ns, vals, rows)}
    for prefix, stamp in (("motionrotationrate", "motiontimestamp_sincereboot"),
                          ("gyrorotation", "gyrotimestamp_sincereboot")):
        gyr = _xyz(df, cols, prefix, "angular_velocity")
        if gyr is not None:
            g_ns, _ = _clock(df, cols, stamp, wall, report, "gyroscope")
            streams["gyro"] = _sensor(df, g_ns, gyr[0], "gyroscope", report)
            report.note(f"angular velocity = {', '.join(gyr[1])}")
            break
    all_ns = np.concatenate([s[0] for s in streams.values()])
    if not all_ns.size:
        raise FormatError(f"{src}: no accelerometer samples")
    offset = int(all_ns.min() // 10**9 * 10**9)
    acc_s = Stream("accelerometer", (ns - offset) / 1e9, vals, rows)
    gyr_s = None
    if "gyro" in streams:
        g_ns, g_vals, g_rows = streams["gyro"]
        gyr_s = Stream("gyroscope", (g_ns - offset) / 1e9, g_vals, g_rows)
    t, a, g = merge_streams(acc_s, gyr_s, report, base=base, method=method)
    speed = fix = None
    if "locationtimestamp_since1970" in cols:
        speed, fix = _location(df, cols, offset, report)
    return finish("sensorlog", t, a * float(accel_scale), g, report, mount=mount,
                  time_offset_ns=offset, speed=speed, fix=fix, extra_meta={"platform": "ios"})


def _location(df, cols, offset, report):
    src = df.attrs["source"]
    ts = numeric_column(df, cols["locationtimestamp_since1970"])
    ok = np.isfinite(ts) & (ts > 0)
    _, first = np.unique(ts[ok], return_index=True)  # one row per fix
    idx = np.flatnonzero(ok)[np.sort(first)]
    report.note(f"location: {idx.size} distinct fixes in {int(ok.sum())} rows")

    def col(key, quantity):
        c = cols.get(key)
        if c is None:
            return None
        return (numeric_column(df, c) * unit_factor(parse_header(c).unit, quantity, source=src,
                                                    column=c))[idx]

    return location(report, src, np.rint(ts[idx] * 1e9).astype(np.int64), offset,
                    speed=col("locationspeed", "speed"), lat=col("locationlatitude", "angle"),
                    lon=col("locationlongitude", "angle"), alt=col("locationaltitude", "length"),
                    h_acc=col("locationhorizontalaccuracy", "length"),
                    v_acc=col("locationverticalaccuracy", "length"))
