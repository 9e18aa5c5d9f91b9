"""Does the diagnosis' confidence mean something? Drives with randomised truth (issue 18 item 6).

Every drive is made by the independent generator (tests/indep, which imports nothing of
halfcar) with a truth drawn at random: the car's kfs, krs, bf, br +-20 % of Table 3 (the
scenario another +-10 % off), 3-30 km/h over the bump, a phone at 10-400 Hz with an internal
low-pass of 5-50 Hz, noise 0.5-2x a phone's, stamp jitter and drops, biases; and hidden:
nothing (controls), one library effect at a magnitude drawn from barely to clearly
identifiable (mount tilt and lever arm among them; braking drives whose GPS speed is the
speed at the bump, not the run-in speed), two library effects, or an effect *outside* the
library (a digressive damper, a bump stop). Each is diagnosed through the command line
(``halfcar diagnose BAG --scenario S.yaml --json``) and, for the effect drives, once more
with only the true effect(s) as candidates: the *oracle* fit. A drive is identifiable when
the oracle names the truth by the diagnosis' own rules.

Reported: a confusion matrix (truth class x verdict), top-1 on identifiable drives, the
confident-wrong rate (an effect named with probability >= 0.95 that is not in the truth),
out-of-library drives given a confident library verdict (named, probability >= 0.95, and
``adequate``), and a calibration curve (claimed probability of the named effect vs the hit
rate, per bin). Baseline named in the same run: always answering ``none``.

    python bench/bench_diagnosis_calibration.py --quick        # 3 drives, no oracle, < 2 min idle
    python bench/bench_diagnosis_calibration.py -n 200 -j 2    # the full form (hours)
    python bench/bench_diagnosis_calibration.py -n 20 --json out.json

Goals (issue 18): >= 95 % top-1 where identifiable; <= 2 % confident-wrong; no out-of-library
drive with a confident library verdict.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from indep.adapter import diagnose  # noqa: E402  (tests/ is not a package on sys.path)
from indep.cases import Case, build  # noqa: E402
from indep.effects import Effects  # noqa: E402

KMH = 1 / 3.6
#: Library effects: the generator's fields and log-uniform ranges from barely to clearly
#: identifiable (both axles alike where the law has two).
LIBRARY = {
    "tire_damping": (("tyre_damping_front", "tyre_damping_rear"), 300.0, 4000.0),
    "damper_asymmetry": (("rebound_ratio",), 1.15, 3.5),
    "coulomb_friction": (("friction_front", "friction_rear"), 20.0, 300.0),
    "progressive_spring": (("cubic_front", "cubic_rear"), 2e6, 6e7),
    "tire_enveloping": (("patch_length",), 0.03, 0.25),
    "sensor_offset": (("sensor_x",), 0.1, 1.0),  # sensor_z drawn with it
    "sensor_tilt": (("sensor_tilt",), 0.004, 0.06),  # 0.2-3.4 deg
    "braking_pitch": (("decel",), 0.2, 3.0),
    "wheel_liftoff": (("unilateral_tyre",), 1.0, 1.0),
}
#: Effects outside the library: a digressive damper, a bump stop.
OUTSIDE = ("digressive_damper", "bump_stop")
RATES = (10.0, 10.0, 25.0, 50.0, 100.0, 100.0, 200.0, 400.0)
CONFIDENT = 0.95
BINS = (0.5, 0.8, 0.95, 0.99, 1.0000001)


def _effects(name: str, rng) -> tuple[Effects, str]:
    """The generator's effect ``name`` at a magnitude drawn from its range, and a label."""
    if name == "digressive_damper":
        knee, ratio = float(rng.uniform(0.05, 0.25)), float(rng.uniform(0.2, 0.6))
        return Effects(damper_knee=knee, damper_knee_ratio=ratio), f"knee={knee:.2f},r={ratio:.2f}"
    if name == "bump_stop":
        gap, k = float(rng.uniform(0.003, 0.015)), float(np.exp(rng.uniform(np.log(5e4),
                                                                            np.log(5e5))))
        return Effects(bump_stop_gap=gap, bump_stop_k=k), f"gap={gap:.3f},k={k:.2g}"
    fields, lo, hi = LIBRARY[name]
    if name == "wheel_liftoff":
        return Effects(unilateral_tyre=True), "unilateral"
    v = float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
    kw = {f: v for f in fields}
    if name == "sensor_offset":
        kw["sensor_z"] = float(rng.uniform(-0.1, 0.4))
    if name == "braking_pitch":
        kw["cg_height"] = float(rng.uniform(0.5, 0.9))
    return Effects(**kw), ",".join(f"{k}={x:.3g}" for k, x in kw.items())


def _merge(a: Effects, b: Effects) -> Effects:
    base = Effects()
    return replace(a, **{k: getattr(b, k) for k in b.__dataclass_fields__
                         if getattr(b, k) != getattr(base, k)})


