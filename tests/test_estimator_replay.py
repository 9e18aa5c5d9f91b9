"""A bundled phone bag replayed with ``halfcar bag play`` through the running estimator node.

``bags/suv_bump_4p6kmh`` is the paper's drive (Table 3 SUV, 4 cm x 40 cm bump,
4.57 km/h) as a 10 Hz phone logs it (PHONE_NOISE: 0.03 m/s^2, 0.003 rad/s, gyro
bias, 4 ms jitter), with the simulator's ground truth beside the IMU in the
same bag. Only ``/imu`` is played; the truth is read from the bag in-process.

Tolerances, from the estimator's accuracy (docs/performance.md, "Estimator"):
its benchmark gives 0.059 deg pitch RMS on this drive after a 20 s level
lead-in for the gyro bias to converge; the bundled bag has 0.5 s before the
bump, so the bias is still being learnt over the bump and the error is about
twice that (0.105 deg RMS, 0.43 deg max in-process). The test allows 0.15 deg
RMS and 0.6 deg max (the peak pitch is 1.16 deg), asks the published pitch
variance to be honest about the error (normalised squared error near 1), and
the vertical acceleration to be noise-limited (RMS error < 1.5 x the
accelerometer's 0.03 m/s^2) with the bump's peak (4.1 m/s^2 at the 10 Hz samples;
Table 4's 4.26 m/s^2 is the continuous peak) within 0.1 m/s^2.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
from rosutil import BIN, TIMEOUT, Listener, NodeProcess, ros_env, stamp_ns

from halfcar.estimation import PitchEstimator
from halfcar.io import bag_read

rclpy = pytest.importorskip("rclpy")
from geometry_msgs.msg import AccelWithCovarianceStamped, Vector3Stamped  # noqa: E402
from sensor_msgs.msg import Imu  # noqa: E402

BAG = Path(__file__).resolve().parents[1] / "bags" / "suv_bump_4p6kmh"


def replay_through_estimator(bag: Path, params=None) -> dict:
    """Play ``bag``'s ``/imu`` into a fresh estimator; collect one output per sample."""
    n = len(bag_read.read_imu(bag, "/imu"))
    with Listener("estimator_replay") as ls:
        qos = ls.qos(depth=max(1000, n + 10))
        pitch = ls.subscribe("pitch", Vector3Stamped, qos)
        imu_out = ls.subscribe("imu/data", Imu, qos)
        acc = ls.subscribe("vertical_acceleration", AccelWithCovarianceStamped, qos)
        with NodeProcess(["estimator"], {"input_topic": "imu", **(params or {})}) as node:
            for topic in ("pitch", "imu/data", "vertical_acceleration"):
                ls.wait_for_publishers(topic)
            play = subprocess.Popen(
                [str(BIN / "halfcar"), "bag", "play", str(bag), "--topics", "/imu",
                 "--rate", "inf", "--wait-for-subscribers", "1", "--wait-timeout", str(TIMEOUT)],
                env=ros_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            try:
                ls.spin_until(lambda: min(len(pitch), len(imu_out), len(acc)) >= n,
                              what=f"{n} estimates (have {len(pitch)})")
                out, err = play.communicate(timeout=TIMEOUT)
            except BaseException:
                play.kill()
                out, err = play.communicate()
                node.stop()
                raise AssertionError(f"replay: {out}{err}\n{node.output}") from None
            assert play.returncode == 0, err
            assert node.stop() == 0, node.output
    assert f"played {n} messages" in out
    return {"t_ns": np.array([stamp_ns(m) for m in pitch]),
            "pitch": np.array([m.vector.y for m in pitch]),
            "pitch_var": np.array([m.orientation_covariance[4] for m in imu_out]),
            "vertical_acceleration": np.array([m.accel.accel.linear.z for m in acc]),
            "stderr": node.stderr}


@pytest.mark.skipif(not BAG.exists(), reason="bundled bags not present")
def test_bundled_phone_bag_through_the_estimator_matches_its_truth():
    imu = bag_read.read_imu(BAG, "/imu")
    truth = bag_read.read_truth(BAG)
    # As fast as bag play can: a reliable input with a queue for the whole bag; the kinematic
    # filter, to compare with PitchEstimator below (the model filter has its own tests).
    out = replay_through_estimator(BAG, {"filter": "kinematic", "qos.reliability": "reliable",
                                         "qos.depth": 1000})
    # One estimate per sample, at its stamp: nothing lost or reordered on the way.
    np.testing.assert_array_equal(out["t_ns"], np.round(imu.t * 1e9).astype(np.int64)
                                  + int(imu.meta.get("time_offset_ns", 0)))
    assert "Traceback" not in out["stderr"]
    np.testing.assert_allclose(truth.t, imu.t, atol=1e-9)

    # Pitch (REP-103, + nose-down) against the simulator's truth.
    err = out["pitch"] - truth.pitch_rep103
    assert np.degrees(np.sqrt(np.mean(err ** 2))) < 0.15
    assert np.degrees(np.max(np.abs(err))) < 0.6
    assert np.degrees(np.max(np.abs(truth.pitch_rep103))) > 1.0  # the bump is in the bag
    nees = np.mean(err ** 2 / out["pitch_var"])
    assert 0.2 < nees < 3.0, nees

    # Vertical acceleration at the phone (gravity removed) against the truth.
    acc, acc_true = out["vertical_acceleration"], truth.vertical_acceleration
    assert np.sqrt(np.mean((acc - acc_true) ** 2)) < 1.5 * 0.03
    assert abs(np.max(np.abs(acc)) - np.max(np.abs(acc_true))) < 0.1
    assert np.max(np.abs(acc_true)) > 4.0

    # The bag's samples through the core in-process give the same numbers: the bag, DDS and
    # the node add nothing.
    ref = PitchEstimator().run(imu)
    np.testing.assert_allclose(out["pitch"], ref.pitch, atol=1e-9)
    np.testing.assert_allclose(out["vertical_acceleration"], ref.vertical_acceleration,
                               atol=1e-9)
