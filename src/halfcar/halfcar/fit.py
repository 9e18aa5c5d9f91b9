"""Calibrate the half-car model to measured drives by bounded, whitened least squares.

The measurement is either the raw IMU (accel x/z and gyro y, default) pushed
through the IMU model :func:`halfcar.nonlinear.observe`, or an estimator's
pitch and vertical-acceleration series. The unknowns are

* model parameters shared by all drives: Table 3 names (``kfs``...) and effect
  parameters written ``"effect_name.param"``;
* nuisance terms per drive: the time the front tyre meets the bump
  (``t_bump``), accelerometer and gyro biases, a speed scale on the GPS speed
  and the IMU mount pitch.

Everything is fitted in a scaled space (log for positive quantities,
normalised otherwise) so that every coordinate moves by O(1) over its
plausible range, and residuals are divided by a per-channel noise std so the
sum of squares is a chi-square. The bump arrival time is first located by a
cross-correlation search of the data against a model prediction over a grid
of time shifts, then refined as a continuous parameter.

The model is time-invariant and starts at rest, so a time shift is applied to
the *output* (no re-simulation), and every finite-difference column of the
Jacobian that changes the simulation is computed in one batched call of the
linear solver (one vehicle per perturbed parameter set).

Standard errors come from ``cov = s^2 (J^T J)^-1`` at the optimum, with
``s^2 = chi^2 / (n - p)``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import scipy.optimize

from . import nonlinear
from .imu import ImuMount, ImuSeries
from .params import PARAM_NAMES, PARAM_UNITS, VehicleParams
from .response import Response
from .road import Road
from .scenario import DEFAULT_NUISANCE, ESTIMATE_CHANNELS, IMU_CHANNELS, NUISANCE_NAMES, Scenario
from .sensor import CUTOFF_BOUNDS, CUTOFF_START, SensorChain, filter_signals, grid_rate, sample
from .solver import simulate_road, time_grid

IDEAL_SENSOR = SensorChain()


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


#: Simulation time before the front tyre reaches the road's reference position (s).
T_REF = 0.5
#: Internal simulation rate (Hz): FOH-exact for the linear model, far above the IMU rate.
SIM_RATE = 500.0
#: Half-width of the bump-arrival window refined by least squares around the grid optimum (s).
T_BUMP_HALF_WINDOW = 0.3
#: Whitened chi-square gain a drive must show at its best alignment to count as crossing the bump.
DETECTION_CHI2 = 40.0
#: Mean correlation (over channels) of model and data a drive must show at that alignment.
DETECTION_CORRELATION = 0.3
#: Time after the rear tyre leaves the last road feature after which the simulated body is
#: held at rest (s); the one settle time of the analysis (fit, compare, diagnose, lab).
SETTLE_TIME = 6.0

# forward-difference step in scaled coordinates (1e-4 gave 0.7 % truncation error on the
# speed-scale column with the exact solver; the solver is exact to ~1e-12, so 1e-5 is safe)
_FD_STEP = 1e-5
_UNITS = dict(PARAM_UNITS)
_NUISANCE_UNITS = {"t_bump": "s", "accel_bias_x": "m/s^2", "accel_bias_z": "m/s^2",
                   "gyro_bias_y": "rad/s", "speed_scale": "1", "mount_pitch": "rad",
                   "pitch_bias": "rad"}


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
                     dict(self.input_report))

    def window(self, start=None, end=None) -> Drive:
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
                     self.name, self.noise, dict(self.absent), dict(self.input_report))

    def with_channels(self, channels) -> Drive:
        """A copy holding only ``channels`` (each must be measured)."""
        missing = [c for c in channels if c not in self.channels]
        if missing:
            why = "; ".join(f"{c} {self.absent[c]}" for c in missing if c in self.absent)
            raise FitError(f"drive {self.name!r} has no channel {missing} (it has "
                           f"{list(self.channels)}" + (f"; {why}" if why else "") + ")")
        return Drive(self.t, {c: self.channels[c] for c in channels}, self.speed, self.name,
                     self.noise, dict(self.absent), dict(self.input_report))


def drive_from_imu(imu: ImuSeries, speed: float, *, name: str = "drive",
                   channels=IMU_CHANNELS, noise: dict | None = None) -> Drive:
    """A :class:`Drive` of raw IMU channels from an :class:`~halfcar.imu.ImuSeries`.

    A sensor the recording does not have is *absent*, not NaN and not zero: a channel
    whose samples are mostly not finite, or exactly zero throughout (a zero-filled
    gyro), is left out (see :func:`absent_channels`), and the drive is fitted on the
    others. Samples where a kept channel is not finite are dropped.
    """
    if len(imu) < 10:
        raise FitError(f"drive {name!r}: the IMU series has only {len(imu)} samples")
    idx = {"accel_x": ("accel", 0), "accel_z": ("accel", 2), "gyro_y": ("gyro", 1)}
    bad = [c for c in channels if c not in idx]
    if bad:
        raise FitError(f"drive {name!r}: unknown IMU channel(s) {bad}; known: {list(idx)}")
    chans = {c: getattr(imu, idx[c][0])[:, idx[c][1]] for c in channels}
    missing = absent_channels(chans)
    chans = {c: v for c, v in chans.items() if c not in missing}
    if not chans:
        raise FitError(f"drive {name!r}: no usable IMU channel: "
                       + "; ".join(f"{c} {why}" for c, why in missing.items()))
    d = Drive(imu.t, chans, speed, name, noise)
    d.absent = dict(missing)
    return d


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


# -- parameters -----------------------------------------------------------------------------

@dataclass
class ParamSpec:
    """One coordinate of the fit vector and its transform to physical units."""

    name: str  # "kfs", "tire_damping.c", or "t_bump" etc.
    kind: str  # "vehicle", "effect", "nuisance"
    x0: float
    lower: float
    upper: float
    transform: str  # "log" or "lin"
    scale: float = 1.0
    drive: int | None = None  # nuisance terms belong to one drive
    unit: str = ""

    @property
    def label(self) -> str:
        return self.name if self.drive is None else f"{self.name}[{self.drive}]"

    def to_z(self, x):
        if self.transform == "log":
            return math.log(x / self.x0)
        return (x - self.x0) / self.scale

    def to_x(self, z):
        if self.transform == "log":
            return self.x0 * np.exp(z)
        return self.x0 + self.scale * z

    def dx_dz(self, z):
        return self.to_x(z) if self.transform == "log" else self.scale


def effect_parameters(effect) -> dict:
    """``name -> EffectParameter`` (default, lower, upper, unit, doc) of an effect instance."""
    return dict(getattr(effect, "parameters", {}) or {})


def effect_value(effect, pname: str) -> float:
    """Current value of an effect parameter (attribute, ``values`` mapping, or default)."""
    vals = getattr(effect, "values", None)
    if isinstance(vals, dict) and pname in vals:
        return float(vals[pname])
    if hasattr(effect, pname):
        return float(getattr(effect, pname))
    spec = effect_parameters(effect).get(pname)
    if spec is None:
        raise FitError(f"effect {effect.name!r} has no parameter {pname!r}; it has "
                       f"{sorted(effect_parameters(effect))}")
    return float(spec.default)


def effect_fit_parameters(effect) -> list[str]:
    """``"effect.param"`` names an effect's calibration fits by default."""
    return [f"{effect.name}.{k}" for k, spec in effect_parameters(effect).items()
            if getattr(spec, "fit", True)]


def effect_with(effect, **values):
    """A copy of ``effect`` with some parameters changed."""
    if not values:
        return effect
    if hasattr(effect, "replace"):
        return effect.replace(**values)
    import copy

    e = copy.copy(effect)
    vals = getattr(e, "values", None)
    if isinstance(vals, dict):
        e.values = {**vals, **values}
    else:
        for k, v in values.items():
            setattr(e, k, v)
    return e


def _default_bounds(name, x0):
    """Default physical bounds of a vehicle parameter: a factor 4 either way."""
    return x0 / 4.0, x0 * 4.0


