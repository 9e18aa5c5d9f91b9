"""phyphox CSV export -> ImuSeries (vehicle frame).

phyphox's "Acceleration with g" experiment exports ``Raw Data.csv`` with
``"Time (s)","Acceleration x (m/s^2)","Acceleration y (m/s^2)",
"Acceleration z (m/s^2)"`` (and ``"Absolute acceleration (m/s^2)"``); the
"Gyroscope" experiment ``"Time (s)","Gyroscope x (rad/s)", ...``. Time is in s
since the experiment started; acceleration in m/s^2 **including gravity** with
+9.81 on z for a phone flat on a table, on Android and on iOS (phyphox's iOS
code multiplies Core Motion's g values by -9.81 to match Android); rotation
rate in rad/s, right-handed device axes. The export may be comma, tab or
semicolon separated (with decimal commas); it may be a zip with
``Raw Data.csv`` and ``meta/time.csv`` (the system time of the start, used as
the absolute time of the bag stamps).

A file can hold both sensors (a custom experiment); each sensor's columns use
the nearest ``Time (s)`` column to their left. "Acceleration without g"
(``Linear Acceleration x``) is refused: gravity cannot be restored without the
phone's attitude.
"""

from __future__ import annotations

import re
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
)

_TIME = re.compile(r"^time\s*\(s\)(\.\d+)?$", re.I)
_ACC = re.compile(r"^acceleration\s*([xyz])\s*\(m/s\^?2\)(\.\d+)?$", re.I)
_LIN = re.compile(r"^linear\s+acceleration\s*([xyz])", re.I)
_GYR = re.compile(r"^gyroscope\s*([xyz])\s*\(rad/s\)(\.\d+)?$", re.I)


def _read(path):
    """``(table, source, start_epoch_s or None)`` for a CSV file or a phyphox zip."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"phyphox export {path} does not exist")
    if zipfile.is_zipfile(path):
        with zipfile.ZipFile(path) as zf:
            names = {PurePosixPath(n).as_posix(): n for n in zf.namelist()}
            data = [n for n in names if PurePosixPath(n).name.lower() == "raw data.csv"]
            if not data:
                csvs = [n for n in names if n.lower().endswith(".csv") and "meta/" not in n]
                if len(csvs) != 1:
                    raise FormatError(f"{path}: no 'Raw Data.csv' in the zip (found "
                                      f"{', '.join(names) or 'nothing'})")
                data = csvs
            df, src = read_table(None, zf.read(names[data[0]]).decode("utf-8-sig"),
                                 name=f"{path}:{data[0]}")
            start = None
            tname = next((n for n in names if n.lower().endswith("meta/time.csv")), None)
            if tname:
                tdf, _ = read_table(None, zf.read(names[tname]).decode("utf-8-sig"),
                                    name=f"{path}:{tname}")
                if {"event", "system time"} <= set(tdf.columns):
                    rows = tdf[tdf["event"].str.upper() == "START"]
                    if len(rows):
                        start = float(numeric_column(rows.reset_index(drop=True),
                                                     "system time")[0])
            return df, src, start
    df, src = read_table(path)
    return df, src, None


def _groups(df, pattern):
    """``{time column: {axis: column}}`` for the columns matching ``pattern``."""
    out = {}
    last_time = None
    for c in df.columns:
        if _TIME.match(c):
            last_time = c
            continue
        m = pattern.match(c)
        if m:
            if last_time is None:
                raise FormatError(f"{df.attrs['source']}: column {c!r} has no 'Time (s)' "
                                  "column before it")
            out.setdefault(last_time, {})[m.group(1).lower()] = c
    return out


def _stream(df, groups, name):
    if len(groups) > 1:
        raise FormatError(f"{df.attrs['source']}: {name} columns under several time "
                          f"columns ({', '.join(groups)}); export one {name} only")
    (tcol, axes), = groups.items()
    missing = [a for a in "xyz" if a not in axes]
    if missing:
        raise FormatError(f"{df.attrs['source']}: {name} axis {', '.join(missing)} missing; "
                          f"the header has {', '.join(map(repr, df.columns))}")
    t = numeric_column(df, tcol)
    vals = np.column_stack([numeric_column(df, axes[a]) for a in "xyz"])
    keep = ~(np.isnan(t) & np.all(np.isnan(vals), axis=1))  # blank tail of a shorter sensor
    if np.isnan(t[keep]).any():
        i = int(np.flatnonzero(keep & np.isnan(t))[0])
        raise FormatError(f"{df.attrs['source']}, row {i + 2}, column {tcol!r}: empty time "
                          "with sensor values")
    return Stream(name, t[keep], vals[keep], np.flatnonzero(keep) + 2)


def load(path, *, gyro=None, mount=DEFAULT_MOUNT, base: str = "accel",
         method: str = "linear", accel_scale: float = 1.0):
    """Read phyphox export(s): ``path`` with acceleration (with g), ``gyro`` with rotation rate.

    ``gyro`` may be omitted when ``path`` holds both sensors.
    """
    df, src, start = _read(path)
    report = ImportReport(src)
    if any(_LIN.match(c) for c in df.columns) and not any(_ACC.match(c) for c in df.columns):
        raise FormatError(f"{src}: this is phyphox's 'Acceleration without g' (linear "
                          "acceleration); record the 'Acceleration with g' experiment instead "
                          "- gravity cannot be restored without the phone's attitude")
    acc_g = _groups(df, _ACC)
    if not acc_g:
        raise FormatError(f"{src}: no 'Acceleration x (m/s^2)' columns; the header has "
                          f"{', '.join(map(repr, df.columns))}")
    acc = _stream(df, acc_g, "accelerometer")
    gyr_g = _groups(df, _GYR)
    if gyro is not None:
        gdf, gsrc, _ = _read(gyro)
        report.source = f"{src} + {gsrc}"
        gyr_g = _groups(gdf, _GYR)
        if not gyr_g:
            raise FormatError(f"{gsrc}: no 'Gyroscope x (rad/s)' columns; the header has "
                              f"{', '.join(map(repr, gdf.columns))}")
        gyr = _stream(gdf, gyr_g, "gyroscope")
    elif gyr_g:
        gyr = _stream(df, gyr_g, "gyroscope")
    else:
        raise FormatError(f"{src}: no gyroscope columns; export phyphox's 'Gyroscope' "
                          "experiment too and pass it as gyro=... (--gyro FILE)")
    t, a, g = merge_streams(acc, gyr, report, base=base, method=method)
    offset = 0 if start is None else int(round(start * 1e9))
    if start is not None:
        report.note(f"absolute start time from meta/time.csv: {start:.3f} s since the epoch")
    return finish("phyphox", t, a * float(accel_scale), g, report, mount=mount,
                  time_offset_ns=offset)
