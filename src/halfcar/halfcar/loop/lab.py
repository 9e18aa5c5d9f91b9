"""The lab loop: compare -> diagnose -> add the missing effect -> refit -> compare, repeated.

:func:`run_lab` takes an :class:`halfcar.loop.experiment.Experiment` (the drive, the car
as known, its effects, the phone) and gives back each step's calibrated experiment; it
starts from the calibrated base model (or the experiment's effects), asks
:meth:`~halfcar.loop.experiment.Experiment.diagnose` which library effect the
residual calls for, adds it (or the effect the user names), refits every
parameter with the effect active and diagnoses again, until nothing
significant is left, ``max_steps`` is reached or the user stops.

Every step's numbers are computed on the same footing: ``chi2`` is the
residual whitened by the sensor noise measured once, before the bump, on the
first step (a model that explains the data to the noise level reaches
``chi2 ~ n``), and ``BIC`` is :func:`halfcar.analysis.diagnose.bic` (per-channel
Gaussian noise variance estimated with the model, ``+ k ln n``), the
criterion the diagnosis ranks effects by. Each step's diagnosis calibrates
with the effects already added (``diagnose(..., effects=...)``).

The loop's reports (tables, plots, Markdown) are :mod:`halfcar.reports.lab_report`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from halfcar.analysis.compare import CHANNEL_LABELS, fit_percent
from halfcar.analysis.diagnose import (
    BASE_PARAMETERS,
    DIAGNOSIS_NUISANCE,
    SENSOR_NUISANCE,
    SIM_RATE,
    THRESHOLD,
    Diagnosis,
    bic,
)
from halfcar.calibration.alignment import effect_fit_parameters, effect_value
from halfcar.calibration.fit import FitResult
from halfcar.calibration.measured_drive import Drive
from halfcar.loop.experiment import Experiment

# -- effects ------------------------------------------------------------------------------

def candidate_names(spec: str | None, user=()) -> list | None:
    """Candidates from a comma-separated list (checked), or None for the whole registry.

    Entries are names or spec strings (``coulomb_friction:force_front=80,force_rear=40``,
    :func:`halfcar.effects.split_spec_list`): a name stays a name, a spec with values is the
    effect instance screening starts from. Load the user's files first
    (:func:`halfcar.effects.loader.load_namespace`): their names are then known here.
    """
    from halfcar.effects import EffectError, available_effects, effect_from_spec, split_spec_list

    known = available_effects()
    if not spec:
        return None
    try:
        items = split_spec_list(spec)
    except EffectError as exc:
        raise ValueError(f"--candidates: {exc}") from None
    bad = [s.partition(":")[0].strip() for s in items
           if s.partition(":")[0].strip() not in known
           and not _registered(s.partition(":")[0].strip())]
    if bad:
        raise ValueError(f"--candidates: unknown effect(s) {bad}; known: {known}")
    out = []
    for s in items:
        try:
            out.append(s.strip() if ":" not in s else effect_from_spec(s))
        except EffectError as exc:
            raise ValueError(f"--candidates: {exc}") from None
    return out


def _registered(name: str) -> bool:
    """True when ``name`` is an effect (also an opt-in family of halfcar.effects.generic)."""
    from halfcar.effects import EffectError, effect_class

    try:
        effect_class(name)
    except EffectError:
        return False
    return True


def added_effects(specs) -> list:
    """``--add`` entries as effect instances: names or spec strings ``name:param=value,...``
    (the values start the refit), or instances; unknown names and bad values fail here,
    before any fitting.

    Raises
    ------
    ValueError
        Naming the ``--add`` entry and what is wrong with it.
    """
    from halfcar.effects import Effect, EffectError, effect_from_spec

    out = []
    for s in specs or ():
        try:
            out.append(s if isinstance(s, Effect) else effect_from_spec(s))
        except EffectError as exc:
            raise ValueError(f"--add {s}: {exc}") from None
    names = [e.name for e in out]
    if len(set(names)) != len(names):
        raise ValueError(f"--add: an effect is named twice: {names}")
    return out


#: ``effect.param`` names of the parameters calibration fits by default (one definition:
#: :func:`halfcar.calibration.alignment.effect_fit_parameters`).
fittable = effect_fit_parameters


def effects_yaml(effects) -> list[dict]:
    """The ``effects:`` list of a scenario/vehicle YAML for effect instances."""
    return [{"name": e.name, "values": {k: effect_value(e, k) for k in e.parameters}}
            for e in effects]


# -- refits ------------------------------------------------------------------------------

def refit_with(experiment: Experiment, effects, *, nuisance=None,
               max_evaluations: int = 2000) -> FitResult:
    """Calibrate the experiment's Table 3 parameters and every fittable parameter of
    ``effects`` from the experiment's vehicle and alignment (its ``nuisance``).

    Keeps the experiment's noise whitening, so its chi-square compares with the start's; at
    the diagnosis's solver rate, so every step of the loop is computed alike.
    """
    exp = experiment.with_values(effects=tuple(effects))
    names = _base_parameters(exp) + [n for e in effects for n in fittable(e)]
    return exp.fit(names, nuisance=tuple(_lab_nuisance(exp, nuisance)), reweight=False,
                   max_evaluations=max_evaluations, sim_rate=SIM_RATE)


def _base_parameters(exp: Experiment) -> list:
    return [p for p in exp.parameters if "." not in p] or list(BASE_PARAMETERS)


def _lab_nuisance(exp: Experiment, nuisance=None) -> tuple:
    if nuisance is not None:
        return tuple(nuisance)
    return DIAGNOSIS_NUISANCE + (SENSOR_NUISANCE if exp.sensor is None else ())


def _mean(d: dict) -> float:
    return float(np.mean(list(d.values()))) if d else float("nan")


# -- the loop ---------------------------------------------------------------------------

@dataclass
class LabStep:
    """One model in the history: what was added and how well it fits."""

    index: int
    added: str | None  # effect added at this step (None: the starting model)
    chosen_by: str  # "start", "diagnosis", "user"
    result: FitResult = field(repr=False)
    fit_percent: dict  # channel -> fit %
    rmse: dict  # channel -> RMS error (channel unit)
    noise: dict  # channel -> noise std the residual is whitened by
    chi2: float
    k: int
    n: int
    bic: float
    diagnosis: Diagnosis | None = field(default=None, repr=False)  # what was asked after it
    #: the calibrated experiment of this step (vehicle, effects, alignment, noise)
    experiment: Experiment | None = field(default=None, repr=False)

    @property
    def fit_percent_mean(self) -> float:
        """Mean of the channels' fit % (NaN with no channel)."""
        return _mean(self.fit_percent)

    @property
    def effects(self) -> list:
        """The effects of this step's model."""
        return list(self.result.effects)

    @property
    def reduced_chi2(self) -> float:
        """``chi2 / (n - k)`` (1 when the residual matches the noise model)."""
        return self.chi2 / max(self.n - self.k, 1)

    def parameters(self) -> dict:
        """Fitted model parameters (not nuisances): label -> {value, std_error, unit}."""
        return {s.label: {"value": float(v), "std_error": float(e), "unit": s.unit}
                for s, v, e in zip(self.result.specs, self.result.values,
                                   self.result.std_errors, strict=True)
                if s.kind != "nuisance"}

    def to_dict(self) -> dict:
        """This step as plain data: effects, fit measures, parameters, vehicle, and the diagnosis
        after it.
        """
        d = self.diagnosis
        return {
            "step": self.index, "added": self.added, "chosen_by": self.chosen_by,
            "effects": effects_yaml(self.effects),
            "fit_percent": self.fit_percent, "fit_percent_mean": self.fit_percent_mean,
            "rmse": self.rmse, "noise_std": self.noise, "chi2": self.chi2,
            "reduced_chi2": self.reduced_chi2, "k": self.k, "n": self.n, "bic": self.bic,
            "parameters": self.parameters(), "nuisance": self.result.nuisance,
            "vehicle": self.result.vehicle.to_dict(),
            "diagnosis_after": None if d is None else {
                "verdict": d.verdict,
                "ranked": [{"name": c.name, "delta_bic": c.delta_bic,
                            "fit_percent_mean": c.fit_percent_mean, "parameters": c.parameters,
                            "error": c.error} for c in d.ranked],
                "sparse_hints": [h.describe() for h in d.hints],
                "summary": list(d.summary)},
        }


