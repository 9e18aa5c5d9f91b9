"""rosbag2 input/output for IMU streams and simulator ground truth, without rclpy.

Built on ``rosbags`` with the ROS 2 Jazzy typestore, so what is written here is
the CDR ``rclpy.serialization.serialize_message`` produces (byte for byte, up to
the alignment padding rclpy leaves uninitialised) and plays with ``ros2 bag
play``; and what ``ros2 bag record`` writes reads here without DDS. Storage:
``sqlite3`` (``.db3``) or ``mcap``.

Conventions
-----------
* ``sensor_msgs/msg/Imu`` in REP-103/REP-145: ``linear_acceleration`` is the
  specific force (+9.81 on z at rest), ``angular_velocity`` in rad/s,
  ``orientation`` the IMU-to-world quaternion. An :class:`~halfcar.imu.ImuSeries`
  whose ``orientation`` is ``None`` is written with ``orientation_covariance[0]
  = -1`` ("no orientation", REP-145) and the message's default quaternion
  (0, 0, 0, 1); reading maps ``-1`` back to ``None``.
* ``header.stamp`` is the sample time; the bag (log) timestamp is the receive
  time. For synthesised data both are the same. Stamps are integers of
  nanoseconds: writing rounds ``t`` to the nearest nanosecond, plus
  ``meta["time_offset_ns"]`` (whole seconds kept out of the float so epoch
  times keep nanosecond resolution). Reading sets ``t = (stamp - offset) / 1e9``
  and ``meta["time_offset_ns"] = offset`` (the first stamp's whole seconds), so a
  read-write-read cycle is bit-exact.
* Ground truth from the simulator (:class:`TruthSeries`) uses the topics and
  types of the ``halfcar_sim`` simulator node (docs/ros.md), so a bag recorded
  from the node and one written here carry the same truth:

  ===============================  ==================================  ========================
  topic                            type                                content
  ===============================  ==================================  ========================
  ``/truth/pitch``                 geometry_msgs/msg/Vector3Stamped    (roll, pitch, yaw)
                                                                       REP-103 rad: y = -phi
  ``/truth/twist``                 geometry_msgs/msg/TwistStamped      linear.z heave velocity,
                                                                       angular.y = -phi'
  ``/truth/vertical_acceleration`` geometry_msgs/msg/AccelStamped      linear.z CoG vertical
                                                                       acc. (no gravity),
                                                                       angular.y = -phi''
  ``/truth/travel``                sensor_msgs/msg/JointState          front/rear suspension
                                                                       travel (position, m,
                                                                       + extended), velocity
  ``/truth/imu_acceleration``      geometry_msgs/msg/AccelStamped      (bags only) linear =
                                                                       world-frame acceleration
                                                                       of the IMU point, no
                                                                       gravity
  ===============================  ==================================  ========================

  ``header.frame_id`` is ``base_link``; stamps are the IMU's sample times.
"""

from __future__ import annotations

import contextlib
import functools
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .imu import ImuMount, ImuSeries

IMU_TYPE = "sensor_msgs/msg/Imu"
VECTOR3_STAMPED = "geometry_msgs/msg/Vector3Stamped"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
ACCEL_STAMPED = "geometry_msgs/msg/AccelStamped"
JOINT_STATE = "sensor_msgs/msg/JointState"
ODOMETRY = "nav_msgs/msg/Odometry"
NAV_SAT_FIX = "sensor_msgs/msg/NavSatFix"
#: Message types :func:`read_speed` takes (speed = ``twist.linear.x``, body frame, m/s).
SPEED_TYPES = (TWIST_STAMPED, ODOMETRY)
SPEED_TOPIC = "/speed"
FIX_TOPIC = "/fix"
STORAGES = ("sqlite3", "mcap")
#: rosbag2 metadata version written (Jazzy reads 1-9).
BAG_VERSION = 9
TRUTH_PREFIX = "/truth"
#: Truth sub-topics and their message type (as the simulator node publishes them).
TRUTH_TOPICS = {
    "pitch": VECTOR3_STAMPED,
    "twist": TWIST_STAMPED,
    "vertical_acceleration": ACCEL_STAMPED,
    "travel": JOINT_STATE,
}
#: Written to bags (not published by the node): acceleration of the IMU point.
TRUTH_IMU_TOPIC = ("imu_acceleration", ACCEL_STAMPED)
TRAVEL_JOINTS = ["front_suspension", "rear_suspension"]
_NS = 1_000_000_000


class BagError(ValueError):
    """A bag that cannot be read or written as asked; the message names the file."""


@functools.lru_cache(maxsize=1)
def typestore():
    """The ROS 2 Jazzy typestore (cached)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def storage_plugin(storage: str):
    from rosbags.rosbag2 import StoragePlugin

    if storage not in STORAGES:
        raise ValueError(f"bag storage must be one of {', '.join(STORAGES)}; got {storage!r}")
    return StoragePlugin.SQLITE3 if storage == "sqlite3" else StoragePlugin.MCAP


def default_qos(depth: int = 1000):
    """Reliable, volatile, keep-last QoS recorded as the offered profile."""
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )

    inf = QosTime(sec=2147483647, nsec=4294967295)
    return Qos(history=QosHistory.KEEP_LAST, depth=depth, reliability=QosReliability.RELIABLE,
               durability=QosDurability.VOLATILE, deadline=inf, lifespan=inf,
               liveliness=QosLiveliness.AUTOMATIC, liveliness_lease_duration=inf,
               avoid_ros_namespace_conventions=False)


def normalize_topic(topic: str) -> str:
    """``imu`` -> ``/imu`` (bags store fully qualified names)."""
    if not isinstance(topic, str) or not topic.strip("/"):
        raise ValueError(f"topic must be a non-empty name; got {topic!r}")
    return topic if topic.startswith("/") else "/" + topic


# -- time -------------------------------------------------------------------------------------
def seconds_to_ns(t, offset_ns: int = 0) -> np.ndarray:
    """Float seconds (+ integer offset) to int64 nanoseconds, rounded to nearest."""
    t = np.asarray(t, dtype=float)
    if not np.all(np.isfinite(t)):
        bad = int(np.flatnonzero(~np.isfinite(t))[0])
        raise ValueError(f"sample time t[{bad}] is {float(t[bad])}; times must be finite")
    ns = np.rint(t * 1e9).astype(np.int64) + np.int64(offset_ns)
    if np.any(ns < 0):
        bad = int(np.flatnonzero(ns < 0)[0])
        raise ValueError(f"sample time t[{bad}] = {float(t[bad])} s gives a negative ROS stamp; "
                         "ROS times are >= 0 (shift t or set meta['time_offset_ns'])")
    return ns


def _split_offset(stamps_ns: np.ndarray) -> int:
    return int(stamps_ns.min() // _NS * _NS) if stamps_ns.size else 0


def _time_msg(ns: int):
    Time = typestore().types["builtin_interfaces/msg/Time"]
    return Time(sec=int(ns // _NS), nanosec=int(ns % _NS))


def _header(ns: int, frame_id: str):
    Header = typestore().types["std_msgs/msg/Header"]
    return Header(stamp=_time_msg(ns), frame_id=frame_id)


def _stamp_ns(header) -> int:
    return int(header.stamp.sec) * _NS + int(header.stamp.nanosec)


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
    :func:`halfcar.imu.synthesize_imu` uses for the samples.
    """
    from scipy.spatial.transform import Rotation

    from .imu import body_kinematics, specific_force
    from .params import GRAVITY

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


# -- message construction ---------------------------------------------------------------------
def _noise_covariance(imu: ImuSeries):
    noise = imu.meta.get("noise")
    acc = np.zeros(9)
    gyr = np.zeros(9)
    if noise is not None:
        acc[[0, 4, 8]] = float(noise.accel_std) ** 2
        gyr[[0, 4, 8]] = float(noise.gyro_std) ** 2
    return acc, gyr


