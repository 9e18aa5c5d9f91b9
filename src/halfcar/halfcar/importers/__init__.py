"""Phone-log importers: MATLAB Mobile, Sensor Logger and phyphox to an ImuSeries.

Every importer returns an :class:`~halfcar.imu.ImuSeries` in the **REP-103
vehicle frame** (x forward, y left, z up; specific force in m/s^2 with +9.81 on
z at rest; rad/s), with ``meta["import_report"]`` saying what was read, merged,
trimmed and found odd. Units, axes and signs of each app: docs/bags.md.

Device frame -> vehicle frame. Phones use x to the right of the screen, y to its
top edge, z out of the screen. ``mount`` gives the phone's attitude in the
vehicle, as a preset name (:data:`MOUNT_PRESETS`) or roll, pitch, yaw in degrees
(extrinsic x-y-z, the same convention as :class:`halfcar.imu.ImuMount.rpy`):
``v_vehicle = R @ v_device`` with ``R = Rotation.from_euler("xyz", rpy)``.
The default ``flat-top-forward`` is a phone lying screen-up with its top edge
pointing forward: x_vehicle = y_device, y_vehicle = -x_device, z = z.

Merging. The accelerometer and gyroscope are logged on their own clocks. The
accelerometer's samples are the time base (``base="gyro"`` swaps); the other
stream is interpolated at those times (``method="linear"``, or ``"nearest"``
sample). Base samples outside the other stream's time span are trimmed and
counted; duplicated and backward timestamps are counted and reported, never
silently fixed (the base stream keeps its raw order; the interpolated stream is
sorted, duplicates averaged, for the interpolation only).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ..imu import ImuSeries
from ..params import GRAVITY

#: Named phone attitudes: roll, pitch, yaw (deg) of the device frame in the vehicle frame.
MOUNT_PRESETS = {
    "flat-top-forward": (0.0, 0.0, -90.0),   # screen up, top edge to the front
    "flat-top-backward": (0.0, 0.0, 90.0),   # screen up, top edge to the rear
    "flat-top-left": (0.0, 0.0, 0.0),        # screen up, top edge to the left: device = vehicle
    "flat-top-right": (0.0, 0.0, 180.0),     # screen up, top edge to the right
    "upright-facing-rear": (90.0, 0.0, -90.0),  # portrait in a dash holder, screen to the driver
    "vehicle": (0.0, 0.0, 0.0),              # already in the vehicle frame
}
DEFAULT_MOUNT = "flat-top-forward"


class FormatError(ValueError):
    """A phone log that does not parse; the message names the file, row and column."""


def where(file, row=None, column=None) -> str:
    """``file, row 7, column 'x'`` (rows are lines of the file; the header is row 1)."""
    s = str(file)
    if row is not None:
        s += f", row {row}"
    if column is not None:
        s += f", column {column!r}"
    return s


def device_rotation(mount=DEFAULT_MOUNT) -> Rotation:
    """``R_vehicle_device`` for a preset name, an ``(r, p, y)`` in degrees or ``"r,p,y"``."""
    if isinstance(mount, Rotation):
        return mount
    if isinstance(mount, str):
        if mount in MOUNT_PRESETS:
            rpy = MOUNT_PRESETS[mount]
        else:
            try:
                rpy = tuple(float(v) for v in mount.split(","))
            except ValueError:
                rpy = ()
            if len(rpy) != 3:
                raise ValueError(f"mount must be one of {', '.join(MOUNT_PRESETS)} or "
                                 f"'roll,pitch,yaw' in degrees; got {mount!r}")
    else:
        rpy = tuple(float(v) for v in mount)
        if len(rpy) != 3:
            raise ValueError(f"mount rpy must be 3 angles in degrees; got {mount!r}")
    if not all(np.isfinite(rpy)):
        raise ValueError(f"mount rpy must be finite; got {rpy!r}")
    return Rotation.from_euler("xyz", np.radians(rpy))


@dataclass
class Stream:
    """One sensor's samples as logged: times (s), values (N, 3), source rows for messages."""

    name: str
    t: np.ndarray
    values: np.ndarray
    rows: np.ndarray | None = None

    def __post_init__(self):
        self.t = np.asarray(self.t, dtype=float)
        self.values = np.asarray(self.values, dtype=float).reshape(-1, 3)
        if self.rows is None:
            self.rows = np.arange(self.t.size) + 2


