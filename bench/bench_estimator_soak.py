"""Soak: the estimator node fed a 1 kHz IMU for N minutes over DDS (localhost only).

Counts every message three ways -- sent by the publisher here, received by the node (its
``/diagnostics``: ``total_samples``, and ``total_lost`` from the stamps), and ``pitch``
outputs received back here -- and checks that they add up: every message not received is
counted lost by the node (except the few sent before its subscription matched, which no
stamp can reveal). Measures the node process's CPU time per message (``/proc``: user +
system, the whole process: executor, DDS, filter) and its resident memory over time
(memory must stay flat: nothing may grow with the drive).

The IMU is a simulated 1 kHz drive (20 s over the paper's bump, repeated; stamps keep
increasing), generated once and published row by row, so this process's own memory is
flat too.

Run: ``nice -n 10 .venv/bin/python bench/bench_estimator_soak.py [--minutes 10]
[--rate 1000] [--filter model]``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
import zlib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(120 + zlib.crc32(str(ROOT / "soak").encode()) % 60))
sys.path.insert(0, str(ROOT / "tests"))

import numpy as np  # noqa: E402
from rosutil import BIN, Listener, ros_args, ros_env  # noqa: E402

from halfcar import simulate, synthesize_imu  # noqa: E402
from halfcar.sim.imu import IMU_NOISE  # noqa: E402

CLK = os.sysconf("SC_CLK_TCK")


def proc_cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process (its threads included)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK


def proc_rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def soak(minutes: float, rate: float, filter_: str, progress=print) -> dict:
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import Vector3Stamped
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Imu

    r = simulate(speed=4.57 / 3.6, x0=5.0 - 8 * 4.57 / 3.6, duration=20.0, rate=rate)
    imu, _ = synthesize_imu(r, rate, noise=IMU_NOISE, seed=0)
    n_base = len(imu)
    acc, gyr = imu.accel.tolist(), imu.gyro.tolist()
    total = int(minutes * 60 * rate)
    params = {"filter": filter_, "gyro_std": 0.0005, "accel_std": 0.01,
              "expected_rate": float(rate), "speed": 4.57 / 3.6}
    log = tempfile.NamedTemporaryFile("w+", prefix="soak_node_", suffix=".log", delete=False)
    node = subprocess.Popen([str(BIN / "estimator"), *ros_args(params)], env=ros_env(),
                            stdout=log, stderr=subprocess.STDOUT, text=True)
    diags, pitch_n = [], [0]
    rss = []
    try:
        with Listener("soak_feed") as ls:
            ls.node.create_subscription(DiagnosticArray, "/diagnostics",
                                        lambda m: diags.append(_values(m)), ls.qos(depth=100))

            def on_pitch(_m):
                pitch_n[0] += 1

            ls.node.create_subscription(Vector3Stamped, "pitch", on_pitch, ls.qos(depth=1000))
            pub = ls.node.create_publisher(Imu, "imu", qos_profile_sensor_data)
            ls.spin_until(lambda: pub.get_subscription_count() >= 1, 120, "estimator subscribed")
            ls.wait_for_publishers("pitch", 1, 120)
            cpu0 = proc_cpu_s(node.pid)
            rss.append((0.0, proc_rss_mb(node.pid)))
            m = Imu()
            m.header.frame_id = "imu_link"
            m.orientation_covariance[0] = -1.0
            t0 = time.perf_counter()
            next_report = 10.0
            late = 0
            for i in range(total):
                due = t0 + i / rate
                now = time.perf_counter()
                if now - due > 0.01:
                    late += 1  # the publisher itself fell behind (CPU starved)
                while now < due:  # serve our subscriptions until this message is due
                    ls.executor.spin_once(timeout_sec=min(0.001, due - now))
                    now = time.perf_counter()
                k = i % n_base
                ns = int(round(i * 1e9 / rate)) + 1_000_000_000
                m.header.stamp.sec, m.header.stamp.nanosec = divmod(ns, 1_000_000_000)
                a, g = acc[k], gyr[k]
                la, av = m.linear_acceleration, m.angular_velocity
                la.x, la.y, la.z = a
                av.x, av.y, av.z = g
                pub.publish(m)
                el = time.perf_counter() - t0
                if el >= next_report:
                    rss.append((el, proc_rss_mb(node.pid)))
                    progress(f"  {el:6.0f} s: {i + 1} sent, {pitch_n[0]} pitch back, node RSS "
                             f"{rss[-1][1]:.1f} MB")
                    next_report += 10.0
            send_s = time.perf_counter() - t0
            end = time.perf_counter() + 3.0  # the last outputs and one more diagnostics period
            while time.perf_counter() < end:
                ls.executor.spin_once(timeout_sec=0.05)
            cpu = proc_cpu_s(node.pid) - cpu0
            rss.append((time.perf_counter() - t0, proc_rss_mb(node.pid)))
    finally:
        node.send_signal(2)
        try:
            node.wait(30)
        except subprocess.TimeoutExpired:
            node.kill()
        log.close()
    last = diags[-1] if diags else {}
    received = int(last.get("total_samples", 0))
    lost = int(last.get("total_lost", 0))
    # Stamps are 1 s + i / rate: the node's first and last stamp say how many were sent
    # before it heard any (discovery) and after its last one (none, if it kept up).
    first = round((float(last.get("first_stamp_s", "nan")) - 1.0) * rate)
    after = total - 1 - round((float(last.get("last_stamp_s", "nan")) - 1.0) * rate)
    lat = [d["latency_p99_ms"] for d in diags if "latency_p99_ms" in d]
    r_mb = np.array([v for _, v in rss])
    half = len(r_mb) // 2
    return {"sent": total, "send_s": send_s, "publisher_late": late, "node_received": received,
            "node_lost": lost, "before_first": first, "after_last": after,
            "unaccounted": total - received - lost - first - after, "pitch_back": pitch_n[0],
            "cpu_us_per_msg": 1e6 * cpu / max(received, 1), "node_cpu_s": cpu,
            "rss_start_mb": float(r_mb[1] if len(r_mb) > 1 else r_mb[0]),
            "rss_end_mb": float(r_mb[-1]),
            "rss_growth_mb_second_half": float(r_mb[-1] - r_mb[half]),
            "latency_p99_ms_max": max((float(v) for v in lat), default=float("nan")),
            "latency_p99_ms_median": float(np.median([float(v) for v in lat])) if lat
            else float("nan"),
            "batch_max": last.get("batch_max"), "load": os.getloadavg()[0], "log": log.name}


def _values(msg) -> dict:
    out = {}
    for s in msg.status:
        for kv in s.values:
            out[kv.key] = kv.value
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--filter", default="model", choices=("model", "kinematic"))
    args = ap.parse_args()
    if not (args.minutes > 0 and args.rate > 0):
        ap.error("--minutes and --rate must be > 0")
    print(f"soak: {args.filter} filter, {args.rate:g} Hz for {args.minutes:g} min", flush=True)
    res = soak(args.minutes, args.rate, args.filter, lambda s: print(s, flush=True))
    print(f"{res['sent']} sent in {res['send_s']:.0f} s ({res['publisher_late']} sent > 10 ms "
          f"late); the node received {res['node_received']} and counted {res['node_lost']} "
          f"lost, {res['before_first']} were sent before its first (discovery) and "
          f"{res['after_last']} after its last; unaccounted (lost silently) "
          f"{res['unaccounted']}; {res['pitch_back']} pitch outputs back; node CPU "
          f"{res['cpu_us_per_msg']:.0f} us per received message ({res['node_cpu_s']:.0f} s); "
          f"RSS {res['rss_start_mb']:.1f} -> {res['rss_end_mb']:.1f} MB (second half "
          f"{res['rss_growth_mb_second_half']:+.1f} MB); largest batch {res['batch_max']}; "
          f"node p99 latency per period: median {res['latency_p99_ms_median']:.1f} ms, worst "
          f"{res['latency_p99_ms_max']:.1f} ms; load average "
          f"{res['load']:.1f}; node log {res['log']}", flush=True)


if __name__ == "__main__":
    main()
