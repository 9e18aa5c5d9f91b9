"""``halfcar demo``: the whole story, end to end, in one report (``OUT/report.md``).

The paper's SUV over the paper's bump (peaks vs Table 4), then a phone drive
that hides an effect: replay -> estimate -> compare -> diagnose -> add the
effect -> refit (the error falls) -> DOE on the corrected model ->
recommended coefficients. See :mod:`halfcar.reports.story`.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

from halfcar.cli.simulate import speed_arg
from halfcar.sim.solver import DEFAULT_SPEED

#: The bundled phone drive that hides an effect (bags/README.md).
BUNDLED = "suv_bump_10kmh_effect"


def register(sub):
    p = sub.add_parser("demo", help="run the end-to-end demo and write its report")
    p.add_argument("--out", type=Path, default=Path("out"), help="output folder")
    p.add_argument("--force", action="store_true",
                   help="replace an existing output folder (one a halfcar command wrote)")
    p.add_argument("--speed", type=speed_arg, default=DEFAULT_SPEED, metavar="SPEED",
                   help="speed: m/s, or with a unit (10km/h, 3mph)")
    p.add_argument("--bag", type=Path,
                   help=f"phone drive to use (default: bags/{BUNDLED}, else a generated one "
                   "with a hidden effect)")
    p.add_argument("--scenario", type=Path,
                   help="what is known about the drive (default: BAG.scenario.yaml beside the "
                   "bag, else Table 3, --speed and the paper's bump)")
    p.add_argument("--generate", action="store_true",
                   help="simulate the drive with a hidden effect even if a bundled one exists")
    p.add_argument("--duration", type=float, default=10.0,
                   help="length of the generated drive (s, default 10)")
    p.add_argument("--candidates",
                   help="comma-separated effects the diagnosis tries (default: the library)")
    p.add_argument("--max-steps", type=int, default=2, help="most effects added (default 2)")
    p.add_argument("--refit", type=int, default=2,
                   help="screened candidates refitted fully per diagnosis (default 2)")
    p.add_argument("--no-doe", action="store_true", help="skip the DOE stage")
    p.set_defaults(func=run)


#: (staged folder, --out) while a run writes: messages name the final paths.
_STAGED: list[tuple[str, str]] = []


def step(msg):
    for tmp, final in _STAGED:
        msg = str(msg).replace(tmp, final)
    print(f"[demo] {msg}", flush=True)


def paper_part(out: Path, speed: float) -> tuple[dict, Path]:
    """The paper's SUV over the paper's bump: peaks vs Table 4 and a plot."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from halfcar.io.bag_write import write_imu_bag
    from halfcar.sim.imu import PHONE_NOISE, synthesize_imu
    from halfcar.sim.solver import simulate
    from halfcar.sim.truth import truth_from_response
    from halfcar.vehicle.params import VehicleParams

    params = VehicleParams()
    step(f"simulating the Table 3 SUV over the 4 cm x 40 cm bump at {speed:.3f} m/s "
         f"({3.6 * speed:.2f} km/h)")
    r = simulate(params, speed=speed)
    s = r.summary()
    pk_p = math.degrees(s["peak_pitch"][0])
    pk_a = float(s["peak_acceleration"][0])
    print(f"  peak pitch             {pk_p:.4f} deg   (paper, Table 4: 1.108 deg)")
    print(f"  peak vertical accel.   {pk_a:.4f} m/s^2 (paper, Table 4: 4.2628 m/s^2)")
    print(f"  {params.static_equilibrium().describe()}")
    fig, ax = plt.subplots(2, 1, sharex=True, figsize=(8, 5))
    ax[0].plot(r.t, [math.degrees(v) for v in r.pitch[0]])
    ax[0].set_ylabel("pitch (deg, + nose-up)")
    ax[1].plot(r.t, r.heave_acceleration[0])
    ax[1].set_ylabel("vertical acc. (m/s$^2$)")
    ax[1].set_xlabel("time (s)")
    ax[0].set_title("Table 3 SUV over the paper's bump")
    fig.tight_layout()
    png = out / "bump_response.png"
    fig.savefig(png, dpi=120)
    plt.close(fig)
    step(f"wrote {png}")
    imu, _ = synthesize_imu(r, 10.0, noise=PHONE_NOISE, seed=1)
    step(f"synthesised a 10 Hz phone IMU stream ({len(imu)} samples)")
    bag = write_imu_bag(out / "suv_bump_phone", imu, truth=truth_from_response(r, imu.t),
                        overwrite=True)
    step(f"wrote {bag} (rosbag2: /imu and /truth/*; try `halfcar bag info {bag}`)")
    return {"peak_pitch_deg": pk_p, "peak_acceleration": pk_a}, png