def _covariances(imu: ImuSeries) -> dict[str, np.ndarray]:
    """(N, 9) covariances per message: from ``meta['covariance']`` or the noise model."""
    n = len(imu)
    acc, gyr = _noise_covariance(imu)
    ori = np.zeros(9)
    if imu.orientation is None:
        ori[0] = -1.0
    if imu.gyro is None:  # REP-145: element 0 = -1 means "no data" for this field
        gyr = np.zeros(9)
        gyr[0] = -1.0
    if imu.accel is None:
        acc = np.zeros(9)
        acc[0] = -1.0
    out = {"orientation": ori, "angular_velocity": gyr, "linear_acceleration": acc}
    given = imu.meta.get("covariance") or {}
    for k in out:
        if k in given:
            out[k] = np.asarray(given[k], dtype=float)
    for k, v in out.items():
        v = np.broadcast_to(v, (n, 9)) if v.shape in ((9,), (1, 9), (n, 9)) else None
        if v is None:
            raise ValueError(f"ImuSeries.meta['covariance']['{k}'] must have shape (9,) or "
                             f"({n}, 9)")
        out[k] = v
    for name, key in (("orientation", "orientation"), ("gyro", "angular_velocity"),
                      ("accel", "linear_acceleration")):
        if getattr(imu, name) is None and np.any(out[key][:, 0] != -1.0):
            raise ValueError(f"ImuSeries without {name} needs {key}_covariance[0] = -1")
    return out


