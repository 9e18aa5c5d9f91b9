"""Online fusion of a body-fixed IMU into body pitch, roll, pitch rate and vertical acceleration.

The filter is an extended Kalman filter on eight states in the *vehicle* frame
(REP-103: x forward, y left, z up; the IMU's mount rotation is applied first)::

    x = [roll, pitch, w_x, w_y, a_x, a_y, b_x, b_y]

``roll``/``pitch`` are the REP-103 Euler angles (``R_world_vehicle = Rz Ry Rx``;
pitch about +y, positive **nose-down**), ``w`` the body angular rates about x
and y, ``a`` their derivatives and ``b`` the gyroscope biases. The rates follow a
white-jerk model, so at 10 Hz the filter integrates the gyro with a
second-order (constant angular acceleration) step rather than a rectangle or
trapezoid. The gyroscope is a *measurement* of ``w + b``; the accelerometer's
direction is a measurement of the tilt; the phone's own orientation, when a
sample carries one, is a further tilt measurement.

Why the accelerometer direction, not the vector: the heave acceleration of a
car over a bump is vertical, so it changes ``|a|`` but not the direction of the
specific force. Longitudinal acceleration (braking) tilts the direction by
``atan(a_x / g)``; it is removed when the speed (or its derivative) is given,
and otherwise caught by de-weighting: the tilt measurement noise grows with
``| |a| - g |`` and with the normalised innovation (a robust, Huber-like gate).

``vertical_acceleration`` is the world-z acceleration of the *sensor point*,
gravity removed: ``up . f - g`` with ``up`` the world z axis seen in the
vehicle frame. It is what :attr:`halfcar.sim.imu.ImuTruth.vertical_acceleration` holds.

Everything is O(1) per sample (8x8 matrices); nothing grows with time.
"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass, field, fields
from enum import IntFlag

import numpy as np
from scipy.spatial.transform import Rotation

from halfcar.estimation.conventions import CONVENTIONS, to_rep103
from halfcar.sim.imu import ImuMount, ImuSeries
from halfcar.vehicle.params import GRAVITY

log = logging.getLogger("halfcar.estimation")

ROLL, PITCH, WX, WY, AX, AY, BX, BY = range(8)
N_STATES = 8
_H_GYRO = np.zeros((2, N_STATES))
_H_GYRO[0, WX] = _H_GYRO[0, BX] = _H_GYRO[1, WY] = _H_GYRO[1, BY] = 1.0
_I8 = np.eye(N_STATES)
_GAP_MAP = np.diag([1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0])  # the mean map of a gap
_H_RATE = np.zeros((2, N_STATES))
_H_RATE[0, WX] = _H_RATE[1, WY] = 1.0


class Flags(IntFlag):
    """What happened at one update (bit flags, combine with ``|``)."""

    NONE = 0
    INITIALIZING = 1  #: the filter has seen less than ``config.warmup`` s of data
    ACCEL_DEWEIGHTED = 2  #: the tilt measurement noise was inflated (|a| != g or innovation)
    GAP = 4  #: the time step exceeded ``config.max_dt``; covariance inflated
    CLOCK_RESET = 8  #: time jumped back beyond ``config.clock_reset``; time base re-anchored
    REJECTED = 16  #: this sample was not used (non-finite, duplicate or out of order)
    ORIENTATION_USED = 32  #: the sample's orientation quaternion was fused
    STANDSTILL = 64  #: speed ~ 0: zero-rate pseudo-measurement applied
    TILT_RESET = 128  #: accelerometer disagreed for too long; tilt re-initialised from it
    ACCEL_REJECTED = 256  #: the tilt measurement was an outlier beyond ``config.reject_gate``
    ROAD_FEATURE = 512  #: model filter: the innovation called for the feature-level road noise
    REAR_ROAD = 1024  #: model filter: the front road of a wheelbase ago measured the rear road
    MODEL_DISAGREES = 2048  #: checked filter: the model does not explain the data (NIS)
    FALLBACK = 4096  #: checked filter: this output is the kinematic filter's
    TILTED = 8192  #: checked filter: a static pitch > ``tilt_limit`` (grade or unlevelled mount)
    MOUNT_SHIFT = 16384  #: checked filter: the mount moved; re-levelled, filters restarted


# Plain-int copies of the flags for the per-sample path (IntFlag arithmetic costs ~1 us
# per operation; the Estimate gets a Flags at the end).
_I_NONE = 0
_I_INITIALIZING, _I_ACCEL_DEWEIGHTED, _I_GAP, _I_CLOCK_RESET = 1, 2, 4, 8
_I_ORIENTATION_USED, _I_STANDSTILL, _I_TILT_RESET, _I_ACCEL_REJECTED = 32, 64, 128, 256


class _CheckedConfig:
    """What both filters' configs share: every number finite and >= 0, the names in
    ``_POSITIVE`` > 0, the ``_FLAGS`` bools, ``_VECTORS`` 3 finite numbers; errors name the
    field and the value. :meth:`for_imu` gives MEMS-IMU noise defaults."""

    _POSITIVE: tuple = ()
    _FLAGS: tuple = ()
    _VECTORS: tuple = ()

    def __post_init__(self):
        name = type(self).__name__
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in self._VECTORS:
                if len(v) != 3 or not all(np.isfinite(c) for c in v):
                    raise ValueError(f"{name}.{f.name} must be 3 finite numbers; got {v!r}")
            elif f.name in self._FLAGS:
                if not isinstance(v, bool):
                    raise ValueError(f"{name}.{f.name} must be a bool; got {v!r}")
            elif (isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v)
                  or v < 0):
                raise ValueError(f"{name}.{f.name} must be finite and >= 0; got {v!r}")
        for n in self._POSITIVE:
            if getattr(self, n) <= 0:
                raise ValueError(f"{name}.{n} must be > 0; got {getattr(self, n)!r}")

    @classmethod
    def for_imu(cls, **overrides):
        """Defaults for a MEMS IMU at 100-400 Hz (lower noise than a phone)."""
        return cls(**{"gyro_std": 0.0005, "accel_std": 0.01, **overrides})


@dataclass(frozen=True)
class EstimatorConfig(_CheckedConfig):
    """Noise model and robustness settings (SI units). Defaults suit a phone at 10 Hz.

    Attributes
    ----------
    gyro_std : white noise of one gyro sample (rad/s).
    accel_std : white noise of one accelerometer sample (m/s^2).
    jerk_psd : power spectral density of the angular jerk driving the rate model
        (rad^2/s^5). Larger follows faster motion, smaller averages more noise.
    bias_psd : random-walk PSD of the gyro bias ((rad/s)^2/s).
    bias_std0 : prior standard deviation of the gyro bias (rad/s).
    unmodelled_accel_std : horizontal acceleration the filter does not know about
        in steady driving (m/s^2); enters the tilt noise as ``std / |a|``.
    magnitude_gain : extra horizontal-acceleration std per unit of ``| |a| - g |``.
    gate : innovation gate (Mahalanobis distance, 2 dof) above which the tilt
        measurement noise is inflated so the normalised innovation equals ``gate``.
    reject_gate : beyond this Mahalanobis distance the tilt measurement is dropped
        altogether (braking: the gyro carries the attitude).
    reject_after : seconds of continuous gating after which the tilt is
        re-initialised from the accelerometer (the phone was moved).
    orientation_std : noise of the tilt read from the sample's orientation (rad).
    standstill_rate_std : noise of the zero-rate pseudo-measurement at standstill (rad/s).
    standstill_speed : speeds below this count as standstill (m/s).
    standstill_settle : the zero-rate measurement starts this long after the speed fell
        below ``standstill_speed`` (s; at once if the filter started standing): a car that
        has just stopped still rocks on its springs (the release of the braking pitch, a
        1-2 Hz mode that takes a second or two to die out), and zero rates then put the
        rocking into the gyro bias (0.19 deg after a 1 m/s^2 stop at 100 Hz).
    speed_filter_tau : time constant smoothing the speed derivative (s).
    lever_arm : IMU position relative to the point whose tilt is wanted, in the
        vehicle frame (m). Removes the tangential/centripetal terms from the tilt
        reference; ``vertical_acceleration`` stays that of the sensor point.
    max_dt : steps longer than this are gaps: rates reset, angle covariance inflated (s).
    gap_angle_psd : angle random-walk PSD across a gap (rad^2/s).
    clock_reset : a backward time step larger than this re-anchors the clock (s);
        smaller ones are skipped as out of order.
    min_dt : steps shorter than this count as part of a burst (s).
    warmup : seconds flagged INITIALIZING after the first sample.
    g : gravity (m/s^2).
    """

    gyro_std: float = 0.003
    accel_std: float = 0.03
    jerk_psd: float = 3.0
    bias_psd: float = 1e-9
    bias_std0: float = 0.01
    unmodelled_accel_std: float = 0.0
    magnitude_gain: float = 0.01
    gate: float = 4.0
    reject_gate: float = 12.0
    reject_after: float = 10.0
    orientation_std: float = 0.003
    standstill_rate_std: float = 0.002
    standstill_speed: float = 0.01
    standstill_settle: float = 2.0
    speed_filter_tau: float = 0.05
    lever_arm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    max_dt: float = 0.5
    gap_angle_psd: float = 1e-3
    clock_reset: float = 1.0
    min_dt: float = 1e-4
    warmup: float = 1.0
    g: float = GRAVITY

    _POSITIVE = ("gyro_std", "accel_std", "jerk_psd", "gate", "max_dt", "g", "orientation_std",
                 "standstill_rate_std")
    _VECTORS = ("lever_arm",)


@dataclass
class Estimate:
    """One estimator output.

    ``pitch`` is REP-103 (about +y, **positive nose-down**), as is ``pitch_rate``
    (the bias-corrected body rate about y). The paper's sign (+ nose-up) is
    :attr:`pitch_nose_up`. Angles in rad, rates in rad/s, acceleration in m/s^2;
    ``*_var`` are variances in the squared units.
    """

    t: float
    roll: float
    pitch: float
    pitch_rate: float
    vertical_acceleration: float
    roll_var: float
    pitch_var: float
    pitch_rate_var: float
    vertical_acceleration_var: float
    yaw: float = 0.0
    roll_rate: float = 0.0
    yaw_rate: float = 0.0
    pitch_acceleration: float = 0.0
    pitch_acceleration_var: float = 0.0
    gyro_bias: tuple[float, float] = (0.0, 0.0)
    flags: Flags = Flags.NONE

    @property
    def pitch_rep103(self) -> float:
        """Pitch (rad) in REP 103 (+ nose-down): the stored ``pitch`` itself."""
        return self.pitch

    @property
    def pitch_nose_up(self) -> float:
        """The paper's ``phi`` (+ nose-up) = ``-pitch``."""
        return -self.pitch

    @property
    def pitch_rate_nose_up(self) -> float:
        """Pitch rate (rad/s, + nose-up) = ``-pitch_rate``."""
        return -self.pitch_rate

    @property
    def quaternion(self) -> np.ndarray:
        """Vehicle-to-world orientation ``(x, y, z, w)``; yaw is the integrated gyro (drifts)."""
        return Rotation.from_euler("ZYX", [self.yaw, self.pitch, self.roll]).as_quat()


