"""The IMU's lever arm from the CoG, estimated from the drive when it is not given.

An IMU at ``r = (rx, rz)`` from the CoG reads the body's rotation on top of the CoG's
motion (see :class:`~halfcar.estimation.ModelEstimator`): the tangential ``phi'' x r``
(``rx phi''`` on z, ``-rz phi''`` on x) and the centripetal ``phi'^2 r`` (``-rx phi'^2``
on x, ``-rz phi'^2`` on z). A wrong lever arm leaves those in the model filter's
innovations, so the lever arm is the one that makes them smallest. The sum of the
filter's normalised innovations squared, ``J(r)`` (``-2 log L`` up to the slowly varying
``log det S``), is far from quadratic over metres (the road-feature gate switches in and
out), so it is searched in two stages: a scan along z, then x, on a coarse grid; then a
3 x 3 grid of half-width ``fine`` about the best point, fitted with a quadratic whose
minimum and curvature are the estimate and its covariance (``2 H^-1``, times the mean NIS
over its expectation when above 1: QAIC's over-dispersion). A bump's pitch
acceleration is what shows the lever arm: a drive without one has no curvature (reported,
not guessed).

Measured on the independent drives (tests/indep, 10 Hz phone, IMU 0.6 m ahead of and 0.3 m
above the CoG, six seeds): x 0.51-0.60 m (+- 0.07-0.11), z 0.33-0.35 m (+- 0.01: the
stated z doubt is too small, a 3-5 cm bias the residual mount pitch and the heave may
share); two of the six drives reported "not observable". Low trust for z's band.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from halfcar.estimation.model_filter import ModelEstimator, ModelFilterConfig
from halfcar.sim.imu import ImuSeries

#: The coarse scan (m from the start, along z and then x).
COARSE = (-0.6, -0.3, 0.0, 0.3, 0.6, 0.9)
#: The final 3 x 3 grid, in units of its half-width (its centre at index 4).
GRID = tuple((a, b) for a in (-1, 0, 1) for b in (-1, 0, 1))


def quadratic_minimum(values):
    """Minimum of the quadratic fitted to ``J`` on :data:`GRID`, in grid units.

    Parameters
    ----------
    values : the 9 values of ``J`` at :data:`GRID`'s points.

    Returns
    -------
    ``(u, H^-1)`` -- the minimum's offset from the centre and the inverse Hessian, both in
    grid units -- or None when the fit has no minimum (a curvature that is not positive),
    or its minimum lies beyond the grid (more than one half-width out): a quadratic
    extrapolated from nine points says nothing there, and a guess would be stated with a
    confident band.
    """
    X = np.array([[1.0, a, b, 0.5 * a * a, a * b, 0.5 * b * b] for a, b in GRID])
    c = np.linalg.lstsq(X, np.asarray(values, dtype=float), rcond=None)[0]
    H = np.array([[c[3], c[4]], [c[4], c[5]]])
    if not np.all(np.linalg.eigvalsh(H) > 0) and c[3] > 0 and c[5] > 0:
        H[0, 1] = H[1, 0] = 0.0  # the cross term is noise: each axis on its own curvature
    if not np.all(np.linalg.eigvalsh(H) > 0):
        return None
    Hi = np.linalg.inv(H)
    u = -Hi @ c[1:3]
    if np.max(np.abs(u)) > 1.0:
        return None
    return u, Hi


@dataclass(frozen=True)
class LeverArmEstimate:
    """Result of :func:`estimate_lever_arm` (m, vehicle frame: x forward, z up).

    Attributes
    ----------
    position : ``(rx, ry, rz)``: the estimate, ``ry`` the start's (NaN when not observable).
    std : standard deviations of ``rx`` and ``rz`` (m).
    covariance : (2, 2) covariance of ``(rx, rz)``.
    observable : False when the innovations' curvature is not positive about the best
        point (a level road, too little pitch acceleration), or their minimum lies beyond
        the final grid.
    runs : how many filter runs the search took.
    """

    position: tuple[float, float, float]
    std: tuple[float, float]
    covariance: np.ndarray
    observable: bool
    runs: int

    def describe(self) -> str:
        """One line for a user."""
        if not self.observable:
            return ("lever arm not observable from this drive (no clear minimum of the "
                    "innovations: too little pitch acceleration, or the best lies beyond "
                    "the search): give it, or drive over a bump")
        (rx, _, rz), (sx, sz) = self.position, self.std
        return (f"lever arm from the drive: x {rx:+.2f} +- {sx:.2f} m, z {rz:+.2f} +- "
                f"{sz:.2f} m from the CoG")


def estimate_lever_arm(imu: ImuSeries, vehicle=None, config: ModelFilterConfig | None = None,
                       mount=None, start=(0.0, 0.0, 0.0), fine: float = 0.1,
                       longitudinal_acceleration=None, skip: float = 1.0
                       ) -> LeverArmEstimate:
    """Estimate the IMU's lever arm (x and z) from a drive by the model filter's innovations.

    Parameters
    ----------
    imu : the drive's samples (IMU frame).
    vehicle, config, mount : as :class:`ModelEstimator`.
    start : where the search starts (m); its y is kept.
    fine : half-width of the final 3 x 3 grid (m).
    longitudinal_acceleration : as :meth:`ModelEstimator.run`.
    skip : seconds at the start left out (the filter's start-up).

    Returns
    -------
    LeverArmEstimate
    """
    start = np.asarray(start, dtype=float)
    if start.shape != (3,) or not np.all(np.isfinite(start)):
        raise ValueError(f"start must be 3 finite numbers (m); got {start!r}")
    if not (np.isfinite(fine) and fine > 0):
        raise ValueError(f"fine must be > 0 m; got {fine!r}")
    t = np.asarray(imu.t, dtype=float)
    keep = t > t[0] + skip
    memo: dict = {}

    def J(rx, rz):
        key = (round(rx, 9), round(rz, 9))
        if key not in memo:
            res = ModelEstimator(vehicle, config, mount=mount,
                                 position=(rx, start[1], rz)).run(
                imu, longitudinal_acceleration=longitudinal_acceleration)
            memo[key] = float(np.nansum(res.innovation_nis[keep]))
        return memo[key]

    rx, rz = float(start[0]), float(start[2])
    rz = min((start[2] + d for d in COARSE), key=lambda z: J(rx, z))
    rx = min((start[0] + d for d in COARSE), key=lambda x: J(x, rz))
    vals = np.array([J(rx + fine * a, rz + fine * b) for a, b in GRID])
    step = quadratic_minimum(vals)
    nan = float("nan")
    if step is None:
        return LeverArmEstimate((nan, float(start[1]), nan), (nan, nan),
                                np.full((2, 2), nan), False, len(memo))
    u, Hi = step
    # Over-dispersion (QAIC's c-hat): innovations the model does not fully explain (and
    # that are correlated) carry less information than their count says.
    n = max(1, int(np.sum(keep)))
    chat = max(1.0, float(vals[4]) / (3.0 * n))
    cov = 2.0 * chat * Hi * fine ** 2
    return LeverArmEstimate((rx + fine * float(u[0]), float(start[1]), rz + fine * float(u[1])),
                            (float(np.sqrt(cov[0, 0])), float(np.sqrt(cov[1, 1]))), cov, True,
                            len(memo))
