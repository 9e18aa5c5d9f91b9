"""Roads and speed for the independent generator (tests/indep), written apart from halfcar.

Nothing here imports ``halfcar``: each road is written from its geometry and offers what
:func:`indep.car.integrate` asks of a road (``start``, ``kinks(patch_length)``,
``height_slope(x, patch_length)``; point contact only). Used by the road-shape, speed-profile
and rough-road tests to make drives the project did not make.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from indep.effects import Bump as ParabolaBump  # noqa: F401  (the paper's bump: one copy)


def _where(cond, a, b):
    return (a if cond else b) if np.ndim(cond) == 0 else np.where(cond, a, b)


@dataclass(frozen=True)
class TableHump:
    """A speed table: up a straight ramp of ``ramp`` m to ``height`` m, flat for the rest,
    down over ``ramp`` m; ``length`` m in all from ``start``."""

    height: float = 0.06
    length: float = 0.6
    ramp: float = 0.15
    start: float = 5.0

    def kinks(self, patch_length: float = 0.0) -> list[float]:
        assert patch_length == 0.0, "point contact only"
        s, r, L = self.start, self.ramp, self.length
        return [s, s + r, s + L - r, s + L]

    def height_slope(self, x, patch_length: float = 0.0):
        s, r, L, H = self.start, self.ramp, self.length, self.height
        d = x - s
        up = (d >= 0) & (d < r)
        top = (d >= r) & (d < L - r)
        down = (d >= L - r) & (d <= L)
        k = H / r
        h = _where(up, k * d, _where(top, H, _where(down, k * (L - d), 0.0)))
        slope = _where(up, k, _where(down, -k, 0.0))
        return h, slope


@dataclass(frozen=True)
class RoughRoad:
    """A random road of ISO 8608 class ``road_class`` plus an optional obstacle ``on_top``.

    ISO 8608 (2016), displacement PSD ``Gd(n) = Gd(n0) (n / n0)^-2`` with ``n0 = 0.1``
    cycles/m and ``Gd(n0)`` = 16, 64, 256 x 1e-6 m^3 for classes A, B, C (each class four
    times the last); realised as ``sum_i a_i cos(2 pi n_i x + p_i)`` over ``n_waves``
    log-spaced bands of ``n_min .. n_max`` with ``a_i = sqrt(2 Gd(n_i) dn_i)``.
    The obstacle's kinks are the only kinks (the random part is smooth).
    """

    road_class: str = "C"
    seed: int = 1
    on_top: object = None
    n_min: float = 0.05
    n_max: float = 3.0
    n_waves: int = 80
    start: float = 5.0
    _w: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        gd0 = {"A": 16e-6, "B": 64e-6, "C": 256e-6, "D": 1024e-6}[self.road_class]
        edges = np.geomspace(self.n_min, self.n_max, self.n_waves + 1)
        n = np.sqrt(edges[1:] * edges[:-1])
        amp = np.sqrt(2 * gd0 * (n / 0.1) ** -2 * np.diff(edges))
        phase = np.random.default_rng(self.seed).uniform(0, 2 * np.pi, n.size)
        object.__setattr__(self, "_w", (2 * np.pi * n, amp, phase))
        if self.on_top is not None:
            object.__setattr__(self, "start", self.on_top.start)

    def kinks(self, patch_length: float = 0.0) -> list[float]:
        # the integrator's road span: everywhere (the random part is never zero)
        inner = self.on_top.kinks(patch_length) if self.on_top is not None else []
        return [-1e6, *inner, 1e6]

    def height_slope(self, x, patch_length: float = 0.0):
        k, a, p = self._w
        arg = np.multiply.outer(x, k) + p
        h = np.cos(arg) @ a
        s = -(np.sin(arg) @ (a * k))
        if self.on_top is not None:
            h2, s2 = self.on_top.height_slope(x, patch_length)
            h, s = h + h2, s + s2
        return (float(h), float(s)) if np.ndim(x) == 0 else (h, s)


def write_drive_bag(path, samples, speed_t, speed, *, epoch: int = 1_767_225_600):
    """A rosbag2 (sqlite3) with the phone's ``/imu`` (``sensor_msgs/msg/Imu``) and a GPS-like
    ``/speed`` (``geometry_msgs/msg/TwistStamped``, forward speed in ``twist.linear.x``),
    header stamps on one wall-clock epoch; ``samples`` as :func:`indep.sensor.measure` gives."""
    from pathlib import Path

    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    T = ts.types
    imu_t, tw_t = "sensor_msgs/msg/Imu", "geometry_msgs/msg/TwistStamped"
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    Quat, V3 = T["geometry_msgs/msg/Quaternion"], T["geometry_msgs/msg/Vector3"]

    def stamp(s):
        ns = int(epoch * 1_000_000_000 + round(float(s) * 1e9))
        return ns, Header(stamp=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000),
                          frame_id="phone")

    cov = np.zeros(9)
    msgs = []
    for i, st in enumerate(samples.stamps):
        ns, h = stamp(st)
        a, g = samples.accel[i], samples.gyro[i]
        m = T[imu_t](header=h, orientation=Quat(x=0.0, y=0.0, z=0.0, w=1.0),
                     orientation_covariance=np.array([-1.0] + [0.0] * 8),
                     angular_velocity=V3(x=float(g[0]), y=float(g[1]), z=float(g[2])),
                     angular_velocity_covariance=cov,
                     linear_acceleration=V3(x=float(a[0]), y=float(a[1]), z=float(a[2])),
                     linear_acceleration_covariance=cov)
        msgs.append((ns, "imu", m))
    for st, v in zip(speed_t, speed, strict=True):
        ns, h = stamp(st)
        m = T[tw_t](header=h, twist=T["geometry_msgs/msg/Twist"](
            linear=V3(x=float(v), y=0.0, z=0.0), angular=V3(x=0.0, y=0.0, z=0.0)))
        msgs.append((ns, "speed", m))
    msgs.sort(key=lambda x: x[0])
    with Writer(Path(path), version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        conns = {"imu": w.add_connection("/imu", imu_t, typestore=ts),
                 "speed": w.add_connection("/speed", tw_t, typestore=ts)}
        types = {"imu": imu_t, "speed": tw_t}
        for ns, k, m in msgs:
            w.write(conns[k], ns + 2_000_000, ts.serialize_cdr(m, types[k]))
    return Path(path)
