"""Cost of diagnosing a 30 s phone drive against every library effect.

Baseline, measured in the same run: the same diagnosis refitting *every*
candidate fully (no Gauss-Newton screening, no pruning). Prints wall and CPU
seconds of both and their ratio (the verdicts must agree), and the CPU seconds of
each stage of the diagnosis (calibration, screening, each refit), from its
progress messages. CPU time (``time.process_time``) is the figure to compare on a
shared machine; wall time depends on the load.

``--against SRC`` adds, in the same run, the same diagnosis by another source tree (e.g. a
``git archive`` of main's ``src/halfcar`` unpacked somewhere) in a subprocess: its CPU and
wall seconds, the ratio, whether the verdict is the same and the largest relative
difference of the fitted parameters (the base model's and the top candidate's).

``--whole-process`` times the command a user runs instead, as a fresh process (imports
included): ``halfcar diagnose --sim --sim-duration 30`` on the bundled
``suv_bump_10kmh_effect`` scenario (10 Hz, hides ``damper_asymmetry``), and the import of
the modules that command loads before any work; with ``--against SRC`` the same for that
tree, the runs alternated. CPU is the children's user + sys time.

``--reference`` adds, in the same run, the same diagnosis on the numpy reference path
(compiled kernels off, simulation cache off: what the code did before them); its verdict
and dBIC must equal the fast one's.

    python bench/bench_diagnose.py                 # 10 Hz, with the baseline
    python bench/bench_diagnose.py --rate 100 --no-baseline --reference
    python bench/bench_diagnose.py --no-baseline --against /tmp/main/src/halfcar
    python bench/bench_diagnose.py --whole-process --against /tmp/main/src/halfcar
"""

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from halfcar import VehicleParams
from halfcar import effects as lib
from halfcar.analysis.diagnose import diagnose
from halfcar.calibration import alignment
from halfcar.roads.profiles import ParabolicBump
from halfcar.sim import compiled

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from hidden_cases import HiddenCase, make_drive  # noqa: E402  (the fixtures live in tests/)


def timed(fn):
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w, time.process_time() - c