@dataclass
class EstimatorStats:
    """Counters over the estimator's lifetime (what the diagnostics report)."""

    samples: int = 0
    accepted: int = 0
    nonfinite: int = 0
    duplicate: int = 0
    out_of_order: int = 0
    clock_resets: int = 0
    gaps: int = 0
    burst: int = 0
    accel_deweighted: int = 0
    accel_rejected: int = 0
    tilt_resets: int = 0
    orientation_used: int = 0
    orientation_rejected: int = 0
    max_dt: float = 0.0
    road_features: int = 0

    @property
    def rejected(self) -> int:
        """Samples rejected: non-finite, duplicate or out of order."""
        return self.nonfinite + self.duplicate + self.out_of_order

    def as_dict(self) -> dict:
        """The counters as a dict, with ``rejected`` added."""
        d = asdict(self)
        d["rejected"] = self.rejected
        return d


@dataclass
class EstimateSeries:
    """:meth:`PitchEstimator.run` output: one row per input sample (arrays of N)."""

    t: np.ndarray
    roll: np.ndarray
    pitch: np.ndarray
    pitch_rate: np.ndarray
    vertical_acceleration: np.ndarray
    roll_var: np.ndarray
    pitch_var: np.ndarray
    pitch_rate_var: np.ndarray
    vertical_acceleration_var: np.ndarray
    gyro_bias: np.ndarray  # (N, 2)
    flags: np.ndarray  # (N,) int
    stats: dict = field(default_factory=dict)

    @property
    def accepted(self) -> np.ndarray:
        """Rows whose input sample was used."""
        return (self.flags & Flags.REJECTED) == 0

    @property
    def pitch_nose_up(self) -> np.ndarray:
        """The paper's ``phi`` (rad, + nose-up) = ``-pitch``."""
        return -self.pitch

    @property
    def pitch_rate_nose_up(self) -> np.ndarray:
        """Pitch rate (rad/s, + nose-up) = ``-pitch_rate``."""
        return -self.pitch_rate


