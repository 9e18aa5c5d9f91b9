"""Which physical effect is the model missing? Calibrate, try each effect, weigh the evidence.

Procedure (:func:`diagnose`, each step a function below; docs/diagnose.md):

1. Align (a bump search, then a coarse global grid over the bump arrival, speed scale and
   sensor cutoff) and calibrate the base model (``kfs, krs, bf, br`` and alignment
   nuisances); whiten by the noise measured where the body is at rest. A mere parameter
   mismatch ends here: calibration fixes it.
2. Screen every candidate effect with a few bounded Gauss-Newton steps (one batched
   simulation per step), then refit the most promising candidates fully.
3. Restart the base model from every candidate's converged fit; the base keeps the best.
4. Judge each candidate by the one criterion (:func:`halfcar.calibration.criterion.delta_bic`,
   corrected
   for over-dispersion) and the evidence: its parameters away from off by > 2 standard
   errors, a chi-square below the best base fit's, a gain where the base residual was.
5. Conclude on the ladder: ``none``, an effect (``partly`` when what remains is above the
   noise), ``ambiguous``, ``unexplained`` (also when the model explains too little to name
   anything); a second effect by forward selection under the same rules.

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
from halfcar.calibration.criterion import (
    WEIGHT_TEMPERATURE,
    autocorrelation_time,
    delta_bic,
    dispersion,
    gaussian_bic,
    weights,
)
from halfcar.calibration.fit import FitResult, calibrate
from halfcar.calibration.measured_drive import Drive, FitError
from halfcar.calibration.problem import FitProblem, _bias_free_chi
from halfcar.common.blas import single_threaded
from halfcar.roads.profiles import Road
from halfcar.sim.imu import ImuMount
from halfcar.sim.sensor_chain import SensorChain
from halfcar.vehicle.model import modes
from halfcar.vehicle.params import VehicleParams

BASE_PARAMETERS = ("kfs", "krs", "bf", "br")
#: ``accel_gain``: a phone's accelerometer scale error (1 % is common) leaves a systematic
#: misfit at high rates or speeds that a suspension effect would otherwise absorb.
DIAGNOSIS_NUISANCE = ("t_bump", "gyro_bias", "speed_scale", "accel_bias", "accel_gain")
#: Added to the nuisance terms when the sensor chain is not stated: the IMU's low-pass
#: cutoff, fitted in log space within :data:`halfcar.sim.sensor_chain.CUTOFF_BOUNDS` (counted in k).
SENSOR_NUISANCE = ("sensor_cutoff",)
#: dBIC below -THRESHOLD names an effect (Kass & Raftery: > 10 is "very strong").
THRESHOLD = 10.0
#: A candidate is refitted while its screened dBIC is within this of the best refit so far:
#: the few screening steps are not the optimum (a tyre damping at its bound, refitted first,
#: beat an enveloping patch's screening by 1 and hid it; refitted, the patch won by 60).
PRUNE_MARGIN = 10.0
#: A library candidate whose screening beats the threshold is refitted whatever the budget
#: and the pruning say (as a user's plug-in is), up to this many library refits in all: the
#: few screening steps are not the optimum, nor even its rank (calibration bench #72: tyre
#: enveloping screened at dBIC -30 behind tyre damping's -476, refitted -600 against the
#: damping's -387; #26: a sensor offset screened at -26 never refitted). Braking and a
#: candidate that aligned the drive are refitted outside it, as before.
MAX_REFITS = 5
#: Internal simulation rate of the effect fits (Hz): 20x the phone's rate.
SIM_RATE = 200.0
#: A candidate's own parameters must sit this many standard errors (inflated by the
#: residual's correlation time) from the effect switched off: else it only helped the fit
#: leave the base model's valley (braking at 4.5e-5 m/s^2 "winning" by -597).
MIN_Z_OFF = 2.0
#: ... and it must remove at least this share of the base residual's excess chi-square in the
#: channel and phase where that excess is largest (an effect is named for *that* residual).
WHERE_FRACTION = 0.1
#: The channel-and-phase rule applies when that excess chi-square is at least this.
WHERE_MIN_EXCESS = 25.0
#: Two candidates passing every rule within this dBIC are "ambiguous": on Kass & Raftery's
#: scale a difference below 2 is "not worth more than a bare mention" (BIC weights < 2.7:1).
#: Beyond it the better one is named, with its probability (the runner-up is said).
AMBIGUITY = 2.0
#: A residual within this reduced chi-square (RMS 1.22x the noise) is "near the noise":
#: no effect is asked for (a phone's jitter and fusion lag reach it: docs/diagnose.md),
#: and a named effect leaving less is not "partly".
NEAR_NOISE = 1.5
#: Library effects that soften the wheel hop or the bump's edge, as a sensor low-pass does:
#: with the sensor chain unknown, a fitted cutoff below the wheel hop can stand in for them
#: (:func:`cutoff_confounds`; held-out drive tyre damping 3000 N s/m at 6 m/s, 10 Hz: the
#: base through a 12 Hz low-pass reaches the noise, and the true effect through the true
#: 20 Hz one fits no better).
CUTOFF_IMITATES = ("tire_damping", "tire_enveloping")
#: A residual is "white" when every channel's integrated autocorrelation time (samples per
#: independent value, criterion.autocorrelation_time) is below this: white noise gives 1
#: (+- ~0.3 on a few hundred samples), a smooth model error many.
TAU_WHITE = 2.0
#: No effect is named when the model with it still explains less than this fit % ...
REFUSE_FIT_PERCENT = 30.0
#: ... and leaves a reduced chi-square above this (issue 21: a 7 % fit at chi2 35).
REFUSE_REDUCED_CHI2 = 10.0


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
    #: over-dispersion of its residual (criterion.dispersion) and its parts
    c_hat: float = float("nan")
    tau: float = float("nan")
    reduced_chi2: float = float("nan")
    #: largest |value - off| / standard error of its own parameters
    z_off: float = float("nan")
    #: share of the base residual's largest excess (channel and phase) it removes
    where_gain: float = float("nan")
    #: why it may not be named (empty: it passes every rule)
    rejected: list = field(default_factory=list)
    #: BIC weight among the base model and the refitted candidates
    probability: float = float("nan")
    score: object = field(default=None, repr=False)
    #: its screening's dBIC (profiled BIC, :func:`_screen_candidates`), also once refitted
    screened_delta_bic: float = float("nan")

    def to_dict(self) -> dict:
        """The candidate for JSON: its fitted parameters, criterion, evidence and gates."""
        return {"name": self.name, "parameters": self.parameters, "chi2": self.chi2,
                "k": self.k, "bic": self.bic, "delta_bic": self.delta_bic,
                "fit_percent": self.fit_percent, "fit_percent_mean": self.fit_percent_mean,
                "evidence": self.evidence, "error": self.error,
                "screened_only": self.screened_only, "reduced_chi2": self.reduced_chi2,
                "c_hat": self.c_hat, "correlation_time": self.tau,
                "z_off": self.z_off, "where_gain": self.where_gain,
                "rejected": list(self.rejected), "probability": self.probability,
                "screened_delta_bic": self.screened_delta_bic}


@dataclass
class Diagnosis:
    """Outcome of :func:`diagnose`: the verdict ladder and what it rests on."""

    verdict: str  # an effect name, "none", "ambiguous" or "unexplained"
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
    #: the effect named (also when ``partly``), else None
    effect: str | None = None
    #: effects named in order (forward selection: a second one only when it earns it)
    named: list = field(default_factory=list)
    #: the named effect leaves a residual still above the noise
    partly: bool = False
    #: the model with the verdict reaches the noise (reduced chi2 below the F limit, white)
    adequate: bool = False
    remaining_reduced_chi2: float = float("nan")
    remaining_noise_ratio: float = float("nan")  # RMS of what remains / the noise
    remaining_where: str | None = None  # the channel and phase of its largest excess
    where: str | None = None  # the same for the base model's residual
    white: bool = False  # the base residual passes Ljung-Box in every channel
    ambiguous: list = field(default_factory=list)  # the candidates that tie
    refused: str | None = None  # why no effect is named although one passed the rules
    probabilities: dict = field(default_factory=dict)  # "none" and each refitted candidate
    limit: float = float("nan")  # reduced chi-square of "consistent with noise"
    restarted_from: str | None = None  # the candidate whose fit gave a better base model
    second: Diagnosis | None = field(default=None, repr=False)  # the forward step
    #: the rung of the ladder: none, effect, partly, ambiguous, unexplained,
    #: outside_library or refusal (docs/diagnose.md, "Beyond the library")
    verdict_kind: str = "none"
    #: the library effect(s) closest to the residual when the verdict is not one ("a + b")
    closest: str | None = None
    #: share of the base model's excess chi-square (over the noise) that the verdict's model
    #: removes (for outside_library: the closest library model's)
    explained_share: float = float("nan")
    #: the generic families tried when the library is not enough (:data:`PROBES`), and what
    #: the best of them finds (``None``: not run, the library was enough)
    probe: dict | None = None
    #: what the verdict's model leaves, in physical terms
    #: (:func:`halfcar.analysis.residual_description.describe_residual`)
    residual_description: dict | None = None
    #: why the verdict is outside_library (the rule of :func:`beyond_library` that held)
    outside_reason: str | None = None
    #: what :func:`probe_beyond_library` needs (the whitened drives, the base, the setup)
    context: object = field(default=None, repr=False, compare=False)
    #: the base fit's nuisance terms on a bound of theirs (:func:`nuisance_at_bound`)
    at_bound: list = field(default_factory=list)
    #: a fitted sensor cutoff below the wheel hop and the effects it can stand in for
    #: (:func:`cutoff_confounds`), or None
    cutoff_confounds: dict | None = None

    @property
    def top(self) -> Candidate | None:
        """The first-ranked candidate (the named one when an effect is named), or None."""
        return self.ranked[0] if self.ranked else None

    @property
    def verdict_text(self) -> str:
        """The verdict in one phrase (:func:`verdict_text`)."""
        return verdict_text(self)

    def to_dict(self) -> dict:
        """The diagnosis for JSON: verdict, adequacy, what remains, base fit and ranking."""
        return {
            "verdict": self.verdict,
            "verdict_kind": self.verdict_kind,
            "verdict_text": verdict_text(self),
            "closest": self.closest, "outside_reason": self.outside_reason,
            "explained_share": self.explained_share,
            "probe": self.probe,
            "residual_description": _plain(self.residual_description),
            "threshold_delta_bic": -self.threshold,
            "base": {"fit_percent": self.base_fit_percent,
                     "fit_percent_mean": _mean(self.base_fit_percent),
                     "chi2": self.base.chi2, "bic": self.base_bic, "n": self.n,
                     "reduced_chi2": self.reduced_chi2,
                     "noise_consistent": self.noise_consistent,
                     "vehicle": self.base.vehicle.to_dict(),
                     "nuisance": self.base.nuisance},
            "ranked": [c.to_dict() for c in self.ranked],
            "effect": self.effect, "named": list(self.named), "partly": self.partly,
            "adequate": self.adequate,
            "remaining_reduced_chi2": self.remaining_reduced_chi2,
            "remaining_noise_ratio": self.remaining_noise_ratio,
            "remaining_where": self.remaining_where, "base_residual_where": self.where,
            "base_white": self.white, "ambiguous": list(self.ambiguous),
            "ambiguity_delta_bic": AMBIGUITY, "refused": self.refused,
            "probabilities": dict(self.probabilities),
            "probability_temperature": WEIGHT_TEMPERATURE, "noise_limit": self.limit,
            "base_restarted_from": self.restarted_from,
            "nuisance_at_bound": list(self.at_bound),
            "cutoff_confounds": self.cutoff_confounds,
            "second": None if self.second is None else {
                "verdict": self.second.verdict, "effect": self.second.effect,
                "ranked": [c.to_dict() for c in self.second.ranked]},
            "criterion": ("dBIC = (chi2 - chi2_base) / c_hat + (k - k_base) ln n, c_hat = "
                          "max(1, reduced chi2) x correlation time of the richer model's "
                          "residual (halfcar.calibration.criterion)"),
            "sparse_hints": [h.describe() for h in self.hints],
            "summary": list(self.summary),
            "used": list(self.used),
        }


def _plain(o):
    """``o`` with numpy scalars and arrays as plain numbers and lists (for JSON)."""
    if isinstance(o, dict):
        return {str(k): _plain(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_plain(v) for v in o]
    if isinstance(o, np.ndarray):
        return _plain(o.tolist())
    if isinstance(o, np.generic):
        return o.item()
    return o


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
    """Profiled BIC (:func:`halfcar.calibration.criterion.gaussian_bic`) of ``{key: (n, RSS)}``."""
    return gaussian_bic(rss.values(), k)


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


@dataclass(frozen=True)
class _Setup:
    """What every step of one diagnosis shares (the caller's choices, resolved)."""

    parameters: list
    nuisance: tuple
    mount: ImuMount | None
    sim_rate: float
    sensor: SensorChain | None
    bounds: dict | None
    n: int
    say: object

    def fit_kw(self) -> dict:
        return dict(parameters=self.parameters, nuisance=self.nuisance, mount=self.mount,
                    sim_rate=self.sim_rate, sensor=self.sensor, bounds=self.bounds)


@dataclass
class _Base:
    """The calibrated base model of a diagnosis and what is measured of it."""

    fit: FitResult
    drives: list  # the drives whitened by the quiet noise
    road: Road
    score: _Score
    n_quiet: int
    limit: float  # reduced chi-square below which the residual is noise (F quantile)
    aligned_by: list = field(default_factory=list)  # per drive: the effect that aligned it
    restarted_from: str | None = None  # the candidate whose fit gave a better base
    alt_fit: FitResult | None = None  # the base from the other alignment start, if any


#: Sensor cutoffs (Hz) of the global alignment grid (:func:`global_alignment`).
ALIGN_CUTOFFS = (3.0, 5.0, 8.0, 12.0, 20.0, 35.0)
#: Speed scales of the global alignment grid.
ALIGN_SPEEDS = (0.9, 0.95, 1.0, 1.05, 1.1)
#: Bump-arrival offsets (s) of the global alignment grid, about the located arrival.
ALIGN_OFFSETS = tuple(np.round(np.linspace(-0.25, 0.25, 21), 3))


def global_alignment(drives, vehicle: VehicleParams, road: Road, t_bump0, setup: _Setup,
                     effects=()) -> tuple[list, list]:
    """The best bump arrival, speed scale and sensor cutoff of each drive on a coarse grid.

    One batched evaluation of the base model (``vehicle`` as given) over the product of
    :data:`ALIGN_OFFSETS`, :data:`ALIGN_SPEEDS` and (when the cutoff is a nuisance)
    :data:`ALIGN_CUTOFFS`, each channel's mean removed (what the free offsets absorb): a
    local fit from the best point cannot stop in the side valleys a 10 Hz drive has in
    these coordinates. A shift of the arrival re-uses one simulation and a cutoff one
    fine-grid observation, so the grid costs about one simulation per speed.

    Returns ``(t_bump per drive, nuisance start per drive)``.
    """
    prob = FitProblem(drives, vehicle, road, [], effects=list(effects),
                      nuisance=setup.nuisance, mount=setup.mount, t_bump0=list(t_bump0),
                      sim_rate=setup.sim_rate, sensor=setup.sensor)
    idx = {}
    for i, sp in enumerate(prob.specs):
        idx.setdefault(sp.name, {})[sp.drive] = i
    axes = [("t_bump", [o for o in ALIGN_OFFSETS])]
    if "speed_scale" in idx:
        axes.append(("speed_scale", list(ALIGN_SPEEDS)))
    if "sensor_cutoff" in idx:
        axes.append(("sensor_cutoff", [c for c in ALIGN_CUTOFFS
                                       if c < 0.45 * setup.sim_rate]))
    import itertools

    grid = list(itertools.product(*[v for _, v in axes]))
    rows = np.repeat(prob.z0[None], len(grid), axis=0)
    for r, point in enumerate(grid):
        for (name, _), v in zip(axes, point, strict=True):
            for i in idx.get(name, {}).values():
                sp = prob.specs[i]
                z = v / sp.scale if name == "t_bump" else sp.to_z(v)
                rows[r, i] = min(max(z, prob.lower[i]), prob.upper[i])
    chi = _bias_free_chi(prob, prob.residuals_batch(rows))  # (rows, drives)
    t_out, nuis_out = [], []
    for d in range(len(drives)):
        best = grid[int(np.argmin(chi[:, d]))]
        vals = dict(zip([a for a, _ in axes], best, strict=True))
        t_out.append(float(t_bump0[d]) + float(vals.pop("t_bump")))
        nuis_out.append(vals)
    return t_out, nuis_out


def _calibrate_base(drives, vehicle, road, setup: _Setup, active, candidates,
                    max_evaluations: int = 4000) -> _Base:
    """Step 1: align (globally, then locally), calibrate, measure the noise, recalibrate."""
    say = setup.say
    t_bump0, aligned_by = align(drives, vehicle, road, effects=active, mount=setup.mount,
                                sim_rate=setup.sim_rate, sensor=setup.sensor,
                                candidates=candidates, say=say)
    nuis0 = None
    t_bump0_located = list(t_bump0)
    if not any(aligned_by):
        try:
            t_bump0, nuis0 = global_alignment(drives, vehicle, road, t_bump0, setup, active)
            say("global alignment: " + "; ".join(
                f"t_bump {t:.2f} s" + "".join(f", {k} {v:g}" for k, v in nu.items())
                for t, nu in zip(t_bump0, nuis0, strict=True)))
        except (FitError, ValueError) as exc:  # the grid is a start, never a failure
            say(f"global alignment skipped: {exc}")
    kw = dict(effects=active, nuisance=setup.nuisance, mount=setup.mount, reweight=False,
              sim_rate=setup.sim_rate, max_evaluations=max_evaluations, sensor=setup.sensor,
              bounds=setup.bounds)
    first = calibrate(drives, vehicle, road, setup.parameters, t_bump0=t_bump0,
                      nuisance0=nuis0, **kw)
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
    kw["effects"] = first.effects
    base = calibrate(quiet, first.vehicle, road, setup.parameters, nuisance0=first.nuisance,
                     t_bump0=[nu["t_bump"] for nu in first.nuisance], **kw)
    alt = None
    if nuis0 is not None:
        # the base from the located arrival and the usual starts as well: the better is the
        # base, the other a second start of the candidates that move the bump (a braking
        # drive's base may hold part of the effect in a low cutoff the refit cannot leave)
        try:
            alt = calibrate(quiet, vehicle, road, setup.parameters, t_bump0=t_bump0_located,
                            **{**kw, "effects": active})
        except (FitError, ValueError):
            alt = None
        if alt is not None and alt.chi2 < base.chi2:
            base, alt = alt, base
    dof = max(setup.n - len(base.names), 1)
    # The noise variance comes from few approach samples: under "residual = noise" the
    # reduced chi-square is F-distributed; "not noise" means beyond its 99.9 % quantile.
    if n_quiet:
        from scipy import stats

        limit = float(stats.f.ppf(0.999, dof, n_quiet))
    else:
        limit = 1.0 + 3.0 * math.sqrt(2.0 / dof)
    score = _score(quiet, base, None)
    return _Base(base, quiet, road, score, n_quiet, limit, list(aligned_by), alt_fit=alt)


def _screen_candidates(b: _Base, setup: _Setup, effs) -> list:
    """Step 2: a few batched Gauss-Newton steps of every candidate, sorted by screened dBIC.

    Returns ``(dbic, effect, effect at the last step, error, nuisance start)`` per candidate.
    """
    base_bic = bic(_rss_result(b.drives, b.fit), len(b.fit.names))
    out = []
    for i, eff in enumerate(effs, 1):
        setup.say(f"[{i}/{len(effs)}] screening {eff.name}")
        try:
            rss, at_step, nuis_step = screen_effect(
                b.drives, b.fit, b.road, eff, return_nuisance=True, **setup.fit_kw())
        except _CANDIDATE_FAILURES as exc:
            out.append((math.inf, eff, None, str(exc), None))
            continue
        k = len(_effect_names(eff, setup.parameters)) + len(b.fit.names) - len(setup.parameters)
        # the refit starts where the screening ended: the effect and the sensor cutoff
        # (the bump arrival stays the base model's: calibrate re-centres its window there)
        nuis0 = [{k2: v for k2, v in nu.items() if k2 != "t_bump"} for nu in nuis_step]
        # ranked by the profiled BIC: a screening is a ranking, never a verdict
        out.append((bic(rss, k) - base_bic, eff, at_step, None, nuis0))
    out.sort(key=lambda x: x[0])
    return out


def _refit_one(b: _Base, setup: _Setup, eff, at_step, nuis0, aligners, trapped_cutoff,
               screened: float = math.inf):
    """The full refit of one candidate from its screening (or its aligning magnitude); one
    ``screened`` below -:data:`THRESHOLD`, or acting before the bump, ends no worse than the
    base (:func:`_no_worse_than_base`)."""
    moves_bump = needs_full_lead([eff]) or eff.name in aligners
    coarse, tb_start = True, None
    kw = setup.fit_kw()
    starts = []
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
            at_step, tb_start = best_start(b.drives, b.fit, b.road, starts, **kw)
            coarse = False
        except _CANDIDATE_FAILURES:
            at_step = eff
            starts = []
    res = fit_with_effect(b.drives, b.fit, b.road, at_step, coarse=coarse,
                          t_bump0=None if coarse else tb_start,
                          nuisance0=(None if eff.name in aligners else
                                     [{} for _ in b.drives] if moves_bump else nuis0), **kw)
    if (moves_bump and trapped_cutoff and eff.name not in aligners and b.alt_fit is not None
            and starts):
        # the base's low-pass sits below 1.5x Nyquist, where it may hold part of the effect
        # (a braking drive's base at 6.9 Hz): the same from the base of the other alignment
        # start, the refit keeps the better
        try:
            st, tb = best_start(b.drives, b.alt_fit, b.road, starts, **kw)
            alt = fit_with_effect(b.drives, b.alt_fit, b.road, st, coarse=False, t_bump0=tb,
                                  nuisance0=[{} for _ in b.drives], **kw)
            if alt.chi2 < res.chi2:
                res = alt
        except _CANDIDATE_FAILURES:
            pass
    if trapped_cutoff and not moves_bump:
        # the base model's low-pass sits far from a phone's usual cutoff, where it may
        # soften the bump in the effect's stead: refit from the usual cutoff as well
        from halfcar.sim.sensor_chain import CUTOFF_START

        alt0 = [dict(nu, sensor_cutoff=CUTOFF_START) for nu in (nuis0 or b.fit.nuisance)]
        try:
            alt = fit_with_effect(b.drives, b.fit, b.road, at_step, nuisance0=alt0, **kw)
            if alt.chi2 < res.chi2:
                res = alt
        except _CANDIDATE_FAILURES:
            pass
    if screened < -THRESHOLD or moves_bump:
        # it promised a gain (or, braking, its screening says nothing): the refit must not
        # lose the base's (bench #25: braking's refit stuck above the base, dBIC +110; from
        # the base's point -312, and the asymmetry beside it was found too)
        res = _no_worse_than_base(b, setup, eff, res)
    return res


def near_off(effect, fraction: float = 1e-3):
    """``effect`` with every fitted parameter a ``fraction`` of the way from its off value
    to its default (to its upper bound when the two coincide): a start of the model that
    nests the base, next to the base itself (exactly at off a log-space parameter has no
    coordinate)."""
    vals = {}
    for k, sp in effect.parameters.items():
        if not sp.fit:
            continue
        off, to = float(sp.off), float(sp.default)
        if to == off:
            to = float(sp.upper) if math.isfinite(sp.upper) else off + 1.0
        vals[k] = off + fraction * (to - off)
    return effect.replace(**vals)


def _no_worse_than_base(b: _Base, setup: _Setup, eff, res: FitResult | None) -> FitResult:
    """``res``, or when it ends above the base's chi-square (a nested refit that found a
    worse minimum: calibration bench #7, #27, #64), the refit from the base's converged point
    with the effect next to off (:func:`near_off`), which a descent cannot end above; the
    better of the two. Costs one warm-started refit, only on such candidates."""
    if res is not None and res.chi2 < b.fit.chi2:
        return res
    try:
        alt = fit_with_effect(b.drives, b.fit, b.road, near_off(eff), coarse=False,
                              **setup.fit_kw())
    except _CANDIDATE_FAILURES:
        if res is None:
            raise
        return res
    return alt if res is None or alt.chi2 < res.chi2 else res


def _refit_candidates(b: _Base, setup: _Setup, screened, *, refit: int, prune: bool,
                      aligned_by=(), lead_always: bool = True,
                      threshold: float = math.inf, max_refits: int = MAX_REFITS) -> list:
    """Step 3: refit the best screened candidates fully, in screening order, while one could
    still beat the best refit so far (the verdict always rests on a full refit).

    ``lead_always``: an effect acting before the bump (braking) is refitted whatever its
    screening (False: it takes its turn like any other, as in forward selection's step).
    ``threshold``: a user's plug-in screened below ``-threshold`` is refitted whatever the
    budget (:func:`_refit_anyway`), a library candidate by :func:`_refit_rule` (at most
    ``max_refits`` library refits).
    """
    ranked = []
    # the best refit whose gain is the effect's (it passes the evidence gates): a refit that
    # only escaped the base's optimum (its parameter at off) prunes nothing (calibration
    # bench #22: braking_pitch's refit at its off value pruned the true spring screened at
    # -9; #26: tire damping at z 0.3 pruned the true offset screened at -21)
    best_refit = math.inf
    n_refit = 0
    # A fitted low-pass below the drive's Nyquist rate x 1.5 trades with softening effects
    # (an enveloping patch); its fit has a second minimum near a phone's usual cutoff.
    nyquist = min(0.5 / float(np.median(np.diff(d.t))) for d in b.drives)
    trapped_cutoff = any(nu.get("sensor_cutoff", math.inf) < 1.5 * nyquist
                         for nu in b.fit.nuisance)
    # a candidate that made a drive align is refitted from the magnitude that aligned it
    aligners = {e.name: e for e in aligned_by if e is not None}
    for dbic, eff, at_step, err, nuis0 in screened:
        # An effect acting before the bump (braking) changes the whole approach, where a
        # few steps from its typical magnitude say little: it is always refitted.
        moves_bump = (needs_full_lead([eff]) and lead_always) or eff.name in aligners
        if err is None and not moves_bump and _refit_anyway(eff, dbic, threshold):
            # The user's own effect (a plug-in) that screens significantly is always
            # refitted, outside the budget, from the best of a grid over its parameters: its
            # few screening steps are not its optimum (at 10 Hz a plug-in screened at dBIC
            # -27 was never refitted and a library effect won; a 3 Hz mount mode screened
            # at its 7 Hz alias)
            setup.say(f"refitting {eff.name} (your effect; screened dBIC {dbic:.1f})")
            at_step = _plug_in_start(b.drives, b.fit, b.road, at_step, **setup.fit_kw())
        elif err is not None or (not moves_bump and not _refit_rule(
                dbic, n_refit, refit, best_refit if prune else math.inf, threshold,
                max_refits)):
            ranked.append(Candidate(eff.name, {}, math.nan, 0, math.nan, dbic, {}, float("nan"),
                                    error=err, screened_only=err is None))
            continue
        else:
            setup.say(f"refitting {eff.name} (screened dBIC {dbic:.1f})")
            n_refit += not moves_bump
        try:
            res = _refit_one(b, setup, eff, at_step, nuis0, aligners,
                             trapped_cutoff and eff.name not in aligners, dbic)
        except _CANDIDATE_FAILURES as exc:
            ranked.append(Candidate(eff.name, {}, math.nan, 0, math.nan, dbic, {}, float("nan"),
                                    error=str(exc)))
            continue
        cand = _candidate(b, eff, res)
        cand.screened_delta_bic = dbic
        ranked.append(cand)
        if not cand.rejected:
            best_refit = min(best_refit, cand.delta_bic)
    return ranked


def _refit_rule(dbic: float, n_refit: int, budget: int, best_refit: float,
                threshold: float, max_refits: int = MAX_REFITS) -> bool:
    """Is a library candidate screened at ``dbic`` refitted, ``n_refit`` refits in?

    Yes when it screens significantly (below ``-threshold``), while fewer than
    ``max_refits`` library refits are done, whatever the budget and the pruning. Otherwise
    within the budget (``n_refit < budget``) unless its screening is more than
    :data:`PRUNE_MARGIN` above ``best_refit`` (the best refit that passes the evidence gates;
    ``inf``: pruning off). Its cost: at most ``max_refits - budget`` more refits (two on the
    default budget of three), only on drives where more candidates screen significantly.
    """
    if dbic < -threshold and n_refit < max(max_refits, budget):
        return True
    return n_refit < budget and not dbic > best_refit + PRUNE_MARGIN


def _candidate(b: _Base, eff, res: FitResult) -> Candidate:
    """A refitted candidate scored against the base (criterion, evidence gates)."""
    sc = _score(b.drives, res, b.score)
    pars = {s.label.split(".", 1)[1]: {"value": float(v), "std_error": float(e),
                                       "unit": s.unit}
            for s, v, e in zip(res.specs, res.values, res.std_errors, strict=True)
            if s.label.startswith(eff.name + ".")}
    c = Candidate(eff.name, pars, res.chi2, len(res.names), sc.bic, math.nan,
                  sc.fit_percent, _mean(sc.fit_percent), result=res)
    c.score = sc
    _judge_candidate(c, eff, b)
    return c


def _judge_candidate(c: Candidate, eff, b: _Base) -> None:
    """The criterion against the (current) base and the evidence gates, in place."""
    sc, bs = c.score, b.score
    c.c_hat, c.tau = sc.c_hat, sc.tau
    c.reduced_chi2 = sc.reduced_chi2
    c.delta_bic = delta_bic(c.chi2, b.fit.chi2, c.k, len(b.fit.names), b.score.n, sc.c_hat)
    reasons = []
    # its own parameters away from their off values by more than their uncertainty (the
    # standard errors inflated by the residual's correlation time, as the criterion is)
    zs = []
    for k, p in c.parameters.items():
        off = float(eff.parameters[k].off) if k in getattr(eff, "parameters", {}) else 0.0
        se = p["std_error"] * math.sqrt(max(sc.tau, 1.0))
        zs.append(abs(p["value"] - off) / se if se > 0 and math.isfinite(se) else 0.0)
    c.z_off = max(zs) if zs else math.nan
    if zs and not c.z_off > MIN_Z_OFF:
        reasons.append(f"its parameters are within {MIN_Z_OFF:g} standard errors of the "
                       f"effect switched off (largest {c.z_off:.1f})")
    if not c.chi2 < b.fit.chi2:
        reasons.append("it does not beat the best base fit")
    # it improves the channel and phase where the base residual was
    cell, excess = bs.worst
    if cell is not None and excess > WHERE_MIN_EXCESS:
        gain = bs.cells[cell][1] - sc.cells[cell][1]
        c.where_gain = gain / excess
        if c.where_gain < WHERE_FRACTION:
            reasons.append(f"it removes only {100 * max(c.where_gain, 0):.0f} % of the excess "
                           f"in {_cell_name(cell)}, where the base residual is")
    if not c.delta_bic < -THRESHOLD:
        reasons.append(f"dBIC {c.delta_bic:.1f} is not below -{THRESHOLD:g}")
    c.rejected = reasons


def _restart_base(b: _Base, setup: _Setup, ranked, active) -> _Base:
    """Step 4: every refitted candidate's vehicle and nuisances as a start of the base model;
    the base keeps the best, and every candidate is judged against it again."""
    fits = [c.result for c in ranked if c.result is not None]
    if not fits:
        return b
    base = b.fit
    prob = FitProblem(b.drives, base.vehicle, b.road, setup.parameters, effects=base.effects,
                      nuisance=setup.nuisance, mount=setup.mount,
                      t_bump0=[nu["t_bump"] for nu in base.nuisance], sim_rate=setup.sim_rate,
                      sensor=setup.sensor, nuisance0=base.nuisance, bounds=setup.bounds)
    prob.set_sigma(base.noise)
    rows = []
    for res in fits:
        z = prob.z0.copy()
        fitted = dict(zip([s.label for s in res.specs], res.values, strict=True))
        for i, sp in enumerate(prob.specs):
            if sp.kind == "vehicle":
                v = float(np.asarray(getattr(res.vehicle, sp.name)))
            elif sp.kind == "effect":
                # an effect of the base (forward selection's first): as the candidate left it
                if sp.label not in fitted:
                    continue
                v = float(fitted[sp.label])
            elif sp.kind == "nuisance":
                v = res.nuisance[sp.drive].get(sp.name, sp.x0)
                if sp.name == "t_bump":
                    z[i] = min(max((v - sp.x0) / sp.scale, prob.lower[i]), prob.upper[i])
                    continue
            else:
                continue
            z[i] = min(max(sp.to_z(v), prob.lower[i]), prob.upper[i])
        rows.append(z)
    R = prob.residuals_batch(np.array(rows))
    chi = np.einsum("ij,ij->i", R, R)
    k = int(np.argmin(chi))
    if not chi[k] < base.chi2 * 1.5 + 10.0:
        return b
    res = fits[k]
    setup.say(f"base model restarted from {ranked[[c.result for c in ranked].index(res)].name}'s "
              f"fit (start chi-square {chi[k]:.1f}, base {base.chi2:.1f})")
    start_effects = [next((e for e in res.effects if e.name == be.name), be)
                     for be in base.effects]
    try:
        new = calibrate(b.drives, res.vehicle, b.road, setup.parameters, effects=start_effects,
                        nuisance=setup.nuisance, mount=setup.mount, reweight=False,
                        sim_rate=setup.sim_rate, max_evaluations=2000, sensor=setup.sensor,
                        bounds=setup.bounds, nuisance0=res.nuisance, coarse=False,
                        t_bump0=[nu["t_bump"] for nu in res.nuisance])
    except (FitError, ValueError):
        return b
    if not new.chi2 < base.chi2 - 0.5:  # less is the optimiser's tolerance, not a new optimum
        return b
    setup.say(f"  a better base model: chi-square {base.chi2:.1f} -> {new.chi2:.1f}")
    nb = _Base(new, b.drives, b.road, _score(b.drives, new, None), b.n_quiet, b.limit,
               b.aligned_by, ranked[[c.result for c in ranked].index(res)].name)
    n_again = 0
    for i, c in enumerate(ranked):
        if c.result is None:
            continue
        eff = _effect_of(c.name, c.result)
        if (not c.result.chi2 < new.chi2 and c.screened_delta_bic < -THRESHOLD
                and n_again < MAX_REFITS):
            # it nests the new base too: refitted from there, it can end no worse than it
            n_again += 1
            try:
                c.result = _no_worse_than_base(nb, setup, eff, None)
            except _CANDIDATE_FAILURES:
                pass
            fresh = _candidate(nb, eff, c.result)
            fresh.screened_delta_bic = c.screened_delta_bic
            ranked[i] = fresh
            continue
        c.score = _score(b.drives, c.result, nb.score)
        _judge_candidate(c, eff, nb)
    return nb


#: The generic families (:mod:`halfcar.effects.generic`) tried when the library is not
#: enough: a damper curve as a function of the rate, and an extra mode (a mass on a mount).
PROBES = ("damper_curve", "mounted_mass")
#: Points per parameter of the damper curve's start grid (:func:`halfcar.effects.start_grid`):
#: one batched evaluation of 27 starts.
PROBE_GRID_POINTS = 3
#: The mounted mass's start grid: mass (kg) x frequency (Hz) x position (m ahead of the CG),
#: the damping ratio at its typical 0.2 (27 starts; the full grid of 81 with its two extra
#: states cost as much as the rest of the probe).
MOUNT_GRID = {"mass": (20.0, 80.0, 320.0), "freq": (1.3, 3.2, 8.0), "x": (-1.5, 0.0, 1.5)}
#: Gauss-Newton steps of the probes' screening (it only ranks the two families).
PROBE_SCREEN_STEPS = 1
#: The probe's refit: at most this many evaluations (a start from the grid and its screening).
PROBE_EVALUATIONS = 200
#: "Not a library effect" when the library's best model removes less than this share of the
#: base residual's excess over the noise ...
LIBRARY_SHARE = 0.75
#: ... while leaving a reduced chi-square of at least this (RMS twice the noise): the library
#: effect then describes a minor part of what is missing.
FAR_ABOVE = 4.0
#: ... or when a generic probe leaves at most this fraction of the excess the library's best
#: leaves, and beats it by the criterion's threshold (it explains much more).
PROBE_LEFT = 0.5


@dataclass
class _ProbeContext:
    """What the probe step needs of a finished diagnosis."""

    base: _Base
    setup: _Setup


def _verdict_model(diag: Diagnosis):
    """The verdict's fitted model (the named effect(s), else the base) and its score."""
    if diag.effect is not None:
        sec = diag.second
        if sec is not None and sec.effect is not None and len(diag.named) > 1:
            c = next(x for x in sec.ranked if x.name == sec.effect)
        else:
            c = next(x for x in diag.ranked if x.name == diag.effect)
        return c.result, c.score
    b = diag.context.base
    return b.fit, b.score


def _closest(diag: Diagnosis):
    """The library candidate closest to the residual: the named effect(s), else the refitted
    candidate with the lowest chi-square (None when none was refitted)."""
    if diag.effect is not None:
        return " + ".join(diag.named or [diag.effect]), diag.remaining_reduced_chi2
    fits = [c for c in diag.ranked if c.result is not None and math.isfinite(c.reduced_chi2)]
    if not fits:
        return None, math.nan
    c = min(fits, key=lambda x: x.chi2)
    return c.name, c.reduced_chi2


def beyond_library(red_base: float, red_library: float, probe_red: float | None = None,
                   probe_gain_bic: float | None = None, probe_passes: bool = False,
                   library_equivalent: bool = False) -> tuple[bool, str]:
    """Whether a library model that is not enough is "not a library effect" (the rule).

    Parameters
    ----------
    red_base, red_library : reduced chi-square of the base model and of the library's best.
    probe_red : reduced chi-square of the best generic probe (on the base, in the library
        effect's stead), or None when no probe was fitted.
    probe_gain_bic : the probe's dBIC minus the library model's (both against the base).
    probe_passes : the probe passes the diagnosis' own gates (parameters away from off,
        a gain where the base residual is, dBIC below the threshold).
    library_equivalent : the probe's fit is a shape the library names (a damper curve whose
        knee sits at its lower bound is an asymmetric linear damper).

    Returns
    -------
    (outside, reason) : ``outside`` True for "not a library effect", and why in words.
    """
    share = _excess_share(red_base, red_library)
    if (probe_red is not None and probe_passes and not library_equivalent
            and probe_gain_bic is not None and probe_gain_bic < -THRESHOLD
            and probe_red - 1.0 <= PROBE_LEFT * (red_library - 1.0)):
        return True, (f"a generic probe leaves {probe_red:.2f} where the library's best leaves "
                      f"{red_library:.2f} (dBIC {probe_gain_bic:.0f} against it)")
    if math.isfinite(share) and share < LIBRARY_SHARE and red_library >= FAR_ABOVE:
        return True, (f"the library's best removes only {100 * share:.0f} % of the excess and "
                      f"leaves {red_library:.2f} (RMS {math.sqrt(red_library):.1f}x the noise)")
    return False, ("the library's best removes "
                   + (f"{100 * share:.0f} %" if math.isfinite(share) else "none")
                   + " of the excess and no generic probe explains much more")


def _probe_candidates(b: _Base, setup: _Setup, names=PROBES) -> list:
    """Each generic family from the best of its start grid, screened; the best refitted."""
    import time

    from halfcar.effects import get_effect, start_grid

    kw = setup.fit_kw()
    base_bic = bic(_rss_result(b.drives, b.fit), len(b.fit.names))
    screened = []
    for name in names:
        t0 = time.process_time()
        try:
            eff = get_effect(name)
            grid = [eff, *_probe_grid(eff, start_grid)]
            start = best_start(b.drives, b.fit, b.road, grid, offsets=(), keep=len(grid),
                               **kw)[0]
            t1 = time.process_time()
            rss, at_step = screen_effect(b.drives, b.fit, b.road, start,
                                         iterations=PROBE_SCREEN_STEPS, **kw)
        except _CANDIDATE_FAILURES as exc:  # a probe that diverges is no verdict's business
            setup.say(f"probe {name}: {exc}")
            continue
        k = len(_effect_names(eff, setup.parameters)) + len(b.fit.names) - len(setup.parameters)
        screened.append((bic(rss, k) - base_bic, eff, at_step))
        setup.say(f"probe {name}: screened dBIC {screened[-1][0]:.1f} (grid of {len(grid)} "
                  f"{t1 - t0:.1f} s, screening {time.process_time() - t1:.1f} s CPU)")
    out = []
    screened.sort(key=lambda x: x[0])
    for _, eff, at_step in screened[:1]:  # one refit: the probe must not multiply the time
        t0 = time.process_time()
        try:
            res = fit_with_effect(b.drives, b.fit, b.road, at_step, coarse=False,
                                  max_evaluations=PROBE_EVALUATIONS, **kw)
            out.append(_candidate(b, eff, res))
        except _CANDIDATE_FAILURES as exc:
            setup.say(f"probe {eff.name}: refit failed ({exc})")
            continue
        setup.say(f"probe {eff.name}: refitted ({time.process_time() - t0:.1f} s CPU)")
    return out


def _probe_grid(eff, start_grid) -> list:
    """The starts of a generic family's probe (:data:`MOUNT_GRID`, else ``start_grid``)."""
    if eff.name == "mounted_mass":
        import itertools

        keys = list(MOUNT_GRID)
        return [eff.replace(**dict(zip(keys, v, strict=True)))
                for v in itertools.product(*MOUNT_GRID.values())]
    return start_grid(eff, points=PROBE_GRID_POINTS)


#: What a candidate's fit (library effect, user's plug-in or generic probe) may raise without
#: failing the diagnosis: one that diverges (a stiff mount the force step does not resolve:
#: FloatingPointError) is that candidate's error, reported with it, not the drive's.
_CANDIDATE_FAILURES = (FitError, ValueError, ArithmeticError, np.linalg.LinAlgError)


def _library_equivalent(c: Candidate) -> bool:
    """The probe's fit is a shape a library effect has: a damper curve whose knee sits at its
    lower bound (a linear damper, asymmetric: ``damper_asymmetry``)."""
    if c.name == "damper_curve":
        from halfcar.effects import get_effect

        lo = get_effect("damper_curve").parameters["v_knee"].lower
        return c.parameters.get("v_knee", {}).get("value", math.inf) <= 2.0 * lo
    return False


def _probe_text(c: Candidate) -> str:
    """What a fitted probe says, in physical terms."""
    p = {k: v["value"] for k, v in c.parameters.items()}
    se = {k: v["std_error"] for k, v in c.parameters.items()}
    if c.name == "damper_curve":
        parts = []
        for key, stroke in (("r_compression", "compression"), ("r_rebound", "rebound")):
            r = p.get(key, 1.0)
            word = "lower" if r < 1 else "higher"
            parts.append(f"{100 * abs(1 - r):.0f} % {word} than linear in {stroke}")
        return (f"a damper force whose slope above {p.get('v_knee', math.nan):.2f} m/s is "
                + " and ".join(parts)
                + (" (digressive: a blow-off valve)" if max(p.get("r_compression", 1),
                                                             p.get("r_rebound", 1)) < 1
                   else ""))
    if c.name == "mounted_mass":
        x = p.get("x", 0.0)
        where = f"{abs(x):.2f} m {'ahead of' if x >= 0 else 'behind'} the CG"
        return (f"an extra mode at {p.get('freq', math.nan):.2f} +- {se.get('freq', 0):.2g} "
                f"Hz, damping ratio {p.get('zeta', math.nan):.2f}, a mass of "
                f"{p.get('mass', math.nan):.0f} +- {se.get('mass', 0):.2g} kg {where} (a mass "
                "on a compliant mount, or a compliant phone holder)")
    return _params_text(c)


def probe_beyond_library(diag: Diagnosis, probes=PROBES) -> Diagnosis:
    """When the library is not enough, try the generic families, decide the rung and describe
    the residual (in place; also returned).

    Runs only when the verdict's model leaves a reduced chi-square of at least
    :data:`NEAR_NOISE` (``partly``, ``unexplained``, a refusal; at a phone's 10 Hz the F limit
    of "consistent with noise" can lie above it, so ``adequate`` alone does not stop it), and
    never on an ``ambiguous`` verdict. The best generic family (one refit) is judged against
    the base by the diagnosis' own rules; :func:`beyond_library` then says whether the
    library's best is ``<effect> (partly)`` or ``outside_library`` ("not a library effect
    (closest: X, explains N % of the excess)"). The residual of the verdict's model is
    described in physical terms (:func:`halfcar.analysis.residual_description.
    describe_residual`). The summary is rewritten.

    Parameters
    ----------
    diag : a diagnosis from :func:`diagnose` (its ``context`` holds the whitened drives and
        the base model).
    probes : names of the generic families to try (default :data:`PROBES`).
    """
    from halfcar.analysis.residual_description import describe_residual

    ctx = diag.context
    if ctx is None or diag.verdict == "ambiguous" \
            or not diag.remaining_reduced_chi2 >= NEAR_NOISE:
        return diag
    b, setup = ctx.base, ctx.setup
    setup.say("the library is not enough: trying the generic families " + ", ".join(probes))
    fitted = _probe_candidates(b, setup, tuple(probes))
    closest, red_lib = _closest(diag)
    lib_dbic = 0.0
    if diag.effect is not None:
        lib_dbic = next(c.delta_bic for c in diag.ranked if c.name == diag.effect)
        if diag.second is not None and diag.second.effect is not None and len(diag.named) > 1:
            lib_dbic += next(c.delta_bic for c in diag.second.ranked
                             if c.name == diag.second.effect)
    elif closest is not None:
        lib_dbic = next(c.delta_bic for c in diag.ranked if c.name == closest)
    top = min(fitted, key=lambda c: c.chi2) if fitted else None
    red_lib_eff = red_lib if math.isfinite(red_lib) else diag.reduced_chi2
    outside, reason = beyond_library(
        diag.reduced_chi2, red_lib_eff,
        None if top is None else top.reduced_chi2,
        None if top is None else top.delta_bic - min(lib_dbic, 0.0),
        top is not None and not top.rejected,
        top is not None and _library_equivalent(top))
    diag.probe = None if top is None else {
        "effect": top.name, "tried": list(probes), "parameters": top.parameters,
        "reduced_chi2": top.reduced_chi2, "delta_bic": top.delta_bic,
        "explained_share": _excess_share(diag.reduced_chi2, top.reduced_chi2),
        "rejected": list(top.rejected), "library_equivalent": _library_equivalent(top),
        "describes": _probe_text(top), "fit_percent_mean": top.fit_percent_mean}
    if diag.probe is not None:
        diag.probe["rule"] = reason
    if outside and (closest is not None or (top is not None and not top.rejected)):
        diag.verdict, diag.verdict_kind = "outside_library", "outside_library"
        diag.closest = closest
        diag.explained_share = (_excess_share(diag.reduced_chi2, red_lib)
                                if math.isfinite(red_lib) else 0.0)
        diag.outside_reason = reason
        diag.effect, diag.partly, diag.named = None, False, []
        diag.adequate = False
    # what the linear model misses when no library effect is named (outside the library,
    # unexplained: the closest library model may hide part of it, as dry friction hides a
    # digressive damper's knee); what remains after the named effect when it is partly
    res, sc = _verdict_model(diag) if diag.verdict != "outside_library" else (b.fit, b.score)
    try:
        diag.residual_description = describe_residual(b.drives[0], res, b.road,
                                                       sc.windows[0] if sc.windows else None)
    except _CANDIDATE_FAILURES as exc:
        setup.say(f"residual description skipped: {exc}")
    diag.summary = summarize(diag)
    return diag


def _effect_of(name, res: FitResult):
    return next(e for e in res.effects if e.name == name)


@single_threaded
def diagnose(drives, vehicle: VehicleParams | None = None, road: Road | None = None, *,
             candidates=None,
             parameters=BASE_PARAMETERS, effects=(), nuisance=None,
             mount: ImuMount | None = None, threshold: float = THRESHOLD, refit: int = 3,
             evidence: bool = True, sim_rate: float = SIM_RATE, prune: bool = True,
             progress=None, sensor: SensorChain | None = None, bounds=None,
             second: bool = True, probe: bool | tuple = True) -> Diagnosis:
    """Name the library effect the data call for, or say why none can be named.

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
    second : when the named effect leaves the residual above the noise, look for a second
        effect the same way, from the model with the first (forward selection).
    probe : when the library is not enough (the verdict's model leaves the residual above
        the noise), try the generic families (:data:`PROBES`), decide between ``<effect>
        (partly)`` and ``outside_library``, and describe the residual in physical terms
        (:func:`probe_beyond_library`; False: the library's ladder alone; a tuple of family
        names: those instead of :data:`PROBES`).

    Returns
    -------
    Diagnosis
        ``verdict`` is an effect name, ``"none"``, ``"ambiguous"``, ``"unexplained"`` or
        ``"outside_library"`` (the ladder of docs/diagnose.md; ``verdict_kind`` its rung);
        ``partly``, ``adequate``, ``refused`` qualify it.
    """
    from halfcar import effects as lib
    if vehicle is None or road is None:
        raise TypeError("diagnose() needs the vehicle and the road (for a scenario or an "
                        "Experiment: Experiment.diagnose)")
    drives = [drives] if isinstance(drives, Drive) else list(drives)
    if nuisance is None:
        nuisance = DIAGNOSIS_NUISANCE + (SENSOR_NUISANCE if sensor is None else ())
    active = list(effects)
    setup = _Setup(list(parameters) + [n for e in active for n in _effect_names(e)],
                   tuple(nuisance), mount, sim_rate, sensor, bounds, _n_samples(drives),
                   progress or (lambda m: None))
    setup.say(f"calibrating the base model ({', '.join(setup.parameters)}) on {setup.n} "
              "samples")
    b = _calibrate_base(drives, vehicle, road, setup, active, candidates)
    setup.say(f"base model: fit {_mean(b.score.fit_percent):.1f} %, reduced chi-square "
              f"{b.score.reduced_chi2:.2f}")
    if candidates is None:
        candidates = lib.available_effects()
    taken = {e.name for e in active}
    effs = [e for e in (lib.get_effect(c) if isinstance(c, str) else c for c in candidates)
            if e.name not in taken]
    screened = _screen_candidates(b, setup, effs)
    ranked = _refit_candidates(b, setup, screened, refit=refit, prune=prune,
                               aligned_by=b.aligned_by, threshold=threshold)
    b = _restart_base(b, setup, ranked, active)
    diag = _conclude(b, ranked, setup, threshold)
    sub = first = None
    if second and diag.effect is not None and not diag.remaining_reduced_chi2 < b.limit \
            and len(effs) > 1:
        sub = _second_effect(diag, b, setup, effs, threshold, refit)
        top = diag.top
        first = top.name
        if sub.restarted_from is not None and sub.base.chi2 < top.result.chi2 - 0.5:
            # the forward step found a better fit of the first effect alone (from a joint
            # fit): the verdict rests on it (calibration bench #85: the asymmetry's own refit
            # stuck at 9.6x the noise, its restart at 1.2x)
            setup.say(f"  a better fit of {top.name}: chi-square {top.result.chi2:.1f} -> "
                      f"{sub.base.chi2:.1f}")
            fresh = _candidate(b, _effect_of(top.name, sub.base), sub.base)
            fresh.screened_delta_bic = top.screened_delta_bic
            ranked[next(i for i, c in enumerate(ranked) if c is top)] = fresh
            diag = _conclude(b, ranked, setup, threshold)
    if evidence:
        for c in ranked[:refit]:
            if c.result is not None:
                c.evidence = _evidence(b.drives[0], b.fit, c.result, b.road, mount, sensor)
    if sub is not None:
        diag.second = sub
        if sub.effect is not None and diag.effect == first:
            diag.named.append(sub.effect)
            for k in ("remaining_reduced_chi2", "remaining_noise_ratio", "remaining_where",
                      "adequate", "partly"):
                setattr(diag, k, getattr(sub, k))
            _set_kind(diag)
    if diag.verdict in ("none", "unexplained") and not diag.noise_consistent:
        diag.hints = sparse_hints(b.drives[0], b.fit, b.road, mount)
    diag.context = _ProbeContext(b, setup)
    if probe:
        probe_beyond_library(diag, PROBES if probe is True else tuple(probe))
    diag.summary = summarize(diag)
    return diag


def _refit_anyway(effect, screened_dbic: float, threshold: float) -> bool:
    """A user's plug-in (:func:`halfcar.effects.is_user_effect`) whose screening beats the
    threshold: refitted whatever the refit budget and the pruning say."""
    from halfcar.effects import is_user_effect

    return is_user_effect(effect) and screened_dbic < -threshold


def _plug_in_start(drives, base, road, at_step, **kw):
    """The refit's start for a plug-in: the best of its screening step and a grid over its
    parameters (:func:`halfcar.effects.start_grid`), by one batched evaluation
    (:func:`best_start`, the bump arrival kept): the screening's few steps from the typical
    values can end in a far minimum (at 10 Hz a 3 Hz mount mode was fitted at its 7 Hz
    alias)."""
    from halfcar.effects import start_grid

    try:
        starts = [at_step, *start_grid(at_step)]
        return best_start(drives, base, road, starts, offsets=(), keep=len(starts), **kw)[0]
    except _CANDIDATE_FAILURES:
        return at_step


def _second_effect(diag, b: _Base, setup: _Setup, effs, threshold, refit):
    """Step 6 (forward selection): the model with the named effect as the new base; a second
    effect is named only if it earns its parameters by the same rules."""
    top = diag.top
    first = _effect_of(top.name, top.result)
    params2 = setup.parameters + _effect_names(first)
    setup2 = _Setup(params2, setup.nuisance, setup.mount, setup.sim_rate, setup.sensor,
                    setup.bounds, setup.n, setup.say)
    b2 = _Base(top.result, b.drives, b.road, top.score, b.n_quiet, b.limit)
    rest = [e for e in effs if e.name != first.name]
    setup.say(f"a second effect beside {first.name}?")
    screened = _screen_candidates(b2, setup2, rest)
    # one refit, the best screened: a second effect must stand out of what remains
    ranked = _refit_candidates(b2, setup2, screened, refit=1, prune=True, lead_always=False,
                               threshold=threshold, max_refits=2)
    # ... and out of the first effect's best refit: the joint fits' vehicle, first effect and
    # nuisances restart the model with the first alone (calibration bench #85: a spring
    # "earned" dBIC -11749 beside an asymmetry refit stuck at reduced chi-square 9.6)
    b2 = _restart_base(b2, setup2, ranked, [first])
    sub = _conclude(b2, ranked, setup2, threshold)
    return sub


def _conclude(b: _Base, ranked, setup: _Setup, threshold: float) -> Diagnosis:
    """Step 5: the verdict ladder (none, an effect, partly, ambiguous, unexplained)."""
    ranked.sort(key=lambda c: (c.error is not None, c.result is None, c.delta_bic))
    bs = b.score
    noise_ok = bs.reduced_chi2 < b.limit
    passing = [c for c in ranked if c.result is not None and not c.rejected
               and c.delta_bic < -threshold]
    # The weights are shared among the models the evidence allows: a candidate the gates
    # refuse (its parameter at its off value, no gain where the residual was) is not weighed,
    # else a refused refit that only escaped the base's minimum keeps p ~ 1 in the JSON.
    weighed = [c for c in ranked if c.result is not None and not c.rejected]
    # calibrated by the temperature the calibration bench fitted (criterion, one place)
    probs = weights({"none": 0.0, **{c.name: c.delta_bic for c in weighed}},
                    WEIGHT_TEMPERATURE)
    for c in ranked:
        c.probability = probs.get(c.name, math.nan)
    diag = Diagnosis("none", b.fit, bs.fit_percent, bs.bic, setup.n, ranked, noise_ok,
                     bs.reduced_chi2, [], [], threshold)
    diag.limit = b.limit
    diag.probabilities = probs
    diag.white = bs.white
    diag.where = _cell_name(bs.worst[0]) if bs.worst[0] is not None else None
    diag.restarted_from = getattr(b, "restarted_from", None)
    diag.at_bound = nuisance_at_bound(b.fit)
    diag.cutoff_confounds = cutoff_confounds(b.fit, [c.name for c in ranked])
    final = bs
    if passing:
        top = passing[0]
        rivals = [c for c in passing[1:] if c.delta_bic - top.delta_bic < AMBIGUITY]
        if rivals:
            diag.verdict = "ambiguous"
            diag.ambiguous = [top.name] + [c.name for c in rivals]
        else:
            diag.verdict = top.name
            diag.effect = top.name
            final = top.score
        if top is not ranked[0]:  # the named one first: the report reads the top
            ranked.remove(top)
            ranked.insert(0, top)
    elif not noise_ok and bs.reduced_chi2 >= NEAR_NOISE:
        diag.verdict = "unexplained"
    diag.remaining_reduced_chi2 = final.reduced_chi2
    diag.remaining_where = (_cell_name(final.worst[0]) if final.worst[0] is not None
                            else None)
    diag.remaining_noise_ratio = math.sqrt(max(final.reduced_chi2, 0.0))
    diag.partly = diag.effect is not None and final.reduced_chi2 >= NEAR_NOISE
    # "partly" and "adequate" never both: on a short drive the F limit of "consistent with
    # noise" can exceed NEAR_NOISE (2.4 at 150 samples), where an out-of-library damper
    # imitated by dry friction would otherwise be named, partly, and adequate at once.
    diag.adequate = bool(final.reduced_chi2 < b.limit and final.white and not diag.partly)
    diag.named = [diag.effect] if diag.effect is not None else []
    if (diag.effect is not None and _mean(final.fit_percent) < REFUSE_FIT_PERCENT
            and final.reduced_chi2 > REFUSE_REDUCED_CHI2):
        diag.refused = (f"the model explains too little to name an effect (fit "
                        f"{_mean(final.fit_percent):.1f} %, reduced chi-square "
                        f"{final.reduced_chi2:.1f} even with {diag.effect})")
        diag.verdict, diag.effect, diag.partly, diag.named = "unexplained", None, False, []
        diag.adequate = False
        # the verdict's model is the base model again
        diag.remaining_reduced_chi2 = bs.reduced_chi2
        diag.remaining_noise_ratio = math.sqrt(max(bs.reduced_chi2, 0.0))
        diag.remaining_where = diag.where
    _set_kind(diag)
    return diag


def cutoff_confounds(fit: FitResult, candidates) -> dict | None:
    """The doubt a fitted sensor low-pass leaves: when the base fit's ``sensor_cutoff`` lies
    below the calibrated car's lower wheel-hop frequency, it damps the hop as the effects of
    :data:`CUTOFF_IMITATES` would, and the drive cannot tell them apart (the cutoff is a
    nuisance because the scenario does not state ``imu.sensor``).

    Returns ``{"cutoff_hz", "wheel_hop_hz", "effects"}`` (the candidates among
    :data:`CUTOFF_IMITATES`), or None when no cutoff was fitted, it lies above the hop, or no
    such effect is a candidate.
    """
    cuts = [float(nu["sensor_cutoff"]) for nu in fit.nuisance if "sensor_cutoff" in nu]
    effects = [n for n in CUTOFF_IMITATES if n in set(candidates)]
    if not cuts or not effects:
        return None
    # the two highest modes of the half car are the axles' hop (tyre and suspension springs)
    hop = float(np.min(modes(fit.vehicle).undamped_hz[0, 2:]))
    if not min(cuts) < hop:
        return None
    return {"cutoff_hz": min(cuts), "wheel_hop_hz": hop, "effects": effects}


def nuisance_at_bound(fit: FitResult) -> list[str]:
    """The fit's nuisance terms that sit on a bound of theirs, each ``"name = value (bound
    lo..hi)"`` (calibration bench #26: both accelerometer gains on their -5 % bound took up
    part of a 0.81 m lever arm, and the drive was called `none`)."""
    out = []
    for s, v in zip(fit.specs, fit.values, strict=True):
        if s.kind != "nuisance" or s.name == "t_bump":
            continue
        lo, hi = float(s.lower), float(s.upper)
        if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
            continue
        tol = 1e-3 * (hi - lo)
        # a cutoff on its upper bound is a filter the drive does not show: no doubt
        if v - lo <= tol or (hi - v <= tol and s.name != "sensor_cutoff"):
            unit = "" if s.unit in ("", "1") else f" {s.unit}"  # "1": dimensionless
            out.append(f"{s.label} = {float(v):.4g}{unit} (bound {lo:g}..{hi:g})")
    return out


def _excess_share(red_base: float, red_after: float) -> float:
    """Share of the base residual's excess over the noise (reduced chi-square above 1) that a
    model leaving ``red_after`` removes, in [0, 1] (nan when the base has no excess)."""
    excess = red_base - 1.0
    if not excess > 0:
        return math.nan
    return float(min(max((red_base - red_after) / excess, 0.0), 1.0))


def _set_kind(diag: Diagnosis) -> None:
    """The rung of the ladder (``verdict_kind``) and the share of the excess the verdict's
    model removes, from the verdict's fields (in place)."""
    if diag.verdict_kind == "outside_library":
        return
    if diag.refused:
        kind = "refusal"
    elif diag.effect is not None:
        kind = "partly" if diag.partly else "effect"
    elif diag.verdict in ("ambiguous", "unexplained"):
        kind = diag.verdict
    else:
        kind = "none"
    diag.verdict_kind = kind
    diag.explained_share = (_excess_share(diag.reduced_chi2, diag.remaining_reduced_chi2)
                            if diag.effect is not None else 0.0)


@dataclass
class _Score:
    """What is measured of one fitted model on the whitened drives."""

    chi2: float
    k: int
    n: int
    bic: float  # the profiled BIC (reported; the comparison is criterion.delta_bic)
    reduced_chi2: float
    tau: float
    c_hat: float
    fit_percent: dict
    cells: dict  # (drive, channel, phase) -> (samples, chi-square)
    worst: tuple  # (cell, excess chi-square over the noise) of the largest excess
    white: bool
    windows: list = field(default_factory=list)  # per drive: phase -> sample mask


def _score(drives, res: FitResult, ref: _Score | None) -> _Score:
    """Criterion inputs of ``res``: one simulation gives its chi-square, dispersion, fit %,
    the chi-square per channel and phase (the phases of ``ref``'s alignment, or its own) and
    whether each channel's residual is white (correlation time below :data:`TAU_WHITE`)."""
    preds = res.predictions(drives)
    segs, cells, rss, wins_own = [], {}, {}, []
    white = True
    for di, (d, pred) in enumerate(zip(drives, preds, strict=True)):
        win = ref.windows[di] if ref is not None else _windows(d, res, di)
        if ref is None:
            wins_own.append(win)
        for c in d.channels:
            e = d.channels[c] - pred[c]
            rss[(di, c)] = (d.t.size, float(e @ e))
            w = e / res.noise[di][c]
            segs.append(w)
            for p, m in win.items():
                cells[(di, c, p)] = (int(m.sum()), float(w[m] @ w[m]))
            if autocorrelation_time(w) >= TAU_WHITE:
                white = False
    k = len(res.names)
    n = sum(nc for nc, _ in rss.values())
    chi2 = float(sum(float(s @ s) for s in segs))
    disp = dispersion(segs, max(n - k, 1))
    excess = {cell: chi - nc for cell, (nc, chi) in cells.items()}
    worst = max(excess.items(), key=lambda kv: kv[1]) if excess else (None, 0.0)
    wins = ref.windows if ref is not None else wins_own
    return _Score(chi2, k, n, bic(rss, k), disp["reduced_chi2"], disp["tau"], disp["c_hat"],
                  _fit_percent(drives[0], res, preds[0]), cells, worst, white, wins)


def _windows(d: Drive, res: FitResult, di: int) -> dict:
    """Phase masks (approach, front-axle event, rear-axle event, free decay) of a drive."""
    from halfcar.analysis.compare import mode_table, phase_windows, response_time

    nu = res.nuisance[di]
    road = res.road if res.road is not None else res.problem.road
    feats = road.features
    bump_len = (feats[-1][1] - feats[0][0]) if feats else 0.0
    body = [m for m in mode_table(res.vehicle) if m["name"].startswith("body")]
    period = max(response_time(m) for m in body) if body else 1.0
    speed = d.speed * nu.get("speed_scale", 1.0)
    win = phase_windows(nu["t_bump"], speed, float(np.max(np.asarray(res.vehicle.wheelbase))),
                        bump_len, period, d.t[-1])
    win.pop("_end")
    return {p: (d.t >= a) & (d.t < b) for p, (a, b) in win.items()}


def _cell_name(cell) -> str:
    di, c, p = cell
    return f"{c} in the {p}" + (f" of drive {di + 1}" if di else "")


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


def verdict_text(d: Diagnosis) -> str:
    """The verdict in one phrase: ``none``, ``<effect>`` (``a + b`` for two), ``<effect>
    (partly)``, ``ambiguous (a or b)``, ``unexplained`` (``... (refused ...)``)."""
    if d.effect is not None:
        return " + ".join(d.named or [d.effect]) + (" (partly)" if d.partly else "")
    if d.verdict_kind == "outside_library":
        if d.closest is None:
            return "not a library effect"
        share = d.explained_share
        return (f"not a library effect (closest: {d.closest}, explains "
                + (f"{100 * share:.0f} %" if math.isfinite(share) else "none")
                + " of the excess)")
    if d.verdict == "ambiguous":
        return f"ambiguous ({' or '.join(d.ambiguous)})"
    if d.refused:
        return "unexplained (refused: the model explains too little to name an effect)"
    return d.verdict


def _params_text(c: Candidate) -> str:
    return ", ".join(f"{k} = {p['value']:.4g} +- {p['std_error']:.2g} {p['unit']}"
                     for k, p in c.parameters.items())


def _noise_tag(red: float, d: Diagnosis) -> str:
    return (" (consistent with sensor noise)" if red < d.limit
            else " (larger than sensor noise)")


def summarize(d: Diagnosis) -> list[str]:
    """Plain-language lines of a diagnosis: the base model, the verdict on the ladder
    (none, an effect, partly, ambiguous, unexplained, refused) and what remains."""
    lines = [f"base model calibrated: fit {_mean(d.base_fit_percent):.1f} %, reduced "
             f"chi-square {d.reduced_chi2:.2f}{_noise_tag(d.reduced_chi2, d)}"]
    if d.at_bound:
        lines.append("  warning: " + "; ".join(d.at_bound) + " -- a nuisance on its bound is "
                     "no plausible sensor: it may hold part of a missing effect")
    cc = d.cutoff_confounds
    if cc and not set(cc["effects"]) & set(d.named):
        lines.append(f"  note: the fitted sensor low-pass ({cc['cutoff_hz']:.1f} Hz) lies below "
                     f"the wheel hop ({cc['wheel_hop_hz']:.1f} Hz): it damps the hop as "
                     f"{' or '.join(cc['effects'])} would, and this drive cannot tell them "
                     "apart (state imu.sensor.cutoff_hz to separate them)")
    if d.restarted_from:
        lines.append(f"  (the base model was refitted from {d.restarted_from}'s fit, which "
                     "found a better base optimum)")
    by = {c.name: c for c in d.ranked}
    if d.effect is not None:
        c = by[d.effect]
        lines.append(f"missing effect: {c.name}{' (partly)' if d.partly else ''} (dBIC "
                     f"{c.delta_bic:.1f}, probability {c.probability:.2f}; fit "
                     f"{_mean(d.base_fit_percent):.1f} % -> {c.fit_percent_mean:.1f} %; "
                     f"reduced chi-square {d.reduced_chi2:.2f} -> {c.reduced_chi2:.2f}"
                     f"{_noise_tag(c.reduced_chi2, d)}; {_params_text(c)})")
        lines += [f"  evidence: {e}" for e in c.evidence]
        sec = d.second
        if sec is not None and sec.effect is not None:
            c2 = next(x for x in sec.ranked if x.name == sec.effect)
            lines.append(f"second missing effect: {c2.name} (dBIC {c2.delta_bic:.1f} against "
                         f"the model with {c.name}; reduced chi-square {c.reduced_chi2:.2f} -> "
                         f"{c2.reduced_chi2:.2f}{_noise_tag(c2.reduced_chi2, d)}; "
                         f"{_params_text(c2)})")
        if d.partly:
            lines.append(f"partly: what remains is still {d.remaining_noise_ratio:.1f}x the "
                         f"sensor noise (RMS), mostly in {d.remaining_where}; the library "
                         "explains part of the residual, not all of it")
        others = [x for x in d.ranked[1:] if x.result is not None
                  and math.isfinite(x.delta_bic)]
        if others:
            lines.append(f"runner-up: {others[0].name} (dBIC {others[0].delta_bic:.1f}, "
                         f"probability {others[0].probability:.2f})")
    elif d.verdict_kind == "outside_library":
        lines.append(f"{verdict_text(d)}: {d.outside_reason}; the library effect is not "
                     "named (the lab adds nothing)")
    elif d.verdict == "ambiguous":
        named = [by[n] for n in d.ambiguous]
        lines.append("ambiguous: " + " and ".join(f"{c.name} (dBIC {c.delta_bic:.1f})"
                                                  for c in named)
                     + f" explain the residual equally well (within dBIC {AMBIGUITY:g}); "
                     "these data do not tell them apart")
    elif d.refused:
        lines.append(f"unexplained: {d.refused}")
    elif d.verdict == "unexplained":
        best = next((c for c in d.ranked if c.result is not None), None)
        why = ""
        if best is not None:
            why = (f" (best: {best.name}, dBIC {best.delta_bic:.1f}"
                   + (f": {best.rejected[0]}" if best.rejected else "") + ")")
        lines.append(f"unexplained: no library effect explains the residual{why}; it is "
                     f"{math.sqrt(max(d.reduced_chi2, 0)):.1f}x the sensor noise (RMS), "
                     f"mostly in {d.where}")
        lines += [f"  hint: {h.describe()}" for h in d.hints]
    elif d.noise_consistent:
        lines.append("no significant effect is missing: the residual is consistent with noise")
    else:
        lines.append("no significant effect is missing: the residual is near the noise "
                     f"({math.sqrt(max(d.reduced_chi2, 0)):.2f}x its RMS, below "
                     f"{math.sqrt(NEAR_NOISE):.2f}x)")
        lines += [f"  hint: {h.describe()}" for h in d.hints]
    if d.probe is not None:
        pr = d.probe
        share = pr["explained_share"]
        lines.append(f"generic probe ({', '.join(pr['tried'])}; the best refitted): "
                     f"{pr['effect']} leaves a reduced chi-square {pr['reduced_chi2']:.2f} "
                     f"(explains " + (f"{100 * share:.0f} %" if math.isfinite(share) else "none")
                     + f" of the excess, dBIC {pr['delta_bic']:.1f}): {pr['describes']}"
                     + (f"; not counted: {pr['rejected'][0]}" if pr["rejected"] else "")
                     + ("; a shape the library has" if pr["library_equivalent"] else ""))
    if d.residual_description is not None:
        what = (f"what remains after {' + '.join(d.named)}" if d.named
                else "what the base model misses")
        lines.append(f"{what}, in physical terms:")
        lines += [f"  {x}" for x in d.residual_description["text"]]
    if not d.adequate:
        lines.append(f"adequate: no (the model with the verdict leaves a reduced chi-square "
                     f"{d.remaining_reduced_chi2:.2f}; noise: below {d.limit:.2f}"
                     + ("" if d.remaining_reduced_chi2 >= d.limit else ", but not white")
                     + ")")
    return lines


__all__ = ["AMBIGUITY", "BASE_PARAMETERS", "DIAGNOSIS_NUISANCE", "FAR_ABOVE", "LIBRARY_SHARE",
           "MIN_Z_OFF", "NEAR_NOISE", "PROBES", "PROBE_LEFT", "PRUNE_MARGIN", "THRESHOLD",
           "Candidate", "Diagnosis", "align", "best_start", "beyond_library", "diagnose",
           "effect_grid", "fit_with_effect", "global_alignment", "probe_beyond_library",
           "sparse_hints", "verdict_text"]
