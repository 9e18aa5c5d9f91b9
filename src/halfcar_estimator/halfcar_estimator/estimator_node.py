"""``ros2 run halfcar_estimator estimator``: IMU in, body pitch and vertical acceleration out.

A thin adapter around :class:`halfcar_estimator.pipeline.EstimatorPipeline`
(the core :class:`halfcar.estimation.PitchEstimator` plus mount calibration and
input statistics). Parameters: :data:`halfcar_estimator.config.SPECS`.

==========================  ==========================================  ========================
topic                       type                                        content
==========================  ==========================================  ========================
``input_topic`` (``imu``)   sensor_msgs/Imu (subscribed)                raw IMU, REP-103 units
``imu/data``                sensor_msgs/Imu                             orientation filled in
``pitch``                   geometry_msgs/Vector3Stamped                (roll, pitch, yaw) rad
``vertical_acceleration``   geometry_msgs/AccelWithCovarianceStamped    ``linear.z`` (m/s^2)
``/diagnostics``            diagnostic_msgs/DiagnosticArray             rate, gaps, rejected
==========================  ==========================================  ========================

See :mod:`halfcar_estimator.messages` for the field mapping. Rejected input samples
(non-finite, duplicate or out-of-order stamps) produce no output; they are counted
on ``/diagnostics``.
"""

from __future__ import annotations

import sys

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import AccelWithCovarianceStamped, Vector3Stamped
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu

from halfcar.estimation import Flags

from . import config as cfgmod
from .messages import OutputMessages, imu_to_arrays, seconds_to_stamp
from .pipeline import EstimatorPipeline
from .run import run_node

NAME = "estimator"


class EstimatorNode(Node):
    """Subscribes ``sensor_msgs/Imu`` and publishes the estimate of every accepted sample."""

    def __init__(self, **kwargs):
        super().__init__(NAME, **kwargs)
        self._values = cfgmod.defaults()
        self._declaring = True
        self.add_on_set_parameters_callback(self._on_set)
        self.add_post_set_parameters_callback(self._post_set)
        for spec in cfgmod.SPECS:
            desc = ParameterDescriptor(
                description=spec.description + (f" [{spec.unit}]" if spec.unit else ""),
                read_only=spec.read_only,
                additional_constraints=("one of: " + ", ".join(spec.choices)
                                        if spec.choices else ""))
            if spec.kind is float:
                desc.dynamic_typing = True  # "-p gate:=5" (an int) is accepted, then checked
            self.declare_parameter(spec.name, spec.default, desc)
        self._declaring = False
        self.pipeline = EstimatorPipeline(self._values)
        self._out = OutputMessages()
        v = self._values
        qos = QoSProfile(depth=v["qos.depth"], reliability=(
            ReliabilityPolicy.RELIABLE if v["qos.reliability"] == "reliable"
            else ReliabilityPolicy.BEST_EFFORT))
        self.imu_pub = self.create_publisher(Imu, "imu/data", qos)
        self.pitch_pub = self.create_publisher(Vector3Stamped, "pitch", qos)
        self.accel_pub = self.create_publisher(AccelWithCovarianceStamped,
                                               "vertical_acceleration", qos)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.sub = self.create_subscription(Imu, v["input_topic"], self._on_imu, qos)
        self.timer = self.create_timer(v["diagnostics_period"], self._publish_diagnostics)
        self.get_logger().info(
            f"estimating from {self.sub.topic_name} ({v['qos.reliability']}, depth "
            f"{v['qos.depth']}) into frame {v['output_frame']!r}"
            + (f"; calibrating the mount over the first {v['mount.calibrate']:g} s"
               if v["mount.calibrate"] > 0 else ""))

    # -- parameters --------------------------------------------------------------------
    def _on_set(self, params) -> SetParametersResult:
        reason = cfgmod.check_update(self._values, {p.name: p.value for p in params})
        if reason is not None:
            return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _post_set(self, params) -> None:
        changes = {p.name: cfgmod.coerce(p.name, p.value) for p in params}
        self._values.update(changes)
        if not self._declaring:
            self.pipeline.update_values(changes)

    # -- data --------------------------------------------------------------------------
    def _on_imu(self, msg: Imu) -> None:
        t, accel, gyro, quat = imu_to_arrays(msg)
        outputs = self.pipeline.process(t, accel, gyro, quat)
        cfg = self.pipeline.estimator.config
        frame = self._values["output_frame"]
        for out in outputs:
            if out.estimate.flags & Flags.REJECTED:
                continue
            stamp = msg.header.stamp if len(outputs) == 1 else seconds_to_stamp(out.estimate.t)
            imu, pitch, acc = self._out.fill(stamp, frame, out, cfg.gyro_std ** 2,
                                             cfg.accel_std ** 2)
            self.imu_pub.publish(imu)
            self.pitch_pub.publish(pitch)
            self.accel_pub.publish(acc)

    def _publish_diagnostics(self) -> None:
        level, message, values = self.pipeline.diagnostics()
        status = DiagnosticStatus(level=bytes([level]), name=f"{self.get_name()}: IMU input",
                                  message=message, hardware_id=self.sub.topic_name)
        status.values = [KeyValue(key=k, value=_fmt(v)) for k, v in values.items()]
        arr = DiagnosticArray(status=[status])
        arr.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(arr)


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def main(args=None) -> int:
    """Console-script entry point; ``args`` default to ``sys.argv`` (``--ros-args ...``)."""
    return run_node("estimator", EstimatorNode, args)


if __name__ == "__main__":
    sys.exit(main())
