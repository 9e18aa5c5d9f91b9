"""``ros2 run halfcar_estimator estimator``: IMU in, body pitch and vertical acceleration out.

A thin adapter around :class:`halfcar_estimator.pipeline.EstimatorPipeline`
(the core :class:`halfcar.estimation.ModelEstimator` -- ``filter:=model``, the half car
of ``vehicle.*`` -- or :class:`halfcar.estimation.PitchEstimator` -- ``filter:=kinematic``
-- plus mount calibration and input accounting). Parameters:
:data:`halfcar_estimator.config.SPECS`; an unknown or ill-typed one ends the node with
one line (exit 2).

QoS: the input is sensor data by default (BEST_EFFORT, keep last 5, as IMU drivers
publish: a RELIABLE publisher matches it too), so a slow moment drops samples -- counted
on ``/diagnostics`` from the stamps -- instead of queueing them and answering late. The
outputs are RELIABLE (keep last 10). Both are overridable with the standard
``qos_overrides./<topic>.<subscription|publisher>.<policy>`` parameters. The input
topic is ``imu`` (``input_topic``, or remap ``imu:=imu/data_raw`` as for
imu_filter_madgwick).

==========================  ==========================================  ========================
topic                       type                                        content
==========================  ==========================================  ========================
``input_topic`` (``imu``)   sensor_msgs/Imu (subscribed)                raw IMU, REP-103 units
``imu/data``                sensor_msgs/Imu                             orientation filled in
``pitch``                   geometry_msgs/Vector3Stamped                (roll, pitch, yaw) rad
``vertical_acceleration``   geometry_msgs/AccelWithCovarianceStamped    ``linear.z`` (m/s^2)
``speed_topic`` (optional)  geometry_msgs/TwistStamped or               speed for the road model
                            nav_msgs/Odometry (subscribed)
``/diagnostics``            diagnostic_msgs/DiagnosticArray             rate, lost, latency
==========================  ==========================================  ========================

The Imu subscription is raw: every message queued at a wakeup (at most :data:`MAX_BATCH`)
is taken in one callback and decoded from its bytes together
(:func:`halfcar_estimator.messages.imu_cdr_to_arrays`). ``mount_from_tf`` looks the mount
up from TF (``output_frame`` -> the input's frame) when tf2_ros is installed.

See :mod:`halfcar_estimator.messages` for the field mapping. Rejected input samples
(non-finite, duplicate or out-of-order stamps) produce no output; they are counted
on ``/diagnostics``.
"""

from __future__ import annotations

import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import AccelWithCovarianceStamped, Vector3Stamped
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.qos_overriding_options import QoSOverridingOptions
from sensor_msgs.msg import Imu

from halfcar.common.node_parameters import descriptor_fields, reject_unknown
from halfcar.estimation import Flags, mount_from_transform

from . import config as cfgmod
from .messages import OutputMessages, imu_cdr_to_arrays, ns_to_stamp, seconds_to_stamp
from .pipeline import EstimatorPipeline
from .run import run_node

NAME = "estimator"
#: At most this many queued messages are processed in one callback (then the executor
#: serves timers and parameter services before the rest).
MAX_BATCH = 64


def _queue_taker(sub, msg_type, raw: bool):
    """A function taking the next queued message of ``sub`` (None when empty), or None if
    this rclpy does not expose the subscription's take (then one message per callback)."""
    handle = getattr(sub, "handle", None)
    if handle is None or not hasattr(handle, "take_message"):
        return None

    def take():
        with handle:
            got = handle.take_message(msg_type, raw)
        return None if got is None else got[0]

    return take