def build_specs(parameters, vehicle: VehicleParams, effects, n_drives, nuisance, *,
                bounds=None, drive_kinds=(), t_bump0=(), mount_pitch0=0.0,
                sim_rate: float = SIM_RATE, cutoff0=None, nuisance0=None,
                drive_channels=None) -> list[ParamSpec]:
    """The fit vector's coordinates: shared model parameters then per-drive nuisances.

    ``nuisance0`` (per drive: name -> value, e.g. an earlier fit's ``nuisance``) gives
    starting values of nuisance terms other than ``t_bump`` (clipped inside their bounds).
    """
    bounds = dict(bounds or {})
    specs: list[ParamSpec] = []
    by_name = {e.name: e for e in effects}
    for p in parameters:
        if p in PARAM_NAMES:
            x0 = float(np.asarray(getattr(vehicle, p)))
            lo, hi = bounds.get(p, _default_bounds(p, x0))
            if not lo < x0 < hi:
                raise FitError(f"starting value of {p} ({x0:g}) is not inside its bounds "
                               f"[{lo:g}, {hi:g}]")
            if lo <= 0:
                raise FitError(f"bounds of {p} must be > 0 (a physical {p} is positive); "
                               f"got [{lo:g}, {hi:g}]")
            specs.append(ParamSpec(p, "vehicle", x0, lo, hi, "log", unit=_UNITS[p]))
        elif "." in p:
            ename, pname = p.split(".", 1)
            if ename not in by_name:
                raise FitError(f"fit parameter {p!r}: effect {ename!r} is not active; active "
                               f"effects: {sorted(by_name)}")
            eff = by_name[ename]
            spec = effect_parameters(eff).get(pname)
            if spec is None:
                raise FitError(f"fit parameter {p!r}: effect {ename!r} has no parameter "
                               f"{pname!r}; it has {sorted(effect_parameters(eff))}")
            x0 = effect_value(eff, pname)
            lo, hi = bounds.get(p, (float(spec.lower), float(spec.upper)))
            x0 = min(max(x0, lo), hi)
            if lo > 0:
                if x0 <= lo or x0 >= hi:
                    x0 = math.sqrt(lo * hi) if not math.isinf(hi) else lo * 2
                specs.append(ParamSpec(p, "effect", x0, lo, hi, "log",
                                       unit=getattr(spec, "unit", "")))
            else:
                span = hi - lo if math.isfinite(hi - lo) else max(abs(x0), 1.0)
                scale = max(span / 10.0, abs(x0) * 0.1, 1e-12)
                # a start exactly on a bound makes trf's first step degenerate
                x0 = min(max(x0, lo + 1e-3 * span), hi - 1e-3 * span)
                specs.append(ParamSpec(p, "effect", x0, lo, hi, "lin", scale,
                                       unit=getattr(spec, "unit", "")))
        else:
            raise FitError(f"unknown fit parameter {p!r}; known: {list(PARAM_NAMES)} or "
                           "'effect.param'")
    for d in range(n_drives):
        kind = drive_kinds[d] if drive_kinds else "imu"
        # a nuisance term of a channel the drive does not have is not determined: left out
        chans = set(drive_channels[d]) if drive_channels else set(IMU_CHANNELS) | set(
            ESTIMATE_CHANNELS)
        for n in nuisance:
            if n == "t_bump":
                tb = float(t_bump0[d])
                specs.append(ParamSpec("t_bump", "nuisance", tb, tb - T_BUMP_HALF_WINDOW,
                                       tb + T_BUMP_HALF_WINDOW, "lin", 0.05, d, "s"))
            elif n == "accel_bias":
                axes = ("x", "z") if kind == "imu" else ("z",)
                have = {"x": "accel_x" in chans,
                        "z": bool({"accel_z", "vertical_acceleration"} & chans)}
                for ax in (a for a in axes if have[a]):
                    specs.append(ParamSpec(f"accel_bias_{ax}", "nuisance", 0.0, -3.0, 3.0,
                                           "lin", 0.05, d, "m/s^2"))
            elif n == "gyro_bias":
                if kind == "imu" and "gyro_y" in chans:
                    specs.append(ParamSpec("gyro_bias_y", "nuisance", 0.0, -0.3, 0.3, "lin",
                                           0.005, d, "rad/s"))
                elif kind != "imu" and "pitch" in chans and "pitch_bias" not in nuisance:
                    # an estimator turns gyro bias into pitch bias
                    specs.append(ParamSpec("pitch_bias", "nuisance", 0.0, -0.3, 0.3, "lin",
                                           0.005, d, "rad"))
            elif n == "pitch_bias":
                if kind == "estimate" and "pitch" in chans:
                    specs.append(ParamSpec("pitch_bias", "nuisance", 0.0, -0.3, 0.3, "lin",
                                           0.005, d, "rad"))
            elif n == "speed_scale":
                specs.append(ParamSpec("speed_scale", "nuisance", 1.0, 0.8, 1.25, "log",
                                       drive=d, unit="1"))
            elif n == "sensor_cutoff":
                # the IMU's internal low-pass, unknown: bounded, in log space; above 0.45 x the
                # simulation rate the fine grid cannot show it (the filter is then transparent)
                hi = min(CUTOFF_BOUNDS[1], 0.45 * sim_rate)
                lo = CUTOFF_BOUNDS[0]
                c0 = cutoff0 if cutoff0 is not None else CUTOFF_START
                c0 = min(max(float(c0), lo * 1.01), hi / 1.01)
                specs.append(ParamSpec("sensor_cutoff", "nuisance", c0, lo, hi, "log",
                                       drive=d, unit="Hz"))
            elif n == "mount_pitch":
                if kind == "imu":
                    specs.append(ParamSpec("mount_pitch", "nuisance", mount_pitch0,
                                           mount_pitch0 - 0.35, mount_pitch0 + 0.35, "lin",
                                           0.01, d, "rad"))
            else:
                raise FitError(f"unknown nuisance term {n!r}; known: {list(NUISANCE_NAMES)}")
    if nuisance0:
        for sp in specs:
            if sp.kind != "nuisance" or sp.name == "t_bump" or sp.drive >= len(nuisance0):
                continue
            v = (nuisance0[sp.drive] or {}).get(sp.name)
            if v is None or not math.isfinite(float(v)):
                continue
            span = sp.upper - sp.lower
            lo = sp.lower * 1.001 if sp.transform == "log" else sp.lower + 1e-3 * span
            hi = sp.upper / 1.001 if sp.transform == "log" else sp.upper - 1e-3 * span
            sp.x0 = float(min(max(float(v), lo), hi))
    return specs


# -- the model ------------------------------------------------------------------------------

#: float64 values held per simulated time step and parameter set (states, inputs, outputs,
#: the observation and the sensor chain's filtered copies): the memory guard's estimate.
_SIM_FLOATS_PER_STEP = 64


def require_simulation(duration: float, rate: float, batch: int, what: str) -> None:
    """Refuse (:class:`halfcar.budget.BudgetError`) a simulation the memory budget cannot hold,
    before anything is allocated."""
    from .budget import array_bytes, require

    n = int(max(duration, 0.0) * rate) + 1
    require(array_bytes(n, max(int(batch), 1), _SIM_FLOATS_PER_STEP),
            f"{what}: simulating {duration:.4g} s at {rate:g} Hz for {batch} parameter set(s)")


def road_reference(road: Road) -> float:
    """Road position (m) whose arrival time under the front tyre is ``t_bump``."""
    feats = road.features
    if feats:
        return float(feats[0][0])
    return float(getattr(road, "start", 0.0))


def needs_full_lead(effects) -> bool:
    """True when an effect acts before the bump (a speed profile or an external force), so the
    simulation must start with the recording instead of ``T_REF`` before the bump."""
    hooks = ("front_position", "longitudinal_acceleration", "external_force")
    return any(hasattr(e, "overrides") and any(e.overrides(h) for h in hooks) for e in effects)


