"""Calibrate the half-car model to measured drives by bounded, whitened least squares.

The measurement is either the raw IMU (accel x/z and gyro y, default) pushed
through the IMU model :func:`halfcar.sim.effects_sim.observe`, or an estimator's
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

The pieces live in modules below this one, each a concept:
:mod:`halfcar.calibration.measured_drive` (the drive: samples, channels, what was repaired),
:mod:`halfcar.calibration.alignment` (the model side: aligned simulation, sensor prediction,
bump location), :mod:`halfcar.calibration.problem` (the scaled least-squares problem) and
:mod:`halfcar.calibration.road_shape` (the pieces of a fit whose road shape is unknown).
This module is the calibration; import each name from the module that defines it.
"""


from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import scipy.optimize

from halfcar.calibration.alignment import (
    SIM_RATE,
    effect_parameters,
    effect_value,
    predict_channels,
    simulate_aligned,
)
from halfcar.calibration.criterion import gaussian_bic
from halfcar.calibration.measured_drive import (
    Drive,
    FitError,
    noise_limited_fit_percent,
)
from halfcar.calibration.problem import (
    FitProblem,
    coarse_start,
    profile_scan,
    t_bump_scan,
)
from halfcar.calibration.road_shape import (
    PRUNE_FACTOR,
    PRUNED_EVALUATIONS,
    RoadShapeResult,
    _height_scan,
    _start_for,
)
from halfcar.common.blas import single_threaded
from halfcar.io.scenario import DEFAULT_NUISANCE
from halfcar.roads.profiles import FAMILIES, Road, UnknownRoad
from halfcar.sim.imu import ImuMount
from halfcar.sim.sensor_chain import SensorChain
from halfcar.vehicle.params import VehicleParams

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
    #: the calibrated :class:`halfcar.loop.experiment.Experiment` when the fit started from one
    experiment: object = field(default=None, repr=False)
    #: the road of the fit: the given one, or the fitted one when its shape was unknown
    road: Road | None = None
    #: :class:`halfcar.calibration.road_shape.RoadShapeResult` when the road's shape family was
    #: chosen
    road_shape: object = field(default=None, repr=False)
    #: the fit vector (scaled space) of the result, for :meth:`FitProblem.raw_residuals`
    problem_z: np.ndarray | None = field(default=None, repr=False)
    #: per drive: channel -> :class:`halfcar.calibration.noise_model.ARNoise` the residual was
    #: whitened by
    noise_model: list = field(default_factory=list)
    #: per drive: channel -> sum of squared innovations (SI units squared) of the channels
    #: whitened by a noise model (their likelihood in :meth:`bic`)
    innovation_ss: list = field(default_factory=list)

    @property
    def status(self) -> str:
        """``"converged"`` or ``"not converged"`` (the solver's own test)."""
        return "converged" if self.converged else "not converged"

    @property
    def n_parameters(self) -> int:
        """How many coordinates were fitted (physical parameters and nuisance terms)."""
        return len(self.names)

    def bic(self) -> float:
        """Bayesian information criterion, comparable between fits of the same drives.

        Gaussian likelihood with one unknown noise variance per channel and
        drive (profiled out): ``sum_c n_c ln(SS_c / n_c) + k ln N`` with ``k`` the
        fitted parameters plus the channel variances. A channel whitened by a coloured
        noise model (:mod:`halfcar.calibration.noise_model`, fixed during the fit) enters by the sum
        of
        its squared innovations instead. Unlike ``chi2`` it does
        not depend on the whitening weights, which each fit re-estimates.
        """
        terms = []
        for di, ss in enumerate(self.residual_ss):
            n = self.problem.drives[di].t.size if self.problem else self.n_samples
            # a channel of coloured noise: the AR likelihood, through its innovations
            inn = self.innovation_ss[di] if di < len(self.innovation_ss) else {}
            terms += [(n, inn.get(c, v)) for c, v in ss.items()]
        return gaussian_bic(terms, self.n_parameters + len(terms), max(self.n_samples, 1))

    def aic(self) -> float:
        """Akaike information criterion on the same likelihood as :meth:`bic`."""
        k = self.n_parameters + sum(len(ss) for ss in self.residual_ss)
        return float(self.bic() - k * math.log(max(self.n_samples, 1)) + 2 * k)

    @property
    def estimates(self) -> dict:
        """Fitted value of each coordinate by label, in SI units."""
        return {n: float(v) for n, v in zip(self.names, self.values, strict=True)}

    @property
    def errors(self) -> dict:
        """Standard error of each coordinate by label, in SI units."""
        return {n: float(v) for n, v in zip(self.names, self.std_errors, strict=True)}

    def trust(self) -> dict:
        """How far these drives pin the result down (see :func:`fit_trust`)."""
        return fit_trust(self)

    def to_dict(self) -> dict:
        """The fit for JSON: each parameter with value, standard error and bounds, the
        chi-square, fit % and the trust statement."""
        params = []
        for s, v, se in zip(self.specs, self.values, self.std_errors, strict=True):
            params.append({
                "name": s.label, "kind": s.kind, "value": float(v), "std_error": float(se),
                "rel_std_error": float(se / abs(v)) if v != 0 else None,
                "initial": float(s.x0), "lower": float(s.lower), "upper": float(s.upper),
                "unit": s.unit, "drive": s.drive,
                "at_bound": _at_bound(float(v), s),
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
            "trust": self.trust(),
            "bic": self.bic(), "aic": self.aic(),
            "road": self.road.to_dict() if self.road is not None else None,
            "noise_model": [{c: m.to_dict() for c, m in nm.items()} for nm in self.noise_model],
            **({"road_shape": self.road_shape.to_dict()} if self.road_shape is not None
               else {}),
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
            road = self.road if self.road is not None else prob.road
            effs = list(self.effects) + prob.extra_effects[di]
            resp = simulate_aligned(self.vehicle, road, [speed], prob.durations[di],
                                    effs, rate=prob.sim_rate, t_ref=t_ref)[0]
            out.append(predict_channels(resp, d.t, nuis, list(d.channels), effs,
                                        prob.mount, t_ref, prob.sensor))
        return out


#: Below this fit % (on any channel of any drive) the model explains too little of the drive
#: for its parameters to be believed.
LOW_FIT_PERCENT = 50.0
#: ... unless the channel is that noisy: within this many points of its noise-limited fit %
#: (:func:`halfcar.calibration.measured_drive.noise_limited_fit_percent`) the model explains all
#: there is.
NOISE_MARGIN = 15.0
#: A physical parameter whose standard error exceeds this fraction of its value is not pinned.
LOOSE_REL_ERROR = 0.5


def unexplained(fit, noise_limit) -> bool:
    """True when a channel's fit % is below :data:`LOW_FIT_PERCENT` and more than
    :data:`NOISE_MARGIN` below its noise limit (a noisy channel fitted to its noise is not a
    failure of the model; NaN fit % counts as unexplained)."""
    if not fit >= LOW_FIT_PERCENT:
        return not (math.isfinite(noise_limit) and fit >= noise_limit - NOISE_MARGIN)
    return False


#: A value within this share of its range (in the fit's coordinate) of a bound is on it: the
#: trust-region solver stops just inside an active bound.
AT_BOUND_SHARE = 5e-3


def _at_bound(v, s) -> bool:
    # relative to the width in the fit's own coordinate (log parameters: a ratio)
    if s.transform == "log" and s.lower > 0 and v > 0:
        w = math.log(s.upper / s.lower)
        return min(math.log(v / s.lower), math.log(s.upper / v)) <= AT_BOUND_SHARE * w
    w = s.upper - s.lower
    return min(v - s.lower, s.upper - v) <= AT_BOUND_SHARE * w


def fit_trust(res) -> dict:
    """Whether a fit's drives pin its parameters down, in numbers and one plain sentence.

    ``level`` is ``"low"`` when any channel's fit % is below :data:`LOW_FIT_PERCENT` (and
    not at its noise limit: :func:`unexplained`), a
    physical parameter's standard error exceeds :data:`LOOSE_REL_ERROR` of its value (or is
    undefined), or any fitted value (a nuisance term such as ``sensor_cutoff`` included)
    sits on its bound; else ``"ok"``. ``unpinned`` names the physical parameters not pinned
    down, ``at_bound`` every value on a bound, ``low_fit`` the ``(drive, channel, fit %)``
    below the limit, ``statement`` says it all in one sentence.
    """
    unpinned, at_bound = {}, []
    for s, v, e in zip(res.specs, res.values, res.std_errors, strict=True):
        v, e = float(v), float(e)
        if _at_bound(v, s):
            side = "lower" if abs(v - s.lower) <= abs(v - s.upper) else "upper"
            at_bound.append({"name": s.label, "value": v, "bound": float(getattr(s, side)),
                             "side": side, "unit": s.unit})
        if s.kind == "nuisance":
            continue
        if not math.isfinite(e):
            unpinned[s.label] = None
        elif v != 0 and e / abs(v) > LOOSE_REL_ERROR:
            unpinned[s.label] = float(e / abs(v))
    drives = res.problem.drives if res.problem is not None else None
    low_fit = []
    for di, fp in enumerate(res.fit_percent):
        for c, f in fp.items():
            lim = float("nan")
            if drives is not None and di < len(res.noise) and c in res.noise[di]:
                lim = noise_limited_fit_percent(drives[di].channels[c], res.noise[di][c])
            if unexplained(f, lim):
                low_fit.append((drives[di].name if drives else str(di), c, float(f), lim))
    parts = []
    if low_fit:
        parts.append("the model explains little of the drive (fit % " + ", ".join(
            f"{c} {f:.0f}" + (f" (noise limit {lim:.0f})" if math.isfinite(lim) else "")
            for _, c, f, lim in low_fit) + f"; < {LOW_FIT_PERCENT:.0f})")
    if unpinned:
        parts.append("the drive does not pin down " + ", ".join(
            f"{n} (standard error " + ("undefined" if r is None else f"{100 * r:.0f} %") + ")"
            for n, r in unpinned.items()))
    if at_bound:
        parts.append(", ".join(f"{b['name']} = {b['value']:.4g} {b['unit']}".rstrip()
                               + f" sits on its {b['side']} bound" for b in at_bound))
    level = "low" if parts else "ok"
    statement = ("LOW TRUST: " + "; ".join(parts) + ": do not take these values as "
                 "the car's") if parts else "trust: every parameter pinned down " \
        f"(standard errors <= {100 * LOOSE_REL_ERROR:.0f} %), no value on a bound, every " \
        f"channel fitted to >= {LOW_FIT_PERCENT:.0f} % or to its noise"
    return {"level": level, "statement": statement, "unpinned": unpinned,
            "at_bound": at_bound, "low_fit": [list(x) for x in low_fit]}


def _identifiability(specs, values, se, corr, jtj_cond, names) -> list[str]:
    warns = []
    for s, v, e in zip(specs, values, se, strict=True):
        if s.kind == "nuisance":
            if _at_bound(v, s):  # e.g. a fitted sensor cutoff on its 2 Hz floor
                warns.append(f"{s.label}: estimate {v:g} {s.unit} sits on its bound "
                             f"[{s.lower:g}, {s.upper:g}]: the drive does not determine it")
            continue
        if not np.isfinite(e):
            warns.append(f"{s.label}: not identifiable from these data (standard error "
                         "undefined: J^T J is singular in this direction)")
        elif v != 0 and e / abs(v) > 0.5:
            warns.append(f"{s.label}: poorly identified (standard error {100 * e / abs(v):.0f} % "
                         "of the value)")
        if _at_bound(v, s):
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


@dataclass(frozen=True)
class CalibrationOptions:
    """How :func:`calibrate` fits (every keyword of :func:`calibrate` but the drives, the
    vehicle, the road and the parameters). ``replace(**changes)`` gives a changed copy."""

    effects: tuple = ()
    nuisance: tuple = DEFAULT_NUISANCE
    mount: ImuMount | None = None
    bounds: dict | None = None
    t_bump0: list | None = None
    max_evaluations: int = 2000
    reweight: bool = True
    sim_rate: float = SIM_RATE
    progress: object = None
    coarse: bool = True
    sensor: SensorChain | None = None
    nuisance0: list | None = None
    noise: str = "white"

    def replace(self, **changes) -> CalibrationOptions:
        """A copy with ``changes``; an unknown option name is a TypeError naming it."""
        from dataclasses import fields, replace

        known = {f.name for f in fields(self)}
        bad = sorted(set(changes) - known)
        if bad:
            raise TypeError(f"calibrate() got unexpected keyword argument(s) {bad}; known: "
                            f"{sorted(known)}")
        return replace(self, **changes)

    def say(self, msg: str) -> None:
        """Hand a progress line to ``progress`` (if one was given)."""
        if self.progress is not None:
            self.progress(msg)


@single_threaded
def calibrate(drives, vehicle: VehicleParams, road, parameters=("kfs", "krs", "bf", "br"),
              *, options: CalibrationOptions | None = None, **keywords) -> FitResult:
    """Fit model parameters and nuisance terms to one or more drives.

    Parameters
    ----------
    drives : :class:`Drive` or list of them (raw IMU or estimator channels).
    vehicle : starting vehicle (parameters not fitted stay as given).
    road : the road (e.g. the bump) every drive crosses; a
        :class:`halfcar.roads.profiles.RoadModel` fits its height and length too, and an
        :class:`halfcar.roads.profiles.UnknownRoad` (scenario ``road: {type: unknown}``) also its
        shape family, chosen by BIC (:func:`halfcar.calibration.fit.fit_road_shape`; the result's
        ``road_shape`` holds every family's chi-square and BIC).
    parameters : model parameters to fit: Table 3 names or ``"effect.param"``.
    options : a :class:`CalibrationOptions`; any keyword below overrides its field.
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
    sim_rate, sensor, nuisance0 : the simulation rate, the IMU's sensor chain when known,
        and starting nuisance values per drive (e.g. an earlier fit's).
    noise : ``"white"`` (default): each channel's residual is weighted by one noise std
        (or by the drive's own ``noise_model`` where it has one); ``"coloured"``: a
        first white fit, then an AR noise model of each channel's residual on the quiet
        stretches away from the bump (:func:`halfcar.calibration.noise_model.coloured_drives`: a
        rough road's background), and the fit again whitened by it. The result's
        ``noise_model`` holds the models.

    Steps: :func:`_calibrate_coloured` (coloured noise) or the road-shape search (unknown
    road) wrap the white fit, which is :func:`_start` (coarse scans), :func:`_solve` (the
    bounded least squares, re-whitened once) and :func:`_result` (uncertainties, warnings).

    Raises
    ------
    FitError
        When the drive never crosses the bump or the fit cannot start.
    """
    from halfcar.roads.profiles import UnknownRoad

    opts = (options or CalibrationOptions()).replace(**keywords)
    if opts.noise not in ("white", "coloured"):
        raise FitError(f"noise must be 'white' or 'coloured'; got {opts.noise!r}")
    if opts.noise == "coloured" and not isinstance(road, UnknownRoad):
        return _calibrate_coloured(drives, vehicle, road, parameters, opts)
    if isinstance(road, UnknownRoad):
        # the shape is unknown: fit every family, keep the one of least BIC (fit_road_shape)
        kw = {k: getattr(opts, k) for k in ("effects", "nuisance", "mount", "bounds",
                                             "max_evaluations", "reweight", "sim_rate",
                                             "progress", "coarse", "sensor", "nuisance0",
                                             "noise")}
        return fit_road_shape(drives, vehicle, road, parameters, **kw).best
    return _calibrate_white(drives, vehicle, road, parameters, opts)


def _calibrate_coloured(drives, vehicle, road, parameters, opts: CalibrationOptions):
    """A white fit, AR noise models of its residual, the fit again whitened by them."""
    from halfcar.calibration.noise_model import coloured_drives
    from halfcar.roads.profiles import RoadModel

    white = opts.replace(noise="white")
    first = calibrate(drives, vehicle, road, parameters, options=white)
    coloured = coloured_drives(first)
    opts.say("coloured noise: AR orders " + "; ".join(
        ", ".join(f"{c} {m.order}" for c, m in d.noise_model.items())
        for d in coloured) + "; fitting again whitened by them")
    if isinstance(road, RoadModel):  # its shape from the first fit
        road = road.with_start(**{k.split(".", 1)[1]: v for k, v in
                                  first.estimates.items() if k.startswith("road.")})
    res = calibrate(coloured, vehicle, road, parameters, options=white.replace(
        t_bump0=[n["t_bump"] for n in first.nuisance], nuisance0=first.nuisance))
    res.n_evaluations += first.n_evaluations
    res.initial_chi2 = first.initial_chi2
    return res


def _calibrate_white(drives, vehicle, road, parameters, opts: CalibrationOptions):
    """The white-noise fit: the problem, its start, the solve and the result."""
    t_start = time.perf_counter()
    drives = [drives] if isinstance(drives, Drive) else list(drives)
    prob = FitProblem(drives, vehicle, road, parameters, opts.effects, opts.nuisance,
                      opts.mount, opts.bounds, opts.t_bump0, opts.sim_rate, sensor=opts.sensor,
                      nuisance0=opts.nuisance0)
    opts.say(f"bump arrival located at {', '.join(f'{t:.2f}' for t in prob._fixed_tb)} s; "
             f"fitting {len(prob.specs)} unknowns to {sum(d.t.size for d in drives)} samples")
    r0 = prob.residuals(prob.z0)
    initial_chi2 = float(r0 @ r0)
    fit_before = _fit_percents(prob, r0)
    z = _start(prob, road, opts, initial_chi2)
    z, res, converged, message = _solve(prob, z, opts, initial_chi2)
    out = _result(prob, z, res, converged, message, int(opts.max_evaluations))
    out.elapsed_s = time.perf_counter() - t_start
    out.initial_chi2 = initial_chi2
    out.fit_percent_initial = fit_before
    return out


def _start(prob: FitProblem, road, opts: CalibrationOptions, initial_chi2: float):
    """The local fit's start: coarse scans over effect parameters, road height, bump arrival."""
    from halfcar.roads.profiles import RoadModel

    z = prob.z0
    if opts.coarse and any(s.kind == "effect" for s in prob.specs):
        z = profile_scan(prob, z, opts.say)
        z, chi_best = coarse_start(prob, z)
        if chi_best < initial_chi2:
            opts.say(f"coarse search over effect parameters: start chi-square {chi_best:.1f} "
                     f"(was {initial_chi2:.1f})")
    if isinstance(road, RoadModel) and "height" in road.names:
        z = _height_scan(prob, z)
    if any(prob.noise_models):
        z = t_bump_scan(prob, z)
    profiled = {di for di, d in enumerate(prob.drives) if d.speed_profile is not None}
    if profiled and opts.nuisance0 is None:
        # located at constant speed (here or by the caller): refined on a fine grid with the
        # measured speed; a warm start (nuisance0, an earlier fit's) is kept
        z = t_bump_scan(prob, z, n=81, half=0.1, drives=profiled)
    return z


def _solve(prob: FitProblem, z, opts: CalibrationOptions, initial_chi2: float):
    """Bounded trust-region least squares within the evaluation budget; re-whitened once.

    Returns ``(z, scipy result or None, converged, message)``.
    """
    say = opts.say
    budget = int(opts.max_evaluations)
    p_all = len(prob.specs)
    reserve = p_all + 1  # the final residual and Jacobian, for the standard errors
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
        if f0 is not None and opts.progress is not None:
            say(f"  iteration {cache['iterations']}: chi-square {float(f0 @ f0):.1f}")
        return prob.jacobian(zz, f0)

    # a noise the user stated is kept; otherwise it is re-estimated after a first fit
    known = all(all(c in (d.noise or {}) or c in (d.noise_model or {}) for c in d.channels)
                for d in prob.drives)
    rounds = 2 if opts.reweight and not known else 1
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
        if rnd + 1 < rounds and not _rewhiten(prob, res.fun):
            break  # weights barely change: rescale instead of refitting
    return z, res, converged, message


def _rewhiten(prob: FitProblem, fun) -> bool:
    """Re-whiten each channel of each drive by its residual's noise level; False when the
    weights barely change (no refit needed)."""
    raw = prob.unwhiten(fun)
    new = []
    for di in range(len(prob.drives)):
        sig = {}
        for c in prob.channels[di]:
            if c in prob.noise_models[di]:
                sig[c] = prob.sigma[di][c]  # whitened by its noise model instead
                continue
            rc = raw[di][c]
            # robust white-noise level of the residual: a smooth model error
            # barely enters first differences, so a misfit stays visible in chi2
            dr = np.diff(rc)
            mad = 1.4826 * np.median(np.abs(dr - np.median(dr))) / math.sqrt(2)
            rms = float(np.sqrt(np.mean(rc ** 2)))
            # the RMS when the residual looks like noise (efficient), else the MAD
            sig[c] = float(max(rms if rms < 1.5 * mad else mad, 1e-9))
        new.append(sig)
    ratio = [new[di][c] / prob.sigma[di][c] for di in range(len(prob.drives))
             for c in prob.channels[di]]
    prob.set_sigma(new)
    return not all(0.8 < q < 1.25 for q in ratio)


def _result(prob: FitProblem, z, res, converged: bool, message: str, budget: int) -> FitResult:
    """The fit at ``z``: standard errors from ``s^2 (J^T J)^-1``, correlations, warnings."""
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
                     elapsed_s=0.0, message=message, problem=prob,
                     residual_ss=_residual_ss(prob, r), n_samples=int(r.size),
                     converged=converged, max_evaluations=budget,
                     fit_percent=_fit_percents(prob, r),
                     road=prob.road_at(z), problem_z=np.array(z),
                     noise_model=[dict(m) for m in prob.noise_models],
                     innovation_ss=_innovation_ss(prob, r))


def _fit_percents(prob: FitProblem, r) -> list:
    """Per drive: channel -> fit % (MATLAB compare) of the model behind residual ``r``."""
    out = []
    raw = prob.unwhiten(r)
    for di, d in enumerate(prob.drives):
        fp = {}
        for c in prob.channels[di]:
            e = raw[di][c]
            y = d.channels[c]
            den = float(np.linalg.norm(y - y.mean()))
            fp[c] = float(100.0 * (1.0 - np.linalg.norm(e) / den)) if den > 0 else float("nan")
        out.append(fp)
    return out


def _innovation_ss(prob: FitProblem, r) -> list:
    out, off = [], 0
    for di, d in enumerate(prob.drives):
        ss = {}
        for c in prob.channels[di]:
            nm = prob.noise_models[di].get(c)
            if nm is not None:
                seg = np.asarray(r[off:off + d.t.size]) * nm.sigma
                ss[c] = float(seg @ seg)
            off += d.t.size
        out.append(ss)
    return out


def _residual_ss(prob: FitProblem, r) -> list:
    return [{c: float(seg @ seg) for c, seg in raw.items()} for raw in prob.unwhiten(r)]


__all__ = ["CalibrationOptions", "FitResult", "calibrate", "fit_road_shape", "fit_trust",
           "unexplained"]


# -- the road's shape family: fit each, choose by BIC (the pieces in road_shape) -----------
def fit_road_shape(drives, vehicle, road=None, parameters=("kfs", "krs", "bf", "br"), *,
                   families=None, progress=None, **calibrate_options) -> RoadShapeResult:
    """Fit each shape family's height and length (with ``parameters``) and choose by BIC.

    Parameters
    ----------
    drives, vehicle, parameters, calibrate_options : as :func:`halfcar.calibration.fit.calibrate`.
    road : an :class:`~halfcar.roads.profiles.UnknownRoad` (first guesses of height and length and
        where it starts) or None (a 5 cm event starting at 5 m).
    families : names from :data:`FAMILIES` to try (default: all).

    Each family starts from the length (and ramp share) whose model best locates the
    bump in the data (:func:`halfcar.calibration.alignment.locate_bump`), and the height of least
    chi-square on a few factors of the guess; a family that aligns with no drive (a
    pothole for a bump) is reported as not fitted. Returns the chosen family's
    :class:`~halfcar.calibration.fit.FitResult` (its ``road`` is the fitted road) and the table.
    """

    say = progress or (lambda m: None)
    road = road or UnknownRoad()
    drives = [drives] if isinstance(drives, Drive) else list(drives)
    names = list(FAMILIES) if families is None else list(families)
    for n in names:
        if n not in FAMILIES:
            raise FitError(f"unknown road family {n!r}; known: {list(FAMILIES)}")
    opts = dict(calibrate_options)
    effects = list(opts.get("effects", ()))
    mount = opts.get("mount")
    sensor = opts.get("sensor")
    sim_rate = opts.get("sim_rate")
    sim_rate = sim_rate or SIM_RATE
    table, fits, starts = [], {}, {}
    for fam in names:
        start, why = _start_for(fam, drives, vehicle, float(road.start), float(road.height_m),
                                effects, mount, sim_rate, sensor)
        if start is None:
            table.append({"family": fam, "error": why.split(":")[-1].strip()[:200],
                          "n_parameters": len(FAMILIES[fam].parameters)})
            say(f"road family {fam}: does not align with the data")
            continue
        _, model, t_bump0 = start
        # its best start (the height of least chi-square), to rank the families before fitting
        prob = FitProblem(drives, vehicle, model, list(parameters), effects,
                          opts.get("nuisance", DEFAULT_NUISANCE), mount, opts.get("bounds"),
                          t_bump0, sim_rate, sensor=sensor)
        _, chi, h = _height_scan(prob, prob.z0, with_chi=True)
        starts[fam] = (chi, model.with_start(height=h), t_bump0)
    best_start = min((c for c, _, _ in starts.values()), default=math.inf)
    budget = int(opts.get("max_evaluations", 2000))
    for fam, (chi, model, t_bump0) in sorted(starts.items(), key=lambda kv: kv[1][0]):
        pruned = chi > PRUNE_FACTOR * best_start
        fam_opts = {**opts, "t_bump0": t_bump0}
        if pruned:
            fam_opts["max_evaluations"] = min(budget, PRUNED_EVALUATIONS)
        try:
            res = calibrate(drives, vehicle, model, list(parameters), **fam_opts)
        except FitError as exc:
            table.append({"family": fam, "error": str(exc)[:200],
                          "n_parameters": len(FAMILIES[fam].parameters)})
            continue
        fits[fam] = res
        vals = {k.split(".", 1)[1]: float(v) for k, v in res.estimates.items()
                if k.startswith("road.")}
        table.append({"family": fam, "chi2": res.chi2, "reduced_chi2": res.s2,
                      "bic": res.bic(), "values": vals, "road": res.road.to_dict(),
                      "n_parameters": len(FAMILIES[fam].parameters),
                      "converged": res.converged, "start_chi2": chi,
                      **({"note": f"its best start was {chi / best_start:.0f} x worse than "
                                  f"the best family's: fitted on {PRUNED_EVALUATIONS} "
                                  "evaluations"} if pruned else {})})
        say(f"road family {fam}: chi-square {res.chi2:.1f}, BIC {res.bic():.1f}")
    if not fits:
        raise FitError("no road family aligns with the data: "
                       + "; ".join(f"{r['family']}: {r['error']}" for r in table))
    best = min(fits, key=lambda f: fits[f].bic())
    b0 = fits[best].bic()
    for row in table:
        if "bic" in row:
            row["delta_bic"] = float(row["bic"] - b0)
    table.sort(key=lambda r: r.get("bic", math.inf))
    out = RoadShapeResult(fits[best], best, table)
    fits[best].road_shape = out
    for line in out.summary():
        say(line)
    return out
