"""Linear solver against its strongest peers, at stated accuracy, on the paper's bump.

One run, same inputs: the paper's 4 cm x 40 cm bump driven for 3 s at 1 kHz output, by
1, 81 (the paper's 3^4 DOE) and 729 (3^6) vehicles. Every method's error is measured
against one tight independent reference: ``solve_ivp`` DOP853 at rtol 1e-12 on all the
vehicles stacked as one ODE, restarted at every kink of either tyre.

Peers at their strongest: ``solve_ivp`` with every vehicle stacked into one ODE and a
vectorised right-hand side (one call, not one per vehicle), at rtol 1e-9 and 1e-12;
``scipy.signal.lsim`` per vehicle (first-order hold, compiled) at the output rate and on a
grid 32x finer (its most accurate practical setting); python-control ``forced_response``
per vehicle. halfcar: the exact polynomial discretisation (the default for bump drives)
and the first-order hold.

Times are wall-clock medians with min-max over repeats (``--repeat``), and the machine is
described (CPU, cores, load before and after: the machine is shared). The useful-work rate
counts ``2 n (n + 3 m)`` flops per step per vehicle (``n = 8`` states, the state update
and the three input terms of the exact step), against one-thread numpy matmul peak.

Usage: ``.venv/bin/python bench/bench_solver.py [--repeat 7] [--quick] [--blocks]``
"""

from __future__ import annotations

import argparse
import itertools
import os
import platform
import time

import numpy as np
import scipy.signal
from scipy.integrate import solve_ivp

from halfcar import VehicleParams
from halfcar.common.blas import _single_threaded_blas
from halfcar.roads.profiles import ParabolicBump
from halfcar.sim.solver import DEFAULT_SPEED, simulate
from halfcar.vehicle.model import state_space

DURATION, RATE = 3.0, 1000.0
ROAD = ParabolicBump(start=0.5)  # the front tyre meets the bump after 0.4 s
X0 = 0.0
USEFUL_FLOPS_PER_STEP = 2 * 8 * (8 + 3 * 2)


def machine() -> str:
    cpu = platform.processor() or "?"
    try:
        with open("/proc/cpuinfo") as f:
            names = [ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")]
        cpu = names[0] if names else cpu
    except OSError:
        pass
    load = os.getloadavg() if hasattr(os, "getloadavg") else ("?",) * 3
    return (f"{cpu}, {os.cpu_count()} logical cores, load average "
            f"{load[0]:.2f} {load[1]:.2f} {load[2]:.2f} (1/5/15 min)")


def matmul_peak() -> float:
    """One-thread numpy matmul rate (GFLOP/s), best of a few 512x512 products."""
    a = np.random.default_rng(0).random((512, 512))
    best = np.inf
    with _single_threaded_blas():
        for _ in range(7):
            t0 = time.perf_counter()
            a @ a
            best = min(best, time.perf_counter() - t0)
    return 2 * 512**3 / best / 1e9


def factorial(levels: int) -> VehicleParams:
    """kfs, krs, bf, br (and m3, I3 for 729) at -20 %, 0, +20 %: 81 or 729 runs."""
    base = VehicleParams()
    names = ["kfs", "krs", "bf", "br", "m3", "I3"][:levels]
    f = np.array(list(itertools.product([0.8, 1.0, 1.2], repeat=levels))).T
    return base.replace(**{k: getattr(base, k) * f[i] for i, k in enumerate(names)})


def timed(fn, repeat):
    fn()  # warm-up
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)), min(ts), max(ts)


def _u(x, L):
    return np.stack([ROAD(x), ROAD(x - L)], axis=0)


