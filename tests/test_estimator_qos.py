"""The estimator node as IMU drivers expect it: sensor-data QoS, overrides, remapping, refusal."""

from __future__ import annotations

import time

import pytest
from rosutil import TIMEOUT, Listener, NodeProcess

from halfcar import simulate, synthesize_imu
from halfcar.sim.imu import PHONE_NOISE

rclpy = pytest.importorskip("rclpy")


def _messages(n=60, rate=50.0):
    from halfcar_estimator.messages import imu_series_messages

    r = simulate(duration=n / rate + 0.5, rate=1000)
    imu, _ = synthesize_imu(r, rate, noise=PHONE_NOISE, seed=3)
    return imu_series_messages(imu)[:n]


def _feed(params, topic="imu", remap=None, pace=0.02):
    """Publish with qos_profile_sensor_data (BEST_EFFORT, depth 5) like a driver; collect pitch."""
    from geometry_msgs.msg import Vector3Stamped
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Imu

    msgs = _messages()
    cmd = ["estimator"]
    with Listener("driver") as ls:
        pitch = ls.subscribe("pitch", Vector3Stamped, ls.qos(depth=100))
        pub = ls.node.create_publisher(Imu, topic, qos_profile_sensor_data)
        node = NodeProcess(cmd, params)
        if remap:
            node.cmd += ["-r", remap]
        with node:
            ls.spin_until(lambda: ls.node.count_subscribers(topic) >= 1, TIMEOUT,
                          f"the estimator to subscribe to {topic}\n{node.output}")
            ls.wait_for_publishers("pitch", 1, TIMEOUT)
            time.sleep(0.5)  # matching of the best-effort pair completes asynchronously
            for m in msgs:
                pub.publish(m)
                ls.executor.spin_once(timeout_sec=pace)
            deadline = time.monotonic() + 3.0
            while time.monotonic() < deadline and len(pitch) < len(msgs):
                ls.executor.spin_once(timeout_sec=0.05)
            code = node.stop()
        assert code == 0, node.output
    return pitch, len(msgs), node


def test_a_best_effort_driver_feeds_the_node_through_the_madgwick_remap():
    pitch, n, node = _feed({}, topic="imu/data_raw", remap="imu:=imu/data_raw")
    # Paced at 50 Hz into a depth-5 queue: nearly everything arrives; any loss is counted.
    assert len(pitch) >= 0.8 * n, node.output
    assert "best_effort" in node.stderr + node.stdout


def test_a_qos_override_takes_effect():
    # Forcing the subscription RELIABLE makes it incompatible with the driver's BEST_EFFORT
    # publisher: nothing arrives, and the node says why.
    pitch, _, node = _feed({"qos_overrides./imu.subscription.reliability": "reliable"},
                           pace=0.005)
    assert pitch == [], node.output
    assert "incompatible QoS" in node.stderr + node.stdout, node.output


@pytest.mark.parametrize("arg, words", [
    ("gaet:=5.0", ["unknown", "gaet"]),
    ("use_orientation:=1", ["use_orientation", "true or false", "1"]),
    ("filter:=ukf", ["filter", "model, kinematic"]),
    ("vehicle.kfs:=-3.0", ["kfs", "-3.0"]),
])
def test_bad_parameters_end_the_node_with_one_line(arg, words):
    node = NodeProcess(["estimator"])
    node.cmd += ["-p", arg]
    with node:
        assert node.wait() == 2
    lines = [ln for ln in node.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in node.stderr, node.output
    for w in words:
        assert w in lines[0], node.output


@pytest.mark.parametrize("kind", ["twist", "odometry"])
def test_the_speed_input_reaches_the_filter(kind):
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import TwistStamped
    from nav_msgs.msg import Odometry
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Imu

    msgs = _messages(n=40)
    params = {"speed_topic": "car/speed", "speed_type": kind, "diagnostics_period": 0.3}
    with Listener("speed_feed") as ls:
        diags = ls.subscribe("/diagnostics", DiagnosticArray, ls.qos(depth=100))
        mtype = Odometry if kind == "odometry" else TwistStamped
        spub = ls.node.create_publisher(mtype, "car/speed", qos_profile_sensor_data)
        ipub = ls.node.create_publisher(Imu, "imu", qos_profile_sensor_data)
        with NodeProcess(["estimator"], params) as node:
            ls.spin_until(lambda: ls.node.count_subscribers("car/speed") >= 1, TIMEOUT,
                          f"the speed subscription\n{node.output}")
            time.sleep(0.5)
            m = mtype()
            (m.twist.twist if kind == "odometry" else m.twist).linear.x = -3.5  # reversing
            for k, im in enumerate(msgs):
                if k % 5 == 0:
                    spub.publish(m)
                ipub.publish(im)
                ls.executor.spin_once(timeout_sec=0.02)

            def speed_seen():
                return any(kv.key == "speed_mps" and float(kv.value) == 3.5
                           for d in diags for s in d.status for kv in s.values)

            ls.spin_until(speed_seen, TIMEOUT, f"speed_mps 3.5 on /diagnostics\n{node.output}")
            assert node.stop() == 0, node.output


def test_mount_from_tf_without_tf2_says_so_once_and_uses_the_parameters():
    import importlib.util

    pitch, n, node = _feed({"mount_from_tf": True})
    log = node.stderr + node.stdout
    if importlib.util.find_spec("tf2_ros") is None:  # this environment: no tf2_ros wheel
        assert log.count("TF is unavailable") == 1, log
        assert "the mount.* parameters give the mount" in log
    assert len(pitch) >= 0.8 * n, log  # and it estimates all the same
