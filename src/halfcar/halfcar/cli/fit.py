"""``halfcar fit``: calibrate model parameters (and nuisance terms) to measured drives."""

from __future__ import annotations

import json
import math
from pathlib import Path

from halfcar.cli import UserError
from halfcar.cli._drives import (
    add_drive_arguments,
    add_roadfit_arguments,
    check_outputs,
    load_drives,
    roadfit_options,
)


def register(sub):
    p = sub.add_parser("fit", help="calibrate the model to measured drives (least squares)")
    add_drive_arguments(p, many=True)
    add_roadfit_arguments(p)
    p.add_argument("--params", help="comma-separated parameters to fit (overrides fit.parameters"
                   " of the scenario), e.g. kfs,krs,bf,br or tire_damping.c")
    p.add_argument("-o", "--output", type=Path, help="write the calibrated vehicle YAML here")
    p.add_argument("--json", type=Path, help="write the full fit result as JSON here")
    p.add_argument("--max-evaluations", type=int,
                   help="budget of model evaluations (default fit.max_evaluations, 2000); "
                        "when spent, the best-so-far result is reported as not converged")
    p.add_argument("--allow-gaps", action="store_true",
                   help="write a vehicle even from a drive whose stamps have gaps or went "
                        "backwards (by default such a drive is fitted only with --json)")
    p.set_defaults(func=run)


def _say(msg):
    print(f"[fit] {msg}", flush=True)


def run(args):
    from halfcar.effects.loader import build_effects
    from halfcar.io.scenario import load_scenario, write_vehicle_yaml
    from halfcar.loop.experiment import Experiment

    scenario, fit_options = roadfit_options(args, load_scenario(args.scenario))
    inputs = [args.scenario, *scenario.effect_files,
              *(args.bags if isinstance(args.bags, list) else [])]
    out = check_outputs([args.output, args.json], inputs, args.force)
    effects = build_effects(scenario)
    params = None
    if args.params:
        params = [s.strip() for s in args.params.split(",") if s.strip()]
    drives, sources = load_drives(args, scenario, effects)
    for note in scenario.notes():
        _say(note)
    for d in drives:
        for note in d.input_notes():
            _say(f"input: {note}")
    repaired = [d.name for d in drives if d.gaps() or d.input_report.get("out_of_order")
                or d.input_report.get("duplicates")]
    if repaired and args.output and not args.allow_gaps:
        raise UserError(f"not writing a vehicle from {', '.join(map(repr, repaired))}: its stamps "
                        "have gaps or went backwards (said above); cut the drive (fit.window, "
                        "--event) or pass --allow-gaps")
    changes = {"parameters": tuple(params)} if params else {}
    if args.max_evaluations:
        changes["max_evaluations"] = args.max_evaluations
    exp = Experiment.from_scenario(drives, scenario, effects=effects, **changes)
    for line in exp.used:
        _say(f"using {line}")
    if exp.sensor is None:
        _say("imu.sensor not given: the sensor's low-pass cutoff is fitted (sensor_cutoff)")
    res = exp.fit(progress=_say, **fit_options)
    print(format_result(res))
    if args.output:
        extra = None
        if res.effects:
            extra = {"effects": res.to_dict()["effects"]}
        header = (f"calibrated by halfcar fit from {', '.join(sources)} with scenario "
                  f"{args.scenario}\nfitted: " + ", ".join(
                      f"{n} = {v:.6g} +- {e:.2g}" for n, v, e, s in
                      zip(res.names, res.values, res.std_errors, res.specs, strict=True)
                      if s.kind != "nuisance"))
        with out.stage(args.output) as tmp:
            write_vehicle_yaml(res.vehicle, tmp, force=True, header=header, extra=extra)
        _say(f"wrote {args.output}")
    if args.json:
        d = res.to_dict()
        d["sources"] = sources
        d["scenario"] = str(args.scenario)
        d["notes"] = scenario.notes()
        with out.stage(args.json) as tmp:
            tmp.write_text(json.dumps(d, indent=1))
        _say(f"wrote {args.json}")
    return 0


def format_result(res) -> str:
    """The estimates, standard errors, strong correlations and warnings as text."""
    lines = [f"{'parameter':20s} {'estimate':>14s} {'std error':>11s} {'rel.':>7s} "
             f"{'start':>12s}  unit"]
    for n, v, e, s in zip(res.names, res.values, res.std_errors, res.specs, strict=True):
        rel = f"{100 * e / abs(v):6.2f}%" if v and math.isfinite(e) else "    -  "
        lines.append(f"{n:20s} {v:14.6g} {e:11.3g} {rel:>7s} {s.x0:12.6g}  {s.unit}")
    lines.append(f"chi-square {res.chi2:.1f} for {res.dof} degrees of freedom "
                 f"(reduced {res.s2:.3f}); {res.n_evaluations} of {res.max_evaluations} model "
                 f"evaluations, {res.n_simulations} simulations, {res.elapsed_s:.2f} s")
    for di, (a, b) in enumerate(zip(res.fit_percent_initial, res.fit_percent, strict=True)):
        name = res.problem.drives[di].name if res.problem is not None else str(di)
        lines.append(f"fit % ({name}): " + ", ".join(
            f"{c} {a[c]:.1f} -> {b[c]:.1f}" for c in b))
    if getattr(res, "road_shape", None) is not None:
        lines.extend(res.road_shape.summary())  # every family's chi-square and BIC
    for di, models in enumerate(getattr(res, "noise_model", None) or []):
        if models:
            lines.append(f"coloured noise (drive {di}): " + ", ".join(
                f"{c} AR({m.order})" for c, m in models.items()))
    lines.append(f"status: {res.status}"
                 + ("" if res.converged else " (best-so-far result; raise fit.max_evaluations "
                                             "or --max-evaluations to go on)"))
    for w in res.warnings:
        lines.append(f"warning: {w}")
    return "\n".join(lines)
