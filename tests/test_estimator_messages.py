"""The node's raw Imu decoding against rclpy's own deserialiser (the reference)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rclpy")

from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from sensor_msgs.msg import Imu  # noqa: E402

from halfcar.sim.imu import ImuSeries  # noqa: E402
from halfcar_estimator.messages import (  # noqa: E402
    imu_cdr_to_arrays,
    imu_series_messages,
    imu_to_arrays,
)


@pytest.mark.parametrize("n", [1, 3, 40])  # one by one (struct) and vectorised (bagio)
@pytest.mark.parametrize("frame", ["imu_link", "", "a_much_longer_frame_name_x"])
def test_raw_decoding_is_rclpys(n, frame):
    rng = np.random.default_rng(n)
    t = 1.7e9 + 0.123456789 + np.arange(n) / 400.0  # epoch-sized stamps: exact ns kept
    quat = rng.normal(size=(n, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    imu = ImuSeries(t, rng.normal(size=(n, 3)), rng.normal(size=(n, 3)), quat, frame or "x")
    msgs = imu_series_messages(imu, frame_id=frame)
    msgs[0].orientation_covariance[0] = -1.0  # REP-145: no orientation in this one
    raw = [serialize_message(m) for m in msgs]
    samples, stamps = imu_cdr_to_arrays(raw)
    ref = [imu_to_arrays(deserialize_message(r, Imu)) for r in raw]
    assert samples == [(a, tuple(b), tuple(c), None if d is None else tuple(d))
                       for a, b, c, d in ref]
    assert samples[0][3] is None and (n == 1 or samples[1][3] is not None)
    assert stamps == [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in msgs]


def test_a_message_of_another_layout_goes_through_rclpy():
    m = imu_series_messages(ImuSeries(np.array([1.0]), np.ones((1, 3)), np.ones((1, 3))))[0]
    raw = bytearray(serialize_message(m))
    raw += bytes(8)  # trailing bytes: not the fixed layout; rclpy ignores them
    samples, stamps = imu_cdr_to_arrays([bytes(raw)])
    assert samples == [imu_to_arrays(m)] and stamps == [10**9]
