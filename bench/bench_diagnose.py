"""Cost of diagnosing a 30 s phone drive against every library effect.

Baseline, measured in the same run: the same diagnosis refitting *every*
candidate fully (no Gauss-Newton screening, no pruning). Prints wall and CPU
seconds of both and their ratio; the verdicts must agree.
"""

import time

from halfcar import VehicleParams
from halfcar import effects as lib
from halfcar.diagnose import diagnose
from halfcar.road import ParabolicBump
from halfcar.validation import HiddenCase, make_drive


def timed(fn):
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w, time.process_time() - c


def main():
    case = HiddenCase("coulomb_friction", "coulomb_friction",
                      {"force_front": 200.0, "force_rear": 200.0})
    drive = make_drive(case, seed=1, t_bump=10.0, duration=30.0)
    n_eff = len(lib.available_effects())
    road, veh = ParabolicBump(), VehicleParams()
    fast, w1, c1 = timed(lambda: diagnose(drive, veh, road, evidence=False))
    slow, w0, c0 = timed(lambda: diagnose(drive, veh, road, evidence=False, prune=False,
                                          refit=n_eff))
    print(f"30 s drive at 10 Hz ({drive.t.size} samples), {n_eff} candidate effects")
    print(f"{'method':40s} {'wall s':>8s} {'cpu s':>8s} verdict")
    print(f"{'screen + pruned refit (halfcar)':40s} {w1:8.2f} {c1:8.2f} {fast.verdict}")
    print(f"{'baseline: refit every candidate':40s} {w0:8.2f} {c0:8.2f} {slow.verdict}")
    print(f"speed-up vs baseline: {w0 / w1:.1f}x wall, {c0 / c1:.1f}x cpu")


if __name__ == "__main__":
    main()
