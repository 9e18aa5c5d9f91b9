"""Independently generated drives for the estimator's tests and bench (tests/indep).

One drive = the independent car (:mod:`indep.car`, its own integrator) over the bump, the
independent phone chain (:mod:`indep.sensor`), and then what a user's phone holder adds: a
rotation of the phone in the car (any axes, applied to the samples here). The truth is the
*body's* REP-103 pitch about its attitude at rest, ``-(phi - pitch_rest)``, at the sampling
instants -- the quantity a user wants, whatever the mount.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parent))

from indep.car import Car, integrate  # noqa: E402
from indep.effects import Bump, Effects  # noqa: E402
from indep.sensor import CHAINS, SensorChain, measure  # noqa: E402


@dataclass
class Drive:
    """A drive's phone samples (``t, accel, gyro``: IMU frame), the truth and what a user knows.

    ``pitch`` is the body's true REP-103 pitch at ``t`` (rad); ``speed`` the true speed at
    ``t`` (m/s, what a GPS gives); ``mount`` the true ``R_vehicle_imu`` (scipy Rotation).
    """

    name: str
    t: np.ndarray
    accel: np.ndarray
    gyro: np.ndarray
    pitch: np.ndarray
    speed: np.ndarray
    ax: np.ndarray
    mount: Rotation
    car: Car
    effects: Effects
    rate: float
    t_bump: float
    meta: dict = field(default_factory=dict)

    def imu(self):
        from halfcar.sim.imu import ImuSeries

        return ImuSeries(self.t, self.accel, self.gyro)


def chain_at(rate: float) -> SensorChain:
    """The independent phone chain nearest ``rate`` (10, 100 Hz) or a 400 Hz IMU."""
    if rate <= 10:
        return CHAINS["phone10_lpf20"]
    if rate <= 100:
        return CHAINS["phone100_lpf40"]
    return SensorChain("imu400", 400.0, cutoff=100.0, jitter=0.0001, drop=0.0,
                       accel_noise=0.01, gyro_noise=0.0005, fusion_lag=None)


def make_drive(name: str = "nominal", *, rate: float = 10.0, seed: int = 0,
               effects: Effects | None = None, car: Car | None = None,
               mount_rpy=(0.0, 0.0, 0.0), speed: float = 4.57 / 3.6, t_bump: float = 4.0,
               tail: float = 5.0, shift_at: float | None = None,
               shift_rpy=(0.0, 0.0, 0.0)) -> Drive:
    """Simulate one drive. ``mount_rpy`` (rad, extrinsic xyz as ``ImuMount.rpy``) is how the
    phone lies in the car; ``shift_at`` / ``shift_rpy``: the holder turns by that much more at
    that time (a mount that shifts mid-drive)."""
    car = car or Car()
    fx = effects or Effects()
    duration = t_bump + (0.4 + car.wheelbase) / speed + tail
    motion = integrate(car, fx, Bump(), speed=speed, t_bump=t_bump, duration=duration,
                       rtol=1e-8, atol=1e-10)
    s = measure(motion, fx, chain_at(rate), seed=seed)
    inst = s.truth["instants"]
    R = Rotation.from_euler("xyz", mount_rpy)
    # The samples are the vehicle-frame (indep's, tilt about y included) values; the phone
    # turned by R in the car reads R^T of them.
    acc, gyr = R.inv().apply(s.accel), R.inv().apply(s.gyro)
    if shift_at is not None:
        late = inst >= shift_at
        R2 = Rotation.from_euler("xyz", shift_rpy) * R
        acc[late] = R2.inv().apply(s.accel[late])
        gyr[late] = R2.inv().apply(s.gyro[late])
    phi = np.interp(inst, motion.t, motion.q[3]) - motion.pitch_rest
    v0 = motion.meta["v0"]
    sp = np.maximum(v0 - fx.decel * inst, 0.0)
    ax = np.interp(inst, motion.t, motion.ax)
    return Drive(name, s.stamps, acc, gyr, -phi, sp, ax, R, car, fx, chain_at(rate).rate,
                 t_bump, {"motion": motion})


def vehicle_of(car: Car):
    """The project's :class:`~halfcar.vehicle.params.VehicleParams` for an independent car."""
    from halfcar.vehicle.params import VehicleParams

    return VehicleParams(**{k: getattr(car, k) for k in ("m1", "m2", "m3", "I3", "kfs", "krs",
                                                           "kft", "krt", "bf", "br", "lf",
                                                           "lr")})


def rms_deg(est, truth, mask=None) -> float:
    """RMS of ``est - truth`` (rad) in degrees over ``mask``."""
    e = np.asarray(est) - np.asarray(truth)
    if mask is not None:
        e = e[mask]
    return float(np.degrees(np.sqrt(np.mean(e ** 2))))
