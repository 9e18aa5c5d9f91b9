"""Bag I/O throughput: write_imu_bag / read_imu for a 400 Hz, 30 s IMU stream (12 000 msgs).

Baseline, measured in the same run: rclpy's own ``serialize_message`` /
``deserialize_message`` of the same messages (no storage at all), so the
ratios say what storage + numpy conversion cost on top of CDR alone.
"""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from halfcar import bagio
from halfcar.imu import IMU_NOISE, ImuSeries

N = 12_000


def best(fn, repeat=3):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main():
    rng = np.random.default_rng(0)
    imu = ImuSeries(np.arange(N) / 400.0, rng.normal(0, 1, (N, 3)) + [0, 0, 9.81],
                    rng.normal(0, 0.1, (N, 3)), None, "imu_link", meta={"noise": IMU_NOISE})
    tmp = Path(tempfile.mkdtemp())
    try:
        from rclpy.serialization import deserialize_message, serialize_message
        from sensor_msgs.msg import Imu

        msgs = []
        for stamp, _ in bagio.imu_messages(imu):
            m = Imu()
            m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp, 10**9)
            m.header.frame_id = "imu_link"
            msgs.append(m)
        raw = [serialize_message(m) for m in msgs]
        t_ser = best(lambda: [serialize_message(m) for m in msgs])
        t_des = best(lambda: [deserialize_message(b, Imu) for b in raw])
        print(f"baseline rclpy serialize   {N / t_ser:10.0f} msg/s")
        print(f"baseline rclpy deserialize {N / t_des:10.0f} msg/s")
        for storage in bagio.STORAGES:
            path = tmp / storage
            t_w = best(lambda p=path, s=storage: bagio.write_imu_bag(p, imu, storage=s,
                                                                     overwrite=True))
            t_r = best(lambda p=path: bagio.read_imu(p))
            size = sum(f.stat().st_size for f in path.iterdir())
            print(f"{storage:8s} write_imu_bag {N / t_w:10.0f} msg/s  ({t_ser / t_w:.2f}x rclpy "
                  f"serialize)   read_imu {N / t_r:10.0f} msg/s  ({t_des / t_r:.2f}x rclpy "
                  f"deserialize)   {size / N:.0f} B/msg")
    finally:
        shutil.rmtree(tmp)


if __name__ == "__main__":
    main()