@dataclass
class ImportReport:
    """What an importer did, for the user (printed by ``halfcar import``)."""

    source: str
    lines: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    counts: dict = field(default_factory=dict)

    def note(self, msg):
        self.lines.append(msg)

    def warn(self, msg):
        self.warnings.append(msg)

    def __str__(self):
        out = [f"import of {self.source}:"] + [f"  {m}" for m in self.lines]
        out += [f"  WARNING: {m}" for m in self.warnings]
        return "\n".join(out)


def _median_rate(t):
    d = np.diff(np.sort(t))
    d = d[d > 0]
    return float(1.0 / np.median(d)) if d.size else float("nan")


def _check_stream(s: Stream, report: ImportReport):
    n = s.t.size
    bad_t = ~np.isfinite(s.t)
    if bad_t.any():
        i = int(np.flatnonzero(bad_t)[0])
        raise FormatError(f"{report.source}: {s.name} time at row {s.rows[i]} is not a "
                          "finite number")
    nan_rows = ~np.all(np.isfinite(s.values), axis=1)
    dt = np.diff(s.t)
    dup = int(np.sum(dt == 0))
    back = int(np.sum(dt < 0))
    report.counts[s.name] = {"samples": n, "empty_or_nan_rows": int(nan_rows.sum()),
                             "duplicate_times": dup, "backward_steps": back}
    msg = f"{s.name}: {n} samples, {_median_rate(s.t):.2f} Hz median"
    if n:
        msg += f", {s.t.min():.3f} .. {s.t.max():.3f} s"
    report.note(msg)
    if nan_rows.any():
        rows = ", ".join(str(r) for r in s.rows[nan_rows][:5])
        report.warn(f"{s.name}: {int(nan_rows.sum())} rows with empty or NaN values "
                    f"(rows {rows}{', ...' if nan_rows.sum() > 5 else ''}); kept as NaN")
    if dup:
        i = int(np.flatnonzero(dt == 0)[0])
        report.warn(f"{s.name}: {dup} duplicated timestamps (first at rows {s.rows[i]} and "
                    f"{s.rows[i + 1]}, t = {s.t[i]:.6f} s)")
    if back:
        i = int(np.flatnonzero(dt < 0)[0])
        report.warn(f"{s.name}: {back} backward timestamp steps (first at row "
                    f"{s.rows[i + 1]}: {s.t[i]:.6f} -> {s.t[i + 1]:.6f} s)")


def _clean_for_interp(s: Stream):
    """Sorted, NaN-free, duplicate times averaged (only for interpolating this stream)."""
    ok = np.all(np.isfinite(s.values), axis=1)
    t, v = s.t[ok], s.values[ok]
    order = np.argsort(t, kind="stable")
    t, v = t[order], v[order]
    ut, inv = np.unique(t, return_inverse=True)
    if ut.size != t.size:
        acc = np.zeros((ut.size, 3))
        np.add.at(acc, inv, v)
        v = acc / np.bincount(inv)[:, None]
    return ut, v


