"""``halfcar diagnose``: which physical effect is the model missing?

Calibrates the base model to the drive, refits it with each library effect,
ranks the effects by BIC and prints the verdict (an effect name or ``none``).
``--json`` writes the machine-readable result; ``--out`` a Markdown report with
before/after overlay plots of the top candidates and, when no library effect
explains the residual, the sparse-regression hints.
"""

from __future__ import annotations

import json
from pathlib import Path

from halfcar.cli._drives import (
    add_drive_arguments,
    add_mcap_argument,
    check_outputs,
    load_drives,
    write_mcap_view,
)


def register(sub):
    """Add ``halfcar diagnose`` to the sub-parsers ``sub``."""
    p = sub.add_parser("diagnose", help="name the physical effect the model is missing",
                       description=__doc__.split("\n\n")[0])
    add_drive_arguments(p, many=False)
    p.add_argument("--json", type=Path, help="write the diagnosis as JSON here")
    p.add_argument("--out", type=Path, help="output folder for the Markdown report and plots")
    p.add_argument("--candidates", help="comma-separated effects to try, names or spec strings "
                   "name:param=value,... (default: the library and your effect files, the "
                   "scenario's effect_files included)")
    p.add_argument("--effect-file", action="append", default=[], type=Path, metavar="F.py",
                   help="a .py file with your own Effect classes (tried as candidates too)")
    p.add_argument("--top", type=int, default=2,
                   help="before/after plots for this many top candidates (default 2)")
    add_mcap_argument(p)
    p.set_defaults(func=run)


def _say(msg):
    print(f"[diagnose] {msg}", flush=True)


def run(args):
    """``halfcar diagnose``: rank candidate effects on the drive, write the report; exit 0."""
    from halfcar.effects.loader import build_effects, check_effect_files, load_namespace
    from halfcar.io.scenario import load_scenario
    from halfcar.loop.lab import candidate_names
    from halfcar.reports.lab_report import diagnosis_json, write_diagnosis_report
    from halfcar.sim.force_step import user_effect_warnings

    scenario = load_scenario(args.scenario)
    check_effect_files(scenario)  # code files: refused unless opted in, before any runs
    inputs = [args.scenario, *scenario.effect_files, *args.effect_file,
              *([args.bags] if args.bags else [])]
    out = check_outputs([args.json, args.out, args.mcap], inputs, args.force)
    # one namespace: the scenario's effect_files and --effect-file, loaded before any name
    # on the command line is read
    user = load_namespace(scenario, args.effect_file)
    cands = candidate_names(args.candidates, user)
    for w in user_effect_warnings(scenario, user):
        _say(f"warning: {w}")
    effects = build_effects(scenario)
    drives, sources = load_drives(args, scenario, effects)
    # With --sim the scenario's effects are what the simulated car has (hidden from the
    # model); with a bag they are already in the model and diagnosis looks beyond them.
    active = [] if args.sim else effects
    if active:
        _say("the scenario's effects are in the model: " + ", ".join(e.name for e in active))
    for note in scenario.notes():
        _say(note)
    for d in drives:
        for note in d.input_notes():
            _say(f"input: {note}")
    from halfcar.loop.experiment import Experiment

    if cands is not None:
        cands = [c for c in cands if getattr(c, "name", c) not in {e.name for e in active}]
    exp = Experiment.from_scenario(drives, scenario, effects=active)
    for line in exp.used:
        _say(f"using {line}")
    diag = exp.diagnose(candidates=cands, progress=_say)
    print()
    for line in diag.summary:
        print(f"  {line}")
    print(f"  verdict: {diag.verdict_text}")
    extra = {"sources": sources, "scenario": str(args.scenario)}
    data = diagnosis_json(diag, extra)
    if args.json:
        with out.stage(args.json) as tmp:
            tmp.write_text(json.dumps(data, indent=1))
        _say(f"wrote {args.json}")
    if args.out is not None:
        with out.stage(args.out, folder=True) as tmp:
            paths = write_diagnosis_report(diag, tmp, top=args.top, extra=extra,
                                           title=f"Diagnosis: {', '.join(sources)}")
        _say(f"wrote {args.out / paths['markdown'].name}, {args.out / paths['json'].name} and "
             f"{len(paths['images'])} plots")
    if args.mcap is not None:
        views = [("", diag.experiment.compare())]  # the calibrated base model
        top = diag.top
        if top is not None and top.result is not None and diag.verdict != "none":
            views.append((f"/with_{top.name}", diag.experiment.calibrated(top.result).compare()))
        write_mcap_view(args, out, views, None if args.sim else args.bags, scenario, _say)
    return 0
