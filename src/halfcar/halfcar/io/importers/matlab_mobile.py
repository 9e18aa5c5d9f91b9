"""MATLAB Mobile sensor logs (the paper's app) -> ImuSeries (vehicle frame).

MATLAB Mobile logs ``Acceleration`` (m/s^2, **including gravity**, +9.81 on z
for a device face-up on a table - MathWorks documents this for both its iOS and
Android support packages; MATLAB converts iOS's Core Motion g values) and
``AngularVelocity`` (rad/s, right-handed device axes) as MATLAB *timetables*
with variables ``X, Y, Z`` and row times ``Timestamp`` (datetime), saved in a
``.mat`` file. scipy cannot read timetable objects, so two forms are read:

* **CSV** written in MATLAB, either one file per sensor
  (``writetimetable(Acceleration, "accel.csv")`` -> ``Timestamp,X,Y,Z``; give the
  gyroscope file as ``gyro=``), or one file with both
  (``writetimetable(synchronize(Acceleration, AngularVelocity), "log.csv")`` ->
  ``Timestamp,X_Acceleration,...,X_AngularVelocity,...``; also accepted:
  ``Acceleration_X``, ``AccelX``, ``ax``/``gx``-style names), or ``writetable``
  of a converted table (``Acceleration_Timestamp,X,Y,Z``: the time column names
  the sensor). The time column (``Timestamp``/``Time``/``t``, or
  ``<Sensor>_Timestamp``) holds datetimes (``13-Dec-2026 12:00:00.125``, ISO
  8601; taken as UTC, no time-zone shift), durations (``00:00:01.250``,
  ``1.25 sec``) or plain seconds. Without angular velocity the gyro is absent.
* the **struct form** of the ``.mat``: variables (or fields of one struct)
  ``Acceleration`` and ``AngularVelocity``, each a struct with ``Timestamp``
  (seconds, e.g. ``posixtime(t)`` or ``seconds(t - t(1))``; MATLAB datenums
  are recognised by their size) and ``X``/``Y``/``Z`` or ``Data`` (N x 3), or an
  N x 4 matrix ``[t x y z]``. ``Orientation`` is not imported (azimuth/pitch/
  roll in degrees with platform-specific conventions). A ``.mat`` of the
  timetables themselves (what MATLAB Mobile saves) holds MATLAB objects that
  scipy returns as opaque values: the error says how to export them.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from halfcar.io.importers import (
    DEFAULT_MOUNT,
    FormatError,
    ImportReport,
    Stream,
    finish,
    merge_streams,
    numeric_column,
    read_table,
    where,
)
from halfcar.io.importers.tables import split_ns

_ACC = ("acceleration", "accel", "acc", "a")
_GYR = ("angularvelocity", "angvel", "gyroscope", "gyro", "gyr", "g", "w")
_AXES = {"x": 0, "y": 1, "z": 2, "1": 0, "2": 1, "3": 2}
_TIMES = ("timestamp", "time", "times", "t", "timesec", "times", "timestamps")
_EPOCH_DATENUM = 719529.0  # MATLAB datenum of 1970-01-01


def _norm(name: str) -> str:
    return re.sub(r"[^a-z0-9]", "", name.lower())


def _classify(column: str):
    """``("acc"|"gyr", axis)`` for a column name, or None."""
    n = _norm(column)
    for sensor, words in (("acc", _ACC), ("gyr", _GYR)):
        for w in words:
            for ax, k in _AXES.items():
                if n in (w + ax, ax + w):
                    return sensor, k
    return None


def _time_columns(df) -> dict:
    """``{sensor or None: time column}``: ``Timestamp``/``Time``/``t``, or a sensor's own
    (``Acceleration_Timestamp``, ``Timestamp_AngularVelocity``, ``AccelTime``)."""
    out = {}
    for c in df.columns:
        n = _norm(c)
        if n in _TIMES:
            out.setdefault(None, c)
            continue
        for sensor, words in (("acc", _ACC), ("gyr", _GYR)):
            if any(n in (w + tw, tw + w) for w in words if len(w) > 1 for tw in _TIMES
                   if len(tw) > 1):
                out.setdefault(sensor, c)
    if not out:
        raise FormatError(f"{df.attrs['source']}: no time column (Timestamp, Time, t or "
                          f"Acceleration_Timestamp); the header has "
                          f"{', '.join(map(repr, df.columns))}")
    return out


def _parse_times(df, column):
    """Times in seconds (float) and an integer ns offset, from any of the accepted forms."""
    import pandas as pd

    raw = df[column].astype(str).str.strip()
    src = df.attrs["source"]
    try:
        return numeric_column(df, column, allow_empty=False), 0
    except FormatError:
        pass
    secs = raw.str.replace(r"\s*(sec|secs|s)$", "", regex=True)
    if secs.str.fullmatch(r"[-+]?\d+(\.\d*)?([eE][-+]?\d+)?").all():
        return secs.astype(float).to_numpy(), 0
    if raw.str.fullmatch(r"\d+:\d\d:\d\d(\.\d*)?").all():  # durations, not clock times
        parsers = (pd.to_timedelta,)
    else:
        parsers = (lambda s: pd.to_datetime(s, format="mixed", utc=True), pd.to_timedelta)
    for parse in parsers:
        try:
            vals = parse(raw)
        except (ValueError, TypeError, OverflowError):
            continue
        if vals.isna().any():
            i = int(np.flatnonzero(vals.isna().to_numpy())[0])
            raise FormatError(f"{where(src, i + 2, column)}: {raw.iloc[i]!r} is not a time")
        try:
            ns = vals.dt.as_unit("ns").astype("int64").to_numpy()
        except (ValueError, OverflowError):  # pandas' OutOfBoundsDatetime is a ValueError
            raise FormatError(f"{src}: column {column!r}: times out of range "
                              f"({raw.iloc[0]!r} .. {raw.iloc[-1]!r})") from None
        return split_ns(ns, None if vals.dtype.kind == "M" else 0)
    for i, v in enumerate(raw):  # find the first bad cell for the message
        try:
            pd.to_datetime(v, format="mixed")
        except (ValueError, TypeError):
            try:
                pd.to_timedelta(v)
            except (ValueError, TypeError):
                raise FormatError(f"{where(src, i + 2, column)}: {v!r} is not a time "
                                  "(datetime, duration or seconds)") from None
    raise FormatError(f"{src}: column {column!r}: mixed time formats")


def _sensor_columns(df, sensor_hint=None):
    found = {"acc": {}, "gyr": {}}
    for c in df.columns:
        k = _classify(c)
        if k:
            found[k[0]][k[1]] = c
        elif sensor_hint and _norm(c) in _AXES and _AXES[_norm(c)] in range(3):
            found[sensor_hint].setdefault(_AXES[_norm(c)], c)
    return found


def _hint_of(df, path, gyro):
    """The sensor that bare ``X, Y, Z`` columns belong to."""
    times = _time_columns(df)
    named = [k for k in times if k is not None]
    if len(named) == 1:
        return named[0]
    return _hint(path) or ("acc" if gyro is not None else None)


def _stream_from(df, t, cols, name):
    vals = np.column_stack([numeric_column(df, cols[k]) for k in range(3)])
    ok = ~np.all(np.isnan(vals), axis=1)  # synchronize() fills the other sensor's gaps
    return Stream(name, t[ok], vals[ok], np.flatnonzero(ok) + 2)


def _hint(path):
    n = _norm(Path(path).stem)
    if "angular" in n or "gyro" in n:
        return "gyr"
    if "accel" in n:
        return "acc"
    return None


def _load_csv(path, gyro, report):
    df, src = read_table(path)
    times = _time_columns(df)
    parsed = {k: _parse_times(df, c) for k, c in times.items()}
    hint = _hint_of(df, path, gyro)
    cols = _sensor_columns(df, hint)
    if not cols["acc"] and not cols["gyr"] and hint is None:
        raise FormatError(f"{src}: columns {', '.join(map(repr, df.columns))}: cannot tell which "
                          "sensor X, Y, Z belong to; name the file Acceleration.csv (or "
                          "AngularVelocity.csv), or write it with writetimetable(synchronize("
                          "Acceleration, AngularVelocity)) for X_Acceleration, ... columns")
    offsets = {off for _, off in parsed.values()}
    offset = min(offsets)
    streams = {}
    for key, name in (("acc", "accelerometer"), ("gyr", "gyroscope")):
        if len(cols[key]) == 3:
            t, off = parsed.get(key) or parsed.get(None) or next(iter(parsed.values()))
            streams[key] = _stream_from(df, t + (off - offset) / 1e9, cols[key], name)
        elif cols[key]:
            raise FormatError(f"{src}: {name} axis columns incomplete "
                              f"({', '.join(cols[key].values())})")
    if gyro is not None:
        gdf, gsrc = read_table(gyro)
        report.source = f"{src} + {gsrc}"
        gtimes = _time_columns(gdf)
        gt, goff = _parse_times(gdf, gtimes.get("gyr") or next(iter(gtimes.values())))
        gcols = _sensor_columns(gdf, "gyr")
        if len(gcols["gyr"]) != 3:
            raise FormatError(f"{gsrc}: no angular-velocity X/Y/Z columns; the header has "
                              f"{', '.join(map(repr, gdf.columns))}")
        if (goff == 0) != (offset == 0):
            raise FormatError(f"{gsrc}: its times are {'absolute' if goff else 'relative'} "
                              f"but {src}'s are {'absolute' if offset else 'relative'}")
        streams["gyr"] = _stream_from(gdf, gt + (goff - offset) / 1e9, gcols["gyr"],
                                      "gyroscope")
    if "acc" not in streams:
        raise FormatError(f"{report.source}: no Acceleration X/Y/Z columns found; the header has "
                          f"{', '.join(map(repr, df.columns))}"
                          + ("; this looks like the AngularVelocity log: pass the Acceleration "
                             "CSV as FILE and this one as --gyro" if "gyr" in streams else ""))
    if "gyr" not in streams:
        report.note("no AngularVelocity columns and no --gyro file: accelerometer only")
    return streams["acc"], streams.get("gyr"), offset


# -- .mat struct form ------------------------------------------------------------------------
def _is_opaque(v) -> bool:
    from scipy.io.matlab import MatlabOpaque

    if isinstance(v, MatlabOpaque):
        return True
    dt = getattr(v, "dtype", None)
    return bool(dt is not None and dt.names and {"s0", "s1", "s2", "arr"} <= set(dt.names))


def _mat_stream(src, var, value, name):
    if _is_opaque(value):
        raise FormatError(
            f"{src}: variable {var!r} is a MATLAB timetable (an object scipy cannot read). In "
            f"MATLAB export it to CSV: writetimetable({var}, '{var}.csv') (import that with "
            "--gyro AngularVelocity.csv), or save a struct: s.Timestamp = posixtime("
            f"{var}.Timestamp); s.X = {var}.X; s.Y = {var}.Y; s.Z = {var}.Z")
    if isinstance(value, dict):
        tkey = next((k for k in value if _norm(k) in _TIMES), None)
        if tkey is None:
            raise FormatError(f"{src}: struct {var!r} has no Timestamp field (fields: "
                              f"{', '.join(value)})")
        t = np.asarray(value[tkey], dtype=float).ravel()
        if "Data" in value:
            vals = np.asarray(value["Data"], dtype=float)
        else:
            miss = [a for a in "XYZ" if a not in value]
            if miss:
                raise FormatError(f"{src}: struct {var!r} lacks field {', '.join(miss)} "
                                  f"(fields: {', '.join(value)})")
            vals = np.column_stack([np.asarray(value[a], dtype=float).ravel() for a in "XYZ"])
    else:
        arr = np.asarray(value, dtype=float)
        if arr.ndim != 2 or arr.shape[1] != 4:
            raise FormatError(f"{src}: variable {var!r} must be a struct or an N x 4 matrix "
                              f"[t x y z]; got shape {arr.shape}")
        t, vals = arr[:, 0], arr[:, 1:]
    if vals.shape != (t.size, 3):
        raise FormatError(f"{src}: {var!r}: {t.size} times but data of shape {vals.shape}")
    offset = 0
    if t.size and np.nanmin(t) > 7e5 and np.nanmax(t) < 8e5:  # datenum (days)
        ns = np.rint((t - _EPOCH_DATENUM) * 86400e9).astype(np.int64)
        t, offset = split_ns(ns)
    return Stream(name, t, vals, np.arange(t.size) + 1), offset


def _load_mat(path, report):
    import scipy.io

    src = str(path)
    try:
        data = scipy.io.loadmat(path, simplify_cells=True)
    except NotImplementedError:
        raise FormatError(f"{src}: a MATLAB v7.3 (HDF5) file; save with -v7 or export CSV "
                          "with writetimetable") from None
    except (ValueError, TypeError, OSError) as exc:
        raise FormatError(f"{src}: not a readable MAT file ({exc})") from None
    workspace = "__function_workspace__" in data
    data = {k: v for k, v in data.items() if not k.startswith("__")}
    opaque = [k for k, v in data.items() if _is_opaque(v)]
    if ("Acceleration" not in data and (workspace or opaque or "None" in data)):
        # MATLAB objects (timetables): scipy returns them as opaque values, often under the
        # name None, with their contents in __function_workspace__
        raise FormatError(
            f"{src}: holds MATLAB objects (MATLAB Mobile's timetables Acceleration, "
            "AngularVelocity, ...) that scipy cannot read. In MATLAB export them to CSV: "
            "writetimetable(Acceleration, 'Acceleration.csv'); writetimetable(AngularVelocity, "
            "'AngularVelocity.csv') and import with halfcar import matlab-mobile "
            "Acceleration.csv --gyro AngularVelocity.csv (or save a struct: s.Timestamp = "
            "posixtime(Acceleration.Timestamp); s.X = Acceleration.X; ...)")
    pool = data
    if "Acceleration" not in data:
        structs = [v for v in data.values() if isinstance(v, dict) and "Acceleration" in v]
        if len(structs) == 1:
            pool = structs[0]
    if "Acceleration" not in pool:
        raise FormatError(f"{src}: needs a variable (or struct field) 'Acceleration' (and "
                          f"'AngularVelocity' for the gyro); found {', '.join(pool) or 'none'}")
    acc, off_a = _mat_stream(src, "Acceleration", pool["Acceleration"], "accelerometer")
    gyr = None
    if "AngularVelocity" in pool:
        gyr, off_g = _mat_stream(src, "AngularVelocity", pool["AngularVelocity"], "gyroscope")
        if off_a != off_g:
            gyr.t = gyr.t + (off_g - off_a) / 1e9
    else:
        report.note("no AngularVelocity in the file: accelerometer only")
    if "Orientation" in pool:
        report.note("Orientation not imported (platform-specific Euler conventions)")
    return acc, gyr, off_a


def load(path, *, gyro=None, mount=DEFAULT_MOUNT, base: str = "accel", method: str = "linear",
         accel_scale: float = 1.0):
    """Read a MATLAB Mobile log exported as CSV (``gyro=`` for a second CSV) or a struct .mat."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"MATLAB Mobile log {path} does not exist")
    report = ImportReport(str(path))
    if path.suffix.lower() == ".mat":
        if gyro is not None:
            raise ValueError("gyro= is for CSV exports; a .mat holds both sensors")
        acc, gyr, offset = _load_mat(path, report)
    else:
        acc, gyr, offset = _load_csv(path, gyro, report)
    t, a, g = merge_streams(acc, gyr, report, base=base, method=method)
    return finish("matlab-mobile", t, a * float(accel_scale), g, report, mount=mount,
                  time_offset_ns=offset)
