"""``halfcar compare``: model vs measurement report (plots, fit %, residual analysis)."""

from __future__ import annotations

from pathlib import Path

from halfcar.cli import UserError
from halfcar.cli._drives import add_drive_arguments, check_outputs, load_drives


def register(sub):
    p = sub.add_parser("compare", help="compare the model with a measured drive (report)")
    add_drive_arguments(p, many=False)
    p.add_argument("--vehicle", type=Path,
                   help="calibrated vehicle YAML (from halfcar fit); default: the scenario's")
    p.add_argument("--out", type=Path, required=True, help="output folder for the report")
    p.set_defaults(func=run)


def _say(msg):
    print(f"[compare] {msg}", flush=True)


def run(args):
    from halfcar.analysis.compare import write_report
    from halfcar.effects.loader import build_effects
    from halfcar.io.scenario import load_calibrated_effects, load_scenario, load_vehicle_yaml

    scenario = load_scenario(args.scenario)
    inputs = [args.scenario, args.vehicle, *scenario.effect_files,
              *([args.bags] if args.bags else [])]
    out = check_outputs([args.out], inputs, args.force)
    vehicle = load_vehicle_yaml(args.vehicle) if args.vehicle else scenario.vehicle
    effects = build_effects(scenario)
    if args.vehicle:
        # effect values calibrated by halfcar fit replace the scenario's
        calibrated = load_calibrated_effects(args.vehicle)
        effects = [e.replace(**calibrated[e.name]) if e.name in calibrated else e
                   for e in effects]
        missing = sorted(set(calibrated) - {e.name for e in effects})
        if missing:
            _say(f"warning: {args.vehicle} was calibrated with effect(s) {missing}, which the "
                 "scenario does not list under effects:; they are not simulated")
    drives, sources = load_drives(args, scenario, effects)
    for note in scenario.notes():
        _say(note)
    from halfcar.loop.experiment import Experiment

    if len(drives) > 1:
        raise UserError(f"compare takes one drive; {len(drives)} events were chosen: give "
                        "--event N (fit and diagnose take several)")
    exp = Experiment.from_scenario(drives, scenario, effects=effects, vehicle=vehicle)
    used = list(exp.used)
    for line in used:
        _say(f"using {line}")
    origin = f"from {args.vehicle}" if args.vehicle else f"from the scenario {args.scenario}"
    _say(f"vehicle {origin}: " + ", ".join(f"{k} = {float(v):.6g}"
                                           for k, v in vehicle.to_dict().items()))
    _say("aligning the model to the data (bump arrival time, biases, speed scale"
         + (", the sensor's cutoff)" if exp.sensor is None else ")"))
    r = exp.compare()
    with out.stage(args.out, folder=True) as tmp:
        paths = write_report(r, tmp, extra={"sources": sources,
                                            "scenario": str(args.scenario),
                                            "vehicle_file": str(args.vehicle or ""),
                                            "vehicle_source": origin,
                                            "vehicle": vehicle.to_dict(),
                                            "used": used,
                                            "notes": scenario.notes()},
                             title=f"Model vs measurement: {', '.join(sources)}")
    for line in r.summary:
        print(f"  {line}")
    _say(f"wrote {args.out / paths['markdown'].name}, {args.out / paths['json'].name} and "
         f"{len(paths['images'])} plots")
    return 0
