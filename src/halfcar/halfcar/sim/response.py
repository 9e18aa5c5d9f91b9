"""Simulated response of the half-car model and the quantities users ask for.

All series are about static equilibrium (the paper's convention); the static
sag is :meth:`halfcar.vehicle.params.VehicleParams.static_equilibrium`. Arrays carry a
leading batch axis ``B`` (1 for a single vehicle); :meth:`Response.single`
drops it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from halfcar.common.blas import _single_threaded_blas
from halfcar.vehicle.model import state_space
from halfcar.vehicle.params import VehicleParams


def peak(y: np.ndarray, axis: int = -1) -> np.ndarray:
    """Largest absolute value along ``axis``."""
    return np.max(np.abs(y), axis=axis)


def rms(y: np.ndarray, axis: int = -1) -> np.ndarray:
    """Root mean square along ``axis``."""
    return np.sqrt(np.mean(np.square(y), axis=axis))


@dataclass
class Response:
    """States and derived outputs of one simulation call.

    Attributes
    ----------
    t : (N,) time (s).
    states : (B, N, 8) ``[x1, x2, x3, phi, x1', x2', x3', phi']`` (m, rad, m/s, rad/s).
    u : (B, N, 2) road height under the front and rear tyre (m).
    params : the vehicle(s).
    speed : m/s (None when the input was given directly).
    """

    t: np.ndarray
    states: np.ndarray
    u: np.ndarray
    params: VehicleParams
    speed: float | None = None
    front_position: np.ndarray | None = None
    road: object | None = None
    _sdot: np.ndarray | None = field(default=None, repr=False)

    # -- raw kinematics ----------------------------------------------------------------
    @property
    def batch(self) -> int:
        return self.states.shape[0]

    @property
    def state_derivative(self) -> np.ndarray:
        """(B, N, 8) ``s' = A s + B u``."""
        if self._sdot is None:
            with _single_threaded_blas():
                A, Bm = state_space(self.params)
                self._sdot = (self.states @ np.swapaxes(A, 1, 2)
                              + self.u @ np.swapaxes(Bm, 1, 2))
        return self._sdot

    @property
    def x1(self):
        return self.states[..., 0]

    @property
    def x2(self):
        return self.states[..., 1]

    @property
    def heave(self):
        """Body heave at the CoG (m, + up)."""
        return self.states[..., 2]

    @property
    def pitch(self):
        """Body pitch (rad), paper sign: + nose-up. REP-103 pitch is ``-pitch``."""
        return self.states[..., 3]

    @property
    def pitch_rate(self):
        return self.states[..., 7]

    @property
    def pitch_acceleration(self):
        return self.state_derivative[..., 7]

    @property
    def heave_velocity(self):
        return self.states[..., 6]

    @property
    def heave_acceleration(self):
        """Body vertical acceleration at the CoG (m/s^2), gravity excluded."""
        return self.state_derivative[..., 6]

    @property
    def body_acceleration(self):
        """Alias of :attr:`heave_acceleration` (the paper's "vertical acceleration")."""
        return self.heave_acceleration

    def acceleration_at(self, x: float) -> np.ndarray:
        """Vertical acceleration of the body point ``x`` m ahead of the CoG (small angles)."""
        return self.heave_acceleration + x * self.pitch_acceleration

    # -- suspension and tyres ----------------------------------------------------------
    @property
    def travel(self) -> np.ndarray:
        """(B, N, 2) suspension extension front/rear about static (m, + extended)."""
        p = self.params.arrays(self.batch)
        lf, lr = p["lf"][:, None], p["lr"][:, None]
        front = self.heave + lf * self.pitch - self.x1
        rear = self.heave - lr * self.pitch - self.x2
        return np.stack([front, rear], axis=-1)

    @property
    def tyre_force(self) -> np.ndarray:
        """(B, N, 2) dynamic tyre force front/rear (N, + extra compression)."""
        p = self.params.arrays(self.batch)
        kt = np.stack([p["kft"], p["krt"]], axis=-1)[:, None, :]
        return kt * (self.u - self.states[..., :2])

    def static_tyre_load(self) -> np.ndarray:
        """(B, 2) static tyre loads front/rear (N)."""
        from halfcar.vehicle.params import GRAVITY

        p = self.params.arrays(self.batch)
        L = p["lf"] + p["lr"]
        front = (p["m3"] * p["lr"] / L + p["m1"]) * GRAVITY
        rear = (p["m3"] * p["lf"] / L + p["m2"]) * GRAVITY
        return np.stack([front, rear], axis=-1)

    # -- summaries ---------------------------------------------------------------------
    def summary(self) -> dict[str, np.ndarray]:
        """Peak and RMS of the headline outputs, each of shape (B,)."""
        travel, tyre = self.travel, self.tyre_force
        return {
            "peak_pitch": peak(self.pitch),
            "rms_pitch": rms(self.pitch),
            "peak_acceleration": peak(self.heave_acceleration),
            "rms_acceleration": rms(self.heave_acceleration),
            "peak_pitch_acceleration": peak(self.pitch_acceleration),
            "peak_travel_front": peak(travel[..., 0]),
            "peak_travel_rear": peak(travel[..., 1]),
            "peak_tyre_force_front": peak(tyre[..., 0]),
            "peak_tyre_force_rear": peak(tyre[..., 1]),
        }

    def single(self, i: int = 0) -> Response:
        """The i-th vehicle's response (batch of one)."""
        p = self.params if self.params.batch_size is None else self.params.unbatch(i)
        return Response(self.t, self.states[i:i + 1], self.u[i:i + 1], p, self.speed,
                        self.front_position, self.road)
