"""The estimator node's parameter schema and pipeline, without ROS."""

from __future__ import annotations

import math

import numpy as np
import pytest

from halfcar import DEFAULT_SPEED, simulate, synthesize_imu
from halfcar.estimation import PitchEstimator
from halfcar.sim.imu import PHONE_NOISE, ImuMount, ImuSeries
from halfcar_estimator import config as C
from halfcar_estimator.pipeline import ERROR, OK, WARN, EstimatorPipeline


def test_defaults_build_the_core_defaults():
    cfg = C.build({})
    assert cfg.estimator == PitchEstimator().config
    np.testing.assert_allclose(cfg.mount.as_matrix(), np.eye(3))


@pytest.mark.parametrize("name, value, words", [
    ("gate", -1.0, "gate must be finite and > 0; got -1.0"),
    ("gyro_std", "x", "gyro_std must be a number (rad/s); got 'x'"),
    ("qos.reliability", "sometimes", "qos.reliability must be one of reliable, best_effort"),
    ("convention", "android", "convention must be one of rep103, ios"),
    ("qos.depth", 0, "qos.depth must be >= 1; got 0"),
    ("mount.roll", 7.0, "mount.roll must be finite, |v| <= 2 pi rad; got 7.0"),
    ("input_topic", "", "input_topic must be a non-empty topic name"),
    ("use_orientation", 1, "use_orientation must be true or false; got 1"),
    ("nonsense", 1.0, "unknown estimator parameter"),
])
def test_bad_values_are_rejected_with_name_and_value(name, value, words):
    reason = C.check_update(C.defaults(), {name: value})
    assert reason is not None and words in reason


def test_cross_parameter_rule_and_int_for_float():
    assert "reject_gate must be >= gate" in C.check_update(C.defaults(), {"reject_gate": 2.0})
    assert C.check_update(C.defaults(), {"gate": 5}) is None  # "-p gate:=5" is an int
    assert C.build({"gate": 5}).estimator.gate == 5.0


@pytest.mark.parametrize("kind", ["model", "kinematic"])
def test_live_filter_change_keeps_the_state(kind):
    p = EstimatorPipeline({"filter": kind})
    for k in range(20):
        p.process(0.1 * k, (0.0, 0.0, 9.81), (0.0, 0.01, 0.0))
    before = p.estimator.x.copy()
    p.update_values({"gyro_std": 0.01, "mount.pitch": 0.0})
    assert p.estimator.config.gyro_std == 0.01
    np.testing.assert_array_equal(p.estimator.x, before)


def test_pipeline_calibrates_then_replays_the_buffer():
    mount = ImuMount(rpy=(0.25, -0.3, 0.0))
    r = simulate(speed=DEFAULT_SPEED, x0=5.0 - 6.0 * DEFAULT_SPEED, duration=8.0)
    imu, truth = synthesize_imu(r, 10, mount=mount, noise=PHONE_NOISE, seed=4)
    p = EstimatorPipeline({"mount.calibrate": 3.0})
    outs = []
    sizes = []
    for i in range(len(imu)):
        o = p.process(imu.t[i], imu.accel[i], imu.gyro[i])
        sizes.append(len(o))
        outs += o
    assert len(outs) == len(imu)  # nothing lost
    first = next(i for i, s in enumerate(sizes) if s)
    assert sizes[first] == first + 1 and imu.t[first] - imu.t[0] >= 3.0
    np.testing.assert_allclose(p.calibration.rpy, mount.rpy, atol=np.radians(0.3))
    pitch = np.array([o.estimate.pitch for o in outs])
    err = np.degrees(pitch - truth.pitch_rep103)
    assert np.sqrt(np.mean(err[truth.t > 5.0] ** 2)) < 0.1
    # The vehicle-frame specific force of imu/data is gravity-up at rest.
    np.testing.assert_allclose(outs[0].accel, [0, 0, 9.80665], atol=0.15)