@dataclass
class RejectedStep:
    """A step tried and not recorded: adding ``added`` made the model worse (``reason``)."""

    index: int
    added: str
    chosen_by: str
    reason: str
    reduced_chi2: float
    delta_bic: float  # against the step it was added to
    parameters: dict

    def to_dict(self) -> dict:
        """This rejected step as plain data: what was tried, why it was refused, its statistics."""
        return {"step": self.index, "added": self.added, "chosen_by": self.chosen_by,
                "reason": self.reason, "reduced_chi2": self.reduced_chi2,
                "delta_bic": self.delta_bic, "parameters": self.parameters}


@dataclass
class LabResult:
    """The kept steps (each better than the one before), why the loop stopped, and the
    steps tried and rejected because they made the model worse."""

    steps: list
    stop_reason: str
    #: the experiment the loop started from (not altered)
    experiment: Experiment = field(repr=False)
    rejected: list = field(default_factory=list)

    @property
    def final(self) -> LabStep:
        """The last accepted step."""
        return self.steps[-1]

    @property
    def drive(self) -> Drive:
        """The experiment's first drive."""
        return self.experiment.drives[0]

    @property
    def added(self) -> list[str]:
        """Names of the effects added, in the order they were accepted."""
        return [s.added for s in self.steps if s.added]

    def to_dict(self) -> dict:
        """The whole history as plain data: steps, rejected steps, stop reason and final model."""
        return {"steps": [s.to_dict() for s in self.steps], "stop_reason": self.stop_reason,
                "added": self.added, "rejected": [r.to_dict() for r in self.rejected],
                "final_effects": effects_yaml(self.final.effects),
                "final_vehicle": self.final.result.vehicle.to_dict()}


