"""What a body-fixed IMU (or a phone lying in the car) reports, and its container.

Conventions (REP-103 / REP-145, the same as ``sensor_msgs/Imu``):

* body frame: x forward, y left, z up; world frame: z up, gravity ``(0, 0, -g)``;
* ``accel`` is the *specific force* in the IMU frame, so an IMU at rest reads
  ``+g`` on z; ``gyro`` is the angular velocity in rad/s;
* ``orientation`` is the IMU-to-world rotation as a quaternion ``(x, y, z, w)``.

Pitch sign: the model's ``phi`` is positive **nose-up**. A rotation about +y
(y points left) by a positive angle turns x (the nose) *down*, so the REP-103
pitch is ``theta = -phi`` and a gyro on a level mount reads
``gyro_y = -phi'``. At rest a level-mounted IMU reads
``accel = g (sin(phi), 0, cos(phi))``: nose-up gives a positive x reading.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from halfcar.sim.response import Response
from halfcar.vehicle.params import GRAVITY


@dataclass
class ImuSeries:
    """A stream of IMU samples (the in-memory form of a bag's ``sensor_msgs/Imu``).

    Attributes
    ----------
    t : (N,) sample times (s). Raw: not guaranteed sorted or unique.
    accel : (N, 3) specific force (m/s^2).
    gyro : (N, 3) angular velocity (rad/s), or None: the recording has no gyroscope
        (an accelerometer-only phone; REP-145 ``angular_velocity_covariance[0] = -1``).
    orientation : (N, 4) quaternion (x, y, z, w), or None when the sensor gives none.
    frame_id : frame the samples are expressed in.
    """

    t: np.ndarray
    accel: np.ndarray
    gyro: np.ndarray | None
    orientation: np.ndarray | None = None
    frame_id: str = "imu_link"
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        self.t = np.asarray(self.t, dtype=float)
        self.accel = np.asarray(self.accel, dtype=float)
        if self.gyro is not None:  # None: no gyroscope (absent, never zero-filled)
            self.gyro = np.asarray(self.gyro, dtype=float)
        n = self.t.shape[0]
        if self.t.ndim != 1:
            raise ValueError(f"ImuSeries.t must be 1-D; got shape {self.t.shape}")
        for name in ("accel", "gyro"):
            arr = getattr(self, name)
            if arr is None and name == "gyro":
                continue
            if arr.shape != (n, 3):
                raise ValueError(f"ImuSeries.{name} must have shape ({n}, 3); got {arr.shape}")
        if self.orientation is not None:
            self.orientation = np.asarray(self.orientation, dtype=float)
            if self.orientation.shape != (n, 4):
                raise ValueError(
                    f"ImuSeries.orientation must have shape ({n}, 4); got {self.orientation.shape}"
                )

    def __len__(self):
        return self.t.shape[0]

    @property
    def rate(self) -> float:
        """Median sample rate (Hz)."""
        return float(1.0 / np.median(np.diff(self.t))) if len(self) > 1 else float("nan")

    def slice(self, mask_or_index) -> ImuSeries:
        """The samples selected by a mask or index, as a new series (``meta`` copied)."""
        o = None if self.orientation is None else self.orientation[mask_or_index]
        g = None if self.gyro is None else self.gyro[mask_or_index]
        return ImuSeries(self.t[mask_or_index], self.accel[mask_or_index], g, o,
                         self.frame_id, dict(self.meta))


@dataclass(frozen=True)
class ImuMount:
    """Where the IMU sits on the body and how it is turned.

    position : lever arm from the CoG in the body frame (m; x forward, y left, z up).
    rpy : roll, pitch, yaw (rad) of the IMU frame relative to the body frame
        (extrinsic x-y-z, the REP-103 convention), i.e. ``R_body_imu``.
    """

    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def rotation(self) -> Rotation:
        """The mount's rotation from roll, pitch, yaw ``rpy`` (rad, extrinsic xyz)."""
        return Rotation.from_euler("xyz", self.rpy)


@dataclass(frozen=True)
class ImuNoise:
    """Sensor imperfections; all seeded, all optional.

    accel_std, gyro_std : white noise per axis (m/s^2, rad/s).
    accel_bias, gyro_bias : constant offsets per axis.
    jitter_std : standard deviation of timestamp jitter (s).
    drop_probability : chance that a sample is lost.
    """

    accel_std: float = 0.0
    gyro_std: float = 0.0
    accel_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gyro_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)
    jitter_std: float = 0.0
    drop_probability: float = 0.0

    def __post_init__(self):
        for name in ("accel_std", "gyro_std", "jitter_std"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"ImuNoise.{name} must be finite and >= 0; got {v!r}")
        if not 0 <= self.drop_probability < 1:
            raise ValueError(
                f"ImuNoise.drop_probability must be in [0, 1); got {self.drop_probability!r}"
            )