def tilt_from_gravity(f) -> tuple[float, float]:
    """REP-103 roll and pitch of a frame whose ``f`` (specific force at rest, any scale) is up."""
    fx, fy, fz = float(f[0]), float(f[1]), float(f[2])
    return math.atan2(fy, fz), math.atan2(-fx, math.hypot(fy, fz))


def up_vector(roll, pitch) -> np.ndarray:
    """World +z expressed in the vehicle frame for REP-103 ``roll``, ``pitch`` (vectorised)."""
    roll = np.asarray(roll, dtype=float)
    pitch = np.asarray(pitch, dtype=float)
    cp = np.cos(pitch)
    return np.stack([-np.sin(pitch), np.sin(roll) * cp, np.cos(roll) * cp], axis=-1)


def vertical_acceleration(accel, roll, pitch, g: float = GRAVITY) -> np.ndarray:
    """World-z acceleration of the sensor point (gravity removed) from vehicle-frame ``accel``.

    ``accel`` is the specific force (N, 3) in the vehicle frame, ``roll``/``pitch``
    REP-103 angles (rad). Exact: ``a_z = (R_wv f)_z - g``, independent of yaw.
    """
    return np.sum(up_vector(roll, pitch) * np.asarray(accel, dtype=float), axis=-1) - g


def _mount_matrix(mount) -> np.ndarray:
    """``R_vehicle_imu`` as a 3x3 matrix from an ImuMount, Rotation, matrix or calibration."""
    if mount is None:
        return np.eye(3)
    if isinstance(mount, ImuMount):
        return mount.rotation.as_matrix()
    if isinstance(mount, Rotation):
        return mount.as_matrix()
    rot = getattr(mount, "rotation", None)
    if isinstance(rot, Rotation):
        return rot.as_matrix()
    m = np.asarray(mount, dtype=float)
    if m.shape != (3, 3) or not np.allclose(m @ m.T, np.eye(3), atol=1e-6):
        raise ValueError(f"mount must be an ImuMount, a Rotation or a 3x3 rotation matrix; "
                         f"got {mount!r}")
    return m