def simulate_aligned(params: VehicleParams, road: Road, speeds, duration: float, effects=(),
                     *, rate: float = SIM_RATE, t_ref: float = T_REF) -> list[Response]:
    """Responses with the front tyre at the road's reference at ``t_ref`` s (default T_REF).

    ``params`` is a batch (or single) and ``speeds`` one speed per vehicle. With
    no effects the whole batch is one call of the linear solver; with effects
    (the same for every vehicle) :func:`simulate_effect_groups`.
    Returns one single-vehicle response per batch member.
    """
    n = params.batch_size or 1
    speeds = np.broadcast_to(np.asarray(speeds, float), (n,))
    ref = road_reference(road)
    if effects:
        groups = [(params if params.batch_size is None else params.unbatch(i), list(effects),
                   float(speeds[i])) for i in range(n)]
        return simulate_effect_groups(groups, road, duration, rate=rate, t_ref=t_ref)
    t = time_grid(duration, rate)
    xf = ref + speeds[:, None] * (t[None, :] - t_ref)
    # exact for a polynomial road (the bump), the linear hold for a sampled one
    states, u = simulate_road(params, road, t, xf)
    u = np.broadcast_to(u, (n, *u.shape[-2:])) if u.ndim == 2 else u
    out = []
    for i in range(n):
        p = params if params.batch_size is None else params.unbatch(i)
        out.append(Response(t=t, states=states[i:i + 1], u=u[i:i + 1], params=p,
                            speed=float(speeds[i]), front_position=xf[i], road=road))
    return out


def batch_effects(effect_lists):
    """Stack the parameter values of equal effect lists into one list of batched effects."""
    first = effect_lists[0]
    out = []
    for j, e in enumerate(first):
        vals = {k: np.array([effect_value(el[j], k) for el in effect_lists])
                for k in effect_parameters(e)}
        out.append(type(e)(**vals))
    return out


def start_position(vehicle: VehicleParams, effects, speed: float, t_ref: float,
                   ref: float) -> float:
    """Front-tyre start position that brings it to ``ref`` at ``t_ref`` s.

    ``ref - speed * t_ref`` at constant speed; under an effect's speed profile
    (e.g. braking) the profile's own travel, so that ``t_bump`` always means the
    time the front tyre meets the bump.
    """
    prof = [e for e in effects if hasattr(e, "overrides") and e.overrides("front_position")]
    if not prof:
        return float(ref - speed * t_ref)
    from .effects import Context

    p = {k: v[:, None] for k, v in vehicle.arrays(1).items()}
    e = prof[0]
    ctx = Context(p=p, v=e.bind(1), batch=1, speed=speed)
    travelled = np.asarray(e.front_position(ctx, np.array([float(t_ref)]), 0.0, speed))
    return float(ref - travelled.ravel()[0])


def simulate_effect_groups(groups, road: Road, duration: float, *, rate: float = SIM_RATE,
                           t_ref: float = T_REF) -> list[Response]:
    """Responses for ``(vehicle, effects, speed)`` groups with effects active.

    Groups of equal speed (and ``t_ref``) go through one batched
    :func:`halfcar.nonlinear.simulate_effects` call (vehicle batch plus batched
    effect values); a different speed needs its own call.
    """
    out = [None] * len(groups)
    by_speed = {}
    ref = road_reference(road)
    for i, g in enumerate(groups):
        # an optional 4th entry overrides t_ref (the simulation then starts elsewhere)
        tr = float(g[3]) if len(g) > 3 else t_ref
        x0 = start_position(g[0], g[1], float(g[2]), tr, ref)
        by_speed.setdefault((float(g[2]), tr, x0), []).append(i)
    for (speed, _tr, x0), idx in by_speed.items():
        if len(idx) == 1:
            veh, effs = groups[idx[0]][0], list(groups[idx[0]][1])
        else:
            veh = VehicleParams.stack([groups[i][0] for i in idx])
            effs = batch_effects([groups[i][1] for i in idx])
        r = nonlinear.simulate_effects(veh, road, speed, effs, duration=duration, rate=rate,
                                       x0=x0)
        for k, i in enumerate(idx):
            out[i] = r.single(k) if len(idx) > 1 else r
    return out


def predict_channels(response: Response, drive_t, nuis: dict, channels, effects=(),
                     mount: ImuMount | None = None, t_ref: float = T_REF,
                     sensor: SensorChain | None = None, cache: dict | None = None) -> dict:
    """Model channels at the drive's sample times for given nuisance values.

    The body signals go through the sensor chain (:mod:`halfcar.sensor`): low-passed on
    the response's fine grid at ``sensor.cutoff_hz`` (or the fitted ``sensor_cutoff``
    nuisance), sampled at the stamps minus the latency, scaled and biased. ``cache``
    (a dict owned by the caller) reuses the fine-grid observation of one response.
    """
    mount = mount or ImuMount()
    sensor = sensor or IDEAL_SENSOR
    if "mount_pitch" in nuis:
        r, _, y = mount.rpy
        mount = ImuMount(position=mount.position, rpy=(r, float(nuis["mount_pitch"]), y))
    tau = np.asarray(drive_t, float) - nuis["t_bump"] + t_ref - sensor.latency
    # FitProblem simulates only until the body has settled after the bump: past the end the
    # response is at rest, so hold its last state.
    tau = np.minimum(tau, response.t[-1])
    fc = nuis.get("sensor_cutoff", sensor.cutoff_hz)
    fs = grid_rate(response.t)
    if fc is None or fc >= 0.45 * fs:
        obs = nonlinear.observe(response, tau, effects, mount)
    else:
        # observe on the fine grid from the start (the filter's state) to the last sample,
        # low-pass only the components the channels use, then point-sample
        comps = sorted({_COMPONENT[c] for c in channels})
        key = (id(response), mount, float(fc), tuple(comps))
        obs_f = None if cache is None else cache.get(key)
        if obs_f is None:
            raw_key = (id(response), mount)
            raw = None if cache is None else cache.get(raw_key)
            if raw is None:
                n_used = int(min(np.searchsorted(response.t, tau.max()) + 2, response.t.size))
                raw = nonlinear.observe(response, response.t[:max(n_used, 2)], effects, mount)
                if cache is not None:
                    cache[raw_key] = raw
            sig = {k: (raw[k[0]] if k[1] is None else raw[k[0]][:, k[1]]) for k in comps}
            tf = response.t[:raw["pitch"].shape[0]]
            obs_f = (tf, filter_signals(tf, sig, sensor, fc))
            if cache is not None:
                cache[key] = obs_f
        tf, filt = obs_f
        obs = {k: sample(tf, v, tau, sensor, latency=0.0) for k, v in filt.items()}
        obs = _ObsView(obs)
    scale, ab, gb = sensor.accel_scale, sensor.accel_bias, sensor.gyro_bias
    out = {}
    for c in channels:
        if c == "accel_x":
            out[c] = scale[0] * obs["accel"][:, 0] + ab[0] + nuis.get("accel_bias_x", 0.0)
        elif c == "accel_z":
            out[c] = scale[2] * obs["accel"][:, 2] + ab[2] + nuis.get("accel_bias_z", 0.0)
        elif c == "gyro_y":
            out[c] = obs["gyro"][:, 1] + gb[1] + nuis.get("gyro_bias_y", 0.0)
        elif c == "pitch":
            out[c] = obs["pitch"] + nuis.get("pitch_bias", 0.0)
        elif c == "vertical_acceleration":
            out[c] = obs["vertical_acceleration"] + nuis.get("accel_bias_z", 0.0)
        else:
            raise FitError(f"unknown channel {c!r}")
    return out


#: Observed component (signal, axis) behind each channel (the low-pass acts on these).
_COMPONENT = {"accel_x": ("accel", 0), "accel_z": ("accel", 2), "gyro_y": ("gyro", 1),
              "pitch": ("pitch", None), "vertical_acceleration": ("vertical_acceleration", None)}


class _ObsView(dict):
    """Filtered components, read like :func:`nonlinear.observe` output (``obs["accel"]``)."""

    def __getitem__(self, name):
        if name in ("accel", "gyro"):
            n = next(iter(self.values())).shape[0]
            out = np.full((n, 3), np.nan)
            for j in range(3):
                if (name, j) in self:
                    out[:, j] = dict.__getitem__(self, (name, j))
            return out
        return dict.__getitem__(self, (name, None))


