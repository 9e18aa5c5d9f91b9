"""Solver speed: one 3 s bump run and an 81-run DOE batch (3 s at 1 kHz output).

Baselines measured in the same run on the same inputs: ``scipy.integrate.solve_ivp``
(DOP853, rtol 1e-10, atol 1e-13, restarted at the bump's kinks), python-control's
``forced_response`` (the same first-order hold, stepped in Python), and this package's
own plain step-by-step loop (``method="loop"``). Prints only; writes nothing.

Usage: ``.venv/bin/python bench/bench_solver.py [--repeat 20]``
"""

from __future__ import annotations

import argparse
import itertools
import time

import control
import numpy as np
from scipy.integrate import solve_ivp

from halfcar import VehicleParams
from halfcar.model import state_space
from halfcar.road import ParabolicBump
from halfcar.solver import DEFAULT_SPEED, simulate, simulate_inputs

DURATION, RATE = 3.0, 1000.0
ROAD = ParabolicBump(start=0.5)  # front tyre meets the bump after 0.4 s, rear after 2.6 s


def doe_batch() -> VehicleParams:
    """The paper's full factorial: kfs, krs, bf, br at -20 %, 0, +20 % (3^4 = 81 runs)."""
    base = VehicleParams()
    f = np.array(list(itertools.product([0.8, 1.0, 1.2], repeat=4))).T
    return base.replace(kfs=base.kfs * f[0], krs=base.krs * f[1], bf=base.bf * f[2],
                        br=base.br * f[3])


def best_time(fn, repeat):
    """Best and median wall time, and best CPU time of this process (s).

    On a shared machine wall time includes waiting for a core; CPU time does not.
    """
    fn()  # warm-up
    wall, cpu = [], []
    for _ in range(repeat):
        c0, t0 = time.process_time(), time.perf_counter()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return min(wall), float(np.median(wall)), min(cpu)


def run_ivp(params, t, x0):
    """solve_ivp for each vehicle of ``params`` (the road evaluated exactly)."""
    A, B = state_space(params)
    L = float(params.lf) + float(params.lr) if params.batch_size is None else None
    out = []
    for i in range(A.shape[0]):
        Li = L if L is not None else float(params.unbatch(i).wheelbase)
        Ai, Bi = A[i], B[i]

        def rhs(tt, s, Ai=Ai, Bi=Bi, Li=Li):
            x = x0 + DEFAULT_SPEED * tt
            return Ai @ s + Bi @ np.array([ROAD(x), ROAD(x - Li)])

        kinks = sorted((e - x0 + d) / DEFAULT_SPEED for e in ROAD.features[0]
                       for d in (0.0, Li))
        bounds = [t[0]] + [k for k in kinks if t[0] < k < t[-1]] + [t[-1]]
        s0, states = np.zeros(8), np.empty((t.size, 8))
        for a, b in zip(bounds[:-1], bounds[1:], strict=True):
            sel = (t >= a) & (t <= b)
            sol = solve_ivp(rhs, (a, b), s0, method="DOP853", rtol=1e-10, atol=1e-13,
                            dense_output=True)
            states[sel] = sol.sol(t[sel]).T
            s0 = sol.y[:, -1]
        out.append(states)
    return np.array(out)


def run_control(params, t, u):
    A, B = state_space(params)
    return np.array([control.forced_response(
        control.ss(A[i], B[i], np.eye(8), np.zeros((8, 2))), T=t, U=u.T).states.T
        for i in range(A.shape[0])])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=20, help="timed repeats of the fast solver")
    args = ap.parse_args()

    single, batch = VehicleParams(), doe_batch()
    ref = simulate(single, ROAD, DEFAULT_SPEED, duration=DURATION, rate=RATE, x0=0.0)
    t, u, x0 = ref.t, ref.u[0], 0.0
    print(f"solver benchmark: {t.size} samples ({DURATION:g} s at {RATE:g} Hz), bump "
          f"{ROAD.height_m * 100:g} cm x {ROAD.width * 100:g} cm at {DEFAULT_SPEED:.3f} m/s")
    print(f"{'case':<12}{'method':<34}{'best ms':>10}{'median ms':>11}{'cpu ms':>10}"
          f"{'per run ms':>12}{'x slower':>10}{'x cpu':>8}")
    for name, params in (("1 run", single), ("81-run DOE", batch)):
        n = params.batch_size or 1
        rows = []
        fast = best_time(lambda p=params: simulate(p, ROAD, DEFAULT_SPEED, duration=DURATION,
                                                   rate=RATE, x0=x0), args.repeat)
        rows.append(("halfcar simulate (blocked FOH)", fast))
        loop = best_time(lambda p=params: simulate_inputs(p, t, u, method="loop"),
                         max(3, args.repeat // 4))
        rows.append(("halfcar plain loop (reference)", loop))
        reps = 3 if n == 1 else 1
        rows.append(("python-control forced_response",
                     best_time(lambda p=params: run_control(p, t, u), reps)))
        rows.append(("solve_ivp DOP853 rtol 1e-10",
                     best_time(lambda p=params: run_ivp(p, t, x0), reps)))
        for method, (best, med, cpu) in rows:
            print(f"{name:<12}{method:<34}{1e3 * best:>10.2f}{1e3 * med:>11.2f}"
                  f"{1e3 * cpu:>10.2f}{1e3 * best / n:>12.3f}{best / fast[0]:>10.0f}"
                  f"{cpu / max(fast[2], 1e-9):>8.0f}")
    # Accuracy of the fast path against the tight solve_ivp on the single run.
    s_ivp = run_ivp(single, t, x0)[0]
    err = np.max(np.abs(ref.pitch[0] - s_ivp[:, 3])) / np.max(np.abs(s_ivp[:, 3]))
    print(f"pitch deviation from solve_ivp (1 kHz hold, no oversampling): {err:.1e} of peak")
    print("'x slower' = best wall time / halfcar's best wall time; 'x cpu' the same in CPU "
          "time (process_time, 10 ms clock on some systems).")


if __name__ == "__main__":
    main()