def stacked_ivp(params, t, rtol):
    """One solve_ivp call for the whole batch (one ODE of 8 B states, vectorised RHS),
    restarted at every kink of either tyre (so no step straddles one)."""
    A, B = state_space(params)
    nb = A.shape[0]
    L = np.broadcast_to(np.asarray(params.wheelbase, dtype=float), (nb,))
    x_kinks = np.array(ROAD.pieces()[0])
    kinks = np.unique(np.concatenate([(x_kinks - X0) / DEFAULT_SPEED,
                                      (x_kinks[:, None] + L - X0).ravel() / DEFAULT_SPEED]))
    bounds = [t[0]] + [k for k in kinks if t[0] < k < t[-1]] + [t[-1]]

    def rhs(tt, y, mid):
        s = y.reshape(nb, 8)
        x = X0 + DEFAULT_SPEED * tt
        xm = X0 + DEFAULT_SPEED * mid
        # The piece each tyre is on in this interval, continued to its ends.
        front = np.broadcast_to(_piece(x, xm), (nb,))
        u = np.stack([front, _piece(x - L, xm - L)], axis=-1)  # (nb, 2)
        return (np.einsum("bij,bj->bi", A, s) + np.einsum("bij,bj->bi", B, u)).ravel()

    y0, out = np.zeros(nb * 8), np.empty((t.size, nb * 8))
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        sol = solve_ivp(rhs, (a, b), y0, method="DOP853", rtol=rtol, atol=rtol * 1e-4,
                        dense_output=True, args=(0.5 * (a + b),))
        sel = (t >= a) & (t <= b)
        out[sel] = sol.sol(t[sel]).T
        y0 = sol.y[:, -1]
    return out.reshape(t.size, nb, 8).transpose(1, 0, 2)


def _piece(x, xm):
    breaks, coeffs = ROAD.pieces()
    i = np.searchsorted(breaks, xm, side="right")
    y = x - np.concatenate([breaks[:1], breaks])[i]
    return sum(coeffs[i, j] * y**j for j in range(coeffs.shape[1]))


def lsim_each(params, t, u):
    A, B = state_space(params)
    return np.array([scipy.signal.lsim((A[i], B[i], np.eye(8), np.zeros((8, 2))), u, t,
                                       interp=True)[2] for i in range(A.shape[0])])


def lsim_fine(params, t, factor=32):
    tf = np.arange((t.size - 1) * factor + 1) / (RATE * factor)
    xf = X0 + DEFAULT_SPEED * tf
    uf = _u(xf, float(np.max(params.wheelbase))).T
    return lsim_each(params, tf, uf)[:, ::factor]


def control_each(params, t, u):
    import control

    A, B = state_space(params)
    return np.array([control.forced_response(
        control.ss(A[i], B[i], np.eye(8), np.zeros((8, 2))), T=t, U=u.T).states.T
        for i in range(A.shape[0])])


def rel_err(s, ref):
    """Worst state's error, relative to that state's peak, worst vehicle."""
    return float(np.max(np.max(np.abs(s - ref), axis=1) / np.max(np.abs(ref), axis=1)))