def merge_streams(accel: Stream, gyro: Stream, report: ImportReport, *, base: str = "accel",
                  method: str = "linear"):
    """One time base for both streams; returns ``(t, accel, gyro)`` (see module docstring)."""
    if base not in ("accel", "gyro"):
        raise ValueError(f"base must be 'accel' or 'gyro'; got {base!r}")
    if method not in ("linear", "nearest"):
        raise ValueError(f"method must be 'linear' or 'nearest'; got {method!r}")
    for s in (accel, gyro):
        if s.t.size == 0:
            raise FormatError(f"{report.source}: no {s.name} samples")
        _check_stream(s, report)
    b, o = (accel, gyro) if base == "accel" else (gyro, accel)
    same = b.t.shape == o.t.shape and np.array_equal(b.t, o.t)
    if same:
        report.note(f"{accel.name} and {gyro.name} share their timestamps: no resampling")
        return b.t, accel.values, gyro.values
    ot, ov = _clean_for_interp(o)
    if ot.size == 0:
        raise FormatError(f"{report.source}: {o.name} has no finite samples")
    inside = (b.t >= ot[0]) & (b.t <= ot[-1])
    before, after = int(np.sum(b.t < ot[0])), int(np.sum(b.t > ot[-1]))
    if before or after:
        report.warn(f"trimmed {before} {b.name} samples before and {after} after the "
                    f"{o.name} time span ({ot[0]:.3f} .. {ot[-1]:.3f} s): nothing to "
                    "interpolate there")
    report.counts["trimmed"] = {"before": before, "after": after}
    bt = b.t[inside]
    if bt.size == 0:
        raise FormatError(f"{report.source}: the {accel.name} and {gyro.name} logs do not "
                          "overlap in time")
    if method == "linear":
        ov_b = np.column_stack([np.interp(bt, ot, ov[:, k]) for k in range(3)])
    else:
        j = np.clip(np.searchsorted(ot, bt), 1, max(ot.size - 1, 1))
        if ot.size == 1:
            j = np.zeros(bt.size, int)
        else:
            j = np.where(np.abs(bt - ot[j - 1]) <= np.abs(ot[j] - bt), j - 1, j)
        ov_b = ov[j]
        report.note(f"nearest {o.name} sample at most {np.max(np.abs(ot[j] - bt)) * 1e3:.1f} ms "
                    "away")
    report.note(f"{o.name} ({_median_rate(ot):.2f} Hz) resampled onto the {b.name} times "
                f"({_median_rate(bt):.2f} Hz) by {method} interpolation")
    if _median_rate(ot) > 1.5 * _median_rate(bt):
        report.warn(f"{o.name} is logged faster than {b.name}; interpolating decimates it "
                    f"without filtering (use base='{'gyro' if base == 'accel' else 'accel'}' "
                    "to keep it)")
    bv = b.values[inside]
    return (bt, bv, ov_b) if base == "accel" else (bt, ov_b, bv)


def finish(source, t, accel_dev, gyro_dev, report: ImportReport, *, mount=DEFAULT_MOUNT,
           time_offset_ns: int = 0, frame_id: str = "base_link", extra_meta=None) -> ImuSeries:
    """Rotate device-frame samples into the vehicle frame and build the ImuSeries."""
    R = device_rotation(mount)
    acc = R.apply(np.asarray(accel_dev, float)) if len(t) else np.zeros((0, 3))
    gyr = R.apply(np.asarray(gyro_dev, float)) if len(t) else np.zeros((0, 3))
    rpy = np.degrees(R.as_euler("xyz"))
    report.note(f"device -> vehicle rotation: {mount if isinstance(mount, str) else 'rpy'} "
                f"(roll {rpy[0]:.1f}, pitch {rpy[1]:.1f}, yaw {rpy[2]:.1f} deg)")
    ok = np.all(np.isfinite(acc), axis=1)
    if ok.any():
        mag = float(np.median(np.linalg.norm(acc[ok], axis=1)))
        z = float(np.median(acc[ok, 2]))
        report.note(f"median |accel| {mag:.3f} m/s^2, median vehicle z {z:+.3f} m/s^2")
        if not 0.75 * GRAVITY < mag < 1.25 * GRAVITY:
            report.warn(f"median |accel| is {mag:.3f} m/s^2, not about g = {GRAVITY} m/s^2: "
                        "wrong units (g instead of m/s^2?) or acceleration without gravity")
        elif z < 0.5 * mag:
            report.warn(f"gravity is not on +z of the vehicle (median z {z:+.2f} m/s^2): check "
                        "the mount preset/rpy and the platform's sign convention")
    meta = {"source": source, "import_report": report, "time_offset_ns": int(time_offset_ns),
            "device_rotation_rpy_deg": tuple(float(v) for v in rpy)}
    meta.update(extra_meta or {})
    return ImuSeries(np.asarray(t, float), acc, gyr, None, frame_id, meta)


