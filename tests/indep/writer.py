"""Write a generated drive in the forms the tools take: a rosbag2 and a scenario YAML.

Independent of ``halfcar.io.bag_read``: plain ``rosbags`` (Jazzy typestore, sqlite3 storage), one
``sensor_msgs/msg/Imu`` topic, header stamps on a wall-clock epoch as a phone's are. The
scenario follows docs/scenario.md and says only what a user would know: a datasheet vehicle
(somewhat off the truth), a GPS speed, the bump, the nominal rate, a level mount at the CoG.
It is silent about the effect and about the sensor chain.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from .effects import Bump
from .sensor import Samples

#: Header stamps start here (s since the Unix epoch): 2026-01-01, as a phone's clock would.
EPOCH = 1_767_225_600
IMU_TYPE = "sensor_msgs/msg/Imu"


def write_bag(path, samples: Samples, *, topic: str = "/imu", frame_id: str = "phone_imu",
              noise: tuple[float, float] | None = None) -> Path:
    """Write ``samples`` to a new rosbag2 folder ``path`` (refuses an existing one)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    if path.exists():
        raise FileExistsError(f"{path} exists; not overwriting it")
    ts = get_typestore(Stores.ROS2_JAZZY)
    T = ts.types
    Imu, Header, Time = T[IMU_TYPE], T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    Quat, Vec3 = T["geometry_msgs/msg/Quaternion"], T["geometry_msgs/msg/Vector3"]
    ns = (EPOCH * 1_000_000_000 + np.rint(samples.stamps * 1e9)).astype(np.int64)
    a_var, g_var = (0.0, 0.0) if noise is None else (noise[0] ** 2, noise[1] ** 2)
    cov_a = np.diag([a_var] * 3).ravel().astype(np.float64)
    cov_g = np.diag([g_var] * 3).ravel().astype(np.float64)
    cov_o = (np.array([-1.0] + [0.0] * 8) if samples.orientation is None
             else np.diag([1e-4] * 3).ravel()).astype(np.float64)
    quat = samples.orientation
    with Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        conn = w.add_connection(topic, IMU_TYPE, typestore=ts)
        for i in range(ns.size):
            q = (0.0, 0.0, 0.0, 1.0) if quat is None else quat[i]
            a, g = samples.accel[i], samples.gyro[i]
            msg = Imu(
                header=Header(stamp=Time(sec=int(ns[i] // 1_000_000_000),
                                         nanosec=int(ns[i] % 1_000_000_000)), frame_id=frame_id),
                orientation=Quat(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
                orientation_covariance=cov_o,
                angular_velocity=Vec3(x=float(g[0]), y=float(g[1]), z=float(g[2])),
                angular_velocity_covariance=cov_g,
                linear_acceleration=Vec3(x=float(a[0]), y=float(a[1]), z=float(a[2])),
                linear_acceleration_covariance=cov_a,
            )
            # Received a little after the stamp, as a recorder on the phone's bridge would.
            w.write(conn, int(ns[i]) + 3_000_000, ts.serialize_cdr(msg, IMU_TYPE))
    return path


def read_bag(path):
    """``(stamps_s, accel, gyro, quat)`` back from a bag written by :func:`write_bag`."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    rows = []
    with Reader(Path(path)) as r:
        for conn, _, raw in r.messages():
            m = ts.deserialize_cdr(raw, conn.msgtype)
            st = m.header.stamp.sec - EPOCH + 1e-9 * m.header.stamp.nanosec
            a, g, o = m.linear_acceleration, m.angular_velocity, m.orientation
            rows.append([st, a.x, a.y, a.z, g.x, g.y, g.z, o.x, o.y, o.z, o.w])
    arr = np.array(rows)
    return arr[:, 0], arr[:, 1:4], arr[:, 4:7], arr[:, 7:11]


def write_scenario(path, *, vehicle: dict, speed: float, bump: Bump, rate: float,
                   name: str, topic: str = "/imu") -> Path:
    """A scenario YAML (docs/scenario.md) with what the user knows, nothing about the effect."""
    data = {
        "name": name,
        "vehicle": {k: float(v) for k, v in vehicle.items()},
        "speed": float(round(speed, 3)),
        "road": {"type": "bump", "height": float(bump.height), "width": float(bump.width)},
        "imu": {"rate": float(rate), "topic": topic,
                "mount": {"position": [0.0, 0.0, 0.0], "rpy_deg": [0.0, 0.0, 0.0]}},
    }
    path = Path(path)
    path.write_text("# An independent drive (tests/indep): what a user would know of it.\n"
                    + yaml.safe_dump(data, sort_keys=False))
    return path
