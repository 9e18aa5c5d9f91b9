"""Hit rate of ``halfcar diagnose`` on drives it did not make (the independent set, tests/indep).

Every drive is made by the independent generator (its own half car, integrator, effects and a
phone-like sensor chain: internal low-pass, jitter, drops, biases, scale, fusion lag), written
as a rosbag2 plus a scenario YAML that is silent about the effect and the sensor chain, and
diagnosed through the command line exactly as a user would:
``halfcar diagnose BAG --scenario S.yaml --json out.json``.

Sets: ``--quick`` (~12 drives, ~10 min with -j 2 on a busy 2-core machine), ``--fourteen``
(the 14 drives of issue 9's "Why", new seeds), default the full set (every effect x
magnitudes x speeds 1-10 m/s x seeds x sensor chains at 10 Hz and 100 Hz, plus controls; hours).
Per row: the verdict, hit, dBIC, and whether the effect is identifiable from such data at all
(:func:`indep.cases.identifiability`, from the generator alone) and why.
Baseline named in the same run: always answering ``none`` (the hit rate of guessing).

``--write`` replaces this set's section of docs/hidden_effects.md (other sections are kept).
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import re
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from indep.adapter import diagnose  # noqa: E402  (tests/ is not a package on sys.path)
from indep.cases import SETS, Case, build, full_set, identifiability  # noqa: E402
from indep.sensor import CHAINS  # noqa: E402

DOC = ROOT / "docs" / "hidden_effects.md"


def run_case(args) -> dict:
    case, with_ident, keep = args
    t0 = time.perf_counter()
    folder = Path(keep) / _slug(case) if keep else Path(tempfile.mkdtemp(prefix="indep_"))
    info = build(case, folder)
    ident = identifiability(case) if with_ident else {"identifiable": None, "why": "-",
                                                      "lpf_chi2": float("nan")}
    d = diagnose(info["bag"], info["scenario"], folder / "diagnose.json")
    d.pop("json", None)
    return {"case": case, "cutoff": info["cutoff"], "airborne": info["airborne"],
            "ident": ident, "diag": d, "seconds": time.perf_counter() - t0}


def _slug(case: Case) -> str:
    return re.sub(r"[^A-Za-z0-9_.=-]+", "_", case.label)


def _fmt(x, spec=".0f"):
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, spec)


def row(r) -> list[str]:
    c, d, i = r["case"], r["diag"], r["ident"]
    verdict = d["verdict"] if d["verdict"] is not None else f"ERROR: {d['error']}"
    hit = "yes" if d["verdict"] == c.expected else "NO"
    dbic = d["verdict_dbic"] if d["verdict"] not in (None, "none") else d["top_dbic"]
    top = "" if d["verdict"] not in ("none", None) or d["top"] is None else f" (top {d['top']})"
    ident = {True: "yes", False: "no", None: "-"}[i["identifiable"]]
    cut = "none" if r["cutoff"] is None else f"{r['cutoff']:.0f} Hz"
    return [c.name, c.magnitude, f"{c.speed:.2f}", f"{c.rate:.0f}", f"{c.chain} ({cut})",
            str(c.seed), c.expected, verdict + top, hit, _fmt(dbic), ident, i["why"],
            _fmt(i.get("lpf_chi2")), _red(d), f"{d['seconds']:.0f}"]


def _red(d) -> str:
    """Reduced chi-square of the base model -> with the named effect (the verdict's model)."""
    b, a = d.get("base_reduced_chi2"), d.get("reduced_chi2")
    if a is None:
        return "-"
    if d.get("verdict") in (None, "none"):
        return f"{a:.2f}"
    return f"{b:.2f} -> {a:.2f}"


HEADER = ["case", "magnitude", "speed m/s", "rate Hz", "sensor chain (low-pass)", "seed",
          "hidden", "verdict", "hit", "dBIC", "identifiable", "why", "low-pass chi2",
          "reduced chi2 (base -> with verdict)", "s"]


def summary(results) -> list[str]:
    eff = [r for r in results if r["case"].effect is not None]
    ctl = [r for r in results if r["case"].effect is None]
    ok = [r for r in eff if r["ident"]["identifiable"]]

    def rate(rs):
        n = sum(r["diag"]["verdict"] == r["case"].expected for r in rs)
        return f"{n}/{len(rs)} = {100 * n / len(rs):.0f} %" if rs else "-"

    guess = sum(r["case"].expected == "none" for r in results) / max(1, len(results))
    lines = [f"- **top-1 where identifiable: {rate(ok)}** (target >= 95 %)",
             f"- **controls `none`: {rate(ctl)}** (target >= 95 %)",
             f"- every effect drive: {rate(eff)}; every drive: {rate(results)}; baseline "
             f"(always answering `none`, same drives): {100 * guess:.0f} %",
             f"- failed runs (no verdict): {sum(r['diag']['verdict'] is None for r in results)}"]
    for label, pred in (("10 Hz", lambda r: r["case"].rate == 10),
                        ("100 Hz", lambda r: r["case"].rate == 100),
                        ("with a low-pass", lambda r: r["cutoff"] is not None),
                        ("without a low-pass", lambda r: r["cutoff"] is None)):
        sub = [r for r in results if pred(r)]
        if sub:
            seen = [r for r in sub if r["case"].effect and r["ident"]["identifiable"]]
            lines.append(f"- {label}: identifiable effects {rate(seen)}, "
                         f"controls {rate([r for r in sub if r['case'].effect is None])}")
    alarms = [r for r in results if r["case"].effect is None and r["diag"]["verdict"] != "none"]
    for r in alarms:
        lines.append(f"- false alarm: {r['case'].label} -> {r['diag']['verdict']} "
                     f"(dBIC {_fmt(r['diag']['verdict_dbic'])})")
    red = [r["diag"].get("reduced_chi2") for r in results
           if r["diag"]["verdict"] == r["case"].expected and r["diag"].get("reduced_chi2")]
    if red:
        lines.append(f"- reduced chi-square <= 1.2 after the named effect (right verdicts, "
                     f"`none` included): {sum(x <= 1.2 for x in red)}/{len(red)} "
                     f"(range {min(red):.2f}-{max(red):.2f})")
    secs = [r["diag"]["seconds"] for r in results]
    lines.append(f"- time per diagnosis: {min(secs):.0f}-{max(secs):.0f} s "
                 f"(median {sorted(secs)[len(secs) // 2]:.0f} s)")
    return lines


def markdown(name, results, argv, wall, commit) -> str:
    lines = [f"<!-- indep:{name}:start -->", f"### Set `{name}` ({len(results)} drives)", "",
             f"Measured by `{argv}`, halfcar {commit}, in {wall / 60:.0f} min wall time.", ""]
    lines += summary(results) + ["", "| " + " | ".join(HEADER) + " |",
                                 "|" + "---|" * len(HEADER)]
    lines += ["| " + " | ".join(row(r)).replace("\n", " ") + " |" for r in results]
    lines += ["", f"<!-- indep:{name}:end -->"]
    return "\n".join(lines)


def write_doc(name: str, section: str):
    text = DOC.read_text() if DOC.exists() else ""
    pat = re.compile(rf"<!-- indep:{name}:start -->.*?<!-- indep:{name}:end -->", re.S)
    if pat.search(text):
        text = pat.sub(lambda _: section, text)
    else:
        anchor = "<!-- indep:sections -->"
        if anchor not in text:
            raise SystemExit(f"{DOC} has no '{anchor}' line to insert the set after")
        text = text.replace(anchor, anchor + "\n\n" + section, 1)
    DOC.write_text(text)


def _commit() -> str:
    """The last commit that changed the code under test (src/), and whether src/ is dirty."""
    import subprocess

    def git(*a):
        return subprocess.run(["git", "-C", str(ROOT), *a], capture_output=True, text=True,
                              check=True).stdout.strip()

    try:
        dirty = " + uncommitted changes" if git("status", "--porcelain", "--", "src") else ""
        return f"src at {git('log', '-1', '--format=%h', '--', 'src')}{dirty}"
    except (OSError, subprocess.CalledProcessError):
        return "an unknown commit"


def _chain_changes(ap, text: str) -> tuple:
    from dataclasses import fields

    from indep.sensor import SensorChain

    known = {f.name for f in fields(SensorChain)} - {"name", "rate", "random_phase"}
    out = []
    for item in text.split(","):
        key, sep, val = item.partition("=")
        key = key.strip()
        if not sep or key not in known:
            ap.error(f"--chain-set: {item!r} is not FIELD=VALUE with FIELD one of {sorted(known)}")
        try:
            out.append((key, None if val.strip() == "None" else float(val)))
        except ValueError:
            ap.error(f"--chain-set: {key} must be a number or None; got {val!r}")
    return tuple(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--quick", action="store_true", help="~12 drives (~10 min with -j 2)")
    g.add_argument("--fourteen", action="store_true", help="the 14 drives of issue 9")
    ap.add_argument("--seeds", type=int, default=2, help="full set: seeds per case")
    ap.add_argument("--seed", type=int, default=7,
                    help="--fourteen: the seed of its draws (7, the held-out set; others are "
                    "its variants)")
    ap.add_argument("--chains", default=",".join(CHAINS),
                    help=f"full set: comma-separated sensor chains ({', '.join(CHAINS)})")
    ap.add_argument("--only", help="regex on the case label: run only the matching drives")
    ap.add_argument("-j", "--jobs", type=int, default=1, help="parallel diagnoses (at most 2)")
    ap.add_argument("--no-identifiability", action="store_true",
                    help="skip the identifiability column (saves ~6 simulations per drive)")
    ap.add_argument("--chain-set", metavar="FIELD=VALUE,...",
                    help="ablation: replace these sensor-chain fields in every drive, e.g. "
                    "'cutoff=None' or 'jitter=0,drop=0' (printed, not written to the doc)")
    ap.add_argument("--keep", type=Path, help="keep the bags and scenarios in this folder")
    ap.add_argument("--json", type=Path, help="write the rows as JSON here")
    ap.add_argument("--write", action="store_true", help="update docs/hidden_effects.md")
    args = ap.parse_args(argv)
    if not 1 <= args.jobs <= 2:
        ap.error(f"-j must be 1 or 2 on this machine; got {args.jobs}")
    if args.keep is not None and args.keep.exists() and any(args.keep.iterdir()):
        ap.error(f"--keep {args.keep} exists and is not empty; give a new folder")
    name = "quick" if args.quick else "fourteen" if args.fourteen else "full"
    if name == "full":
        chains = args.chains.split(",")
        bad = [c for c in chains if c not in CHAINS]
        if bad:
            ap.error(f"unknown sensor chain(s) {bad}; known: {list(CHAINS)}")
        cases = full_set(seeds=tuple(range(args.seeds)), chains=tuple(chains))
    elif name == "fourteen":
        cases = SETS[name](seed=args.seed)
    else:
        cases = SETS[name]()
    if args.chain_set:
        changes = _chain_changes(ap, args.chain_set)
        cases = [replace(c, chain_changes=changes) for c in cases]
        if args.write:
            ap.error("--chain-set is an ablation: it does not --write the doc")
    if args.write and name == "fourteen" and args.seed != 7:
        ap.error("--seed: a variant of the held-out set is not written to the doc")
    if args.only:
        cases = [c for c in cases if re.search(args.only, c.label)]
    print(f"[bench_independent] set {name}: {len(cases)} drives, -j {args.jobs}", flush=True)
    t0 = time.perf_counter()
    commit = _commit()
    work = [(c, not args.no_identifiability, str(args.keep) if args.keep else None)
            for c in cases]
    results = []
    with mp.get_context("fork").Pool(args.jobs) as pool:
        for k, r in enumerate(pool.imap(run_case, work), 1):
            results.append(r)
            d = r["diag"]
            print(f"[{k}/{len(cases)}] {r['case'].label}: {d['verdict'] or d['error']} "
                  f"({'hit' if d['verdict'] == r['case'].expected else 'MISS'}, "
                  f"dBIC {_fmt(d['verdict_dbic'] if d['verdict'] != 'none' else d['top_dbic'])},"
                  f" identifiable {r['ident']['identifiable']}, {d['seconds']:.0f} s)",
                  flush=True)
    wall = time.perf_counter() - t0
    cmd = "python bench/bench_independent.py " + " ".join(sys.argv[1:] if argv is None else argv)
    section = markdown(name, results, cmd.strip(), wall, commit)
    print(section)
    if args.json:
        rows = [dict(zip(HEADER, row(r), strict=True)) for r in results]
        args.json.write_text(json.dumps(rows, indent=1))
    if args.write:
        write_doc(name, section)
        print(f"wrote {DOC}")


if __name__ == "__main__":
    main()