# -- CSV helpers ------------------------------------------------------------------------------
def read_table(path, text: str | None = None, *, name: str | None = None):
    """Read a delimited text table as strings (delimiter and decimal comma sniffed).

    Returns ``(DataFrame of str, source name)``. Malformed rows raise a
    :class:`FormatError` naming the file and row.
    """
    import csv
    import io

    import pandas as pd

    src = name or str(path)
    if text is None:
        try:
            text = Path(path).read_text(encoding="utf-8-sig")
        except UnicodeDecodeError as exc:
            raise FormatError(f"{src}: not a UTF-8 text file ({exc})") from None
    text = text.lstrip("\ufeff")
    head = text[:4096]
    if not head.strip():
        raise FormatError(f"{src}: the file is empty")
    try:
        dialect = csv.Sniffer().sniff(head.splitlines()[0], delimiters=",;\t")
        sep = dialect.delimiter
    except csv.Error:
        sep = ","
    try:
        df = pd.read_csv(io.StringIO(text), sep=sep, dtype=str, keep_default_na=False,
                         skipinitialspace=True, engine="python")
    except pd.errors.ParserError as exc:
        m = re.search(r"line (\d+)", str(exc))
        row = int(m.group(1)) if m else None
        raise FormatError(f"{where(src, row)}: malformed row ({exc})") from None
    except pd.errors.EmptyDataError:
        raise FormatError(f"{src}: no header row") from None
    df.columns = [str(c).strip().strip('"') for c in df.columns]
    df.attrs["decimal_comma"] = sep in (";", "\t") and _has_decimal_comma(df)
    df.attrs["source"] = src
    return df, src


def _has_decimal_comma(df) -> bool:
    sample = df.head(20).to_numpy().ravel()
    return any(re.fullmatch(r"[-+]?\d+,\d+(?:[eE][-+]?\d+)?", str(v).strip()) for v in sample)


def numeric_column(df, column: str, *, allow_empty: bool = True) -> np.ndarray:
    """A column as floats; the first non-numeric cell raises a FormatError with its row."""
    import pandas as pd

    raw = df[column].astype(str).str.strip()
    if df.attrs.get("decimal_comma"):
        raw = raw.str.replace(",", ".", regex=False)
    vals = pd.to_numeric(raw.where(raw != "", "nan"), errors="coerce").to_numpy(dtype=float)
    bad = np.isnan(vals) & ~raw.str.lower().isin(["", "nan"]).to_numpy()
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise FormatError(f"{where(df.attrs.get('source', '?'), i + 2, column)}: "
                          f"{raw.iloc[i]!r} is not a number")
    if not allow_empty and np.isnan(vals).any():
        i = int(np.flatnonzero(np.isnan(vals))[0])
        raise FormatError(f"{where(df.attrs.get('source', '?'), i + 2, column)}: empty value")
    return vals


def require_columns(df, columns, what: str):
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise FormatError(f"{df.attrs.get('source', '?')}: {what} needs column "
                          f"{', '.join(repr(c) for c in missing)}; the header has "
                          f"{', '.join(repr(c) for c in df.columns)}")


def importers() -> dict:
    """``{format name: load function}`` for ``halfcar import``."""
    from . import matlab_mobile, phyphox, sensor_logger

    return {"matlab-mobile": matlab_mobile.load, "sensor-logger": sensor_logger.load,
            "phyphox": phyphox.load}
