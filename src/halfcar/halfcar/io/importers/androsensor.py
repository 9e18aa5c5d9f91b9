"""AndroSensor (Fiv Asim, Android) CSV -> ImuSeries (vehicle frame), with speed and GPS.

What the app writes: one CSV per recording (``Sensor_record_<date>_<time>_AndroSensor.csv``),
``;``-separated in many locales (decimal commas then) or ``,``, sometimes with
a title line above the header; one row per logging interval holding the
latest value of every sensor switched on. Header cells carry the unit, with
the app's own spacing: ``ACCELEROMETER X (m/s²)``, ``GRAVITY X (m/s²)``,
``LINEAR ACCELERATION X (m/s²)``, ``GYROSCOPE X (rad/s)`` (``(°/s)`` in some
versions), ``LOCATION Latitude : ``, ``LOCATION Longitude : ``,
``LOCATION Altitude ( m)``, ``LOCATION Speed ( Kmh)``, ``LOCATION Accuracy ( m)``,
``Time since start in ms ``, ``YYYY-MO-DD HH-MI-SS_SSS`` (local wall clock,
``2018-04-04 21:39:36:123``).

Units and signs: Android's: m/s^2 **with gravity** (``ACCELEROMETER``), +9.81
on z for a phone flat on a table; rad/s (°/s converted), right-handed; speed
km/h (converted to m/s). Without ``ACCELEROMETER`` columns the specific force
is ``GRAVITY + LINEAR ACCELERATION``. The sample time is ``Time since start in
ms``, put on the wall clock (taken as UTC, no zone shift) by the median of
``wall clock - time since start``. The location columns repeat the last fix on
every row: only rows where it changed are kept as fixes.
"""

from __future__ import annotations

import re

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
from halfcar.io.importers.tables import (
    datetime_ns_column,
    parse_header,
    read_table,
    seconds_to_ns_column,
    split_ns,
    unit_factor,
)

_HEADER = r"ACCELEROMETER|GYROSCOPE|Time since start"
_WALL = "YYYY-MO-DD HH-MI-SS_SSS"
_WALL_FORMATS = ("%Y-%m-%d %H:%M:%S:%f", "%Y-%m-%d %H-%M-%S_%f", "%Y-%m-%d %H:%M:%S.%f",
                 "%Y-%m-%d %H-%M-%S-%f")


def _norm(c: str) -> str:
    return re.sub(r"\s+", " ", c.strip().lower())


def _xyz(df, sensor, quantity):
    """``(values (N, 3) SI, columns)`` of ``<SENSOR> X (unit)`` ..., or None."""
    found = {}
    for c in df.columns:
        h = parse_header(c)
        m = re.fullmatch(rf"{sensor}\s+([xyz])", _norm(h.label))
        if m:
            found[m.group(1)] = (c, h.unit)
    if not found:
        return None
    missing = [a for a in "xyz" if a not in found]
    if missing:
        raise FormatError(f"{df.attrs['source']}: {sensor.upper()} axis {', '.join(missing)} "
                          f"missing; the header has {header_list(df)}")
    src = df.attrs["source"]
    vals = np.column_stack([numeric_column(df, found[a][0])
                            * unit_factor(found[a][1], quantity, source=src, column=found[a][0])
                            for a in "xyz"])
    return vals, [found[a][0] for a in "xyz"]


def _wall_clock(df, column):
    last = None
    for fmt in _WALL_FORMATS:
        try:
            return datetime_ns_column(df, column, fmt)
        except FormatError as exc:
            last = exc
    raise last


def load(path, *, mount=DEFAULT_MOUNT, base: str = "accel", method: str = "linear",
         accel_scale: float = 1.0):
    """Read an AndroSensor CSV into an ImuSeries (speed and fixes in ``meta``)."""
    df, src = read_table(path, header=_HEADER)
    report = ImportReport(src)
    by_norm = {_norm(c): c for c in df.columns}
    tcol = next((c for k, c in by_norm.items() if k.startswith("time since start")), None)
    wcol = by_norm.get(_norm(_WALL))
    if tcol is None and wcol is None:
        raise FormatError(f"{src}: no 'Time since start in ms' or '{_WALL}' column; the header "
                          f"has {header_list(df)}")
    wall = _wall_clock(df, wcol) if wcol is not None else None
    if tcol is not None:
        unit = "ms" if re.search(r"\bms\b", tcol.lower()) else "s"
        ns = seconds_to_ns_column(df, tcol, 1e-3 if unit == "ms" else 1.0)
        if wall is not None:
            d = wall - ns
            shift = int(np.median(d))
            report.note(f"time since start put on the wall clock ({wcol}, taken as UTC): median "
                        f"offset, spread {np.ptp(d) / 1e6:.1f} ms")
            ns = ns + shift
    else:
        ns = wall
        report.note(f"no 'Time since start' column: {wcol} used as sample time (ms resolution)")
    acc = _xyz(df, "accelerometer", "acceleration")
    if acc is not None:
        a_vals = acc[0]
        report.note("specific force = ACCELEROMETER X/Y/Z")
    else:
        grav, lin = _xyz(df, "gravity", "acceleration"), _xyz(df, "linear acceleration",
                                                               "acceleration")
        if grav is None or lin is None:
            raise FormatError(f"{src}: no ACCELEROMETER X/Y/Z (or GRAVITY + LINEAR ACCELERATION) "
                              f"columns; switch on the accelerometer in AndroSensor; the header "
                              f"has {header_list(df)}")
        a_vals = grav[0] + lin[0]
        report.note("specific force = GRAVITY + LINEAR ACCELERATION")
    t, offset = split_ns(ns)
    rows = np.asarray(df.index)
    acc_s = Stream("accelerometer", t, a_vals, rows)
    gyr = _xyz(df, "gyroscope", "angular_velocity")
    gyr_s = None if gyr is None else Stream("gyroscope", t, gyr[0], rows)
    t, a, g = merge_streams(acc_s, gyr_s, report, base=base, method=method)

    def col(label, quantity=None):
        c = next((c for k, c in by_norm.items() if _norm(parse_header(c).label)
                  .rstrip(" :") == label), None)
        if c is None:
            return None
        v = numeric_column(df, c)
        if quantity:
            v = v * unit_factor(parse_header(c).unit, quantity, source=src, column=c)
        return v

    speed, fix = location(report, src, ns, offset, speed=col("location speed", "speed"),
                          lat=col("location latitude"), lon=col("location longitude"),
                          alt=col("location altitude", "length"),
                          h_acc=col("location accuracy", "length"), dedupe=True)
    return finish("androsensor", t, a * float(accel_scale), g, report, mount=mount,
                  time_offset_ns=offset, speed=speed, fix=fix, extra_meta={"platform": "android"})
