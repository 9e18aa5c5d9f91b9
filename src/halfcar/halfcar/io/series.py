"""Measured series beside the IMU: vehicle speed and GPS fixes, and an IMU series with absent
channels.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from halfcar.sim.imu import ImuSeries


# -- absent channels, speed and GPS -----------------------------------------------------------
def make_imu_series(t, accel, gyro, orientation=None, frame_id: str = "imu_link",
                    meta=None) -> ImuSeries:
    """An :class:`~halfcar.sim.imu.ImuSeries` whose ``accel`` or ``gyro`` may be None (absent).

    An accelerometer-only phone has no angular velocity: the series then holds
    ``gyro is None`` (never NaN, never zeros), and the bag marks every message
    with ``angular_velocity_covariance[0] = -1`` (REP-145 / sensor_msgs "no data").
    """
    meta = {} if meta is None else meta
    if accel is not None and gyro is not None:
        return ImuSeries(t, accel, gyro, orientation, frame_id, meta)
    n = np.asarray(t).shape[0]
    stand_in = np.zeros((n, 3))
    s = ImuSeries(t, stand_in if accel is None else accel, stand_in if gyro is None else gyro,
                  orientation, frame_id, meta)
    if accel is None:
        s.accel = None
    if gyro is None:
        s.gyro = None
    return s


@dataclass
class SpeedSeries:
    """Vehicle speed over ground at times ``t``: ``/speed`` in a bag.

    ``speed`` (m/s) is ``twist.linear.x`` of a ``geometry_msgs/msg/TwistStamped``
    in ``frame_id`` (``base_link``: + forward). ``t`` is in seconds after
    ``meta["time_offset_ns"]``, the same base as the IMU's. Unpacks as
    ``t, v = read_speed(bag)``.
    """

    t: np.ndarray
    speed: np.ndarray
    frame_id: str = "base_link"
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        self.t = np.asarray(self.t, dtype=float)
        self.speed = np.asarray(self.speed, dtype=float)
        if self.t.ndim != 1 or self.speed.shape != self.t.shape:
            raise ValueError(f"SpeedSeries.speed must have shape {self.t.shape}; "
                             f"got {self.speed.shape}")

    def __len__(self):
        return self.t.shape[0]

    def __iter__(self):
        yield self.t
        yield self.speed

    def describe(self) -> str:
        if not len(self):
            return "no samples"
        return (f"{len(self)} samples, {self.t.min():.3f} .. {self.t.max():.3f} s, "
                f"{np.nanmin(self.speed):.2f} .. {np.nanmax(self.speed):.2f} m/s")


@dataclass
class FixSeries:
    """GPS fixes at times ``t``: ``sensor_msgs/msg/NavSatFix`` on ``/fix`` in a bag.

    latitude, longitude : (N,) degrees (WGS 84); altitude : (N,) m, NaN when unknown.
    position_covariance : (N, 9) m^2 (ENU), or None when unknown.
    status : (N,) ``NavSatStatus`` (0 fix, -1 no fix). ``t`` as in :class:`SpeedSeries`.
    """

    t: np.ndarray
    latitude: np.ndarray
    longitude: np.ndarray
    altitude: np.ndarray | None = None
    position_covariance: np.ndarray | None = None
    status: np.ndarray | None = None
    frame_id: str = "gps"
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        self.t = np.asarray(self.t, dtype=float)
        n = self.t.shape[0]
        self.latitude = np.asarray(self.latitude, dtype=float)
        self.longitude = np.asarray(self.longitude, dtype=float)
        self.altitude = (np.full(n, np.nan) if self.altitude is None
                         else np.asarray(self.altitude, dtype=float))
        self.status = (np.zeros(n, np.int8) if self.status is None
                       else np.asarray(self.status, dtype=np.int8))
        for name in ("latitude", "longitude", "altitude", "status"):
            if getattr(self, name).shape != (n,):
                raise ValueError(f"FixSeries.{name} must have shape ({n},)")
        if self.position_covariance is not None:
            self.position_covariance = np.asarray(self.position_covariance, dtype=float)
            if self.position_covariance.shape != (n, 9):
                raise ValueError(f"FixSeries.position_covariance must have shape ({n}, 9)")

    def __len__(self):
        return self.t.shape[0]

    def describe(self) -> str:
        if not len(self):
            return "no fixes"
        return (f"{len(self)} fixes, {self.t.min():.3f} .. {self.t.max():.3f} s, lat "
                f"{np.nanmin(self.latitude):.5f} .. {np.nanmax(self.latitude):.5f}, lon "
                f"{np.nanmin(self.longitude):.5f} .. {np.nanmax(self.longitude):.5f}")