class FitProblem:
    """Residuals and batched Jacobian of a calibration (library entry point for tools).

    Parameters
    ----------
    drives : measured drives (same vehicle, road and IMU mount).
    vehicle : starting vehicle.
    road : the road of every drive.
    parameters : model parameters to fit (Table 3 names or ``"effect.param"``).
    effects : active effect instances.
    nuisance : nuisance terms, see :data:`halfcar.scenario.NUISANCE_NAMES`.
    mount : IMU mount (position and orientation) as known.
    bounds : name -> (lower, upper) physical bounds.
    t_bump0 : starting bump arrival time per drive (found by :func:`locate_bump` if None).
    sim_rate : internal simulation rate (Hz).
    settle_time : seconds simulated after the rear tyre leaves the last road feature;
        later samples see the body at rest (None: simulate to the end of the record).
    """

    def __init__(self, drives, vehicle: VehicleParams, road: Road, parameters=(), effects=(),
                 nuisance=DEFAULT_NUISANCE, mount: ImuMount | None = None, bounds=None,
                 t_bump0=None, sim_rate: float = SIM_RATE, settle_time: float | None = SETTLE_TIME,
                 sensor: SensorChain | None = None, nuisance0=None):
        self.drives = list(drives)
        if not self.drives:
            raise FitError("no drive to fit")
        self.vehicle = vehicle
        self.road = road
        self.effects = list(effects)
        self.mount = mount or ImuMount()
        self.sensor = sensor or IDEAL_SENSOR
        self.sim_rate = sim_rate
        self.channels = [list(d.channels) for d in self.drives]
        self.sigma = [d.noise_std() for d in self.drives]
        if t_bump0 is None:
            t_bump0 = [locate_bump(d, vehicle, road, self.effects, self.mount, sim_rate=sim_rate,
                                   sigma=s, sensor=self.sensor)["t_bump"]
                       for d, s in zip(self.drives, self.sigma, strict=True)]
        self.nuisance = tuple(nuisance)
        self.specs = build_specs(list(parameters), vehicle, self.effects, len(self.drives),
                                 self.nuisance, bounds=bounds,
                                 drive_kinds=[d.kind for d in self.drives],
                                 t_bump0=t_bump0, mount_pitch0=float(self.mount.rpy[1]),
                                 sim_rate=sim_rate, cutoff0=self.sensor.cutoff_hz,
                                 nuisance0=nuisance0, drive_channels=self.channels)
        self._fixed_tb = list(t_bump0)
        self.lower = np.array([s.to_z(s.lower) if s.transform == "lin" or s.lower > 0 else -np.inf
                               for s in self.specs])
        self.upper = np.array([s.to_z(s.upper) if math.isfinite(s.upper) else np.inf
                               for s in self.specs])
        # simulate long enough for the earliest allowed bump arrival
        self.durations, self.t_refs = [], []
        # with an effect acting before the bump the simulation starts with the recording
        self.full_lead = needs_full_lead(self.effects)
        feats = road.features
        bump_len = (feats[-1][1] - feats[0][0]) if feats else 0.0
        L = float(np.max(np.asarray(vehicle.wheelbase)))
        for d, tb in zip(self.drives, t_bump0, strict=True):
            span = d.t[-1] - (tb - T_BUMP_HALF_WINDOW) + T_REF
            if settle_time is not None and feats:
                # after the rear tyre has left the last feature and the body has settled the
                # response is at rest: hold it instead of simulating a long tail
                v_min = 0.8 * d.speed
                span = min(span, T_REF + T_BUMP_HALF_WINDOW + (L + bump_len) / v_min
                           + settle_time)
            self.t_refs.append(T_REF)
            self.durations.append((d.t[-1] - d.t[0] + 0.1) if self.full_lead
                                  else max(span, T_REF + 1.0) + 0.1)
            # a Jacobian simulates one parameter set per fitted coordinate at once
            require_simulation(self.durations[-1], sim_rate, len(self.specs) + 1,
                               f"fit of drive {d.name!r}")
        self.n_evaluations = 0
        self.n_simulations = 0

    @property
    def names(self) -> list[str]:
        return [s.label for s in self.specs]

    @property
    def z0(self) -> np.ndarray:
        return np.zeros(len(self.specs))

    def unpack(self, z):
        """Physical values: (vehicle, effects, list of per-drive nuisance dicts)."""
        x = [s.to_x(zi) for s, zi in zip(self.specs, z, strict=True)]
        vch, ech = {}, {}
        nuis = [{"t_bump": tb} for tb in self._fixed_tb]
        for s, xi in zip(self.specs, x, strict=True):
            if s.kind == "vehicle":
                vch[s.name] = float(xi)
            elif s.kind == "effect":
                en, pn = s.name.split(".", 1)
                ech.setdefault(en, {})[pn] = float(xi)
            else:
                nuis[s.drive][s.name] = float(xi)
        vehicle = self.vehicle.replace(**vch) if vch else self.vehicle
        effects = [effect_with(e, **ech.get(e.name, {})) for e in self.effects]
        return vehicle, effects, nuis

    def _sim_key(self, vehicle, effects, speed):
        ev = tuple((e.name, tuple(sorted((k, effect_value(e, k))
                                         for k in effect_parameters(e)))) for e in effects)
        return (tuple(float(np.asarray(getattr(vehicle, k))) for k in PARAM_NAMES), ev, speed)

    def residuals_batch(self, Z) -> np.ndarray:
        """Whitened residuals ``(model - data) / sigma`` for each row of ``Z`` -> (K, n)."""
        Z = np.atleast_2d(Z)
        unpacked = [self.unpack(z) for z in Z]
        rows = [[] for _ in Z]
        for di, d in enumerate(self.drives):
            keys, groups = {}, []
            for veh, effs, nuis in unpacked:
                speed = d.speed * nuis[di].get("speed_scale", 1.0)
                t_ref = self.t_ref(di, nuis[di])
                key = self._sim_key(veh, effs, speed) + (t_ref,)
                if key not in keys:
                    keys[key] = len(groups)
                    groups.append((veh, effs, speed, t_ref))
            responses = self._simulate_groups(groups, di)
            cache = {}
            for k, (veh, effs, nuis) in enumerate(unpacked):
                speed = d.speed * nuis[di].get("speed_scale", 1.0)
                t_ref = self.t_ref(di, nuis[di])
                resp = responses[keys[self._sim_key(veh, effs, speed) + (t_ref,)]]
                pred = predict_channels(resp, d.t, nuis[di], self.channels[di], effs,
                                        self.mount, t_ref, self.sensor, cache)
                rows[k].extend((pred[c] - d.channels[c]) / self.sigma[di][c]
                               for c in self.channels[di])
        self.n_evaluations += len(Z)
        return np.array([np.concatenate(r) for r in rows])

    def t_ref(self, di: int, nuis: dict) -> float:
        """Simulation time of the bump arrival for drive ``di``.

        Normally a constant (the output is shifted for other arrival times); with
        an effect that acts before the bump the simulation starts exactly with the
        recording, so ``t_ref`` follows ``t_bump``.
        """
        if self.full_lead:
            return float(nuis["t_bump"] - self.drives[di].t[0])
        return self.t_refs[di]

    def _simulate_groups(self, groups, di):
        """One response per (vehicle, effects, speed) group, batched where possible."""
        self.n_simulations += len(groups)
        if not self.effects:
            batch = VehicleParams.stack([g[0] for g in groups]) if len(groups) > 1 else groups[0][0]
            return simulate_aligned(batch, self.road, [g[2] for g in groups],
                                    self.durations[di], (), rate=self.sim_rate,
                                    t_ref=self.t_refs[di])
        return simulate_effect_groups(groups, self.road, self.durations[di], rate=self.sim_rate,
                                      t_ref=self.t_refs[di])

    def residuals(self, z) -> np.ndarray:
        return self.residuals_batch(np.asarray(z)[None])[0]

    def jacobian(self, z, f0=None) -> np.ndarray:
        """Forward-difference Jacobian in scaled space from one batched evaluation."""
        z = np.asarray(z, float)
        p = z.size
        steps = np.full(p, _FD_STEP)
        # step away from the upper bound when a forward step would cross it
        steps = np.where(z + steps > self.upper, -steps, steps)
        Z = np.vstack([z] + [z + steps[i] * np.eye(p)[i] for i in range(p)]) if f0 is None else \
            np.vstack([z + steps[i] * np.eye(p)[i] for i in range(p)])
        R = self.residuals_batch(Z)
        if f0 is None:
            f0, R = R[0], R[1:]
        return ((R - f0[None]) / steps[:, None]).T

    def set_sigma(self, sigma):
        self.sigma = [dict(s) for s in sigma]


