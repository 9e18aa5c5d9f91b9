"""``halfcar lab``: compare -> diagnose -> add the missing effect -> refit, until noise is left.

Each step names (or lets you name) the physical effect the residual calls for,
refits the model with it and shows how much the error fell. Writes
``DIR/lab.md`` (+ ``lab.html``), ``DIR/lab.json``, the plots and the final
calibrated ``DIR/vehicle.yaml`` with the effects found.
"""

from __future__ import annotations

from pathlib import Path

from halfcar.cli._drives import (
    add_drive_arguments,
    add_mcap_argument,
    check_outputs,
    load_drives,
    write_mcap_view,
)


def register(sub):
    """Add ``halfcar lab`` to the sub-parsers ``sub``."""
    p = sub.add_parser("lab", help="the model-improvement loop: diagnose, add effect, refit",
                       description=__doc__.split("\n\n")[0])
    add_drive_arguments(p, many=False)
    p.add_argument("--out", type=Path, required=True, help="output folder for the report")
    p.add_argument("--add", action="append", default=[], metavar="EFFECT",
                   help="add this effect at the next step whatever the diagnosis says: a name "
                   "or name:param=value,... (the values start its refit; repeatable: one per "
                   "step, in order); then the loop follows the diagnosis. A step that makes "
                   "the model worse is not kept")
    p.add_argument("--effect-file", action="append", default=[], type=Path, metavar="F.py",
                   help="a .py file with your own Effect classes (candidates, and nameable "
                   "with --add)")
    p.add_argument("--candidates", help="comma-separated effects diagnosis may suggest, names "
                   "or spec strings (default: the whole library and your effect files, the "
                   "scenario's effect_files included)")
    p.add_argument("--max-steps", type=int, default=3, help="most effects added (default 3)")
    p.add_argument("--interactive", action="store_true",
                   help="ask at each step: accept the suggestion, name another effect, or stop")
    p.add_argument("--refit", type=int, default=2,
                   help="screened candidates refitted fully per diagnosis (default 2)")
    add_mcap_argument(p)
    p.set_defaults(func=run)


def _say(msg):
    print(f"[lab] {msg}", flush=True)


def run(args):
    """``halfcar lab``: the model-improvement loop on the drive, with its report; exit 0."""
    from halfcar.effects.loader import build_effects, check_effect_files, load_namespace
    from halfcar.io.scenario import load_scenario
    from halfcar.loop.lab import added_effects, candidate_names, interactive_chooser, run_lab
    from halfcar.reports.lab_report import write_lab_report
    from halfcar.sim.force_step import user_effect_warnings

    if args.max_steps < 0:
        raise ValueError(f"--max-steps must be >= 0; got {args.max_steps}")
    scenario = load_scenario(args.scenario)
    check_effect_files(scenario)  # code files: refused unless opted in, before any runs
    inputs = [args.scenario, *scenario.effect_files, *args.effect_file,
              *([args.bags] if args.bags else [])]
    out = check_outputs([args.out, args.mcap], inputs, args.force)
    # one namespace: the scenario's effect_files and --effect-file, loaded before any name
    # on the command line is read
    user = load_namespace(scenario, args.effect_file)
    add = added_effects(args.add)  # a typo or a bad value fails now, not after minutes
    cands = candidate_names(args.candidates, user)
    if user:
        _say(f"loaded your effect(s): {', '.join(user)}")
    for w in user_effect_warnings(scenario, user):
        _say(f"warning: {w}")
    effects = build_effects(scenario)
    drives, sources = load_drives(args, scenario, effects)
    for note in scenario.notes():
        _say(note)
    from halfcar.loop.experiment import Experiment

    if effects and not args.sim:
        _say("the scenario's effects are in the model from the start: "
             + ", ".join(e.name for e in effects))
    # With --sim the scenario's effects are what the simulated car has (hidden from the model)
    exp = Experiment.from_scenario(drives, scenario, effects=effects if not args.sim else [])
    for line in exp.used:
        _say(f"using {line}")
    chooser = interactive_chooser() if args.interactive else None
    res = run_lab(exp, candidates=cands, add=add, max_steps=args.max_steps,
                  chooser=chooser, refit=args.refit, progress=_say)
    print()
    from halfcar.reports.lab_report import history_table

    for line in history_table(res):
        print(f"  {line}")
    for r in res.rejected:
        print(f"  not added: {r.added} (step {r.index}) made the model worse: {r.reason}")
    print(f"  effects added: {', '.join(res.added) or 'none'} ({res.stop_reason})")
    print(f"  final model: {res.final.result.trust()['statement']}")
    with out.stage(args.out, folder=True) as tmp:
        paths = write_lab_report(res, tmp, title=f"The lab loop: {', '.join(sources)}",
                                 extra={"sources": sources, "scenario": str(args.scenario)},
                                 vehicle_header="calibrated by halfcar lab from "
                                 f"{', '.join(sources)} with scenario {args.scenario}; effects "
                                 f"found: {', '.join(res.added) or 'none'}", force=True)
    names = [paths["markdown"], paths["html"], paths["json"], paths["vehicle"]]
    _say("wrote " + ", ".join(str(args.out / Path(p).name) for p in names if p))
    if args.mcap is not None:
        # the final model as /model, /residual; every step's under /step<i>/
        views = [("", res.final.experiment.compare())]
        views += [(f"/step{s.index}", s.experiment.compare()) for s in res.steps[:-1]
                  if s.experiment is not None]
        write_mcap_view(args, out, views, None if args.sim else args.bags, scenario, _say)
    return 0