def test_diagnostics_report_rate_rejections_and_levels():
    p = EstimatorPipeline()
    for k in range(50):
        p.process(0.01 * k, (0.0, 0.0, 9.81), (0.0, 0.0, 0.0))
    level, msg, values = p.diagnostics()
    assert level == OK and values["input_rate_hz"] == pytest.approx(100.0)
    assert values["total_samples"] == 50 and values["period_rejected"] == 0
    p.process(0.6, (math.nan, 0.0, 9.81), (0.0, 0.0, 0.0))
    p.process(0.49, (0.0, 0.0, 9.81), (0.0, 0.0, 0.0))  # duplicate of the last accepted stamp
    p.process(1.5, (0.0, 0.0, 9.81), (0.0, 0.0, 0.0))  # 1 s gap
    level, msg, values = p.diagnostics()
    # 0.49 -> 0.6 (arrived, rejected as NaN) -> 1.5 s at 100 Hz: 10 + 89 samples never came.
    assert level == ERROR
    assert "99 input samples lost" in msg
    assert "1 nonfinite" in msg and "1 duplicate" in msg and "1 gaps" in msg
    assert values["period_rejected"] == 2 and values["max_gap_s"] == pytest.approx(1.01)
    assert values["total_lost"] == 99 and values["expected_rate_hz"] == pytest.approx(100.0)
    level, msg, values = p.diagnostics()
    assert level == ERROR and msg == "input stopped"


@pytest.mark.parametrize("keep, level", [(1.0, OK), (0.97, WARN), (0.14, ERROR)])
def test_lost_input_is_counted_against_the_expected_rate(keep, level):
    # A 2 kHz sender of which only a fraction reaches us (DDS drops whole messages).
    rng = np.random.default_rng(5)
    t = np.arange(4000) / 2000.0
    arrived = t[rng.random(t.size) < keep] if keep < 1 else t
    p = EstimatorPipeline({"filter": "kinematic", "expected_rate": 2000.0})
    for tk in arrived:
        p.process(tk, (0.0, 0.0, 9.81), (0.0, 0.0, 0.0))
    got, msg, values = p.diagnostics()
    assert got == level, msg
    due = round((arrived[-1] - arrived[0]) * 2000) + 1
    assert values["period_lost"] == due - arrived.size  # every lost sample, exactly
    assert values["messages"] == arrived.size


def test_expected_rate_is_learned_and_bursts_are_counted():
    p = EstimatorPipeline({"filter": "kinematic"})
    t = list(np.arange(60) * 0.01) + [0.6 + 1e-4 * k for k in range(1, 4)]
    for tk in t:
        p.process(tk, (0.0, 0.0, 9.81), (0.0, 0.0, 0.0))
    _, _, values = p.diagnostics()
    assert values["expected_rate_hz"] == pytest.approx(100.0)
    assert values["period_bursts"] == 2 and values["period_lost"] == 0  # 0.6002, 0.6003


def test_message_round_trip_and_output_mapping():
    pytest.importorskip("sensor_msgs")
    from halfcar_estimator.messages import (
        NOT_ESTIMATED_VARIANCE,
        OutputMessages,
        imu_series_messages,
        imu_to_arrays,
        seconds_to_stamp,
    )

    r = simulate(duration=2.0, rate=400)
    imu, _ = synthesize_imu(r, 10, noise=PHONE_NOISE, with_orientation=True, seed=1)
    msgs = imu_series_messages(imu)
    t, a, g, q = imu_to_arrays(msgs[3])
    assert t == pytest.approx(imu.t[3], abs=1e-9)
    np.testing.assert_allclose(a, imu.accel[3])
    np.testing.assert_allclose(q, imu.orientation[3])
    no_q = imu_series_messages(ImuSeries(imu.t[:5], imu.accel[:5], imu.gyro[:5]))
    assert no_q[0].orientation_covariance[0] == -1.0  # REP-145: no orientation
    assert imu_to_arrays(no_q[0])[3] is None

    p = EstimatorPipeline()
    out = [p.process(*imu_to_arrays(m)) for m in msgs][-1][0]
    e = out.estimate
    imu_msg, pitch, acc = OutputMessages().fill(seconds_to_stamp(e.t), "base_link", out,
                                                1e-6, 1e-4)
    assert (pitch.vector.x, pitch.vector.y) == (e.roll, e.pitch)
    assert acc.accel.accel.linear.z == e.vertical_acceleration
    assert acc.accel.covariance[14] == e.vertical_acceleration_var
    assert acc.accel.covariance[0] == NOT_ESTIMATED_VARIANCE
    assert imu_msg.orientation_covariance[4] == e.pitch_var
    # The quaternion's Euler angles are the estimate's.
    from scipy.spatial.transform import Rotation

    o = imu_msg.orientation
    yaw, pt, roll = Rotation.from_quat([o.x, o.y, o.z, o.w]).as_euler("ZYX")
    assert (roll, pt, yaw) == pytest.approx((e.roll, e.pitch, e.yaw), abs=1e-12)
