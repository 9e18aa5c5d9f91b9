"""Benchmark: each library effect next to its off value against the exact linear solver.

At its off value an effect's model is the base model; a candidate effect starts next to
off (:func:`halfcar.analysis.diagnose.near_off`, a fraction 1e-6 of the way to its
default), so any difference there is the integrator's, not the effect's, and a candidate
starting behind the base by that difference is a missed effect. For each effect and each
internal simulation rate (the diagnosis' 200 Hz, the calibration's 500 Hz) the paper's bump
(and, unless ``--quick``, calibration bench #7's drive: its vehicle at 7.18 m/s) is
simulated with the effect next to off and with the linear solver (the baseline, same run),
both observed at 400 Hz (an independent-generator-like phone drive); printed per effect:
the largest difference of accel_z, accel_x and gyro_y in units of a phone's noise
(accel 0.02 m/s^2, gyro 0.002 rad/s) and the chi-square of the difference over the drive.
Targets: chi-square < 1 and largest difference < 0.1 sigma for every effect. The code
before a change is measured with the same script on another tree, e.g.
``PYTHONPATH=/tmp/main/src/halfcar python bench/bench_effect_off.py`` (a ``git archive``).
"""

from __future__ import annotations

import argparse

import numpy as np

from halfcar import ParabolicBump, VehicleParams, simulate
from halfcar.analysis.diagnose import near_off
from halfcar.effects import available_effects, get_effect
from halfcar.sim.effects_sim import observe, simulate_effects

SIGMA = {"accel_z": 0.02, "accel_x": 0.02, "gyro_y": 0.002}
OBS_RATE = 400.0
FRACTION = 1e-6
#: calibration bench #7 (tire_enveloping drive, /work/notes/calib_s6_misses): vehicle, speed
BENCH7 = (dict(kfs=78600.22898756889, krs=217615.24411398036, bf=5738.933318079804,
               br=4517.649215099007), 7.177)


def channels(obs) -> dict:
    """The observed channels the fit uses, by name."""
    return {"accel_z": obs["accel"][:, 2], "accel_x": obs["accel"][:, 0],
            "gyro_y": obs["gyro"][:, 1]}


def gap(params, speed, effect, rate) -> tuple[float, float]:
    """``(largest |difference| / sigma, chi-square of the difference)`` of ``effect`` next
    to off against the linear solver, on the bump observed at :data:`OBS_RATE`."""
    road = ParabolicBump()
    ref = simulate(params, road, speed, rate=rate)
    r = simulate_effects(params, road, speed, [near_off(effect, FRACTION)],
                         duration=float(ref.t[-1]), rate=rate)
    t = np.arange(0.0, ref.t[-1], 1.0 / OBS_RATE)
    a, b = channels(observe(ref, t)), channels(observe(r, t))
    worst, chi2 = 0.0, 0.0
    for k, s in SIGMA.items():
        d = (b[k] - a[k]) / s
        worst = max(worst, float(np.max(np.abs(d))))
        chi2 += float(d @ d)
    return worst, chi2


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the paper's car only, 200 Hz only")
    args = ap.parse_args()
    cases = [("paper car 10 m/s", VehicleParams(), 10.0)]
    if not args.quick:
        cases.append(("bench #7 car 7.18 m/s", VehicleParams(**BENCH7[0]), BENCH7[1]))
    rates = (200.0,) if args.quick else (200.0, 500.0)
    print(f"effect next to off ({FRACTION:g} of the way to default) vs the linear solver, "
          f"observed at {OBS_RATE:.0f} Hz; max |diff| in sigma, chi-square over the drive")
    for label, params, speed in cases:
        for rate in rates:
            print(f"-- {label}, simulated at {rate:.0f} Hz")
            for name in available_effects():
                worst, chi2 = gap(params, speed, get_effect(name), rate)
                flag = "" if chi2 < 1 and worst < 0.1 else "   <-- above target"
                print(f"  {name:20s} max {worst:8.3f} sigma   chi2 {chi2:10.2f}{flag}")


if __name__ == "__main__":
    main()