def stages(marks, end):
    """CPU seconds per stage from ``(cpu time, message)`` progress marks."""
    out = {}
    for (t, msg), nxt in zip(marks, [m[0] for m in marks[1:]] + [end], strict=True):
        if msg.startswith("calibrating"):
            key = "align + calibrate the base model"
        elif "screening" in msg:
            key = "screen every candidate"
        elif msg.startswith("refitting"):
            key = "refit " + msg.split()[1]
        else:
            continue
        out[key] = out.get(key, 0.0) + (nxt - t)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rate", type=float, default=10.0, help="IMU rate (Hz), default 10")
    ap.add_argument("--no-baseline", action="store_true", help="skip the refit-all baseline")
    ap.add_argument("--reference", action="store_true",
                    help="also run on the numpy path without the simulation cache")
    ap.add_argument("--against", metavar="SRC",
                    help="also run the diagnosis by the source tree SRC (a baseline) in a "
                         "subprocess and compare")
    ap.add_argument("--whole-process", action="store_true",
                    help="time `halfcar diagnose --sim` as a fresh process (imports included)")
    ap.add_argument("--runs", type=int, default=2, help="--whole-process: runs of each tree")
    ap.add_argument("--emit-json", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.emit_json:
        return emit_json(args.rate)
    if args.whole_process:
        return whole_process(args.against, args.runs)
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}; compiled kernels "
          f"{'on' if compiled.enabled() else 'OFF'} (load/compile {compiled.warm_up():.2f} s)")
    case = HiddenCase("coulomb_friction", "coulomb_friction",
                      {"force_front": 200.0, "force_rear": 200.0}, rate=args.rate)
    drive = make_drive(case, seed=1, t_bump=10.0, duration=30.0)
    n_eff = len(lib.available_effects())
    road, veh = ParabolicBump(), VehicleParams()
    marks = []

    def progress(msg):
        marks.append((time.process_time(), msg))

    fast, w1, c1 = timed(lambda: diagnose(drive, veh, road, evidence=False, progress=progress))
    end = time.process_time()
    print(f"30 s drive at {args.rate:g} Hz ({drive.t.size} samples), {n_eff} candidate effects")
    print(f"{'method':40s} {'wall s':>8s} {'cpu s':>8s} verdict (dBIC)")
    print(f"{'screen + pruned refit (halfcar)':40s} {w1:8.2f} {c1:8.2f} {fast.verdict} "
          f"({fast.top.delta_bic:.2f})")
    if args.against:
        other = against(args.against, args.rate)
        mine = fitted(fast)
        worst = max(abs(a - b) / max(abs(a), abs(b), 1e-12)
                    for a, b in zip(mine["values"], other["values"], strict=True))
        print(f"{'baseline: ' + args.against:40s} {other['wall']:8.2f} {other['cpu']:8.2f} "
              f"{other['verdict']} ({other['dbic']:.2f})")
        print(f"vs that tree: {other['wall'] / w1:.2f}x wall, {other['cpu'] / c1:.2f}x cpu; "
              f"same verdict: {other['verdict'] == fast.verdict}; fitted parameters differ "
              f"by at most {worst:.1e} (relative)")
    if args.reference:
        budget = alignment.SIM_CACHE.max_bytes
        alignment.SIM_CACHE.clear()
        alignment.SIM_CACHE.max_bytes = 0
        with compiled.disabled():
            ref, w2, c2 = timed(lambda: diagnose(drive, veh, road, evidence=False))
        alignment.SIM_CACHE.max_bytes = budget
        print(f"{'reference: numpy path, no cache':40s} {w2:8.2f} {c2:8.2f} {ref.verdict} "
              f"({ref.top.delta_bic:.2f})")
        print(f"compiled + cache vs reference: {w2 / w1:.2f}x wall, {c2 / c1:.2f}x cpu")
    if not args.no_baseline:
        slow, w0, c0 = timed(lambda: diagnose(drive, veh, road, evidence=False, prune=False,
                                              refit=n_eff))
        print(f"{'baseline: refit every candidate':40s} {w0:8.2f} {c0:8.2f} {slow.verdict} "
              f"({slow.top.delta_bic:.2f})")
        print(f"speed-up vs baseline: {w0 / w1:.1f}x wall, {c0 / c1:.1f}x cpu")
    print("CPU seconds per stage (halfcar):")
    for k, v in stages(marks, end).items():
        print(f"  {k:38s} {v:7.2f}")
    target = 10.0 if args.rate <= 10 else 20.0
    print(f"target <= {target:g} s: {'met' if c1 <= target else 'NOT met'} ({c1:.1f} s CPU); "
          f"issue 20: <= {5 if args.rate <= 10 else 15} s wall: "
          f"{'met' if w1 <= (5 if args.rate <= 10 else 15) else 'NOT met'} ({w1:.1f} s wall)")
    print(f"load average after {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


def fitted(diag) -> dict:
    """The base model's and the top candidate's fitted values, in one list."""
    vals = [float(v) for v in diag.base.values]
    if diag.top is not None and diag.top.result is not None:
        vals += [float(v) for v in diag.top.result.values]
    return {"verdict": diag.verdict, "values": vals,
            "dbic": float(diag.top.delta_bic) if diag.top is not None else float("nan")}


def emit_json(rate: float) -> None:
    """The subprocess of ``--against``: the bench's diagnosis, as one JSON line."""
    compiled.warm_up()
    case = HiddenCase("coulomb_friction", "coulomb_friction",
                      {"force_front": 200.0, "force_rear": 200.0}, rate=rate)
    drive = make_drive(case, seed=1, t_bump=10.0, duration=30.0)
    diag, w, c = timed(lambda: diagnose(drive, VehicleParams(), ParabolicBump(),
                                        evidence=False))
    print("JSON " + json.dumps({**fitted(diag), "wall": w, "cpu": c}))


ROOT = Path(__file__).resolve().parents[1]
#: What ``halfcar diagnose`` imports before it reads the drive (its ``run``'s imports and the
#: diagnosis, comparison and report modules).
DIAGNOSE_IMPORTS = ("import halfcar.cli.diagnose, halfcar.effects.loader, halfcar.io.scenario, "
                    "halfcar.loop.lab, halfcar.reports.lab_report, halfcar.sim.force_step, "
                    "halfcar.analysis.diagnose, halfcar.analysis.compare")


def _child(argv, env) -> tuple[float, float]:
    """CPU (user + sys) and wall seconds of one child process."""
    r0, t0 = resource.getrusage(resource.RUSAGE_CHILDREN), time.perf_counter()
    p = subprocess.run(argv, capture_output=True, text=True, env=env)
    wall, r1 = time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_CHILDREN)
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(argv)}: rc {p.returncode}\n{p.stderr[-2000:]}")
    return r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime, wall


