"""``ros2 run halfcar_sim simulator``: the half-car over a road, as an IMU and truth topics.

A thin adapter: parameters come from :mod:`halfcar_sim.config` (schema and
validation), the drive is computed once per configuration with numpy
(:func:`halfcar_sim.plan.compute_drive`) and :class:`halfcar_sim.plan.Schedule`
says which samples are due; this module only declares, converts and publishes.

Topics (all stamped with the simulated sample time, see ``stamp_origin``; the full
mapping is in docs/ros.md):

* ``imu`` -- sensor_msgs/Imu: specific force (gravity included), angular velocity,
  orientation or ``orientation_covariance[0] = -1``;
* ``truth/pitch`` -- geometry_msgs/Vector3Stamped: REP-103 (roll, pitch, yaw),
  ``vector.y = -phi``;
* ``truth/twist`` -- geometry_msgs/TwistStamped: ``linear.z`` heave velocity,
  ``angular.y = -phi'``;
* ``truth/vertical_acceleration`` -- geometry_msgs/AccelStamped: ``linear.z`` CoG vertical
  acceleration without gravity, ``angular.y = -phi''``;
* ``truth/travel`` -- sensor_msgs/JointState: front/rear suspension extension and rate;
* ``/clock`` -- rosgraph_msgs/Clock: simulated time (``publish_clock``).
"""

from __future__ import annotations

import sys
import time

import rclpy
from builtin_interfaces.msg import Time
from geometry_msgs.msg import AccelStamped, TwistStamped, Vector3Stamped
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.duration import Duration
from rclpy.exceptions import InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _impl
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState

from halfcar.common.node_parameters import descriptor_fields, reject_unknown

from . import config as cfgmod
from .plan import Pacer, Schedule, compute_drive, split_ns, stamp_ns

#: Timer period of the publishing loop (s); due samples are caught up each tick.
TICK = 0.005
#: Most samples published in one tick when running as fast as possible, so
#: parameter services stay responsive.
CHUNK = 200
TRAVEL_JOINTS = ["front_suspension", "rear_suspension"]


def _stamp(ns: int) -> Time:
    sec, nsec = split_ns(ns)
    return Time(sec=sec, nanosec=nsec)