def bundled_bag() -> Path | None:
    """``bags/<BUNDLED>`` of the source tree (or of the working directory), if present."""
    for root in (Path(__file__).resolve().parents[4], Path.cwd()):
        p = root / "bags" / BUNDLED
        if (p / "metadata.yaml").is_file():
            return p
    return None


def drive_source(args):
    """``(bag, scenario path or None, hidden dict or None, generate?)``."""
    bag = args.bag
    if bag is None and not args.generate:
        bag = bundled_bag()
    if bag is None:
        return None, args.scenario, None, True
    if not bag.exists():
        raise ValueError(f"bag not found: {bag}")
    scen = args.scenario
    if scen is None:
        beside = bag.parent / f"{bag.name}.scenario.yaml"
        scen = beside if beside.is_file() else None
    hidden = None
    meta = bag.parent / f"{bag.name}.json"
    if meta.is_file():
        import json

        effs = json.loads(meta.read_text()).get("hidden_effects") or []
        if effs:
            hidden = {"effect": dict(effs[0]), "bundled": True,
                      "description": json.loads(meta.read_text()).get("description", "")}
    return bag, scen, hidden, False


def run(args):
    """Claim ``--out`` (halfcar.common.outputs), write the demo into a staged copy, rename it in."""
    from halfcar.common.outputs import claim_for_run

    bag, scen, _, _ = drive_source(args)
    c = claim_for_run([args.out], [bag, scen], args.force)
    with c.stage(args.out, folder=True) as out:
        _STAGED.append((str(out), str(args.out)))
        try:
            code = _run_into(args, out)
        finally:
            _STAGED.pop()
    step(f"the finished report is in {args.out} (written beside it, then renamed into place)")
    return code