#: A phone in a cup holder at 10 Hz (the paper's MATLAB Mobile set-up).
PHONE_NOISE = ImuNoise(accel_std=0.03, gyro_std=0.003, gyro_bias=(0.002, -0.003, 0.001),
                       jitter_std=0.004)
#: A MEMS IMU at 100-400 Hz.
IMU_NOISE = ImuNoise(accel_std=0.01, gyro_std=0.0005, gyro_bias=(0.0005, -0.0008, 0.0003))


@dataclass
class ImuTruth:
    """Ground truth at the IMU's sample times (before noise)."""

    t: np.ndarray
    pitch: np.ndarray  # paper sign, + nose-up (rad)
    pitch_rate: np.ndarray
    heave_acceleration: np.ndarray  # at the CoG, gravity excluded (m/s^2)
    vertical_acceleration: np.ndarray  # at the IMU's position, gravity excluded
    accel: np.ndarray  # noiseless specific force in the IMU frame
    gyro: np.ndarray

    @property
    def pitch_rep103(self):
        """Pitch (rad) in REP 103 (+ nose-down) = ``-pitch``."""
        return -self.pitch


def body_kinematics(response: Response, longitudinal_acceleration=None):
    """Pitch, pitch rate, pitch acceleration and CoG accelerations of a single response."""
    if response.batch != 1:
        raise ValueError("IMU synthesis takes a single vehicle's response; use .single(i)")
    ax = (np.zeros_like(response.t) if longitudinal_acceleration is None
          else np.broadcast_to(np.asarray(longitudinal_acceleration, float), response.t.shape))
    return {
        "pitch": response.pitch[0],
        "pitch_rate": response.pitch_rate[0],
        "pitch_acceleration": response.pitch_acceleration[0],
        "heave_acceleration": response.heave_acceleration[0],
        "longitudinal_acceleration": ax,
    }


def specific_force(kin: dict, mount: ImuMount, g: float = GRAVITY, *,
                   orientation: bool = True):
    """Noiseless IMU accel, gyro and orientation for kinematics ``kin`` (arrays of N).

    Rigid-body kinematics for planar motion; exact in the pitch angle (no
    small-angle approximation in the rotation). ``orientation=False`` skips the
    quaternion (returned as None) for callers that do not use it (a fit's observation).
    """
    theta = -np.asarray(kin["pitch"], float)  # REP-103 pitch about +y
    w = -np.asarray(kin["pitch_rate"], float)
    a = -np.asarray(kin["pitch_acceleration"], float)
    n = theta.shape[0]
    rx, ry, rz = (float(v) for v in mount.position)
    # planar rigid body: omega = (0, w, 0), alpha = (0, a, 0);
    # alpha x r + omega x (omega x r) in the body frame
    rel_x = a * rz - w * w * rx
    rel_z = -a * rx - w * w * rz
    c, s = np.cos(theta), np.sin(theta)
    # world = R_y(theta) body: (c x + s z, y, -s x + c z)
    a_wx = np.broadcast_to(np.asarray(kin["longitudinal_acceleration"], float), (n,)) \
        + c * rel_x + s * rel_z
    a_wz = np.asarray(kin["heave_acceleration"], float) - s * rel_x + c * rel_z
    f_wz = a_wz + g
    # body = R_y(-theta) world: (c x - s z, y, s x + c z)
    f_body = np.stack([c * a_wx - s * f_wz, np.zeros(n), s * a_wx + c * f_wz], axis=1)
    omega = np.zeros((n, 3))
    omega[:, 1] = w
    level = mount.rpy == (0.0, 0.0, 0.0)
    if level:
        accel, gyro = f_body, omega
    else:
        R_bi = mount.rotation.as_matrix()  # IMU -> body; its transpose maps body -> IMU
        accel, gyro = f_body @ R_bi, omega @ R_bi
    vertical = a_wz
    if not orientation:
        return accel, gyro, None, vertical
    qx, qy, qz, qw = (0.0, 0.0, 0.0, 1.0) if level else mount.rotation.as_quat()
    # orientation R_wb * R_bi as a Hamilton product of (0, sin, 0, cos)(theta / 2) and q_bi
    sh, ch = np.sin(theta / 2), np.cos(theta / 2)
    quat = np.stack([ch * qx + sh * qz, ch * qy + sh * qw, ch * qz - sh * qx,
                     ch * qw - sh * qy], axis=1)
    return accel, gyro, quat, vertical


