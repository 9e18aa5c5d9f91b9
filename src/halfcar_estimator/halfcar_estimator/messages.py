"""Conversions between ROS messages and the estimator's arrays (message classes, no node).

Output mapping (all in the vehicle frame ``output_frame``, REP-103, stamped with
the input sample's stamp):

``imu/data`` — ``sensor_msgs/Imu``
    ``orientation``: roll, pitch and the integrated (drifting) yaw, vehicle to
    world; ``orientation_covariance``: diag(roll_var, pitch_var, YAW_VARIANCE)
    (yaw is unobserved without a magnetometer). ``angular_velocity``: vehicle-frame
    rates, bias-corrected on x and y; ``linear_acceleration``: vehicle-frame
    specific force (gravity included, as the input). Covariances from the noise model.
``pitch`` — ``geometry_msgs/Vector3Stamped``
    ``x`` roll, ``y`` pitch (REP-103: + nose-down), ``z`` yaw, rad; the same layout
    as the simulator's ``truth/pitch``. Variances are on ``imu/data``.
``vertical_acceleration`` — ``geometry_msgs/AccelWithCovarianceStamped``
    ``accel.linear.z``: world-z acceleration of the sensor point, gravity removed
    (m/s^2); ``accel.angular.y``: pitch angular acceleration (rad/s^2, REP-103).
    Covariance diagonal: those two variances; NOT_ESTIMATED_VARIANCE elsewhere.
"""

from __future__ import annotations

import math
import struct

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import AccelWithCovarianceStamped, Vector3Stamped
from sensor_msgs.msg import Imu

#: Variance reported for the unobserved yaw (rad^2).
YAW_VARIANCE = 1e3
#: Variance reported for fields the estimator does not estimate.
NOT_ESTIMATED_VARIANCE = 1e6


def stamp_to_seconds(stamp) -> float:
    return stamp.sec + 1e-9 * stamp.nanosec


