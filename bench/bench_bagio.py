"""Bag I/O: ``write_imu_bag`` / ``read_imu`` against plain rosbags on the same Imu messages.

Baselines, measured in the same run on the same data (N messages, default 100 000
at 400 Hz, frame ``imu_link``, noise covariances, no orientation):

* **rosbags write**: what a rosbags user writes for arrays of samples: one
  ``sensor_msgs/msg/Imu`` per sample from the typestore's classes,
  ``typestore.serialize_cdr`` and ``Writer.write``;
* **rosbags read**: ``Reader.messages`` + ``typestore.deserialize_cdr`` of each
  message into numpy arrays (t, accel, gyro, the three covariances);
* **storage floor**: ``Writer.write`` of bytes serialised beforehand /
  ``Reader.messages`` without decoding (what any writer/reader on rosbags pays).

Medians with min-max over ``--repeat`` runs; ratio = baseline time / ours (> 1:
ours is faster). Prints the machine (CPU, cores, load) first.

    .venv/bin/python bench/bench_bagio.py [--n 100000] [--repeat 5]
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from halfcar.io import bag_format, bag_read, bag_write
from halfcar.sim.imu import IMU_NOISE, ImuSeries


def machine() -> str:
    cpu = platform.processor() or "?"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    from importlib.metadata import version

    load = os.getloadavg()
    return (f"{cpu}; {os.cpu_count()} cores; load {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; "
            f"python {platform.python_version()}; numpy {np.__version__}; rosbags "
            f"{version('rosbags')}")


def timed(fn, repeat):
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def fmt(times, n):
    med = statistics.median(times)
    return f"{med * 1e3:8.1f} ms [{min(times) * 1e3:.1f}-{max(times) * 1e3:.1f}] " \
           f"{n / med / 1e3:7.1f} kmsg/s"


def rosbags_write(path, imu, storage):
    """Plain rosbags: message objects, serialize_cdr, Writer.write."""
    from rosbags.rosbag2 import Writer

    ts = bag_format.typestore()
    T = ts.types
    Imu, Header = T[bag_format.IMU_TYPE], T["std_msgs/msg/Header"]
    Time = T["builtin_interfaces/msg/Time"]
    Quat, Vec3 = T["geometry_msgs/msg/Quaternion"], T["geometry_msgs/msg/Vector3"]
    ns = np.rint(imu.t * 1e9).astype(np.int64)
    acc_cov = np.diag([IMU_NOISE.accel_std ** 2] * 3).ravel()
    gyr_cov = np.diag([IMU_NOISE.gyro_std ** 2] * 3).ravel()
    ori_cov = np.zeros(9)
    ori_cov[0] = -1.0
    if path.exists():
        shutil.rmtree(path)
    plugin = bag_format.storage_plugin(storage)
    with Writer(path, version=bag_format.BAG_VERSION, storage_plugin=plugin) as w:
        conn = w.add_connection("/imu", bag_format.IMU_TYPE, typestore=ts)
        for i in range(len(imu)):
            a, g = imu.accel[i], imu.gyro[i]
            msg = Imu(header=Header(stamp=Time(sec=int(ns[i] // 10**9),
                                               nanosec=int(ns[i] % 10**9)), frame_id="imu_link"),
                      orientation=Quat(x=0.0, y=0.0, z=0.0, w=1.0), orientation_covariance=ori_cov,
                      angular_velocity=Vec3(x=float(g[0]), y=float(g[1]), z=float(g[2])),
                      angular_velocity_covariance=gyr_cov,
                      linear_acceleration=Vec3(x=float(a[0]), y=float(a[1]), z=float(a[2])),
                      linear_acceleration_covariance=acc_cov)
            w.write(conn, int(ns[i]), ts.serialize_cdr(msg, bag_format.IMU_TYPE))


def rosbags_write_floor(path, raw, ns, storage):
    from rosbags.rosbag2 import Writer

    if path.exists():
        shutil.rmtree(path)
    plugin = bag_format.storage_plugin(storage)
    with Writer(path, version=bag_format.BAG_VERSION, storage_plugin=plugin) as w:
        conn = w.add_connection("/imu", bag_format.IMU_TYPE, typestore=bag_format.typestore())
        for t, d in zip(ns, raw, strict=True):
            w.write(conn, t, d)


def rosbags_read(path):
    """Plain rosbags: Reader.messages, deserialize_cdr, arrays."""
    from rosbags.rosbag2 import Reader

    ts = bag_format.typestore()
    with Reader(path) as r:
        n = r.message_count
        t = np.empty(n, np.int64)
        acc, gyr = np.empty((n, 3)), np.empty((n, 3))
        cov = np.empty((n, 3, 9))
        for i, (conn, _, data) in enumerate(r.messages()):
            m = ts.deserialize_cdr(data, conn.msgtype)
            t[i] = m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
            a, g = m.linear_acceleration, m.angular_velocity
            acc[i] = (a.x, a.y, a.z)
            gyr[i] = (g.x, g.y, g.z)
            cov[i, 0] = m.orientation_covariance
            cov[i, 1] = m.angular_velocity_covariance
            cov[i, 2] = m.linear_acceleration_covariance
    return t, acc, gyr


def rosbags_read_floor(path):
    from rosbags.rosbag2 import Reader

    with Reader(path) as r:
        for _ in r.messages():
            pass


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100_000)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args(argv)
    n = args.n
    rng = np.random.default_rng(0)
    imu = ImuSeries(np.arange(n) / 400.0, rng.normal(0, 1, (n, 3)) + [0, 0, 9.81],
                    rng.normal(0, 0.1, (n, 3)), None, "imu_link", meta={"noise": IMU_NOISE})
    print(f"machine: {machine()}")
    print(f"{n} sensor_msgs/Imu messages; median [min-max] of {args.repeat} runs")
    tmp = Path(tempfile.mkdtemp())
    try:
        ns, raw = bag_write.imu_cdr(imu)
        ns = ns.tolist()
        for storage in bag_format.STORAGES:
            ours_p, base_p, floor_p = tmp / f"ours_{storage}", tmp / f"base_{storage}", \
                tmp / f"floor_{storage}"
            w_ours = timed(lambda p=ours_p, s=storage: bag_write.write_imu_bag(p, imu, storage=s,
                                                                            overwrite=True),
                           args.repeat)
            w_base = timed(lambda p=base_p, s=storage: rosbags_write(p, imu, s), args.repeat)
            w_floor = timed(lambda p=floor_p, s=storage: rosbags_write_floor(p, raw, ns, s),
                            args.repeat)
            r_ours = timed(lambda p=ours_p: bag_read.read_imu(p), args.repeat)
            r_base = timed(lambda p=base_p: rosbags_read(p), args.repeat)
            r_floor = timed(lambda p=floor_p: rosbags_read_floor(p), args.repeat)
            # same content either way
            a, b = bag_read.read_imu(ours_p), rosbags_read(base_p)
            assert np.array_equal(a.meta["stamp_ns"], b[0]) and np.array_equal(a.accel, b[1])
            size = sum(f.stat().st_size for f in ours_p.iterdir())
            print(f"{storage}: {size / n:.0f} B/msg")
            print(f"  write_imu_bag            {fmt(w_ours, n)}")
            print(f"  rosbags Writer           {fmt(w_base, n)}   ratio "
                  f"{statistics.median(w_base) / statistics.median(w_ours):.2f}x")
            print(f"  rosbags Writer, bytes    {fmt(w_floor, n)}   (storage floor)")
            print(f"  read_imu                 {fmt(r_ours, n)}")
            print(f"  rosbags Reader           {fmt(r_base, n)}   ratio "
                  f"{statistics.median(r_base) / statistics.median(r_ours):.2f}x")
            print(f"  rosbags Reader, bytes    {fmt(r_floor, n)}   (storage floor)")
    finally:
        shutil.rmtree(tmp)


if __name__ == "__main__":
    main()