def make_step(index, added, chosen_by, drives, result: FitResult, noise) -> LabStep:
    """Fit %, RMS error and a chi-square whitened by the fixed ``noise`` (per drive)."""
    preds = result.predictions(drives)
    chi2, rss = 0.0, {}
    for di, (d, p, s) in enumerate(zip(drives, preds, noise, strict=True)):
        for c in d.channels:
            e = p[c] - d.channels[c]
            chi2 += float(np.sum((e / s[c]) ** 2))
            rss[(di, c)] = (d.t.size, float(e @ e))
    d0, p0 = drives[0], preds[0]
    n = int(sum(d.t.size * len(d.channels) for d in drives))
    k = len(result.names)
    return LabStep(index, added, chosen_by, result,
                   {c: fit_percent(d0.channels[c], p0[c]) for c in d0.channels},
                   {c: float(np.sqrt(np.mean((p0[c] - d0.channels[c]) ** 2)))
                    for c in d0.channels},
                   dict(noise[0]), chi2, k, n, bic(rss, k))


def auto_chooser(diag: Diagnosis, step: int, active: list[str]) -> str | None:
    """Non-interactive: accept the named effect, stop when none is named (``none``,
    ``ambiguous``, ``unexplained``)."""
    return diag.effect


def interactive_chooser(read=input, write=print):
    """A chooser that asks on stdin: accept the suggestion, name another effect, or stop."""
    from halfcar.effects import available_effects

    def choose(diag: Diagnosis, step: int, active: list[str]):
        write(f"\nstep {step}: diagnosis of the current model "
              f"({', '.join(active) if active else 'base model'})")
        for line in diag.summary:
            write(f"  {line}")
        for c in diag.ranked[:4]:
            write(f"    {c.name:20s} dBIC {c.delta_bic:9.1f}")
        sugg = diag.effect
        free = [n for n in available_effects() if n not in active]
        prompt = (f"[Enter] add {sugg} | an effect name | s = stop > " if sugg is not None
                  else "nothing significant left. [Enter]/s = stop | an effect name > ")
        while True:
            try:
                ans = read(prompt).strip()
            except EOFError:
                return None
            if ans == "":
                return None if sugg == "none" else sugg
            if ans.lower() in ("s", "stop", "q", "quit"):
                return None
            if ans in free:
                return ans
            write(f"  unknown or already added: {ans!r}; choose from {', '.join(free)}")

    return choose


