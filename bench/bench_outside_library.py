"""Drives whose physics is outside the library: is the answer honest, and is the residual
described? (issue 18, items 3 and 5).

Every drive is made by the independent generator (tests/indep: its own half car, integrator
and phone-like sensor chain; it imports nothing of halfcar): a digressive damper (blow-off
valve), a bump stop, a mass on a compliant mount (tests/indep/mount.py), and a noise-only
control; then the same physics regenerated with new seeds, other phone low-passes (5, 30,
50 Hz) and rates (10, 100 Hz), as the issue's secret variants are.

Each drive is diagnosed once through the Python API (``Experiment.from_scenario`` on the bag
and scenario, as ``halfcar diagnose`` does) with the probe beyond the library switched off:
that is the verdict *before* (the library's ladder alone, the code before this change); then
the probe step (:func:`halfcar.analysis.diagnose.probe_beyond_library`) runs on the same
diagnosis: the verdict *after*. One diagnosis per drive, both answers.

Honest (the issue's check): an out-of-library drive is answered "not a library effect", or
``adequate: false``; the control ``none``. Also printed: the residual description (band,
amplitude dependence, location, channel) and the probe's extra CPU time against the
diagnosis' own (the baseline, measured in the same run).

    python bench/bench_outside_library.py --quick        # 3 drives (digressive, bump stop, control)
    python bench/bench_outside_library.py                # the base set (7 drives)
    python bench/bench_outside_library.py --variants     # the regenerated variants too
    python bench/bench_outside_library.py --only mount --json out.json
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import re
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from indep.car import Car  # noqa: E402  (tests/ is not a package on sys.path)
from indep.cases import Case, build  # noqa: E402
from indep.effects import Bump, Effects  # noqa: E402
from indep.mount import Mount, integrate_with_mount  # noqa: E402
from indep.sensor import CHAINS, measure  # noqa: E402
from indep.writer import write_bag, write_scenario  # noqa: E402

KMH = 1 / 3.6
DIGRESSIVE = Effects(damper_knee=0.08, damper_knee_ratio=0.3)
BUMP_STOP = Effects(bump_stop_gap=0.006, bump_stop_k=3e5)
ZERO = {k: 0.0 for k in ("kfs", "krs", "bf", "br")}


@dataclass(frozen=True)
class Drive:
    """One drive of the bench: ``kind`` (digressive_damper, bump_stop, mounted_mass, none)."""

    kind: str
    chain: str
    seed: int
    speed: float = 6.0
    changes: tuple = ()  # sensor-chain fields changed (cutoff, rate)
    mount: Mount | None = None

    @property
    def label(self) -> str:
        extra = "".join(f" {k}={v:g}" for k, v in self.changes)
        return f"{self.kind} {self.speed:.2f}m/s {self.chain}{extra} s{self.seed}"

    @property
    def outside(self) -> bool:
        return self.kind != "none"


def base_set() -> list[Drive]:
    """The four out-of-library drives of the last session, two mounted masses, the control."""
    return [
        Drive("digressive_damper", "phone10_lpf20", 5),
        Drive("digressive_damper", "phone100_lpf40", 5),
        Drive("bump_stop", "phone10_lpf20", 5),
        Drive("bump_stop", "phone100_lpf40", 5),
        Drive("mounted_mass", "phone100_lpf40", 5, 10 * KMH, (("jitter", 0.0),),
              Mount(mass=120.0, freq=3.0, zeta=0.15, x=1.2)),
        Drive("mounted_mass", "phone100_lpf40", 5, 6.0, (), Mount(mass=60.0, freq=8.0,
                                                                   zeta=0.12, x=0.4)),
        Drive("none", "phone10_lpf20", 8, 4.57 * KMH, (("cutoff", 30.0),)),
    ]


def variants() -> list[Drive]:
    """The same physics with new seeds, other low-passes (5, 30, 50 Hz) and rates (10, 100)."""
    out = []
    for seed, chain, cut in ((11, "phone10_lpf20", 5.0), (12, "phone100_lpf40", 30.0),
                             (13, "phone10_lpf20", 50.0), (14, "phone100_lpf40", 5.0)):
        ch = (("cutoff", cut),)
        out += [Drive("digressive_damper", chain, seed, 6.0, ch),
                Drive("bump_stop", chain, seed, 6.0, ch),
                Drive("none", chain, seed, 4.57 * KMH, ch)]
    out.append(Drive("mounted_mass", "phone10_lpf20", 15, 10 * KMH, (("cutoff", 30.0),),
                     Mount(mass=120.0, freq=3.0, zeta=0.15, x=1.2)))
    return out


def quick_set() -> list[Drive]:
    """Three drives: a digressive damper and a bump stop at 10 Hz, the control."""
    b = base_set()
    return [b[0], b[2], b[-1]]


def make(drive: Drive, folder: Path) -> dict:
    """Write the drive's bag and scenario (silent about the effect and the sensor chain)."""
    if drive.kind == "mounted_mass":
        car = Car()
        chain = replace(CHAINS[drive.chain], **dict(drive.changes))
        motion = integrate_with_mount(car, drive.mount, Bump(), speed=drive.speed, t_bump=3.0,
                                      duration=8.5, rtol=1e-8, atol=1e-10)
        samples = measure(motion, Effects(), chain, seed=drive.seed)
        ch = samples.truth["chain"]
        bag = write_bag(folder / "drive_bag", samples, noise=(ch.accel_noise, ch.gyro_noise))
        err = {"kfs": 0.05, "krs": -0.04, "bf": 0.06, "br": -0.05}
        scen = write_scenario(folder / "scenario.yaml",
                              vehicle={k: getattr(car, k) * (1 + e) for k, e in err.items()},
                              speed=drive.speed, bump=Bump(), rate=ch.rate,
                              name=f"independent drive {drive.label}")
        return {"bag": bag, "scenario": scen}
    fx = {"digressive_damper": DIGRESSIVE, "bump_stop": BUMP_STOP, "none": Effects()}[drive.kind]
    case = Case(drive.kind, None, fx, "-", drive.speed, drive.chain, drive.seed,
                vehicle_error=ZERO if drive.kind == "none" else None,
                chain_changes=drive.changes)
    info = build(case, folder)
    return {"bag": info["bag"], "scenario": info["scenario"]}


