"""Benchmark: calibration of kfs, krs, bf, br + 5 nuisances on a 10 s, 10 Hz phone drive.

Baseline (same run): the same fit with the finite-difference Jacobian computed
column by column (one simulation per column) instead of one batched call.
Also times ``compare`` (nuisance alignment + residual analysis) on the same drive, and a
fit with a nonlinear effect (``coulomb_friction``) against its column-wise baseline.
"""

import time

import numpy as np

from halfcar import ParabolicBump, VehicleParams
from halfcar.analysis.compare import compare
from halfcar.calibration.alignment import simulate_drive
from halfcar.calibration.fit import calibrate
from halfcar.calibration.measured_drive import drive_from_imu
from halfcar.calibration.problem import FitProblem
from halfcar.sim.imu import PHONE_NOISE
from halfcar.sim.solver import DEFAULT_SPEED

TRUTH = VehicleParams()
START = TRUTH.replace(kfs=80_000, krs=240_000, bf=4_000, br=6_500)
ROAD = ParabolicBump()


def columnwise_jacobian(self, z, f0=None):
    z = np.asarray(z, float)
    f0 = self.residuals(z) if f0 is None else f0
    cols = []
    for i in range(z.size):
        e = np.zeros_like(z)
        e[i] = 1e-4
        cols.append((self.residuals(z + e) - f0) / 1e-4)
    return np.array(cols).T


def timed(fn, repeat=3):
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main():
    imu = simulate_drive(TRUTH, ROAD, DEFAULT_SPEED, noise=PHONE_NOISE, seed=1, duration=10.0)
    drive = drive_from_imu(imu, DEFAULT_SPEED)
    fitted = ("kfs", "krs", "bf", "br")
    t_batched, res = timed(lambda: calibrate(drive, START, ROAD, fitted))
    batched = FitProblem.jacobian
    FitProblem.jacobian = columnwise_jacobian
    try:
        t_cols, res2 = timed(lambda: calibrate(drive, START, ROAD, fitted))
    finally:
        FitProblem.jacobian = batched
    t_cmp, _ = timed(lambda: compare(drive, TRUTH, ROAD))
    # with a nonlinear effect: bf, br and both Coulomb friction forces
    from halfcar.effects import get_effect

    eff = get_effect("coulomb_friction", force_front=100.0, force_rear=100.0)
    imu_e = simulate_drive(TRUTH, ROAD, DEFAULT_SPEED, [eff], noise=PHONE_NOISE, seed=2,
                           duration=10.0)
    drive_e = drive_from_imu(imu_e, DEFAULT_SPEED)
    eff_fit = ("bf", "br", "coulomb_friction.force_front", "coulomb_friction.force_rear")
    start_e = [eff.replace(force_front=60.0, force_rear=60.0)]
    t_eff, res_e = timed(lambda: calibrate(drive_e, START, ROAD, eff_fit, effects=start_e),
                         repeat=1)
    FitProblem.jacobian = columnwise_jacobian
    try:
        t_eff_cols, _ = timed(lambda: calibrate(drive_e, START, ROAD, eff_fit, effects=start_e),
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
    assert np.allclose(res.values, res2.values, rtol=1e-4, atol=1e-6)


if __name__ == "__main__":
    main()
