"""Simulation with physical effects (the model-vs-measurement loop's model).

Contract used by calibration, comparison and diagnosis:

* :func:`simulate_effects` returns a :class:`halfcar.response.Response` like
  :func:`halfcar.solver.simulate`; with no effect it *is* the linear solver.
* :func:`observe` turns a response into what the measurement sees at times ``t``:
  body pitch, vertical acceleration at the sensor, and raw IMU channels.

This file starts as the linear-only version; the effect library fills in the
nonlinear integration.
"""

from __future__ import annotations

import numpy as np

from .imu import ImuMount, body_kinematics, specific_force
from .params import VehicleParams
from .response import Response
from .road import Road
from .solver import DEFAULT_SPEED, simulate


def simulate_effects(
    params: VehicleParams,
    road: Road,
    speed: float = DEFAULT_SPEED,
    effects=(),
    *,
    duration: float | None = None,
    rate: float = 1000.0,
    x0: float | None = None,
) -> Response:
    """Simulate with ``effects`` (a sequence of :class:`halfcar.effects.Effect`)."""
    if effects:
        raise NotImplementedError("nonlinear effects are not implemented yet")
    return simulate(params, road, speed, duration=duration, rate=rate, x0=x0)


def observe(response: Response, t, effects=(), mount: ImuMount | None = None) -> dict:
    """What the sensor sees at times ``t`` (s, on the response's clock).

    Returns a dict of arrays: ``pitch`` (rad, paper sign), ``pitch_rate``,
    ``vertical_acceleration`` (m/s^2 at the sensor, gravity excluded),
    ``heave_acceleration`` (at the CoG), ``accel`` and ``gyro`` (N, 3) in the
    IMU frame.
    """
    mount = mount or ImuMount()
    t = np.asarray(t, dtype=float)
    kin = body_kinematics(response)
    sampled = {k: np.interp(t, response.t, v) for k, v in kin.items()}
    accel, gyro, _, vertical = specific_force(sampled, mount)
    return {
        "pitch": sampled["pitch"],
        "pitch_rate": sampled["pitch_rate"],
        "heave_acceleration": sampled["heave_acceleration"],
        "vertical_acceleration": vertical,
        "accel": accel,
        "gyro": gyro,
    }
