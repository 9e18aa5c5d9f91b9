"""phyphox (RWTH Aachen; Android and iOS) CSV export -> ImuSeries (vehicle frame).

What the app writes. phyphox 1.1.x exports an experiment as a zip (or, once
unzipped, a folder) with one CSV per sensor and a ``meta/`` folder:

* ``Accelerometer.csv`` ("Acceleration with g"): ``"Time (s)","X (m/s^2)",
  "Y (m/s^2)","Z (m/s^2)"`` (+ ``"Absolute acceleration (m/s^2)"`` in some
  experiments); ``Gyroscope.csv``: ``"Time (s)","X (rad/s)",...``;
  ``Linear Acceleration.csv`` ("Acceleration without g"); ``Location.csv``:
  ``"Time (s)","Latitude (°)","Longitude (°)","Height (m)","Velocity (m/s)",
  "Direction (°)","Horizontal Accuracy (m)","Vertical Accuracy (m)"`` (the iOS app labels
  the last one (°); it is in metres).
* ``meta/time.csv``: ``"event","experiment time","system time","system time
  text"`` with a ``START`` row per start (and ``PAUSE`` rows); ``meta/device.csv``:
  ``"property","value"`` (device model, OS, phyphox version, sensor names).
* Older exports (and single-experiment CSVs) have ``Raw Data.csv`` with
  ``"Time (s)","Acceleration x (m/s^2)",...`` or ``"Gyroscope x (rad/s)",...``;
  a custom experiment may hold several sensors, each with its own ``Time (s)``
  column to its left.
* The separator is the user's choice: comma, tab or semicolon, with decimal
  point or decimal comma.

Units and signs: time in s since the experiment started (paused spans are not
counted: ``meta/time.csv`` maps it to the system clock, piece by piece);
acceleration in m/s^2 **including gravity**, +9.81 on z for a phone flat on a
table on Android and iOS (phyphox's iOS code multiplies Core Motion's g values
by -9.81 to match Android); rotation rate rad/s, right-handed device axes.

"Acceleration without g" is refused by default: the model needs the specific
force, and gravity cannot be restored exactly without the phone's attitude.
``linear="add-gravity"`` imports it anyway, adding +g on the vehicle's z after
the mount rotation (exact only for a level phone in a level car; warned).
A recording without gyroscope imports with the gyro absent.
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
    rows_of,
)
from halfcar.io.importers.tables import Bundle, parse_header, split_ns, unit_factor
from halfcar.vehicle.params import GRAVITY

_ACC_FILES = ("Accelerometer.csv", "Acceleration.csv", "Acceleration with g.csv")
_LIN_FILES = ("Linear Acceleration.csv", "Linear Accelerometer.csv", "linearAccelerometer.csv",
              "Acceleration without g.csv")
_GYR_FILES = ("Gyroscope.csv",)
_LOC_FILES = ("Location.csv",)
_RAW_FILES = ("Raw Data.csv",)
LINEAR = ("refuse", "add-gravity")


def _is_time(h) -> bool:
    return h.key in ("time", "t") and (h.unit or "s").lower() == "s"


def _axis(h):
    """``(kind, axis)`` of an axis column, kind from its label/unit, or None."""
    m = re.fullmatch(r"(?:(.*?)\s+)?([xyz])", h.label.strip(), re.I)
    if not m or h.unit is None:
        return None
    word = (m.group(1) or "").lower()
    unit = h.unit.replace("²", "^2").replace(" ", "").lower()
    if "linear" in word:
        kind = "linear"
    elif unit in ("m/s^2", "m/s2"):
        kind = "accel"
    elif unit in ("rad/s", "°/s", "deg/s"):
        kind = "gyro"
    else:
        return None
    if word and not re.search(r"accel|gyro|rotation|linear", word):
        return None
    return kind, m.group(2).lower()


def _groups(df):
    """``{kind: {time column: {axis: column}}}``: each sensor uses the nearest time to its left."""
    out: dict = {}
    last_time = None
    for c in df.columns:
        h = parse_header(c)
        if _is_time(h):
            last_time = c
            continue
        k = _axis(h)
        if k is None:
            continue
        if last_time is None:
            raise FormatError(f"{df.attrs['source']}: column {c!r} has no 'Time (s)' column "
                              "before it")
        out.setdefault(k[0], {}).setdefault(last_time, {})[k[1]] = c
    return out


def _stream(df, groups, name, kind):
    if len(groups) > 1:
        raise FormatError(f"{df.attrs['source']}: {name} columns under several time columns "
                          f"({', '.join(groups)}); export one {name} only")
    (tcol, axes), = groups.items()
    missing = [a for a in "xyz" if a not in axes]
    if missing:
        raise FormatError(f"{df.attrs['source']}: {name} axis {', '.join(missing)} missing; the "
                          f"header has {header_list(df)}")
    src = df.attrs["source"]
    scale = [unit_factor(parse_header(axes[a]).unit,
                         "angular_velocity" if kind == "gyro" else "acceleration",
                         source=src, column=axes[a]) for a in "xyz"]
    t = numeric_column(df, tcol)
    vals = np.column_stack([numeric_column(df, axes[a]) * f for a, f in zip("xyz", scale,
                                                                            strict=True)])
    keep = ~(np.isnan(t) & np.all(np.isnan(vals), axis=1))  # blank tail of a shorter sensor
    if np.isnan(t[keep]).any():
        i = int(np.flatnonzero(keep & np.isnan(t))[0])
        raise FormatError(f"{src}, row {df.index[i]}, column {tcol!r}: empty time with sensor "
                          "values")
    return Stream(name, t[keep], vals[keep], rows_of(df)[keep])


def _start_times(bundle, report):
    """``[(experiment time, system time)]`` of the START events in ``meta/time.csv``."""
    member = bundle.find("meta/time.csv")
    if member is None:
        return []
    df, src = bundle.table(member)
    cols = {c.lower(): c for c in df.columns}
    if "event" not in cols or "system time" not in cols or "experiment time" not in cols:
        report.warn(f"{src}: no 'event', 'experiment time', 'system time' columns; the "
                    "recording keeps relative times")
        return []
    ev = df[cols["event"]].astype(str).str.strip().str.upper()
    exp_t = numeric_column(df, cols["experiment time"])
    sys_t = numeric_column(df, cols["system time"])
    starts = [(float(exp_t[i]), float(sys_t[i])) for i in np.flatnonzero(ev == "START")
              if np.isfinite(exp_t[i]) and np.isfinite(sys_t[i])]
    if len(starts) > 1:
        report.note(f"{src}: {len(starts)} START events (the recording was paused); each "
                    "span mapped to the system clock on its own")
    return starts


def _device(bundle, report):
    member = bundle.find("meta/device.csv")
    if member is None:
        return {}
    df, _ = bundle.table(member)
    if len(df.columns) < 2:
        return {}
    props = dict(zip(df.iloc[:, 0].fillna("").astype(str).str.strip(),
                     df.iloc[:, 1].fillna("").astype(str).str.strip(), strict=True))
    bits = [props.get(k) for k in ("deviceBrand", "deviceModel", "deviceBaseOS",
                                   "deviceRelease") if props.get(k)]
    version = props.get("version") or props.get("phyphoxVersion")
    if bits or version:
        report.note("device: " + " ".join(bits) + (f", phyphox {version}" if version else ""))
    return props


def _to_epoch_ns(t, starts):
    """Experiment times -> system-clock epoch ns (piecewise, per START event)."""
    exp0 = np.array([s[0] for s in starts])
    j = np.clip(np.searchsorted(exp0, t, side="right") - 1, 0, len(starts) - 1)
    sys0 = np.array([s[1] for s in starts])
    return np.rint((sys0[j] + (t - exp0[j])) * 1e9).astype(np.int64)


def _tables(bundle, files):
    """The first member named in ``files``; for a single CSV, the file itself."""
    m = bundle.find(*files)
    return None if m is None else bundle.table(m)


def load(path, *, gyro=None, mount=DEFAULT_MOUNT, base: str = "accel",
         method: str = "linear", accel_scale: float = 1.0, linear: str = "refuse"):
    """Read a phyphox export (zip, folder or CSV) into an ImuSeries.

    ``gyro``: a separate export (file, zip or folder) holding the gyroscope, for
    two experiments recorded side by side. Without any gyroscope the series has
    ``gyro is None``. ``linear``: ``"refuse"`` (default) or ``"add-gravity"`` for
    "Acceleration without g" (see the module docstring). Speed and GPS fixes from
    ``Location.csv`` go to ``meta["speed"]``/``meta["fix"]``.
    """
    if linear not in LINEAR:
        raise ValueError(f"linear must be one of {', '.join(LINEAR)}; got {linear!r}")
    with Bundle(path, "phyphox export") as b:
        report = ImportReport(str(b.path))
        if b.path.suffix.lower() in (".xls", ".xlsx"):
            raise FormatError(f"{b.path}: an Excel export; export the experiment from phyphox "
                              "as CSV (comma, tab or semicolon)")
        tables, linear_file = [], []
        if b.is_single_file:
            tables.append(b.table(b.names()[0]))
            linear_file.append(any(b.path.name.lower() == f.lower() for f in _LIN_FILES))
        else:
            for files in (_ACC_FILES, _GYR_FILES, _RAW_FILES, _LIN_FILES):
                got = _tables(b, files)
                if got is not None:
                    tables.append(got)
                    linear_file.append(files is _LIN_FILES)
            if not tables:
                raise FormatError(f"{b.path}: no Accelerometer.csv, Gyroscope.csv or Raw "
                                  f"Data.csv in the export (found: {', '.join(b.names())})")
        found: dict = {}
        for (df, _), lin_file in zip(tables, linear_file, strict=True):
            for kind, groups in _groups(df).items():
                # "X (m/s^2)" in Linear Acceleration.csv is acceleration without g
                found.setdefault("linear" if lin_file and kind == "accel" else kind,
                                 (df, groups))
        if gyro is not None:
            with Bundle(gyro, "phyphox gyroscope export") as gb:
                gt = ([gb.table(gb.names()[0])] if gb.is_single_file
                      else [x for x in (_tables(gb, _GYR_FILES), _tables(gb, _RAW_FILES)) if x])
                gg = [(df, g["gyro"]) for df, g in ((d, _groups(d)) for d, _ in gt) if "gyro" in g]
                if not gg:
                    raise FormatError(f"{gb.path}: no gyroscope columns ('X (rad/s)' or "
                                      f"'Gyroscope x (rad/s)'); the header has "
                                      f"{header_list(gt[0][0]) if gt else 'nothing'}")
                found["gyro"] = gg[0]
                report.source = f"{report.source} + {gb.path}"
        starts = _start_times(b, report) if not b.is_single_file else []
        props = _device(b, report) if not b.is_single_file else {}
        loc = _tables(b, _LOC_FILES) if not b.is_single_file else None
    if "accel" in found:
        df, groups = found["accel"]
        acc = _stream(df, groups, "accelerometer", "accel")
        add_g = False
    elif "linear" in found:
        df, groups = found["linear"]
        if linear == "refuse":
            raise FormatError(f"{df.attrs['source']}: this is phyphox's 'Acceleration without g' "
                              "(linear acceleration); record the 'Acceleration with g' experiment "
                              "instead - the model needs gravity, which cannot be restored "
                              "without the phone's attitude (or pass linear='add-gravity' / "
                              "--linear add-gravity for a level phone)")
        acc = _stream(df, groups, "accelerometer", "linear")
        add_g = True
        report.warn("linear acceleration ('without g'): +g added on the vehicle z axis; exact "
                    "only for a phone level in a level car")
    else:
        srcs = ", ".join(src for _, src in tables)
        cols = "; ".join(header_list(df) for df, _ in tables)
        raise FormatError(f"{srcs}: no acceleration columns ('X (m/s^2)' or 'Acceleration x "
                          f"(m/s^2)'); the header has {cols}")
    gyr = _stream(*found["gyro"], "gyroscope", "gyro") if "gyro" in found else None
    t, a, g = merge_streams(acc, gyr, report, base=base, method=method)
    offset = 0
    speed = fix = None
    if starts:
        ns = _to_epoch_ns(t, starts)
        t, offset = split_ns(ns)
        report.note(f"absolute time from meta/time.csv: start {starts[0][1]:.3f} s since the "
                    "epoch (system clock)")
    if loc is not None:
        ldf, lsrc = loc
        speed, fix = _location(ldf, lsrc, starts, offset, report)
    if add_g:
        from halfcar.io.importers import device_rotation

        a = a + device_rotation(mount).inv().apply([0.0, 0.0, GRAVITY])
    return finish("phyphox", t, a * float(accel_scale), g, report, mount=mount,
                  time_offset_ns=offset, speed=speed, fix=fix,
                  extra_meta={"device": props} if props else None)


def _location(df, src, starts, offset, report):
    cols = {parse_header(c).key: c for c in df.columns}
    tcol = next((c for c in df.columns if _is_time(parse_header(c))), None)
    if tcol is None:
        report.warn(f"{src}: no 'Time (s)' column; location not imported")
        return None, None
    t = numeric_column(df, tcol, allow_empty=False)
    ns = _to_epoch_ns(t, starts) if starts else np.rint(t * 1e9).astype(np.int64)

    def col(key, quantity=None, strict=True):
        c = cols.get(key)
        if c is None:
            return None
        v = numeric_column(df, c)
        if quantity:
            try:
                v = v * unit_factor(parse_header(c).unit, quantity, source=src, column=c)
            except FormatError as exc:
                if strict:
                    raise
                report.warn(f"{exc}; not imported")
                return None
        return v

    return location(report, src, ns, offset, speed=col("velocity", "speed"),
                    lat=col("latitude"), lon=col("longitude"), alt=col("height", "length"),
                    h_acc=col("horizontalaccuracy", "length", strict=False),
                    v_acc=_vertical_accuracy(df, src, cols, report))


def _vertical_accuracy(df, src, cols, report):
    """phyphox's iOS app labels the vertical accuracy (°); Core Location gives it in metres."""
    c = cols.get("verticalaccuracy")
    if c is None:
        return None
    unit = parse_header(c).unit
    if unit == "°":
        report.note(f"{src}: column {c!r} taken as metres (Core Location's verticalAccuracy; "
                    "the app mislabels the unit)")
        return numeric_column(df, c)
    try:
        return numeric_column(df, c) * unit_factor(unit, "length", source=src, column=c)
    except FormatError as exc:
        report.warn(f"{exc}; not imported")
        return None