# -- bump location ------------------------------------------------------------------------

def locate_bump(drive: Drive, vehicle: VehicleParams, road: Road, effects=(), mount=None, *,
                sim_rate: float = SIM_RATE, sigma: dict | None = None, step=None,
                sensor: SensorChain | None = None) -> dict:
    """Find when the front tyre meets the bump by a shift search of the model against the data.

    For each candidate arrival time on a grid (a quarter of the sample period),
    the model prediction (from ``vehicle``) is regressed on each demeaned
    measured channel with a free gain and offset; the whitened chi-square gain
    over a constant-only model is the detection statistic, summed over
    channels. The best grid point is returned with the statistic.

    Time and memory are linear in the samples: the data are spread onto a uniform
    grid (the adjoint of linear interpolation, so each sum is exact for the model
    interpolated linearly) and the three sums the regression needs
    (``sum y m``, ``sum m``, ``sum m^2`` over the samples, for every shift) are FFT
    cross-correlations. The request is checked against the memory budget
    (:mod:`halfcar.budget`) before anything is allocated.

    Raises
    ------
    FitError
        When no alignment explains the data better than noise (the drive never
        crosses the bump, or the bump is not in the recording); the message names
        the criterion that failed and its value.
    BudgetError
        When the shift grid would need more memory than the budget.
    """
    import scipy.signal

    from .budget import array_bytes, require

    sigma = sigma or drive.noise_std()
    chans = list(drive.channels)
    t = drive.t
    dt = float(np.median(np.diff(t)))
    h = float(step or dt / 4.0)
    speed = drive.speed
    L = float(np.max(np.asarray(vehicle.wheelbase)))
    event = L / speed
    # the front event must be in the record (the rear may fall after its end)
    s0 = t[0] - 0.5 * dt
    s_end = t[-1] - min(event, 1.0)
    n_shift = int(math.floor((s_end - s0) / h))
    if n_shift < 2:
        raise FitError(f"drive {drive.name!r}: {t[-1] - t[0]:.2f} s of data is too short to "
                       "contain a crossing of the bump")
    n_data = int(math.floor((t[-1] - t[0]) / h)) + 2
    n_model = n_data + n_shift - 1
    # model series (4 observed signals x 3 axes at most), splatted data, FFT work arrays
    require(array_bytes(n_model, 16) + array_bytes(n_data, 2 * len(chans) + 2)
            + array_bytes(2 * n_model, 6),
            f"bump location over {t[-1] - t[0]:.0f} s at a {1e3 * h:.3g} ms shift step "
            f"({n_shift} shifts; drive {drive.name!r})")
    feats = road.features
    bump_len = (feats[-1][1] - feats[0][0]) if feats else 0.0
    record = (t[-1] - s0) + T_REF + 0.1
    if needs_full_lead(effects) or not feats:
        duration = record
    else:
        # after the rear tyre has left the bump and the body has settled the response is
        # at rest: the model is held there (predict_channels), no long tail is simulated
        duration = min(record, T_REF + (L + bump_len) / (0.8 * speed) + SETTLE_TIME)
    resp = simulate_aligned(vehicle, road, [speed], max(duration, T_REF + 1.0), effects,
                            rate=sim_rate)[0]
    # model value at time tau after the arrival: f(tau_m), tau_m = tau0 + m h
    tau0 = (t[0] - s0) - (n_shift - 1) * h
    tau = tau0 + h * np.arange(n_model)
    f_all = predict_channels(resp, tau, {"t_bump": 0.0}, chans, effects, mount,
                             sensor=sensor)
    # data splatted on u_k = t0 + k h with linear-interpolation weights
    pos = (t - t[0]) / h
    k0 = np.minimum(np.floor(pos).astype(int), n_data - 2)
    w1 = pos - k0
    w0 = 1.0 - w1

    def splat(v):
        out = np.zeros(n_data)
        np.add.at(out, k0, w0 * v)
        np.add.at(out, k0 + 1, w1 * v)
        return out

    def corr(F, Y):  # C_j = sum_k Y_k F[k - j + n_shift - 1], j = 0..n_shift-1
        return scipy.signal.fftconvolve(F, Y[::-1], mode="valid")[::-1]

    ones = splat(np.ones(t.size))
    n = t.size
    gain = np.zeros(n_shift)
    corr_sum = np.zeros(n_shift)
    for c in chans:
        y = drive.channels[c] - drive.channels[c].mean()
        f = f_all[c]
        f_mean = f.mean()
        fc = f - f_mean  # conditioning: the regression is invariant to a constant in f
        sf = corr(fc, ones)
        sff = corr(fc * fc, ones)
        ym = corr(fc, splat(y))
        mm = np.maximum(sff - sf * sf / n, 0.0)
        scale_ok = mm > 1e-12 * max(float(np.max(mm)), 1e-300)
        g = np.where(scale_ok, ym ** 2 / np.where(scale_ok, mm, 1.0), 0.0)
        # only a positive gain is a physical match (a flipped sign is a different bump)
        g = np.where(ym > 0, g, 0.0)
        gain += g / sigma[c] ** 2
        corr_sum += np.where(scale_ok, ym / np.sqrt(np.where(scale_ok, mm, 1.0)
                                                    * (y @ y + 1e-300)), 0.0)
    grid = s0 + h * np.arange(n_shift)
    best = int(np.argmax(gain))
    stat = float(gain[best])
    corr_best = float(corr_sum[best] / len(chans))
    failed = []
    if stat < DETECTION_CHI2:
        failed.append(f"best chi-square gain {stat:.1f} < {DETECTION_CHI2:.0f}")
    if corr_best < DETECTION_CORRELATION:
        failed.append(f"correlation at the best alignment {corr_best:.2f} < "
                      f"{DETECTION_CORRELATION:.2f}")
    if failed:
        passed = []
        if stat >= DETECTION_CHI2:
            passed.append(f"chi-square gain {stat:.1f} passed")
        if corr_best >= DETECTION_CORRELATION:
            passed.append(f"correlation {corr_best:.2f} passed")
        raise AlignmentError(
            f"drive {drive.name!r} never crosses the bump: no alignment of the model with the "
            f"data beats noise ({' and '.join(failed)}"
            + (f"; {', '.join(passed)}" if passed else "") + "). Check the road in the "
            "scenario, the speed, or that the recording contains the bump.",
            statistic=stat, correlation=corr_best)
    return {"t_bump": float(grid[best]), "statistic": stat, "correlation": corr_best,
            "grid": grid, "gain": gain}


def _bias_free_chi(prob: FitProblem, R) -> np.ndarray:
    """(rows, drives) chi-square with each channel's mean removed (what free biases do)."""
    out = np.zeros((R.shape[0], len(prob.drives)))
    off = 0
    for di, d in enumerate(prob.drives):
        for _ in prob.channels[di]:
            seg = R[:, off:off + d.t.size]
            out[:, di] += np.sum((seg - seg.mean(axis=1, keepdims=True)) ** 2, axis=1)
            off += d.t.size
    return out


#: Arrival-time offsets (s) tried by :func:`profile_scan` around the constant-speed alignment.
PROFILE_OFFSETS = tuple(np.round(np.arange(-1.0, 0.301, 0.05), 3))