def synthesize_imu(
    response: Response,
    rate: float = 10.0,
    *,
    mount: ImuMount | None = None,
    noise: ImuNoise | None = None,
    with_orientation: bool = False,
    longitudinal_acceleration=None,
    t_start: float | None = None,
    seed: int | None = 0,
    frame_id: str = "imu_link",
    g: float = GRAVITY,
    sensor=None,
) -> tuple[ImuSeries, ImuTruth]:
    """Sample what an IMU on the body reports during ``response``.

    The response's fine time grid is interpolated (linearly) at the IMU's
    sample times ``t_start + k / rate`` (+ jitter; some samples dropped).
    With a ``sensor`` (:class:`halfcar.sim.sensor_chain.SensorChain`) the specific force
    and rate go through the chip's chain first: low-passed on the fine grid,
    point-sampled at the stamps minus its latency, scaled and biased; the
    orientation lags by its fusion time constant. The truth is the body at the
    stamps, before the chain.

    Returns
    -------
    imu : the noisy samples (what a bag holds).
    truth : noiseless quantities at the same times.
    """
    mount = mount or ImuMount()
    noise = noise or ImuNoise()
    if not (np.isfinite(rate) and rate > 0):
        raise ValueError(f"IMU rate must be > 0 Hz; got {rate!r}")
    rng = np.random.default_rng(seed)
    kin = body_kinematics(response, longitudinal_acceleration)
    t0 = response.t[0] if t_start is None else t_start
    nominal = np.arange(t0, response.t[-1] + 1e-12, 1.0 / rate)
    ts = nominal + (rng.normal(0.0, noise.jitter_std, nominal.shape) if noise.jitter_std else 0.0)
    ts = np.clip(ts, response.t[0], response.t[-1])
    ts = np.sort(ts)  # jitter never reorders a real sensor's own clock
    keep = rng.random(ts.shape) >= noise.drop_probability
    ts = ts[keep]
    sampled = {k: np.interp(ts, response.t, v) for k, v in kin.items()}
    accel, gyro, orientation, vertical = specific_force(sampled, mount, g)
    truth_accel, truth_gyro = accel, gyro
    if sensor is not None and not sensor.ideal:
        from halfcar.sim.sensor_chain import sense

        f_acc, f_gyr, f_q, _ = specific_force(kin, mount, g)
        accel, gyro, orientation = sense(response.t, f_acc, f_gyr, ts, sensor, orientation=f_q)
    acc_n = accel + np.asarray(noise.accel_bias) + rng.normal(0.0, noise.accel_std, accel.shape)
    gyr_n = gyro + np.asarray(noise.gyro_bias) + rng.normal(0.0, noise.gyro_std, gyro.shape)
    imu = ImuSeries(ts, acc_n, gyr_n, orientation if with_orientation else None, frame_id,
                    meta={"rate": rate, "mount": mount, "noise": noise, "sensor": sensor})
    truth = ImuTruth(ts, sampled["pitch"], sampled["pitch_rate"],
                     sampled["heave_acceleration"], vertical, truth_accel, truth_gyro)
    return imu, truth