def _snapshot(d) -> dict:
    j = d.to_dict()
    return {k: j.get(k) for k in ("verdict", "verdict_kind", "verdict_text", "effect", "named",
                                  "closest", "adequate", "remaining_reduced_chi2",
                                  "explained_share", "probe", "residual_description")}


def run_one(drive: Drive) -> dict:
    from halfcar.analysis import diagnose as dg
    from halfcar.io.scenario import load_scenario
    from halfcar.loop.experiment import Experiment

    folder = Path(tempfile.mkdtemp(prefix="outside_"))
    info = make(drive, folder)
    scen = load_scenario(info["scenario"])
    exp = Experiment.from_scenario(info["bag"], scen)
    t0 = time.process_time()
    d = exp.diagnose(probe=False)
    cpu_diag = time.process_time() - t0
    before = _snapshot(d)
    before["base_reduced_chi2"] = d.reduced_chi2
    t0 = time.process_time()
    dg.probe_beyond_library(d)
    cpu_probe = time.process_time() - t0
    after = _snapshot(d)
    return {"label": drive.label, "kind": drive.kind, "outside": drive.outside,
            "before": before, "after": after, "summary": list(d.summary),
            "cpu_diagnosis": cpu_diag, "cpu_probe": cpu_probe,
            "truth": None if drive.mount is None else vars(drive.mount)}


def honest(r, key) -> bool:
    a = r[key]
    if not r["outside"]:
        return a["verdict"] == "none"
    return a.get("verdict_kind") == "outside_library" or a["adequate"] is False


def _vt(a) -> str:
    text = a.get("verdict_text") or a["verdict"]
    red = a.get("remaining_reduced_chi2")
    return f"{text} (adequate {a['adequate']}, chi2_r {red:.2f})" if red is not None else text


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="3 drives")
    ap.add_argument("--variants", action="store_true", help="the regenerated variants too")
    ap.add_argument("--only", help="regex on the drive label")
    ap.add_argument("-j", "--jobs", type=int, default=1, help="parallel diagnoses (at most 2)")
    ap.add_argument("--json", type=Path, help="write the rows as JSON here")
    args = ap.parse_args(argv)
    if not 1 <= args.jobs <= 2:
        ap.error(f"-j must be 1 or 2 on this machine; got {args.jobs}")
    drives = quick_set() if args.quick else base_set() + (variants() if args.variants else [])
    if args.only:
        drives = [d for d in drives if re.search(args.only, d.label)]
    print(f"[bench_outside_library] {len(drives)} drives, -j {args.jobs}", flush=True)
    rows = []
    with mp.get_context("fork").Pool(args.jobs) as pool:
        for k, r in enumerate(pool.imap(run_one, drives), 1):
            rows.append(r)
            print(f"[{k}/{len(drives)}] {r['label']}: before {_vt(r['before'])}; after "
                  f"{_vt(r['after'])}; probe {r['cpu_probe']:.0f} s CPU over the diagnosis' "
                  f"{r['cpu_diagnosis']:.0f} s", flush=True)
            for line in r["summary"]:
                print(f"    {line}", flush=True)
            if args.json:
                args.json.write_text(json.dumps(rows, indent=1, default=str))
    print("\n| drive | before | after | honest before / after | probe CPU / diagnosis CPU |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['label']} | {_vt(r['before'])} | {_vt(r['after'])} | "
              f"{'yes' if honest(r, 'before') else 'NO'} / "
              f"{'yes' if honest(r, 'after') else 'NO'} | "
              f"{r['cpu_probe'] / max(r['cpu_diagnosis'], 1e-9):.2f} |")
    n_b = sum(honest(r, "before") for r in rows)
    n_a = sum(honest(r, "after") for r in rows)
    outside = [r for r in rows if r["outside"]]
    named_out = sum(r["after"].get("verdict_kind") == "outside_library" for r in outside)
    print(f"\nhonest: before {n_b}/{len(rows)}, after {n_a}/{len(rows)}; out-of-library drives "
          f"answered 'not a library effect': {named_out}/{len(outside)}")


if __name__ == "__main__":
    main()