def scaling(repeat: int):
    """Time per simulated sample-vehicle of the exact solver over batch size x duration.

    Linear cost means a flat column: the time per (vehicle x output sample) stays the same as
    the batch or the duration grows."""
    print("machine:", machine())
    durations = (3.0, 10.0, 30.0, 100.0)
    print(f"{'runs':>5} " + "".join(f"{d:>8g} s" for d in durations)
          + "   (median ms; in brackets ns per vehicle-sample)")
    for n, params in ((1, VehicleParams()), (81, factorial(4)), (729, factorial(6))):
        cells = []
        for d in durations:
            if n * d * RATE * 8 * 8 * 4 > 2e9:  # over halfcar's memory budget: refused
                cells.append(f"{'(budget)':>14}")
                continue
            tm = timed(lambda p=params, d=d: simulate(p, ROAD, DEFAULT_SPEED, duration=d,
                                                      rate=RATE, x0=X0).states,
                       repeat if n * d < 3000 else 1)
            ms = tm[0] * 1e3
            cells.append(f"{ms:>7.1f} ({1e6 * ms / (n * d * RATE):.0f})")
        print(f"{n:>5} " + " ".join(cells))
    return 0


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7, help="timed repeats of the fast methods")
    ap.add_argument("--quick", action="store_true", help="1 and 81 runs only, fewer peers")
    ap.add_argument("--blocks", action="store_true", help="also sweep the lifted block size")
    ap.add_argument("--scaling", action="store_true",
                    help="only the scaling of halfcar simulate in batch size and duration")
    args = ap.parse_args()
    if args.scaling:
        return scaling(args.repeat)
    print("machine:", machine())
    peak = matmul_peak()
    print(f"one-thread numpy matmul peak (512x512): {peak:.1f} GFLOP/s")
    print(f"case: {DURATION:g} s at {RATE:g} Hz, bump {ROAD.height_m * 100:g} cm x "
          f"{ROAD.width * 100:g} cm at {DEFAULT_SPEED:.3f} m/s; error = worst state's "
          "deviation / its peak, against stacked DOP853 rtol 1e-12")
    sizes = [(1, VehicleParams()), (81, factorial(4))]
    if not args.quick:
        sizes.append((729, factorial(6)))
    print(f"{'runs':>5} {'method':<40}{'median ms':>11}{'min-max ms':>18}{'error':>10}"
          f"{'x halfcar':>11}")
    for n, params in sizes:
        exact = simulate(params, ROAD, DEFAULT_SPEED, duration=DURATION, rate=RATE, x0=X0)
        t, u = exact.t, exact.u[0]
        ref = stacked_ivp(params, t, 1e-12)
        rows = []

        def add(name, fn, repeat, states=None, rows=rows, ref=ref):
            tm = timed(fn, repeat)
            s = fn() if states is None else states
            rows.append((name, tm, rel_err(s, ref)))

        add("halfcar simulate (exact, default)",
            lambda p=params: simulate(p, ROAD, DEFAULT_SPEED, duration=DURATION, rate=RATE,
                                      x0=X0).states, args.repeat, exact.states)
        add("halfcar simulate method='foh'",
            lambda p=params: simulate(p, ROAD, DEFAULT_SPEED, duration=DURATION, rate=RATE,
                                      x0=X0, method="foh").states, args.repeat)
        slow = 1 if n > 1 else 3
        add("solve_ivp DOP853 stacked rtol 1e-9",
            lambda p=params, t=t: stacked_ivp(p, t, 1e-9), slow)
        if n <= 81:
            add("solve_ivp DOP853 stacked rtol 1e-12",
                lambda p=params, t=t: stacked_ivp(p, t, 1e-12), 1, ref)
            add("scipy.signal.lsim per vehicle (FOH)",
                lambda p=params, t=t, u=u: lsim_each(p, t, u), slow)
            if n == 1:  # per vehicle, so 81 runs cost 81x (minutes)
                add("scipy.signal.lsim per vehicle, 32x grid",
                    lambda p=params, t=t: lsim_fine(p, t), 1)
            add("python-control forced_response",
                lambda p=params, t=t, u=u: control_each(p, t, u), slow)
        base = rows[0][1][0]
        for name, (med, lo, hi), err in rows:
            print(f"{n:>5} {name:<40}{1e3 * med:>11.2f}{f'{1e3 * lo:.2f}-{1e3 * hi:.2f}':>18}"
                  f"{err:>10.1e}{med / base:>11.1f}")
        useful = USEFUL_FLOPS_PER_STEP * n * (t.size - 1)
        med, lo, _ = rows[0][1]
        print(f"{'':>5} halfcar exact: {useful / med / 1e9:.2f} GFLOP/s useful "
              f"({100 * useful / med / 1e9 / peak:.0f} % of one-thread peak; best "
              f"{100 * useful / lo / 1e9 / peak:.0f} %)")
    if args.blocks:
        import halfcar.sim.solver as S

        orig = S.choose_block
        for n, params in sizes[:2]:
            for L in (4, 8, 12, 16, 24, 32):
                S.choose_block = lambda nb, steps, p=0, L=L: L
                med, lo, hi = timed(lambda p=params: simulate(p, ROAD, DEFAULT_SPEED,
                                                              duration=DURATION, rate=RATE,
                                                              x0=X0), args.repeat)
                print(f"block {L:>3}, {n:>3} runs: median {1e3 * med:.2f} ms "
                      f"(min {1e3 * lo:.2f}, max {1e3 * hi:.2f})")
        S.choose_block = orig
    print("machine after:", machine())


if __name__ == "__main__":
    main()
