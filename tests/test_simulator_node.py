"""The simulator node over DDS: what it publishes matches the core, bad parameters are refused.

Each test starts the installed console script ``simulator`` as a child process
(LOCALHOST discovery, this worker's ROS domain) and listens with a node of
its own. The expected values are computed here from the core directly
(``simulate`` + ``synthesize_imu``), not through the node's plan module.
"""

from __future__ import annotations

import numpy as np
import pytest
from rosutil import Listener, NodeProcess, stamp_ns

from halfcar import GRAVITY, ImuMount, ImuNoise, ParabolicBump, VehicleParams, simulate
from halfcar.sim.imu import synthesize_imu

rclpy = pytest.importorskip("rclpy")
from geometry_msgs.msg import AccelStamped, TwistStamped, Vector3Stamped  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import Imu, JointState  # noqa: E402

TRUTH = {"truth/pitch": Vector3Stamped, "truth/twist": TwistStamped,
         "truth/vertical_acceleration": AccelStamped, "truth/travel": JointState}


def subscribe_all(ls):
    imu = ls.subscribe("imu", Imu)
    truth = {topic: ls.subscribe(topic, typ) for topic, typ in TRUTH.items()}
    return imu, truth


def test_published_imu_and_truth_match_the_core():
    speed, rate = 1.6, 20.0
    params = {"rate_factor": 0.0, "wait_for_subscribers": 1, "stamp_origin": "zero",
              "speed": speed, "imu.rate": rate, "imu.frame_id": "phone_test", "kfs": 80000.0,
              "publish_clock": True}
    vehicle = VehicleParams(kfs=80000.0)
    r = simulate(vehicle, ParabolicBump(), speed)
    imu_ref, truth_ref = synthesize_imu(r, rate)
    n = len(imu_ref)
    with Listener() as ls:
        imu, truth = subscribe_all(ls)
        clock = ls.subscribe("/clock", Clock)
        with NodeProcess(["simulator"], params) as node:
            ls.spin_for_count(imu, n)
            ls.spin_until(lambda: clock and clock[-1].clock == imu[-1].header.stamp,
                          what="/clock at the last sample's stamp")
            for got in truth.values():
                ls.spin_for_count(got, n)
            assert node.wait() == 0, node.output
    assert len(imu) == n  # a single run: nothing more, nothing lost
    t_ns = np.array([stamp_ns(m) for m in imu])
    np.testing.assert_array_equal(t_ns, np.round(imu_ref.t * 1e9).astype(np.int64))
    t = t_ns * 1e-9
    assert {m.header.frame_id for m in imu} == {"phone_test"}
    acc = np.array([[m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z]
                    for m in imu])
    gyr = np.array([[m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z]
                    for m in imu])
    np.testing.assert_allclose(acc, imu_ref.accel, rtol=0, atol=1e-12)
    np.testing.assert_allclose(gyr, imu_ref.gyro, rtol=0, atol=1e-12)
    # /clock only ever shows sample stamps, in order.
    clock_ns = [c.clock.sec * 1_000_000_000 + c.clock.nanosec for c in clock]
    assert set(clock_ns) <= set(t_ns) and clock_ns == sorted(clock_ns)
    # Before the front tyre reaches the bump the car is at rest: the accelerometer reads +g up.
    at_rest = t < 0.5 * 0.99
    assert at_rest.sum() >= 5
    np.testing.assert_allclose(acc[at_rest], np.tile([0, 0, GRAVITY], (at_rest.sum(), 1)),
                               atol=1e-9)
    assert np.max(np.abs(acc[:, 2] - GRAVITY)) > 1.0  # and the bump shows
    # Orientation absent, marked as REP-145 asks.
    assert all(m.orientation_covariance[0] == -1.0 for m in imu)
    assert all(np.all(np.asarray(m.linear_acceleration_covariance) == 0) for m in imu)

    # Truth at the same stamps: REP-103 pitch is minus the paper's phi.
    for got in truth.values():
        assert [stamp_ns(m) for m in got] == list(t_ns)
    pitch = np.array([-m.vector.y for m in truth["truth/pitch"]])
    np.testing.assert_allclose(pitch, np.interp(t, r.t, r.pitch[0]), rtol=0, atol=1e-12)
    assert np.max(np.abs(pitch)) > np.radians(0.3)
    rate_y = np.array([m.twist.angular.y for m in truth["truth/twist"]])
    np.testing.assert_allclose(-rate_y, np.interp(t, r.t, r.pitch_rate[0]), atol=1e-12)
    az = np.array([m.accel.linear.z for m in truth["truth/vertical_acceleration"]])
    np.testing.assert_allclose(az, np.interp(t, r.t, r.heave_acceleration[0]), atol=1e-12)
    np.testing.assert_allclose(az, truth_ref.heave_acceleration, atol=1e-12)
    travel = truth["truth/travel"]
    assert all(list(m.name) == ["front_suspension", "rear_suspension"] for m in travel)
    pos = np.array([m.position for m in travel])
    for k in range(2):
        np.testing.assert_allclose(pos[:, k], np.interp(t, r.t, r.travel[0, :, k]), atol=1e-12)