class SimulatorNode(Node):
    """Publishes the simulated IMU and the ground truth of a half-car drive.

    Parameters are those of :data:`halfcar_sim.config.SPECS`; bad values are
    rejected with a reason, at start-up and at run time. A change that alters
    the drive is simulated at once and takes effect at the next pass (or
    starts a new run when a single run is over).
    """

    def __init__(self, **kwargs):
        super().__init__("simulator", **kwargs)
        self._values = cfgmod.defaults()
        self.add_pre_set_parameters_callback(self._pre_set)
        self.add_on_set_parameters_callback(self._on_set)
        self.add_post_set_parameters_callback(self._post_set)
        self._declaring = True
        self._candidate = None
        overrides = {n: p.value for n, p in getattr(self, "_parameter_overrides", {}).items()}
        for spec in cfgmod.SPECS:
            desc = ParameterDescriptor(**descriptor_fields(spec))
            # Our own type check first (clear reason; "-p speed:=2" becomes the double 2.0),
            # then declare statically typed with the checked value.
            value = (cfgmod.coerce(spec.name, overrides[spec.name]) if spec.name in overrides
                     else spec.default)
            self.declare_parameter(spec.name, value, desc, ignore_override=True)
        self._declaring = False
        # rclpy silently ignores overrides of undeclared names; a typo must not be lost.
        reject_unknown(overrides, list(cfgmod.SPEC_BY_NAME))
        # Whole-set validation (declaration validated each value against the others'
        # values as they were at that moment).
        self.config = cfgmod.build_config(self._values)
        self.drive = compute_drive(self.config)

        v = self._values
        qos = QoSProfile(
            depth=v["qos.depth"],
            reliability=(ReliabilityPolicy.RELIABLE if v["qos.reliability"] == "reliable"
                         else ReliabilityPolicy.BEST_EFFORT))
        self.imu_pub = self.create_publisher(Imu, "imu", qos)
        self.truth_pubs = {}
        if v["publish_truth"]:
            self.truth_pubs = {
                "pitch": self.create_publisher(Vector3Stamped, "truth/pitch", qos),
                "twist": self.create_publisher(TwistStamped, "truth/twist", qos),
                "accel": self.create_publisher(AccelStamped, "truth/vertical_acceleration", qos),
                "travel": self.create_publisher(JointState, "truth/travel", qos),
            }
        self.clock_pub = (self.create_publisher(Clock, "/clock", QoSProfile(depth=10))
                          if v["publish_clock"] else None)

        self.schedule = Schedule(self.drive, v["repeat"])
        self.pacer: Pacer | None = None
        self.origin_ns = 0
        self.finished = False
        self._wait_started = time.monotonic()
        self._published = 0
        self.timer = self.create_timer(TICK, self._tick)
        self.get_logger().info(
            f"{self.config.road.to_dict()} at {v['speed']:.3f} m/s: {len(self.drive)} IMU samples "
            f"at {v['imu.rate']:g} Hz per pass of {self.drive.period:.3f} s; "
            f"rate_factor {v['rate_factor']:g}"
            + (f"; waiting for {v['wait_for_subscribers']} subscriber(s)"
               if v["wait_for_subscribers"] else ""))

    # -- parameters ------------------------------------------------------------------------
    def _pre_set(self, params):
        """Integers given for double parameters become doubles (``ros2 param set speed 2``)."""
        out = []
        for p in params:
            spec = cfgmod.SPEC_BY_NAME.get(p.name)
            if spec is not None and spec.kind is float and p.type_ == Parameter.Type.INTEGER:
                p = Parameter(p.name, value=float(p.value))
            out.append(p)
        return out

    def _on_set(self, params) -> SetParametersResult:
        # Parameters rclpy declares itself (use_sim_time) are not ours to judge.
        changes = {p.name: p.value for p in params if p.name in cfgmod.SPEC_BY_NAME}
        if not changes:
            return SetParametersResult(successful=True)
        reason = cfgmod.check_update(self._values, changes)
        self._candidate = None
        new = {**self._values, **changes}
        if reason is None and not self._declaring and cfgmod.restart_needed(self._values, new):
            try:  # simulate now: a drive without samples is also a bad value
                config = cfgmod.build_config(new)
                self._candidate = (config, compute_drive(config))
            except ValueError as exc:
                reason = str(exc)
        if reason is not None:
            return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _post_set(self, params) -> None:
        old = dict(self._values)
        for p in params:
            if p.name in cfgmod.SPEC_BY_NAME:
                self._values[p.name] = cfgmod.coerce(p.name, p.value)
        if self._declaring:
            return
        new = self._values
        if new["rate_factor"] != old["rate_factor"] and self.pacer is not None:
            self.pacer.set_factor(new["rate_factor"], time.monotonic(), self.schedule.position)
        self.schedule.repeat = new["repeat"]
        if cfgmod.restart_needed(old, new) and self._candidate is not None:
            self.config, self.drive = self._candidate
            self._candidate = None
            self.schedule.replace(self.drive)
            self.finished = False
            self.get_logger().info(f"parameters changed: new drive of {len(self.drive)} samples "
                                   "from the next pass")

    # -- publishing ------------------------------------------------------------------------
    def _subscribers_ready(self) -> bool:
        need = self._values["wait_for_subscribers"]
        pubs = [self.imu_pub, *self.truth_pubs.values()]
        if self.clock_pub is not None:
            pubs.append(self.clock_pub)
        if all(p.get_subscription_count() >= need for p in pubs):
            return True
        timeout = self._values["wait_timeout"]
        if timeout and time.monotonic() - self._wait_started > timeout:
            self.get_logger().warn(f"no {need} subscriber(s) after {timeout:g} s; starting")
            return True
        return False

    def _tick(self) -> None:
        if self.finished:
            return
        if self.pacer is None:
            if not self._subscribers_ready():
                return
            self.pacer = Pacer(self._values["rate_factor"], time.monotonic())
            self.origin_ns = (self.get_clock().now().nanoseconds
                              if self._values["stamp_origin"] == "wall" else 0)
        rows = self.schedule.take(self.pacer.sim_time(time.monotonic()), CHUNK)
        if rows and self.clock_pub is not None:
            self.clock_pub.publish(Clock(clock=_stamp(stamp_ns(self.origin_ns,
                                                               rows[-1].sim_time))))
        for row in rows:
            self._publish(row)
        self._published += len(rows)
        if self.schedule.finished:
            self.finished = True
            self.get_logger().info(f"drive done: {self._published} IMU samples published")

    def _publish(self, row) -> None:
        d, i = row.drive, row.index
        rows = d.rows
        stamp = _stamp(stamp_ns(self.origin_ns, row.sim_time))
        m = Imu()
        m.header.stamp = stamp
        m.header.frame_id = self._values["imu.frame_id"]
        a, g = rows["accel"][i], rows["gyro"][i]
        m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z = a
        m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = g
        m.linear_acceleration_covariance = d.accel_cov
        m.angular_velocity_covariance = d.gyro_cov
        if rows["orientation"] is None:
            m.orientation_covariance[0] = -1.0
        else:
            q = rows["orientation"][i]
            m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w = q
        self.imu_pub.publish(m)
        if not self.truth_pubs:
            return
        frame = "base_link"
        p = Vector3Stamped()
        p.header.stamp, p.header.frame_id = stamp, frame
        p.vector.y = rows["pitch"][i]  # REP-103: -phi
        self.truth_pubs["pitch"].publish(p)
        tw = TwistStamped()
        tw.header.stamp, tw.header.frame_id = stamp, frame
        tw.twist.linear.z = rows["heave_velocity"][i]
        tw.twist.angular.y = rows["pitch_rate"][i]
        self.truth_pubs["twist"].publish(tw)
        ac = AccelStamped()
        ac.header.stamp, ac.header.frame_id = stamp, frame
        ac.accel.linear.z = rows["heave_acceleration"][i]
        ac.accel.angular.y = rows["pitch_acceleration"][i]
        self.truth_pubs["accel"].publish(ac)
        js = JointState()
        js.header.stamp, js.header.frame_id = stamp, frame
        js.name = TRAVEL_JOINTS
        js.position = rows["travel"][i]
        js.velocity = rows["travel_rate"][i]
        self.truth_pubs["travel"].publish(js)

    def flush(self, timeout: float = 5.0) -> bool:
        """Wait until every subscriber acknowledged what was published (reliable QoS)."""
        ok = True
        for pub in [self.imu_pub, *self.truth_pubs.values()]:
            ok &= pub.wait_for_all_acked(Duration(seconds=timeout))
        return ok

    @property
    def exit_requested(self) -> bool:
        """True when the single run has finished and ``exit_when_done`` asks the node to exit."""
        return self.finished and self._values["exit_when_done"] and not self._values["repeat"]