def imu_messages(imu: ImuSeries, offset_ns: int | None = None):
    """Yield ``(stamp_ns, sensor_msgs/msg/Imu)`` for every sample of ``imu``."""
    T = typestore().types
    Imu, Quat, Vec3 = (T["sensor_msgs/msg/Imu"], T["geometry_msgs/msg/Quaternion"],
                       T["geometry_msgs/msg/Vector3"])
    off = int(imu.meta.get("time_offset_ns", 0)) if offset_ns is None else offset_ns
    stamps = seconds_to_ns(imu.t, off)
    cov = _covariances(imu)
    quat = (np.tile([0.0, 0.0, 0.0, 1.0], (len(imu), 1)) if imu.orientation is None
            else imu.orientation)
    zero = np.zeros((len(imu), 3))
    accel = zero if imu.accel is None else imu.accel
    gyro = zero if imu.gyro is None else imu.gyro
    for i in range(len(imu)):
        q, a, w = quat[i], accel[i], gyro[i]
        msg = Imu(
            header=_header(stamps[i], imu.frame_id),
            orientation=Quat(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
            orientation_covariance=np.array(cov["orientation"][i], dtype=np.float64),
            angular_velocity=Vec3(x=float(w[0]), y=float(w[1]), z=float(w[2])),
            angular_velocity_covariance=np.array(cov["angular_velocity"][i], dtype=np.float64),
            linear_acceleration=Vec3(x=float(a[0]), y=float(a[1]), z=float(a[2])),
            linear_acceleration_covariance=np.array(cov["linear_acceleration"][i],
                                                    dtype=np.float64),
        )
        yield int(stamps[i]), msg


def truth_messages(truth: TruthSeries, prefix: str = TRUTH_PREFIX, offset_ns: int | None = None):
    """Yield ``(topic, msgtype, stamp_ns, message)`` for the truth topics of every sample."""
    T = typestore().types
    V3S, Vec3 = T[VECTOR3_STAMPED], T["geometry_msgs/msg/Vector3"]
    TwS, Tw = T[TWIST_STAMPED], T["geometry_msgs/msg/Twist"]
    AcS, Ac = T[ACCEL_STAMPED], T["geometry_msgs/msg/Accel"]
    JS = T[JOINT_STATE]
    prefix = normalize_topic(prefix).rstrip("/")
    off = int(truth.meta.get("time_offset_ns", 0)) if offset_ns is None else offset_ns
    stamps = seconds_to_ns(truth.t, off)
    zero = Vec3(x=0.0, y=0.0, z=0.0)

    def v3(x=0.0, y=0.0, z=0.0):
        return Vec3(x=float(x), y=float(y), z=float(z))

    for i in range(len(truth)):
        ns = int(stamps[i])

        def hdr(ns=ns):
            return _header(ns, truth.frame_id)

        yield (f"{prefix}/pitch", VECTOR3_STAMPED, ns,
               V3S(header=hdr(), vector=v3(y=-truth.pitch[i])))
        yield (f"{prefix}/twist", TWIST_STAMPED, ns,
               TwS(header=hdr(), twist=Tw(linear=v3(z=truth.heave_velocity[i]),
                                          angular=v3(y=-truth.pitch_rate[i]))))
        yield (f"{prefix}/vertical_acceleration", ACCEL_STAMPED, ns,
               AcS(header=hdr(), accel=Ac(linear=v3(z=truth.heave_acceleration[i]),
                                          angular=v3(y=-truth.pitch_acceleration[i]))))
        yield (f"{prefix}/travel", JOINT_STATE, ns,
               JS(header=hdr(), name=list(TRAVEL_JOINTS),
                  position=np.array(truth.travel[i], dtype=np.float64),
                  velocity=np.array(truth.travel_rate[i], dtype=np.float64),
                  effort=np.zeros(0, dtype=np.float64)))
        if truth.imu_acceleration is not None:
            a = truth.imu_acceleration[i]
            yield (f"{prefix}/{TRUTH_IMU_TOPIC[0]}", ACCEL_STAMPED, ns,
                   AcS(header=hdr(), accel=Ac(linear=v3(*a), angular=zero)))


# -- absent channels, speed and GPS -----------------------------------------------------------
def make_imu_series(t, accel, gyro, orientation=None, frame_id: str = "imu_link",
                    meta=None) -> ImuSeries:
    """An :class:`~halfcar.imu.ImuSeries` whose ``accel`` or ``gyro`` may be None (absent).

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


def speed_messages(speed: SpeedSeries, offset_ns: int | None = None):
    """Yield ``(stamp_ns, geometry_msgs/msg/TwistStamped)``: ``twist.linear.x`` = speed."""
    T = typestore().types
    TwS, Tw, Vec3 = T[TWIST_STAMPED], T["geometry_msgs/msg/Twist"], T["geometry_msgs/msg/Vector3"]
    off = int(speed.meta.get("time_offset_ns", 0)) if offset_ns is None else offset_ns
    zero = Vec3(x=0.0, y=0.0, z=0.0)
    for ns, v in zip(seconds_to_ns(speed.t, off), speed.speed, strict=True):
        yield int(ns), TwS(header=_header(int(ns), speed.frame_id),
                           twist=Tw(linear=Vec3(x=float(v), y=0.0, z=0.0), angular=zero))


def fix_messages(fix: FixSeries, offset_ns: int | None = None):
    """Yield ``(stamp_ns, sensor_msgs/msg/NavSatFix)`` (service GPS). The covariance type is
    ``meta["covariance_type"]`` (default 2, diagonal known) where the covariance is
    finite, else 0 (unknown)."""
    T = typestore().types
    Fix, Status = T[NAV_SAT_FIX], T["sensor_msgs/msg/NavSatStatus"]
    off = int(fix.meta.get("time_offset_ns", 0)) if offset_ns is None else offset_ns
    cov = fix.position_covariance
    kind = int(fix.meta.get("covariance_type", Fix.COVARIANCE_TYPE_DIAGONAL_KNOWN))
    for i, ns in enumerate(seconds_to_ns(fix.t, off)):
        known = cov is not None and np.all(np.isfinite(cov[i]))
        yield int(ns), Fix(
            header=_header(int(ns), fix.frame_id),
            status=Status(status=int(fix.status[i]), service=Status.SERVICE_GPS),
            latitude=float(fix.latitude[i]), longitude=float(fix.longitude[i]),
            altitude=float(fix.altitude[i]),
            position_covariance=(np.array(cov[i], dtype=np.float64) if known
                                 else np.zeros(9, dtype=np.float64)),
            position_covariance_type=(kind if known else Fix.COVARIANCE_TYPE_UNKNOWN))


# -- vectorised CDR for stamped fixed-size messages -------------------------------------------
# A message "header + n float64" (Imu: 37, TwistStamped/AccelStamped: 6, Vector3Stamped: 3)
# has one byte layout per frame_id length, so N messages are one numpy structured array:
# encapsulation (CDR little endian), stamp, frame_id as a CDR string, zero padding to 8,
# then the doubles. The bytes equal rosbags' serialize_cdr (tested), which equals rclpy's.
_CDR_LE = b"\x00\x01\x00\x00"


def _stamped_dtype(frame: bytes, ndoubles: int) -> np.dtype:
    start = -(-(13 + len(frame)) // 8) * 8  # payload offset of the first double
    return np.dtype({"names": ["enc", "sec", "nanosec", "strlen", "frame", "values"],
                     "formats": ["V4", "<i4", "<u4", "<u4", f"V{max(len(frame), 1)}",
                                 ("<f8", (ndoubles,))],
                     "offsets": [0, 4, 8, 12, 16, 4 + start],
                     "itemsize": 4 + start + 8 * ndoubles})


def stamped_cdr(stamps_ns, frame_id: str, values) -> list[bytes]:
    """CDR bytes of N "header + doubles" messages (values: (N, k) in field order)."""
    frame = frame_id.encode()
    values = np.asarray(values, dtype=np.float64)
    n, k = values.shape
    stamps_ns = np.asarray(stamps_ns, dtype=np.int64)
    if stamps_ns.shape != (n,):
        raise ValueError(f"stamps must have shape ({n},); got {stamps_ns.shape}")
    if n and (stamps_ns.min() < 0 or stamps_ns.max() // _NS > np.iinfo(np.int32).max):
        raise ValueError("stamps must fit a ROS Time (0 <= sec < 2^31)")
    dt = _stamped_dtype(frame, k)
    arr = np.zeros(n, dtype=dt)
    arr["enc"] = np.void(_CDR_LE)
    arr["sec"], arr["nanosec"] = np.divmod(stamps_ns, _NS)
    arr["strlen"] = len(frame) + 1
    if frame:
        arr["frame"] = np.void(frame)
    arr["values"] = values
    buf = arr.tobytes()
    size = dt.itemsize
    return [buf[i:i + size] for i in range(0, n * size, size)]


def decode_stamped(raw: list[bytes], ndoubles: int):
    """Inverse of :func:`stamped_cdr` for many messages: ``(stamp_ns, frame_ids, values)``,
    or None when the messages do not share one little-endian fixed layout."""
    if not raw:
        return np.zeros(0, np.int64), [], np.zeros((0, ndoubles))
    first = raw[0]
    if len(first) < 17 or first[:2] != b"\x00\x01":
        return None
    flen = int.from_bytes(first[12:16], "little") - 1
    if flen < 0 or len(first) < 17 + flen:
        return None
    frame = bytes(first[16:16 + flen])
    dt = _stamped_dtype(frame, ndoubles)
    size = dt.itemsize
    if len(first) != size:
        return None
    buf = b"".join(raw)
    if len(buf) != size * len(raw):
        return None
    arr = np.frombuffer(buf, dtype=dt)
    if np.any(arr["strlen"] != flen + 1) or (flen and np.any(arr["frame"] != arr["frame"][0])):
        return None
    if np.any(np.frombuffer(buf, np.uint8).reshape(-1, size)[:, 1] != 1):
        return None
    stamp = arr["sec"].astype(np.int64) * _NS + arr["nanosec"].astype(np.int64)
    return stamp, [frame.decode()], np.array(arr["values"], dtype=float)


def imu_cdr(imu: ImuSeries, offset_ns: int | None = None):
    """``(stamps_ns, [CDR bytes])`` of every sample of ``imu`` as ``sensor_msgs/msg/Imu``:
    the same bytes as serialising :func:`imu_messages`, built at once."""
    n = len(imu)
    off = int(imu.meta.get("time_offset_ns", 0)) if offset_ns is None else offset_ns
    stamps = seconds_to_ns(imu.t, off)
    cov = _covariances(imu)
    vals = np.empty((n, 37))
    if imu.orientation is None:
        vals[:, 0:4] = (0.0, 0.0, 0.0, 1.0)
    else:
        vals[:, 0:4] = imu.orientation
    vals[:, 4:13] = cov["orientation"]
    vals[:, 13:16] = 0.0 if imu.gyro is None else imu.gyro
    vals[:, 16:25] = cov["angular_velocity"]
    vals[:, 25:28] = 0.0 if imu.accel is None else imu.accel
    vals[:, 28:37] = cov["linear_acceleration"]
    return stamps, stamped_cdr(stamps, imu.frame_id, vals)


def _imu_from_values(stamp, bag_t, frames, vals, topic, info) -> ImuSeries:
    """An ImuSeries from decoded Imu fields (N, 37), absent fields per REP-145."""
    offset = _split_offset(stamp)
    t = (stamp - offset) / 1e9
    cov = {"orientation": vals[:, 4:13], "angular_velocity": vals[:, 16:25],
           "linear_acceleration": vals[:, 28:37]}
    meta = {"topic": topic, "path": str(info.path), "storage": info.storage,
            "time_offset_ns": offset, "stamp_ns": stamp, "bag_time_ns": bag_t,
            "covariance": cov, "frame_ids": sorted(frames)}
    fields = {}
    for name, key, sl in (("orientation", "orientation", slice(0, 4)),
                          ("gyro", "angular_velocity", slice(13, 16)),
                          ("accel", "linear_acceleration", slice(25, 28))):
        valid = cov[key][:, 0] != -1.0
        if valid.all():
            fields[name] = vals[:, sl]
        elif not valid.any():
            fields[name] = None
        else:  # some messages carry it: NaN where they do not, with the mask in meta
            fields[name] = np.where(valid[:, None], vals[:, sl], np.nan)
            meta[f"{name}_valid"] = valid
    frame = sorted(frames)[0] if frames else "imu_link"
    return make_imu_series(t, fields["accel"], fields["gyro"], fields["orientation"], frame,
                           meta)


# -- writing ----------------------------------------------------------------------------------
def prepare_bag_path(path, overwrite: bool) -> Path:
    """Make way for a new bag at ``path`` (Python API; the CLI stages through halfcar.outputs).

    An existing output is replaced only with ``overwrite`` and only if it is a file, an empty
    folder, a rosbag2 folder (also a dead recording's) or a folder halfcar wrote.
    """
    from .outputs import OutputError, _remove, check_output

    path = Path(path)
    if (path.exists() or path.is_symlink()) and not overwrite:
        raise BagError(f"{path} exists already; not overwriting it (overwrite=True replaces "
                       "it)")
    try:
        check_output(path, (), overwrite)
    except OutputError as exc:
        raise BagError(str(exc)) from None
    if path.exists() or path.is_symlink():
        _remove(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def write_bag(path, records, storage: str = "sqlite3", *, overwrite: bool = False,
              qos_depth: int = 1000) -> Path:
    """Write ``records``: an iterable of ``(topic, msgtype, bag_time_ns, message)``.

    ``message`` is a rosbags message or its CDR bytes (written as they are).

    Messages are written in bag-time order (stable for equal times). Returns the
    bag directory.
    """
    from rosbags.rosbag2 import Writer

    plugin = storage_plugin(storage)
    ts = typestore()
    # (time, k) is unique, so plain tuple order never compares the messages
    rows = sorted((int(tb), k, topic, mt, msg) for k, (topic, mt, tb, msg) in enumerate(records))
    path = prepare_bag_path(path, overwrite)
    qos = [default_qos(qos_depth)]
    with Writer(path, version=BAG_VERSION, storage_plugin=plugin) as w:
        conns = {}
        batch = []
        for tb, _, topic, mt, msg in rows:
            key = (topic, mt)
            if key not in conns:
                if any(t == topic for t, _ in conns):
                    raise BagError(f"{path}: topic {topic} given with two message types")
                conns[key] = w.add_connection(topic, mt, typestore=ts, offered_qos_profiles=qos)
            batch.append((conns[key], tb, msg if isinstance(msg, (bytes, bytearray, memoryview))
                          else ts.serialize_cdr(msg, mt)))
        write_many(w, batch)
    return path


def write_many(writer, items) -> None:
    """``writer.write(conn, t, data)`` for every item, in order; one ``executemany`` on sqlite3.

    rosbags' sqlite3 storage runs one INSERT per message; this inserts the same
    rows in one statement and keeps the writer's counts and time span, so the
    bag (database and metadata.yaml) is the same. Other storages (mcap) and
    other writers go message by message.
    """
    from rosbags.rosbag2 import Writer
    from rosbags.rosbag2.storage_sqlite3 import Sqlite3Writer

    storage = getattr(writer, "storage", None)
    fast = (isinstance(writer, Writer) and isinstance(storage, Sqlite3Writer)
            and getattr(writer, "compression_mode", None) is not None
            and writer.compression_mode.name == "NONE" and hasattr(storage, "cursor"))
    if not fast:
        for conn, t, data in items:
            writer.write(conn, t, data)
        return
    known = {c.id for c in writer.connections}
    if any(c.id not in known for c, _, _ in items):
        raise BagError("write_many: a connection that was not added to this writer")
    storage.cursor.executemany("INSERT INTO messages (topic_id, timestamp, data) "
                               "VALUES(?, ?, ?)", [(c.id, t, d) for c, t, d in items])
    for c, _, _ in items:
        writer.counts[c.id] += 1
    if items:
        times = [t for _, t, _ in items]
        writer.min_timestamp = min(writer.min_timestamp, min(times))
        writer.max_timestamp = max(writer.max_timestamp, max(times))


#: A recording commits its messages and rewrites metadata.yaml at least this often (s).
COMMIT_INTERVAL = 1.0


def _metadata(path: Path, storage: str, conns, counts, start_ns: int, end_ns: int,
              version: int = BAG_VERSION) -> dict:
    """rosbag2 ``metadata.yaml`` content for one storage file ``path.name``.<ext>."""
    from rosbags.rosbag2.metadata import dump_qos_v8, dump_qos_v9

    dump = dump_qos_v9 if version >= 9 else dump_qos_v8
    n = int(sum(counts.values()))
    start = int(start_ns) if n else 0
    duration = max(0, int(end_ns) - start) if n else 0
    fname = f"{path.name}.{'db3' if storage == 'sqlite3' else 'mcap'}"
    return {"rosbag2_bagfile_information": {
        "version": version, "storage_identifier": storage, "relative_file_paths": [fname],
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": n,
        "topics_with_message_count": [
            {"topic_metadata": {"name": c.topic, "type": c.msgtype,
                                "serialization_format": c.ext.serialization_format,
                                "offered_qos_profiles": dump(c.ext.offered_qos_profiles),
                                "type_description_hash": c.digest},
             "message_count": int(counts.get(c.id, 0))} for c in conns],
        "compression_format": "", "compression_mode": "",
        "files": [{"path": fname, "starting_time": {"nanoseconds_since_epoch": start},
                   "duration": {"nanoseconds": duration}, "message_count": n}],
        "custom_data": None, "ros_distro": "rosbags"}}


def _write_metadata(path: Path, meta: dict) -> None:
    """Write ``metadata.yaml`` atomically (a reader sees the old or the new, never half)."""
    import os

    import yaml

    tmp = path / ".metadata.yaml.tmp"
    with open(tmp, "w", encoding="utf8") as f:
        f.write(yaml.safe_dump(meta, default_flow_style=False, sort_keys=False))
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path / "metadata.yaml")


class RecordingWriter:
    """A bag that survives its recorder: committed at least every ``interval`` seconds.

    sqlite3: one transaction per interval; mcap: one chunk per interval. ``metadata.yaml`` is
    written at the start and after every commit, so a recorder killed by SIGKILL, the OOM killer
    or a power cut leaves a readable bag with everything but the last interval
    (``halfcar bag reindex`` makes the metadata match the data exactly).
    """

    def __init__(self, writer, path: Path, storage: str, interval: float = COMMIT_INTERVAL):
        import time

        self._w = writer
        self.path = path
        self.storage = storage
        self.interval = float(interval)
        self._clock = time.monotonic
        self._last = self._clock()
        self.checkpoint()

    def add(self, topic, msgtype):
        ts = typestore()
        if msgtype not in ts.types:
            raise ValueError(f"topic {topic}: message type {msgtype} is unknown to the "
                             "ROS 2 Jazzy typestore")
        conn = self._w.add_connection(normalize_topic(topic), msgtype, typestore=ts,
                                      offered_qos_profiles=self._qos)
        self.checkpoint()
        return conn

    def write(self, conn, bag_time_ns, data):
        self._w.write(conn, int(bag_time_ns), data)
        self.tick()

    def tick(self):
        """Commit if the interval has passed (call it also when no message arrives)."""
        if self._clock() - self._last >= self.interval:
            self.checkpoint()

    def checkpoint(self):
        """Make everything written so far durable, then describe it in metadata.yaml."""
        import os

        st = self._w.storage
        if self.storage == "sqlite3":
            st.conn.commit()
        elif st.chunk.bio.tell():
            st.close_chunk()  # a chunk record on disk holds its messages whole
        if self.storage == "mcap":
            st.bio.flush()
            os.fsync(st.bio.fileno())
        w = self._w
        _write_metadata(self.path, _metadata(self.path, self.storage, w.connections, w.counts,
                                             w.min_timestamp, w.max_timestamp))
        self._last = self._clock()


@contextlib.contextmanager
def open_writer(path, storage: str = "sqlite3", *, overwrite: bool = False,
                qos_depth: int = 1000, commit_interval: float = COMMIT_INTERVAL):
    """A crash-safe rosbag2 writer for a recording: ``with open_writer(p) as w:``.

    ``w.add(topic, msgtype)`` returns a connection, ``w.write(conn, bag_time_ns,
    cdr_bytes)`` stores a message, ``w.tick()`` commits when due. The output is claimed
    (checked and locked, see :mod:`halfcar.outputs`) for the whole recording; it is written in
    place, committed every ``commit_interval`` s (see :class:`RecordingWriter`) and closed
    properly when the block ends, also on KeyboardInterrupt; on other errors what was
    committed stays.
    """
    from rosbags.rosbag2 import Writer

    from .outputs import OutputError, _remove, claim

    plugin = storage_plugin(storage)
    path = Path(path)
    try:
        c = claim([path], (), overwrite).__enter__()
    except OutputError as exc:
        raise BagError(str(exc)) from None
    try:
        if path.exists() or path.is_symlink():
            _remove(path)  # checked replaceable: a bag, a dead recording or an empty folder
        w = Writer(path, version=BAG_VERSION, storage_plugin=plugin)
        w.open()
        rw = RecordingWriter(w, path, storage, commit_interval)
        rw._qos = [default_qos(qos_depth)]
        try:
            yield rw
        except KeyboardInterrupt:
            pass  # keep what was recorded: leave the block normally so the bag closes
        except BaseException:
            with contextlib.suppress(Exception):
                rw.checkpoint()
            with contextlib.suppress(Exception):
                w.abort()
            raise
        w.close()
    finally:
        c.__exit__(None, None, None)


def reindex_bag(path) -> BagInfo:
    """Rebuild ``metadata.yaml`` of a bag whose recorder died (like ``ros2 bag reindex``).

    sqlite3: the database is opened read-write, so sqlite rolls back an unfinished transaction
    from its journal; topics and per-topic counts and times are read from its tables. mcap: the
    complete records are scanned (a torn last chunk is dropped) and the bag is rewritten with an
    index and footer. Returns the bag's new :func:`bag_info`.
    """
    p = Path(path)
    if not p.is_dir():
        raise BagError(f"{p}: not a rosbag2 folder")
    db3 = sorted(p.glob("*.db3"))
    mcaps = sorted(p.glob("*.mcap"))
    if db3:
        _reindex_sqlite(p, db3[0])
    elif mcaps:
        _reindex_mcap(p, mcaps[0])
    else:
        raise BagError(f"{p}: no .db3 or .mcap storage file to reindex")
    return bag_info(p)


def _reindex_sqlite(p: Path, db: Path) -> None:
    import sqlite3
    from types import SimpleNamespace

    from rosbags.rosbag2.metadata import parse_qos

    try:
        con = sqlite3.connect(str(db))
        try:
            con.execute("PRAGMA schema_version").fetchone()  # rolls back a hot journal
            topics = con.execute("SELECT id, name, type, serialization_format, "
                                 "offered_qos_profiles, "
                                 "COALESCE(type_description_hash, '') FROM topics").fetchall()
            stats = {tid: (n, lo, hi) for tid, n, lo, hi in con.execute(
                "SELECT topic_id, COUNT(*), MIN(timestamp), MAX(timestamp) FROM messages "
                "GROUP BY topic_id")}
        finally:
            con.close()
    except sqlite3.DatabaseError as exc:
        raise BagError(f"{db}: cannot reindex ({exc}); the database is damaged beyond its "
                       "journal") from None
    conns, counts, lo, hi = [], {}, [], []
    for tid, name, mt, fmt, qos_text, digest in topics:
        try:
            qos = parse_qos(qos_text) if qos_text else []
        except Exception:
            qos = []
        conns.append(SimpleNamespace(id=tid, topic=name, msgtype=mt, digest=digest,
                                     ext=SimpleNamespace(serialization_format=fmt,
                                                         offered_qos_profiles=qos)))
        n, a, b = stats.get(tid, (0, None, None))
        counts[tid] = n
        if n:
            lo.append(a)
            hi.append(b)
    meta = _metadata(p, "sqlite3", conns, counts, min(lo, default=0), max(hi, default=0))
    # the metadata names the storage file: keep the name the recorder gave it
    meta["rosbag2_bagfile_information"]["relative_file_paths"] = [db.name]
    meta["rosbag2_bagfile_information"]["files"][0]["path"] = db.name
    _write_metadata(p, meta)


def _reindex_mcap(p: Path, mcap: Path) -> None:
    """Scan the complete records of an mcap file and rewrite it as a closed bag."""
    import os
    import shutil
    import struct

    from rosbags.rosbag2 import Writer

    from .outputs import _remove

    data = mcap.read_bytes()
    if len(data) < 8 or data[:5] != b"\x89MCAP":
        raise BagError(f"{mcap}: not an mcap file (no magic); nothing to reindex")
    schemas, channels, msgs = {}, {}, []

    def records(buf, pos, end):
        while pos + 9 <= end:
            op = buf[pos]
            (n,) = struct.unpack_from("<Q", buf, pos + 1)
            if pos + 9 + n > end:
                return  # torn last record: the recorder died while writing it
            yield op, buf[pos + 9:pos + 9 + n]
            pos += 9 + n

    def string(b, i):
        (n,) = struct.unpack_from("<I", b, i)
        return bytes(b[i + 4:i + 4 + n]).decode(), i + 4 + n

    def handle(op, r):
        if op == 0x03:  # Schema
            (sid,) = struct.unpack_from("<H", r, 0)
            name, i = string(r, 2)
            enc, i = string(r, i)
            (n,) = struct.unpack_from("<I", r, i)
            schemas[sid] = (name, enc, bytes(r[i + 4:i + 4 + n]).decode())
        elif op == 0x04:  # Channel
            cid, sid = struct.unpack_from("<HH", r, 0)
            topic, i = string(r, 4)
            enc, i = string(r, i)
            (mlen,) = struct.unpack_from("<I", r, i)
            j, end, meta = i + 4, i + 4 + mlen, {}
            while j < end:
                k, j = string(r, j)
                v, j = string(r, j)
                meta[k] = v
            channels[cid] = (topic, sid, enc, meta)
        elif op == 0x05:  # Message
            cid, _seq, logt, _pub = struct.unpack_from("<HIQQ", r, 0)
            msgs.append((cid, logt, bytes(r[22:])))
        elif op == 0x06:  # Chunk (uncompressed, as recordings write them)
            (_s, _e, _u, _crc) = struct.unpack_from("<QQQI", r, 0)
            comp, i = string(r, 28)
            (n,) = struct.unpack_from("<Q", r, i)
            if comp:
                raise BagError(f"{mcap}: compressed chunks ({comp}) cannot be reindexed")
            inner = bytes(r[i + 8:i + 8 + n])
            for op2, r2 in records(inner, 0, len(inner)):
                handle(op2, r2)

    try:
        for op, r in records(data, 8, len(data)):
            if op in (0x02, 0x0F):  # Footer / DataEnd: the file was closed; index what is there
                break
            handle(op, r)
    except (struct.error, UnicodeDecodeError, IndexError) as exc:  # damage inside a record
        raise BagError(f"{mcap}: cannot reindex: a record before the torn end is damaged "
                       f"({type(exc).__name__}: {exc})") from None
    from rosbags.rosbag2.metadata import parse_qos

    ts = typestore()
    tmp = p.parent / f".{p.name}.reindex"
    _remove(tmp)
    with Writer(tmp, version=BAG_VERSION, storage_plugin=storage_plugin("mcap")) as w:
        out = {}
        for cid, (topic, sid, enc, meta) in sorted(channels.items()):
            mt = schemas.get(sid, ("", "", ""))[0]
            try:
                qos = parse_qos(meta.get("offered_qos_profiles", "")) \
                    if meta.get("offered_qos_profiles") else []
            except Exception:
                qos = []
            known = mt in ts.types
            out[cid] = w.add_connection(topic, mt, typestore=ts if known else None,
                                        msgdef=None if known else schemas.get(
                                            sid, ("", "", ""))[2],
                                        rihs01=None if known else "",
                                        serialization_format=enc or "cdr",
                                        offered_qos_profiles=qos)
        for cid, logt, raw in sorted(msgs, key=lambda m: m[1]):
            if cid in out:
                w.write(out[cid], logt, raw)
    new = tmp / f"{tmp.name}.mcap"
    os.replace(new, mcap)
    meta = (tmp / "metadata.yaml").read_text().replace(new.name, mcap.name)
    (p / ".metadata.yaml.tmp").write_text(meta)
    os.replace(p / ".metadata.yaml.tmp", p / "metadata.yaml")
    shutil.rmtree(tmp)


def write_imu_bag(path, imu: ImuSeries, topic: str = "/imu", storage: str = "sqlite3",
                  extra: dict | None = None, *, truth: TruthSeries | None = None,
                  truth_prefix: str = TRUTH_PREFIX, receive_time=None,
                  overwrite: bool = False) -> Path:
    """Write an IMU stream (and optionally more streams and ground truth) to a rosbag2.

    Parameters
    ----------
    path : bag directory to create.
    imu : samples; written as ``sensor_msgs/msg/Imu`` on ``topic`` (an absent
        ``gyro``/``accel``/``orientation`` as REP-145 "no data": covariance[0] = -1).
    storage : ``"sqlite3"`` or ``"mcap"``.
    extra : ``{topic: ImuSeries | TruthSeries | SpeedSeries | FixSeries}`` further
        streams (a TruthSeries topic is the prefix of its truth topics; a
        SpeedSeries is ``geometry_msgs/msg/TwistStamped``, a FixSeries
        ``sensor_msgs/msg/NavSatFix``).
    truth : ground truth written under ``truth_prefix`` (see the module docstring).
    receive_time : (N,) receive times (s) used as the bag timestamps of ``imu``;
        default: the sample times.
    overwrite : replace an existing bag directory.

    Messages are serialised at once per stream (:func:`imu_cdr`) and written in
    bag-time order (stable for equal times: streams in the order given).
    """
    streams = {normalize_topic(topic): imu}
    for k, v in (extra or {}).items():
        k = normalize_topic(k)
        if k in streams:
            raise ValueError(f"topic {k} given twice")
        streams[k] = v
    if truth is not None:
        streams[normalize_topic(truth_prefix)] = truth
    ts = typestore()
    topics: list[tuple[str, str]] = []   # (topic, msgtype) per connection key
    keys, times, blobs = [], [], []

    def add(topic_name, msgtype, bag_times, data):
        if any(t == topic_name for t, _ in topics):
            raise BagError(f"{path}: topic {topic_name} given twice")
        topics.append((topic_name, msgtype))
        keys.append(np.full(len(data), len(topics) - 1, np.int32))
        times.append(np.asarray(bag_times, np.int64))
        blobs.extend(data)

    for name, series in streams.items():
        if isinstance(series, ImuSeries):
            stamps, data = imu_cdr(series)
            bag_t = stamps
            if series is imu and receive_time is not None:
                rt = np.asarray(receive_time, dtype=float)
                if rt.shape != imu.t.shape:
                    raise ValueError(f"receive_time must have shape {imu.t.shape}; "
                                     f"got {rt.shape}")
                bag_t = seconds_to_ns(rt, int(imu.meta.get("time_offset_ns", 0)))
            add(name, IMU_TYPE, bag_t, data)
        elif isinstance(series, TruthSeries):
            per_topic: dict[tuple[str, str], tuple[list, list]] = {}
            for t_name, mt, ns, msg in truth_messages(series, name):
                tl, dl = per_topic.setdefault((t_name, mt), ([], []))
                tl.append(ns)
                dl.append(ts.serialize_cdr(msg, mt))
            for (t_name, mt), (tl, dl) in per_topic.items():
                add(t_name, mt, tl, dl)
        elif isinstance(series, SpeedSeries):
            # header + twist (linear x y z, angular x y z): the vectorised layout
            ns = seconds_to_ns(series.t, int(series.meta.get("time_offset_ns", 0)))
            vals = np.zeros((ns.size, 6))
            vals[:, 0] = series.speed
            add(name, TWIST_STAMPED, ns, stamped_cdr(ns, series.frame_id, vals))
        elif isinstance(series, FixSeries):
            pairs = list(fix_messages(series))
            add(name, NAV_SAT_FIX, [ns for ns, _ in pairs],
                [ts.serialize_cdr(m, NAV_SAT_FIX) for _, m in pairs])
        else:
            raise TypeError(f"stream {name}: expected ImuSeries, TruthSeries, SpeedSeries or "
                            f"FixSeries, got {type(series).__name__}")
    key = np.concatenate(keys) if keys else np.zeros(0, np.int32)
    tb = np.concatenate(times) if times else np.zeros(0, np.int64)
    # bag-time order; equal times keep the order of streams, then of samples
    order = np.lexsort((np.arange(tb.size), key, tb))
    tbl, keyl = tb.tolist(), key.tolist()
    return write_bag(path, ((*topics[keyl[i]], tbl[i], blobs[i]) for i in order.tolist()),
                     storage, overwrite=overwrite)


# -- reading ----------------------------------------------------------------------------------
@contextlib.contextmanager
def _open_reader(path):
    """Open a bag for reading; any failure becomes a :class:`BagError` naming the file."""
    from rosbags.rosbag2 import Reader

    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"bag {p} does not exist")
    if p.is_file() and p.suffix not in (".mcap", ".db3") and p.name == "metadata.yaml":
        p = p.parent
    try:
        reader = Reader(p)
        reader.open()
    except Exception as exc:  # rosbags, sqlite3, yaml and struct errors alike
        raise BagError(f"{p}: not a readable rosbag2 ({type(exc).__name__}: {exc}); "
                       "the bag may be truncated or corrupt (if its recorder died, "
                       "`halfcar bag reindex` recovers what was committed)") from exc
    try:
        yield reader, p
    except (BagError, GeneratorExit):
        raise
    except Exception as exc:  # metadata that opened but does not describe the file
        raise BagError(f"{p}: not a readable rosbag2 ({type(exc).__name__}: {exc}); "
                       "the bag may be truncated or corrupt") from exc
    finally:
        with contextlib.suppress(Exception):  # a half-opened reader may fail to close
            reader.close()


def deserialize(data, msgtype: str):
    """CDR bytes to a rosbags message, tolerating up to 7 trailing alignment bytes.

    rclpy (Fast CDR) pads an empty trailing sequence of doubles to 8 bytes, e.g.
    a ``sensor_msgs/JointState`` with no ``effort`` as the simulator node sends;
    ``rosbags`` accepts at most 3 such bytes. Anything else still raises.
    """
    from rosbags.serde import SerdeError

    ts = typestore()
    try:
        return ts.deserialize_cdr(data, msgtype)
    except SerdeError as exc:
        if "size mismatch" not in str(exc):
            raise
        msgdef = ts.get_msgdef(msgtype)
        func = msgdef.deserialize_cdr_le if data[1] else msgdef.deserialize_cdr_be
        msg, pos = func(memoryview(data)[4:], 0, msgdef.cls, ts)
        if len(data) - (pos + 4) < 8:
            return msg
        raise


def _topic_list(reader) -> str:
    return ", ".join(f"{c.topic} ({c.msgtype})" for c in reader.connections) or "none"


@dataclass
class TopicInfo:
    name: str
    msgtype: str
    count: int
    serialization_format: str = "cdr"


@dataclass
class BagInfo:
    """Summary of a bag, as :func:`bag_info` returns and ``halfcar bag info`` prints."""

    path: Path
    storage: str
    start_ns: int
    end_ns: int
    message_count: int
    topics: list[TopicInfo]

    @property
    def duration(self) -> float:
        """Seconds from first to last message."""
        return (self.end_ns - self.start_ns) / 1e9 if self.message_count else 0.0

    def to_dict(self) -> dict:
        return {"path": str(self.path), "storage": self.storage, "start_ns": self.start_ns,
                "end_ns": self.end_ns, "duration_s": self.duration,
                "message_count": self.message_count,
                "topics": [vars(t) for t in self.topics]}

    def __str__(self):
        lines = [f"Bag:        {self.path}",
                 f"Storage:    {self.storage}",
                 f"Duration:   {self.duration:.3f} s",
                 f"Start:      {self.start_ns / 1e9:.9f} s",
                 f"End:        {self.end_ns / 1e9:.9f} s",
                 f"Messages:   {self.message_count}",
                 "Topics:"]
        w = max((len(t.name) for t in self.topics), default=0)
        for t in self.topics:
            rate = (t.count - 1) / self.duration if self.duration > 0 and t.count > 1 else 0.0
            lines.append(f"  {t.name:<{w}}  {t.msgtype:<32} {t.count:>7} msgs  {rate:8.2f} Hz")
        return "\n".join(lines)


def _storage_of(path: Path) -> str:
    files = [path] if path.is_file() else list(path.iterdir())
    if any(f.suffix == ".mcap" for f in files):
        return "mcap"
    if any(f.suffix == ".db3" for f in files):
        return "sqlite3"
    return "unknown"


def bag_info(path) -> BagInfo:
    """Topics, types, message counts, time span and storage of a bag (reads metadata only)."""
    with _open_reader(path) as (reader, p):
        topics = [TopicInfo(c.topic, c.msgtype, int(c.msgcount),
                            getattr(c.ext, "serialization_format", "cdr"))
                  for c in reader.connections]
        count = int(reader.message_count)
        start = int(reader.start_time) if count else 0
        end = int(reader.end_time) - 1 if count else 0  # rosbags' end is exclusive
    return BagInfo(p, _storage_of(p), start, end, count, topics)


def iter_messages(path, topics=None, *, raw: bool = False, start_ns=None, stop_ns=None):
    """Yield ``(connection, bag_time_ns, message_or_bytes)`` in bag-time order.

    Checks that as many messages are read as the bag's index promises, so a
    truncated bag is reported, never silently shortened.
    """
    with _open_reader(path) as (reader, p):
        conns = reader.connections
        if topics is not None:
            wanted = {normalize_topic(t) for t in topics}
            missing = wanted - {c.topic for c in conns}
            if missing:
                raise BagError(f"{p}: topic {', '.join(sorted(missing))} not in the bag; "
                               f"topics present: {_topic_list(reader)}")
            conns = [c for c in conns if c.topic in wanted]
        expected = {c.id: int(c.msgcount) for c in conns}
        seen = dict.fromkeys(expected, 0)
        windowed = start_ns is not None or stop_ns is not None
        try:
            for conn, tb, data in reader.messages(connections=conns, start=start_ns,
                                                  stop=stop_ns):
                seen[conn.id] += 1
                yield conn, int(tb), (bytes(data) if raw else deserialize(data, conn.msgtype))
        except BagError:
            raise
        except Exception as exc:
            raise BagError(f"{p}: failed while reading messages ({type(exc).__name__}: {exc}); "
                           "the bag may be truncated or corrupt") from exc
        if not windowed:
            for c in conns:
                if seen[c.id] != expected[c.id]:
                    raise BagError(f"{p}: topic {c.topic}: the bag's index lists "
                                   f"{expected[c.id]} messages but {seen[c.id]} could be read; "
                                   "the bag is truncated or corrupt")


def imu_topics(path) -> list[str]:
    """Names of the ``sensor_msgs/msg/Imu`` topics in a bag."""
    return [t.name for t in bag_info(path).topics if t.msgtype == IMU_TYPE]


def _resolve_imu_topic(path, topic):
    info = bag_info(path)
    present = ", ".join(f"{t.name} ({t.msgtype})" for t in info.topics) or "none"
    if topic is None:
        imus = [t.name for t in info.topics if t.msgtype == IMU_TYPE]
        if len(imus) == 1:
            return imus[0], info
        if not imus:
            raise BagError(f"{info.path}: no {IMU_TYPE} topic in the bag; topics present: "
                           f"{present}")
        raise BagError(f"{info.path}: {len(imus)} {IMU_TYPE} topics ({', '.join(imus)}); "
                       "name the one to read (topic=... / --topic)")
    topic = normalize_topic(topic)
    match = [t for t in info.topics if t.name == topic]
    if not match:
        raise BagError(f"{info.path}: topic {topic} not in the bag; topics present: {present}")
    if match[0].msgtype != IMU_TYPE:
        raise BagError(f"{info.path}: topic {topic} is {match[0].msgtype}, not {IMU_TYPE}")
    return topic, info


def read_raw(path, topic: str):
    """``(bag_time_ns (N,) int64, [CDR bytes])`` of one topic, in bag order.

    The count read is checked against the bag's index (a truncated bag raises
    :class:`BagError`), as :func:`iter_messages` does.
    """
    with _open_reader(path) as (reader, p):
        topic = normalize_topic(topic)
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns:
            raise BagError(f"{p}: topic {topic} not in the bag; topics present: "
                           f"{_topic_list(reader)}")
        expected = sum(int(c.msgcount) for c in conns)
        # no filter when the topic is the whole bag (rosbags' filter costs a join)
        everything = len(conns) == len(reader.connections)
        try:
            rows = list(reader.messages(connections=() if everything else conns))
        except Exception as exc:
            raise BagError(f"{p}: failed while reading messages ({type(exc).__name__}: {exc}); "
                           "the bag may be truncated or corrupt") from exc
    if len(rows) != expected:
        raise BagError(f"{p}: topic {topic}: the bag's index lists {expected} messages but "
                       f"{len(rows)} could be read; the bag is truncated or corrupt")
    tb = np.fromiter((r[1] for r in rows), np.int64, len(rows))
    return tb, [r[2] for r in rows]


def _imu_values_slow(raw, msgtype=IMU_TYPE):
    """Per-message decoding (any byte order or frame ids): ``(stamp, frames, (N, 37))``."""
    n = len(raw)
    stamp, vals, frames = np.empty(n, np.int64), np.empty((n, 37)), set()
    for i, data in enumerate(raw):
        m = deserialize(data, msgtype)
        stamp[i] = _stamp_ns(m.header)
        q, w, a = m.orientation, m.angular_velocity, m.linear_acceleration
        vals[i, 0:4] = (q.x, q.y, q.z, q.w)
        vals[i, 4:13] = m.orientation_covariance
        vals[i, 13:16] = (w.x, w.y, w.z)
        vals[i, 16:25] = m.angular_velocity_covariance
        vals[i, 25:28] = (a.x, a.y, a.z)
        vals[i, 28:37] = m.linear_acceleration_covariance
        frames.add(m.header.frame_id)
    return stamp, sorted(frames), vals


def read_imu(path, topic: str | None = None) -> ImuSeries:
    """Read a ``sensor_msgs/msg/Imu`` topic into an :class:`~halfcar.imu.ImuSeries`.

    ``topic=None`` picks the bag's only Imu topic. Samples keep the bag's order
    (bag time); ``t`` comes from ``header.stamp``. ``meta`` holds ``topic``,
    ``path``, ``storage``, ``time_offset_ns``, ``stamp_ns`` and ``bag_time_ns``
    (int64), the per-message ``covariance`` arrays (N, 9) and ``frame_ids``.
    A field whose covariance[0] is -1 (REP-145 "no data") in every message is
    None (``orientation``, ``gyro`` for an accelerometer-only phone, ``accel``);
    in some messages only: NaN there, with ``meta["<field>_valid"]`` (N,) bool.

    Messages sharing one byte layout (one frame_id, little endian: everything
    written here or by rclpy) are decoded at once with numpy.
    """
    topic, info = _resolve_imu_topic(path, topic)
    bag_t, raw = read_raw(info.path, topic)
    dec = decode_stamped(raw, 37)
    stamp, frames, vals = dec if dec is not None else _imu_values_slow(raw)
    imu = _imu_from_values(stamp, bag_t, frames, vals, topic, info)
    return imu


def _resolve_typed(path, topic, types, what, default=None, exclude_prefix=TRUTH_PREFIX):
    """The topic to read among those of ``types`` (or the named one, checked)."""
    info = bag_info(path)
    present = ", ".join(f"{t.name} ({t.msgtype})" for t in info.topics) or "none"
    kinds = " or ".join(types)
    if topic is not None:
        topic = normalize_topic(topic)
        match = [t for t in info.topics if t.name == topic]
        if not match:
            raise BagError(f"{info.path}: topic {topic} not in the bag; topics present: "
                           f"{present}")
        if match[0].msgtype not in types:
            raise BagError(f"{info.path}: topic {topic} is {match[0].msgtype}; {what} needs "
                           f"{kinds}")
        return match[0], info
    cands = [t for t in info.topics if t.msgtype in types
             and not t.name.startswith(exclude_prefix + "/")]
    named = [t for t in cands if t.name == default]
    if named:
        return named[0], info
    if len(cands) == 1:
        return cands[0], info
    if not cands:
        raise BagError(f"{info.path}: no {what} in the bag (expected {default} or a topic of "
                       f"type {kinds}); topics present: {present}")
    raise BagError(f"{info.path}: {len(cands)} {what} topics "
                   f"({', '.join(t.name for t in cands)}); name the one to read (topic=...)")


def _imu_offset(info) -> int | None:
    """``time_offset_ns`` that :func:`read_imu` gives the bag's only Imu topic (or None).

    Callers that have read the IMU pass its offset instead (``offset_ns=``) and skip this."""
    imus = [t.name for t in info.topics if t.msgtype == IMU_TYPE]
    if len(imus) != 1:
        return None
    return read_imu(info.path, imus[0]).meta["time_offset_ns"]


def read_speed(path, topic: str | None = None, *, offset_ns: int | None = None) -> SpeedSeries:
    """The vehicle speed in a bag: ``t, v = read_speed(bag)`` (s, m/s).

    Takes ``geometry_msgs/msg/TwistStamped`` or ``nav_msgs/msg/Odometry``; the
    speed is ``twist.linear.x`` (``twist.twist.linear.x``), the forward speed in
    the message's (body) frame. ``topic=None``: ``/speed``, else the only such
    topic outside ``/truth``. ``t`` is on the time base of the bag's IMU topic
    (``read_imu(bag).meta["time_offset_ns"]``) unless ``offset_ns`` is given, so
    ``np.interp(imu.t, *read_speed(bag))`` is the speed at the IMU samples.
    Raises :class:`BagError` listing the topics when the bag has no speed.
    """
    conn, info = _resolve_typed(path, topic, SPEED_TYPES, "speed", SPEED_TOPIC)
    bag_t, raw = read_raw(info.path, conn.name)
    dec = decode_stamped(raw, 6) if conn.msgtype == TWIST_STAMPED else None
    if dec is not None:
        stamp, frames, vals = dec
        v = vals[:, 0]
    else:
        stamp, v, frames = np.empty(len(raw), np.int64), np.empty(len(raw)), set()
        for i, data in enumerate(raw):
            m = deserialize(data, conn.msgtype)
            stamp[i] = _stamp_ns(m.header)
            tw = m.twist.twist if conn.msgtype == ODOMETRY else m.twist
            v[i] = tw.linear.x
            frames.add(m.child_frame_id if conn.msgtype == ODOMETRY else m.header.frame_id)
        frames = sorted(frames)
    if offset_ns is None:
        offset_ns = _imu_offset(info)
    off = _split_offset(stamp) if offset_ns is None else int(offset_ns)
    return SpeedSeries((stamp - off) / 1e9, v, frames[0] if frames else "base_link",
                       {"topic": conn.name, "msgtype": conn.msgtype, "path": str(info.path),
                        "time_offset_ns": off, "stamp_ns": stamp, "bag_time_ns": bag_t})


def read_fix(path, topic: str | None = None, *, offset_ns: int | None = None) -> FixSeries:
    """GPS fixes (``sensor_msgs/msg/NavSatFix``; ``/fix`` or the only one) as a FixSeries.

    Time base as in :func:`read_speed`. Fixes with ``position_covariance_type``
    unknown have ``position_covariance`` NaN; none known: None.
    """
    conn, info = _resolve_typed(path, topic, (NAV_SAT_FIX,), "GPS fix", FIX_TOPIC)
    bag_t, raw = read_raw(info.path, conn.name)
    n = len(raw)
    stamp = np.empty(n, np.int64)
    lat, lon, alt, status = np.empty(n), np.empty(n), np.empty(n), np.empty(n, np.int8)
    cov = np.full((n, 9), np.nan)
    frames = set()
    for i, data in enumerate(raw):
        m = deserialize(data, NAV_SAT_FIX)
        stamp[i] = _stamp_ns(m.header)
        lat[i], lon[i], alt[i], status[i] = m.latitude, m.longitude, m.altitude, m.status.status
        if m.position_covariance_type != 0:
            cov[i] = m.position_covariance
        frames.add(m.header.frame_id)
    if offset_ns is None:
        offset_ns = _imu_offset(info)
    off = _split_offset(stamp) if offset_ns is None else int(offset_ns)
    known = np.all(np.isfinite(cov), axis=1)
    return FixSeries((stamp - off) / 1e9, lat, lon, alt, cov if known.any() else None, status,
                     sorted(frames)[0] if frames else "gps",
                     {"topic": conn.name, "path": str(info.path), "time_offset_ns": off,
                      "stamp_ns": stamp, "bag_time_ns": bag_t})


def read_topic(path, topic: str):
    """All messages of one topic: ``(connection msgtype, [(bag_time_ns, message), ...])``."""
    rows, mt = [], None
    for conn, tb, m in iter_messages(path, [topic]):
        mt = conn.msgtype
        rows.append((tb, m))
    return mt, rows


def _truth_arrays(path, topic, msgtype, fields):
    mt, rows = read_topic(path, topic)
    if rows and mt != msgtype:
        raise BagError(f"{path}: topic {topic} is {mt}, not {msgtype}")
    stamp = np.array([_stamp_ns(m.header) for _, m in rows], dtype=np.int64)
    cols = [np.array([f(m) for _, m in rows], dtype=float).reshape(len(rows), -1)
            for f in fields]
    return stamp, cols


def read_truth(path, prefix: str = TRUTH_PREFIX) -> TruthSeries:
    """Read the ground-truth topics under ``prefix`` back into a :class:`TruthSeries`.

    Works for bags written here and for bags recorded from the simulator node
    (which have no ``imu_acceleration``: it is then None).
    """
    prefix = normalize_topic(prefix).rstrip("/")
    info = bag_info(path)
    names = {t.name for t in info.topics}
    missing = [f"{prefix}/{k}" for k in TRUTH_TOPICS if f"{prefix}/{k}" not in names]
    if missing:
        present = ", ".join(f"{t.name} ({t.msgtype})" for t in info.topics) or "none"
        raise BagError(f"{info.path}: ground-truth topic {', '.join(missing)} not in the bag; "
                       f"topics present: {present}")
    got = {
        "pitch": _truth_arrays(info.path, f"{prefix}/pitch", VECTOR3_STAMPED,
                               [lambda m: m.vector.y]),
        "twist": _truth_arrays(info.path, f"{prefix}/twist", TWIST_STAMPED,
                               [lambda m: m.twist.linear.z, lambda m: m.twist.angular.y]),
        "vertical_acceleration": _truth_arrays(
            info.path, f"{prefix}/vertical_acceleration", ACCEL_STAMPED,
            [lambda m: m.accel.linear.z, lambda m: m.accel.angular.y]),
        "travel": _truth_arrays(info.path, f"{prefix}/travel", JOINT_STATE,
                                [lambda m: _joint(m, "position"),
                                 lambda m: _joint(m, "velocity")]),
    }
    imu_topic = f"{prefix}/{TRUTH_IMU_TOPIC[0]}"
    if imu_topic in names:
        got["imu"] = _truth_arrays(info.path, imu_topic, ACCEL_STAMPED,
                                   [lambda m: (m.accel.linear.x, m.accel.linear.y,
                                               m.accel.linear.z)])
    stamp = got["pitch"][0]
    for k, (st, _) in got.items():
        if st.shape != stamp.shape or np.any(st != stamp):
            raise BagError(f"{info.path}: truth topic {k} is not stamped like {prefix}/pitch; "
                           "cannot align the ground truth")
    offset = _split_offset(stamp)
    theta = got["pitch"][1][0][:, 0]
    hv, w = (c[:, 0] for c in got["twist"][1])
    ha, dw = (c[:, 0] for c in got["vertical_acceleration"][1])
    pos, vel = got["travel"][1]
    imu = got["imu"][1][0] if "imu" in got else None
    return TruthSeries((stamp - offset) / 1e9, -theta, -w, -dw, hv, ha, pos, vel, imu,
                       meta={"time_offset_ns": offset, "path": str(info.path)})


def _joint(m, field_name):
    """Front/rear values of a travel JointState, by joint name."""
    vals = dict(zip(m.name, getattr(m, field_name), strict=False))
    try:
        return [vals[j] for j in TRAVEL_JOINTS]
    except KeyError:
        raise BagError(f"travel JointState lacks joint(s) {TRAVEL_JOINTS}; has {list(m.name)}"
                       ) from None


def convert_bag(src, dst, storage: str, *, overwrite: bool = False) -> Path:
    """Copy every message of ``src`` into a new bag ``dst`` with ``storage``, unchanged.

    The serialized bytes, bag timestamps, message definitions and offered QoS
    profiles are copied as they are. ``dst`` follows :mod:`halfcar.outputs`: checked before
    reading (never the source, inside it or around it; an existing one only with
    ``overwrite``), written beside and renamed into place when complete.
    """
    from rosbags.rosbag2 import Writer

    from .outputs import claim

    plugin = storage_plugin(storage)
    dst = Path(dst)
    with claim([dst], [src], overwrite) as c:
        with _open_reader(src) as (reader, p):
            conns = list(reader.connections)
        with c.stage(dst) as tmp, Writer(tmp, version=BAG_VERSION, storage_plugin=plugin) as w:
            out = {}
            for c_ in conns:
                msgdef = getattr(c_.msgdef, "data", None) or None
                known = c_.msgtype in typestore().types
                out[c_.id] = w.add_connection(
                    c_.topic, c_.msgtype,
                    msgdef=None if known and not (msgdef and c_.digest) else msgdef,
                    rihs01=c_.digest if msgdef and c_.digest else None,
                    typestore=typestore() if known else None,
                    serialization_format=getattr(c_.ext, "serialization_format", "cdr"),
                    offered_qos_profiles=getattr(c_.ext, "offered_qos_profiles", []))
            for conn, tb, data in iter_messages(p, raw=True):
                w.write(out[conn.id], tb, data)
    return dst
