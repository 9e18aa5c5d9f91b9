"""rosbag2 formats shared by the readers and writers: types, topics, stamps, CDR, errors.

Built on ``rosbags`` with the ROS 2 Jazzy typestore, so what is written here is
the CDR ``rclpy.serialization.serialize_message`` produces (byte for byte, up to
the alignment padding rclpy leaves uninitialised) and plays with ``ros2 bag
play``; and what ``ros2 bag record`` writes reads here without DDS. Storage:
``sqlite3`` (``.db3``) or ``mcap``.

Conventions
-----------
* ``sensor_msgs/msg/Imu`` in REP-103/REP-145: ``linear_acceleration`` is the
  specific force (+9.81 on z at rest), ``angular_velocity`` in rad/s,
  ``orientation`` the IMU-to-world quaternion. An :class:`~halfcar.sim.imu.ImuSeries`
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

import functools

import numpy as np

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
