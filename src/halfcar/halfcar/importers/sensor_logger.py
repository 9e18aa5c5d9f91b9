"""Sensor Logger (tszheichoi, Android/iOS) zip export of CSVs -> ImuSeries (vehicle frame).

What the app writes (its UNITS.md / COORDINATES.md / CROSSPLATFORM.md):

* each ``<Sensor>.csv`` has ``time`` (UNIX epoch, **nanoseconds**),
  ``seconds_elapsed`` (s since the start tap, may be negative) and ``x, y, z``
  (often in the order z, y, x; read by name here);
* ``Gyroscope.csv``: rad/s, right-handed device axes, the same on both platforms;
* ``Accelerometer.csv``: acceleration **without gravity** (user acceleration),
  m/s^2; ``Gravity.csv``: the gravity vector, m/s^2;
  ``TotalAcceleration.csv`` (Android only): acceleration with gravity, m/s^2;
* signs: Android reads +9.81 on z for a phone flat on a table (specific force,
  our convention). iOS, unless *Standardise Units & Frames* is on, reports the
  opposite sign on all three axes (gravity points to -z flat on a table);
* ``Metadata.csv`` has a ``platform`` column (``ios`` / ``android``).

Specific force used here: Android (or iOS standardised): ``TotalAcceleration``
when present, else ``Accelerometer + Gravity``; iOS default:
``-(Accelerometer + Gravity)``. ``Orientation.csv`` is not imported: its
quaternion/Euler conventions differ between platforms and its yaw is
referenced to north; the estimator computes its own attitude.
"""

from __future__ import annotations

import io
import zipfile
from pathlib import Path, PurePosixPath

import numpy as np

from . import (
    DEFAULT_MOUNT,
    FormatError,
    ImportReport,
    Stream,
    finish,
    merge_streams,
    numeric_column,
    read_table,
    require_columns,
    where,
)

PLATFORMS = ("auto", "android", "ios")


def _members(zf: zipfile.ZipFile) -> dict[str, str]:
    out = {}
    for name in zf.namelist():
        base = PurePosixPath(name).name
        if base.lower().endswith(".csv") and not base.startswith("._"):
            out.setdefault(base.lower(), name)
    return out


def _table(zf, members, base, src):
    name = members.get(base.lower())
    if name is None:
        return None
    text = zf.read(name).decode("utf-8-sig", errors="strict")
    return read_table(None, text, name=f"{src}:{name}")


def _ns_column(df, column):
    """Exact integer nanoseconds (float parsing would lose them at epoch magnitudes)."""
    out = np.empty(len(df), dtype=np.int64)
    for i, v in enumerate(df[column].astype(str).str.strip()):
        try:
            out[i] = int(v)
        except ValueError:
            try:
                f = float(v)
            except ValueError:
                f = float("nan")
            if not np.isfinite(f):
                raise FormatError(f"{where(df.attrs['source'], i + 2, column)}: {v!r} is not "
                                  "a time in nanoseconds") from None
            out[i] = int(round(f))
    return out


def _stream(df, name):
    src = df.attrs["source"]
    require_columns(df, ["x", "y", "z"], f"the {name} log")
    if "time" in df.columns:
        ns = _ns_column(df, "time")
    elif "seconds_elapsed" in df.columns:
        ns = np.rint(numeric_column(df, "seconds_elapsed", allow_empty=False) * 1e9)
        ns = ns.astype(np.int64)
    else:
        raise FormatError(f"{src}: the {name} log needs a 'time' (ns) or 'seconds_elapsed' "
                          f"column; the header has {', '.join(map(repr, df.columns))}")
    vals = np.column_stack([numeric_column(df, c) for c in ("x", "y", "z")])
    return ns, vals