def profile_scan(prob: FitProblem, z0, say=None, offsets=PROFILE_OFFSETS):
    """Re-align the bump jointly with a speed-profile effect's first parameter.

    A constant-speed fit of a decelerating drive misplaces the bump by up to a
    second, beyond the ±0.3 s the local fit refines. For each of a few values of
    the effect's first fitted parameter and each arrival-time offset, one
    evaluation (biases removed); the best pair becomes the start and each
    drive's ``t_bump`` window is re-centred on its best arrival time. Only runs
    when an effect acts before the bump (:func:`needs_full_lead`).
    """
    z0 = np.array(z0, float)
    offsets = np.asarray(offsets, float)
    eff = [i for i, s in enumerate(prob.specs) if s.kind == "effect"]
    tbi = {s.drive: i for i, s in enumerate(prob.specs) if s.name == "t_bump"}
    if not (prob.full_lead and eff and tbi):
        return z0
    first = prob.specs[eff[0]]
    base = first.x0
    vals = sorted({min(max(f * base, first.lower), first.upper)
                   for f in (0.25, 0.5, 1.0, 1.5, 2.5, 4.0, 6.0)} - {0.0})
    rows, keys = [], []
    for v in vals:
        for o in offsets:
            z = z0.copy()
            z[eff[0]] = first.to_z(v)
            for i in tbi.values():
                z[i] = o / prob.specs[i].scale
            rows.append(z)
            keys.append((v, o))
    chi = _bias_free_chi(prob, prob.residuals_batch(np.array(rows))).reshape(len(vals),
                                                                             len(offsets), -1)
    best_o = chi.argmin(axis=1)  # (values, drives)
    total = np.take_along_axis(chi, best_o[:, None, :], axis=1)[:, 0, :].sum(axis=1)
    k = int(np.argmin(total))
    z0[eff[0]] = first.to_z(vals[k])
    for d, i in tbi.items():
        sp = prob.specs[i]
        tb = sp.x0 + float(offsets[best_o[k, d]])
        sp.x0, sp.lower, sp.upper = tb, tb - T_BUMP_HALF_WINDOW, tb + T_BUMP_HALF_WINDOW
        prob._fixed_tb[d] = tb
        z0[i] = 0.0
    if say:
        say(f"speed-profile scan: {first.name} = {vals[k]:g} {first.unit}, bump arrival "
            + ", ".join(f"{prob.specs[i].x0:.2f}" for i in tbi.values()) + " s")
    return z0


def coarse_start(prob: FitProblem, z0, factors=(0.25, 0.5, 1.0, 1.6, 2.5), max_rows=64):
    """Best start on a grid of effect-parameter values (biases removed per channel).

    Each effect parameter takes ``off + f (start - off)`` for ``f`` in
    ``factors`` (clipped to its bounds); the grid is the Cartesian product when
    it has at most ``max_rows`` points, else one parameter at a time. All
    points go through one :meth:`FitProblem.residuals_batch` call (batched
    simulations); per-channel means are removed before the chi-square, which
    is what free biases would do.
    """
    import itertools

    idx = [i for i, s in enumerate(prob.specs) if s.kind == "effect"]
    cands = []
    for i in idx:
        sp = prob.specs[i]
        eff = next(e for e in prob.effects if e.name == sp.name.split(".", 1)[0])
        pspec = effect_parameters(eff)[sp.name.split(".", 1)[1]]
        off = float(getattr(pspec, "off", 0.0))
        base = sp.x0 if sp.x0 != off else (off + 0.25 * (sp.upper - off)
                                           if math.isfinite(sp.upper) else off + 1.0)
        xs = sorted({min(max(off + f * (base - off), sp.lower), sp.upper) for f in factors})
        xs = [x for x in xs if (sp.transform != "log" or x > 0)]
        cands.append([sp.to_z(x) for x in xs])
    rows = []
    if np.prod([len(c) for c in cands]) <= max_rows:
        for combo in itertools.product(*cands):
            z = np.array(z0, float)
            z[idx] = combo
            rows.append(z)
    else:
        for j, i in enumerate(idx):
            for v in cands[j]:
                z = np.array(z0, float)
                z[i] = v
                rows.append(z)
    rows = np.clip(np.array(rows), prob.lower, prob.upper)
    R = prob.residuals_batch(rows)
    chi = _bias_free_chi(prob, R).sum(axis=1)  # per-channel means removed: free biases
    best = int(np.argmin(chi))
    return rows[best], float(np.sum(R[best] ** 2))


# -- result -------------------------------------------------------------------------------

@dataclass
class FitResult:
    """Outcome of :func:`calibrate` (``to_dict`` is JSON-able)."""

    names: list
    specs: list
    values: np.ndarray
    std_errors: np.ndarray
    correlation: np.ndarray
    vehicle: VehicleParams
    effects: list
    nuisance: list  # per drive: dict of nuisance values (t_bump, biases, ...)
    chi2: float
    dof: int
    s2: float
    noise: list  # per drive: channel -> std used for whitening
    warnings: list
    n_evaluations: int
    n_simulations: int
    elapsed_s: float
    message: str
    initial_chi2: float = float("nan")
    problem: FitProblem | None = field(default=None, repr=False)
    #: per drive: channel -> unweighted residual sum of squares (SI units squared)
    residual_ss: list = field(default_factory=list)
    n_samples: int = 0
    #: False when the evaluation budget ended first (the values are the best so far)
    converged: bool = True
    #: the budget of model evaluations (every simulated parameter set, Jacobian columns too)
    max_evaluations: int = 0
    #: per drive: channel -> fit % at the start and at the result
    fit_percent_initial: list = field(default_factory=list)
    fit_percent: list = field(default_factory=list)
    #: the calibrated :class:`halfcar.experiment.Experiment` when the fit started from one
    experiment: object = field(default=None, repr=False)

    @property
    def status(self) -> str:
        return "converged" if self.converged else "not converged"

    @property
    def n_parameters(self) -> int:
        return len(self.names)

    def bic(self) -> float:
        """Bayesian information criterion, comparable between fits of the same drives.

        Gaussian likelihood with one unknown noise variance per channel and
        drive (profiled out): ``sum_c n_c ln(SS_c / n_c) + k ln N`` with ``k`` the
        fitted parameters plus the channel variances. Unlike ``chi2`` it does
        not depend on the whitening weights, which each fit re-estimates.
        """
        terms, n_var = 0.0, 0
        for di, ss in enumerate(self.residual_ss):
            n = self.problem.drives[di].t.size if self.problem else self.n_samples
            for v in ss.values():
                terms += n * math.log(max(v, 1e-300) / n)
                n_var += 1
        return float(terms + (self.n_parameters + n_var) * math.log(max(self.n_samples, 1)))

    def aic(self) -> float:
        """Akaike information criterion on the same likelihood as :meth:`bic`."""
        k = self.n_parameters + sum(len(ss) for ss in self.residual_ss)
        return float(self.bic() - k * math.log(max(self.n_samples, 1)) + 2 * k)

    @property
    def estimates(self) -> dict:
        return {n: float(v) for n, v in zip(self.names, self.values, strict=True)}

    @property
    def errors(self) -> dict:
        return {n: float(v) for n, v in zip(self.names, self.std_errors, strict=True)}

    def to_dict(self) -> dict:
        params = []
        for s, v, se in zip(self.specs, self.values, self.std_errors, strict=True):
            params.append({
                "name": s.label, "kind": s.kind, "value": float(v), "std_error": float(se),
                "rel_std_error": float(se / abs(v)) if v != 0 else None,
                "initial": float(s.x0), "lower": float(s.lower), "upper": float(s.upper),
                "unit": s.unit, "drive": s.drive,
                "at_bound": bool(np.isclose(v, s.lower, rtol=1e-6, atol=1e-12)
                                 or np.isclose(v, s.upper, rtol=1e-6, atol=1e-12)),
            })
        return {
            "parameters": params,
            "correlation": {"names": list(self.names),
                            "matrix": np.round(self.correlation, 6).tolist()},
            "vehicle": self.vehicle.to_dict(),
            "effects": [{"name": e.name, "values": {k: effect_value(e, k)
                                                    for k in effect_parameters(e)}}
                        for e in self.effects],
            "nuisance": self.nuisance,
            "chi2": self.chi2, "initial_chi2": self.initial_chi2, "dof": self.dof,
            "reduced_chi2": self.s2, "noise_std": self.noise, "warnings": list(self.warnings),
            "n_evaluations": self.n_evaluations, "n_simulations": self.n_simulations,
            "max_evaluations": self.max_evaluations, "status": self.status,
            "converged": self.converged,
            "fit_percent_initial": self.fit_percent_initial, "fit_percent": self.fit_percent,
            "elapsed_s": self.elapsed_s, "message": self.message,
            "n_samples": self.n_samples, "residual_ss": self.residual_ss,
            "bic": self.bic(), "aic": self.aic(),
        }

    def predictions(self, drives=None) -> list[dict]:
        """Model channels at each drive's times with the fitted values."""
        prob = self.problem
        drives = prob.drives if drives is None else drives
        out = []
        for di, d in enumerate(drives):
            nuis = self.nuisance[di]
            speed = d.speed * nuis.get("speed_scale", 1.0)
            t_ref = prob.t_ref(di, nuis)
            resp = simulate_aligned(self.vehicle, prob.road, [speed], prob.durations[di],
                                    self.effects, rate=prob.sim_rate, t_ref=t_ref)[0]
            out.append(predict_channels(resp, d.t, nuis, list(d.channels), self.effects,
                                        prob.mount, t_ref, prob.sensor))
        return out