def run_lab(experiment: Experiment, *, candidates=None, add=(), max_steps: int = 3,
            chooser=None, nuisance=None, threshold: float = THRESHOLD, refit: int = 2,
            progress=None) -> LabResult:
    """Run the loop on an experiment; see the module docstring.

    Parameters
    ----------
    experiment : the drive(s) (raw IMU channels), the car as known, the road, the phone
        and the effects already in the model at the start (e.g. the scenario's); its
        ``parameters`` (Table 3 names) and ``bounds`` are calibrated at every step.
        It is not altered: each step's calibrated experiment is ``step.experiment``.
    candidates : effects diagnosis may suggest (default: the whole registry).
    add : effect names to add first, one per step, in order, whatever the
        diagnosis says (the user's choice); then the loop follows the diagnosis.
    max_steps : most effects added (at least ``len(add)``).
    chooser : ``chooser(diagnosis, step, active_names) -> name or None``
        (default :func:`auto_chooser`; :func:`interactive_chooser` asks).
    nuisance : alignment nuisance terms (default
    :data:`halfcar.analysis.diagnose.DIAGNOSIS_NUISANCE`,
        plus the sensor's cutoff when the experiment's sensor chain is unknown).
    refit : candidates refitted fully per diagnosis.
    """
    from halfcar import effects as lib

    if not isinstance(experiment, Experiment):
        raise TypeError("run_lab takes an Experiment (halfcar.loop.experiment.Experiment."
                        f"from_scenario(drives, scenario)); got {type(experiment).__name__}")
    exp = experiment
    say = progress or (lambda m: None)
    chooser = chooser or auto_chooser
    queue = added_effects(add)  # unknown names and bad values fail before any work
    if max_steps < 0:
        raise ValueError(f"max steps must be >= 0; got {max_steps}")
    max_steps = max(max_steps, len(queue))  # every effect the user named gets its step
    nuisance = _lab_nuisance(exp, nuisance)
    drives = exp.noisy_drives()

    def diagnosis(vehicle, active):
        taken = {e.name for e in active}
        cands = None if candidates is None else [c for c in candidates
                                                 if getattr(c, "name", c) not in taken]
        return exp.with_values(vehicle=vehicle, effects=tuple(active)).diagnose(
            candidates=cands, threshold=threshold, refit=refit, progress=say,
            nuisance=nuisance)

    def step(index, added, by, res):
        st = make_step(index, added, by, drives, res, noise)
        st.experiment = exp.calibrated(res)
        return st

    say("step 0: calibrating the starting model and diagnosing its residual")
    diag = diagnosis(exp.vehicle, list(exp.effects))
    start = diag.base
    noise = [dict(s) for s in start.noise]
    steps = [step(0, None, "start", start)]
    steps[0].diagnosis = diag
    _report_step(say, steps[0])
    reason = "max_steps"
    rejected: list[RejectedStep] = []
    tried = 0  # steps attempted (kept or rejected): max_steps bounds the work
    while tried < max_steps:
        cur = steps[-1]
        active = [e.name for e in cur.effects]
        if queue:
            eff, by = queue.pop(0), "user"
            name = eff.name
            if name in active:
                raise ValueError(f"--add {name}: that effect is already in the model")
        else:
            name, by = chooser(diag, cur.index, active), "diagnosis"
            if name is not None and name != diag.effect:
                by = "user"
            if name is None:
                reason = ("nothing significant left" if diag.verdict == "none"
                          else "the diagnosis names no effect "
                          f"({getattr(diag, 'verdict_text', diag.verdict)})"
                          if diag.effect is None else "stopped by the user")
                break
            if name in {r.added for r in rejected}:
                reason = f"{name} not added: it makes the model worse (tried at step " \
                         f"{next(r.index for r in rejected if r.added == name)})"
                break
            eff = lib.get_effect(name)
        tried += 1
        step_i = cur.index + 1
        cand = next((c for c in diag.ranked if c.name == name and c.result is not None), None)
        given = eff != lib.get_effect(name)  # the user gave values: the refit starts there
        if cand is not None and not given:
            say(f"step {step_i}: adding {name} (refitted during the diagnosis)")
            res = cand.result
        else:
            say(f"step {step_i}: adding {eff!r} and refitting")
            # from the current step's vehicle and alignment, whitened as the input is
            here = exp.with_values(vehicle=cur.result.vehicle,
                                   nuisance=tuple(cur.result.nuisance))
            res = refit_with(here, [*cur.effects, eff], nuisance=nuisance)
        st = step(step_i, name, by, res)
        why = worse_than(cur, st, name, threshold)
        if why is not None:
            # never recorded: the model stays the previous step's, and so does vehicle.yaml
            say(f"step {step_i}: NOT added: {name} makes the model worse ({why}); keeping "
                f"step {cur.index}'s model ({', '.join(active) or 'base model'})")
            rejected.append(RejectedStep(step_i, name, by, why, st.reduced_chi2,
                                         st.bic - cur.bic, st.parameters()))
            # the diagnosis of the kept model still stands: the loop goes on from it (and
            # stops when it suggests an effect already refused)
            reason = f"{name} not added: it makes the model worse ({why})"
            continue
        steps.append(st)
        _report_step(say, st)
        for w in undetermined(st, name):
            say(f"step {step_i}: warning: {w}")
        if tried >= max_steps and not queue:
            reason = "max_steps"
            break
        say(f"step {step_i}: diagnosing the residual with {', '.join(e.name for e in st.effects)}")
        diag = diagnosis(st.result.vehicle, st.result.effects)
        st.diagnosis = diag
    else:
        reason = "max_steps"
    return LabResult(steps, reason, exp, rejected)


