"""``halfcar doe``: design of experiments, response surfaces and desirability optimisation.

``halfcar doe --paper-example --out DIR`` reproduces the paper's Table 4
procedure (speed found by root-finding, 3^4 full factorial, quadratic model,
Minitab-style optimiser) and writes ``DIR/report.md`` with plots and
``DIR/report.json``. Without ``--paper-example`` the study is configured by
the options below. ``--robust`` and ``--pareto`` add the beyond-the-paper
sections (robust optimum over 3-30 km/h; comfort / road holding / travel
Pareto front).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

# Only light modules at import time: every `halfcar` command builds this parser.
from halfcar.doe.design import CCD_TYPES, DESIGN_KINDS, PAPER_FACTORS
from halfcar.doe.desirability import AGGREGATES, GOALS
from halfcar.doe.regression import MODELS
from halfcar.doe.responses import DOE_RATE, PAPER_RESPONSES, RESPONSES, Manoeuvre
from halfcar.doe.vehicle import load_vehicle
from halfcar.sim.solver import DEFAULT_SPEED
from halfcar.vehicle.params import VehicleParams

ROBUST_SPEEDS_KMH = (3.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0)


def register(sub):
    p = sub.add_parser("doe", help="DOE + regression + desirability optimisation (paper Table 4)",
                       description="Design of experiments, response surfaces and "
                                   "desirability optimisation (the paper's Table 4 procedure).")
    p.add_argument("--paper-example", action="store_true",
                   help="run the paper's Table 4 worked example")
    p.add_argument("--out", type=Path, default=Path("out/doe"), help="report directory")
    p.add_argument("--force", action="store_true",
                   help="replace an existing report directory (one a halfcar command wrote)")
    p.add_argument("--vehicle", type=Path, help="base vehicle YAML (default: Table 3)")
    p.add_argument("--factors", default=",".join(PAPER_FACTORS),
                   help="comma-separated vehicle parameters (default kfs,krs,bf,br)")
    p.add_argument("--range", dest="pct", type=float, default=20.0,
                   help="+- range around the base vehicle (%%, default 20)")
    p.add_argument("--design", choices=DESIGN_KINDS, default="full")
    p.add_argument("--levels", type=int, default=3, help="full factorial levels (default 3)")
    p.add_argument("--centre-points", type=int, default=0)
    p.add_argument("--ccd-kind", choices=CCD_TYPES, default="face")
    p.add_argument("--speeds-kmh", default=None,
                   help=f"comma-separated speeds (km/h); default {3.6 * DEFAULT_SPEED:.2f}; "
                        "several speeds make a robust study")
    p.add_argument("--road", default="bump",
                   help="road type(s), comma-separated: bump, step, sine, iso8608 (every road "
                        "at every speed; several make a robust study)")
    p.add_argument("--model", choices=MODELS, default="quadratic")
    p.add_argument("--goal", action="append", default=[], metavar="SPEC",
                   help="response:goal[:lower:target:upper[:weight[:importance]]], goal in "
                        f"{GOALS}, response in {list(RESPONSES)}; empty fields default to the "
                        f"observed range; repeatable "
                        f"(default: minimise {' and '.join(PAPER_RESPONSES)})")
    p.add_argument("--aggregate", choices=AGGREGATES, default="mean",
                   help="over several scenarios: mean or worst desirability")
    p.add_argument("--rate", type=float, default=DOE_RATE, help="simulation rate (Hz)")
    p.add_argument("--noise", type=float, default=0.0,
                   help="relative noise added to responses (makes lack-of-fit testable)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-direct", action="store_true",
                   help="skip the direct optimisation on the simulator")
    p.add_argument("--robust", action="store_true",
                   help="add a robust optimum over 3-30 km/h and compare it across speeds")
    p.add_argument("--pareto", type=int, nargs="?", const=5, default=None, metavar="LEVELS",
                   help="add a comfort/road-holding/travel Pareto sweep (LEVELS^k grid, 5)")
    p.add_argument("--no-plots", action="store_true")
    p.set_defaults(func=run)


class _Progress:
    """tqdm bars on a terminal; plain, rate-limited progress lines in a log (no bar debris)."""

    def __init__(self, stream=None):
        import sys

        self.stream = sys.stderr if stream is None else stream
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.bars = {}
        self.shown = {}

    def __call__(self, stage, done, total):
        if not self.tty:
            return self._line(stage, done, total)
        from tqdm import tqdm

        bar = self.bars.get(stage)
        if bar is None or bar.total != total:
            if bar is not None:
                bar.close()
            bar = self.bars[stage] = tqdm(total=total, desc=stage, leave=False,
                                          file=self.stream)
        bar.update(done - bar.n)
        if done >= total:
            bar.close()
            del self.bars[stage]

    def _line(self, stage, done, total):
        """One line per 10 % of a stage (and at its end)."""
        step = int(10 * done / total) if total else 10
        if self.shown.get(stage) == step and done < total:
            return
        if done >= total and self.shown.get(stage) == "done":
            return
        self.shown[stage] = "done" if done >= total else step
        print(f"[doe] {stage}: {done}/{total} ({100 * done / max(total, 1):.0f} %)",
              file=self.stream, flush=True)


def _speeds_kmh(text):
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"--speeds-kmh expects comma-separated numbers; got {text!r}") from None


def config_from_args(args):
    """The study configuration and notes for the report, from the parsed options."""
    import dataclasses

    from halfcar.doe.settings import config_from_settings

    base, given = (load_vehicle(args.vehicle) if args.vehicle else (VehicleParams(), []))
    settings = {
        "factors": [f.strip() for f in args.factors.split(",") if f.strip()],
        "range_pct": args.pct, "design": args.design, "levels": args.levels,
        "centre_points": args.centre_points, "ccd_kind": args.ccd_kind,
        "speeds_kmh": (_speeds_kmh(args.speeds_kmh) if args.speeds_kmh
                       else [3.6 * DEFAULT_SPEED]),
        "road": args.road, "model": args.model,
        "goals": args.goal or [f"{r}:minimize" for r in PAPER_RESPONSES],
        "aggregate": args.aggregate, "rate": args.rate, "direct": not args.no_direct,
    }
    cfg = config_from_settings(settings, base=base)
    cfg = dataclasses.replace(cfg, noise=args.noise, seed=args.seed)
    notes = [f"base vehicle from {args.vehicle} (given: {', '.join(given)}; others Table 3)"
             ] if args.vehicle else []
    return cfg, notes


def robust_section(cfg, nominal, out: Path, progress, plot=True) -> tuple[list, dict]:
    """Robust optima (mean and worst D over 3-30 km/h) vs the nominal optimum, across speeds."""
    from halfcar.doe import plots
    from halfcar.doe.paper import PAPER_TABLE4
    from halfcar.doe.report import md_table
    from halfcar.doe.study import DoeConfig, compare_across, run_study

    scen = [Manoeuvre(cfg.scenarios[0].road, v / 3.6) for v in ROBUST_SPEEDS_KMH]
    rob = {agg: run_study(DoeConfig(**{**cfg.__dict__, "scenarios": scen, "aggregate": agg,
                                       "direct": False}), progress) for agg in AGGREGATES}
    space = nominal.space
    cands = {"nominal optimum": nominal.surrogate.coded}
    for agg, r in rob.items():
        cands[f"robust ({agg} D)"] = r.surrogate.coded
    if list(space.names) == list(PAPER_FACTORS):
        cands["paper Table 4"] = space.to_coded(
            [PAPER_TABLE4["Optimized"][n] for n in PAPER_FACTORS])[0]
    fine = [Manoeuvre(cfg.scenarios[0].road, v / 3.6) for v in np.arange(3.0, 30.1, 1.5)]
    goals = [g.response for g in cfg.goals]
    df = compare_across(space, cands, fine, goals, cfg.rate)
    L = ["## Beyond the paper: robust optimum over 3-30 km/h", "",
         "Surfaces fitted per speed (" + ", ".join(f"{v:g}" for v in ROBUST_SPEEDS_KMH)
         + " km/h); the optimiser maximises the mean or the worst per-speed composite "
         "desirability. Candidates compared on the simulator at 3-30 km/h:", ""]
    rows = []
    for lab, c in cands.items():
        nat = space.to_natural(c)[0]
        row = {"candidate": lab, **{n: v for n, v in zip(space.names, nat, strict=False)}}
        for g in goals:
            ch = df[(df.candidate == lab) & (df.response == g)]["change_pct"]
            row[f"{g} mean %"] = ch.mean()
            row[f"{g} worst %"] = ch.max()
        rows.append(row)
    import pandas as pd

    summary = pd.DataFrame(rows).set_index("candidate")
    L += [md_table(summary, 5), "",
          "(% change vs the original vehicle at the same speed; worst = the largest, i.e. "
          "least favourable, change over the speeds)", ""]
    if plot:
        for g in goals:
            name = f"robust_{g}.png"
            plots.across_speeds(out / name, df, g)
            L += [f"![{g} across speeds]({name})", ""]
    for agg, r in rob.items():
        L += [f"> robust ({agg}) warning: {w}" for w in r.warnings if "bound" in w]
    L.append("")
    return L, {"summary": summary.reset_index().to_dict(orient="records"),
               "across_speeds": df.to_dict(orient="records"),
               "robust": {a: r.to_dict() for a, r in rob.items()}}


def pareto_section(space, scenario: Manoeuvre, levels: int, rate: float, out: Path,
                   progress, plot=True) -> tuple[list, dict]:
    from halfcar.doe import plots
    from halfcar.doe.pareto import PARETO_OBJECTIVES, pareto_sweep
    from halfcar.doe.report import md_table

    res = pareto_sweep(space, scenario, PARETO_OBJECTIVES, levels, rate,
                       progress=None if progress is None else
                       (lambda d, t: progress("pareto sweep", d, t)))
    front = res.front_table()
    better = int(res.dominating_original().sum())
    L = ["## Beyond the paper: comfort vs road holding vs travel", "",
         f"{len(res.coded)} runs ({levels}^{space.k} grid) on the simulator in "
         f"{scenario.name}; objectives (all minimised): {', '.join(res.names)}. "
         f"{int(res.front.sum())} runs are non-dominated; {better} of them beat the original "
         f"vehicle in all three. Original: "
         + ", ".join(f"{n} = {v:.4g}" for n, v in zip(res.names, res.original, strict=False)), ""]
    show = front.iloc[np.linspace(0, len(front) - 1, min(12, len(front))).astype(int)]
    L += ["A spread of front points (sorted by comfort):", "", md_table(show, 5, index=False), ""]
    if plot:
        plots.pareto(out / "pareto.png", res)
        L += ["![pareto](pareto.png)", ""]
    return L, {"front": front.to_dict(orient="records"), "original": res.original.tolist(),
               "objectives": res.names, "n_runs": len(res.coded)}


def run(args):
    from halfcar.common.outputs import claim_for_run
    from halfcar.doe.report import write_json, write_study_report
    from halfcar.doe.study import run_study

    progress = _Progress()
    plot = not args.no_plots
    if args.paper_example:
        c = claim_for_run([args.out], [args.vehicle], args.force)
        with c.stage(args.out, folder=True) as out:
            code = run_paper(args, out, progress, plot)
        print(f"wrote {args.out / 'report.md'} and {args.out / 'report.json'}")
        return code
    cfg, notes = config_from_args(args)  # every option checked before the folder is made
    if args.pareto:
        from halfcar.doe.design import check_runs

        check_runs(float(args.pareto) ** len(cfg.factors) + 1,
                   f"--pareto {args.pareto} on {len(cfg.factors)} factors")
    c = claim_for_run([args.out], [args.vehicle], args.force)
    with c.stage(args.out, folder=True) as out:
        res = run_study(cfg, progress)
        extra, data = [], {}
        if args.robust:
            L, data["robust"] = robust_section(cfg, res, out, progress, plot)
            extra += L
        if args.pareto:
            L, data["pareto"] = pareto_section(res.space, cfg.scenarios[0], args.pareto,
                                               cfg.rate, out, progress, plot)
            extra += L
        md, js = write_study_report(res, out, extra=extra, plot=plot, notes=notes)
        if data:
            full = res.to_dict()
            full.update(data)
            write_json(js, full)
    print(res.summary())
    print(f"wrote {args.out / Path(md).name} and {args.out / Path(js).name}")
    return 0


def run_paper(args, out: Path, progress, plot: bool) -> int:
    from halfcar.doe.paper import run_paper_example
    from halfcar.doe.report import md_table, study_markdown, write_json

    ex = run_paper_example(progress, direct=not args.no_direct)
    s = ex.search
    comp = ex.comparison()
    conf = ex.study.confirmation[0]
    L = ["# The paper's Table 4, reproduced", "",
         "## Speed", "",
         f"The paper does not state its speed. {s.describe()}. Scan of the Table 3 SUV's "
         "peak vertical acceleration (the peak is not monotonic in speed: between about "
         "4.4 and 4.55 km/h it plateaus while a later peak of the response takes over):", "",
         md_table(_scan_table(s), 6, index=False), "",
         f"At {3.6 * s.speed:.4f} km/h the original vehicle peaks at "
         f"{conf.loc['Original', 'peak_acceleration (m/s^2)']:.4f} m/s^2 (paper 4.2628) "
         f"and {conf.loc['Original', 'peak_pitch (deg)']:.4f} deg pitch (paper 1.108).", "",
         "## Ours beside the paper", "", md_table(comp, 6), "",
         "Rows \"Ours (3^4 quadratic)\" are the paper's procedure as we read it: 3-level full "
         "factorial on kfs, krs, bf, br at +-20 % (81 runs), full quadratic model, Minitab-style "
         "optimiser minimising both peaks with default bounds (target = smallest, upper = "
         "largest observed value, weight 1, importance 1). Rows \"Ours (2^4+4cp "
         "interaction)\" use 2 levels plus 4 centre points and a two-way-interaction model, "
         "since the paper does not say which levels it used.", ""]
    L += study_markdown(ex.study, out, prefix="paper_", plot=plot)
    L += ["## Variant: 2^4 + 4 centre points, interaction model", ""]
    L += study_markdown(ex.variant, out, prefix="variant_", plot=False, heading="###")
    data = {"speed_search": {"speed_m_s": s.speed, "speed_kmh": 3.6 * s.speed,
                             "bracket_kmh": [3.6 * s.bracket[0], 3.6 * s.bracket[1]],
                             "crossings_kmh": [[3.6 * a, 3.6 * b] for a, b in s.crossings],
                             "scan_kmh": (3.6 * s.scan_speeds).tolist(),
                             "scan_peak_acceleration": s.scan_peaks.tolist()},
            "comparison": {i: r.to_dict() for i, r in comp.iterrows()},
            "paper_procedure": ex.study.to_dict(), "variant": ex.variant.to_dict(),
            "paper_vehicle_simulated": ex.paper_vehicle}
    cfg = ex.study.config
    if args.robust:
        R, data["robust"] = robust_section(cfg, ex.study, out, progress, plot)
        L += R
    if args.pareto:
        P, data["pareto"] = pareto_section(ex.study.space, cfg.scenarios[0], args.pareto,
                                           cfg.rate, out, progress, plot)
        L += P
    (out / "report.md").write_text("\n".join(L) + "\n")
    write_json(out / "report.json", data)
    print(s.describe())
    print(comp.to_string(float_format=lambda v: f"{v:.6g}"))
    print(ex.study.summary())
    return 0


def _scan_table(s):
    import pandas as pd

    idx = np.linspace(0, len(s.scan_speeds) - 1, 11).astype(int)
    return pd.DataFrame({"speed (km/h)": 3.6 * s.scan_speeds[idx],
                         "peak acceleration (m/s^2)": s.scan_peaks[idx]})