def test_params_file_noise_orientation_and_runtime_parameters(tmp_path):
    from rcl_interfaces.msg import ParameterType
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    yaml = tmp_path / "sim.yaml"
    yaml.write_text(
        "simulator:\n"
        "  ros__parameters:\n"
        "    imu.frame_id: from_yaml\n"
        "    imu.with_orientation: true\n"
        "    imu.pitch: 0.1\n"
        "    noise.accel_std: 0.05\n"
        "    noise.gyro_std: 0.002\n"
        "    noise.seed: 7\n"
        "    rate_factor: 10.0\n"  # paced: a looping run at full speed would outrun the
        "    repeat: true\n"       # reader's history on a loaded machine
        "    publish_truth: false\n"
        "    wait_for_subscribers: 1\n"
        "    imu.rate: 10\n"  # an integer for a double: accepted
    )
    # -p overrides the file.
    with Listener() as ls:
        imu = ls.subscribe("imu", Imu)
        with NodeProcess(["simulator"], {"noise.gyro_std": 0.004}, params_file=yaml) as node:
            ls.spin_for_count(imu, 130)  # more than one pass of ~61: repeat works
            m = imu[0]
            assert m.header.frame_id == "from_yaml"
            np.testing.assert_allclose(np.reshape(m.linear_acceleration_covariance, (3, 3)),
                                       np.diag([0.05 ** 2] * 3))
            np.testing.assert_allclose(np.reshape(m.angular_velocity_covariance, (3, 3)),
                                       np.diag([0.004 ** 2] * 3))
            # Orientation present: at rest the IMU, pitched 0.1 rad on its mount, is turned
            # 0.1 rad about +y relative to the level world.
            assert m.orientation_covariance[0] != -1.0
            q = np.array([m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w])
            np.testing.assert_allclose(q, [0, np.sin(0.05), 0, np.cos(0.05)], atol=1e-12)
            # Noise is the core's, seeded: same samples as synthesize_imu with seed 7.
            ref, _ = synthesize_imu(simulate(), 10.0, mount=ImuMount(rpy=(0.0, 0.1, 0.0)),
                                    noise=ImuNoise(accel_std=0.05, gyro_std=0.004), seed=7)
            first = np.array([[x.linear_acceleration.x, x.linear_acceleration.y,
                               x.linear_acceleration.z] for x in imu[:len(ref)]])
            np.testing.assert_allclose(first, ref.accel, atol=1e-12)
            # Repeated passes keep the stamps increasing.
            stamps = np.array([stamp_ns(x) for x in imu])
            assert np.all(np.diff(stamps) > 0)

            client = AsyncParameterClient(ls.node, "simulator")
            assert client.wait_for_services(timeout_sec=30.0)
            res = ls.wait_future(client.set_parameters([Parameter("m1", value=-1.0)]))
            assert not res.results[0].successful
            assert "m1" in res.results[0].reason and "-1.0" in res.results[0].reason
            res = ls.wait_future(client.set_parameters([Parameter("road.type", value="ramp")]))
            assert not res.results[0].successful and "road.type" in res.results[0].reason
            res = ls.wait_future(client.set_parameters([Parameter("qos.depth", value=5)]))
            assert not res.results[0].successful  # read-only: publishers exist
            res = ls.wait_future(client.set_parameters([Parameter("speed", value=2.5)]))
            assert res.results[0].successful, res.results[0].reason
            res = ls.wait_future(client.set_parameters([Parameter("rate_factor", value=20)]))
            assert res.results[0].successful, res.results[0].reason
            # Doubles stay doubles: the YAML file's integer "imu.rate: 10" became 10.0, the
            # integer 20 just set became 20.0.
            got = ls.wait_future(client.get_parameters(["imu.rate", "rate_factor"]))
            assert [v.type for v in got.values] == [ParameterType.PARAMETER_DOUBLE] * 2
            assert [v.double_value for v in got.values] == [10.0, 20.0]
            # The new drive (simulated at once) follows within the next two passes.
            ref2, _ = synthesize_imu(simulate(speed=2.5), 10.0,
                                     mount=ImuMount(rpy=(0.0, 0.1, 0.0)),
                                     noise=ImuNoise(accel_std=0.05, gyro_std=0.004), seed=7)
            assert len(ref2) < len(ref)  # faster: a shorter pass
            ls.spin_for_count(imu, len(imu) + len(ref) + 2 * len(ref2))
            acc = np.array([[x.linear_acceleration.x, x.linear_acceleration.y,
                             x.linear_acceleration.z] for x in imu])
            hits = [k for k in range(len(acc) - len(ref2) + 1)
                    if np.allclose(acc[k:k + len(ref2)], ref2.accel, rtol=0, atol=1e-12)]
            assert hits and hits[0] >= len(ref), "the new speed's drive was not published"
            res = ls.wait_future(client.set_parameters([Parameter("use_sim_time", value=False)]))
            assert res.results[0].successful, res.results[0].reason  # rclpy's own parameter
            got = ls.wait_future(client.get_parameters(["speed", "m1"]))
            assert [v.double_value for v in got.values] == [2.5, VehicleParams().m1]
            assert node.stop() == 0, node.output  # Ctrl-C
    assert "Traceback" not in node.stderr, node.output


# Each rule's wording is tested without ROS (test_sim_config.py); here only that a start-up
# failure reaches the user as the reason and exit status 2.
@pytest.mark.parametrize("args, words", [
    ({"m1": -1}, ["m1 must be finite and > 0 kg; got -1.0"]),
    ({"imu.rat": 100.0}, ["unknown parameter", "imu.rat", "imu.rate"]),  # a typo is not lost
])
def test_bad_start_parameters_fail_with_the_reason(args, words):
    node = NodeProcess(["simulator"], args).start()
    assert node.wait() == 2, node.output
    assert all(w in node.stderr for w in words), node.output
    assert "Traceback" not in node.stderr
