"""Benchmark: the nonlinear simulation with effects, against the linear solver (same run).

Prints wall times (best of 5; the machine is shared, so the CPU time of the
best run is printed too) for a 10 s drive at 1 kHz over the paper's bump:
the linear solver (baseline), each effect alone at its default values, all
nine together, and a batch of 9 parameter sets (one finite-difference
Jacobian's worth of simulations) in one call; ratios are to the baseline.
Target (issue 9 item 5): 10 s with all nine effects <= 0.2 s CPU (the machine is shared:
wall time includes waiting for a core, so the target is judged on CPU time, and the load
average is printed).
"""

from __future__ import annotations

import os
import time

import numpy as np

from halfcar import ParabolicBump, simulate
from halfcar.effects import available_effects, get_effect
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


def main():
    assert set(BUILTIN) <= set(available_effects())
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())} on {os.cpu_count()} "
          "cores")
    base = best(lambda: simulate(None, ROAD, duration=DURATION))
    print(f"10 s drive at 1 kHz (10001 samples); baseline linear solver: {1e3 * base[0]:.1f} ms "
          f"wall, {1e3 * base[1]:.1f} ms CPU")
    rows = []
    for name in BUILTIN:
        e = [get_effect(name)]
        rows.append((name, best(lambda e=e: simulate_effects(None, ROAD, effects=e,
                                                              duration=DURATION))))
    every = [get_effect(n) for n in BUILTIN]
    simulate_effects(None, ROAD, effects=every, duration=DURATION)  # warm caches
    r = simulate_effects(None, ROAD, effects=every, duration=DURATION)
    rows.append(("all nine", best(lambda: simulate_effects(None, ROAD, effects=every,
                                                           duration=DURATION))))
    # A Jacobian's worth: 9 parameter sets of three effects in one batched call.
    batch = [get_effect("coulomb_friction", force_front=np.linspace(50, 150, 9)),
             get_effect("damper_asymmetry", asymmetry=np.linspace(0.1, 0.5, 9)),
             get_effect("tire_damping", c_front=np.linspace(200, 800, 9))]
    t_batch = best(lambda: simulate_effects(None, ROAD, effects=batch, duration=DURATION),
                   repeat=3)
    rows.append(("batch of 9 sets (3 effects), per set", (t_batch[0] / 9, t_batch[1] / 9)))
    width = max(len(n) for n, _ in rows)
    print(f"  {'':<{width}}     wall       CPU   CPU/baseline")
    for name, (wall, cpu) in rows:
        print(f"  {name:<{width}}  {1e3 * wall:7.1f} ms {1e3 * cpu:7.1f} ms  {cpu / base[1]:6.1f}x")
    t_all = dict(rows)["all nine"][1]
    print(f"force step with all nine: {1e3 * r.force_step:.2f} ms; "
          f"target 10 s with all nine <= 200 ms CPU: {'met' if t_all <= 0.2 else 'NOT met'} "
          f"({1e3 * t_all:.0f} ms CPU)")


if __name__ == "__main__":
    main()
