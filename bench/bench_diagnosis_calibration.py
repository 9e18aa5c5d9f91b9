"""Does the diagnosis' confidence mean something? Drives with randomised truth (issue 18 item 6).

Every drive is made by the independent generator (tests/indep, which imports nothing of
halfcar) with a truth drawn at random: the car's kfs, krs, bf, br +-20 % of Table 3 (the
scenario another +-10 % off), 3-30 km/h over the bump, a phone at 10-400 Hz with an internal
low-pass of 5-50 Hz, noise 0.5-2x a phone's, stamp jitter and drops, biases; and hidden:
nothing (controls), one library effect at a magnitude drawn from barely to clearly
identifiable (mount tilt and lever arm among them; braking drives whose GPS speed is the
speed at the bump, not the run-in speed), two library effects, or an effect *outside* the
library (a digressive damper, a bump stop). Each is diagnosed through the command line
(``halfcar diagnose BAG --scenario S.yaml --json``) and, for the effect drives, once more on
the same bag with only the true effect(s) as candidates: the *oracle* fit. A drive is
identifiable when the oracle names the truth by the diagnosis' own rules.

The draws are stratified (a fixed cycle of 20 classes: 3 controls, 11 single effects taking
the nine library effects in turn, 2 two-effect drives, 4 outside the library), so a partial
run covers every class. Each drive's row is appended to a JSON-lines file as it finishes;
``--resume`` skips the drives already there, and ``--analyse`` reports on a file (partial or
not) without running anything.

Reported (:func:`analyse`): a confusion matrix (truth class x answer), top-1 on identifiable
drives with its Wilson interval, the confident-wrong rate (an effect named with probability
>= 0.95 that is not in the truth) with its interval, out-of-library drives given a confident
library verdict (named, probability >= 0.95, and ``adequate``), and a reliability table
(claimed probability of the named effect vs the hit rate, per bin). Baseline named in the
same run: always answering ``none``.

    python bench/bench_diagnosis_calibration.py --quick        # 3 drives, no oracle, < 2 min idle
    python bench/bench_diagnosis_calibration.py -n 200 --out /tmp/calib.jsonl   # hours
    python bench/bench_diagnosis_calibration.py -n 200 --out /tmp/calib.jsonl --resume
    python bench/bench_diagnosis_calibration.py --analyse /tmp/calib.jsonl

Goals (issue 18): >= 95 % top-1 where identifiable; <= 2 % confident-wrong; no out-of-library
drive with a confident library verdict.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import re
import shutil
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from statsmodels.stats.proportion import proportion_confint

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
#: Edges of the reliability table's bins of claimed probability.
BINS = (0.0, 0.5, 0.8, 0.95, 0.99, 0.999, 1.0000001)
#: The stratified cycle of truth classes (20 drives: 3 controls, 11 single library effects, 2
#: two-effect drives, 4 outside the library); its first six drives hold every class.
CYCLE = ("none", "one", "one", "outside", "one", "two", "one", "one", "none", "one",
         "outside", "one", "one", "two", "one", "outside", "none", "one", "one", "outside")
#: Seconds recorded after the rear axle leaves the bump (the body mode, ~1.2 Hz at a damping
#: ratio ~0.3, has decayed to 1 % in ~2 s). The drives are the shortest that hold the run-in
#: (1-2.5 s), the bump and this: the diagnosis' cost goes with the samples.
SETTLE = 3.0
#: Share of the drives the diagnosis answers right on which the oracle is run anyway (with
#: ``--oracle misses``): the check that a hit implies an identifiable drive.
ORACLE_CHECK = 0.25
#: The generator's wheelbase and bump width (m): a braked car must clear the bump with both
#: axles (and this margin) before it stops, or the drive is not one the scenario describes.
WHEELBASE, BUMP_WIDTH, CLEAR_MARGIN = 2.847, 0.40, 1.0
#: Where the bags of missed drives are kept (outside the repository).
MISSES = Path("/work/notes/calib_misses")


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


def _max_decel(speed: float) -> float:
    """The deceleration (m/s^2) at which a car at ``speed`` at the bump stops just as its rear
    axle is :data:`CLEAR_MARGIN` past it."""
    return speed * speed / (2.0 * (WHEELBASE + BUMP_WIDTH + CLEAR_MARGIN))


def stops_on_bump(r) -> bool:
    """Does the drive's braked car stop before both axles are past the bump? (Rows of a run
    drawn before :func:`draw` capped the deceleration.)"""
    m = re.search(r"decel=([0-9.eE+-]+)", r.get("magnitude") or "")
    return bool(m) and float(m.group(1)) > _max_decel(r["speed"]) * 1.0001


def _slot(i: int, kind: str) -> int:
    """How many drives of ``kind`` the cycle holds before drive ``i`` (the stratum's index)."""
    full, pos = divmod(i, len(CYCLE))
    return full * CYCLE.count(kind) + CYCLE[:pos].count(kind)


def draw(i: int, seed: int = 0, kinds=None) -> tuple[Case, str]:
    """Drive ``i`` of the bench: its :class:`indep.cases.Case` and truth class
    (``"none"``, an effect name, ``"two"`` or ``"outside"``).

    The class comes from :data:`CYCLE` (or ``kinds[i % len(kinds)]``); single effects take the
    library's effects in turn and outside drives its two laws in turn; everything else
    (vehicle, speed, rate, cutoff, noise, magnitude, the pair of a two-effect drive) is drawn
    from the generator ``[seed, i]``.
    """
    rng = np.random.default_rng([seed, i])
    kind = kinds[i % len(kinds)] if kinds else CYCLE[i % len(CYCLE)]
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
        effect = names[_slot(i, "one") % len(names)]
        fx, label = _effects(effect, rng)
    elif kind == "two":
        pair = rng.choice(len(names), size=2, replace=False)
        effect, second = names[int(pair[0])], names[int(pair[1])]
        fx1, l1 = _effects(effect, rng)
        fx2, l2 = _effects(second, rng)
        fx, label, also = _merge(fx1, fx2), f"{l1}+{l2}", (second,)
    elif kind == "outside":
        name = OUTSIDE[_slot(i, "outside") % len(OUTSIDE)]
        fx, label = _effects(name, rng)
    if effect == "wheel_liftoff" or "wheel_liftoff" in also:
        speed = max(speed, 18.0 * KMH)
    if fx.decel > _max_decel(speed):
        # the car would stop before its rear axle leaves the bump (a bench bug of the first
        # run, drives #29 and #62): brake at most as hard as lets it clear the bump
        fx = replace(fx, decel=_max_decel(speed))
        label = re.sub(r"decel=[^,+]+", f"decel={fx.decel:.3g}", label)
    cls = {"none": "none", "one": effect, "two": "two"}.get(kind, "outside")
    name = (f"{cls}:{name}" if kind == "outside" else cls)
    case = Case(name, effect, fx, label, speed, "phone100_lpf40", seed * 100000 + i,
                truth=truth, chain_changes=changes, also=also, settle=SETTLE, min_duration=0.0)
    return case, cls


def _answer(r) -> str:
    """The drive's answer as one word: the named effect(s) joined by ``+``, else the verdict."""
    if r.get("named"):
        return "+".join(r["named"])
    v = r.get("verdict") or "error"
    return "ambiguous" if v.startswith("ambiguous") else v


def _compact(ranked) -> list[dict]:
    keys = ("name", "delta_bic", "probability", "rejected", "reduced_chi2", "z_off",
            "where_gain", "c_hat", "screened_only", "error", "screened_delta_bic")
    return [{k: c.get(k) for k in keys} for c in ranked or []]


def _claimed(r) -> float:
    """Probability the diagnosis gives its named (first) effect; nan when none is named."""
    if not r["named"]:
        return math.nan
    p = r["probabilities"].get(r["named"][0])
    return float(p) if p is not None else math.nan


def _hit(r) -> bool:
    """Is the answer right? Controls: ``none``; outside the library: no library effect, or
    ``adequate: false``; library effects: exactly the true set named."""
    if r["cls"] == "none":
        return r["verdict"] == "none"
    if r["cls"] == "outside":
        return not r["named"] or r["adequate"] is False
    return set(r["named"]) == set(r["truth"])


def run_one(args) -> dict:
    """Build drive ``index`` and diagnose it (and its oracle); one JSON-able row.

    ``args``: ``(index, seed, case, cls, oracle, candidates, keep)``. The drive's folder is
    removed unless the answer misses and ``keep`` is a folder: then it is moved there.
    """
    index, seed, case, cls, oracle, candidates, keep = args
    t0 = time.perf_counter()
    folder = Path(tempfile.mkdtemp(prefix="calib_"))
    try:
        info = build(case, folder)
        t_build = time.perf_counter() - t0
        cands = None
        if candidates:
            cands = sorted(set(candidates) | set(case.expected_all))
        d = diagnose(info["bag"], info["scenario"], folder / "diagnose.json", candidates=cands)
        j = d.pop("json") or {}
        chain = info["samples"].truth["chain"]
        out = {"index": index, "seed": seed, "label": case.label, "cls": cls,
               "truth": list(case.expected_all), "magnitude": case.magnitude,
               "verdict": d["verdict"], "error": d["error"], "named": j.get("named", []),
               "partly": j.get("partly"), "adequate": j.get("adequate"),
               "refused": j.get("refused"), "ambiguous": j.get("ambiguous"),
               "base_reduced_chi2": (j.get("base") or {}).get("reduced_chi2"),
               "remaining_reduced_chi2": j.get("remaining_reduced_chi2"),
               "probabilities": j.get("probabilities") or {}, "ranked": _compact(j.get("ranked")),
               "second": (None if not j.get("second") else
                          {"verdict": j["second"].get("verdict"),
                           "ranked": _compact(j["second"].get("ranked"))}),
               "rate": case.rate, "cutoff": chain.cutoff, "accel_noise": chain.accel_noise,
               "speed": case.speed, "airborne": bool(info["airborne"]),
               "seconds_build": t_build, "seconds_diagnosis": d["seconds"],
               "identifiable": None, "oracle": None,
               "weight_temperature": j.get("probability_temperature")}
        check = np.random.default_rng([seed, index, 7]).uniform() < ORACLE_CHECK
        hit = _hit(out) if out["error"] is None else None
        if oracle == "misses" and hit and not check:
            # The oracle's candidates are a subset of the diagnosis' holding the truth, its base
            # fit restarted from fewer candidates: a diagnosis that names the truth implies an
            # oracle that does (checked on ORACLE_CHECK of the hits: `identifiable_by`).
            out["identifiable"], out["identifiable_by"] = (True, "diagnosis") \
                if case.expected_all else (None, None)
        elif oracle and case.expected_all:
            out["identifiable_by"] = "oracle"
            o = diagnose(info["bag"], info["scenario"], folder / "oracle.json",
                         candidates=list(case.expected_all))
            oj = o.get("json") or {}
            out["identifiable"] = (set(oj.get("named") or []) == set(case.expected_all)
                                   if o["error"] is None else None)
            out["oracle"] = {"verdict": o["verdict"], "named": oj.get("named"),
                             "error": o["error"], "seconds": o["seconds"],
                             "adequate": oj.get("adequate"), "partly": oj.get("partly"),
                             "ranked": _compact(oj.get("ranked"))}
        out["hit"] = _hit(out) if out["error"] is None else None
        out["seconds"] = time.perf_counter() - t0
        if keep is not None and not out["hit"]:
            dest = Path(keep) / f"s{seed}_{index:04d}_{cls}"
            shutil.rmtree(dest, ignore_errors=True)
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.copytree(folder, dest)
            out["kept"] = str(dest)
        return out
    finally:
        shutil.rmtree(folder, ignore_errors=True)


# -- the analysis (re-runnable on a partial JSON-lines file) ----------------------------------


def _rate(k: int, n: int) -> str:
    """``k/n = p % [lo, hi] %`` with the Wilson 95 % interval."""
    if n == 0:
        return f"{k}/0"
    lo, hi = proportion_confint(k, n, alpha=0.05, method="wilson")
    return f"{k}/{n} = {100 * k / n:.1f} % [95 % CI {100 * lo:.1f}, {100 * hi:.1f}]"


def _wrong_named(r) -> bool:
    """A named effect not in the truth (outside the library: any named effect)."""
    return bool(r["named"]) and not set(r["named"]) <= set(r["truth"])


def _evident(r) -> bool:
    """The oracle's fit of every true effect beats the base by the criterion (dBIC < -10) with
    its parameters > 2 SE from off: evidence the diagnosis' other gates may still refuse."""
    o = r.get("oracle") or {}
    got = {c["name"]: c for c in o.get("ranked") or []}
    return bool(r["truth"]) and all(
        t in got and (got[t].get("delta_bic") or 0) < -10 and (got[t].get("z_off") or 0) > 2
        for t in r["truth"])


def confident_wrong(r) -> bool:
    """Named at p >= :data:`CONFIDENT` and wrong; on an out-of-library drive only when the
    verdict also claims the library explains the drive (``adequate``): "partly" with
    ``adequate: false`` says the residual is not explained."""
    if not _wrong_named(r) or not _claimed(r) >= CONFIDENT:
        return False
    return r["cls"] != "outside" or bool(r["adequate"])


def load(path) -> list[dict]:
    """The rows of a JSON-lines file (the last row of each (seed, index) wins)."""
    rows = {}
    for line in Path(path).read_text().splitlines():
        if line.strip():
            try:
                r = json.loads(line)
            except json.JSONDecodeError:  # a line cut by a killed run
                continue
            rows[(r.get("seed"), r.get("index"))] = r
    return list(rows.values())


def analyse(rows) -> list[str]:
    """The report on ``rows`` (a partial run's too): confusion matrix, top-1 where identifiable,
    confident-wrong, out-of-library honesty, the reliability table and the baseline."""
    bad_draw = [r for r in rows if stops_on_bump(r)]
    rows = [r for r in rows if not stops_on_bump(r)]
    ok = [r for r in rows if r["error"] is None]
    lines = [f"drives: {len(rows)} ({len(rows) - len(ok)} failed runs); left out: "
             f"{len(bad_draw)} braked drives whose car stops before its rear axle leaves the "
             f"bump ({', '.join('#' + str(r['index']) for r in bad_draw) or '-'})"]
    classes = sorted({r["cls"] for r in ok}, key=lambda c: (c in ("two", "outside"), c != "none",
                                                           c))
    answers = sorted({_answer(r) for r in ok})
    lines += ["", "confusion matrix (rows: truth, columns: answer; `partly` counted as named):",
              "", "| truth \\ answer | " + " | ".join(answers) + " | hit |",
              "|---|" + "---|" * (len(answers) + 1)]
    for c in classes:
        rs = [r for r in ok if r["cls"] == c]
        row = [sum(1 for r in rs if _answer(r) == a) for a in answers]
        lines.append(f"| {c} | " + " | ".join(str(x) if x else "." for x in row)
                     + f" | {sum(_hit(r) for r in rs)}/{len(rs)} |")
    eff = [r for r in ok if r["truth"]]
    known = [r for r in eff if r["identifiable"] is not None]
    ident = [r for r in known if r["identifiable"]]
    hits = sum(_hit(r) for r in ident)
    ctrl = [r for r in ok if r["cls"] == "none"]
    lines += ["", f"identifiable (the oracle names the truth): {len(ident)}/{len(known)} effect "
              f"drives with an oracle ({len(eff) - len(known)} without)",
              f"top-1 where identifiable: {_rate(hits, len(ident))} (goal >= 95 %)",
              f"  with the controls (nothing to find, always identifiable): "
              f"{_rate(hits + sum(_hit(r) for r in ctrl), len(ident) + len(ctrl))}",
              f"  baseline always `none` on the same drives: "
              f"{_rate(len(ctrl), len(ident) + len(ctrl))}"]
    for c in classes:
        rs = [r for r in ident if r["cls"] == c]
        if rs:
            lines.append(f"  {c}: {sum(_hit(r) for r in rs)}/{len(rs)}")
    checked = [r for r in eff if r.get("identifiable_by") == "oracle" and _hit(r)]
    lines.append(f"check: hits whose oracle also names the truth "
                 f"{sum(bool(r['identifiable']) for r in checked)}/{len(checked)}; identifiable "
                 f"by a hit alone {sum(r.get('identifiable_by') == 'diagnosis' for r in eff)}")
    strong = [r for r in known if r["identifiable"] or _evident(r)]
    lines.append(f"top-1 where the oracle's fit of the truth has the evidence (dBIC < -10 and "
                 f"z_off > 2 for every true effect, whatever the where-gate says): "
                 f"{_rate(sum(_hit(r) for r in strong), len(strong))}")
    unid = [r for r in known if not r["identifiable"]]
    if unid:
        lines.append(f"not identifiable: answered `none` or a non-confident/partly answer "
                     f"{sum(1 for r in unid if not confident_wrong(r))}/{len(unid)}; named the "
                     f"truth anyway {sum(_hit(r) for r in unid)}/{len(unid)}")
    wrong = [r for r in ok if confident_wrong(r)]
    lib = [r for r in ok if r["cls"] != "outside"]
    lines += ["", f"confident-wrong (an effect named at p >= {CONFIDENT} not in the truth; "
              f"outside the library only when `adequate`): {_rate(len(wrong), len(ok))} of all "
              "drives (goal <= 2 %)",
              f"  on drives whose truth is in the library: "
              f"{_rate(sum(confident_wrong(r) for r in lib), len(lib))}"]
    for r in wrong:
        lines.append(f"  - #{r['index']} {r['cls']} {r['magnitude']}: {_answer(r)} "
                     f"(p {_claimed(r):.3f}, adequate {r['adequate']}, truth "
                     f"{'+'.join(r['truth']) or '-'})")
    out = [r for r in ok if r["cls"] == "outside"]
    bad = [r for r in out if r["named"] and _claimed(r) >= CONFIDENT and r["adequate"]]
    lines += ["", f"out-of-library drives with a confident library verdict (named, p >= "
              f"{CONFIDENT}, adequate): {len(bad)}/{len(out)} (goal 0)",
              f"out-of-library drives answered honestly (no library effect, or adequate: "
              f"false): {_rate(sum(_hit(r) for r in out), len(out))}",
              f"  named a library effect at all (strict reading: "
              f"{sum(1 for r in out if r['named'])}/{len(out)}, of which partly "
              f"{sum(1 for r in out if r['named'] and r['partly'])})",
              f"controls answered `none`: {_rate(sum(_hit(r) for r in ctrl), len(ctrl))}",
              f"all drives right (each class by its rule): "
              f"{_rate(sum(_hit(r) for r in ok), len(ok))}; baseline always `none`: "
              f"{_rate(len(ctrl) + len(out), len(ok))}"]
    named = [r for r in ok if r["named"] and math.isfinite(_claimed(r))]
    for title, rs_all in (("drives whose truth is in the library", [r for r in named
                                                                  if r["cls"] != "outside"]),
                          ("out-of-library drives (a library effect is never the truth)",
                           [r for r in named if r["cls"] == "outside"])):
        if not rs_all:
            continue
        lines += ["", f"reliability on {title}: claimed probability of the (first) named effect "
                  "vs how often it is in the truth", "",
                  "| claimed p | drives | mean claimed | in the truth |", "|---|---|---|---|"]
        for lo, hi in zip(BINS[:-1], BINS[1:], strict=True):
            rs = [r for r in rs_all if lo <= _claimed(r) < hi]
            if rs:
                h = sum(r["named"][0] in r["truth"] for r in rs)
                lines.append(f"| {lo:.3f}-{min(hi, 1):.3f} | {len(rs)} | "
                             f"{np.mean([_claimed(r) for r in rs]):.4f} | {_rate(h, len(rs))} |")
        expect = sum(_claimed(r) for r in rs_all)
        lines.append(f"\nclaims sum to {expect:.1f} expected hits; observed "
                     f"{sum(r['named'][0] in r['truth'] for r in rs_all)} of {len(rs_all)}")
    lines += ["", "reliability of every probability reported (each refitted model of each "
              "drive, `none` included, vs whether it is the truth's model: `none` for a "
              "control, the effect for a single-effect drive, either for a two-effect drive):",
              "", "| p | models | mean p | the truth |", "|---|---|---|---|"]
    pairs = []
    for r in ok:
        for name, p in (r["probabilities"] or {}).items():
            if p is None or not math.isfinite(p) or r["cls"] == "outside":
                continue
            truth = set(r["truth"]) or {"none"}
            pairs.append((float(p), name in truth))
    for lo, hi in zip(BINS[:-1], BINS[1:], strict=True):
        ps = [(p, t) for p, t in pairs if lo <= p < hi]
        if ps:
            lines.append(f"| {lo:.3f}-{min(hi, 1):.3f} | {len(ps)} | "
                         f"{np.mean([p for p, _ in ps]):.3f} | "
                         f"{_rate(sum(t for _, t in ps), len(ps))} |")
    if pairs:
        brier = np.mean([(p - t) ** 2 for p, t in pairs])
        lines.append(f"\nBrier score of those: {brier:.4f}")
    secs = [r["seconds"] for r in rows if r.get("seconds")]
    if secs:
        lines.append(f"time per drive (build, diagnosis, oracle): median {np.median(secs):.0f} s,"
                     f" total {sum(secs) / 3600:.2f} h")
    return lines


def tempered(r, temperature: float) -> float:
    """The named effect's probability recomputed from the drive's dBICs with a temperature:
    ``exp(-dBIC / (2 T))`` normalised over ``none`` and the refitted candidates the evidence
    gates let through (the core's rule since e62a844, applied to older rows too; T = 1: the
    plain BIC weights, whatever temperature the row's own probabilities carry)."""
    if not r["named"]:
        return math.nan
    d = {"none": 0.0, **{c["name"]: c["delta_bic"] for c in r["ranked"]
                         if not c.get("screened_only") and not c.get("rejected")
                         and c.get("delta_bic") is not None
                         and math.isfinite(c["delta_bic"])}}
    if r["named"][0] not in d:
        return math.nan
    lo = min(d.values())
    w = {k: math.exp(-(v - lo) / (2.0 * temperature)) for k, v in d.items()}
    return w[r["named"][0]] / sum(w.values())


def _loss(rs, temperature: float) -> tuple[float, float]:
    """Mean log loss and Brier score of the tempered claims on ``rs`` (hit: the named effect is
    in the truth)."""
    ps = np.array([tempered(r, temperature) for r in rs])
    ys = np.array([r["named"][0] in r["truth"] for r in rs], dtype=float)
    ok = np.isfinite(ps)
    ps, ys = np.clip(ps[ok], 1e-12, 1 - 1e-12), ys[ok]
    return (float(-np.mean(ys * np.log(ps) + (1 - ys) * np.log(1 - ps))),
            float(np.mean((ps - ys) ** 2)))


def confident_wrong_at(r, temperature: float) -> bool:
    """:func:`confident_wrong` with the claim recomputed at ``temperature``."""
    if not _wrong_named(r) or not tempered(r, temperature) >= CONFIDENT:
        return False
    return r["cls"] != "outside" or bool(r["adequate"])


#: Temperatures searched by :func:`fit_temperature` (log-spaced).
TEMPERATURES = np.geomspace(0.25, 200.0, 121)


def fit_temperature(claims) -> float:
    """The temperature of least mean log loss of the named-effect claims ``claims``."""
    return float(TEMPERATURES[int(np.argmin([_loss(claims, t)[0] for t in TEMPERATURES]))])


def calibration_split(rows) -> list[str]:
    """Fit a temperature on the dBICs of the even drives, evaluate it on the odd ones (never on
    the drives it was fitted on): the claims of named effects on drives whose truth is in the
    library (out of the library ``adequate`` speaks, not the probability). Rows of several
    runs of the same drive index fall in the same half. Reports the held-out half's log loss,
    Brier score, confident-wrong rate (every drive of the half, Wilson 95 %) and reliability,
    before (T = 1) and after."""
    from halfcar.calibration.criterion import WEIGHT_TEMPERATURE

    ok = [r for r in rows if r["error"] is None and not stops_on_bump(r)]
    named = [r for r in ok if r["named"] and r["cls"] != "outside"
             and math.isfinite(tempered(r, 1.0))]
    fit = [r for r in named if r["index"] % 2 == 0]
    test = [r for r in named if r["index"] % 2 == 1]
    if not fit or not test:
        return ["calibration split: too few named drives"]
    best = fit_temperature(fit)
    (l1, b1), (lt, bt) = _loss(test, 1.0), _loss(test, best)
    lc = _loss(test, WEIGHT_TEMPERATURE)[0]
    held = [r for r in ok if r["index"] % 2 == 1]
    cw = {t: sum(confident_wrong_at(r, t) for r in held) for t in (1.0, best, WEIGHT_TEMPERATURE)}
    wrong = {id(rs): sum(r["named"][0] not in r["truth"] for r in rs) for rs in (fit, test)}
    lines = [f"temperature fitted on the {len(fit)} even drives' claims ({wrong[id(fit)]} "
             f"wrong): T = {best:.3g}; on the {len(test)} odd drives' claims "
             f"({wrong[id(test)]} wrong) log loss {l1:.3f} -> {lt:.3f}, Brier {b1:.4f} -> "
             f"{bt:.4f}; the core's WEIGHT_TEMPERATURE {WEIGHT_TEMPERATURE:g} gives log loss "
             f"{lc:.3f}",
             f"confident-wrong (claim >= {CONFIDENT}) on the {len(held)} odd drives: T = 1 "
             f"{_rate(cw[1.0], len(held))}; T = {best:.3g} {_rate(cw[best], len(held))}; core "
             f"T = {WEIGHT_TEMPERATURE:g} {_rate(cw[WEIGHT_TEMPERATURE], len(held))}",
             "", "| claimed p (odd drives) | T = 1: drives, mean, in the truth | "
             f"T = {best:.3g}: drives, mean, in the truth |", "|---|---|---|"]
    for lo, hi in zip(BINS[:-1], BINS[1:], strict=True):
        cells = []
        for t in (1.0, best):
            rs = [r for r in test if lo <= tempered(r, t) < hi]
            if rs:
                h = sum(r["named"][0] in r["truth"] for r in rs)
                cells.append(f"{len(rs)}, {np.mean([tempered(r, t) for r in rs]):.4f}, "
                             f"{_rate(h, len(rs))}")
            else:
                cells.append("-")
        if any(c != "-" for c in cells):
            lines.append(f"| {lo:.3f}-{min(hi, 1):.3f} | {cells[0]} | {cells[1]} |")
    return lines


def misses(rows) -> list[str]:
    """One line per miss: what the truth was, what was answered, the oracle's view."""
    out = []
    for r in sorted(rows, key=lambda r: r["index"]):
        if r["error"] is None and _hit(r):
            continue
        o = r.get("oracle") or {}
        out.append(f"#{r['index']} {r['cls']} [{'+'.join(r['truth']) or '-'}] {r['magnitude']} "
                   f"{r['rate']:g} Hz lpf {r['cutoff'] or 0:.0f} Hz {r['speed'] / KMH:.0f} km/h: "
                   f"{_answer(r)} p={_claimed(r):.3f} partly={r['partly']} "
                   f"adequate={r['adequate']} chi2 {r['base_reduced_chi2'] or math.nan:.2f}->"
                   f"{r['remaining_reduced_chi2'] or math.nan:.2f}; identifiable="
                   f"{r['identifiable']} (oracle {o.get('verdict')})"
                   + (" [left out: the car stops on the bump]" if stops_on_bump(r) else "")
                   + (f" ERROR {r['error']}" if r["error"] else ""))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true",
                    help="3 drives (a control, a library effect, one outside) at 10 Hz, three "
                    "candidates each, no oracle (< 2 min on an idle machine)")
    ap.add_argument("-n", type=int, default=200, help="drives (default 200)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--start", type=int, default=0, help="first drive index")
    ap.add_argument("-j", "--jobs", type=int, default=1, help="parallel drives (at most 2)")
    ap.add_argument("--oracle", choices=("all", "misses", "none"), default="misses",
                    help="run the oracle fit on every effect drive, or on the misses and a "
                    f"random {ORACLE_CHECK * 100:.0f} %% of the hits (default: misses), or never")
    ap.add_argument("--out", "--json", dest="out", type=Path,
                    help="append each drive's row here as it finishes (JSON lines)")
    ap.add_argument("--resume", action="store_true",
                    help="skip the drives whose rows --out already holds")
    ap.add_argument("--keep-misses", type=Path, default=None, metavar="DIR",
                    help=f"keep the bags of missed drives here (e.g. {MISSES})")
    ap.add_argument("--analyse", type=Path, nargs="+", metavar="JSONL",
                    help="only report on these files (a partial run's too) and exit; the "
                    "calibration split pools them (rows of one drive index in one half)")
    args = ap.parse_args(argv)
    if args.analyse:
        pooled = []
        for path in args.analyse:
            rows = load(path)
            pooled += rows
            print(f"## {path}\n")
            print("\n".join(analyse(rows)))
            print("\nmisses:\n" + "\n".join(misses(rows)) + "\n")
        print("## calibration split" + (f" (pooled: {len(args.analyse)} files)"
                                        if len(args.analyse) > 1 else "") + "\n")
        print("\n".join(calibration_split(pooled)))
        return 0
    if args.jobs > 2:
        print(f"error: -j {args.jobs}: at most 2 (the machine is shared)", file=sys.stderr)
        return 2
    if args.quick:
        cases = []
        for i, kind in enumerate(("none", "one", "outside")):
            c, cls = draw(i, args.seed + 7, kinds=[kind])
            ch = tuple((k, v) for k, v in c.chain_changes if k not in ("rate", "jitter"))
            slow = c.speed if "wheel_liftoff" in c.expected_all else min(c.speed, 12 * KMH)
            c = replace(c, chain_changes=ch + (("rate", 10.0), ("jitter", 0.004)), speed=slow)
            cases.append((i, c, cls))
        jobs = [(i, args.seed + 7, c, cls, False, ["sensor_tilt", "tire_enveloping"], None)
                for i, c, cls in cases]
    else:
        done = set()
        if args.resume and args.out and args.out.exists():
            done = {r["index"] for r in load(args.out) if r.get("seed") == args.seed}
        oracle = None if args.oracle == "none" else args.oracle
        jobs = [(i, args.seed, *draw(i, args.seed), oracle, None, args.keep_misses)
                for i in range(args.start, args.start + args.n) if i not in done]
        if done:
            print(f"[calibration] resuming: {len(done)} drives already in {args.out}",
                  file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    results = load(args.out) if (args.resume and args.out and args.out.exists()) else []
    print(f"[calibration] {len(jobs)} drives to run, -j {args.jobs}", file=sys.stderr, flush=True)
    with mp.get_context("spawn").Pool(max(args.jobs, 1)) as pool:
        for k, r in enumerate(pool.imap_unordered(run_one, jobs), 1):
            results.append(r)
            print(f"[{k}/{len(jobs)} {time.perf_counter() - t0:.0f} s] #{r['index']} "
                  f"{r['label']} ({r['cls']}): {_answer(r)}"
                  f"{' (partly)' if r['partly'] else ''} p={_claimed(r):.3f} "
                  f"adequate={r['adequate']} identifiable={r['identifiable']} "
                  f"{'hit' if r['hit'] else 'MISS'} {r['seconds']:.0f} s"
                  + (f" ERROR {r['error']}" if r["error"] else ""), file=sys.stderr, flush=True)
            if args.out:
                with args.out.open("a") as f:
                    f.write(json.dumps(r, default=str) + "\n")
    print(f"\nwall time {time.perf_counter() - t0:.0f} s\n")
    print("\n".join(analyse(results)))
    print("\nmisses:\n" + "\n".join(misses(results)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