def _identifiability(specs, values, se, corr, jtj_cond, names) -> list[str]:
    warns = []
    for s, v, e in zip(specs, values, se, strict=True):
        if s.kind == "nuisance":
            continue
        if not np.isfinite(e):
            warns.append(f"{s.label}: not identifiable from these data (standard error "
                         "undefined: J^T J is singular in this direction)")
        elif v != 0 and e / abs(v) > 0.5:
            warns.append(f"{s.label}: poorly identified (standard error {100 * e / abs(v):.0f} % "
                         "of the value)")
        if np.isclose(v, s.lower, rtol=1e-6) or np.isclose(v, s.upper, rtol=1e-6):
            warns.append(f"{s.label}: estimate {v:g} {s.unit} sits on its bound "
                         f"[{s.lower:g}, {s.upper:g}]; its standard error is not meaningful")
    if jtj_cond > 1e12:
        warns.append(f"J^T J is near-singular (condition number {jtj_cond:.2g}): some "
                     "combination of parameters is not determined by the data")
    n = len(names)
    for i in range(n):
        for j in range(i + 1, n):
            if abs(corr[i, j]) > 0.95:
                warns.append(f"{names[i]} and {names[j]} are strongly correlated "
                             f"(corr {corr[i, j]:+.3f}): the data determine mainly a combination")
    return warns


def calibrate(drives, vehicle: VehicleParams, road: Road, parameters=("kfs", "krs", "bf", "br"),
              *, effects=(), nuisance=DEFAULT_NUISANCE, mount: ImuMount | None = None,
              bounds=None, t_bump0=None, max_evaluations: int = 2000, reweight: bool = True,
              sim_rate: float = SIM_RATE, progress=None, coarse: bool = True,
              sensor: SensorChain | None = None, nuisance0=None) -> FitResult:
    """Fit model parameters and nuisance terms to one or more drives.

    Parameters
    ----------
    drives : :class:`Drive` or list of them (raw IMU or estimator channels).
    vehicle : starting vehicle (parameters not fitted stay as given).
    road : the road (e.g. the bump) every drive crosses.
    parameters : model parameters to fit: Table 3 names or ``"effect.param"``.
    effects : active effect instances (:class:`halfcar.effects.Effect`).
    nuisance : nuisance terms per drive (``t_bump``, ``accel_bias``, ``gyro_bias``,
        ``speed_scale``, ``mount_pitch``, ``pitch_bias``).
    mount : IMU mount as known (default: at the CoG, level).
    bounds : name -> (lower, upper) physical bounds.
    t_bump0 : starting bump arrival times (default: found by :func:`locate_bump`).
    max_evaluations : budget of model evaluations (each simulated parameter set, the
        Jacobian's columns and the coarse searches included). When it is spent the
        best result so far is returned with ``converged=False`` and a warning.
    reweight : after a first fit, re-whiten each channel by its residual noise and refit
        (skipped when every drive states its noise, ``Drive.noise``).
    progress : optional callable taking a message string.
    coarse : before the local fit, try a small grid of effect-parameter values
        (0.25x .. 2.5x of the start about the effect's off value, one batched
        evaluation) and start from the best; guards against the local minima of
        effects with thresholds or speed profiles.

    Raises
    ------
    FitError
        When the drive never crosses the bump or the fit cannot start.
    """
    t_start = time.perf_counter()
    drives = [drives] if isinstance(drives, Drive) else list(drives)
    say = progress or (lambda msg: None)
    prob = FitProblem(drives, vehicle, road, parameters, effects, nuisance, mount, bounds,
                      t_bump0, sim_rate, sensor=sensor, nuisance0=nuisance0)
    say(f"bump arrival located at {', '.join(f'{t:.2f}' for t in prob._fixed_tb)} s; fitting "
        f"{len(prob.specs)} unknowns to {sum(d.t.size for d in drives)} samples")
    z = prob.z0
    r0 = prob.residuals(z)
    initial_chi2 = float(r0 @ r0)
    fit_before = _fit_percents(prob, r0)
    budget = int(max_evaluations)
    p_all = len(prob.specs)
    reserve = p_all + 1  # the final residual and Jacobian, for the standard errors
    if coarse and any(s.kind == "effect" for s in prob.specs):
        z = profile_scan(prob, z, say)
        z, chi_best = coarse_start(prob, z)
        if chi_best < initial_chi2:
            say(f"coarse search over effect parameters: start chi-square {chi_best:.1f} "
                f"(was {initial_chi2:.1f})")
    cache = {}
    best = {"chi2": initial_chi2, "z": np.array(prob.z0)}

    class _Spent(Exception):
        pass

    def fun(zz):
        if prob.n_evaluations + 1 > budget - reserve:
            raise _Spent
        r = prob.residuals(zz)
        cache["z"], cache["r"] = np.array(zz), r
        c2 = float(r @ r)
        if np.isfinite(c2) and c2 < best["chi2"]:
            best["chi2"], best["z"] = c2, np.array(zz)
        return r

    def jac(zz):
        f0 = cache["r"] if "z" in cache and np.array_equal(cache["z"], zz) else None
        if prob.n_evaluations + p_all + (f0 is None) > budget - reserve:
            raise _Spent
        cache["iterations"] = cache.get("iterations", 0) + 1
        if f0 is not None and progress is not None:
            say(f"  iteration {cache['iterations']}: chi-square {float(f0 @ f0):.1f}")
        return prob.jacobian(zz, f0)

    # a noise the user stated is kept; otherwise it is re-estimated after a first fit
    known = all(d.noise and all(c in d.noise for c in d.channels) for d in drives)
    rounds = 2 if reweight and not known else 1
    converged, res = True, None
    message = ""
    for rnd in range(rounds):
        best["chi2"], best["z"] = math.inf, np.array(z)
        try:
            res = scipy.optimize.least_squares(
                fun, z, jac=jac, bounds=(prob.lower, prob.upper), method="trf",
                x_scale=1.0, ftol=1e-7, xtol=1e-6, gtol=1e-8, max_nfev=10 * budget + 10)
        except _Spent:
            converged, res = False, None
            z = best["z"]
            message = (f"not converged: the budget of {budget} model evaluations is spent "
                       f"(fit.max_evaluations); this is the best-so-far result")
            say(message)
            break
        except ValueError as exc:
            raise FitError(f"least squares could not start: {exc}") from None
        if not np.all(np.isfinite(res.fun)):
            raise FitError("the model gave non-finite values during the fit; check the bounds "
                           "and the starting values")
        if res.status <= 0:
            converged = False
            message = f"not converged: {res.message.strip()}; this is the best-so-far result"
        else:
            message = res.message
        z = res.x
        say(f"round {rnd + 1}: chi-square {2 * res.cost:.1f} after {res.nfev} evaluations")
        if rnd + 1 < rounds:
            # re-whiten each channel of each drive by its residual RMS (model error + noise)
            r = res.fun
            new, off = [], 0
            for di, d in enumerate(drives):
                sig = {}
                for c in prob.channels[di]:
                    n = d.t.size
                    rc = r[off:off + n] * prob.sigma[di][c]
                    off += n
                    # robust white-noise level of the residual: a smooth model error
                    # barely enters first differences, so a misfit stays visible in chi2
                    dr = np.diff(rc)
                    mad = 1.4826 * np.median(np.abs(dr - np.median(dr))) / math.sqrt(2)
                    rms = float(np.sqrt(np.mean(rc ** 2)))
                    # the RMS when the residual looks like noise (efficient), else the MAD
                    sig[c] = float(max(rms if rms < 1.5 * mad else mad, 1e-9))
                new.append(sig)
            ratio = [new[di][c] / prob.sigma[di][c] for di in range(len(drives))
                     for c in prob.channels[di]]
            prob.set_sigma(new)
            if all(0.8 < q < 1.25 for q in ratio):
                break  # weights barely change: rescale instead of refitting

    # least_squares returns the Jacobian at its solution; re-evaluate after a re-whitening
    r = prob.residuals(z)
    if res is not None and np.array_equal(r, res.fun):
        J = res.jac
    else:
        J = prob.jacobian(z, r)
    n, p = J.shape
    chi2 = float(r @ r)
    dof = max(n - p, 1)
    s2 = chi2 / dof
    # Scale columns before inverting: the scaled space is already O(1), this guards the rest.
    col = np.linalg.norm(J, axis=0)
    col = np.where(col > 0, col, 1.0)
    Jn = J / col
    JtJ = Jn.T @ Jn
    sv = np.linalg.svd(Jn, compute_uv=False)
    cond = float((sv[0] / sv[-1]) ** 2) if sv[-1] > 0 else float("inf")
    cov_n = np.linalg.pinv(JtJ, rcond=1e-14) * s2
    cov_z = cov_n / np.outer(col, col)
    se_z = np.sqrt(np.clip(np.diag(cov_z), 0, None))
    if cond == float("inf"):
        se_z = np.where(np.linalg.norm(J, axis=0) > 0, se_z, np.inf)
    with np.errstate(invalid="ignore", divide="ignore"):
        d = np.sqrt(np.diag(cov_z))
        corr = cov_z / np.outer(d, d)
    corr = np.nan_to_num(corr)
    values = np.array([float(s.to_x(zi)) for s, zi in zip(prob.specs, z, strict=True)])
    se = np.array([float(s.dx_dz(zi)) * e for s, zi, e in zip(prob.specs, z, se_z, strict=True)])
    veh, effs, nuis = prob.unpack(z)
    warns = _identifiability(prob.specs, values, se, corr, cond, prob.names)
    if s2 > 4.0:
        warns.append(f"reduced chi-square {s2:.2f} >> 1: the residual is larger than the noise "
                     "the channels were whitened by")
    if not converged:
        warns.insert(0, f"{message}: raise fit.max_evaluations (now {budget}) to go on")
    return FitResult(names=prob.names, specs=prob.specs, values=values, std_errors=se,
                     correlation=corr, vehicle=veh, effects=effs, nuisance=nuis, chi2=chi2,
                     dof=dof, s2=s2, noise=prob.sigma, warnings=warns,
                     n_evaluations=prob.n_evaluations, n_simulations=prob.n_simulations,
                     elapsed_s=time.perf_counter() - t_start, message=message,
                     initial_chi2=initial_chi2, problem=prob,
                     residual_ss=_residual_ss(prob, r), n_samples=int(r.size),
                     converged=converged, max_evaluations=budget,
                     fit_percent_initial=fit_before, fit_percent=_fit_percents(prob, r))