def whole_process(src: str | None, runs: int) -> None:
    """Time the whole ``halfcar diagnose`` command (and its imports) for this tree and ``src``."""
    hc = str(Path(sys.executable).with_name("halfcar"))
    scen = str(ROOT / "bags" / "suv_bump_10kmh_effect.scenario.yaml")
    trees = {"this tree": None, **({f"baseline {src}": src} if src else {})}
    res = {t: {"import": [], "diagnose": [], "json": []} for t in trees}
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}; {runs} runs each")
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(runs):
            for t, path in trees.items():
                env = dict(os.environ, MPLBACKEND="Agg", ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
                if path:
                    env["PYTHONPATH"] = path
                res[t]["import"].append(_child([sys.executable, "-c", DIAGNOSE_IMPORTS], env))
                out = Path(tmp) / f"{len(res[t]['json'])}_{t[:4]}.json"
                res[t]["diagnose"].append(_child(
                    [hc, "diagnose", "--scenario", scen, "--sim", "--sim-duration", "30",
                     "--json", str(out), "--force"], env))
                res[t]["json"].append(json.loads(out.read_text()))
    med = {t: {s: sorted(v[s])[len(v[s]) // 2] for s in ("import", "diagnose")}
           for t, v in res.items()}
    print(f"{'tree':50s} {'import cpu':>10s} {'cmd cpu':>8s} {'cmd wall':>8s}  verdict")
    for t, m in med.items():
        print(f"{t:50s} {m['import'][0]:10.2f} {m['diagnose'][0]:8.2f} {m['diagnose'][1]:8.2f}  "
              f"{res[t]['json'][0].get('verdict')}")
    if src:
        a, b = med["this tree"], med[f"baseline {src}"]
        same = all(j == res[f"baseline {src}"]["json"][0] for j in res["this tree"]["json"])
        print(f"baseline / this tree: imports {b['import'][0] / a['import'][0]:.2f}x, command "
              f"{b['diagnose'][0] / a['diagnose'][0]:.2f}x cpu, "
              f"{b['diagnose'][1] / a['diagnose'][1]:.2f}x wall; JSON equal: {same}")
    print(f"issue 20: <= 5 s wall: {'met' if med['this tree']['diagnose'][1] <= 5 else 'NOT met'}; "
          f"load average after {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


def against(src: str, rate: float) -> dict:
    """Run :func:`emit_json` with the halfcar of ``src`` first on the path."""
    env = dict(os.environ, PYTHONPATH=src)
    out = subprocess.run([sys.executable, __file__, "--emit-json", "--rate", str(rate)],
                         capture_output=True, text=True, env=env, check=True)
    line = next(ln for ln in out.stdout.splitlines() if ln.startswith("JSON "))
    return json.loads(line[5:])


if __name__ == "__main__":
    main()
