"""Simulator ground truth: what the ``/truth/*`` topics carry, from a simulated response.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from halfcar.sim.imu import ImuMount


# -- ground truth -----------------------------------------------------------------------------
@dataclass
class TruthSeries:
    """Simulator ground truth at sample times ``t`` (what the ``/truth/*`` topics carry).

    Attributes
    ----------
    t : (N,) sample times (s).
    pitch, pitch_rate, pitch_acceleration : (N,) the model's pitch, **paper sign**
        (+ nose-up, rad, rad/s, rad/s^2); the bag holds REP-103 ``-pitch``.
    heave_velocity, heave_acceleration : (N,) at the CoG, + up (m/s, m/s^2, no gravity).
    travel, travel_rate : (N, 2) front/rear suspension travel about static (m, + extended)
        and its rate (m/s).
    imu_acceleration : (N, 3) world-frame acceleration of the IMU point without
        gravity, or None (bags recorded from the node do not carry it).
    """

    t: np.ndarray
    pitch: np.ndarray
    pitch_rate: np.ndarray
    pitch_acceleration: np.ndarray
    heave_velocity: np.ndarray
    heave_acceleration: np.ndarray
    travel: np.ndarray
    travel_rate: np.ndarray
    imu_acceleration: np.ndarray | None = None
    frame_id: str = "base_link"
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        self.t = np.asarray(self.t, dtype=float)
        n = self.t.shape[0]
        shapes = {"pitch": (n,), "pitch_rate": (n,), "pitch_acceleration": (n,),
                  "heave_velocity": (n,), "heave_acceleration": (n,), "travel": (n, 2),
                  "travel_rate": (n, 2), "imu_acceleration": (n, 3)}
        for name, shape in shapes.items():
            v = getattr(self, name)
            if v is None and name == "imu_acceleration":
                continue
            arr = np.asarray(v, dtype=float)
            if arr.shape != shape:
                raise ValueError(f"TruthSeries.{name} must have shape {shape}; got {arr.shape}")
            setattr(self, name, arr)

    def __len__(self):
        return self.t.shape[0]

    @property
    def pitch_rep103(self):
        """REP-103 pitch (rotation about +y, + nose-down), rad."""
        return -self.pitch

    @property
    def vertical_acceleration(self):
        """Vertical acceleration at the IMU (m/s^2, no gravity); at the CoG if unknown."""
        if self.imu_acceleration is None:
            return self.heave_acceleration
        return self.imu_acceleration[:, 2]

    def to_frame(self):
        """A pandas DataFrame with labelled SI columns (for CSV beside a bag)."""
        import pandas as pd

        cols = {
            "t_s": self.t,
            "pitch_rad": self.pitch, "pitch_rate_rad_s": self.pitch_rate,
            "pitch_acc_rad_s2": self.pitch_acceleration,
            "pitch_rep103_rad": self.pitch_rep103,
            "heave_velocity_m_s": self.heave_velocity,
            "heave_acc_m_s2": self.heave_acceleration,
            "travel_front_m": self.travel[:, 0], "travel_rear_m": self.travel[:, 1],
            "travel_rate_front_m_s": self.travel_rate[:, 0],
            "travel_rate_rear_m_s": self.travel_rate[:, 1],
        }
        if self.imu_acceleration is not None:
            cols.update({f"imu_acc_{a}_m_s2": self.imu_acceleration[:, k]
                         for k, a in enumerate("xyz")})
        return pd.DataFrame(cols)


def truth_from_response(response, t, mount: ImuMount | None = None,
                        longitudinal_acceleration=None) -> TruthSeries:
    """Ground truth of a single simulated ``response`` at times ``t`` for an IMU on ``mount``.

    Linear interpolation of the response's fine grid, the same as
    :func:`halfcar.sim.imu.synthesize_imu` uses for the samples.
    """
    from scipy.spatial.transform import Rotation

    from halfcar.sim.imu import body_kinematics, specific_force
    from halfcar.vehicle.params import GRAVITY

    mount = mount or ImuMount()
    t = np.asarray(t, dtype=float)
    kin = body_kinematics(response, longitudinal_acceleration)
    s = {k: np.interp(t, response.t, v) for k, v in kin.items()}
    accel, _, orientation, _ = specific_force(s, mount)
    a_imu = Rotation.from_quat(orientation).apply(accel) - np.array([0.0, 0.0, GRAVITY])

    def at(y):
        return np.interp(t, response.t, y)

    p = response.params.arrays(1)
    lf, lr = float(p["lf"][0]), float(p["lr"][0])
    st = response.states[0]
    tr = response.travel[0]
    rate_f = st[:, 6] + lf * st[:, 7] - st[:, 4]
    rate_r = st[:, 6] - lr * st[:, 7] - st[:, 5]
    return TruthSeries(t, s["pitch"], s["pitch_rate"], s["pitch_acceleration"],
                       at(response.heave_velocity[0]), s["heave_acceleration"],
                       np.stack([at(tr[:, 0]), at(tr[:, 1])], 1),
                       np.stack([at(rate_f), at(rate_r)], 1), a_imu)