class PitchEstimator:
    """Online EKF: IMU samples in, :class:`Estimate` out (see the module docstring).

    Parameters
    ----------
    config : noise and robustness settings.
    mount : ``R_vehicle_imu`` (an :class:`~halfcar.sim.imu.ImuMount`, a scipy
        ``Rotation``, a 3x3 matrix or a :class:`~halfcar.estimation.MountCalibration`);
        identity when the IMU axes are the vehicle's.
    convention : the input's sign convention (see :mod:`halfcar.estimation.conventions`).
    """

    def __init__(self, config: EstimatorConfig | None = None, mount=None,
                 convention: str = "rep103"):
        if convention not in CONVENTIONS:
            raise ValueError(f"convention must be one of {CONVENTIONS}; got {convention!r}")
        self.convention = convention
        self.set_config(config or EstimatorConfig())
        self.set_mount(mount)
        self.stats = EstimatorStats()
        self.reset()

    def set_config(self, config: EstimatorConfig) -> None:
        """Change the noise model and settings; the state and covariance are kept."""
        if not isinstance(config, EstimatorConfig):
            raise ValueError(f"config must be an EstimatorConfig; got {config!r}")
        self.config = config
        self._r = np.asarray(config.lever_arm, dtype=float)
        self._has_lever = bool(np.any(self._r))
        self._R_gyro = np.eye(2) * config.gyro_std ** 2
        self._R_still = np.eye(2) * config.standstill_rate_std ** 2
        self._Q_cache: dict[float, np.ndarray] = {}

    def set_mount(self, mount) -> None:
        """Change ``R_vehicle_imu``; the (vehicle-frame) state is kept."""
        self._R_vi = _mount_matrix(mount)

    @property
    def mount_matrix(self) -> np.ndarray:
        """``R_vehicle_imu`` (3x3)."""
        return self._R_vi.copy()

    # -- state -------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the state (the statistics are kept)."""
        self.x = np.zeros(N_STATES)
        self.P = np.zeros((N_STATES, N_STATES))
        self.yaw = 0.0
        self._t = None
        self._t0 = None
        self._gz = 0.0
        self._speed = None
        self._speed_t = None
        self._moved_t = None  # the last sample given a speed above standstill
        self._a_lon = 0.0
        self._gated_since = None
        self._last = None
        self.vehicle_accel = self.vehicle_gyro = None
        self._F = _I8
        self._recorder = None

    @property
    def last(self) -> Estimate | None:
        """The latest estimate (None before the first valid sample)."""
        return self._last

    @property
    def initialized(self) -> bool:
        """True once the filter has taken its first sample."""
        return self._t is not None

    def _warn(self, kind: str, count: int, msg: str) -> None:
        # First occurrence, then every power of ten: visible without flooding.
        if count & (count - 1) == 0 or count % 1000 == 0:
            log.warning("%s (%s #%d)", msg, kind, count)

    def _initialize(self, t, f, w, up):
        c = self.config
        roll, pitch = tilt_from_gravity(up if up is not None else f)
        self.x[:] = 0.0
        self.x[ROLL], self.x[PITCH] = roll, pitch
        self.x[WX], self.x[WY] = w[0], w[1]
        s_tilt = c.accel_std / max(np.linalg.norm(f), 1e-3) + c.magnitude_gain * abs(
            np.linalg.norm(f) - c.g) / c.g
        if up is not None:
            s_tilt = min(s_tilt, c.orientation_std)
        self.P = np.diag([max(s_tilt, 1e-3) ** 2] * 2 + [c.gyro_std ** 2 + c.bias_std0 ** 2] * 2
                         + [1.0] * 2 + [c.bias_std0 ** 2] * 2)
        self.P[WX, BX] = self.P[BX, WX] = -c.bias_std0 ** 2
        self.P[WY, BY] = self.P[BY, WY] = -c.bias_std0 ** 2
        self._t = t
        self._t0 = t if self._t0 is None else self._t0
        self._gz = w[2]

    # -- propagation -------------------------------------------------------------------
    def _predict(self, dt: float, gz: float) -> None:
        x = self.x
        rz = 0.5 * (self._gz + gz)  # trapezoid of the yaw rate over the step
        wx = x[WX] + 0.5 * dt * x[AX]
        wy = x[WY] + 0.5 * dt * x[AY]
        sr, cr = math.sin(x[ROLL]), math.cos(x[ROLL])
        tp, cp = math.tan(x[PITCH]), math.cos(x[PITCH])
        F = _I8.copy()
        h2 = 0.5 * dt * dt
        F[ROLL, ROLL] += dt * tp * (cr * wy - sr * rz)
        F[ROLL, PITCH] = dt * (sr * wy + cr * rz) / (cp * cp)
        F[ROLL, WX], F[ROLL, AX] = dt, h2
        F[ROLL, WY], F[ROLL, AY] = dt * sr * tp, h2 * sr * tp
        F[PITCH, ROLL] = -dt * (sr * wy + cr * rz)
        F[PITCH, WY], F[PITCH, AY] = dt * cr, h2 * cr
        F[WX, AX] = F[WY, AY] = dt
        # Mean: Euler kinematics with midpoint rates (second order in dt).
        droll = dt * (wx + tp * (sr * wy + cr * rz))
        dpitch = dt * (cr * wy - sr * rz)
        self.yaw += dt * (sr * wy + cr * rz) / cp
        x[ROLL] += droll
        x[PITCH] += dpitch
        x[WX] += dt * x[AX]
        x[WY] += dt * x[AY]
        Q = self._Q_cache.get(dt)
        if Q is None:
            Q = self._process_noise(dt)
        P = F @ self.P @ F.T
        P += Q
        self.P = 0.5 * (P + P.T)  # symmetrised once per step (float64 round-off)
        self._gz = gz
        self._F = F

    def _process_noise(self, dt: float) -> np.ndarray:
        """The 8x8 process noise of a step ``dt`` (cached: a steady IMU has one dt)."""
        c = self.config
        d2, d3 = dt * dt, dt * dt * dt
        Qb = c.jerk_psd * np.array([[d3 * d2 / 20, d2 * d2 / 8, d3 / 6],
                                    [d2 * d2 / 8, d3 / 3, d2 / 2],
                                    [d3 / 6, d2 / 2, dt]])
        Q = np.zeros((N_STATES, N_STATES))
        # (roll, w_x, a_x) and (pitch, w_y, a_y) are the strided blocks 0::2 and 1::2 of 0..5.
        Q[0:6:2, 0:6:2] = Qb
        Q[1:6:2, 1:6:2] = Qb
        Q[BX, BX] = Q[BY, BY] = c.bias_psd * dt
        if len(self._Q_cache) < 256:
            self._Q_cache[dt] = Q
        return Q

    def _gap(self, dt: float, gz: float) -> None:
        """Across a gap the motion is unknown: keep the angles, forget the rates."""
        c = self.config
        x, P = self.x, self.P
        var_angle = min(c.gap_angle_psd * dt, 0.1)
        keep = [ROLL, PITCH, BX, BY]
        Pk = P[np.ix_(keep, keep)].copy()
        P[:] = 0.0
        P[np.ix_(keep, keep)] = Pk
        P[ROLL, ROLL] += var_angle
        P[PITCH, PITCH] += var_angle
        P[WX, WX] = P[WY, WY] = 0.1 ** 2
        P[AX, AX] = P[AY, AY] = 1.0
        P[BX, BX] += c.bias_psd * dt
        P[BY, BY] += c.bias_psd * dt
        x[WX:AY + 1] = 0.0
        self.yaw += dt * 0.5 * (self._gz + gz)
        self._gz = gz
        self._F = _GAP_MAP

    # -- measurement updates -----------------------------------------------------------
    def _update(self, H, nu, R) -> None:
        """Kalman update: full-width ``H`` (2, 8), innovation ``nu``, noise ``R`` (2, 2)."""
        PHt = self.P @ H.T
        self._apply(PHt, H @ PHt + R, nu)

    def _apply(self, PHt, S, nu) -> None:
        # Explicit 2x2 inverse: these updates are all two-dimensional.
        a, b, c, d = S[0, 0], S[0, 1], S[1, 0], S[1, 1]
        det = a * d - b * c
        Sinv = np.array([[d, -b], [-c, a]]) / det
        K = PHt @ Sinv
        self.x += K @ nu
        # P - K S K^T = P - K PHt^T (symmetric up to round-off; see _predict).
        self.P -= K @ PHt.T

    def _tilt_update(self, t, z, r_var, flags, gated_ok=True) -> Flags:
        """Tilt measurement ``z = (roll, pitch)`` with per-axis noise variance ``r_var``."""
        c = self.config
        x = self.x
        # Keep the innovation on the principal branch.
        nu = np.array([(z[0] - x[ROLL] + math.pi) % (2 * math.pi) - math.pi,
                       (z[1] - x[PITCH] + math.pi) % (2 * math.pi) - math.pi])
        P2 = self.P[:2, :2]
        S = P2 + np.diag([r_var, r_var])
        det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
        nis = (S[1, 1] * nu[0] ** 2 - 2 * S[0, 1] * nu[0] * nu[1] + S[0, 0] * nu[1] ** 2) / det
        if gated_ok and nis > c.gate ** 2:
            if self._gated_since is None:
                self._gated_since = t
            elif t - self._gated_since > c.reject_after:
                self.stats.tilt_resets += 1
                self._warn("tilt_resets", self.stats.tilt_resets,
                           "accelerometer tilt disagreed for "
                           f"{t - self._gated_since:.1f} s; tilt re-initialised from it")
                x[ROLL] += nu[0]
                x[PITCH] += nu[1]
                self.P[:2, :] = 0.0
                self.P[:, :2] = 0.0
                self.P[0, 0] = self.P[1, 1] = r_var
                self._gated_since = None
                return flags | _I_TILT_RESET
            if nis > c.reject_gate ** 2:
                self.stats.accel_rejected += 1
                return flags | _I_ACCEL_REJECTED
            # Inflate R until the normalised innovation sits on the gate (Huber-like).
            r_var *= nis / c.gate ** 2
            S = P2 + np.diag([r_var, r_var])
            flags |= _I_ACCEL_DEWEIGHTED
        elif gated_ok:
            self._gated_since = None
        self._apply(self.P[:, :2].copy(), S, nu)
        return flags

    # -- the public step ---------------------------------------------------------------
    def update(self, t, accel, gyro, orientation=None, speed=None,
               longitudinal_acceleration=None) -> Estimate:
        """Fuse one sample and return the current estimate.

        Parameters
        ----------
        t : sample time (s).
        accel : (3,) specific force in the IMU frame (``convention`` units).
        gyro : (3,) angular velocity in the IMU frame (rad/s).
        orientation : optional (4,) IMU-to-world quaternion (x, y, z, w); only its
            tilt (gravity direction) is used, never its yaw.
        speed : optional vehicle speed (m/s); its derivative removes the
            longitudinal acceleration from the tilt reference, ``speed * yaw_rate``
            the centripetal one, and speed ~ 0 adds a zero-rate measurement.
        longitudinal_acceleration : optional dv/dt (m/s^2); overrides the derivative
            of ``speed``.

        Returns
        -------
        Estimate
            A rejected sample (non-finite, duplicate or out of order) returns the
            previous estimate with ``Flags.REJECTED`` set; the state is untouched.
        """
        st = self.stats
        st.samples += 1
        t = float(t)
        sample = self._vehicle_frame(t, accel, gyro)
        if sample is None:
            return self._rejected(t)
        f, w = sample
        up_q = self._orientation_up(t, orientation)
        flags = self._advance(t, f, w, up_q, longitudinal_acceleration)
        if flags is None:
            return self._rejected(t)
        st.accepted += 1
        if self._recorder is not None:
            self._recorder.append([self._F, self.x.copy(), self.P.copy()])
        self._F = _I8
        a_lon = self._longitudinal(t, speed, longitudinal_acceleration)
        have_speed = speed is not None and math.isfinite(speed)
        flags = self._gyro_update(t, w, speed if have_speed else None, flags)
        flags = self._accel_update(t, f, w, speed if have_speed else None, a_lon, flags)
        if up_q is not None:
            self._tilt_update(t, tilt_from_gravity(up_q), self.config.orientation_std ** 2,
                              flags, gated_ok=False)
            flags |= _I_ORIENTATION_USED
            st.orientation_used += 1
        if t - self._t0 < self.config.warmup:
            flags |= _I_INITIALIZING
        if self._recorder is not None:
            self._recorder[-1] += [self.x.copy(), self.P.copy(), f]
        est = self._estimate(t, f, w, flags)
        self._last = est
        return est

    # -- the steps of one update -----------------------------------------------------
    def _vehicle_frame(self, t, accel, gyro):
        """The sample in the vehicle frame (REP-103), or None when it is not finite."""
        st = self.stats
        accel = np.asarray(accel, dtype=float)
        gyro = np.asarray(gyro, dtype=float)
        if accel.shape != (3,) or gyro.shape != (3,):
            raise ValueError(f"accel and gyro must have 3 components; got shapes "
                             f"{accel.shape} and {gyro.shape}")
        a0, a1, a2 = accel
        g0, g1, g2 = gyro
        if not (math.isfinite(t) and math.isfinite(a0) and math.isfinite(a1)
                and math.isfinite(a2) and math.isfinite(g0) and math.isfinite(g1)
                and math.isfinite(g2)):
            st.nonfinite += 1
            self._warn("nonfinite", st.nonfinite, f"non-finite IMU sample at t={t!r} skipped")
            return None
        if self.convention != "rep103":
            accel, gyro = to_rep103(accel, gyro, self.convention, self.config.g)
        f = self._R_vi @ accel
        w = self._R_vi @ gyro
        self.vehicle_accel, self.vehicle_gyro = f, w
        return f, w

    def _orientation_up(self, t, orientation):
        """World up in the vehicle frame from the phone's quaternion (None: none or invalid)."""
        if orientation is None:
            return None
        st = self.stats
        q = np.asarray(orientation, dtype=float)
        qn = float(np.linalg.norm(q)) if q.shape == (4,) else 0.0
        if q.shape == (4,) and np.all(np.isfinite(q)) and qn > 1e-6:
            qx, qy, qz, qw = q / qn
            # Third row of R_world_imu: world z seen in the IMU frame; then vehicle frame.
            up_i = np.array([2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx),
                             1 - 2 * (qx * qx + qy * qy)])
            return self._R_vi @ up_i
        st.orientation_rejected += 1
        self._warn("orientation_rejected", st.orientation_rejected,
                   f"invalid orientation at t={t:.6f} ignored: {orientation!r}")
        return None

    def _advance(self, t, f, w, up_q, longitudinal_acceleration):
        """Initialise, or predict to ``t``: the flags so far, or None for a sample to skip
        (duplicate or out of order)."""
        c, st = self.config, self.stats
        flags = _I_NONE
        if not self.initialized:
            # A drive that starts braking: the tilt starts from gravity, not from gravity
            # tilted by the known longitudinal acceleration.
            la0 = (float(longitudinal_acceleration) if longitudinal_acceleration is not None
                   and math.isfinite(longitudinal_acceleration) else 0.0)
            self._initialize(t, f - np.array([la0, 0.0, 0.0]), w, up_q)
            return flags
        dt = t - self._t
        if dt == 0.0:
            st.duplicate += 1
            self._warn("duplicate", st.duplicate, f"duplicate timestamp t={t:.6f} skipped")
            return None
        if dt < 0.0:
            if -dt <= c.clock_reset:
                st.out_of_order += 1
                self._warn("out_of_order", st.out_of_order,
                           f"timestamp t={t:.6f} is {-dt:.3g} s before the previous one; "
                           "sample skipped")
                return None
            st.clock_resets += 1
            self._warn("clock_resets", st.clock_resets,
                       f"clock jumped back {-dt:.3g} s to t={t:.6f}; time base re-anchored")
            flags |= _I_CLOCK_RESET
            dt = 0.0
            self._speed = None
        st.max_dt = max(st.max_dt, dt)
        if dt > c.max_dt:
            st.gaps += 1
            self._warn("gaps", st.gaps, f"{dt:.3g} s gap before t={t:.6f}; covariance "
                       "inflated, rates re-acquired")
            self._gap(dt, w[2])
            flags |= _I_GAP
        elif dt > 0.0:
            if dt < c.min_dt:
                st.burst += 1
            self._predict(dt, w[2])
        self._t = t
        return flags

    def _longitudinal(self, t, speed, longitudinal_acceleration) -> float:
        """The vehicle's longitudinal acceleration: given, or the speed's filtered derivative."""
        if longitudinal_acceleration is not None and math.isfinite(longitudinal_acceleration):
            return float(longitudinal_acceleration)
        if speed is not None and math.isfinite(speed):
            if self._speed is not None and t > self._speed_t:
                h = t - self._speed_t
                raw = (speed - self._speed) / h
                k = h / (h + self.config.speed_filter_tau)
                self._a_lon += k * (raw - self._a_lon)
            self._speed, self._speed_t = float(speed), t
            return self._a_lon
        return 0.0

    def _gyro_update(self, t, w, speed, flags: int) -> int:
        """Gyro x, y as ``w + b``; at standstill (speed given, below ``standstill_speed``,
        for ``standstill_settle`` s since it last moved) zero body rates too."""
        x, P = self.x, self.P
        # H selects w + b, so P H^T is a sum of two column pairs.
        PHt = P[:, WX:WY + 1] + P[:, BX:BY + 1]
        self._apply(PHt, PHt[WX:WY + 1] + PHt[BX:BY + 1] + self._R_gyro,
                    w[:2] - (x[WX:WY + 1] + x[BX:BY + 1]))
        c = self.config
        if speed is not None and abs(speed) >= c.standstill_speed:
            self._moved_t = t
        elif speed is not None and (self._moved_t is None
                                    or t - self._moved_t >= c.standstill_settle):
            self._update(_H_RATE, -self.x[WX:WY + 1], self._R_still)
            flags |= _I_STANDSTILL
        return flags

    def _accel_update(self, t, f, w, speed, a_lon: float, flags: int) -> int:
        """The accelerometer's direction as a tilt measurement, after removing what the
        filter knows (lever-arm terms, the longitudinal and centripetal acceleration), its
        noise de-weighted as ``|f|`` departs from g."""
        c, st, x = self.config, self.stats, self.x
        fg = f
        if self._has_lever:
            om = np.array([x[WX], x[WY], w[2]])
            al = np.array([x[AX], x[AY], 0.0])
            fg = f - (np.cross(al, self._r) + np.cross(om, np.cross(om, self._r)))
        if speed is not None or a_lon:
            a_lat = speed * w[2] if speed is not None else 0.0
            sr, cr = math.sin(x[ROLL]), math.cos(x[ROLL])
            sp, cp = math.sin(x[PITCH]), math.cos(x[PITCH])
            # R_yawfree^T (a_lon, a_lat, 0): the known horizontal acceleration in the vehicle frame.
            fg = fg - np.array([cp * a_lon,
                                sr * sp * a_lon + cr * a_lat,
                                cr * sp * a_lon - sr * a_lat])
        fn = float(np.linalg.norm(fg))
        if fn > 0.1 * c.g:
            dev = abs(fn - c.g)
            s_h2 = c.accel_std ** 2 + c.unmodelled_accel_std ** 2 + (c.magnitude_gain * dev) ** 2
            if (c.magnitude_gain * dev) ** 2 > c.accel_std ** 2:
                flags |= _I_ACCEL_DEWEIGHTED
            flags = self._tilt_update(t, tilt_from_gravity(fg), s_h2 / (fn * fn), flags)
            if flags & _I_ACCEL_DEWEIGHTED:
                st.accel_deweighted += 1
        return flags

    def _rejected(self, t) -> Estimate:
        if self._last is None:
            nan = float("nan")
            return Estimate(t, nan, nan, nan, nan, nan, nan, nan, nan,
                            flags=Flags.REJECTED | Flags.INITIALIZING)
        e = self._last
        return Estimate(**{**e.__dict__, "flags": e.flags | Flags.REJECTED})

    def _estimate(self, t, f, w, flags) -> Estimate:
        c = self.config
        x, P = self.x, self.P
        roll, pitch = x[ROLL], x[PITCH]
        sr, cr = math.sin(roll), math.cos(roll)
        sp, cp = math.sin(pitch), math.cos(pitch)
        up = np.array([-sp, sr * cp, cr * cp])
        az = float(up @ f) - c.g
        j0 = f[1] * cr * cp - f[2] * sr * cp
        j1 = -f[0] * cp - f[1] * sr * sp - f[2] * cr * sp
        az_var = float(c.accel_std ** 2 + j0 * j0 * P[0, 0] + 2 * j0 * j1 * P[0, 1]
                       + j1 * j1 * P[1, 1])
        return Estimate(
            t=t, roll=float(roll), pitch=float(pitch), pitch_rate=float(x[WY]),
            vertical_acceleration=az, roll_var=float(P[ROLL, ROLL]),
            pitch_var=float(P[PITCH, PITCH]), pitch_rate_var=float(P[WY, WY]),
            vertical_acceleration_var=az_var, yaw=self.yaw, roll_rate=float(x[WX]),
            yaw_rate=float(w[2]), pitch_acceleration=float(x[AY]),
            pitch_acceleration_var=float(P[AY, AY]), gyro_bias=(float(x[BX]), float(x[BY])),
            flags=Flags(flags))

    # -- batch -------------------------------------------------------------------------
    def run(self, imu: ImuSeries, speed=None, longitudinal_acceleration=None,
            smooth: bool = False) -> EstimateSeries:
        """Feed every sample of ``imu`` through :meth:`update` (in the given order).

        Parameters
        ----------
        imu : the samples.
        speed, longitudinal_acceleration : optional arrays aligned with ``imu.t``.
        smooth : also run a Rauch-Tung-Striebel backward pass over the whole series
            and return the *smoothed* estimates (offline analysis only: each row then
            uses the samples after it too; memory grows with the series).
        """
        n = len(imu)
        sp = None if speed is None else np.broadcast_to(np.asarray(speed, float), (n,))
        la = (None if longitudinal_acceleration is None
              else np.broadcast_to(np.asarray(longitudinal_acceleration, float), (n,)))
        cols = {k: np.empty(n) for k in ("t", "roll", "pitch", "pitch_rate",
                                         "vertical_acceleration", "roll_var", "pitch_var",
                                         "pitch_rate_var", "vertical_acceleration_var")}
        bias = np.empty((n, 2))
        flags = np.empty(n, dtype=np.int64)
        quat = imu.orientation
        self._recorder = [] if smooth else None
        rows = []
        try:
            for i in range(n):
                before = len(self._recorder) if smooth else 0
                e = self.update(imu.t[i], imu.accel[i], imu.gyro[i],
                                None if quat is None else quat[i],
                                None if sp is None else sp[i], None if la is None else la[i])
                for k, arr in cols.items():
                    arr[i] = getattr(e, k)
                cols["t"][i] = imu.t[i]
                bias[i] = e.gyro_bias
                flags[i] = int(e.flags)
                if smooth and len(self._recorder) > before:
                    rows.append(i)
            if smooth and rows:
                self._smooth(self._recorder, rows, cols, bias)
        finally:
            self._recorder = None
        return EstimateSeries(**cols, gyro_bias=bias, flags=flags, stats=self.stats.as_dict())

    def _smooth(self, rec, rows, cols, bias) -> None:
        """RTS backward pass over the recorded steps; overwrites the accepted rows."""
        xs = rec[-1][3].copy()
        Ps = rec[-1][4].copy()
        out = [(xs, Ps)]
        for k in range(len(rec) - 2, -1, -1):
            x_post, P_post = rec[k][3], rec[k][4]
            F1, x_pred1, P_pred1 = rec[k + 1][0], rec[k + 1][1], rec[k + 1][2]
            C = np.linalg.solve(P_pred1, F1 @ P_post).T
            xs = x_post + C @ (xs - x_pred1)
            Ps = P_post + C @ (Ps - P_pred1) @ C.T
            out.append((xs, Ps))
        out.reverse()
        g = self.config.g
        accel_var = self.config.accel_std ** 2
        last = None
        for j, i in enumerate(rows):
            x, P = out[j]
            f = rec[j][5]
            roll, pitch = x[ROLL], x[PITCH]
            cols["roll"][i], cols["pitch"][i], cols["pitch_rate"][i] = roll, pitch, x[WY]
            cols["roll_var"][i], cols["pitch_var"][i] = P[ROLL, ROLL], P[PITCH, PITCH]
            cols["pitch_rate_var"][i] = P[WY, WY]
            sr, cr, sp, cp = math.sin(roll), math.cos(roll), math.sin(pitch), math.cos(pitch)
            cols["vertical_acceleration"][i] = -sp * f[0] + sr * cp * f[1] + cr * cp * f[2] - g
            j0 = f[1] * cr * cp - f[2] * sr * cp
            j1 = -f[0] * cp - f[1] * sr * sp - f[2] * cr * sp
            cols["vertical_acceleration_var"][i] = (accel_var + j0 * j0 * P[0, 0]
                                                    + 2 * j0 * j1 * P[0, 1] + j1 * j1 * P[1, 1])
            bias[i] = x[BX], x[BY]
            last = i
        # Rejected rows repeat the previous accepted row, as in the filtered output.
        prev = None
        accepted = set(rows)
        for i in range(last + 1 if last is not None else 0):
            if i in accepted:
                prev = i
            elif prev is not None:
                for k in ("roll", "pitch", "pitch_rate", "vertical_acceleration", "roll_var",
                          "pitch_var", "pitch_rate_var", "vertical_acceleration_var"):
                    cols[k][i] = cols[k][prev]
                bias[i] = bias[prev]
