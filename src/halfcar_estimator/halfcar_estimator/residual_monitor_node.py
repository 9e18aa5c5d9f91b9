"""ROS 2 adapter of :mod:`halfcar.monitor`: model-vs-measurement residual, online.

Subscribes ``sensor_msgs/Imu`` (raw IMU, gravity included), runs the
calibrated model alongside it, and publishes

* ``residual`` (``geometry_msgs/Vector3Stamped``): normalised residual,
  ``x`` = gyro y, ``z`` = accelerometer z, in units of the channel's noise std;
* ``/diagnostics`` (``diagnostic_msgs/DiagnosticArray``): OK while the residual
  looks like noise, WARN when it does not, naming the leading suspected effect.
"""

from __future__ import annotations

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Vector3Stamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu

from halfcar.monitor import ResidualMonitor, effect_signatures, predict_channels
from halfcar.params import VehicleParams
from halfcar.road import ParabolicBump

_LEVEL = {"OK": DiagnosticStatus.OK, "WARN": DiagnosticStatus.WARN}


def load_vehicle(path: str) -> VehicleParams:
    """Vehicle from a YAML file (top level or under ``vehicle:``); Table 3 if ``path`` is empty."""
    if not path:
        return VehicleParams()
    import yaml

    with open(path) as f:
        data = yaml.safe_load(f) or {}
    return VehicleParams.from_dict(data.get("vehicle", data), source=path)


def candidate_effects(names: list[str]):
    """Effect instances at their default magnitudes (empty when the library is absent)."""
    if not names:
        return []
    from halfcar import effects

    return [effects.get_effect(n) for n in names]


class ResidualMonitorNode(Node):
    def __init__(self):
        super().__init__("residual_monitor")
        self.declare_parameter("imu_topic", "imu")
        self.declare_parameter("vehicle_yaml", "")
        self.declare_parameter("speed", 4.57 / 3.6)
        self.declare_parameter("bump_height", 0.04)
        self.declare_parameter("bump_width", 0.40)
        self.declare_parameter("gyro_noise_std", 0.003)
        self.declare_parameter("accel_noise_std", 0.03)
        self.declare_parameter("window", 20)
        self.declare_parameter("candidate_effects", [""])
        self.declare_parameter("reliable", True)
        self.add_on_set_parameters_callback(self._check_parameters)
        self.monitor = self._build_monitor()
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE
                         if self.get_parameter("reliable").value
                         else ReliabilityPolicy.BEST_EFFORT)
        self.pub_residual = self.create_publisher(Vector3Stamped, "residual", 10)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_subscription(Imu, self.get_parameter("imu_topic").value, self._on_imu, qos)
        self.rejected = 0
        self.last_level = None

    def _check_parameters(self, params):
        for p in params:
            v = p.value
            if p.name in ("speed", "bump_height", "bump_width", "gyro_noise_std",
                          "accel_noise_std") and not (isinstance(v, float) and v > 0):
                return SetParametersResult(successful=False,
                                           reason=f"{p.name} must be > 0; got {v!r}")
            if p.name == "window" and not (isinstance(v, int) and v >= 3):
                return SetParametersResult(successful=False,
                                           reason=f"window must be an integer >= 3; got {v!r}")
        return SetParametersResult(successful=True)

    def _build_monitor(self) -> ResidualMonitor:
        g = self.get_parameter
        params = load_vehicle(g("vehicle_yaml").value)
        road = ParabolicBump(height_m=g("bump_height").value, width=g("bump_width").value)
        speed = g("speed").value
        names = [n for n in g("candidate_effects").value if n]
        pred = predict_channels(params, road, speed)
        sigs = effect_signatures(params, road, speed, candidate_effects(names)) if names else {}
        return ResidualMonitor(pred, {"gyro_y": g("gyro_noise_std").value,
                                      "accel_z": g("accel_noise_std").value},
                               signatures=sigs, window=g("window").value)

    def _on_imu(self, msg: Imu):
        t = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        values = {"gyro_y": msg.angular_velocity.y, "accel_z": msg.linear_acceleration.z}
        try:
            status = self.monitor.update(t, values)
        except ValueError as exc:
            self.rejected += 1
            self.get_logger().warn(f"sample rejected: {exc}")
            return
        if status.residual:
            out = Vector3Stamped()
            out.header = msg.header
            out.vector.x = float(status.residual.get("gyro_y", 0.0))
            out.vector.z = float(status.residual.get("accel_z", 0.0))
            self.pub_residual.publish(out)
        self._publish_status(msg, status)

    def _publish_status(self, msg, status):
        d = DiagnosticStatus(name="halfcar: model residual", hardware_id="halfcar",
                             level=_LEVEL[status.level], message=status.message)
        d.values = [KeyValue(key="suspected_effect", value=status.suspected_effect or "none"),
                    KeyValue(key="window_mean_square", value=f"{status.window_chi2:.3f}"),
                    KeyValue(key="bump_arrival_s",
                             value="" if status.arrival is None else f"{status.arrival:.3f}"),
                    KeyValue(key="rejected_samples", value=str(self.rejected))]
        arr = DiagnosticArray()
        arr.header.stamp = msg.header.stamp
        arr.status = [d]
        self.pub_diag.publish(arr)
        if status.level != self.last_level:
            self.get_logger().info(f"{status.level}: {status.message}")
            self.last_level = status.level


def main(args=None):
    rclpy.init(args=args)
    node = None
    try:
        node = ResidualMonitorNode()
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
