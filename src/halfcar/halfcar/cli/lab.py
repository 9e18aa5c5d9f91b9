"""``halfcar lab``: compare -> diagnose -> add the missing effect -> refit, until noise is left.

Each step names (or lets you name) the physical effect the residual calls for,
refits the model with it and shows how much the error fell. Writes
``DIR/lab.md`` (+ ``lab.html``), ``DIR/lab.json``, the plots and the final
calibrated ``DIR/vehicle.yaml`` with the effects found.
"""

from __future__ import annotations

from pathlib import Path

from halfcar.cli._drives import add_drive_arguments, check_outputs, load_drives


def register(sub):
    p = sub.add_parser("lab", help="the model-improvement loop: diagnose, add effect, refit",
                       description=__doc__.split("\n\n")[0])
    add_drive_arguments(p, many=False)
    p.add_argument("--out", type=Path, required=True, help="output folder for the report")
    p.add_argument("--add", action="append", default=[], metavar="EFFECT",
                   help="add this effect at the next step whatever the diagnosis says "
                   "(repeatable: one per step, in order); then the loop follows the diagnosis")
    p.add_argument("--effect-file", action="append", default=[], type=Path, metavar="F.py",
                   help="a .py file with your own Effect classes (candidates, and nameable "
                   "with --add)")
    p.add_argument("--candidates", help="comma-separated effects diagnosis may suggest "
                   "(default: the whole library and your effect files)")
    p.add_argument("--max-steps", type=int, default=3, help="most effects added (default 3)")
    p.add_argument("--interactive", action="store_true",
                   help="ask at each step: accept the suggestion, name another effect, or stop")
    p.add_argument("--refit", type=int, default=2,
                   help="screened candidates refitted fully per diagnosis (default 2)")
    p.set_defaults(func=run)


def _say(msg):
    print(f"[lab] {msg}", flush=True)


def run(args):
    from halfcar.effects import effect_class
    from halfcar.effects.loader import build_effects
    from halfcar.io.scenario import load_scenario
    from halfcar.loop.lab import (
        candidate_names,
        interactive_chooser,
        load_user_effects,
        run_lab,
        write_lab_report,
    )

    if args.max_steps < 0:
        raise ValueError(f"--max-steps must be >= 0; got {args.max_steps}")
    scenario = load_scenario(args.scenario)
    inputs = [args.scenario, *scenario.effect_files, *args.effect_file,
              *([args.bags] if args.bags else [])]
    out = check_outputs([args.out], inputs, args.force)
    user = load_user_effects(args.effect_file)
    for name in args.add:
        effect_class(name)  # a typo fails now, not after minutes of fitting
    cands = candidate_names(args.candidates, user)
    if user:
        _say(f"loaded your effect(s): {', '.join(user)}")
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
    res = run_lab(exp, candidates=cands, add=args.add, max_steps=args.max_steps,
                  chooser=chooser, refit=args.refit, progress=_say)
    print()
    from halfcar.loop.lab import history_table

    for line in history_table(res):
        print(f"  {line}")
    print(f"  effects added: {', '.join(res.added) or 'none'} ({res.stop_reason})")
    with out.stage(args.out, folder=True) as tmp:
        paths = write_lab_report(res, tmp, title=f"The lab loop: {', '.join(sources)}",
                                 extra={"sources": sources, "scenario": str(args.scenario)},
                                 vehicle_header="calibrated by halfcar lab from "
                                 f"{', '.join(sources)} with scenario {args.scenario}; effects "
                                 f"found: {', '.join(res.added) or 'none'}", force=True)
    names = [paths["markdown"], paths["html"], paths["json"], paths["vehicle"]]
    _say("wrote " + ", ".join(str(args.out / Path(p).name) for p in names if p))
    return 0
