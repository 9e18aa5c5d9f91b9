"""The estimator node over DDS: a simulated 10 Hz phone drive in, pitch and acceleration out."""

from __future__ import annotations

import numpy as np
import pytest
from estimator_feed import run_through_estimator
from rosutil import NodeProcess

from halfcar import DEFAULT_SPEED, simulate, synthesize_imu
from halfcar.estimation import PitchEstimator
from halfcar.sim.imu import PHONE_NOISE, ImuMount, ImuSeries

rclpy = pytest.importorskip("rclpy")

LEAD = 10.0


def phone_drive(mount=None, seed=21):
    r = simulate(speed=DEFAULT_SPEED, x0=5.0 - LEAD * DEFAULT_SPEED, duration=LEAD + 5.0)
    return synthesize_imu(r, 10, noise=PHONE_NOISE, mount=mount, seed=seed)


def test_phone_drive_through_the_node_matches_truth_and_the_core():
    imu, truth = phone_drive()
    # Two bad samples the node must reject and count: a NaN and a repeated stamp.
    acc, t = imu.accel.copy(), imu.t.copy()
    acc[40, 1] = np.nan
    t[61] = t[60]
    fed = ImuSeries(t, acc, imu.gyro, frame_id="phone", meta=imu.meta)
    out = run_through_estimator(fed, {"filter": "kinematic"}, n_expected=len(fed) - 2)
    good = np.ones(len(fed), dtype=bool)
    good[[40, 61]] = False
    np.testing.assert_allclose(out["t"], np.round(t[good] * 1e9) * 1e-9, atol=1e-9)
    # The same samples through the core in-process give the same numbers.
    ref = PitchEstimator().run(ImuSeries(np.round(t * 1e9) * 1e-9, acc, imu.gyro))
    np.testing.assert_allclose(out["pitch"], ref.pitch[good], atol=1e-9)
    np.testing.assert_allclose(out["vertical_acceleration"], ref.vertical_acceleration[good],
                               atol=1e-9)
    np.testing.assert_allclose(out["pitch_var"], ref.pitch_var[good], rtol=1e-9)
    # ... and against the simulator's truth.
    sel = truth.t[good] > LEAD - 1.0
    err = np.degrees(out["pitch"][sel] - truth.pitch_rep103[good][sel])
    assert np.sqrt(np.mean(err ** 2)) < 0.1
    e_acc = out["vertical_acceleration"][sel] - truth.vertical_acceleration[good][sel]
    assert np.sqrt(np.mean(e_acc ** 2)) < 1.5 * PHONE_NOISE.accel_std
    d = out["diagnostics"]
    assert d["total_samples"] == str(len(fed))
    assert d["total_nonfinite"] == "1" and d["total_duplicate"] == "1"
    assert float(d["input_rate_hz"]) > 0 or d["input_rate_hz"] == "nan"
    levels = {s.level for m in out["diagnostics_messages"] for s in m.status}
    assert bytes([1]) in levels  # the period with the bad samples was a WARN
    assert {m.header.frame_id for m in out["imu_data"]} == {"base_link"}


def test_tilted_phone_with_start_up_calibration():
    mount = ImuMount(rpy=(0.3, -0.2, 0.0))
    imu, truth = phone_drive(mount=mount, seed=22)
    out = run_through_estimator(imu, {"mount.calibrate": 5.0, "output_frame": "car"})
    assert len(out["pitch"]) == len(imu)  # the calibration buffer is replayed, nothing lost
    sel = truth.t > LEAD - 1.0
    err = np.degrees(out["pitch"][sel] - truth.pitch_rep103[sel])
    assert np.sqrt(np.mean(err ** 2)) < 0.1
    rpy = [float(v) for v in out["diagnostics"]["mount_rpy_rad"].split()]
    np.testing.assert_allclose(rpy, mount.rpy, atol=np.radians(0.3))
    assert {m.header.frame_id for m in out["imu_data"]} == {"car"}


def test_bad_parameter_is_refused_with_its_name():
    with NodeProcess(["estimator"], {"gate": -1.0}) as node:
        assert node.wait() == 2
    assert "gate" in node.stderr and "-1.0" in node.stderr, node.output


def test_parameters_are_validated_at_run_time():
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    from rosutil import TIMEOUT, Listener

    def dbl(name, v):
        return Parameter(name=name, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                                         double_value=v))

    with Listener("estimator_params") as ls, NodeProcess(["estimator"]) as node:
        setp = ls.node.create_client(SetParameters, "/estimator/set_parameters")
        assert setp.wait_for_service(timeout_sec=TIMEOUT), node.output
        results = []
        for params in ([dbl("gate", -1.0)], [dbl("reject_gate", 2.0)], [dbl("gyro_std", 0.01)]):
            fut = setp.call_async(SetParameters.Request(parameters=params))
            results.append(ls.wait_future(fut).results[0])
    assert not results[0].successful and "gate must be finite and > 0" in results[0].reason
    assert not results[1].successful and "reject_gate must be >= gate" in results[1].reason
    assert results[2].successful
