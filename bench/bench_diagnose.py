"""Cost of diagnosing a 30 s phone drive against every library effect.

Baseline, measured in the same run: the same diagnosis refitting *every*
candidate fully (no Gauss-Newton screening, no pruning). Prints wall and CPU
seconds of both and their ratio (the verdicts must agree), and the CPU seconds of
each stage of the diagnosis (calibration, screening, each refit), from its
progress messages. CPU time (``time.process_time``) is the figure to compare on a
shared machine; wall time depends on the load.

    python bench/bench_diagnose.py                 # 10 Hz, with the baseline
    python bench/bench_diagnose.py --rate 100 --no-baseline
"""

import argparse
import sys
import time
from pathlib import Path

from halfcar import VehicleParams
from halfcar import effects as lib
from halfcar.analysis.diagnose import diagnose
from halfcar.roads.profiles import ParabolicBump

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
    args = ap.parse_args()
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
    print(f"target <= {target:g} s: {'met' if c1 <= target else 'NOT met'} ({c1:.1f} s CPU)")


if __name__ == "__main__":
    main()