def _fit_percents(prob: FitProblem, r) -> list:
    """Per drive: channel -> fit % (MATLAB compare) of the model behind residual ``r``."""
    out, off = [], 0
    for di, d in enumerate(prob.drives):
        fp = {}
        for c in prob.channels[di]:
            e = r[off:off + d.t.size] * prob.sigma[di][c]
            off += d.t.size
            y = d.channels[c]
            den = float(np.linalg.norm(y - y.mean()))
            fp[c] = float(100.0 * (1.0 - np.linalg.norm(e) / den)) if den > 0 else float("nan")
        out.append(fp)
    return out


def _residual_ss(prob: FitProblem, r) -> list:
    out, off = [], 0
    for di, d in enumerate(prob.drives):
        ss = {}
        for c in prob.channels[di]:
            seg = r[off:off + d.t.size] * prob.sigma[di][c]
            ss[c] = float(seg @ seg)
            off += d.t.size
        out.append(ss)
    return out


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


def calibrate_scenario(drives, scenario: Scenario, *, parameters=None, effects=None,
                       max_evaluations=None, progress=None) -> FitResult:
    """:func:`calibrate` with everything taken from a :class:`~halfcar.scenario.Scenario`
    (``fit.window``, ``fit.channels``, ``fit.bounds``, ``imu.mount``, ``imu.sensor``)."""
    from .effects_loader import build_effects

    effs = build_effects(scenario) if effects is None else list(effects)
    drives, used = scenario_drives(drives, scenario)
    for line in used:
        (progress or (lambda m: None))(f"using {line}")
    params = scenario.fit.parameters if parameters is None else parameters
    for p in params:
        if p not in PARAM_NAMES and "." not in p:
            raise FitError(f"unknown fit parameter {p!r}; known: {list(PARAM_NAMES)} or "
                           "'effect.param'")
    return calibrate(drives, scenario.vehicle, scenario.road, list(params), effects=effs,
                     nuisance=scenario.fit.nuisance, mount=scenario.imu.mount,
                     bounds=scenario.fit.bounds,
                     max_evaluations=max_evaluations or scenario.fit.max_evaluations,
                     progress=progress, sensor=scenario.imu.sensor)


def simulate_drive(vehicle: VehicleParams, road: Road, speed: float, effects=(), *,
                   mount: ImuMount | None = None, rate: float = 10.0, noise=None,
                   t_bump: float = 2.0, duration: float = 10.0, seed: int | None = 0,
                   frame_id: str = "imu_link", sensor: SensorChain | None = None,
                   sim_rate: float = 1000.0) -> ImuSeries:
    """A synthetic measured drive: what the IMU reports when the front tyre meets the bump at
    ``t_bump`` (s on the recording's clock), with the same forward model the fit uses.

    ``noise`` is an :class:`~halfcar.imu.ImuNoise` (default: none); ``sensor`` the IMU's
    signal chain (:class:`~halfcar.sensor.SensorChain`: low-pass at ``sim_rate``, stamp
    latency, scale and biases; default: ideal point sampling). With no effect and an ideal
    sensor this equals :func:`halfcar.imu.synthesize_imu` of :func:`halfcar.solver.simulate`.
    """
    from .imu import ImuNoise

    mount = mount or ImuMount()
    noise = noise or ImuNoise()
    rng = np.random.default_rng(seed)
    # the simulation starts with the recording when an effect acts before the bump
    t_ref = t_bump if needs_full_lead(effects) else T_REF
    sensor = sensor or IDEAL_SENSOR
    resp = simulate_aligned(vehicle, road, [speed], max(duration - t_bump, 0.0) + t_ref + 0.1,
                            effects, rate=sim_rate, t_ref=t_ref)[0]
    ts = np.arange(0.0, duration + 1e-12, 1.0 / rate)
    if noise.jitter_std:
        ts = np.sort(np.clip(ts + rng.normal(0.0, noise.jitter_std, ts.shape), 0.0, duration))
    ts = ts[rng.random(ts.shape) >= noise.drop_probability]
    if sensor.ideal:
        obs = nonlinear.observe(resp, ts - t_bump + t_ref, effects, mount)
        acc0, gyr0 = obs["accel"], obs["gyro"]
    else:
        from .sensor import sense

        fine = nonlinear.observe(resp, resp.t, effects, mount)
        acc0, gyr0, _ = sense(resp.t, fine["accel"], fine["gyro"], ts - t_bump + t_ref, sensor)
    acc = acc0 + np.asarray(noise.accel_bias) + rng.normal(0, noise.accel_std, acc0.shape)
    gyr = gyr0 + np.asarray(noise.gyro_bias) + rng.normal(0, noise.gyro_std, gyr0.shape)
    return ImuSeries(ts, acc, gyr, None, frame_id,
                     meta={"rate": rate, "mount": mount, "noise": noise, "t_bump": t_bump,
                           "speed": speed, "sensor": sensor})


__all__ = ["ESTIMATE_CHANNELS", "Drive", "FitError", "FitProblem", "FitResult", "ParamSpec",
           "calibrate", "calibrate_scenario", "drive_from_estimate", "drive_from_estimate_series",
           "drive_from_imu",
           "locate_bump", "predict_channels", "simulate_aligned", "simulate_drive"]
