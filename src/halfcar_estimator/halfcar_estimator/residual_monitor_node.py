"""``ros2 run halfcar_estimator residual_monitor``: model-vs-measurement residual, online.

A thin adapter of :class:`halfcar.analysis.residual_monitor.ResidualMonitor` (built by
:func:`halfcar_estimator.monitor_config.build_monitor`; parameters:
:data:`halfcar_estimator.monitor_config.SPECS`). It subscribes the raw IMU
(gravity included), runs the calibrated model alongside it, aligned to the bump,
and publishes

==========================  ===================================  ===============================
topic                       type                                 content
==========================  ===================================  ===============================
``input_topic`` (``imu``)   sensor_msgs/Imu (subscribed)         raw IMU, REP-103
``residual``                geometry_msgs/Vector3Stamped         measured - model, in noise std:
                                                                 ``x`` gyro y, ``z`` accel z;
                                                                 one per sample after alignment,
                                                                 at the sample's stamp
``/diagnostics``            diagnostic_msgs/DiagnosticArray      OK while the residual looks like
                                                                 noise, WARN when it does not;
                                                                 ``suspected_effect`` names the
                                                                 leading suspect (or ``none``)
==========================  ===================================  ===============================

``/diagnostics`` goes out when the level or the suspect changes and otherwise at
most every ``diagnostics_period`` s of message time. Changing a model parameter
at run time rebuilds the model and starts the drive afresh.
"""

from __future__ import annotations

import sys

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Vector3Stamped
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu

from . import monitor_config as cfgmod
from .run import run_node

NAME = "residual_monitor"
_LEVEL = {"OK": DiagnosticStatus.OK, "WARN": DiagnosticStatus.WARN}


class ResidualMonitorNode(Node):
    """Feeds every ``Imu`` sample to the monitor; publishes its residual and status."""

    def __init__(self, **kwargs):
        super().__init__(NAME, **kwargs)
        self._values = cfgmod.defaults()
        self.add_on_set_parameters_callback(self._on_set)
        self.add_post_set_parameters_callback(self._post_set)
        self._declaring = True
        for spec in cfgmod.SPECS:
            desc = ParameterDescriptor(
                description=spec.description + (f" [{spec.unit}]" if spec.unit else ""),
                read_only=spec.read_only,
                additional_constraints=("one of: " + ", ".join(spec.choices)
                                        if spec.choices else ""))
            if spec.kind is float:
                desc.dynamic_typing = True  # "-p speed:=2" (an int) is accepted, then checked
            default = spec.default
            if spec.kind is list:  # an empty list has no ROS type: declare it typed, unset
                default = list(default) or Parameter.Type.STRING_ARRAY
            self.declare_parameter(spec.name, default, desc)
        self._declaring = False
        self.counters = {"samples": 0, "rejected_samples": 0, "resets": 0}
        self._last_key = None
        self._last_diag_t = None
        self._stamps: dict[float, object] = {}
        self.monitor = self._build()
        v = self._values
        qos = QoSProfile(depth=v["qos.depth"], reliability=(
            ReliabilityPolicy.RELIABLE if v["qos.reliability"] == "reliable"
            else ReliabilityPolicy.BEST_EFFORT))
        self.pub_residual = self.create_publisher(Vector3Stamped, "residual", qos)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 100)
        self.sub = self.create_subscription(Imu, v["input_topic"], self._on_imu, qos)

    # -- parameters --------------------------------------------------------------------
    def _on_set(self, params) -> SetParametersResult:
        reason = cfgmod.check_update(self._values, {p.name: p.value for p in params})
        return SetParametersResult(successful=reason is None, reason=reason or "")

    def _post_set(self, params) -> None:
        self._values.update({p.name: cfgmod.coerce(p.name, p.value) for p in params})
        if not self._declaring and any(p.name in cfgmod.MODEL_PARAMS for p in params):
            self.monitor = self._build()
            self._stamps.clear()

    def _build(self):
        v = self._values
        mon = cfgmod.build_monitor(v)
        self.get_logger().info(
            f"model ready: {v['vehicle_yaml'] or 'Table 3 vehicle'} at {v['speed']:.3g} m/s over "
            f"a {100 * v['bump_height']:g} cm x {100 * v['bump_width']:g} cm bump; candidates: "
            f"{', '.join(v['candidate_effects']) or 'none'}; mismatch directions: "
            f"{', '.join(v['mismatch_parameters']) or 'none'}")
        return mon

    # -- data --------------------------------------------------------------------------
    def _on_imu(self, msg: Imu) -> None:
        t = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        values = {"gyro_y": msg.angular_velocity.y, "accel_z": msg.linear_acceleration.z}
        self.counters["samples"] += 1
        try:
            status = self.monitor.update(t, values)
        except ValueError as exc:
            self.counters["rejected_samples"] += 1
            self.get_logger().warn(f"sample rejected: {exc}", throttle_duration_sec=5.0)
            return
        if status.reset:
            self.counters["resets"] += 1
            self._stamps.clear()
            self._last_diag_t = None
            self.get_logger().warn(status.message)
        self._stamps[t] = msg.header.stamp
        for ts, r in status.resolved:
            out = Vector3Stamped()
            out.header.stamp = self._stamps.pop(ts, msg.header.stamp)
            out.header.frame_id = msg.header.frame_id
            out.vector.x = float(r["gyro_y"])
            out.vector.z = float(r["accel_z"])
            self.pub_residual.publish(out)
        if status.arrival is None:  # before the bump no sample gets a residual
            self._stamps.clear()
        self._publish_status(msg, t, status)

    def _publish_status(self, msg, t, status) -> None:
        key = (status.level, status.suspected_effect)
        period = self._values["diagnostics_period"]
        if key == self._last_key and self._last_diag_t is not None \
                and t - self._last_diag_t < period:
            return
        if status.level != (self._last_key or (None,))[0]:
            if status.level == "WARN":
                self.get_logger().warn(f"WARN: {status.message}")
            else:
                self.get_logger().info(f"{status.level}: {status.message}")
        self._last_key, self._last_diag_t = key, t
        d = DiagnosticStatus(name=f"{self.get_name()}: model residual",
                             hardware_id=self.sub.topic_name, level=_LEVEL[status.level],
                             message=status.message)
        values = cfgmod.status_values(status, self.monitor, self.counters,
                                      self._values["parameter_step"])
        d.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        arr = DiagnosticArray(status=[d])
        arr.header.stamp = msg.header.stamp
        self.pub_diag.publish(arr)


def main(args=None) -> int:
    """Console-script entry point; ``args`` default to ``sys.argv`` (``--ros-args ...``)."""
    return run_node(NAME, ResidualMonitorNode, args)


if __name__ == "__main__":
    sys.exit(main())
