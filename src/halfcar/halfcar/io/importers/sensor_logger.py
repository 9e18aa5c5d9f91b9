"""Sensor Logger (tszheichoi, Android/iOS) zip export of CSVs -> ImuSeries (vehicle frame).

What the app writes (its UNITS.md / COORDINATES.md / CROSSPLATFORM.md):

* each ``<Sensor>.csv`` has ``time`` (UNIX epoch, **nanoseconds**),
  ``seconds_elapsed`` (s since the start tap, may be negative) and ``x, y, z``
  (often in the order z, y, x; read by name here). Variants seen in exports
  and re-saves: upper-case ``X, Y, Z``, ``ACCELEROMETER Z (m/s²)``-style names
  with the unit in the header (g is converted), only one of the two time columns;
* ``Gyroscope.csv``: rad/s, right-handed device axes, the same on both platforms;
* ``Accelerometer.csv``: acceleration **without gravity** (user acceleration),
  m/s^2; ``Gravity.csv``: the gravity vector, m/s^2;
  ``TotalAcceleration.csv`` (Android only): acceleration with gravity, m/s^2;
* signs: Android reads +9.81 on z for a phone flat on a table (specific force,
  our convention). iOS, unless *Standardise Units & Frames* is on, reports the
  opposite sign on all three axes (gravity points to -z flat on a table);
* ``Metadata.csv`` has ``platform`` (``ios`` / ``android``) and, in recent
  versions, ``standardisation`` (``true``/``false``: whether the app already
  converted iOS values to the Android convention);
* ``Location.csv``: ``time, seconds_elapsed, ..., speed`` (m/s, -1 when
  unknown), ``bearing, altitude, longitude, latitude``, ``horizontalAccuracy``,
  ``verticalAccuracy`` (m).

Specific force used here: Android (or iOS standardised): ``TotalAcceleration``
when present, else ``Accelerometer + Gravity``; iOS default:
``-(Accelerometer + Gravity)``. No ``Gyroscope.csv``: the gyro is absent.
``Orientation.csv`` is not imported: its quaternion/Euler conventions differ
between platforms and its yaw is referenced to north; the estimator computes
its own attitude.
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
    where,
)
from halfcar.io.importers.tables import (
    Bundle,
    epoch_ns_column,
    parse_header,
    seconds_to_ns_column,
    unit_factor,
)

PLATFORMS = ("auto", "android", "ios")
_TRUE = ("true", "1", "yes", "on")
_FALSE = ("false", "0", "no", "off")


def _axes(df, name):
    """``{axis: (column, factor to m/s^2 or rad/s)}`` from ``x``/``X``/``... Z (unit)``."""
    quantity = "angular_velocity" if name == "Gyroscope" else "acceleration"
    out = {}
    for c in df.columns:
        h = parse_header(c)
        words = h.label.split()
        if words and words[-1].lower() in ("x", "y", "z"):
            out[words[-1].lower()] = (c, unit_factor(h.unit, quantity, source=df.attrs["source"],
                                                     column=c, default="m/s^2"
                                                     if quantity == "acceleration" else "rad/s"))
    missing = [a for a in "xyz" if a not in out]
    if missing:
        raise FormatError(f"{df.attrs['source']}: the {name} log needs x, y, z columns (axis "
                          f"{', '.join(missing)} missing); the header has {header_list(df)}")
    return out


def _times(df, name):
    """Epoch ns from ``time`` (ns), else ns from ``seconds_elapsed`` (relative), + a flag."""
    by_key = {parse_header(c).key: c for c in df.columns}
    tcol = by_key.get("time") or by_key.get("timestamp")
    if tcol is not None:
        unit = parse_header(tcol).unit
        if unit is None or unit.lower() == "ns":
            return epoch_ns_column(df, tcol), True
        return seconds_to_ns_column(df, tcol, unit_factor(unit, "time", source=df.attrs[
            "source"], column=tcol)), True
    scol = by_key.get("secondselapsed")
    if scol is not None:
        return seconds_to_ns_column(df, scol), False
    raise FormatError(f"{df.attrs['source']}: the {name} log needs a 'time' (ns) or "
                      f"'seconds_elapsed' column; the header has {header_list(df)}")


def _read(df, name):
    ns, absolute = _times(df, name)
    axes = _axes(df, name)
    vals = np.column_stack([numeric_column(df, axes[a][0]) * axes[a][1] for a in "xyz"])
    return ns, vals, absolute, np.asarray(df.index)


def _flag(df, src, column):
    v = str(df[column].iloc[0]).strip().lower()
    if v in _TRUE:
        return True
    if v in _FALSE:
        return False
    raise FormatError(f"{where(src, df.index[0], column)}: {v!r} is not true or false")


def load(path, *, platform: str = "auto", standardised: bool | None = None,
         mount=DEFAULT_MOUNT, base: str = "accel", method: str = "linear",
         accel_scale: float = 1.0):
    """Read a Sensor Logger zip export (or its unzipped folder) into an ImuSeries.

    Parameters
    ----------
    platform : ``auto`` (from ``Metadata.csv``), ``android`` or ``ios``.
    standardised : the app's *Standardise Units & Frames* setting was on (iOS
        values then follow the Android convention). None: from the
        ``standardisation`` column of ``Metadata.csv``, else off.
    mount : phone attitude in the vehicle (preset or roll,pitch,yaw deg).
    base, method : merging of the accelerometer and gyroscope streams.
    accel_scale : extra factor on the specific force (1 = as documented).

    ``Location.csv`` speed and fixes go to ``meta["speed"]``/``meta["fix"]``.
    """
    if platform not in PLATFORMS:
        raise ValueError(f"platform must be one of {', '.join(PLATFORMS)}; got {platform!r}")
    with Bundle(path, "Sensor Logger export") as b:
        src = str(b.path)
        if b.is_single_file:
            raise FormatError(f"{src}: not a zip file or folder; export the recording from "
                              "Sensor Logger as 'Zipped CSV'")
        report = ImportReport(src)
        tables = {}
        for k in ("Metadata", "Gyroscope", "Accelerometer", "Gravity", "TotalAcceleration",
                  "Location"):
            m = b.find(f"{k}.csv")
            tables[k] = None if m is None else b.table(m)
        members = b.names()
    meta_df = tables.pop("Metadata")
    plat = platform
    if plat == "auto":
        if meta_df is None or "platform" not in meta_df[0].columns or not len(meta_df[0]):
            raise FormatError(f"{src}: no Metadata.csv with a 'platform' column; pass "
                              "platform='android' or 'ios' (--platform)")
        plat = str(meta_df[0]["platform"].iloc[0]).strip().lower()
        if plat not in ("android", "ios"):
            raise FormatError(f"{where(meta_df[1], meta_df[0].index[0], 'platform')}: unknown "
                              f"platform {plat!r} (expected ios or android)")
    std_meta = None
    if meta_df is not None and "standardisation" in meta_df[0].columns and len(meta_df[0]):
        std_meta = _flag(meta_df[0], meta_df[1], "standardisation")
    if standardised is None:
        standardised = bool(std_meta)
        how = ("from Metadata.csv" if std_meta is not None
               else "Metadata.csv has no 'standardisation' column: assumed off")
    else:
        how = "as given"
        if std_meta is not None and std_meta != standardised:
            report.warn(f"standardised={standardised} given, but Metadata.csv says "
                        f"standardisation={str(std_meta).lower()}; using the value given")
    report.note(f"platform {plat}; standardised units & frames "
                f"{'on' if standardised else 'off'} ({how})")
    loc = tables.pop("Location")
    raw = {k: _read(v[0], k) for k, v in tables.items() if v is not None}
    kinds = {k: r[2] for k, r in raw.items()}
    if len(set(kinds.values())) > 1:
        rel = [k for k, a in kinds.items() if not a]
        raise FormatError(f"{src}: {', '.join(rel)} have only 'seconds_elapsed' (relative) "
                          "times, the others epoch 'time': cannot put them on one clock")
    offset = min(int(r[0].min()) for r in raw.values() if r[0].size) // 10**9 * 10**9 \
        if any(r[0].size for r in raw.values()) else 0
    streams = {k: Stream(k.lower(), (ns - offset) / 1e9, v, rows)
               for k, (ns, v, _, rows) in raw.items()}
    android_like = plat == "android" or standardised
    if android_like and "TotalAcceleration" in streams:
        acc = streams["TotalAcceleration"]
        report.note("specific force = TotalAcceleration.csv")
        acc.name = "accelerometer"
    else:
        for need in ("Accelerometer", "Gravity"):
            if need not in streams:
                raise FormatError(f"{src}: no {need}.csv; the specific force needs "
                                  "Accelerometer.csv (without gravity) and Gravity.csv"
                                  + (" or TotalAcceleration.csv" if android_like else "")
                                  + f" (found: {', '.join(members)})")
        sub = ImportReport(src)
        ta, ua, ga = merge_streams(streams["Accelerometer"], streams["Gravity"], sub)
        sign = 1.0 if android_like else -1.0
        report.note("specific force = " + ("" if sign > 0 else "-(")
                    + "Accelerometer.csv + Gravity.csv" + ("" if sign > 0 else ")")
                    + ("" if sign > 0 else "  [iOS sign convention]"))
        report.warnings += [f"accelerometer+gravity: {w}" for w in sub.warnings]
        acc = Stream("accelerometer", ta, sign * (ua + ga))
    gyro = streams.get("Gyroscope")
    if gyro is not None:
        gyro.name = "gyroscope"
    t, a, g = merge_streams(acc, gyro, report, base=base, method=method)
    if any(n.lower().endswith("orientation.csv") for n in members):
        report.note("Orientation.csv not imported (platform-specific conventions; the "
                    "estimator computes the attitude)")
    speed = fix = None
    if loc is not None:
        speed, fix = _location(loc[0], loc[1], offset, kinds, report)
    return finish("sensor-logger", t, a * float(accel_scale), g, report, mount=mount,
                  time_offset_ns=offset, speed=speed, fix=fix,
                  extra_meta={"platform": plat, "standardised": bool(standardised)})


def _location(df, src, offset, kinds, report):
    ns, absolute = _times(df, "Location")
    if kinds and absolute != next(iter(kinds.values())):
        report.warn(f"{src}: its times are {'absolute' if absolute else 'relative'}, unlike "
                    "the sensors'; location not imported")
        return None, None
    cols = {parse_header(c).key: c for c in df.columns}

    def col(key):
        return numeric_column(df, cols[key]) if key in cols else None

    return location(report, src, ns, offset, speed=col("speed"), lat=col("latitude"),
                    lon=col("longitude"), alt=col("altitude"), h_acc=col("horizontalaccuracy"),
                    v_acc=col("verticalaccuracy"))
