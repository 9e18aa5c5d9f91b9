"""Benchmark: calibration of kfs, krs, bf, br + 5 nuisances on a 10 s, 10 Hz phone drive.

Baseline (same run): the same fit with the finite-difference Jacobian computed
column by column (one simulation per column) instead of one batched call.
Also times ``compare`` (nuisance alignment + residual analysis) on the same drive.
"""

import time

import numpy as np

from halfcar import ParabolicBump, VehicleParams
from halfcar.compare import compare
from halfcar.fit import FitProblem, calibrate, drive_from_imu, simulate_drive
from halfcar.imu import PHONE_NOISE
from halfcar.solver import DEFAULT_SPEED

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
    print(f"fit (batched Jacobian):     {t_batched:.3f} s, {res.n_evaluations} residual "
          f"evaluations, {res.n_simulations} vehicle simulations")
    print(f"fit (column-wise baseline): {t_cols:.3f} s  -> batched is {t_cols / t_batched:.2f}x "
          "faster")
    print(f"compare (align + resid):    {t_cmp:.3f} s")
    assert np.allclose(res.values, res2.values, rtol=1e-4, atol=1e-6)


if __name__ == "__main__":
    main()
