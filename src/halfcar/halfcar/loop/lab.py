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
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from halfcar.analysis.compare import CHANNEL_LABELS, CHANNEL_UNITS, fit_percent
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

def load_user_effects(paths) -> list[str]:
    """Register the Effect classes of the user's ``.py`` files; returns their names."""
    from halfcar.effects import load_effects_from_file

    names = []
    for p in paths or ():
        names += [c.name for c in load_effects_from_file(p)]
    return names


def candidate_names(spec: str | None, user=()) -> list[str] | None:
    """Candidates from a comma-separated list (checked), or None for the whole registry."""
    from halfcar.effects import available_effects

    known = available_effects()
    if not spec:
        return None
    names = [s.strip() for s in spec.split(",") if s.strip()]
    bad = [n for n in names if n not in known]
    if bad:
        raise ValueError(f"--candidates: unknown effect(s) {bad}; known: {known}")
    return names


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
        return _mean(self.fit_percent)

    @property
    def effects(self) -> list:
        return list(self.result.effects)

    @property
    def reduced_chi2(self) -> float:
        return self.chi2 / max(self.n - self.k, 1)

    def parameters(self) -> dict:
        """Fitted model parameters (not nuisances): label -> {value, std_error, unit}."""
        return {s.label: {"value": float(v), "std_error": float(e), "unit": s.unit}
                for s, v, e in zip(self.result.specs, self.result.values,
                                   self.result.std_errors, strict=True)
                if s.kind != "nuisance"}

    def to_dict(self) -> dict:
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
class LabResult:
    steps: list
    stop_reason: str
    #: the experiment the loop started from (not altered)
    experiment: Experiment = field(repr=False)

    @property
    def final(self) -> LabStep:
        return self.steps[-1]

    @property
    def drive(self) -> Drive:
        return self.experiment.drives[0]

    @property
    def added(self) -> list[str]:
        return [s.added for s in self.steps if s.added]

    def to_dict(self) -> dict:
        return {"steps": [s.to_dict() for s in self.steps], "stop_reason": self.stop_reason,
                "added": self.added, "final_effects": effects_yaml(self.final.effects),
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
    queue = list(add)
    for name in queue:
        lib.effect_class(name)  # unknown names fail before any work
    if len(set(queue)) != len(queue):
        raise ValueError(f"--add: an effect is named twice: {queue}")
    if max_steps < 0:
        raise ValueError(f"max steps must be >= 0; got {max_steps}")
    max_steps = max(max_steps, len(queue))  # every effect the user named gets its step
    nuisance = _lab_nuisance(exp, nuisance)
    drives = exp.noisy_drives()

    def diagnosis(vehicle, active):
        taken = {e.name for e in active}
        cands = None if candidates is None else [c for c in candidates if c not in taken]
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
    while len(steps) <= max_steps:
        cur = steps[-1]
        active = [e.name for e in cur.effects]
        if queue:
            name, by = queue.pop(0), "user"
            if name in active:
                raise ValueError(f"--add {name}: that effect is already in the model")
        else:
            name, by = chooser(diag, cur.index, active), "diagnosis"
            if name is not None and name != diag.effect:
                by = "user"
            if name is None:
                reason = ("nothing significant left" if diag.verdict == "none"
                          else f"the diagnosis names no effect ({diag.verdict})"
                          if diag.effect is None else "stopped by the user")
                break
        step_i = cur.index + 1
        cand = next((c for c in diag.ranked if c.name == name and c.result is not None), None)
        if cand is not None:
            say(f"step {step_i}: adding {name} (refitted during the diagnosis)")
            res = cand.result
        else:
            say(f"step {step_i}: adding {name} and refitting")
            # from the current step's vehicle and alignment, whitened as the input is
            here = exp.with_values(vehicle=cur.result.vehicle,
                                   nuisance=tuple(cur.result.nuisance))
            res = refit_with(here, [*cur.effects, lib.get_effect(name)], nuisance=nuisance)
        st = step(step_i, name, by, res)
        steps.append(st)
        _report_step(say, st)
        if len(steps) > max_steps and not queue:
            reason = "max_steps"
            break
        say(f"step {step_i}: diagnosing the residual with {', '.join(e.name for e in st.effects)}")
        diag = diagnosis(st.result.vehicle, st.result.effects)
        st.diagnosis = diag
    else:
        reason = "max_steps"
    return LabResult(steps, reason, exp)


def _report_step(say, st: LabStep):
    fits = ", ".join(f"{CHANNEL_LABELS.get(c, c)} {v:.1f} %" for c, v in st.fit_percent.items())
    say(f"step {st.index} ({st.added or 'start'}): fit {fits}; chi-square {st.chi2:.0f} "
        f"(n = {st.n}, reduced {st.reduced_chi2:.2f}); BIC {st.bic:.0f}")


# -- plots and reports ------------------------------------------------------------------

def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def compare_models(experiment: Experiment, results) -> list:
    """Model vs measurement (:meth:`Experiment.compare` of the first drive) of each FitResult
    at its own alignment (no refit), through the experiment's sensor chain."""
    return [experiment.calibrated(r).compare() for r in results]


def plot_overlay(path, comparisons, labels, title="") -> Path:
    """Measured samples and several models' predictions, one panel per channel."""
    plt = _plt()
    first = comparisons[0]
    chans = list(first.channels)
    fig, axes = plt.subplots(len(chans), 1, sharex=True, figsize=(9, 2.3 * len(chans)),
                             squeeze=False)
    styles = [("C3", "--"), ("C2", "-"), ("C0", "-"), ("C1", "-")]
    for ax, c in zip(axes[:, 0], chans, strict=True):
        ax.plot(first.t, first.measured[c], ".", ms=3, color="k", label="measured")
        for (col, ls), r, lab in zip(styles, comparisons, labels, strict=False):
            tf, mf = r.fine if r.fine is not None else (r.t, r.model)
            ax.plot(tf, mf[c], ls, color=col, lw=1.2,
                    label=f"{lab} (fit {r.channels[c]['fit_percent']:.1f} %)")
        ax.set_ylabel(f"{CHANNEL_LABELS.get(c, c)}\n({CHANNEL_UNITS.get(c, '')})", fontsize=8)
        ax.legend(fontsize=7, loc="upper right")
        # zoom on the bump: the interesting part of a long drive
        tb = first.nuisance["t_bump"]
        ax.set_xlim(max(first.t[0], tb - 1.0), min(first.t[-1], tb + 5.0))
    axes[-1, 0].set_xlabel("time (s, data clock)")
    if title:
        axes[0, 0].set_title(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_history(path, result: LabResult) -> Path:
    """Fit % and RMS error (in units of the noise std) per step: the error falls."""
    plt = _plt()
    steps = result.steps
    x = np.arange(len(steps))
    ticks = ["base" if s.added is None else f"+ {s.added}" for s in steps]
    chans = list(steps[0].fit_percent)
    fig, ax = plt.subplots(1, 3, figsize=(11, 3.4))
    for c in chans:
        ax[0].plot(x, [s.fit_percent[c] for s in steps], "o-", label=CHANNEL_LABELS.get(c, c))
        ax[1].plot(x, [s.rmse[c] / s.noise[c] for s in steps], "o-",
                   label=CHANNEL_LABELS.get(c, c))
    ax[0].plot(x, [s.fit_percent_mean for s in steps], "ks-", lw=2, label="mean")
    ax[0].set_ylabel("fit % (higher is better)")
    ax[1].axhline(1.0, color="grey", ls=":", label="noise level")
    ax[1].set_ylabel("RMS error / noise std")
    ax[2].semilogy(x, [s.reduced_chi2 for s in steps], "ks-", lw=2)
    ax[2].axhline(1.0, color="grey", ls=":", label="noise level (1)")
    ax[2].set_ylabel("reduced chi-square (log)")
    # plain numbers (1, 2, 5) on the log axis, not 2 x 10^0
    from matplotlib.ticker import FuncFormatter, LogLocator

    ax[2].yaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
    ax[2].yaxis.set_minor_formatter(FuncFormatter(lambda v, _: ""))
    ax[2].yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax[2].legend(fontsize=7)
    for a in ax:
        a.set_xticks(x, ticks, rotation=20, fontsize=8)
        a.grid(alpha=0.3)
    ax[0].legend(fontsize=7)
    ax[1].legend(fontsize=7)
    fig.suptitle("the error falls as effects are added", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def history_table(result: LabResult) -> list[str]:
    """Markdown table of the history (one row per step)."""
    steps = result.steps
    chans = list(steps[0].fit_percent)
    head = (["step", "added", "chosen by"] + [f"fit % {CHANNEL_LABELS.get(c, c)}" for c in chans]
            + ["mean fit %"] + [f"RMS {CHANNEL_LABELS.get(c, c)} ({CHANNEL_UNITS.get(c, '')})"
                                for c in chans]
            + ["chi-square", "chi2/dof", "k", "BIC", "dBIC"])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    prev = None
    for s in steps:
        dbic = "" if prev is None else f"{s.bic - prev.bic:+.1f}"
        row = ([str(s.index), s.added or "(base model)", s.chosen_by]
               + [f"{s.fit_percent[c]:.1f}" for c in chans] + [f"{s.fit_percent_mean:.1f}"]
               + [f"{s.rmse[c]:.3g}" for c in chans]
               + [f"{s.chi2:.1f}", f"{s.reduced_chi2:.2f}", str(s.k), f"{s.bic:.1f}", dbic])
        lines.append("| " + " | ".join(row) + " |")
        prev = s
    return lines


def parameter_table(result: LabResult) -> list[str]:
    """Markdown table: every fitted parameter per step (value +- standard error)."""
    labels = []
    for s in result.steps:
        for k in s.parameters():
            if k not in labels:
                labels.append(k)
    head = ["parameter", "unit"] + [f"step {s.index}" for s in result.steps]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for lab in labels:
        unit = next(s.parameters()[lab]["unit"] for s in result.steps if lab in s.parameters())
        cells = []
        for s in result.steps:
            p = s.parameters().get(lab)
            cells.append("" if p is None else f"{p['value']:.5g} ± {p['std_error']:.2g}")
        lines.append(f"| {lab} | {unit} | " + " | ".join(cells) + " |")
    return lines


def ranking_table(diag: Diagnosis, n: int = 9) -> list[str]:
    base_fp = _mean(diag.base_fit_percent)
    lines = ["| rank | effect | dBIC | fit % before | fit % after | fitted parameters |",
             "|---|---|---|---|---|---|"]
    for i, c in enumerate(diag.ranked[:n], 1):
        pars = ", ".join(f"{k} = {p['value']:.4g} ± {p['std_error']:.2g} {p['unit']}"
                         for k, p in c.parameters.items())
        after = "" if not math.isfinite(c.fit_percent_mean) else f"{c.fit_percent_mean:.1f}"
        note = pars or c.error or ("screened only (not refitted)"
                                   if getattr(c, "screened_only", False) else "")
        dbic = f"{c.delta_bic:.1f}" if math.isfinite(c.delta_bic) else "n/a"
        lines.append(f"| {i} | {c.name} | {dbic} | {base_fp:.1f} | {after} | {note} |")
    return lines


def diagnosis_json(diag: Diagnosis, extra=None) -> dict:
    """The diagnosis for ``--json``: verdict, ranked list with fit % before/after, base fit %."""
    d = diag.to_dict()
    base_fp = diag.base_fit_percent
    d["base_fit_percent"] = base_fp
    d["base_fit_percent_mean"] = _mean(base_fp)
    for c, cd in zip(diag.ranked, d["ranked"], strict=True):
        cd["fit_percent_before"] = base_fp
        cd["fit_percent_after"] = c.fit_percent
        cd["criterion"] = {"delta_bic": c.delta_bic, "bic": c.bic}
    if extra:
        d.update(extra)
    return _clean(d)


def _clean(o):
    if isinstance(o, dict):
        return {str(k): _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if isinstance(o, (np.generic,)):
        o = o.item()
    if isinstance(o, np.ndarray):
        return _clean(o.tolist())
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if isinstance(o, Path):
        return str(o)
    return o


def diagnosis_markdown(diag: Diagnosis, images=(), level: int = 2) -> list[str]:
    """The diagnosis as Markdown lines (verdict, ranking, evidence, plots, hints)."""
    h = "#" * level
    lines = [f"{h} Verdict: {diag.verdict}", ""]
    lines += [f"  - {s.strip()}" if s.startswith("  ") else f"- {s}" for s in diag.summary]
    lines += ["", "Criterion: dBIC = (chi2 - chi2_base) / c_hat + (k - k_base) ln n, chi2 "
              "whitened by the sensor noise measured at rest, c_hat = max(1, reduced chi2) x "
              "the residual's correlation time of the richer model (over-dispersion, as QAIC); "
              f"an effect is named when dBIC < -{diag.threshold:g}, its parameters are > 2 "
              "standard errors from off and it improves where the base residual is "
              "(docs/diagnose.md).",
              "", f"{h}# Ranking", ""] + ranking_table(diag) + [""]
    ev = [(c.name, c.evidence) for c in diag.ranked if c.evidence]
    if ev:
        lines += [f"{h}# Evidence", ""]
        for name, e in ev:
            lines += [f"- **{name}**: " + "; ".join(e)]
        lines.append("")
    for img in images:
        lines += [f"![{Path(img).stem}]({Path(img).name})", ""]
    if diag.effect is None:
        lines += [f"{h}# Beyond the library (sparse regression of the residual)", ""]
        if diag.hints:
            lines += [f"- {x.describe()}" for x in diag.hints]
        elif diag.noise_consistent:
            lines.append("Not needed: the residual is consistent with sensor noise.")
        else:
            lines.append("No candidate term explains a significant share of the residual.")
        lines.append("")
    return lines


def write_diagnosis_report(diag: Diagnosis, out_dir, *, top: int = 2, extra=None,
                           title="Diagnosis") -> dict:
    """``diagnose.md`` + ``diagnose.json`` + before/after overlays of the top candidates
    (a diagnosis from :meth:`Experiment.diagnose`: its ``experiment`` is the calibrated base)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    exp = diag.experiment
    images = []
    base_cmp = exp.compare()
    for c in [c for c in diag.ranked if c.result is not None][:max(top, 0)]:
        after = compare_models(exp, [c.result])[0]
        images.append(plot_overlay(out_dir / f"diagnose_{c.name}.png", [base_cmp, after],
                                   ["base model (calibrated)", f"with {c.name}"],
                                   f"before/after adding {c.name} (dBIC {c.delta_bic:.1f})"))
    if not images:
        images.append(plot_overlay(out_dir / "diagnose_base.png", [base_cmp],
                                   ["base model (calibrated)"], "calibrated base model"))
    md = [f"# {title}", ""] + diagnosis_markdown(diag, images)
    mp = out_dir / "diagnose.md"
    mp.write_text("\n".join(md))
    jp = out_dir / "diagnose.json"
    jp.write_text(json.dumps(diagnosis_json(diag, extra), indent=1))
    return {"markdown": mp, "json": jp, "images": images}


def lab_markdown(result: LabResult, images: dict, *, title="The lab loop", intro=()) -> list[str]:
    """The lab report: history table, the error-falls plot, overlays, parameters, diagnoses."""
    s0, sf = result.steps[0], result.final
    lines = [f"# {title}", ""] + list(intro)
    lines += ["## Outcome", "",
              f"- effects added: {', '.join(result.added) if result.added else 'none'}",
              f"- stopped because: {result.stop_reason}",
              f"- mean fit %: {s0.fit_percent_mean:.1f} -> {sf.fit_percent_mean:.1f}; "
              f"chi-square {s0.chi2:.0f} -> {sf.chi2:.0f} for n = {sf.n} samples "
              f"(reduced {s0.reduced_chi2:.2f} -> {sf.reduced_chi2:.2f}; 1 = noise level)", "",
              "## History: the error falls", ""]
    lines += history_table(result) + [""]
    lines += ["Fit % is MATLAB's `compare` definition; RMS is the root-mean-square of "
              "measured minus model; chi-square is whitened by the sensor noise measured "
              "before the bump (the same for every step); BIC is the diagnosis's criterion, "
              "sum over channels of n ln(RSS / n) + k ln n.", ""]
    if "history" in images:
        lines += [f"![history]({Path(images['history']).name})", ""]
    if "overlay" in images:
        lines += ["## Model vs measurement, first and last step", "",
                  f"![overlay]({Path(images['overlay']).name})", ""]
    lines += ["## Parameters per step", ""] + parameter_table(result) + [""]
    lines += ["## Diagnosis at each step", ""]
    for s in result.steps:
        if s.diagnosis is None:
            continue
        lines += [f"### After step {s.index} ({s.added or 'base model'})", ""]
        lines += diagnosis_markdown(s.diagnosis, level=4)
    return lines


def markdown_to_html(md: str, title: str = "halfcar report") -> str | None:
    """HTML of a Markdown report (None when the ``markdown`` package is not installed)."""
    try:
        import markdown
    except ImportError:
        return None
    body = markdown.markdown(md, extensions=["tables"])
    style = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto;line-height:1.4}"
             "table{border-collapse:collapse;font-size:90%}td,th{border:1px solid #bbb;"
             "padding:2px 6px}img{max-width:100%}")
    return (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{title}</title>"
            f"<style>{style}</style></head><body>{body}</body></html>")


def write_lab_report(result: LabResult, out_dir, *, prefix: str = "lab", title="The lab loop",
                     intro=(), extra=None, vehicle_header: str = "",
                     force: bool = False) -> dict:
    """Write ``<prefix>.md`` (+ ``.html``), ``<prefix>.json``, PNGs and ``vehicle.yaml``."""
    from halfcar.io.scenario import write_vehicle_yaml

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    images = {"history": plot_history(out_dir / f"{prefix}_history.png", result)}
    first, last = result.steps[0], result.final
    cmps = compare_models(result.experiment,
                          [first.result] + ([last.result] if last is not first else []))
    labels = ["base model (calibrated)"] + ([f"+ {', '.join(result.added)}"]
                                            if last is not first else [])
    images["overlay"] = plot_overlay(out_dir / f"{prefix}_overlay.png", cmps, labels,
                                     "model vs measurement: first and last step")
    md = "\n".join(lab_markdown(result, images, title=title, intro=intro))
    mp = out_dir / f"{prefix}.md"
    mp.write_text(md)
    html = markdown_to_html(md, title)
    hp = None
    if html is not None:
        hp = out_dir / f"{prefix}.html"
        hp.write_text(html)
    d = result.to_dict()
    if extra:
        d.update(extra)
    jp = out_dir / f"{prefix}.json"
    jp.write_text(json.dumps(_clean(d), indent=1))
    vp = write_vehicle_yaml(
        last.result.vehicle, out_dir / "vehicle.yaml", force=force,
        header=vehicle_header or "calibrated by halfcar lab; effects found: "
        + (", ".join(result.added) or "none"),
        extra={"effects": effects_yaml(last.effects)} if last.effects else None)
    return {"markdown": mp, "html": hp, "json": jp, "vehicle": vp,
            "images": list(images.values())}


__all__ = ["LabResult", "LabStep", "auto_chooser", "candidate_names",
           "diagnosis_json", "effects_yaml", "interactive_chooser", "load_user_effects",
           "plot_history", "plot_overlay", "refit_with", "run_lab", "write_diagnosis_report",
           "write_lab_report"]