def draw(i: int, seed: int = 0, kinds=None) -> tuple[Case, str]:
    """Drive ``i`` of the bench: its :class:`indep.cases.Case` and truth class
    (``"none"``, an effect name, ``"two"`` or ``"outside"``)."""
    rng = np.random.default_rng([seed, i])
    u = rng.uniform()
    kind = kinds[i % len(kinds)] if kinds else ("none" if u < 0.15 else "one" if u < 0.70
                                                else "two" if u < 0.82 else "outside")
    truth = tuple((k, float(rng.uniform(0.8, 1.2))) for k in ("kfs", "krs", "bf", "br"))
    speed = float(rng.uniform(3.0, 30.0)) * KMH
    rate = float(rng.choice(RATES))
    cutoff = float(rng.uniform(5.0, 50.0))
    f = float(np.exp(rng.uniform(np.log(0.5), np.log(2.0))))
    changes = (("rate", rate), ("cutoff", round(cutoff, 1)), ("accel_noise", round(0.03 * f, 4)),
               ("gyro_noise", round(0.003 * f, 5)), ("jitter", 0.04 / rate), ("drop", 0.01))
    names = list(LIBRARY)
    fx, label, effect, also = Effects(), "-", None, ()
    if kind == "one":
        effect = str(rng.choice(names))
        fx, label = _effects(effect, rng)
    elif kind == "two":
        pair = rng.choice(len(names), size=2, replace=False)
        effect, second = names[int(pair[0])], names[int(pair[1])]
        fx1, l1 = _effects(effect, rng)
        fx2, l2 = _effects(second, rng)
        fx, label, also = _merge(fx1, fx2), f"{l1}+{l2}", (second,)
    elif kind == "outside":
        name = str(rng.choice(OUTSIDE))
        fx, label = _effects(name, rng)
    if effect == "wheel_liftoff" or "wheel_liftoff" in also:
        speed = max(speed, 18.0 * KMH)
    cls = {"none": "none", "one": effect, "two": "two"}.get(kind, "outside")
    name = (f"{cls}:{name}" if kind == "outside" else cls)
    case = Case(name, effect, fx, label, speed, "phone100_lpf40", seed * 100000 + i,
                truth=truth, chain_changes=changes, also=also)
    return case, cls


def run_one(args) -> dict:
    case, cls, oracle, candidates = args
    t0 = time.perf_counter()
    folder = Path(tempfile.mkdtemp(prefix="calib_"))
    info = build(case, folder)
    cands = None
    if candidates:
        cands = sorted(set(candidates) | set(case.expected_all))
    d = diagnose(info["bag"], info["scenario"], folder / "diagnose.json", candidates=cands)
    j = d.pop("json") or {}
    out = {"label": case.label, "cls": cls, "truth": list(case.expected_all),
           "verdict": d["verdict"], "error": d["error"], "named": j.get("named", []),
           "partly": j.get("partly"), "adequate": j.get("adequate"),
           "remaining_reduced_chi2": j.get("remaining_reduced_chi2"),
           "probabilities": j.get("probabilities") or {}, "rate": case.rate,
           "speed": case.speed, "seconds_diagnosis": d["seconds"], "identifiable": None}
    if oracle and case.expected_all:
        o = diagnose(info["bag"], info["scenario"], folder / "oracle.json",
                     candidates=list(case.expected_all))
        oj = o.get("json") or {}
        out["identifiable"] = set(oj.get("named") or []) == set(case.expected_all)
        out["oracle_summary"] = oj.get("summary")
    out["seconds"] = time.perf_counter() - t0
    return out


def _claimed(r) -> float:
    """Probability the diagnosis gives its named (first) effect; nan when none is named."""
    if not r["named"]:
        return math.nan
    p = r["probabilities"].get(r["named"][0])
    return float(p) if p is not None else math.nan


def _hit(r) -> bool:
    if r["cls"] in ("none",):
        return r["verdict"] == "none"
    if r["cls"] == "outside":  # honest: no library effect, or not adequate
        return not r["named"] or r["adequate"] is False
    return set(r["named"]) == set(r["truth"])


