"""A measured drive: time base, channels, speed, noise, and what was repaired in its input.

The data side of a fit (see :mod:`halfcar.calibration.fit`): a :class:`Drive` holds sorted, unique,
finite samples of the channels a recording really has; absent sensors are left out, not
zero-filled; every repair (NaN dropped, stamps sorted, duplicates dropped) is counted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from halfcar.io.scenario import IMU_CHANNELS, Scenario
from halfcar.sim.imu import ImuSeries


class FitError(ValueError):
    """The fit cannot be done or did not converge; the message says why."""


class AlignmentError(FitError):
    """The model does not align with the drive (it seems never to cross the bump).

    ``statistic`` and ``correlation`` are the detection values at the best alignment.
    """

    def __init__(self, message, *, statistic=float("nan"), correlation=float("nan")):
        super().__init__(message)
        self.statistic = statistic
        self.correlation = correlation


# -- measured drives ----------------------------------------------------------------------

@dataclass
class Drive:
    """One measured drive on a clean time base.

    t : (N,) sorted unique sample times (s, on the data's own clock).
    channels : name -> (N,) measured series; raw IMU (``accel_x``, ``accel_z``,
        ``gyro_y``) or estimator output (``pitch`` rad paper sign + nose-up,
        ``vertical_acceleration`` m/s^2 gravity excluded).
    speed : m/s as the user states it (e.g. GPS).
    noise : optional channel -> white-noise std; estimated from the data otherwise.
    """

    t: np.ndarray
    channels: dict
    speed: float
    name: str = "drive"
    noise: dict | None = None
    #: channels the recording lacks (name -> why), left out of ``channels``
    absent: dict = field(default_factory=dict)
    #: what was done to the samples given: ``out_of_order`` stamps sorted, ``duplicates`` and
    #: ``non_finite`` samples dropped (counts carried through copies of the drive)
    input_report: dict = field(default_factory=dict)
    #: the measured speed (:class:`halfcar.calibration.speed_profile.SpeedProfile`, e.g. the bag's
    #: ``/speed``), or None: constant ``speed``. With one the model's tyre follows its
    #: integral and its acceleration pitches the body (:func:`drive_effects`)
    speed_profile: object = None
    #: channel -> :class:`halfcar.calibration.noise_model.ARNoise`: the coloured background noise (a
    #: rough
    #: road) the fit whitens this channel's residual by, instead of the white ``noise`` std
    noise_model: dict | None = None

    def __post_init__(self):
        self.t = np.asarray(self.t, dtype=float)
        if self.t.ndim != 1 or self.t.size < 10:
            raise FitError(f"drive {self.name!r}: needs at least 10 samples; got {self.t.size}")
        rep = {"out_of_order": 0, "duplicates": 0, "non_finite": 0}
        rep.update(self.input_report or {})
        rep["out_of_order"] += int(np.sum(np.diff(self.t) < 0))
        order = np.argsort(self.t, kind="stable")
        keep = np.concatenate([[True], np.diff(self.t[order]) > 0])
        rep["duplicates"] += int(np.sum(~keep))
        idx = order[keep]
        self.t = self.t[idx]
        chans = {}
        for k, v in self.channels.items():
            v = np.asarray(v, dtype=float)
            if v.shape[0] != keep.size:
                raise FitError(f"drive {self.name!r}: channel {k} has {v.shape[0]} samples, "
                               f"times have {keep.size}")
            chans[k] = v[idx]
        self.channels = chans
        if not chans:
            raise FitError(f"drive {self.name!r}: no measured channel")
        good = np.all([np.isfinite(v) for v in chans.values()], axis=0) & np.isfinite(self.t)
        rep["non_finite"] += int(np.sum(~good))
        self.input_report = rep
        if not np.all(good):
            self.t = self.t[good]
            self.channels = {k: v[good] for k, v in chans.items()}
            if self.t.size < 10:
                bad = {k: int(np.sum(~np.isfinite(v))) for k, v in chans.items()}
                raise FitError(f"drive {self.name!r}: only {self.t.size} samples have every "
                               f"channel finite (non-finite samples per channel: {bad}); "
                               "leave out a channel the recording does not have "
                               "(fit.channels)")
        if not (math.isfinite(self.speed) and self.speed > 0):
            raise FitError(f"drive {self.name!r}: speed must be > 0 m/s; got {self.speed!r}")

    @property
    def kind(self) -> str:
        """``"imu"`` for raw IMU channels, ``"estimate"`` for estimator outputs."""
        return "imu" if set(self.channels) <= set(IMU_CHANNELS) else "estimate"

    def gaps(self, factor: float = 5.0) -> list[tuple[float, float]]:
        """``(start, length)`` of every pause longer than ``factor`` median sample periods."""
        dt = np.diff(self.t)
        big = np.flatnonzero(dt > factor * np.median(dt))
        return [(float(self.t[i]), float(dt[i])) for i in big]

    def input_notes(self) -> list[str]:
        """Plain statements of every silent repair of the input (empty when there was none)."""
        r, out = self.input_report, []
        if r.get("non_finite"):
            out.append(f"{r['non_finite']} samples with NaN or inf were dropped")
        if r.get("out_of_order"):
            out.append(f"{r['out_of_order']} stamps went backwards; the samples were sorted by "
                       "time")
        if r.get("duplicates"):
            out.append(f"{r['duplicates']} samples repeated a stamp and were dropped")
        g = self.gaps()
        if g:
            longest = max(g, key=lambda x: x[1])
            out.append(f"{len(g)} gap(s) in the stamps, the longest {longest[1]:.3g} s at "
                       f"{longest[0]:.2f} s: the model runs through it, the data has none there")
        return [f"drive {self.name!r}: {x}" for x in out]

    def noise_std(self) -> dict:
        """Per-channel noise std: given, else robust (MAD) std of first differences / sqrt 2."""
        out = {}
        for k, v in self.channels.items():
            if self.noise and k in self.noise:
                out[k] = float(self.noise[k])
                continue
            d = np.diff(v)
            s = 1.4826 * np.median(np.abs(d - np.median(d))) / math.sqrt(2)
            floor = 1e-3 * (np.std(v) + 1e-12)
            out[k] = float(max(s, floor, 1e-9))
        return out

    def with_noise(self, noise: dict | None) -> Drive:
        """A copy with the per-channel noise std ``noise`` (this drive is not altered)."""
        return Drive(self.t, dict(self.channels), self.speed, self.name,
                     None if noise is None else dict(noise), dict(self.absent),
                     dict(self.input_report), self.speed_profile, self.noise_model)

    def window(self, start=None, end=None) -> Drive:
        """The drive cut to ``start <= t <= end`` (s; None: open); FitError under 10 samples."""
        m = np.ones(self.t.shape, bool)
        if start is not None:
            m &= self.t >= start
        if end is not None:
            m &= self.t <= end
        if m.sum() < 10:
            raise FitError(f"drive {self.name!r}: the window [{start}, {end}] s keeps "
                           f"{int(m.sum())} samples (the record spans {self.t[0]:.2f} .. "
                           f"{self.t[-1]:.2f} s); at least 10 are needed")
        return Drive(self.t[m], {k: v[m] for k, v in self.channels.items()}, self.speed,
                     self.name, self.noise, dict(self.absent), dict(self.input_report),
                     self.speed_profile, self.noise_model)

    def with_channels(self, channels) -> Drive:
        """A copy holding only ``channels`` (each must be measured)."""
        missing = [c for c in channels if c not in self.channels]
        if missing:
            why = "; ".join(f"{c} {self.absent[c]}" for c in missing if c in self.absent)
            raise FitError(f"drive {self.name!r} has no channel {missing} (it has "
                           f"{list(self.channels)}" + (f"; {why}" if why else "") + ")")
        return Drive(self.t, {c: self.channels[c] for c in channels}, self.speed, self.name,
                     self.noise, dict(self.absent), dict(self.input_report),
                     self.speed_profile, self._models_of(channels))

    def with_speed_profile(self, profile) -> Drive:
        """A copy whose model follows the measured speed ``profile`` (None: constant speed)."""
        return Drive(self.t, dict(self.channels), self.speed, self.name, self.noise,
                     dict(self.absent), dict(self.input_report), profile, self.noise_model)

    def with_noise_model(self, model: dict | None) -> Drive:
        """A copy whose residuals are whitened by ``model`` (channel ->
        :class:`halfcar.calibration.noise_model.ARNoise`; None: white noise of std ``noise``)."""
        return Drive(self.t, dict(self.channels), self.speed, self.name, self.noise,
                     dict(self.absent), dict(self.input_report), self.speed_profile,
                     None if model is None else dict(model))

    def _models_of(self, channels):
        if not self.noise_model:
            return self.noise_model
        return {c: m for c, m in self.noise_model.items() if c in channels} or None


def noise_limited_fit_percent(y, sigma) -> float:
    """Expected fit % of a perfect model when ``y`` carries white noise of std ``sigma``."""
    y = np.asarray(y, float)
    den = np.linalg.norm(y - y.mean())
    return float(100.0 * (1.0 - sigma * math.sqrt(y.size) / den)) if den > 0 else float("nan")


#: Largest magnitude a real IMU reports (SI): far beyond any phone's or vehicle IMU's range
#: (phones saturate at 16 g = 157 m/s^2 and 2000 deg/s = 35 rad/s), far below 1e30. A value
#: beyond it is a broken log or a unit error, and would only make the solvers fail obscurely.
PLAUSIBLE_LIMIT = {"accel": 2000.0, "gyro": 200.0}
_UNITS = {"accel": "m/s^2", "gyro": "rad/s"}


def check_imu_values(imu: ImuSeries, source: str | None = None, *, need=("accel", "gyro"),
                     refuse_all_nan: bool = True) -> None:
    """Refuse an IMU series that no estimate can come from, naming the channel and the value.

    A channel in ``need`` (present: not None) is refused when it is not finite in every sample
    (all NaN: nothing to estimate from) or when a finite sample exceeds
    :data:`PLAUSIBLE_LIMIT` (1e30 m/s^2 is not a measurement). Partly missing data is not
    refused here: the tools drop and count non-finite samples. ``refuse_all_nan=False``
    checks the magnitudes only (a fit leaves an all-NaN channel out as absent).
    """
    src = source or imu.meta.get("path") or "the IMU series"
    topic = imu.meta.get("topic")
    where = f"{src}" + (f" {topic}" if topic else "")
    for name in need:
        v = getattr(imu, name, None)
        if v is None:
            continue
        v = np.asarray(v, float)
        for k, axis in enumerate("xyz"):
            col = v[:, k]
            finite = np.isfinite(col)
            if refuse_all_nan and col.size and not finite.any():
                raise ValueError(f"{where}: {name} {axis} is not finite (NaN/inf) in all "
                                 f"{col.size} samples; nothing to estimate from")
            big = finite & (np.abs(col) > PLAUSIBLE_LIMIT[name])
            if big.any():
                i = int(np.flatnonzero(big)[0])
                raise ValueError(f"{where}: {name} {axis} = {col[i]:.6g} {_UNITS[name]} at "
                                 f"sample {i} (t = {imu.t[i]:.6g} s) is beyond any IMU's "
                                 f"range (|{name}| <= {PLAUSIBLE_LIMIT[name]:g} {_UNITS[name]}; "
                                 f"{int(big.sum())} such samples): a broken log or a unit error")


def drive_from_imu(imu: ImuSeries, speed: float, *, name: str = "drive",
                   channels=IMU_CHANNELS, noise: dict | None = None) -> Drive:
    """A :class:`Drive` of raw IMU channels from an :class:`~halfcar.sim.imu.ImuSeries`.

    A sensor the recording does not have is *absent*, not NaN and not zero: a sensor
    that is None in ``imu`` (an accelerometer-only phone), a channel whose samples are
    mostly not finite, or exactly zero throughout (a zero-filled gyro), is left out (see
    :func:`absent_channels`), and the drive is fitted on the others. Samples where a kept
    channel is not finite are dropped.
    """
    if len(imu) < 10:
        raise FitError(f"drive {name!r}: the IMU series has only {len(imu)} samples")
    try:  # absurd values are refused; all-NaN channels are left out below (absent)
        check_imu_values(imu, refuse_all_nan=False)
    except ValueError as exc:
        raise FitError(str(exc)) from None
    idx = {"accel_x": ("accel", 0), "accel_z": ("accel", 2), "gyro_y": ("gyro", 1)}
    bad = [c for c in channels if c not in idx]
    if bad:
        raise FitError(f"drive {name!r}: unknown IMU channel(s) {bad}; known: {list(idx)}")
    chans, missing = {}, {}
    for c in channels:
        sensor = getattr(imu, idx[c][0])
        if sensor is None:  # REP-145 covariance[0] = -1: the recording has no such sensor
            missing[c] = "is absent (the recording has no such sensor: covariance[0] = -1)"
        else:
            chans[c] = sensor[:, idx[c][1]]
    missing.update(absent_channels(chans))
    chans = {c: v for c, v in chans.items() if c not in missing}
    if not chans:
        raise FitError(f"drive {name!r}: no usable IMU channel: "
                       + "; ".join(f"{c} {why}" for c, why in missing.items()))
    d = Drive(imu.t, chans, speed, name, noise)
    d.absent = dict(missing)
    return d


def with_bag_speed(drive: Drive, bag, imu: ImuSeries, say=None) -> Drive:
    """The drive with the bag's measured speed (:mod:`halfcar.calibration.speed_profile`) as an
    input of
    the model, when the bag has a speed topic covering the drive; else ``drive`` itself.

    Parameters
    ----------
    drive : the drive read from ``bag`` (constant speed).
    bag : the rosbag2 folder.
    imu : the IMU series ``drive`` was made from (its ``time_offset_ns`` is the clock base).
    say : called with one line saying which speed the model follows (None: silent).

    Raises
    ------
    ValueError : the bag's speed topic cannot be read (the message names the bag).
    """
    prof, why = covering_speed(bag, imu, drive.t[0], drive.t[-1])
    if prof is None:
        if say is not None and why != NO_SPEED_TOPIC:
            say(f"{getattr(bag, 'name', str(bag))}: {why}: constant speed {drive.speed:g} m/s "
                "used")
        return drive
    if say is not None:
        say(f"{getattr(bag, 'name', str(bag))}: the model follows the measured speed "
            f"{prof.source} ({prof.speed.min():.2f} .. {prof.speed.max():.2f} m/s; "
            "--constant-speed to ignore it)")
    return drive.with_speed_profile(prof)


#: :func:`covering_speed`'s reason when the bag has no (usable) speed topic.
NO_SPEED_TOPIC = "the bag has no speed topic"


def covering_speed(bag, imu: ImuSeries, t0: float, t1: float, topic: str | None = None):
    """The bag's speed when it covers ``t0 .. t1`` (s, the IMU's clock), else why not.

    The one place the commands that follow a measured speed (fit, compare, diagnose through
    :func:`with_bag_speed`; ``halfcar estimate``) read it and check its span.

    Parameters
    ----------
    bag : the rosbag2 folder.
    imu : the IMU series read from ``bag`` (its ``time_offset_ns`` is the clock base).
    t0, t1 : the span the speed must cover (:meth:`SpeedProfile.covers`).
    topic : the speed topic (None: ``/speed``, else the bag's only one).

    Returns
    -------
    (profile, why) : the :class:`~halfcar.calibration.speed_profile.SpeedProfile` and None,
        or None and one line saying why there is none (:data:`NO_SPEED_TOPIC`, or the span
        the speed does cover).

    Raises
    ------
    ValueError : the bag's speed topic cannot be read (the message names the bag).
    """
    from halfcar.calibration.speed_profile import read_speed_profile
    from halfcar.io.bag_format import BagError

    try:
        prof = read_speed_profile(bag, topic, offset_ns=imu.meta.get("time_offset_ns", 0))
    except (BagError, ValueError) as exc:
        raise ValueError(f"{bag}: speed topic: {exc}") from None
    if prof is None or len(prof) < 2:
        return None, NO_SPEED_TOPIC
    if not prof.covers(t0, t1):
        return None, (f"{prof.source} covers {prof.t[0]:.1f} .. {prof.t[-1]:.1f} s, not the "
                      f"drive's {t0:.1f} .. {t1:.1f} s")
    return prof, None


def require_finite(bag, imu: ImuSeries) -> None:
    """Refuse a recording with no finite accelerometer sample (all NaN/inf) in one line
    (ValueError), not an IndexError deep in a fit. The accelerometer carries every drive; a
    gyro that is NaN throughout is absent (left out of the fit), not bad."""
    ok = (np.zeros(len(imu), bool) if imu.accel is None
          else np.isfinite(imu.accel).all(axis=1))
    if not ok.any():
        raise ValueError(f"{bag}: all {len(imu)} IMU samples hold NaN or inf; nothing to fit")


def absent_channels(channels: dict) -> dict:
    """``channel -> reason`` for channels a recording does not really have.

    Mostly non-finite (e.g. an importer's NaN gyro) or exactly zero on every sample
    (a zero-filled gyro: a real sensor's noise never gives exact zeros throughout).
    """
    out = {}
    for c, v in channels.items():
        v = np.asarray(v, float)
        finite = np.isfinite(v)
        if finite.mean() < 0.5:
            out[c] = f"is not finite in {100 * (1 - finite.mean()):.0f} % of the samples"
        elif np.all(v[finite] == 0.0):
            out[c] = "is exactly zero throughout (no such sensor)"
    return out


def drive_from_estimate(t, pitch, vertical_acceleration, speed: float, *, name="drive",
                        rep103_pitch: bool = False, noise: dict | None = None) -> Drive:
    """A :class:`Drive` from an estimator's output.

    ``pitch`` is in rad, paper sign (+ nose-up) unless ``rep103_pitch`` (then it
    is negated); ``vertical_acceleration`` is m/s^2 with gravity removed.
    """
    p = -np.asarray(pitch, float) if rep103_pitch else np.asarray(pitch, float)
    return Drive(t, {"pitch": p, "vertical_acceleration": vertical_acceleration}, speed, name,
                 noise)


def drive_from_estimate_series(est, speed: float, *, name: str = "drive") -> Drive:
    """A :class:`Drive` from :meth:`halfcar.estimation.PitchEstimator.run` output.

    Uses the accepted rows' nose-up pitch and vertical acceleration. The
    estimator's errors are filtered (correlated in time), so the fit's
    standard errors from such a drive are optimistic; the raw-IMU fit is the
    default for that reason.
    """
    ok = np.asarray(getattr(est, "accepted", np.ones(np.shape(est.t), bool)), bool)
    pitch = np.asarray(est.pitch_nose_up if hasattr(est, "pitch_nose_up") else -est.pitch)
    return drive_from_estimate(np.asarray(est.t)[ok], pitch[ok],
                               np.asarray(est.vertical_acceleration)[ok], speed, name=name)


def scenario_drives(drives, scenario: Scenario) -> tuple[list, list]:
    """The drives as the scenario asks to use them: ``fit.window``, ``fit.channels`` and
    ``imu.noise`` applied (new drives; the given ones are not altered).

    Returns ``(drives, used)`` with ``used`` plain statements of what was used, for every
    command to print (channels per drive and the absent ones, window, bounds).
    """
    drives = [drives] if isinstance(drives, Drive) else list(drives)
    used = []
    if scenario.fit.window is not None:
        drives = [d.window(*scenario.fit.window) for d in drives]
        used.append(f"fit.window: {scenario.fit.window[0]:g} .. {scenario.fit.window[1]:g} s")
    if scenario.fit.channels is not None:
        chans = list(scenario.fit.channels)
        for d in drives:
            missing = [c for c in chans if c not in d.channels]
            if missing:
                why = "; ".join(f"{c} {d.absent[c]}" for c in missing if c in d.absent)
                raise FitError(f"{scenario.source}: fit.channels asks for {missing}, which "
                               f"drive {d.name!r} does not have (it has {list(d.channels)}"
                               + (f"; {why}" if why else "") + ")")
        drives = [d.with_channels(chans) for d in drives]
    noise = scenario.imu.noise
    if noise is not None:
        std = {"accel_x": noise.accel_std, "accel_z": noise.accel_std, "gyro_y": noise.gyro_std}
        drives = [d if d.noise is not None else
                  d.with_noise({c: std[c] for c in d.channels if c in std} or None)
                  for d in drives]
    for d in drives:
        line = (f"{d.name}: channels {', '.join(d.channels)} ({d.t.size} samples, "
                f"{d.t[0]:.2f} .. {d.t[-1]:.2f} s)")
        if d.absent:
            line += "; absent: " + ", ".join(f"{c} ({why})" for c, why in d.absent.items())
        used.append(line)
    if scenario.fit.bounds:
        used.append("fit.bounds: " + ", ".join(f"{k} [{lo:g}, {hi:g}]"
                                                for k, (lo, hi) in scenario.fit.bounds.items()))
    return drives, used


def drive_effects(drive, effects=()) -> list:
    """``effects`` plus the drive's measured speed (:func:`speed_effect`) when it has one.

    The one place a :class:`halfcar.calibration.measured_drive.Drive`'s ``speed_profile`` becomes a
    model
    input; every tool simulating a drive passes its effects through here (twice is
    harmless: a list holding the drive's speed already is returned as it is). Refuses a
    second speed profile (an effect such as ``braking_pitch`` that moves the tyre itself).
    """
    effects = list(effects)
    prof = getattr(drive, "speed_profile", None)
    if prof is None or any(getattr(e, "profile", None) is prof for e in effects):
        return effects  # constant speed, or the drive's speed is in already
    other = [e.name for e in effects if hasattr(e, "overrides") and e.overrides("front_position")]
    if other:
        raise FitError(f"drive {drive.name!r} has a measured speed ({prof.source}) and the "
                       f"effect {other[0]!r} moves the tyre too; drop one of them")
    from halfcar.calibration.speed_profile import speed_effect

    return effects + [speed_effect(prof, float(drive.t[0]), float(drive.speed))]
