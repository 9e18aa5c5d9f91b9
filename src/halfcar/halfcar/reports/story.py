"""The whole story on one phone drive (what ``halfcar demo`` runs and reports).

replay the bag -> estimate pitch and vertical acceleration -> compare the
model as given with the measurement -> diagnose (which effect is missing) ->
add it and refit (the error falls; :mod:`halfcar.loop.lab`) -> DOE on the
corrected model (the paper's 3^4 full factorial +-20 % on kfs, krs, bf, br,
simulated *with* the effect found) -> recommended coefficients.

The drive is the bundled ``bags/suv_bump_10kmh_effect`` (dampers stiffer in
rebound, not in its scenario) when present; otherwise, or with ``--generate``,
:func:`make_hidden_effect_bag` writes one: a 10 Hz phone drive of a car that
differs a little from Table 3 and has dry friction in its suspension, which
the scenario does not mention. The report says which.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from halfcar.vehicle.params import VehicleParams

#: The effect hidden in the generated drive (the scenario does not mention it).
HIDDEN_EFFECT = ("coulomb_friction", {"force_front": 180.0, "force_rear": 140.0})
#: How the generated drive's real car differs from Table 3 (factors on the Table 3 values).
TRUE_VEHICLE_FACTORS = {"kfs": 1.08, "br": 0.92}
#: The DOE responses and goals: the paper's (minimise peak acceleration and peak pitch).
DOE_RESPONSES = ("peak_acceleration", "peak_pitch")


def true_vehicle() -> VehicleParams:
    v = VehicleParams()
    return v.replace(**{k: float(getattr(v, k)) * f for k, f in TRUE_VEHICLE_FACTORS.items()})


def make_hidden_effect_bag(path, *, speed: float, duration: float = 10.0, t_bump: float = 2.0,
                           seed: int = 7, effect=HIDDEN_EFFECT, overwrite: bool = True) -> dict:
    """Write a rosbag2 of a 10 Hz phone drive with a hidden effect, and its ground truth.

    Returns what was hidden (vehicle, effect, bump time) for the report.
    """
    from halfcar.calibration.alignment import T_REF, simulate_aligned, simulate_drive
    from halfcar.effects import get_effect
    from halfcar.io.bag_write import write_imu_bag
    from halfcar.roads.profiles import ParabolicBump
    from halfcar.sim.imu import PHONE_NOISE, ImuMount
    from halfcar.sim.truth import truth_from_response

    road = ParabolicBump()
    truth_v = true_vehicle()
    eff = get_effect(effect[0], **effect[1])
    imu = simulate_drive(truth_v, road, speed, [eff], noise=PHONE_NOISE, t_bump=t_bump,
                         duration=duration, seed=seed)
    resp = simulate_aligned(truth_v, road, [speed], max(duration - t_bump, 0.0) + T_REF + 0.1,
                            [eff], rate=1000.0)[0]
    truth = truth_from_response(resp, imu.t - t_bump + T_REF, ImuMount())
    truth.t = imu.t.copy()
    write_imu_bag(path, imu, truth=truth, overwrite=overwrite)
    return {"vehicle": {k: float(getattr(truth_v, k)) for k in TRUE_VEHICLE_FACTORS},
            "effect": eff.to_dict(), "t_bump": t_bump, "speed": speed, "seed": seed,
            "duration": duration}


def estimate(imu, speed: float):
    """Run the online pitch estimator over the IMU samples."""
    from halfcar.estimation import PitchEstimator

    return PitchEstimator().run(imu, speed=speed)


def plot_estimate(path, est, truth=None) -> Path:
    """Estimated pitch and vertical acceleration (and the truth when the bag has it)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 1, sharex=True, figsize=(9, 4.6))
    ax[0].plot(est.t, np.degrees(est.pitch_nose_up), "C0.-", ms=3, lw=1, label="estimate")
    ax[1].plot(est.t, est.vertical_acceleration, "C0.-", ms=3, lw=1, label="estimate")
    if truth is not None:
        ax[0].plot(truth.t, np.degrees(truth.pitch), "k-", lw=1, label="truth")
        ax[1].plot(truth.t, truth.vertical_acceleration, "k-", lw=1, label="truth")
    ax[0].set_ylabel("pitch (deg, + nose-up)")
    ax[1].set_ylabel("vertical acc. (m/s$^2$)")
    ax[1].set_xlabel("time (s)")
    ax[0].legend(fontsize=8)
    ax[0].set_title("online estimate from the 10 Hz phone IMU", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# -- DOE on the corrected model ----------------------------------------------------------

@dataclass
class EffectDoe:
    """The paper's DOE procedure run on a model with effects."""

    space: object
    design: np.ndarray
    values: dict  # response -> (n,) simulated at the design points
    fits: dict  # response -> halfcar.doe.regression.Fit
    coded: np.ndarray  # surrogate optimum
    D: float
    recommended: dict  # factor -> natural value
    confirmation: dict  # label -> {response: value}
    elapsed_s: float
    warnings: list = field(default_factory=list)


def effect_responses(vehicles: VehicleParams, effects, road, speed: float,
                     rate: float = 500.0) -> dict:
    """Peak |body vertical acceleration| and peak |pitch| of a batch with effects."""
    from halfcar.sim.effects_sim import simulate_effects

    r = simulate_effects(vehicles, road, speed, list(effects), rate=rate)
    return {"peak_acceleration": np.max(np.abs(r.heave_acceleration), axis=1),
            "peak_pitch": np.max(np.abs(r.pitch), axis=1)}


def effect_doe(experiment, road=None, speed: float | None = None, *, pct: float = 20.0,
               levels: int = 3, rate: float = 500.0) -> EffectDoe:
    """3^4 full factorial +-``pct`` % on kfs, krs, bf, br, quadratic surfaces, desirability.

    About the calibrated car of ``experiment`` (a :class:`halfcar.loop.experiment.Experiment`,
    e.g. ``lab.final.experiment``): its vehicle, and every run simulated with its effects by
    :func:`halfcar.sim.effects_sim.simulate_effects` (the DOE core simulates the linear model only),
    over ``road`` at ``speed`` (default: the experiment's road and effective speed). The same
    procedure as :func:`halfcar.doe.run_study` (the paper's); the optimum is confirmed by
    simulation, with the effects.
    """
    vehicle, effects = experiment.vehicle, list(experiment.effects)
    road = experiment.road if road is None else road
    speed = experiment.effective_speed() if speed is None else float(speed)
    from halfcar.doe.design import PAPER_FACTORS, FactorSpace, make_design
    from halfcar.doe.desirability import Desirability, DesirabilitySet
    from halfcar.doe.optimize import bound_warnings, maximize
    from halfcar.doe.regression import fit

    t0 = time.perf_counter()
    space = FactorSpace.around(vehicle, PAPER_FACTORS, pct)
    design = make_design(space.k, "full", levels=levels)
    values = effect_responses(space.vehicles(design), effects, road, speed, rate)
    fits = {r: fit(design, values[r], space.names, "quadratic", r) for r in DOE_RESPONSES}
    des = DesirabilitySet.build([Desirability(r, "minimize") for r in DOE_RESPONSES], values)

    def D(x):
        x = np.atleast_2d(x)
        return des({r: fits[r].predict(x) for r in des.responses})

    x, dval, _ = maximize(D, space.k, design, 8)
    nat = space.to_natural(x[None, :])[0]
    rec = dict(zip(space.names, map(float, nat), strict=True))
    both = VehicleParams.stack([vehicle, space.vehicles(x[None, :]).unbatch(0)])
    sim = effect_responses(both, effects, road, speed, rate)
    conf = {"calibrated": {r: float(sim[r][0]) for r in DOE_RESPONSES},
            "recommended (simulated)": {r: float(sim[r][1]) for r in DOE_RESPONSES},
            "recommended (surrogate)": {r: float(fits[r].predict(x[None, :])[0])
                                        for r in DOE_RESPONSES}}
    warns = bound_warnings(x, space.names, [pct] * space.k)
    warns += [f"{r}: predicted R^2 {f.r2_pred:.3f} < 0.9" for r, f in fits.items()
              if f.r2_pred < 0.9]
    return EffectDoe(space, design, values, fits, x, float(dval), rec, conf,
                     time.perf_counter() - t0, warns)


# -- the story ---------------------------------------------------------------------------

@dataclass
class Story:
    """Everything the demo computed, for the report."""

    paper: dict
    bag: Path
    generated: dict | None
    imu_samples: int
    estimate_error: dict | None
    as_given: object  # CompareResult of the scenario's model (Table 3, no effect)
    lab: object  # LabResult
    doe: EffectDoe | None
    linear_doe: object | None  # StudyResult on the calibrated linear vehicle
    linear_check: dict | None  # its recommendation simulated with the effects
    timings: dict
    images: dict
    scenario: str | None = None  # the scenario file of the drive (None: Table 3 defaults)
    speed: float = 0.0  # of the drive (m/s)
    doe_speed: float = 0.0  # of the DOE manoeuvre (m/s)

    @property
    def experiment(self):
        """The calibrated experiment the story ends with (the lab's last step)."""
        return self.lab.final.experiment


def _rel(p) -> str:
    """A path relative to the working directory when it is below it (shorter in reports)."""
    p = Path(p)
    try:
        return str(p.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(p)


def _pct(new, old):
    return 100.0 * (new / old - 1.0)


def story_markdown(s: Story) -> str:
    from halfcar.analysis.compare import CHANNEL_LABELS
    from halfcar.loop.lab import diagnosis_markdown, history_table, parameter_table

    L = ["# halfcar demo: from a phone drive to recommended suspension coefficients", ""]
    L += ["This report tells the whole story on one drive: replay the phone's IMU bag, "
          "estimate the body's motion, compare the model with the measurement, diagnose "
          "which physical effect the model misses, add it and refit (the error falls), then "
          "tune the corrected model by the paper's DOE and read off recommended coefficients.",
          ""]
    p = s.paper
    L += ["## 1. The paper's SUV (check against Table 4)", "",
          "| quantity | halfcar | paper (Table 4) |", "|---|---|---|",
          f"| peak pitch (deg) | {p['peak_pitch_deg']:.4f} | 1.108 |",
          f"| peak vertical acceleration (m/s^2) | {p['peak_acceleration']:.4f} | 4.2628 |",
          "", f"![bump response]({s.images['paper'].name})", ""]
    L += ["## 2. The drive", ""]
    g = s.generated
    if g and not g.get("bundled"):
        e = dict(g["effect"])
        name = e.pop("name")
        L += [f"**Simulated drive with a hidden effect** (generated by the demo into "
              f"`{s.bag.name}`): a 10 Hz phone IMU with phone noise, {g['duration']:.0f} s at "
              f"{g['speed']:.3f} m/s over the 4 cm x 40 cm bump. The real car differs from "
              "Table 3 (" + ", ".join(f"{k} = {v:.6g}" for k, v in g["vehicle"].items())
              + f") and has **{name}** (" + ", ".join(f"{k} = {v:g}" for k, v in e.items())
              + "). The scenario the tools are given says only Table 3, the speed and the "
              "bump: the effect is hidden from them.", ""]
    else:
        L += [f"Bundled phone drive `{_rel(s.bag)}`"
              + (f" with its scenario `{_rel(s.scenario)}`" if s.scenario else "")
              + f", {s.speed:.3f} m/s ({3.6 * s.speed:.1f} km/h)."
              + (f" {g['description']}." if g and g.get("description") else ""), ""]
        if g:
            e = dict(g["effect"])
            L += [f"**It hides an effect**: the car has **{e.pop('name')}** ("
                  + ", ".join(f"{k} = {v:g}" for k, v in e.items())
                  + "); its scenario, which is all the tools are given, does not list it "
                  "(the bag's JSON does, for this report only).", ""]
    L += [f"Replayed in-process from the bag: {s.imu_samples} IMU samples.", ""]
    L += ["## 3. Estimate", ""]
    if s.estimate_error:
        ee = s.estimate_error
        L += [f"Online estimator vs the bag's ground truth: pitch RMS error "
              f"{ee['pitch_rms_deg']:.3f} deg (max {ee['pitch_max_deg']:.3f} deg), vertical "
              f"acceleration RMS error {ee['vertical_acceleration_rms']:.3f} m/s^2 over "
              f"{ee['n']} samples.", ""]
    L += [f"![estimate]({s.images['estimate'].name})", ""]
    a = s.as_given
    L += ["## 4. Compare: the model as given vs the measurement", "",
          "The scenario's model (its vehicle, no effect), aligned to the data (bump arrival "
          "time, sensor biases, speed scale) but not calibrated:", "",
          "| channel | fit % | noise-limited fit % | RMS error |", "|---|---|---|---|"]
    for c, m in a.channels.items():
        L.append(f"| {CHANNEL_LABELS.get(c, c)} ({m['unit']}) | {m['fit_percent']:.1f} | "
                 f"{m['noise_limited_fit_percent']:.1f} | {m['rmse']:.3g} |")
    L += [""] + [f"- {x}" for x in a.summary] + ["",
                                                    f"![as given]({s.images['as_given'].name})",
                                                    ""]
    lab = s.lab
    d0 = lab.steps[0].diagnosis
    L += ["## 5. Diagnose: which effect is missing?", "",
          "The base model is calibrated first (kfs, krs, bf, br; a mere parameter mismatch is "
          "fixed here and is not an effect), then every library effect is tried.", ""]
    L += diagnosis_markdown(d0, level=3)
    L += ["## 6. Add it and refit: the error falls", ""]
    L += history_table(lab) + [""]
    s0, sf = lab.steps[0], lab.final
    L += [f"Effects added: **{', '.join(lab.added) or 'none'}** (stopped: {lab.stop_reason}). "
          f"Mean fit {s0.fit_percent_mean:.1f} % -> {sf.fit_percent_mean:.1f} %, chi-square "
          f"{s0.chi2:.0f} -> {sf.chi2:.0f} (n = {sf.n}; a model at the noise level has "
          f"chi-square about n).", "",
          f"![error falls]({s.images['history'].name})", "",
          f"![overlay]({s.images['overlay'].name})", "", "### Parameters per step", ""]
    L += parameter_table(lab) + [""]
    if s.generated:
        e = dict(s.generated["effect"])
        found = {k: v["value"] for st in lab.steps if st.added == e["name"]
                 for k, v in st.parameters().items() if k.startswith(e["name"] + ".")}
        if found:
            L += ["Hidden vs found: " + ", ".join(
                f"{k.split('.', 1)[1]} {e[k.split('.', 1)[1]]:g} vs {v:.4g}"
                for k, v in found.items() if k.split(".", 1)[1] in e), ""]
    L += ["## 7. DOE on the corrected model", ""]
    doe = s.doe
    final_v = sf.result.vehicle
    if doe is not None:
        effs = ", ".join(e.name for e in sf.effects) or "no effect"
        L += [f"The paper's procedure on the calibrated vehicle **with {effs}**: 3^4 full "
              f"factorial on kfs, krs, bf, br at +-20 % ({len(doe.design)} runs, each simulated "
              "with the effects by the nonlinear solver) over the paper's bump at "
              f"{s.doe_speed:.3f} m/s ({3.6 * s.doe_speed:.2f} km/h, the paper's manoeuvre), "
              "full quadratic surfaces, Derringer-Suich desirability minimising peak "
              f"acceleration and peak pitch. ({doe.elapsed_s:.1f} s)", "",
              "| response | R^2 | R^2 adj | R^2 pred |", "|---|---|---|---|"]
        for r, f in doe.fits.items():
            L.append(f"| {r} | {f.r2:.4f} | {f.r2_adj:.4f} | {f.r2_pred:.4f} |")
        L += ["", f"Surrogate optimum: composite desirability D = {doe.D:.3f}.", ""]
        L += [f"- warning: {w}" for w in doe.warnings]
        L += ["", "| model | peak acceleration (m/s^2) | peak pitch (deg) |", "|---|---|---|"]
        for lab_, v in doe.confirmation.items():
            L.append(f"| {lab_} | {v['peak_acceleration']:.4f} | "
                     f"{math.degrees(v['peak_pitch']):.4f} |")
        c0 = doe.confirmation["calibrated"]
        c1 = doe.confirmation["recommended (simulated)"]
        da = _pct(c1["peak_acceleration"], c0["peak_acceleration"])
        L += [f"| change (simulated) | {da:+.1f} % "
              f"| {_pct(c1['peak_pitch'], c0['peak_pitch']):+.1f} % |", ""]
    lin = s.linear_doe
    if lin is not None:
        L += ["For comparison, the same DOE on the calibrated vehicle *without* the effect "
              "(the linear DOE core, `halfcar doe`) recommends "
              + ", ".join(f"{k} = {v:.6g}" for k, v in lin.recommended.items()) + ".", ""]
        chk = s.linear_check
        if chk and doe is not None:
            c0 = doe.confirmation["calibrated"]
            L += ["Simulated on the corrected model (with the effect), that linear "
                  f"recommendation changes peak acceleration by "
                  f"{_pct(chk['peak_acceleration'], c0['peak_acceleration']):+.1f} % and peak "
                  f"pitch by {_pct(chk['peak_pitch'], c0['peak_pitch']):+.1f} % (against the "
                  "corrected DOE's change above).", ""]
    L += ["## 8. Recommended coefficients", ""]
    if doe is not None:
        L += ["| coefficient | calibrated (measured car) | recommended | change |",
              "|---|---|---|---|"]
        for k, v in doe.recommended.items():
            old = float(getattr(final_v, k))
            L.append(f"| {k} | {old:.6g} | {v:.6g} | {_pct(v, old):+.1f} % |")
        L.append("")
    L += ["Units: kfs, krs in N/m; bf, br in N s/m. The calibrated vehicle with its effects is "
          "in `lab/vehicle.yaml` (usable by `halfcar simulate`, `halfcar doe --vehicle`).", ""]
    L += ["## Run time", "", "| stage | s |", "|---|---|"]
    L += [f"| {k} | {v:.1f} |" for k, v in s.timings.items() if not k.startswith("_")]
    L.append("")
    return "\n".join(L)


__all__ = ["DOE_RESPONSES", "HIDDEN_EFFECT", "EffectDoe", "Story", "effect_doe",
           "effect_responses", "estimate", "make_hidden_effect_bag", "plot_estimate",
           "story_markdown", "true_vehicle"]
