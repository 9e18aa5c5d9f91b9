"""Throughput of the simulator node over DDS, against a bare rclpy publisher (same run).

Baseline ``bare``: a child process publishes the same number of pre-built
``sensor_msgs/Imu`` messages in a tight loop. Then the simulator node runs
as fast as possible (``rate_factor 0``) at 1 kHz for 3 s of simulated time,
without and with the four truth topics. A subscriber in this process counts
the ``imu`` messages; the rate is messages over the time from the first to
the last one. Prints the rates and their ratios to the baseline, plus the
time to precompute one drive (``compute_drive``).

Run: ``.venv/bin/python bench/bench_simulator_node.py``
"""

from __future__ import annotations

import os
import sys
import textwrap
import time
from pathlib import Path

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", "97")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from rosutil import Listener, NodeProcess  # noqa: E402

RATE, DURATION = 1000.0, 3.0
N = int(RATE * DURATION) + 1
DEPTH = 2 * N

BARE = textwrap.dedent(f"""
    import rclpy, time
    from rclpy.qos import QoSProfile
    from rclpy.duration import Duration
    from sensor_msgs.msg import Imu
    rclpy.init()
    node = rclpy.create_node("bare")
    pub = node.create_publisher(Imu, "imu", QoSProfile(depth={DEPTH}))
    while pub.get_subscription_count() < 1:
        rclpy.spin_once(node, timeout_sec=0.01)
    msgs = [Imu() for _ in range({N})]
    for i, m in enumerate(msgs):
        m.header.stamp.nanosec = i
    for m in msgs:
        pub.publish(m)
    pub.wait_for_all_acked(Duration(seconds=10))
    node.destroy_node()
    rclpy.try_shutdown()
""")


def receive(cmd, params=None, truth=False) -> float:
    from geometry_msgs.msg import AccelStamped, TwistStamped, Vector3Stamped
    from sensor_msgs.msg import Imu, JointState

    with Listener("bench_listener") as ls:
        got, times = [], []
        ls.node.create_subscription(Imu, "imu", lambda m: (got.append(m),
                                                           times.append(time.perf_counter())),
                                    ls.qos(depth=DEPTH))
        if truth:  # received (and deserialised) too, like a real consumer would
            for topic, typ in [("truth/pitch", Vector3Stamped), ("truth/twist", TwistStamped),
                               ("truth/vertical_acceleration", AccelStamped),
                               ("truth/travel", JointState)]:
                ls.node.create_subscription(typ, topic, lambda m: None, ls.qos(depth=DEPTH))
        with NodeProcess(cmd, params) as node:
            ls.spin_for_count(got, N, timeout=120)
            node.wait(60)
    return (len(times) - 1) / (times[-1] - times[0])


def main():
    from halfcar_sim.config import build_config
    from halfcar_sim.plan import compute_drive

    cfg = build_config({"imu.rate": RATE, "duration": DURATION})
    t0 = time.perf_counter()
    compute_drive(cfg)
    pre = time.perf_counter() - t0

    bare = receive([sys.executable, "-c", BARE])
    common = {"rate_factor": 0.0, "wait_for_subscribers": 1, "imu.rate": RATE,
              "duration": DURATION, "qos.depth": DEPTH}
    imu_only = receive(["simulator"], {**common, "publish_truth": False})
    with_truth = receive(["simulator"], common, truth=True)
    print(f"messages per run: {N} Imu (1 kHz x 3 s); precompute (compute_drive): "
          f"{1e3 * pre:.1f} ms")
    print(f"bare rclpy publisher (baseline): {bare:8.0f} Imu msg/s")
    print(f"simulator, imu only:             {imu_only:8.0f} Imu msg/s  "
          f"ratio {imu_only / bare:.2f}")
    print(f"simulator, imu + 4 truth topics: {with_truth:8.0f} Imu msg/s  "
          f"ratio {with_truth / bare:.2f} (5 messages per sample)")


if __name__ == "__main__":
    main()
