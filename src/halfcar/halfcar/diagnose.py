"""Which physical effect is the model missing? Calibrate, try each effect, rank by evidence.

Procedure (:func:`diagnose`):

1. Calibrate the base model (``kfs, krs, bf, br`` and alignment nuisances) to
   the drive. A mere parameter mismatch ends here: calibration fixes it.
2. Screen every candidate effect with one bounded Gauss-Newton step from the
   calibrated model with the effect at its typical magnitude (one batched
   simulation per effect), then refit the most promising ``refit`` candidates
   fully, starting from their screening step.
3. Rank the candidates by the Bayesian information criterion with the
   *measured* noise level (the residuals are whitened by a noise std estimated
   from the data, so ``chi2`` is a true chi-square):
   ``BIC = chi2 + k ln n``. ``dBIC = BIC_effect - BIC_base``; by Kass & Raftery's
   scale ``dBIC < -10`` is very strong evidence.
4. Verdict: the top effect when its ``dBIC`` beats ``-threshold``; otherwise
   ``none`` -- the residual is consistent with sensor noise, or nothing in the
   library explains it (then a sparse regression of the residual on candidate
   force terms, :mod:`halfcar.sparse`, hints at its form).

Accelerometer biases are *not* nuisance terms here: a constant accelerometer
offset is physically indistinguishable from a tilted sensor (gravity leaks
into x), so it is left for the ``sensor_tilt`` effect to explain.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .compare import compare
from .fit import Drive, FitError, FitProblem, FitResult, calibrate
from .imu import ImuMount
from .params import GRAVITY, VehicleParams
from .road import Road
from .sparse import axle_residual_forces, explain_residual

BASE_PARAMETERS = ("kfs", "krs", "bf", "br")
DIAGNOSIS_NUISANCE = ("t_bump", "gyro_bias", "speed_scale")
#: dBIC below -THRESHOLD names an effect (Kass & Raftery: > 10 is "very strong").
THRESHOLD = 10.0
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
    evidence: list = field(default_factory=list)

    def to_dict(self) -> dict:
        return {"name": self.name, "parameters": self.parameters, "chi2": self.chi2,
                "k": self.k, "bic": self.bic, "delta_bic": self.delta_bic,
                "fit_percent": self.fit_percent, "fit_percent_mean": self.fit_percent_mean,
                "evidence": self.evidence, "error": self.error}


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
        }


def _mean(d: dict) -> float:
    return float(np.mean(list(d.values()))) if d else float("nan")


def _fit_percent(drive: Drive, result: FitResult) -> dict:
    from .compare import fit_percent

    pred = result.predictions([drive])[0]
    return {c: fit_percent(drive.channels[c], pred[c]) for c in drive.channels}


def _n_samples(drives) -> int:
    return int(sum(d.t.size * len(d.channels) for d in drives))


def _effect_names(effect, parameters):
    return list(parameters) + [f"{effect.name}.{p}" for p, spec in effect.parameters.items()
                               if spec.fit]


def fit_with_effect(drives, base: FitResult, road: Road, effect, *, parameters=BASE_PARAMETERS,
                    nuisance=DIAGNOSIS_NUISANCE, mount=None, max_evaluations=200,
                    sim_rate=SIM_RATE) -> FitResult:
    """Refit ``parameters`` plus every fittable parameter of ``effect`` from ``base``."""
    t_bump0 = [n["t_bump"] for n in base.nuisance]
    return calibrate(drives, base.vehicle, road, _effect_names(effect, parameters),
                     effects=[effect], nuisance=nuisance, mount=mount, t_bump0=t_bump0,
                     reweight=False, max_evaluations=max_evaluations, sim_rate=sim_rate)


def screen_effect(drives, base: FitResult, road: Road, effect, *, parameters=BASE_PARAMETERS,
                  nuisance=DIAGNOSIS_NUISANCE, mount=None, sim_rate=SIM_RATE):
    """Predicted chi-square after one bounded Gauss-Newton step with ``effect`` added.

    Returns ``(chi2, effect_at_step)``: the effect with its parameters moved by the step.
    """
    import scipy.optimize

    prob = FitProblem(drives, base.vehicle, road, _effect_names(effect, parameters),
                      effects=[effect], nuisance=nuisance, mount=mount,
                      t_bump0=[n["t_bump"] for n in base.nuisance], sim_rate=sim_rate)
    prob.set_sigma(base.noise)
    z0 = prob.z0
    r0 = prob.residuals(z0)
    J = prob.jacobian(z0, r0)
    step = scipy.optimize.lsq_linear(J, -r0, bounds=(prob.lower - z0, prob.upper - z0))
    _, effs, _ = prob.unpack(z0 + step.x)
    return float(2 * step.cost), effs[0]


def quiet_noise(drive: Drive, t_bump: float, margin: float = 0.1, min_samples: int = 8) -> dict:
    """Sensor noise std per channel from the approach (the car is at rest in heave/pitch)."""
    m = drive.t < t_bump - margin
    fallback = drive.noise_std()
    if m.sum() < min_samples:
        return fallback
    return {c: float(max(np.std(v[m], ddof=1), 1e-9)) for c, v in drive.channels.items()}


def diagnose(drives, vehicle: VehicleParams, road: Road, *, candidates=None,
             parameters=BASE_PARAMETERS, nuisance=DIAGNOSIS_NUISANCE,
             mount: ImuMount | None = None, threshold: float = THRESHOLD, refit: int = 3,
             evidence: bool = True, sim_rate: float = SIM_RATE, progress=None) -> Diagnosis:
    """Name the library effect the data call for, or ``"none"``.

    Parameters
    ----------
    drives : :class:`halfcar.fit.Drive` or a list of them.
    vehicle, road, mount : what the user knows (the scenario).
    candidates : effect names or instances to try (default: the whole registry).
    parameters : base-model parameters calibrated first and refitted with each effect.
    threshold : the dBIC an effect must beat (as ``dBIC < -threshold``).
    refit : how many screened candidates get a full refit.
    evidence : compute per-phase and whiteness evidence for the top candidates.
    progress : callable taking a message string.
    """
    from . import effects as lib

    say = progress or (lambda m: None)
    drives = [drives] if isinstance(drives, Drive) else list(drives)
    n = _n_samples(drives)
    say(f"calibrating the base model ({', '.join(parameters)}) on {n} samples")
    first = calibrate(drives, vehicle, road, list(parameters), nuisance=nuisance, mount=mount,
                      reweight=False)
    # Whiten by the noise seen before the bump (a truer chi-square than the MAD guess).
    for d, nu in zip(drives, first.nuisance, strict=True):
        d.noise = quiet_noise(d, nu["t_bump"])
    base = calibrate(drives, first.vehicle, road, list(parameters), nuisance=nuisance,
                     mount=mount, reweight=False, t_bump0=[nu["t_bump"] for nu in first.nuisance])
    logn = math.log(n)
    base_bic = base.chi2 + len(base.names) * logn
    base_fp = _fit_percent(drives[0], base)
    dof = max(n - len(base.names), 1)
    red = base.chi2 / dof
    # chi2/dof of pure noise has std sqrt(2/dof); 3 sigma above 1 is "not noise".
    noise_ok = red < 1.0 + 3.0 * math.sqrt(2.0 / dof)
    say(f"base model: fit {_mean(base_fp):.1f} %, reduced chi-square {red:.2f}")

    if candidates is None:
        candidates = lib.available_effects()
    effs = [lib.get_effect(c) if isinstance(c, str) else c for c in candidates]
    screened = []
    for i, eff in enumerate(effs, 1):
        say(f"[{i}/{len(effs)}] screening {eff.name}")
        try:
            chi2, at_step = screen_effect(drives, base, road, eff, parameters=parameters,
                                          nuisance=nuisance, mount=mount, sim_rate=sim_rate)
        except (FitError, ValueError) as exc:
            screened.append((math.inf, eff, None, str(exc)))
            continue
        k = len(_effect_names(eff, parameters)) + len(base.names) - len(parameters)
        screened.append((chi2 + k * logn - base_bic, eff, at_step, None))
    screened.sort(key=lambda x: x[0])
    ranked = []
    for j, (dbic, eff, at_step, err) in enumerate(screened):
        if err is not None or j >= refit:
            ranked.append(Candidate(eff.name, {}, math.nan, 0, math.nan, dbic, {}, float("nan"),
                                    error=err or "screened only (not refitted)"))
            continue
        say(f"refitting {eff.name} (screened dBIC {dbic:.1f})")
        try:
            res = fit_with_effect(drives, base, road, at_step, parameters=parameters,
                                  nuisance=nuisance, mount=mount, sim_rate=sim_rate)
        except (FitError, ValueError) as exc:
            ranked.append(Candidate(eff.name, {}, math.nan, 0, math.nan, dbic, {}, float("nan"),
                                    error=str(exc)))
            continue
        k = len(res.names)
        bic = res.chi2 + k * logn
        fp = _fit_percent(drives[0], res)
        pars = {s.label.split(".", 1)[1]: {"value": float(v), "std_error": float(e),
                                           "unit": s.unit}
                for s, v, e in zip(res.specs, res.values, res.std_errors, strict=True)
                if s.label.startswith(eff.name + ".")}
        ranked.append(Candidate(eff.name, pars, res.chi2, k, bic, bic - base_bic, fp,
                                _mean(fp), result=res))
    ranked.sort(key=lambda c: (c.result is None, c.delta_bic))
    top = ranked[0] if ranked else None
    verdict = (top.name if top is not None and top.result is not None
               and top.delta_bic < -threshold else "none")
    if evidence:
        for c in ranked[:refit]:
            if c.result is not None:
                c.evidence = _evidence(drives[0], base, c.result, road, mount)
    hints = []
    if verdict == "none" and not noise_ok:
        hints = sparse_hints(drives[0], base, road, mount)
    diag = Diagnosis(verdict, base, base_fp, base_bic, n, ranked, noise_ok, red, hints, [],
                     threshold)
    diag.summary = summarize(diag)
    return diag


def _evidence(drive, base: FitResult, res: FitResult, road, mount) -> list[str]:
    """Plain statements of what adding the effect explains (phases, channels, whiteness)."""
    before = compare(drive, base.vehicle, road, mount=mount, nuisance=base.nuisance[0])
    after = compare(drive, res.vehicle, road, effects=res.effects, mount=mount,
                    nuisance=res.nuisance[0])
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
    from .fit import T_REF, simulate_aligned

    nuis = base.nuisance[0]
    speed = drive.speed * nuis.get("speed_scale", 1.0)
    resp = simulate_aligned(v, road, [speed], float(t[-1] - nuis["t_bump"] + T_REF + 0.1))[0]
    tau = t - nuis["t_bump"] + T_REF
    travel = resp.travel[0]
    vel = np.gradient(travel, resp.t, axis=0)
    d_f, d_r = (np.interp(tau, resp.t, travel[:, i]) for i in range(2))
    v_f, v_r = (np.interp(tau, resp.t, vel[:, i]) for i in range(2))
    return explain_residual(front, rear, d_f, v_f, d_r, v_r)


def summarize(d: Diagnosis) -> list[str]:
    lines = [f"base model calibrated: fit {_mean(d.base_fit_percent):.1f} %, reduced "
             f"chi-square {d.reduced_chi2:.2f} "
             f"({'consistent with' if d.noise_consistent else 'larger than'} sensor noise)"]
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


__all__ = ["BASE_PARAMETERS", "DIAGNOSIS_NUISANCE", "GRAVITY", "THRESHOLD", "Candidate",
           "Diagnosis", "diagnose", "fit_with_effect", "sparse_hints"]