def load(path, *, platform: str = "auto", standardised: bool = False,
         mount=DEFAULT_MOUNT, base: str = "accel", method: str = "linear",
         accel_scale: float = 1.0):
    """Read a Sensor Logger zip export (or its unzipped folder) into an ImuSeries.

    Parameters
    ----------
    platform : ``auto`` (from ``Metadata.csv``), ``android`` or ``ios``.
    standardised : the app's *Standardise Units & Frames* setting was on
        (iOS values then follow the Android convention).
    mount : phone attitude in the vehicle (preset or roll,pitch,yaw deg).
    base, method : merging of the accelerometer and gyroscope streams.
    accel_scale : extra factor on the specific force (1 = as documented).
    """
    path = Path(path)
    src = str(path)
    if platform not in PLATFORMS:
        raise ValueError(f"platform must be one of {', '.join(PLATFORMS)}; got {platform!r}")
    if path.is_dir():
        zbuf = io.BytesIO()
        with zipfile.ZipFile(zbuf, "w") as zw:
            for f in sorted(path.glob("*.csv")):
                zw.write(f, f.name)
        zf = zipfile.ZipFile(zbuf)
    else:
        if not path.exists():
            raise FileNotFoundError(f"Sensor Logger export {path} does not exist")
        try:
            zf = zipfile.ZipFile(path)
        except zipfile.BadZipFile as exc:
            raise FormatError(f"{src}: not a zip file ({exc}); export the recording from "
                              "Sensor Logger as 'Zipped CSV'") from None
    with zf:
        members = _members(zf)
        report = ImportReport(src)
        meta_df = _table(zf, members, "Metadata.csv", src)
        plat = platform
        if plat == "auto":
            if meta_df is None or "platform" not in meta_df[0].columns or not len(meta_df[0]):
                raise FormatError(f"{src}: no Metadata.csv with a 'platform' column; pass "
                                  "platform='android' or 'ios' (--platform)")
            plat = str(meta_df[0]["platform"].iloc[0]).strip().lower()
            if plat not in ("android", "ios"):
                raise FormatError(f"{where(meta_df[1], 2, 'platform')}: unknown platform "
                                  f"{plat!r} (expected ios or android)")
        report.note(f"platform {plat}" + (" (standardised units & frames)" if standardised
                                          else ""))
        tables = {k: _table(zf, members, f"{k}.csv", src)
                  for k in ("Gyroscope", "Accelerometer", "Gravity", "TotalAcceleration")}
        if tables["Gyroscope"] is None:
            raise FormatError(f"{src}: no Gyroscope.csv in the export; enable the Gyroscope "
                              f"sensor in Sensor Logger (found: {', '.join(members.values())})")
        raw = {k: _stream(v[0], k) for k, v in tables.items() if v is not None}
        offset = min(int(ns.min()) for ns, _ in raw.values() if ns.size) // 10**9 * 10**9
        streams = {k: Stream(k.lower(), (ns - offset) / 1e9, v) for k, (ns, v) in raw.items()}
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
                                      + (" or TotalAcceleration.csv" if android_like else ""))
            sub = ImportReport(src)
            ta, ua, ga = merge_streams(streams["Accelerometer"], streams["Gravity"], sub)
            total = ua + ga
            sign = 1.0 if android_like else -1.0
            report.note("specific force = " + ("" if sign > 0 else "-(")
                        + "Accelerometer.csv + Gravity.csv" + ("" if sign > 0 else ")")
                        + ("" if sign > 0 else "  [iOS sign convention]"))
            report.warnings += [f"accelerometer+gravity: {w}" for w in sub.warnings]
            acc = Stream("accelerometer", ta, sign * total)
        gyro = streams["Gyroscope"]
        gyro.name = "gyroscope"
        t, a, g = merge_streams(acc, gyro, report, base=base, method=method)
        if "orientation.csv" in members:
            report.note("Orientation.csv not imported (platform-specific conventions; the "
                        "estimator computes the attitude)")
    return finish("sensor-logger", t, a * float(accel_scale), g, report, mount=mount,
                  time_offset_ns=offset, extra_meta={"platform": plat})
