"""Phone-log importers: what phones write today, to an ImuSeries (and speed, GPS).

One reader per app: :mod:`.phyphox`, :mod:`.sensor_logger`, :mod:`.sensorlog`
(iOS SensorLog), :mod:`.androsensor`, :mod:`.matlab_mobile`; shared parsing
(separators, decimal commas, header units, time bases) in :mod:`.tables`.

Every importer returns an :class:`~halfcar.sim.imu.ImuSeries` in the **REP-103
vehicle frame** (x forward, y left, z up; specific force in m/s^2 with +9.81 on
z at rest; rad/s), with ``meta["import_report"]`` saying what was read, merged,
trimmed and found odd, and, when the recording has them, ``meta["speed"]``
(:class:`halfcar.io.series.SpeedSeries`) and ``meta["fix"]``
(:class:`halfcar.io.series.FixSeries`) on the same time base
(``meta["time_offset_ns"]``). A recording without a gyroscope gives
``gyro is None`` (absent: never NaN, never zero); in a bag it is written with
``angular_velocity_covariance[0] = -1`` (docs/bags.md). Units, axes and signs of
each app: docs/bags.md.

Device frame -> vehicle frame. Phones use x to the right of the screen, y to its
top edge, z out of the screen. ``mount`` gives the phone's attitude in the
vehicle, as a preset name (:data:`MOUNT_PRESETS`) or roll, pitch, yaw in degrees
(extrinsic x-y-z, the same convention as :class:`halfcar.sim.imu.ImuMount.rpy`):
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

from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial.transform import Rotation

from halfcar.io.importers.tables import (  # noqa: F401  (re-exported: the importers' shared parsing)
    FormatError,
    header_list,
    numeric_column,
    read_table,
    rows_of,
    where,
)
from halfcar.vehicle.params import GRAVITY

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
    if gyro is None:  # accelerometer-only recording: nothing to merge
        if accel.t.size == 0:
            raise FormatError(f"{report.source}: no {accel.name} samples")
        _check_stream(accel, report)
        report.note("no gyroscope in the recording: the angular velocity is absent "
                    "(angular_velocity_covariance[0] = -1 in the bag)")
        return accel.t, accel.values, None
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
           time_offset_ns: int = 0, frame_id: str = "base_link", extra_meta=None,
           speed=None, fix=None):
    """Rotate device-frame samples into the vehicle frame and build the ImuSeries.

    ``gyro_dev`` None: no gyroscope (``ImuSeries.gyro is None``). ``speed``,
    ``fix``: :class:`~halfcar.io.series.SpeedSeries` / :class:`~halfcar.io.series.FixSeries`
    on the same time base (``time_offset_ns``), kept in ``meta``.
    """
    from halfcar.io.series import make_imu_series

    t = np.asarray(t, float)
    speed = speed if speed is not None and len(speed.t) else None
    fix = fix if fix is not None and len(fix.t) else None
    mins = ([float(t.min())] if t.size else []) + [float(x.t.min()) for x in (speed, fix)
                                                     if x is not None]
    t_min = min(mins) if mins else 0.0
    if time_offset_ns + t_min * 1e9 < 0:  # relative times before the start tap
        shift = float(np.ceil(-(time_offset_ns + t_min * 1e9) / 1e9))
        t = t + shift
        speed, fix = (None if x is None else replace(x, t=x.t + shift)
                      for x in (speed, fix))
        report.note(f"times start {t_min:+.3f} s from the recording's zero and have no "
                    f"absolute clock; all shifted by +{shift:.0f} s so that ROS stamps are >= 0")

    R = device_rotation(mount)
    acc = R.apply(np.asarray(accel_dev, float)) if len(t) else np.zeros((0, 3))
    gyr = None
    if gyro_dev is not None:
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
    for key, series in (("speed", speed), ("fix", fix)):
        if series is not None:
            meta[key] = series
            report.note(f"{key}: {series.describe()}")
    return make_imu_series(np.asarray(t, float), acc, gyr, None, frame_id, meta)


def importers() -> dict:
    """``{format name: load function}`` for ``halfcar import``."""
    from halfcar.io.importers import androsensor, matlab_mobile, phyphox, sensor_logger, sensorlog

    return {"matlab-mobile": matlab_mobile.load, "sensor-logger": sensor_logger.load,
            "phyphox": phyphox.load, "sensorlog": sensorlog.load,
            "androsensor": androsensor.load}


def location(report: ImportReport, name: str, ns, offset_ns: int, *, speed=None, lat=None,
             lon=None, alt=None, h_acc=None, v_acc=None, dedupe: bool = False):
    """Speed and GPS fixes of a recording: ``(SpeedSeries | None, FixSeries | None)``.

    ``ns``: int64 epoch (or relative) stamps; values in SI (m/s, deg, m). Invalid
    samples are dropped and counted in the report: a negative or empty speed
    (iOS writes -1 when it has none), a fix without latitude/longitude or at
    exactly (0, 0) (apps write zeros before the first fix). ``dedupe``: keep only
    rows where a value changed (apps that repeat the last fix on every sensor row).
    """
    from halfcar.io.series import FixSeries, SpeedSeries

    ns = np.asarray(ns, dtype=np.int64)
    t = (ns - offset_ns) / 1e9
    cols = [np.asarray(c, float) for c in (speed, lat, lon, alt) if c is not None]
    keep = np.ones(ns.size, bool)
    if dedupe and ns.size > 1 and cols:
        vals = np.column_stack(cols)
        same = np.all((vals[1:] == vals[:-1]) | (np.isnan(vals[1:]) & np.isnan(vals[:-1])), 1)
        keep[1:] = ~same
        if same.any():
            report.note(f"{name}: {int(same.sum())} rows repeat the previous fix (the app logs "
                        f"the last fix on every row); {int(keep.sum())} distinct fixes kept")
    spd = fix = None
    if speed is not None:
        v = np.asarray(speed, float)
        ok = keep & np.isfinite(v) & (v >= 0)
        bad = int(np.sum(keep & ~ok))
        if bad:
            report.warn(f"{name}: {bad} samples without a valid speed (empty or negative) "
                        "dropped")
        if ok.any():
            spd = SpeedSeries(t[ok], v[ok], "base_link",
                              {"time_offset_ns": int(offset_ns), "source": name})
    if lat is not None and lon is not None:
        la, lo = np.asarray(lat, float), np.asarray(lon, float)
        ok = keep & np.isfinite(la) & np.isfinite(lo) & ~((la == 0) & (lo == 0))
        bad = int(np.sum(keep & ~ok))
        if bad:
            report.warn(f"{name}: {bad} rows without a position fix (empty or 0, 0) dropped")
        if ok.any():
            cov = None
            if h_acc is not None:
                h = np.asarray(h_acc, float)[ok]
                # no vertical accuracy: its variance approximated by the horizontal one
                v = np.asarray(v_acc, float)[ok] if v_acc is not None else h
                cov = np.zeros((h.size, 9))
                cov[:, 0] = cov[:, 4] = h ** 2
                cov[:, 8] = v ** 2
                cov[~(np.isfinite(h) & (h >= 0) & np.isfinite(v) & (v >= 0))] = np.nan
            meta = {"time_offset_ns": int(offset_ns), "source": name,
                    "covariance_type": 2 if v_acc is not None else 1}
            fix = FixSeries(t[ok], la[ok], lo[ok],
                            None if alt is None else np.asarray(alt, float)[ok], cov, None,
                            "gps", meta)
    return spd, fix
