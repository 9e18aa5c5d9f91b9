"""Benchmark: calibration of kfs, krs, bf, br + 5 nuisances on a 10 s, 10 Hz phone drive.

Baseline (same run): the same fit with the finite-difference Jacobian computed
column by column (one simulation per column) instead of one batched call: the same
steps (the library's ``_FD_STEP``, flipped at an upper bound), so the two fits must give the
same numbers. Also times ``compare`` (nuisance alignment + residual analysis) on the same
drive, and a fit with a nonlinear effect (``coulomb_friction``) against its column-wise
baseline. ``--quick``: a 4 s drive, one repetition (``make bench``).
"""

import argparse
import time

import numpy as np

from halfcar import ParabolicBump, VehicleParams
from halfcar.analysis.compare import compare
from halfcar.calibration.alignment import SIM_CACHE, simulate_drive
from halfcar.calibration.fit import calibrate
from halfcar.calibration.measured_drive import drive_from_imu
from halfcar.calibration.problem import _FD_STEP, FitProblem
from halfcar.sim.imu import PHONE_NOISE
from halfcar.sim.solver import DEFAULT_SPEED

TRUTH = VehicleParams()
START = TRUTH.replace(kfs=80_000, krs=240_000, bf=4_000, br=6_500)
ROAD = ParabolicBump()


def columnwise_jacobian(self, z, f0=None):
    """``FitProblem.jacobian`` one column (one simulation) at a time, with the same steps.

    A different step (this baseline once used 1e-4 against the library's 1e-5) gives
    another Jacobian, another path of iterates, and a fit that stops (``ftol``) elsewhere
    in the flat valley: 0.01 standard errors away, but not the same numbers.
    """
    z = np.asarray(z, float)
    f0 = self.residuals(z) if f0 is None else f0
    steps = np.full(z.size, _FD_STEP)
    steps = np.where(z + steps > self.upper, -steps, steps)
    cols = []
    for i in range(z.size):
        e = np.zeros_like(z)
        e[i] = steps[i]
        cols.append((self.residuals(z + e) - f0) / steps[i])
    return np.array(cols).T


def timed(fn, repeat=3):
    """Best wall time of ``repeat`` calls, each from an empty simulation cache (a repeat, or
    the baseline after the batched fit, would otherwise be handed the first run's
    responses: the baseline once measured 0.28x "faster" that way)."""
    best = np.inf
    for _ in range(repeat):
        SIM_CACHE.clear()
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a 4 s drive, one repetition")
    args = ap.parse_args(argv)
    duration, rep = (4.0, 1) if args.quick else (10.0, 3)
    imu = simulate_drive(TRUTH, ROAD, DEFAULT_SPEED, noise=PHONE_NOISE, seed=1,
                         duration=duration)
    drive = drive_from_imu(imu, DEFAULT_SPEED)
    fitted = ("kfs", "krs", "bf", "br")
    t_batched, res = timed(lambda: calibrate(drive, START, ROAD, fitted), repeat=rep)
    batched = FitProblem.jacobian
    FitProblem.jacobian = columnwise_jacobian
    try:
        t_cols, res2 = timed(lambda: calibrate(drive, START, ROAD, fitted), repeat=rep)
    finally:
        FitProblem.jacobian = batched
    t_cmp, _ = timed(lambda: compare(drive, TRUTH, ROAD), repeat=rep)
    # with a nonlinear effect: bf, br and both Coulomb friction forces
    from halfcar.effects import get_effect

    eff = get_effect("coulomb_friction", force_front=100.0, force_rear=100.0)
    imu_e = simulate_drive(TRUTH, ROAD, DEFAULT_SPEED, [eff], noise=PHONE_NOISE, seed=2,
                           duration=duration)
    drive_e = drive_from_imu(imu_e, DEFAULT_SPEED)
    eff_fit = ("bf", "br", "coulomb_friction.force_front", "coulomb_friction.force_rear")
    start_e = [eff.replace(force_front=60.0, force_rear=60.0)]
    t_eff, res_e = timed(lambda: calibrate(drive_e, START, ROAD, eff_fit, effects=start_e),
                         repeat=1)
    FitProblem.jacobian = columnwise_jacobian
    try:
        t_eff_cols, res_e2 = timed(
            lambda: calibrate(drive_e, START, ROAD, eff_fit, effects=start_e),
            repeat=1)
    finally:
        FitProblem.jacobian = batched
    print(f"fit (batched Jacobian):     {t_batched:.3f} s, {res.n_evaluations} residual "
          f"evaluations, {res.n_simulations} vehicle simulations")
    print(f"fit (column-wise baseline): {t_cols:.3f} s  -> batched is {t_cols / t_batched:.2f}x "
          "faster")
    print(f"compare (align + resid):    {t_cmp:.3f} s")
    print(f"fit with coulomb_friction (bf, br, 2 forces), batched: {t_eff:.3f} s, "
          f"{res_e.n_simulations} simulations; column-wise: {t_eff_cols:.3f} s -> "
          f"{t_eff_cols / t_eff:.2f}x")
    # The same Jacobian by two routes. Linear: the same fit to the bit here. With the
    # effect, a member alone and in a batch differ by ~1e-14 (the integrator's batched
    # products), the Jacobians by ~1e-9 after the 1e-5 step, and the two fits stop (ftol)
    # ~1e-7 apart in the valley: far inside a standard error, not the same bits.
    assert np.allclose(res.values, res2.values, rtol=1e-9, atol=0), (res.values, res2.values)
    gap = np.max(np.abs(res_e.values - res_e2.values) / res_e.std_errors)
    print(f"fit with coulomb_friction, batched vs column-wise: {gap:.1e} standard errors apart")
    assert gap < 1e-3, (res_e.values, res_e2.values)


if __name__ == "__main__":
    main()
