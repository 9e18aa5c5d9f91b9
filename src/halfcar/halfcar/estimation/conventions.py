"""Sensor sign conventions and the gravity-sign check.

The estimator works in REP-103 / REP-145 terms: ``accel`` is the *specific force*
in m/s^2 (an accelerometer at rest reads ``+g`` along the axis pointing up),
``gyro`` is the right-handed angular velocity in rad/s.

Phones differ:

* ``"rep103"`` (also Android ``Sensor.TYPE_ACCELEROMETER``, MATLAB Mobile on
  Android, Sensor Logger's "uncalibrated"/"raw" accelerometer): specific force
  in m/s^2, ``+9.81`` on z when the phone lies face up. Nothing to do.
* ``"ios"`` (CoreMotion ``CMAccelerometerData`` and ``gravity + userAcceleration``):
  acceleration in units of g with the *opposite* sign, ``-1`` on z face up.
  Converted with ``f = -g * a``. CoreMotion's ``rotationRate`` is right-handed
  rad/s like Android's, so gyro data pass through unchanged.

The importers convert to ``"rep103"`` before writing bags; :func:`check_gravity_sign`
catches data that slipped through unconverted.
"""

from __future__ import annotations

import numpy as np

from halfcar.vehicle.params import GRAVITY

CONVENTIONS = ("rep103", "ios")


def to_rep103(accel, gyro, convention: str = "rep103", g: float = GRAVITY):
    """Convert accelerometer and gyro samples of ``convention`` to REP-103 units and signs.

    Parameters
    ----------
    accel, gyro : array_like (..., 3)
    convention : one of :data:`CONVENTIONS`.
    g : the g unit used by ``"ios"`` (m/s^2).

    Returns
    -------
    accel, gyro : float arrays, specific force (m/s^2) and rad/s.
    """
    if convention not in CONVENTIONS:
        raise ValueError(f"convention must be one of {CONVENTIONS}; got {convention!r}")
    accel = np.asarray(accel, dtype=float)
    gyro = np.asarray(gyro, dtype=float)
    if convention == "ios":
        accel = -g * accel
    return accel, gyro


def still_mask(accel, gyro, *, gyro_threshold: float = 0.05,
               relative_tolerance: float = 0.05) -> np.ndarray:
    """Samples that look like rest or steady level driving.

    A sample is still when ``|gyro| < gyro_threshold`` (rad/s) and ``|accel|``
    is within ``relative_tolerance`` of the median magnitude (so the test works
    whatever unit the accelerometer uses).
    """
    accel = np.asarray(accel, dtype=float)
    gyro = np.asarray(gyro, dtype=float)
    finite = np.all(np.isfinite(accel), axis=-1) & np.all(np.isfinite(gyro), axis=-1)
    mag = np.linalg.norm(np.where(finite[..., None], accel, 0.0), axis=-1)
    ref = np.median(mag[finite]) if np.any(finite) else 1.0
    rot = np.linalg.norm(np.where(finite[..., None], gyro, np.inf), axis=-1)
    return finite & (rot < gyro_threshold) & (np.abs(mag - ref) < relative_tolerance * ref)


def detect_gravity_sign(accel, gyro=None, *, axis: int = 2, g: float = GRAVITY) -> int:
    """Sign of gravity's reading on ``axis`` at rest: ``+1`` for REP-103, ``-1`` for the opposite.

    ``accel`` may be an (N, 3) array or an :class:`~halfcar.sim.imu.ImuSeries`. Uses the
    still samples (all finite samples when ``gyro`` is None or no sample is still)
    and the median reading on ``axis``. :func:`check_gravity_sign` raises instead.

    Raises
    ------
    ValueError
        If there is no finite sample, if the magnitude is nowhere near ``g``
        (e.g. the data are in units of g), or if ``axis`` carries too little of
        gravity to tell (the phone stands on its edge: pick another axis).
    """
    if hasattr(accel, "accel") and hasattr(accel, "gyro"):  # an ImuSeries
        accel, gyro = accel.accel, accel.gyro if gyro is None else gyro
    accel = np.asarray(accel, dtype=float)
    if accel.ndim != 2 or accel.shape[1] != 3:
        raise ValueError(f"accel must have shape (N, 3); got {accel.shape}")
    finite = np.all(np.isfinite(accel), axis=1)
    if not np.any(finite):
        raise ValueError("accel has no finite sample; cannot detect the gravity sign")
    mask = finite
    if gyro is not None:
        still = still_mask(accel, gyro)
        if np.count_nonzero(still) >= 3:
            mask = still
    mag = float(np.median(np.linalg.norm(accel[mask], axis=1)))
    if not 0.5 * g < mag < 1.5 * g:
        hint = " (it looks like units of g: use convention='ios' or multiply by g)" \
            if 0.5 < mag < 1.5 else ""
        raise ValueError(
            f"accelerometer magnitude at rest is {mag:.3g}, expected about {g:.3f} m/s^2{hint}")
    reading = float(np.median(accel[mask, axis]))
    if abs(reading) < 0.5 * mag:
        raise ValueError(
            f"accel axis {axis} reads {reading:.3g} m/s^2 at rest, too little of gravity "
            f"({mag:.3g}) to tell its sign; choose the axis that points most nearly up")
    return 1 if reading > 0 else -1


def check_gravity_sign(accel, gyro=None, *, axis: int = 2, g: float = GRAVITY) -> None:
    """Raise a clear error unless ``axis`` reads ``+g`` at rest (the REP-103 convention).

    ``accel`` may be an (N, 3) array or an :class:`~halfcar.sim.imu.ImuSeries`.
    """
    if hasattr(accel, "accel") and hasattr(accel, "gyro"):
        accel, gyro = accel.accel, accel.gyro if gyro is None else gyro
    if detect_gravity_sign(accel, gyro, axis=axis, g=g) < 0:
        accel = np.asarray(accel, dtype=float)
        reading = float(np.nanmedian(accel[:, axis]))
        raise ValueError(
            f"accel axis {'xyz'[axis]} reads {reading:.3g} m/s^2 at rest; REP-103 expects "
            f"+{g:.2f} (specific force, an accelerometer at rest reads +g upward). The data "
            "use the opposite sign (e.g. iOS CoreMotion): convert them (convention='ios' "
            "for g units, or negate accel) before estimating")