class EstimatorNode(Node):
    """Subscribes ``sensor_msgs/Imu`` and publishes the estimate of every accepted sample."""

    def __init__(self, **kwargs):
        super().__init__(NAME, **kwargs)
        self._values = cfgmod.defaults()
        self._declaring = True
        self.add_on_set_parameters_callback(self._on_set)
        self.add_post_set_parameters_callback(self._post_set)
        overrides = {n: p.value for n, p in getattr(self, "_parameter_overrides", {}).items()}
        for spec in cfgmod.SPECS:
            desc = ParameterDescriptor(**descriptor_fields(spec))
            if spec.kind is float:
                desc.dynamic_typing = True  # "-p gate:=5" (an int) is accepted, then checked
            # Our own check first: "-p use_orientation:=1" gets one line naming it.
            value = (cfgmod.coerce(spec.name, overrides[spec.name]) if spec.name in overrides
                     else spec.default)
            self.declare_parameter(spec.name, value, desc, ignore_override=True)
        self._declaring = False
        # rclpy silently ignores overrides of undeclared names; a typo must not be lost.
        reject_unknown(overrides, list(cfgmod.SPEC_BY_NAME))
        self.pipeline = EstimatorPipeline(self._values)
        self._out = OutputMessages()
        v = self._values
        qos_in = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=v["qos.depth"], reliability=(
            ReliabilityPolicy.RELIABLE if v["qos.reliability"] == "reliable"
            else ReliabilityPolicy.BEST_EFFORT))
        qos_out = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        overridable = QoSOverridingOptions.with_default_policies()
        self.imu_pub = self.create_publisher(Imu, "imu/data", qos_out,
                                             qos_overriding_options=overridable)
        self.pitch_pub = self.create_publisher(Vector3Stamped, "pitch", qos_out,
                                               qos_overriding_options=overridable)
        self.accel_pub = self.create_publisher(AccelWithCovarianceStamped,
                                               "vertical_acceleration", qos_out,
                                               qos_overriding_options=overridable)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.dds_lost = 0
        events = SubscriptionEventCallbacks(message_lost=self._on_lost,
                                            incompatible_qos=self._on_incompatible)
        # Raw: the serialised bytes, decoded together (messages.imu_cdr_to_arrays).
        self.sub = self.create_subscription(Imu, v["input_topic"], self._on_imu, qos_in,
                                            event_callbacks=events, raw=True,
                                            qos_overriding_options=overridable)
        self.speed_sub = None
        if v["speed_topic"]:
            if v["speed_type"] == "odometry":
                from nav_msgs.msg import Odometry as speed_type

                def on_speed(m):
                    self.pipeline.set_speed(m.twist.twist.linear.x)
            else:
                from geometry_msgs.msg import TwistStamped as speed_type

                def on_speed(m):
                    self.pipeline.set_speed(m.twist.linear.x)
            self.speed_sub = self.create_subscription(
                speed_type, v["speed_topic"], on_speed, qos_in,
                qos_overriding_options=overridable)
        self.timer = self.create_timer(v["diagnostics_period"], self._publish_diagnostics)
        # Every message queued at a wakeup is taken and processed in that one callback: the
        # executor's per-message wait-set round trip is most of an rclpy node's cost.
        self.batches = 0
        self.batch_max = 0
        self._frame_ref = None  # the input's frame_id (CDR bytes), from its first message
        self.wrong_frame = self._wrong_frame_said = 0
        self._wrong_frame_last = None
        self._take = _queue_taker(self.sub, Imu, raw=True)
        self._tf = self._tf_setup(v["mount_from_tf"])
        q = self.sub.qos_profile if hasattr(self.sub, "qos_profile") else qos_in
        self.get_logger().info(
            f"{v['filter']} filter estimating from {self.sub.topic_name} "
            f"({q.reliability.name.lower()}, depth {q.depth}) into frame "
            f"{v['output_frame']!r}"
            + (f"; speed from {self.speed_sub.topic_name}" if self.speed_sub else "")
            + (f"; calibrating the mount over the first {v['mount.calibrate']:g} s"
               if v["mount.calibrate"] > 0 else ""))

    # -- parameters --------------------------------------------------------------------
    def _on_set(self, params) -> SetParametersResult:
        reason = cfgmod.check_update(self._values, _ours(params))
        if reason is not None:
            return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _post_set(self, params) -> None:
        changes = {n: cfgmod.coerce(n, v) for n, v in _ours(params).items()}
        self._values.update(changes)
        if not self._declaring:
            self.pipeline.update_values(changes)

    # -- data --------------------------------------------------------------------------
    def _on_lost(self, status) -> None:
        self.dds_lost = int(status.total_count)

    def _on_incompatible(self, status) -> None:
        self.get_logger().warning(
            f"a publisher on {self.sub.topic_name} has an incompatible QoS (policy "
            f"{status.last_policy_kind}); it cannot reach this node")

    def _on_imu(self, data: bytes) -> None:
        arrival = time.perf_counter()
        batch = [data]
        if self._take is not None:
            while len(batch) < MAX_BATCH:
                more = self._take()
                if more is None:
                    break
                batch.append(more)
        self.batches += 1
        self.batch_max = max(self.batch_max, len(batch))
        self._check_frames(batch)
        samples, stamps = imu_cdr_to_arrays(batch)
        tf = self._tf
        if tf is not None and not tf["found"] and time.monotonic() >= tf["next_try"]:
            self._tf_lookup(_frame_id(batch[0]))  # deserialises: only when a lookup is due
        cfg = self.pipeline.estimator.config
        frame = self._values["output_frame"]
        # Filling and serialising a message nobody subscribed to is most of the callback.
        pubs = [(k, p) for k, p in enumerate((self.imu_pub, self.pitch_pub, self.accel_pub))
                if p.get_subscription_count()]
        monitor = self.pipeline.monitor
        for sample, ns in zip(samples, stamps, strict=True):
            outputs = self.pipeline.process(*sample)
            for out in outputs if pubs else ():
                if out.estimate.flags & Flags.REJECTED:
                    continue
                stamp = ns_to_stamp(ns) if len(outputs) == 1 else seconds_to_stamp(
                    out.estimate.t)
                msgs = self._out.fill(stamp, frame, out, cfg.gyro_std ** 2, cfg.accel_std ** 2)
                for k, pub in pubs:
                    pub.publish(msgs[k])
            # From this wakeup's start (a queued message waited longer, unseen by us).
            monitor.latency(time.perf_counter() - arrival)

    def _check_frames(self, batch) -> None:
        """Count messages whose ``header.frame_id`` is not the input's (the first message's).

        The mount (mount.*, or TF for that frame) describes one IMU frame: a message from
        another frame is estimated as if it were that one, so it is counted and said on
        /diagnostics (``total_wrong_frame_id``), not silently mixed in.
        """
        for data in batch:
            frame = _frame_bytes(data)
            if self._frame_ref is None:
                self._frame_ref = frame
            elif frame != self._frame_ref:
                self.wrong_frame += 1
                self._wrong_frame_last = frame

    # -- the mount from TF ---------------------------------------------------------------
    def _tf_setup(self, wanted: bool):
        if not wanted:
            return None
        try:
            import tf2_ros
        except ImportError:
            self.get_logger().warning(
                "mount_from_tf: TF is unavailable (tf2_ros is not installed); the mount.* "
                "parameters give the mount")
            return None
        buffer = tf2_ros.Buffer()
        return {"buffer": buffer, "listener": tf2_ros.TransformListener(buffer, self),
                "found": False, "next_try": 0.0}

    def _tf_lookup(self, imu_frame: str) -> None:
        """Until found, at most every 0.5 s: base_link -> the IMU's frame, into the filter."""
        tf = self._tf
        now = time.monotonic()
        if tf["found"] or now < tf["next_try"] or not imu_frame:
            return
        tf["next_try"] = now + 0.5
        import rclpy.time

        base = self._values["output_frame"]
        try:
            msg = tf["buffer"].lookup_transform(base, imu_frame, rclpy.time.Time())
            mount = mount_from_transform(msg, parent=base, child=imu_frame)
        except Exception as exc:  # noqa: BLE001 - tf2's lookup errors have no common base here
            if not tf.get("said"):
                self.get_logger().info(f"mount_from_tf: no transform {base} -> {imu_frame} "
                                       f"yet ({type(exc).__name__}); using mount.*")
                tf["said"] = True
            return
        self.pipeline.set_tf_mount(mount)
        tf["found"] = True
        self.get_logger().info(
            f"mount from TF {base} -> {imu_frame}: position {mount.position} m, rpy "
            f"{tuple(round(a, 5) for a in mount.rpy)} rad")

    def _publish_diagnostics(self) -> None:
        level, message, values = self.pipeline.diagnostics()
        values["dds_lost_reported"] = self.dds_lost
        values["callbacks"] = self.batches
        values["batch_max"] = self.batch_max
        values["input_frame_id"] = _frame_text(self._frame_ref)
        values["total_wrong_frame_id"] = self.wrong_frame
        if self.wrong_frame > self._wrong_frame_said:
            level = max(level, 1)  # WARN in the period it happened
            message += (f"; {self.wrong_frame - self._wrong_frame_said} message(s) from frame "
                        f"{_frame_text(self._wrong_frame_last)!r}, not the input's "
                        f"{_frame_text(self._frame_ref)!r}")
            self._wrong_frame_said = self.wrong_frame
        if self._tf is not None:
            values["mount_from_tf"] = self._tf["found"]
        status = DiagnosticStatus(level=bytes([level]), name=f"{self.get_name()}: IMU input",
                                  message=message, hardware_id=self.sub.topic_name)
        status.values = [KeyValue(key=k, value=_fmt(v)) for k, v in values.items()]
        arr = DiagnosticArray(status=[status])
        arr.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(arr)


def _frame_bytes(data) -> bytes:
    """The CDR string header.frame_id of a serialised message, undecoded (cheap to compare)."""
    if len(data) < 16:
        return b""
    n = int.from_bytes(bytes(data[12:16]), "little" if data[1] else "big")
    return bytes(data[16:16 + max(n - 1, 0)])


def _frame_text(frame: bytes | None) -> str:
    return "" if frame is None else frame.decode("utf-8", "replace")


def _frame_id(data: bytes) -> str:
    """header.frame_id of a serialised message (CDR: 4 encapsulation bytes, the stamp)."""
    from rclpy.serialization import deserialize_message

    return deserialize_message(bytes(data), Imu).header.frame_id


def _ours(params) -> dict:
    """The parameters of our schema (rclpy's own -- use_sim_time, qos_overrides.* -- are
    checked by rclpy)."""
    return {p.name: p.value for p in params
            if p.name in cfgmod.SPEC_BY_NAME or not (
                p.name == "use_sim_time" or p.name.startswith("qos_overrides."))}


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def main(args=None) -> int:
    """Console-script entry point; ``args`` default to ``sys.argv`` (``--ros-args ...``)."""
    return run_node("estimator", EstimatorNode, args)


if __name__ == "__main__":
    sys.exit(main())