def worse_than(prev: LabStep, new: LabStep, name: str, threshold: float = THRESHOLD):
    """Why the step ``new`` (``prev`` plus effect ``name``) is worse than ``prev``, or None.

    Worse: its BIC is higher (the extra parameters do not pay for themselves), its reduced
    chi-square is higher (the refit ended above the model it started from: a poorer local
    optimum), or a parameter of the added effect is not determined by the data (standard
    error beyond its whole bound range) while the BIC gain is below ``threshold``.
    """
    dbic = new.bic - prev.bic
    if not math.isfinite(new.bic) or dbic > 0:
        return f"dBIC {dbic:+.1f} > 0"
    if new.reduced_chi2 > prev.reduced_chi2:
        return f"chi2/dof {new.reduced_chi2:.2f} > {prev.reduced_chi2:.2f}"
    loose = undetermined(new, name)
    if loose and dbic > -threshold:
        return f"dBIC {dbic:+.1f} only, and {loose[0]}"
    return None


def undetermined(st: LabStep, name: str) -> list[str]:
    """Parameters of effect ``name`` the data do not determine: a standard error beyond the
    parameter's bound range (or not finite), e.g. ``v_knee = 0.01 +- 5e7 m/s``."""
    from halfcar import effects as lib

    specs = lib.effect_class(name).parameters
    out = []
    for label, p in st.parameters().items():
        ename, _, pname = label.partition(".")
        if ename != name or pname not in specs:
            continue
        sp = specs[pname]
        span = sp.upper - sp.lower
        if not math.isfinite(span):
            span = 100.0 * max(abs(p["value"]), 1e-12)
        if not math.isfinite(p["std_error"]) or p["std_error"] > span:
            out.append(f"{label} = {p['value']:.4g} ± {p['std_error']:.2g} {p['unit']} is not "
                       "determined by the data")
    return out


def _report_step(say, st: LabStep):
    fits = ", ".join(f"{CHANNEL_LABELS.get(c, c)} {v:.1f} %" for c, v in st.fit_percent.items())
    say(f"step {st.index} ({st.added or 'start'}): fit {fits}; chi-square {st.chi2:.0f} "
        f"(n = {st.n}, reduced {st.reduced_chi2:.2f}); BIC {st.bic:.0f}")


# -- plots and reports ------------------------------------------------------------------


__all__ = ["LabResult", "LabStep", "RejectedStep", "added_effects", "auto_chooser",
           "candidate_names", "effects_yaml", "interactive_chooser", "refit_with", "run_lab",
           "undetermined", "worse_than"]
