"""Benchmark: the nonlinear simulation with effects, against the linear solver (same run).

Prints wall times (best of 5; the machine is shared, so the CPU time of the
best run is printed too) for a 10 s drive at 1 kHz over the paper's bump:
the linear solver (baseline), each effect alone at its default values, all
nine together, and a batch of 9 parameter sets (one finite-difference
Jacobian's worth of simulations) in one call; ratios are to the baseline.
Each case also runs on the numpy reference path (``halfcar.sim.compiled.disabled``: the
integrator's numpy loop, no compiled force laws) in the same run; the ratio says what the
compiled kernels gain, and the largest state difference between the two is printed.
Targets: 10 s with all nine effects <= 0.2 s CPU (issue 9), <= 50 ms (issue 20). The machine
is shared: wall time includes waiting for a core, so CPU time is the figure, and the load
average is printed.
"""

from __future__ import annotations

import os
import time

import numpy as np

from halfcar import ParabolicBump, simulate
from halfcar.effects import available_effects, get_effect
from halfcar.sim import compiled
from halfcar.sim.effects_sim import simulate_effects

BUILTIN = ["braking_pitch", "coulomb_friction", "damper_asymmetry", "progressive_spring",
           "sensor_offset", "sensor_tilt", "tire_damping", "tire_enveloping", "wheel_liftoff"]
DURATION = 10.0
ROAD = ParabolicBump()


def best(fn, repeat=5):
    """``(wall, cpu)`` of the fastest of ``repeat`` runs (s)."""
    times = []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        times.append((time.perf_counter() - t0, time.process_time() - c0))
    return min(times)


def both(fn, repeat=5):
    """``((wall, cpu) compiled, (wall, cpu) numpy reference, worst state difference / peak)``."""
    fast = best(fn, repeat)
    with compiled.disabled():
        ref = best(fn, repeat)
        s_ref = fn().states
    s = fn().states
    peak = np.maximum(np.max(np.abs(s_ref), axis=(0, 1)), 1e-300)
    return fast, ref, float(np.max(np.max(np.abs(s - s_ref), axis=(0, 1)) / peak))


def main():
    assert set(BUILTIN) <= set(available_effects())
    print(f"compiled kernels: {'on' if compiled.enabled() else 'OFF (numba missing)'}; "
          f"load/compile {compiled.warm_up():.2f} s")
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())} on {os.cpu_count()} "
          "cores")
    base = best(lambda: simulate(None, ROAD, duration=DURATION))
    print(f"10 s drive at 1 kHz (10001 samples); baseline linear solver: {1e3 * base[0]:.1f} ms "
          f"wall, {1e3 * base[1]:.1f} ms CPU")
    rows = []
    for name in BUILTIN:
        e = [get_effect(name)]
        rows.append((name, *both(lambda e=e: simulate_effects(None, ROAD, effects=e,
                                                               duration=DURATION))))
    every = [get_effect(n) for n in BUILTIN]
    r = simulate_effects(None, ROAD, effects=every, duration=DURATION)
    rows.append(("all nine", *both(lambda: simulate_effects(None, ROAD, effects=every,
                                                            duration=DURATION))))
    # A Jacobian's worth: 9 parameter sets of three effects in one batched call.
    batch = [get_effect("coulomb_friction", force_front=np.linspace(50, 150, 9)),
             get_effect("damper_asymmetry", asymmetry=np.linspace(0.1, 0.5, 9)),
             get_effect("tire_damping", c_front=np.linspace(200, 800, 9))]
    fast, ref, err = both(lambda: simulate_effects(None, ROAD, effects=batch, duration=DURATION),
                          repeat=3)
    rows.append(("batch of 9 sets (3 effects), per set", (fast[0] / 9, fast[1] / 9),
                 (ref[0] / 9, ref[1] / 9), err))
    width = max(len(n) for n, *_ in rows)
    print(f"  {'':<{width}}     wall       CPU   CPU/baseline   numpy CPU   numpy/compiled"
          "   max diff/peak")
    for name, (wall, cpu), (_, cpu_ref), err in rows:
        print(f"  {name:<{width}}  {1e3 * wall:7.1f} ms {1e3 * cpu:7.1f} ms  {cpu / base[1]:6.1f}x"
              f"      {1e3 * cpu_ref:7.1f} ms  {cpu_ref / cpu:8.1f}x      {err:9.1e}")
    t_all = rows[-2][1][1]
    print(f"force step with all nine: {1e3 * r.force_step:.2f} ms; "
          f"target 10 s with all nine <= 50 ms CPU: {'met' if t_all <= 0.05 else 'NOT met'} "
          f"({1e3 * t_all:.0f} ms CPU)")
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")

if __name__ == "__main__":
    main()
