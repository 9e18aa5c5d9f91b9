"""Feed an ImuSeries into a running estimator node over DDS and collect its outputs.

Reusable by any DDS test (e.g. replaying a bundled bag's samples)::

    out = run_through_estimator(imu, {"mount.roll": 0.1})
    out["pitch"], out["vertical_acceleration"], out["diagnostics"]["total_nonfinite"]
"""

from __future__ import annotations

import numpy as np
from rosutil import TIMEOUT, Listener, NodeProcess, stamp_seconds


def _diag_values(msg) -> dict:
    return {kv.key: kv.value for s in msg.status for kv in s.values}


def run_through_estimator(imu, params=None, *, n_expected=None, input_topic="imu",
                          timeout=TIMEOUT, frame_ids=None) -> dict:
    """Publish every sample of ``imu`` (reliable, in order) to a fresh ``estimator`` process.

    Waits for matching before publishing, then for ``n_expected`` outputs (default:
    one per sample) and for a ``/diagnostics`` message that has seen every sample.
    Returns arrays ``t, roll, pitch, pitch_var, vertical_acceleration,
    vertical_acceleration_var`` (from ``pitch``, ``imu/data`` and
    ``vertical_acceleration``), the ``imu/data`` messages and the last diagnostics
    key-values. ``frame_ids``: ``{sample index: frame_id}`` to send some messages from
    another frame.
    """
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import AccelWithCovarianceStamped, Vector3Stamped
    from sensor_msgs.msg import Imu

    from halfcar_estimator.messages import imu_series_messages

    msgs = imu_series_messages(imu)
    for k, frame in (frame_ids or {}).items():
        msgs[k].header.frame_id = frame
    n_expected = len(msgs) if n_expected is None else n_expected
    depth = max(1000, len(msgs) + 10)
    # A replay of a whole series wants every sample: reliable input, a queue for all of it
    # (the node's default is sensor-data QoS, which drops rather than delays).
    params = {"qos.depth": depth, "qos.reliability": "reliable", "input_topic": input_topic,
              "diagnostics_period": 0.5, **(params or {})}
    with Listener("estimator_feed") as ls:
        qos = ls.qos(depth=depth)
        imu_out = ls.subscribe("imu/data", Imu, qos)
        pitch = ls.subscribe("pitch", Vector3Stamped, qos)
        acc = ls.subscribe("vertical_acceleration", AccelWithCovarianceStamped, qos)
        diags = ls.subscribe("/diagnostics", DiagnosticArray, ls.qos(depth=100))
        pub = ls.node.create_publisher(Imu, input_topic, qos)
        with NodeProcess(["estimator"], params) as node:
            try:
                ls.spin_until(lambda: pub.get_subscription_count() >= 1, timeout,
                              "the estimator to subscribe")
                for topic in ("imu/data", "pitch", "vertical_acceleration"):
                    ls.wait_for_publishers(topic, 1, timeout)
                ls.spin_until(lambda: ls.node.count_subscribers(input_topic) >= 1, timeout)
                for m in msgs:
                    pub.publish(m)
                ls.spin_until(lambda: min(len(imu_out), len(pitch), len(acc)) >= n_expected,
                              timeout, f"{n_expected} outputs (have {len(pitch)})")
                ls.spin_until(lambda: diags and int(_diag_values(diags[-1]).get(
                    "total_samples", -1)) >= len(msgs), timeout, "diagnostics of every sample")
            except AssertionError as exc:
                node.stop()
                raise AssertionError(f"{exc}\n{node.output}") from None
            code = node.stop()  # Ctrl-C: a clean shutdown exits 0
            assert code == 0, f"estimator exited with {code}\n{node.output}"
    return {
        "t": np.array([stamp_seconds(m) for m in pitch]),
        "roll": np.array([m.vector.x for m in pitch]),
        "pitch": np.array([m.vector.y for m in pitch]),
        "pitch_var": np.array([m.orientation_covariance[4] for m in imu_out]),
        "vertical_acceleration": np.array([m.accel.accel.linear.z for m in acc]),
        "vertical_acceleration_var": np.array([m.accel.covariance[14] for m in acc]),
        "imu_data": list(imu_out),
        "diagnostics": _diag_values(diags[-1]),
        "diagnostics_messages": list(diags),
    }