def seconds_to_stamp(t: float) -> Time:
    ns = int(round(t * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def imu_to_arrays(msg: Imu):
    """(t, accel, gyro, orientation or None) of an input ``sensor_msgs/Imu``.

    The orientation is used only when present by REP-145 (``orientation_covariance[0]
    != -1``) and nonzero.
    """
    a, w, q = msg.linear_acceleration, msg.angular_velocity, msg.orientation
    quat = None
    if msg.orientation_covariance[0] != -1.0 and (q.x or q.y or q.z or q.w):
        quat = (q.x, q.y, q.z, q.w)
    return stamp_to_seconds(msg.header.stamp), (a.x, a.y, a.z), (w.x, w.y, w.z), quat


_HEAD = struct.Struct("<iII")  # stamp sec, nanosec, frame_id length (after 4 bytes)
_VALUES = struct.Struct("<37d")  # orientation, its covariance, gyro, cov, accel, cov


def _imu_cdr_one(b):
    """``(sample, stamp_ns)`` of one little-endian CDR ``sensor_msgs/Imu``, or None for
    another layout. The layout is :func:`halfcar.io.bag_format.decode_stamped`'s (37 doubles after
    the header, 8-aligned); for one message struct is ~20x cheaper than numpy records."""
    if len(b) < 16 or b[0] != 0 or b[1] != 1:
        return None
    sec, nsec, slen = _HEAD.unpack_from(b, 4)
    off = 4 + -(-(12 + slen) // 8) * 8
    if len(b) != off + _VALUES.size:
        return None
    v = _VALUES.unpack_from(b, off)
    q = v[0:4] if v[4] != -1.0 and (v[0] or v[1] or v[2] or v[3]) else None
    return (sec + 1e-9 * nsec, v[25:28], v[13:16], q), sec * 1_000_000_000 + nsec


def imu_cdr_to_arrays(raw: list) -> tuple[list, list]:
    """What :func:`imu_to_arrays` gives for each of the serialised ``sensor_msgs/Imu``
    messages ``raw`` (CDR bytes, as a raw subscription takes them), and their exact stamps:
    ``([(t, accel, gyro, orientation or None), ...], [stamp in ns, ...])``.

    A few messages are unpacked one by one (struct); more in one vectorised decode
    (:func:`halfcar.io.bag_format.decode_stamped`, the reader of these bytes) when they share a
    layout; rclpy's deserialiser takes any other. Building rclpy's Python message objects
    was most of what an Imu callback cost.
    """
    if len(raw) <= 4:
        one = [_imu_cdr_one(bytes(r)) for r in raw]
        if all(o is not None for o in one):
            return [o[0] for o in one], [o[1] for o in one]
        dec = None
    else:
        from halfcar.io.bag_format import decode_stamped

        dec = decode_stamped([bytes(r) for r in raw], 37)
    if dec is None:
        from rclpy.serialization import deserialize_message

        msgs = [deserialize_message(bytes(r), Imu) for r in raw]
        return ([imu_to_arrays(m) for m in msgs],
                [m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec for m in msgs])
    stamp, _, vals = dec
    t = (stamp // 1_000_000_000) + 1e-9 * (stamp % 1_000_000_000)  # as stamp_to_seconds
    has_q = (vals[:, 4] != -1.0) & np.any(vals[:, 0:4] != 0.0, axis=1)
    out = []
    for i, (ti, v) in enumerate(zip(t.tolist(), vals.tolist(), strict=True)):
        out.append((ti, tuple(v[25:28]), tuple(v[13:16]),
                    tuple(v[0:4]) if has_q[i] else None))
    return out, stamp.tolist()


def ns_to_stamp(ns: int) -> Time:
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nsec)


def imu_series_messages(imu, frame_id: str | None = None, with_covariance: bool = True):
    """``sensor_msgs/Imu`` messages of an :class:`halfcar.sim.imu.ImuSeries` (in its order)."""
    out = []
    frame = frame_id or imu.frame_id
    noise = imu.meta.get("noise")
    acc_cov = [0.0] * 9
    gyr_cov = [0.0] * 9
    if with_covariance and noise is not None:
        acc_cov = [noise.accel_std ** 2, 0, 0, 0, noise.accel_std ** 2, 0, 0, 0,
                   noise.accel_std ** 2]
        gyr_cov = [noise.gyro_std ** 2, 0, 0, 0, noise.gyro_std ** 2, 0, 0, 0,
                   noise.gyro_std ** 2]
    for i in range(len(imu)):
        m = Imu()
        m.header.stamp = seconds_to_stamp(float(imu.t[i]))
        m.header.frame_id = frame
        m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z = (
            float(v) for v in imu.accel[i])
        m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = (
            float(v) for v in imu.gyro[i])
        m.linear_acceleration_covariance = [float(c) for c in acc_cov]
        m.angular_velocity_covariance = [float(c) for c in gyr_cov]
        if imu.orientation is None:
            m.orientation_covariance[0] = -1.0
        else:
            m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w = (
                float(v) for v in imu.orientation[i])
        out.append(m)
    return out


def _quat(roll, pitch, yaw):
    """Vehicle-to-world quaternion (x, y, z, w) of REP-103 ZYX Euler angles."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)


class OutputMessages:
    """The three output messages, allocated once and refilled per sample.

    rclpy serialises a message inside ``publish``, so reusing the objects is safe
    and saves most of the per-sample construction cost.
    """

    def __init__(self):
        self.imu = Imu()
        self.pitch = Vector3Stamped()
        self.accel = AccelWithCovarianceStamped()
        self._acc_cov = np.zeros(36)
        self._acc_cov[::7] = NOT_ESTIMATED_VARIANCE

    def fill(self, stamp, frame_id: str, out, gyro_var: float, accel_var: float):
        """(imu/data, pitch, vertical_acceleration) for one pipeline output."""
        e = out.estimate
        imu = self.imu
        imu.header.stamp = stamp
        imu.header.frame_id = frame_id
        o = imu.orientation
        o.x, o.y, o.z, o.w = _quat(e.roll, e.pitch, e.yaw)
        imu.orientation_covariance = [e.roll_var, 0.0, 0.0, 0.0, e.pitch_var, 0.0, 0.0, 0.0,
                                      YAW_VARIANCE]
        g, a = out.gyro, out.accel
        v = imu.angular_velocity
        v.x, v.y, v.z = float(g[0]), float(g[1]), float(g[2])
        v = imu.linear_acceleration
        v.x, v.y, v.z = float(a[0]), float(a[1]), float(a[2])
        imu.angular_velocity_covariance = [gyro_var, 0.0, 0.0, 0.0, e.pitch_rate_var, 0.0,
                                           0.0, 0.0, gyro_var]
        imu.linear_acceleration_covariance = [accel_var, 0.0, 0.0, 0.0, accel_var, 0.0, 0.0,
                                              0.0, accel_var]

        pitch = self.pitch
        pitch.header = imu.header
        pitch.vector.x, pitch.vector.y, pitch.vector.z = e.roll, e.pitch, e.yaw

        acc = self.accel
        acc.header = imu.header
        acc.accel.accel.linear.z = e.vertical_acceleration
        acc.accel.accel.angular.y = e.pitch_acceleration
        self._acc_cov[14] = e.vertical_acceleration_var
        self._acc_cov[28] = e.pitch_acceleration_var
        acc.accel.covariance = self._acc_cov
        return imu, pitch, acc


def output_messages(stamp, frame_id: str, out, gyro_var: float, accel_var: float):
    """(imu/data, pitch, vertical_acceleration) as new messages for one pipeline output."""
    return OutputMessages().fill(stamp, frame_id, out, gyro_var, accel_var)
