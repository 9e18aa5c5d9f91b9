"""Which physical effect is the model missing? Calibrate, try each effect, rank by evidence.

Procedure (:func:`diagnose`):

1. Calibrate the base model (``kfs, krs, bf, br`` and alignment nuisances) to
   the drive. A mere parameter mismatch ends here: calibration fixes it.
   Residuals are whitened by the noise measured on the approach, before the bump.
2. Screen every candidate effect with a few bounded Gauss-Newton steps from the
   calibrated model with the effect at its typical magnitude (one batched
   simulation per step), then refit the most promising candidates fully,
   starting from their screening step.
3. Rank the candidates by the Bayesian information criterion of a Gaussian
   model whose per-channel noise variance is estimated with it:
   ``BIC = sum_c n_c ln(RSS_c / n_c) + k ln n``. ``dBIC = BIC_effect - BIC_base``;
   by Kass & Raftery's scale ``dBIC < -10`` is very strong evidence.
4. Verdict: the top effect when its ``dBIC`` beats ``-threshold``; otherwise
   ``none`` -- the residual is consistent with sensor noise, or nothing in the
   library explains it (then a sparse regression of the residual on candidate
   force terms, :mod:`halfcar.analysis.sparse_terms`, hints at its form).

Accelerometer biases are nuisance terms: every phone has an offset of a few
0.01 m/s^2, and on a drive its constant part is indistinguishable from a tilted
sensor (gravity leaks into x). Left out, the offset was named ``sensor_tilt`` on
noise-only drives of the independent set (tests/indep). ``sensor_tilt`` is then
named only from what a bias cannot explain: the body's accelerations rotated into
x during the event.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from halfcar.analysis.compare import compare
from halfcar.analysis.sparse_terms import axle_residual_forces, explain_residual
from halfcar.calibration.alignment import effect_fit_parameters, needs_full_lead
from halfcar.calibration.fit import FitResult, calibrate
from halfcar.calibration.measured_drive import Drive, FitError
from halfcar.calibration.problem import FitProblem
from halfcar.roads.profiles import Road
from halfcar.sim.imu import ImuMount
from halfcar.sim.sensor_chain import SensorChain
from halfcar.vehicle.params import VehicleParams

BASE_PARAMETERS = ("kfs", "krs", "bf", "br")
DIAGNOSIS_NUISANCE = ("t_bump", "gyro_bias", "speed_scale", "accel_bias")
#: Added to the nuisance terms when the sensor chain is not stated: the IMU's low-pass
#: cutoff, fitted in log space within :data:`halfcar.sim.sensor_chain.CUTOFF_BOUNDS` (counted in k).
SENSOR_NUISANCE = ("sensor_cutoff",)
#: dBIC below -THRESHOLD names an effect (Kass & Raftery: > 10 is "very strong").
THRESHOLD = 10.0
#: A candidate is refitted while its screened dBIC is within this of the best refit so far:
#: the few screening steps are not the optimum (a tyre damping at its bound, refitted first,
#: beat an enveloping patch's screening by 1 and hid it; refitted, the patch won by 60).
PRUNE_MARGIN = 10.0
#: Internal simulation rate of the effect fits (Hz): 20x the phone's rate.
SIM_RATE = 200.0


@dataclass
class Candidate:
    """One effect tried by :func:`diagnose`."""

    name: str
    parameters: dict  # fitted effect parameters: name -> {value, std_error, unit}
    chi2: float
    k: int
    bic: float
    delta_bic: float
    fit_percent: dict  # channel -> fit % with the effect
    fit_percent_mean: float
    result: FitResult | None = field(default=None, repr=False)
    error: str | None = None
    screened_only: bool = False  # dBIC from the Gauss-Newton screening, no full refit
    evidence: list = field(default_factory=list)

    def to_dict(self) -> dict:
        return {"name": self.name, "parameters": self.parameters, "chi2": self.chi2,
                "k": self.k, "bic": self.bic, "delta_bic": self.delta_bic,
                "fit_percent": self.fit_percent, "fit_percent_mean": self.fit_percent_mean,
                "evidence": self.evidence, "error": self.error,
                "screened_only": self.screened_only}


@dataclass
class Diagnosis:
    verdict: str  # an effect name or "none"
    base: FitResult
    base_fit_percent: dict
    base_bic: float
    n: int
    ranked: list
    noise_consistent: bool
    reduced_chi2: float
    hints: list
    summary: list
    threshold: float = THRESHOLD
    #: plain statements of what was used (channels, window, bounds), when known
    used: list = field(default_factory=list)

    @property
    def top(self) -> Candidate | None:
        return self.ranked[0] if self.ranked else None

    def to_dict(self) -> dict:
        return {
            "verdict": self.verdict,
            "threshold_delta_bic": -self.threshold,
            "base": {"fit_percent": self.base_fit_percent,
                     "fit_percent_mean": _mean(self.base_fit_percent),
                     "chi2": self.base.chi2, "bic": self.base_bic, "n": self.n,
                     "reduced_chi2": self.reduced_chi2,
                     "noise_consistent": self.noise_consistent,
                     "vehicle": self.base.vehicle.to_dict(),
                     "nuisance": self.base.nuisance},
            "ranked": [c.to_dict() for c in self.ranked],
            "sparse_hints": [h.describe() for h in self.hints],
            "summary": list(self.summary),
            "used": list(self.used),
        }


def _mean(d: dict) -> float:
    return float(np.mean(list(d.values()))) if d else float("nan")


def _fit_percent(drive: Drive, result: FitResult, pred: dict | None = None) -> dict:
    """Fit % per channel of ``result`` on ``drive`` (``pred``: its predictions, if at hand)."""
    from halfcar.analysis.compare import fit_percent

    pred = result.predictions([drive])[0] if pred is None else pred
    return {c: fit_percent(drive.channels[c], pred[c]) for c in drive.channels}


def _settled(drive: Drive, nuis: dict, vehicle: VehicleParams, road: Road) -> float | None:
    """Recording time after which the bump response has died out (None without a feature)."""
    from halfcar.vehicle.model import settle_time

    feats = road.features
    if not feats:
        return None
    speed = drive.speed * nuis.get("speed_scale", 1.0)
    span = feats[-1][1] - feats[0][0] + float(np.max(np.asarray(vehicle.wheelbase)))
    return float(nuis["t_bump"] + span / speed + settle_time(vehicle))


def _n_samples(drives) -> int:
    return int(sum(d.t.size * len(d.channels) for d in drives))


def _effect_names(effect, parameters=()):
    """``parameters`` plus the fittable parameters of ``effect`` as ``"effect.param"``."""
    return list(parameters) + effect_fit_parameters(effect)


def fit_with_effect(drives, base: FitResult, road: Road, effect, *, parameters=BASE_PARAMETERS,
                    nuisance=DIAGNOSIS_NUISANCE, mount=None, max_evaluations=2000,
                    sim_rate=SIM_RATE, sensor=None, bounds=None, coarse: bool = True,
                    t_bump0=None, nuisance0=None) -> FitResult:
    """Refit ``parameters`` plus every fittable parameter of ``effect`` from ``base``.

    Effects already in ``base`` stay active (their parameters must be in ``parameters``).
    ``coarse`` as :func:`halfcar.calibration.fit.calibrate` (False: start exactly from ``effect``);
    ``t_bump0`` the bump arrival per drive to start from (default: the base model's), and
    ``nuisance0`` the other nuisance values (default: the base model's).
    """
    t_bump0 = [n["t_bump"] for n in base.nuisance] if t_bump0 is None else list(t_bump0)
    return calibrate(drives, base.vehicle, road, _effect_names(effect, parameters),
                     effects=[*base.effects, effect], nuisance=nuisance, mount=mount,
                     t_bump0=t_bump0, reweight=False, max_evaluations=max_evaluations,
                     sim_rate=sim_rate, sensor=sensor,
                     nuisance0=base.nuisance if nuisance0 is None else nuisance0,
                     bounds=bounds, coarse=coarse)


#: Fractions of an effect's range (:func:`effect_starts`) whose chi-square picks the start of
#: the refit of an effect acting before the bump (braking), with the screening's step.
LEAD_STARTS = (0.0, 0.05, 0.12, 0.25, 0.5)
#: Bump-arrival offsets (s) tried with the best few of those starts: at a phone's 10 Hz the
#: chi-square has local minima in the arrival a local fit does not leave.
LEAD_OFFSETS = tuple(np.round(np.arange(-0.2, 0.201, 0.05), 3))


def best_start(drives, base: FitResult, road: Road, starts, *, parameters=BASE_PARAMETERS,
               nuisance=DIAGNOSIS_NUISANCE, mount=None, sim_rate=SIM_RATE, sensor=None,
               bounds=None, offsets=LEAD_OFFSETS, keep: int | None = 6):
    """The instance among ``starts`` (one effect at several values) and the bump arrival
    that fit best from ``base``'s vehicle, the other nuisances at their neutral starts.

    One batched evaluation of every start at every arrival offset in ``offsets``, each
    channel's mean removed (what the biases the refit frees would absorb): at 10 Hz a start
    near the truth can look bad at the base model's arrival, which may be 0.1 s off (with
    ``keep``, only the best ``keep`` starts at that arrival are tried at the offsets).
    Returns ``(instance, t_bump per drive)``.
    """
    from halfcar.calibration.problem import _bias_free_chi

    # the other nuisances start neutral (speed scale 1, no bias, the usual cutoff): the base
    # model's may imitate the effect (a 5 % speed scale and an x bias for braking)
    prob = FitProblem(drives, base.vehicle, road, _effect_names(starts[0], parameters),
                      effects=[*base.effects, starts[0]], nuisance=nuisance, mount=mount,
                      t_bump0=[n["t_bump"] for n in base.nuisance], sim_rate=sim_rate,
                      sensor=sensor, nuisance0=None, bounds=bounds)
    prob.set_sigma(base.noise)
    name = starts[0].name
    tbi = {sp.drive: i for i, sp in enumerate(prob.specs) if sp.name == "t_bump"}

    def row(st, offset=0.0):
        z = prob.z0.copy()
        for i, sp in enumerate(prob.specs):
            if sp.kind == "effect" and sp.name.startswith(name + "."):
                v = float(np.asarray(st.values[sp.name.split(".", 1)[1]]))
                v = min(max(v, sp.lower), sp.upper)
                zi = sp.to_z(v) if sp.transform == "lin" or v > 0 else prob.lower[i]
                z[i] = min(max(zi, prob.lower[i]), prob.upper[i])
        for i in tbi.values():
            z[i] = offset / prob.specs[i].scale
        return z

    offsets = np.asarray(offsets, float)
    if keep is None:  # every start at every offset
        order = np.arange(len(starts))
    else:
        chi = _bias_free_chi(prob, prob.residuals_batch(np.array([row(st) for st in starts])))
        order = np.argsort(chi.sum(axis=1))[:keep]
    if not tbi or offsets.size == 0:
        return starts[int(order[0])], list(prob._fixed_tb)
    rows = [row(starts[k], o) for k in order for o in offsets]
    chi = _bias_free_chi(prob, prob.residuals_batch(np.array(rows)))
    chi = chi.reshape(len(order), offsets.size, -1)
    best_o = chi.argmin(axis=1)  # (starts, drives): each drive its own arrival
    total = np.take_along_axis(chi, best_o[:, None, :], axis=1)[:, 0, :].sum(axis=1)
    k = int(np.argmin(total))
    t_bump = [prob.specs[tbi[d]].x0 + float(offsets[best_o[k, d]]) if d in tbi
              else prob._fixed_tb[d] for d in range(len(drives))]
    return starts[int(order[k])], t_bump


#: Where :func:`screen_effect` starts, besides the effect's typical magnitude: fractions of
#: the way to the far bound (:func:`effect_starts`). A base model far from the data (its
#: damping tripled to imitate a strong asymmetry) can leave the typical magnitude in a
#: valley the few steps do not leave, and the effect pruned unrefitted.
SCREEN_STARTS = (0.0, 0.4)


def screen_effect(drives, base: FitResult, road: Road, effect, *, parameters=BASE_PARAMETERS,
                  nuisance=DIAGNOSIS_NUISANCE, mount=None, sim_rate=SIM_RATE,
                  iterations: int = 3, sensor=None, bounds=None, starts=SCREEN_STARTS,
                  return_nuisance: bool = False):
    """Chi-square after a few bounded Gauss-Newton steps with ``effect`` added.

    The steps run from the effect's typical magnitude; when they end above the chi-square
    of the effect switched off, again from the other ``starts`` (:func:`effect_starts`),
    side by side. Each step is one batched simulation (the Jacobian, of every start at
    once) and one more for the trial points (the step and its halves at once); a start
    whose step, halved three times, raises its chi-square stops there. The best is kept.
    Returns ``(rss, effect_at_best)`` with ``rss`` as :func:`bic` takes it (and the
    nuisance values there, per drive, with ``return_nuisance``).
    """
    import scipy.optimize

    prob = FitProblem(drives, base.vehicle, road, _effect_names(effect, parameters),
                      effects=[*base.effects, effect], nuisance=nuisance, mount=mount,
                      t_bump0=[n["t_bump"] for n in base.nuisance], sim_rate=sim_rate,
                      sensor=sensor, nuisance0=base.nuisance, bounds=bounds)
    prob.set_sigma(base.noise)
    eff_idx = [i for i, sp in enumerate(prob.specs)
               if sp.kind == "effect" and sp.name.startswith(effect.name + ".")]

    def row(st):
        z = prob.z0.copy()
        for i in eff_idx:
            sp = prob.specs[i]
            v = float(np.asarray(st.values[sp.name.split(".", 1)[1]]))
            v = min(max(v, sp.lower), sp.upper)
            if sp.transform == "log" and v <= 0:
                z[i] = prob.lower[i]
                continue
            z[i] = min(max(sp.to_z(v), prob.lower[i]), prob.upper[i])
        return z

    p = len(prob.specs)
    halves = 0.5 ** np.arange(4)

    def descend(Z, R):
        """A few Gauss-Newton steps from each row of ``Z`` (residuals ``R``), side by side."""
        chi2 = np.einsum("ij,ij->i", R, R)
        live = np.ones(len(Z), dtype=bool)
        for _ in range(iterations):
            act = np.nonzero(live)[0]
            if act.size == 0:
                break
            # the Jacobians of every live start from one batched evaluation
            steps_fd = np.full((act.size, p), 1e-5)
            steps_fd = np.where(Z[act] + steps_fd > prob.upper, -steps_fd, steps_fd)
            rows = np.concatenate([Z[a] + np.diag(steps_fd[k]) for k, a in enumerate(act)])
            RJ = prob.residuals_batch(rows).reshape(act.size, p, -1)
            trial, owner = [], []
            for k, a in enumerate(act):
                J = ((RJ[k] - R[a][None]) / steps_fd[k][:, None]).T
                step = scipy.optimize.lsq_linear(
                    J, -R[a], bounds=(prob.lower - Z[a], prob.upper - Z[a])).x
                trial.extend(Z[a] + h * step for h in halves)
                owner.extend([a] * halves.size)
            RT = prob.residuals_batch(np.array(trial))
            cT = np.einsum("ij,ij->i", RT, RT)
            owner = np.array(owner)
            for a in act:
                # the longest step that lowers the chi-square (as halving would find it)
                better = [m for m in np.nonzero(owner == a)[0] if cT[m] < chi2[a]]
                if not better:
                    live[a] = False
                    continue
                m = better[0]
                gain = chi2[a] - cT[m]
                Z[a], R[a], chi2[a] = trial[m], RT[m], cT[m]
                if gain < 0.5:  # BIC needs the chi-square to ~1, not better
                    live[a] = False
        return Z, R, chi2

    # The typical magnitude first, the effect switched off alongside (what the base gives).
    first = np.array([prob.z0, row(type(effect).off())])
    R0 = prob.residuals_batch(first)
    chi2_off = float(R0[1] @ R0[1])
    Z, R, chi2 = descend(first[:1].copy(), R0[:1].copy())
    if chi2[0] > chi2_off:
        # Stuck above the effect-off fit (the base far from the data, e.g. its damping
        # tripled to imitate a strong asymmetry): start again from farther magnitudes.
        far = [row(st) for st in effect_starts(effect, starts)[1:]]
        far = [z for z in far if not np.array_equal(z, prob.z0)]
        if far:
            Zf = np.array(far)
            Zf, Rf, cf = descend(Zf, prob.residuals_batch(Zf))
            Z, R, chi2 = (np.concatenate([Z, Zf]), np.concatenate([R, Rf]),
                          np.concatenate([chi2, cf]))
    b = int(np.argmin(chi2))
    _, effs, nuis = prob.unpack(Z[b])
    if return_nuisance:
        return _rss_whitened(R[b], drives, prob.sigma), effs[-1], nuis
    return _rss_whitened(R[b], drives, prob.sigma), effs[-1]


def quiet_noise(drive: Drive, t_bump: float, t_settled: float | None = None,
                margin: float = 0.1, min_samples: int = 8) -> tuple[dict, int]:
    """Sensor noise std per channel where the body is at rest: before the bump and,
    when ``t_settled`` is given, after the response has died out.

    Returns ``(std per channel, samples per channel)``; falls back to the drive's
    robust first-difference estimate (counted as 0 samples) when too few are quiet.
    Each quiet stretch has its own mean removed (the model holds a constant there).
    """
    stretches = [drive.t < t_bump - margin]
    if t_settled is not None:
        stretches.append(drive.t > t_settled)
    stretches = [m for m in stretches if m.sum() >= 3]
    n = int(sum(m.sum() for m in stretches))
    if n < min_samples:
        return drive.noise_std(), 0
    out = {}
    for c, v in drive.channels.items():
        sq = sum(float(np.sum((v[m] - v[m].mean()) ** 2)) for m in stretches)
        out[c] = float(max(np.sqrt(sq / (n - len(stretches))), 1e-9))
    return out, n - len(stretches) + 1


def bic(rss: dict, k: int) -> float:
    """BIC of a Gaussian fit with a noise variance per channel: ``{key: (n, RSS)}``."""
    n = sum(nc for nc, _ in rss.values())
    return float(sum(nc * math.log(max(r, 1e-300) / nc) for nc, r in rss.values())
                 + k * math.log(n))


def _rss_whitened(r, drives, sigma) -> dict:
    """Per drive and channel ``(n, RSS)`` from a whitened residual vector."""
    out, off = {}, 0
    for di, d in enumerate(drives):
        for c in d.channels:
            rc = r[off:off + d.t.size] * sigma[di][c]
            off += d.t.size
            out[(di, c)] = (d.t.size, float(rc @ rc))
    return out


def _rss_result(drives, res: FitResult, preds=None) -> dict:
    out = {}
    preds = res.predictions(drives) if preds is None else preds
    for di, (d, pred) in enumerate(zip(drives, preds, strict=True)):
        for c in d.channels:
            e = d.channels[c] - pred[c]
            out[(di, c)] = (d.t.size, float(e @ e))
    return out


#: Fractions of the way from an effect's ``off`` value to its upper bound (log-spaced when
#: the range spans decades) tried by :func:`align` when the base model does not align.
ALIGN_STARTS = (0.15, 0.4, 1.0)


def effect_grid(effect, fractions=ALIGN_STARTS, max_points: int = 36,
                geometric: bool = True) -> list:
    """Instances of ``effect`` on the product grid of :func:`effect_starts`' values of each
    fitted parameter (each moving alone), when it has at most ``max_points`` points; else
    :func:`effect_starts` (all moving together)."""
    import itertools

    axes = {}
    for k, spec in effect.parameters.items():
        if spec.fit:
            axes[k] = sorted({float(np.asarray(e.values[k]))
                              for e in effect_starts(effect, fractions, geometric)})
    if not axes or math.prod(len(v) for v in axes.values()) > max_points:
        return effect_starts(effect, fractions, geometric)
    out = []
    for combo in itertools.product(*axes.values()):
        try:
            out.append(effect.replace(**dict(zip(axes, combo, strict=True))))
        except (ValueError, TypeError):
            continue
    return out


def effect_starts(effect, fractions=ALIGN_STARTS, geometric: bool = True) -> list:
    """A few instances of ``effect`` spread over its parameters' ranges (for alignment).

    Every fitted parameter moves together from its typical value towards its bound on the
    far side of ``off``: the default itself, then points between it and that bound
    (geometrically when the range spans decades, unless ``geometric`` is False).
    """
    out = [effect]
    for f in fractions[1:]:
        vals = {}
        for k, spec in effect.parameters.items():
            if not spec.fit:
                continue
            d, off = float(spec.default), float(spec.off)
            far = spec.upper if d >= off else spec.lower
            if not math.isfinite(far):
                far = off + 4.0 * (d - off) if d != off else off + 1.0
            if geometric and d > 0 and far > 0 and far / max(d, 1e-300) > 20:
                v = d * (far / d) ** f  # spans decades: geometric
            else:
                v = d + f * (far - d)
            vals[k] = float(min(max(v, spec.lower), spec.upper))
        try:
            out.append(effect.replace(**vals))
        except (ValueError, TypeError):
            continue
    return out


def align(drives, vehicle: VehicleParams, road: Road, *, effects=(), mount=None,
          sim_rate: float = SIM_RATE, sensor=None, candidates=None, say=None):
    """Bump arrival time per drive; with a candidate effect when the base model cannot align.

    The base model (with ``effects``) is tried first. A drive it does not align with
    (e.g. a strong damper asymmetry) is aligned jointly with each candidate effect at a
    few magnitudes over its range (:func:`effect_starts`); the best alignment that passes
    the detection criteria is kept. Only when none does is the drive declared not to
    cross the bump, naming the criterion that failed and its value.

    Returns ``(t_bump per drive, the effect instance that aligned each drive or None)``.
    """
    from halfcar import effects as lib
    from halfcar.calibration.alignment import locate_bump
    from halfcar.calibration.measured_drive import AlignmentError

    say = say or (lambda m: None)
    names = lib.available_effects() if candidates is None else candidates
    taken = {e.name for e in effects}
    t_out, by = [], []
    for d in drives:
        try:
            loc = locate_bump(d, vehicle, road, list(effects), mount, sim_rate=sim_rate,
                              sensor=sensor)
            t_out.append(loc["t_bump"])
            by.append(None)
            continue
        except AlignmentError as exc:
            base_err = exc
        say(f"{d.name}: the base model does not align (chi-square gain {base_err.statistic:.1f}, "
            f"correlation {base_err.correlation:.2f}); aligning jointly with each candidate effect")
        best = None
        tried = []
        for c in names:
            eff = lib.get_effect(c) if isinstance(c, str) else c
            if eff.name in taken:
                continue
            for start in effect_starts(eff):
                try:
                    loc = locate_bump(d, vehicle, road, [*effects, start], mount,
                                      sim_rate=sim_rate, sensor=sensor)
                except AlignmentError as exc:
                    tried.append((exc.correlation, eff.name))
                    continue
                except (FitError, ValueError):
                    continue
                if best is None or loc["statistic"] > best[0]:
                    best = (loc["statistic"], loc["t_bump"], start)
        if best is None:
            top = max(tried) if tried else (float("nan"), "none")
            raise FitError(f"{base_err} No candidate effect aligns either (best: {top[1]} "
                           f"with correlation {top[0]:.2f}).")
        say(f"{d.name}: aligned with {best[2].name} at t_bump = {best[1]:.2f} s")
        t_out.append(best[1])
        by.append(best[2])
    return t_out, by


def diagnose(drives, vehicle: VehicleParams | None = None, road: Road | None = None, *,
             candidates=None,
             parameters=BASE_PARAMETERS, effects=(), nuisance=None,
             mount: ImuMount | None = None, threshold: float = THRESHOLD, refit: int = 3,
             evidence: bool = True, sim_rate: float = SIM_RATE, prune: bool = True,
             progress=None, sensor: SensorChain | None = None, bounds=None) -> Diagnosis:
    """Name the library effect the data call for, or ``"none"``.

    Parameters
    ----------
    drives : :class:`halfcar.calibration.measured_drive.Drive` or a list of them, or an
        :class:`halfcar.loop.experiment.Experiment` (then ``vehicle``, ``road``, ``mount``,
        ``sensor``, ``effects`` and ``bounds`` come from it).
    vehicle, road, mount : what the user knows (the scenario).
    candidates : effect names or instances to try (default: the whole registry).
    parameters : base-model parameters calibrated first and refitted with each effect.
    effects : effects already in the model (e.g. added by an earlier step of the lab
        loop); calibrated with the base model and not tried again as candidates.
    nuisance : alignment nuisance terms (default :data:`DIAGNOSIS_NUISANCE`, plus
        :data:`SENSOR_NUISANCE` when ``sensor`` is None).
    sensor : the IMU's signal chain (:class:`halfcar.sim.sensor_chain.SensorChain`) when known;
        None: unknown, its low-pass cutoff is fitted as a nuisance with every model
        (so no effect is rewarded for imitating the sensor's filter).
    bounds : name -> (lower, upper) physical bounds of fitted parameters (``fit.bounds``).
    threshold : the dBIC an effect must beat (as ``dBIC < -threshold``).
    refit : at most this many of the best screened candidates get a full refit, in
        screening order, while they can still beat the best refit so far (the
        verdict always rests on a full refit).
    evidence : compute per-phase and whiteness evidence for the top candidates.
    prune : skip the refit of a candidate whose screening is more than :data:`PRUNE_MARGIN`
        above the best refit so far
        (``prune=False, refit=len(candidates)`` refits every candidate: the slow baseline).
    progress : callable taking a message string.
    """
    from halfcar import effects as lib
    if vehicle is None or road is None:
        raise TypeError("diagnose() needs the vehicle and the road (for a scenario or an "
                        "Experiment: Experiment.diagnose)")
    say = progress or (lambda m: None)
    drives = [drives] if isinstance(drives, Drive) else list(drives)
    if nuisance is None:
        nuisance = DIAGNOSIS_NUISANCE + (SENSOR_NUISANCE if sensor is None else ())
    nuisance = tuple(nuisance)
    n = _n_samples(drives)
    active = list(effects)
    parameters = list(parameters) + [n for e in active for n in _effect_names(e)]
    say(f"calibrating the base model ({', '.join(parameters)}) on {n} samples")
    # A drive far from the base model (e.g. braking) can need a long way to its optimum.
    t_bump0, aligned_by = align(drives, vehicle, road, effects=active, mount=mount,
                                sim_rate=sim_rate, sensor=sensor, candidates=candidates,
                                say=say)
    first = calibrate(drives, vehicle, road, parameters, effects=active, nuisance=nuisance,
                      mount=mount, reweight=False, sim_rate=sim_rate, max_evaluations=4000,
                      sensor=sensor, t_bump0=t_bump0, bounds=bounds)
    if first.road is not None:
        # a road of unknown shape is fitted once, here; the base model, the screening and
        # every refit then see that road (not the guess, nor a new shape search each)
        road = first.road
    # Whiten by the noise seen before the bump (a truer chi-square than the MAD guess).
    # The caller's drives are not altered: whitened copies carry the quiet noise.
    n_quiet = 0
    quiet = []
    for d, nu in zip(drives, first.nuisance, strict=True):
        sig, nq = quiet_noise(d, nu["t_bump"], _settled(d, nu, first.vehicle, road))
        quiet.append(d.with_noise(sig))
        n_quiet += max(nq - 1, 0) * len(d.channels)
    drives = quiet
    base = calibrate(drives, first.vehicle, road, parameters, effects=first.effects,
                     nuisance=nuisance, mount=mount, reweight=False, sim_rate=sim_rate,
                     max_evaluations=4000, sensor=sensor, nuisance0=first.nuisance, bounds=bounds,
                     t_bump0=[nu["t_bump"] for nu in first.nuisance])
    # one simulation of each fitted model serves its BIC and its fit %
    base_pred = base.predictions(drives)
    base_bic = bic(_rss_result(drives, base, base_pred), len(base.names))
    base_fp = _fit_percent(drives[0], base, base_pred[0])
    dof = max(n - len(base.names), 1)
    red = base.chi2 / dof
    # The noise variance comes from few approach samples: under "residual = noise" the
    # reduced chi-square is F-distributed; "not noise" means beyond its 99.9 % quantile.
    if n_quiet:
        from scipy import stats

        limit = float(stats.f.ppf(0.999, dof, n_quiet))
    else:
        limit = 1.0 + 3.0 * math.sqrt(2.0 / dof)
    noise_ok = red < limit
    say(f"base model: fit {_mean(base_fp):.1f} %, reduced chi-square {red:.2f}")

    if candidates is None:
        candidates = lib.available_effects()
    taken = {e.name for e in active}
    effs = [e for e in (lib.get_effect(c) if isinstance(c, str) else c for c in candidates)
            if e.name not in taken]
    screened = []
    for i, eff in enumerate(effs, 1):
        say(f"[{i}/{len(effs)}] screening {eff.name}")
        try:
            rss, at_step, nuis_step = screen_effect(
                drives, base, road, eff, parameters=parameters, nuisance=nuisance, mount=mount,
                sim_rate=sim_rate, sensor=sensor, bounds=bounds, return_nuisance=True)
        except (FitError, ValueError) as exc:
            screened.append((math.inf, eff, None, str(exc), None))
            continue
        k = len(_effect_names(eff, parameters)) + len(base.names) - len(parameters)
        # the refit starts where the screening ended: the effect and the sensor cutoff
        # (the bump arrival stays the base model's: calibrate re-centres its window there)
        nuis0 = [{k2: v for k2, v in nu.items() if k2 != "t_bump"} for nu in nuis_step]
        screened.append((bic(rss, k) - base_bic, eff, at_step, None, nuis0))
    screened.sort(key=lambda x: x[0])
    ranked = []
    best_refit = math.inf
    n_refit = 0
    # A fitted low-pass below the drive's Nyquist rate x 1.5 trades with softening effects
    # (an enveloping patch); its fit has a second minimum near a phone's usual cutoff.
    nyquist = min(0.5 / float(np.median(np.diff(d.t))) for d in drives)
    trapped_cutoff = any(nu.get("sensor_cutoff", math.inf) < 1.5 * nyquist
                         for nu in base.nuisance)
    # a candidate that made a drive align is refitted from the magnitude that aligned it
    aligners = {e.name: e for e in aligned_by if e is not None}
    for dbic, eff, at_step, err, nuis0 in screened:
        # Refit in screening order while a candidate could still beat the best refit
        # (a refit only lowers the chi-square further than its screening did; the margin
        # allows for screenings that stopped short).
        # An effect acting before the bump (braking) changes the whole approach, where a
        # few steps from its typical magnitude say little: it is always refitted, from
        # the best of a batched grid of starts.
        moves_bump = needs_full_lead([eff]) or eff.name in aligners
        if err is not None or (not moves_bump and (n_refit >= refit
                                                   or (prune and dbic > best_refit
                                                       + PRUNE_MARGIN))):
            ranked.append(Candidate(eff.name, {}, math.nan, 0, math.nan, dbic, {}, float("nan"),
                                    error=err, screened_only=err is None))
            continue
        say(f"refitting {eff.name} (screened dBIC {dbic:.1f})")
        n_refit += not moves_bump
        coarse, tb_start = True, None
        if eff.name in aligners:
            at_step = aligners[eff.name]
        elif moves_bump:
            # An effect acting before the bump (braking): the refit starts from the best of
            # its screening step and a few magnitudes over its range, found by one batched
            # evaluation, instead of calibrate's coarse scans (a few hundred simulations of
            # the whole record). Its speed is the speed at the bump, so the bump arrival
            # stays where the base model put it.
            try:
                starts = [at_step] if at_step is not None else []
                # nearly off too: a drive without the effect wants it small
                starts.append(eff.replace(**{
                    k: sp.off + 0.05 * (float(sp.default) - sp.off)
                    for k, sp in eff.parameters.items() if sp.fit}))
                starts += effect_grid(eff, LEAD_STARTS, geometric=False)
                at_step, tb_start = best_start(drives, base, road, starts,
                                               parameters=parameters, nuisance=nuisance,
                                               mount=mount, sim_rate=sim_rate, sensor=sensor,
                                               bounds=bounds)
                coarse = False
            except (FitError, ValueError):
                at_step = eff
        try:
            res = fit_with_effect(drives, base, road, at_step, parameters=parameters,
                                  nuisance=nuisance, mount=mount, sim_rate=sim_rate,
                                  sensor=sensor, bounds=bounds, coarse=coarse,
                                  t_bump0=None if coarse else tb_start,
                                  nuisance0=(None if eff.name in aligners else
                                             [{} for _ in drives] if moves_bump else nuis0))
        except (FitError, ValueError) as exc:
            ranked.append(Candidate(eff.name, {}, math.nan, 0, math.nan, dbic, {}, float("nan"),
                                    error=str(exc)))
            continue
        if trapped_cutoff and not moves_bump and eff.name not in aligners:
            # the base model's low-pass sits far from a phone's usual cutoff, where it may
            # soften the bump in the effect's stead: refit from the usual cutoff as well
            from halfcar.sim.sensor_chain import CUTOFF_START

            alt0 = [dict(nu, sensor_cutoff=CUTOFF_START) for nu in (nuis0 or base.nuisance)]
            try:
                alt = fit_with_effect(drives, base, road, at_step, parameters=parameters,
                                      nuisance=nuisance, mount=mount, sim_rate=sim_rate,
                                      sensor=sensor, bounds=bounds, nuisance0=alt0)
                if alt.chi2 < res.chi2:
                    res = alt
            except (FitError, ValueError):
                pass
        k = len(res.names)
        preds = res.predictions(drives)
        b = bic(_rss_result(drives, res, preds), k)
        fp = _fit_percent(drives[0], res, preds[0])
        pars = {s.label.split(".", 1)[1]: {"value": float(v), "std_error": float(e),
                                           "unit": s.unit}
                for s, v, e in zip(res.specs, res.values, res.std_errors, strict=True)
                if s.label.startswith(eff.name + ".")}
        ranked.append(Candidate(eff.name, pars, res.chi2, k, b, b - base_bic, fp,
                                _mean(fp), result=res))
        best_refit = min(best_refit, b - base_bic)
    ranked.sort(key=lambda c: (c.error is not None, c.delta_bic))
    top = ranked[0] if ranked else None
    verdict = (top.name if top is not None and top.result is not None
               and top.delta_bic < -threshold else "none")
    if evidence:
        for c in ranked[:refit]:
            if c.result is not None:
                c.evidence = _evidence(drives[0], base, c.result, road, mount, sensor)
    hints = []
    if verdict == "none" and not noise_ok:
        hints = sparse_hints(drives[0], base, road, mount)
    diag = Diagnosis(verdict, base, base_fp, base_bic, n, ranked, noise_ok, red, hints, [],
                     threshold)
    diag.summary = summarize(diag)
    return diag


def _evidence(drive, base: FitResult, res: FitResult, road, mount, sensor=None) -> list[str]:
    """Plain statements of what adding the effect explains (phases, channels, whiteness)."""
    before = compare(drive, base.vehicle, road, effects=base.effects, mount=mount,
                     nuisance=base.nuisance[0], sensor=sensor)
    after = compare(drive, res.vehicle, road, effects=res.effects, mount=mount,
                    nuisance=res.nuisance[0], sensor=sensor)
    out = []
    for p, ph in before.phases.items():
        sq_b = sum(v["sq_error"] for v in ph["channels"].values())
        sq_a = sum(v["sq_error"] for v in after.phases[p]["channels"].values())
        if sq_b > 0 and (sq_b - sq_a) / sq_b > 0.3 and ph["error_share"] > 0.1:
            out.append(f"removes {100 * (sq_b - sq_a) / sq_b:.0f} % of the squared error in "
                       f"the {p} phase ({100 * ph['error_share']:.0f} % of the base error)")
    for c, m in before.channels.items():
        gain = after.channels[c]["fit_percent"] - m["fit_percent"]
        if gain > 2.0:
            out.append(f"{c}: fit {m['fit_percent']:.1f} % -> "
                       f"{after.channels[c]['fit_percent']:.1f} %")
    if not before.whiteness["white"] and after.whiteness["white"]:
        out.append("the residual becomes white (Ljung-Box)")
    return out


def sparse_hints(drive: Drive, base: FitResult, road, mount=None) -> list:
    """Sparse-regression hints of the residual's form, from raw IMU channels."""
    if not {"accel_z", "gyro_y"} <= set(drive.channels):
        return []
    pred = base.predictions([drive])[0]
    t = drive.t
    # Measured-minus-model body heave and pitch accelerations at the sensor.
    d_heave = (drive.channels["accel_z"] - pred["accel_z"])
    d_pitch_rate = -(drive.channels["gyro_y"] - pred["gyro_y"])
    d_pitch_acc = np.gradient(d_pitch_rate, t)
    v = base.vehicle
    front, rear = axle_residual_forces(d_heave, d_pitch_acc, float(v.m3), float(v.I3),
                                       float(v.lf), float(v.lr))
    from halfcar.calibration.alignment import T_REF, simulate_aligned

    nuis = base.nuisance[0]
    speed = drive.speed * nuis.get("speed_scale", 1.0)
    resp = simulate_aligned(v, road, [speed], float(t[-1] - nuis["t_bump"] + T_REF + 0.1),
                            base.effects)[0]
    tau = t - nuis["t_bump"] + T_REF
    travel = resp.travel[0]
    vel = np.gradient(travel, resp.t, axis=0)
    d_f, d_r = (np.interp(tau, resp.t, travel[:, i]) for i in range(2))
    v_f, v_r = (np.interp(tau, resp.t, vel[:, i]) for i in range(2))
    return explain_residual(front, rear, d_f, v_f, d_r, v_r)


def summarize(d: Diagnosis) -> list[str]:
    # The chi-square test against the approach noise is weak (few samples); the BIC
    # comparison decides, so the noise claim is only made when no effect is found.
    noise = ""
    if d.verdict == "none":
        noise = (" (consistent with sensor noise)" if d.noise_consistent
                 else " (larger than sensor noise)")
    lines = [f"base model calibrated: fit {_mean(d.base_fit_percent):.1f} %, reduced "
             f"chi-square {d.reduced_chi2:.2f}{noise}"]
    if d.verdict != "none":
        c = d.top
        pars = ", ".join(f"{k} = {p['value']:.4g} {p['unit']}" for k, p in c.parameters.items())
        lines.append(f"missing effect: {c.name} (dBIC {c.delta_bic:.1f}; fit "
                     f"{_mean(d.base_fit_percent):.1f} % -> {c.fit_percent_mean:.1f} %; {pars})")
        lines += [f"  evidence: {e}" for e in c.evidence]
        if len(d.ranked) > 1 and math.isfinite(d.ranked[1].delta_bic):
            lines.append(f"runner-up: {d.ranked[1].name} (dBIC {d.ranked[1].delta_bic:.1f})")
    elif d.noise_consistent:
        lines.append("no significant effect is missing: the residual is consistent with noise")
    else:
        best = d.top
        lines.append("no library effect explains the residual significantly"
                     + (f" (best: {best.name}, dBIC {best.delta_bic:.1f})" if best else ""))
        lines += [f"  hint: {h.describe()}" for h in d.hints]
    return lines


__all__ = ["BASE_PARAMETERS", "Candidate", "DIAGNOSIS_NUISANCE", "Diagnosis", "PRUNE_MARGIN",
           "THRESHOLD", "align", "best_start", "diagnose", "effect_grid", "fit_with_effect",
           "sparse_hints"]