def main(args=None) -> int:
    """Console-script entry point; ``args`` default to ``sys.argv`` (``--ros-args ...``)."""
    args = sys.argv if args is None else args
    from halfcar.common.node_parameters import node_help, wants_help

    if wants_help(args):  # never starts the node
        print(node_help("simulator", "halfcar_sim", cfgmod.SCHEMA.help_rows(),
                        "Publishes sensor_msgs/Imu on imu and the ground truth on truth/* "
                        "for the half-car driving over a road (docs/ros.md)."))
        return 0
    node = None
    code = 0
    try:
        rclpy.init(args=args)
        try:
            node = SimulatorNode()
        except InvalidParameterValueException as exc:
            # rclpy words it "Invalid parameter value (v) for parameter. Reason: <ours>: name"
            reason = str(exc).partition("Reason: ")[2].rpartition(":")[0] or str(exc)
            print(f"simulator: rejected parameter: {reason}", file=sys.stderr, flush=True)
            return 2
        except ValueError as exc:  # ConfigError, or a drive the core refuses
            print(f"simulator: rejected parameters: {exc}", file=sys.stderr, flush=True)
            return 2
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while rclpy.ok() and not node.exit_requested:
            executor.spin_once(timeout_sec=0.1)
        if node.exit_requested:
            node.flush()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except _impl.RCLError:  # rclpy exposes it from its C extension only
        # Ctrl-C's shutdown can land between two waits: the executor's next wait set then
        # meets a shut-down context. That is the same clean stop, not an error.
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
