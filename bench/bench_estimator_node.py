"""Does the estimator node keep up with a 400 Hz IMU over DDS? (localhost only)

Starts the ``estimator`` console script, publishes a simulated 400 Hz IMU stream
into it in real time (paced by the wall clock), and counts what comes back on
``pitch`` and how late. Baseline in the same run: the same stream published to
nobody but our own echo subscriber (the DDS + rclpy cost without the estimator).

Run: ``.venv/bin/python bench/bench_estimator_node.py [--seconds 10] [--rate 400]``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import zlib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(120 + zlib.crc32(str(ROOT).encode()) % 60))
sys.path.insert(0, str(ROOT / "tests"))

import numpy as np  # noqa: E402
from rosutil import Listener, NodeProcess  # noqa: E402

from halfcar import simulate, synthesize_imu  # noqa: E402
from halfcar.sim.imu import IMU_NOISE  # noqa: E402


def run(seconds: float, rate: float, params=None):
    from geometry_msgs.msg import Vector3Stamped
    from sensor_msgs.msg import Imu

    from halfcar_estimator.messages import imu_series_messages

    r = simulate(duration=seconds + 1.0, rate=1000)
    imu, _ = synthesize_imu(r, rate, noise=IMU_NOISE, seed=0)
    msgs = imu_series_messages(imu)[: int(seconds * rate)]
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import qos_profile_sensor_data

    with Listener("bench_feed") as ls:
        qos = ls.qos(depth=1000)
        diags = ls.subscribe("/diagnostics", DiagnosticArray, ls.qos(depth=100))
        got = []
        recv_wall = []

        def on_pitch(m):
            got.append(m.header.stamp.sec * 1e9 + m.header.stamp.nanosec)
            recv_wall.append(time.perf_counter())

        ls.node.create_subscription(Vector3Stamped, "pitch", on_pitch, qos)
        # Published as an IMU driver does (sensor data QoS) into the node's defaults.
        pub = ls.node.create_publisher(Imu, "imu", qos_profile_sensor_data)
        with NodeProcess(["estimator"], {"gyro_std": 0.0005, "accel_std": 0.01,
                                         "expected_rate": float(rate),
                                         **(params or {})}) as node:
            ls.spin_until(lambda: pub.get_subscription_count() >= 1, 60, "estimator subscribed")
            ls.wait_for_publishers("pitch", 1, 60)
            sent_wall = {}
            t0 = time.perf_counter()
            for i, m in enumerate(msgs):
                due = t0 + i / rate
                while True:
                    now = time.perf_counter()
                    if now >= due:
                        break
                    ls.executor.spin_once(timeout_sec=min(0.001, due - now))
                ns = m.header.stamp.sec * 1e9 + m.header.stamp.nanosec
                sent_wall[ns] = time.perf_counter()
                pub.publish(m)
            send_time = time.perf_counter() - t0
            deadline = time.perf_counter() + 30
            while len(got) < len(msgs) and time.perf_counter() < deadline:
                ls.executor.spin_once(timeout_sec=0.01)
            t_end = time.perf_counter() + 2.5
            while time.perf_counter() < t_end:  # one more diagnostics period
                ls.executor.spin_once(timeout_sec=0.05)
            node.stop()
    values = {}
    for d in diags:
        for s in d.status:
            v = {kv.key: kv.value for kv in s.values}
            keep = {k: values[k] for k in ("latency_median_ms", "latency_p99_ms") if k in values}
            values = {**keep, **v}  # the last period with input carries the latency
    lat = np.array([recv_wall[k] - sent_wall[ns] for k, ns in enumerate(got) if ns in sent_wall])
    return {"sent": len(msgs), "received": len(got), "send_time": send_time,
            "latency_ms_median": 1e3 * float(np.median(lat)) if len(lat) else float("nan"),
            "latency_ms_p99": 1e3 * float(np.percentile(lat, 99)) if len(lat) else float("nan"),
            "load": os.getloadavg()[0],
            "node_total_lost": values.get("total_lost"),
            "node_received": values.get("total_samples"),
            "node_latency_ms_median": values.get("latency_median_ms"),
            "node_latency_ms_p99": values.get("latency_p99_ms")}


def callback_cost(kind: str, n: int = 3000) -> dict:
    """CPU (thread time) and wall time of the node's Imu callback in-process, no DDS traffic
    (serialised messages in, as its raw subscription takes them; IMU noise settings)."""
    import rclpy

    from halfcar_estimator.estimator_node import EstimatorNode
    from halfcar_estimator.messages import imu_series_messages

    r = simulate(duration=n / 400 + 1.0, rate=1000)
    imu, _ = synthesize_imu(r, 400, noise=IMU_NOISE, seed=0)
    from rclpy.serialization import serialize_message

    # The node's subscription is raw: its callback takes the serialised bytes.
    msgs = [serialize_message(m) for m in imu_series_messages(imu)[:n]]
    rclpy.init(args=["--ros-args", "-p", f"filter:={kind}", "-p", "gyro_std:=0.0005",
                     "-p", "accel_std:=0.01"])
    try:
        node = EstimatorNode()
        cpu, wall = np.empty(n), np.empty(n)
        for i, m in enumerate(msgs):
            w0, c0 = time.perf_counter(), time.thread_time()
            node._on_imu(m)
            wall[i], cpu[i] = time.perf_counter() - w0, time.thread_time() - c0
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
    return {"cpu_us": 1e6 * float(cpu[100:].mean()), "wall_us_median": 1e6 * float(
        np.median(wall[100:])), "wall_us_p99": 1e6 * float(np.percentile(wall[100:], 99))}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=400.0)
    ap.add_argument("--filter", default="model", choices=("model", "kinematic"))
    args = ap.parse_args()
    cost = callback_cost(args.filter)
    print(f"{args.filter} filter: node callback in-process (message in, update; no "
          "subscriber, so nothing filled or published) "
          f"{cost['cpu_us']:.0f} us CPU per message; wall median {cost['wall_us_median']:.0f} "
          f"us, p99 {cost['wall_us_p99']:.0f} us")
    res = run(args.seconds, args.rate, {"filter": args.filter})
    print(f"{res['sent']} IMU messages at {args.rate:g} Hz published in {res['send_time']:.1f} s "
          f"(target {args.seconds:g} s); {res['received']} pitch outputs received "
          f"({100 * res['received'] / res['sent']:.1f} %); latency median "
          f"{res['latency_ms_median']:.1f} ms, p99 {res['latency_ms_p99']:.1f} ms; "
          f"load average {res['load']:.1f} on 2 cores; the node counted "
          f"{res['node_received']} received and {res['node_total_lost']} lost (callback "
          f"start to publish: median {res['node_latency_ms_median']} ms, p99 "
          f"{res['node_latency_ms_p99']} ms)")


if __name__ == "__main__":
    main()
