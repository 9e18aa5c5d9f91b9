"""Errors of an estimate against simulated ground truth (used by tests and the benchmark)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from halfcar.sim.imu import ImuTruth


@dataclass(frozen=True)
class ErrorSummary:
    """Pitch errors in degrees, vertical-acceleration error in m/s^2, over ``n`` samples."""

    pitch_rms_deg: float
    pitch_max_deg: float
    vertical_acceleration_rms: float
    n: int


def compare_to_truth(t, pitch_rep103, vertical_acceleration, truth: ImuTruth,
                     window: tuple[float, float] | None = None) -> ErrorSummary:
    """RMS and max error of REP-103 pitch (rad) and vertical acceleration at the truth's times.

    ``t`` must be the truth's sample times (the estimator's outputs are per
    input sample); ``window`` restricts the comparison to ``t0 <= t <= t1``.
    """
    t = np.asarray(t, dtype=float)
    if t.shape != truth.t.shape or not np.allclose(t, truth.t):
        raise ValueError("estimate and truth must share their sample times")
    m = np.ones(t.shape, dtype=bool)
    if window is not None:
        m = (t >= window[0]) & (t <= window[1])
    if not np.any(m):
        raise ValueError(f"no sample inside the window {window!r}")
    e_p = np.degrees(np.asarray(pitch_rep103)[m] - truth.pitch_rep103[m])
    e_a = np.asarray(vertical_acceleration)[m] - truth.vertical_acceleration[m]
    return ErrorSummary(float(np.sqrt(np.mean(e_p ** 2))), float(np.max(np.abs(e_p))),
                        float(np.sqrt(np.mean(e_a ** 2))), int(np.count_nonzero(m)))