def _run_into(args, out: Path):
    from halfcar.analysis.compare import write_report
    from halfcar.calibration.measured_drive import drive_from_imu
    from halfcar.estimation import compare_to_truth
    from halfcar.io.bag_read import read_imu, read_truth
    from halfcar.loop.lab import candidate_names, run_lab, write_lab_report
    from halfcar.reports.story import (
        Story,
        effect_doe,
        effect_responses,
        estimate,
        make_hidden_effect_bag,
        plot_estimate,
        story_markdown,
    )
    from halfcar.roads.profiles import ParabolicBump
    from halfcar.vehicle.params import VehicleParams

    timings = {}
    tick = time.perf_counter()

    def lap(name, t0):
        timings[name] = time.perf_counter() - t0
        return time.perf_counter()

    paper, paper_png = paper_part(out, args.speed)
    t = lap("paper SUV", tick)

    bag, scen_path, generated, generate = drive_source(args)
    if scen_path is not None:
        from halfcar.io.scenario import load_scenario

        scenario = load_scenario(scen_path)
        vehicle, road, speed = scenario.vehicle, scenario.road, scenario.speed
        step(f"scenario {scen_path}: speed {speed:.3f} m/s; "
             + ("; ".join(scenario.notes()) or "vehicle as given"))
    else:
        vehicle, road, speed = VehicleParams(), ParabolicBump(), args.speed
    if generate:
        bag = out / "drive_hidden_effect"
        step(f"no bundled drive with a hidden effect: simulating one into {bag} "
             f"({args.duration:.0f} s, 10 Hz phone IMU, an effect the scenario does not name)")
        generated = make_hidden_effect_bag(bag, speed=speed, duration=args.duration)
    else:
        step(f"using the drive {bag}" + (" (it hides an effect its scenario does not list)"
                                         if generated else ""))
    t = lap("drive", t)

    step(f"replaying {bag} in-process")
    imu = read_imu(bag)
    try:
        truth = read_truth(bag)
    except (KeyError, LookupError, ValueError):
        truth = None
    step(f"{len(imu)} IMU samples; ground truth {'found' if truth is not None else 'absent'}")
    step("estimating pitch and vertical acceleration (online EKF)")
    est = estimate(imu, speed)
    est_png = plot_estimate(out / "estimate.png", est, truth)
    est_err = None
    if truth is not None:
        e = compare_to_truth(est.t, est.pitch, est.vertical_acceleration, truth)
        est_err = {"pitch_rms_deg": e.pitch_rms_deg, "pitch_max_deg": e.pitch_max_deg,
                   "vertical_acceleration_rms": e.vertical_acceleration_rms, "n": e.n}
        step(f"estimate vs truth: pitch RMS {e.pitch_rms_deg:.3f} deg, vertical acc. RMS "
             f"{e.vertical_acceleration_rms:.3f} m/s^2")
    t = lap("replay + estimate", t)

    from halfcar.loop.experiment import Experiment

    drive = drive_from_imu(imu, speed, name=bag.name)
    if scen_path is not None:
        exp = Experiment.from_scenario(drive, scenario, effects=[])
    else:
        exp = Experiment(drive, vehicle, road)
    step("comparing the model as given (the scenario's vehicle, no effect) with the measurement")
    as_given = exp.compare()
    for line in as_given.summary:
        print(f"  {line}")
    write_report(as_given, out / "compare", title="The model as given vs the measurement")
    given_png = out / "compare" / "compare_overlay.png"
    t = lap("compare", t)

    step("the lab loop: calibrate -> diagnose -> add the effect -> refit -> diagnose ...")
    cands = candidate_names(args.candidates)
    lab = run_lab(exp, candidates=cands, max_steps=args.max_steps, refit=args.refit,
                  progress=lambda m: step(f"  {m}"))
    paths = write_lab_report(lab, out / "lab", title="The lab loop on the demo drive",
                             force=True)
    t = lap("diagnose + refit (lab loop)", t)
    for s in lab.steps:
        step(f"step {s.index} ({s.added or 'calibrated base'}): mean fit "
             f"{s.fit_percent_mean:.1f} %, chi-square {s.chi2:.0f}")

    doe = lin = chk = None
    final = lab.final
    if not args.no_doe:
        names = ", ".join(e.name for e in final.effects) or "no effect"
        step(f"DOE on the corrected model ({names}): 3^4 full factorial +-20 % on kfs, krs, "
             f"bf, br, simulated with the effects over the paper's bump at {args.speed:.3f} m/s")
        doe = effect_doe(final.experiment, ParabolicBump(), args.speed)
        step("recommended: " + ", ".join(f"{k} = {v:.6g}" for k, v in doe.recommended.items()))
        t = lap("DOE (with effects)", t)
        from halfcar.doe.paper import paper_config
        from halfcar.doe.study import run_study

        step("the same DOE on the calibrated vehicle without the effect (linear), for contrast")
        lin = run_study(paper_config(args.speed, base=final.result.vehicle, direct=False))
        if final.effects:
            chk = {k: float(v[0]) for k, v in effect_responses(
                lin.recommended_vehicle(), final.effects, ParabolicBump(), args.speed).items()}
        t = lap("DOE (linear, for contrast)", t)
    timings["total"] = time.perf_counter() - tick

    images = {"paper": paper_png, "estimate": est_png, "as_given": given_png,
              "history": paths["images"][0], "overlay": paths["images"][1]}
    story = Story(paper, bag, generated, len(imu), est_err, as_given, lab, doe, lin, chk,
                  timings, images, str(scen_path) if scen_path else None, speed, args.speed)
    md = story_markdown(story)
    # images live in subfolders: point the report at them relative to out/
    for key in ("as_given", "history", "overlay"):
        p = Path(images[key])
        md = md.replace(f"]({p.name})", f"]({p.relative_to(out)})")
    rp = out / "report.md"
    rp.write_text(md)
    from halfcar.loop.lab import markdown_to_html

    html = markdown_to_html(md, "halfcar demo")
    if html is not None:
        (out / "report.html").write_text(html)
    step(f"wrote {rp}" + (" and report.html" if html else "") + f" in {timings['total']:.0f} s")
    return 0