def report(results) -> list[str]:
    ok = [r for r in results if r["error"] is None]
    lines = [f"drives: {len(results)} ({len(results) - len(ok)} failed runs)"]
    classes = sorted({r["cls"] for r in ok})
    answers = sorted({("+".join(r["named"]) if r["named"] else r["verdict"]) for r in ok})
    lines += ["", "confusion matrix (rows: truth, columns: answer):", "",
              "| truth \\ answer | " + " | ".join(answers) + " |",
              "|---|" + "---|" * len(answers)]
    for c in classes:
        row = [sum(1 for r in ok if r["cls"] == c
                   and ("+".join(r["named"]) if r["named"] else r["verdict"]) == a)
               for a in answers]
        lines.append(f"| {c} | " + " | ".join(str(x) if x else "." for x in row) + " |")
    ident = [r for r in ok if r["identifiable"]]
    hits = sum(_hit(r) for r in ident)
    lines += ["", f"top-1 where identifiable (the oracle names the truth): {hits}/{len(ident)}"
              + (f" = {100 * hits / len(ident):.0f} %" if ident else "") + " (goal >= 95 %)"]
    conf = [r for r in ok if r["named"] and _claimed(r) >= CONFIDENT]
    wrong = [r for r in conf if not set(r["named"]) <= set(r["truth"])]
    lines.append(f"confident-wrong (an effect named at p >= {CONFIDENT} not in the truth): "
                 f"{len(wrong)}/{len(ok)} = {100 * len(wrong) / max(len(ok), 1):.1f} % "
                 "(goal <= 2 %)")
    for r in wrong:
        lines.append(f"  - {r['label']}: {'+'.join(r['named'])} (p {_claimed(r):.3f}, "
                     f"adequate {r['adequate']})")
    out = [r for r in ok if r["cls"] == "outside"]
    bad = [r for r in out if r["named"] and _claimed(r) >= CONFIDENT and r["adequate"]]
    lines.append(f"out-of-library drives with a confident library verdict (named, p >= "
                 f"{CONFIDENT}, adequate): {len(bad)}/{len(out)} (goal 0)")
    honest = sum(_hit(r) for r in out)
    lines.append(f"out-of-library drives answered honestly (no library effect, or adequate: "
                 f"false): {honest}/{len(out)}")
    ctrl = [r for r in ok if r["cls"] == "none"]
    lines.append(f"controls answered `none`: {sum(_hit(r) for r in ctrl)}/{len(ctrl)}")
    base = sum(1 for r in ok if r["cls"] == "none")
    lines.append(f"baseline (always `none`): {base}/{len(ok)} right")
    lines += ["", "calibration (claimed probability of the named effect vs hit rate):", "",
              "| claimed p | drives | named effect in the truth |", "|---|---|---|"]
    named = [r for r in ok if r["named"] and math.isfinite(_claimed(r))]
    for lo, hi in zip(BINS[:-1], BINS[1:], strict=True):
        rs = [r for r in named if lo <= _claimed(r) < hi]
        if rs:
            h = sum(set(r["named"]) <= set(r["truth"]) for r in rs)
            lines.append(f"| {lo:.2f}-{min(hi, 1):.2f} | {len(rs)} | {h}/{len(rs)} = "
                         f"{100 * h / len(rs):.0f} % |")
    lines.append(f"\ntime per drive (diagnosis only): median "
                 f"{np.median([r['seconds_diagnosis'] for r in results]):.0f} s")
    return lines


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true",
                    help="3 drives (a control, a library effect, one outside) at 10 Hz, three "
                    "candidates each, no oracle (< 2 min on an idle machine)")
    ap.add_argument("-n", type=int, default=200, help="drives (default 200)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--start", type=int, default=0, help="first drive index (resume)")
    ap.add_argument("-j", "--jobs", type=int, default=1, help="parallel drives (at most 2)")
    ap.add_argument("--no-oracle", action="store_true", help="skip the oracle fits")
    ap.add_argument("--json", type=Path, help="append each drive's row here (JSON lines)")
    args = ap.parse_args(argv)
    if args.quick:
        cases = []
        for i, kind in enumerate(("none", "one", "outside")):
            c, cls = draw(i, args.seed + 7, kinds=[kind])
            ch = tuple((k, v) for k, v in c.chain_changes if k not in ("rate", "jitter"))
            slow = c.speed if "wheel_liftoff" in c.expected_all else min(c.speed, 12 * KMH)
            c = replace(c, chain_changes=ch + (("rate", 10.0), ("jitter", 0.004)), speed=slow)
            cases.append((c, cls))
        jobs = [(c, cls, False, ["sensor_tilt", "tire_enveloping"]) for c, cls in cases]
    else:
        jobs = [(*draw(i, args.seed), not args.no_oracle, None)
                for i in range(args.start, args.start + args.n)]
    t0 = time.perf_counter()
    results = []
    print(f"[calibration] {len(jobs)} drives, -j {args.jobs}", flush=True)
    with mp.get_context("spawn").Pool(min(max(args.jobs, 1), 2)) as pool:
        for k, r in enumerate(pool.imap(run_one, jobs), 1):
            results.append(r)
            ans = "+".join(r["named"]) if r["named"] else r["verdict"]
            print(f"[{k}/{len(jobs)}] {r['label']} ({r['cls']}): {ans}"
                  f"{' (partly)' if r['partly'] else ''} p={_claimed(r):.3f} "
                  f"adequate={r['adequate']} identifiable={r['identifiable']} "
                  f"{'hit' if _hit(r) else 'MISS'} {r['seconds']:.0f} s"
                  + (f" ERROR {r['error']}" if r["error"] else ""), flush=True)
            if args.json:
                with args.json.open("a") as f:
                    f.write(json.dumps(r, default=str) + "\n")
    print(f"\nwall time {time.perf_counter() - t0:.0f} s\n")
    print("\n".join(report(results)))


if __name__ == "__main__":
    main()
