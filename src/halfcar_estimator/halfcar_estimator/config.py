"""Parameter schema of the estimator node and its validation, without ROS.

Every ROS parameter of ``halfcar_estimator/estimator`` is one :class:`Spec` in
:data:`SPECS`. The node declares them from this table and passes every proposed
change to :func:`check_update` (a reason string rejects it); the tests call the
same functions without rclpy. :func:`build` turns a full set of values into the
core's :class:`halfcar.estimation.EstimatorConfig` and the mount rotation.

Units are SI (s, rad, m/s^2, rad/s); mount angles are REP-103 roll, pitch, yaw of
the IMU in the vehicle frame (radians, extrinsic x-y-z, as ``ImuMount.rpy``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from scipy.spatial.transform import Rotation

from halfcar.common.node_parameters import (
    RELIABILITIES,
    ConfigError,
    Schema,
    Spec,
    finite,
    int_positive,
    nonnegative,
    positive,
    topic_name,
)
from halfcar.estimation import CONVENTIONS, FILTERS, EstimatorConfig, ModelFilterConfig
from halfcar.vehicle.params import PARAM_DESCRIPTIONS, PARAM_NAMES, PARAM_UNITS, VehicleParams

_pos, _nonneg, _finite, _int_pos, _topic = positive, nonnegative, finite, int_positive, topic_name


def _angle(v):
    return None if math.isfinite(v) and abs(v) <= 2 * math.pi else "must be finite, |v| <= 2 pi"


def _frame(v):
    return None if v.strip() else "must be a non-empty frame id"


_CFG = EstimatorConfig()
_MODEL = ModelFilterConfig()
_VEHICLE = VehicleParams()
SPEED_TYPES = ("twist", "odometry")

#: Parameters whose change is applied to the running filter without losing its state.
FILTER_PARAMS = ("gyro_std", "accel_std", "jerk_psd", "bias_psd", "magnitude_gain", "gate",
                 "reject_gate", "orientation_std", "max_dt", "lever_arm.x", "lever_arm.y",
                 "lever_arm.z", "road_slope_std", "road_feature_slope_std", "speed")

SPECS: list[Spec] = [
    Spec("filter", "model", str, "", "model: Kalman filter over the half car (vehicle.*); "
         "kinematic: rigid-body EKF, no vehicle needed", read_only=True, choices=FILTERS),
    Spec("input_topic", "imu", str, "", "sensor_msgs/Imu input topic (or remap imu:=...)",
         _topic, read_only=True),
    Spec("qos.reliability", "best_effort", str, "", "input QoS reliability (sensor data: "
         "best_effort, as IMU drivers publish; outputs are reliable); "
         "qos_overrides./<topic>.subscription.* override it", read_only=True,
         choices=RELIABILITIES),
    Spec("qos.depth", 5, int, "", "input QoS history depth (keep last); a message that "
         "finds the queue full is dropped and counted, never delayed", _int_pos,
         read_only=True),
    Spec("speed", _MODEL.speed, float, "m/s", "vehicle speed for the model filter's road "
         "model until speed_topic delivers one", _nonneg),
    Spec("speed_topic", "", str, "", "optional speed input (empty: none)", read_only=True),
    Spec("speed_type", "twist", str, "", "speed_topic's type: twist "
         "(geometry_msgs/TwistStamped) or odometry (nav_msgs/Odometry); speed = |linear.x|",
         read_only=True, choices=SPEED_TYPES),
    Spec("expected_rate", 0.0, float, "Hz", "input rate the publisher promises; 0 learns it "
         "from the first 50 samples", _nonneg),
    Spec("lost_warn", 0.01, float, "", "WARN when this fraction of the expected input is "
         "lost in a diagnostics period", _nonneg),
    Spec("lost_error", 0.10, float, "", "ERROR when this fraction is lost", _nonneg),
    Spec("road_slope_std", _MODEL.road_slope_std, float, "", "model filter: road slope "
         "std on smooth stretches", _pos),
    Spec("road_feature_slope_std", _MODEL.road_feature_slope_std, float, "", "model filter: "
         "road slope std over a feature (bump), used when the innovation calls for it", _pos),
    Spec("output_frame", "base_link", str, "", "frame_id of every output (the vehicle frame)",
         _frame),
    Spec("convention", "rep103", str, "", "sign convention of the input accelerometer",
         choices=CONVENTIONS),
    Spec("use_orientation", True, bool, "", "fuse the input's orientation when it has one"),
    Spec("mount.roll", 0.0, float, "rad", "IMU roll in the vehicle frame", _angle),
    Spec("mount.pitch", 0.0, float, "rad", "IMU pitch in the vehicle frame", _angle),
    Spec("mount.yaw", 0.0, float, "rad", "IMU yaw in the vehicle frame", _angle),
    Spec("mount_from_tf", False, bool, "", "look the mount up from TF: the transform "
         "output_frame (base_link) -> the input's header.frame_id gives the rotation and, for "
         "the model filter, the lever arm (base_link at the CoG); mount.* until it is found, "
         "and throughout when tf2_ros is not installed (said once in the log)",
         read_only=True),
    Spec("mount.calibrate", 0.0, float, "s", "when > 0: estimate the mount's roll and pitch "
         "from the first this many seconds (vehicle at rest or driving level), then estimate; "
         "mount.yaw still gives the forward axis", _nonneg, read_only=True),
    Spec("gyro_std", _CFG.gyro_std, float, "rad/s", "gyro white noise per sample", _pos),
    Spec("accel_std", _CFG.accel_std, float, "m/s^2", "accelerometer noise per sample", _pos),
    Spec("jerk_psd", _CFG.jerk_psd, float, "rad^2/s^5", "angular jerk PSD of the rate model",
         _pos),
    Spec("bias_psd", _CFG.bias_psd, float, "rad^2/s^3", "gyro bias random-walk PSD", _nonneg),
    Spec("magnitude_gain", _CFG.magnitude_gain, float, "", "accelerometer de-weighting per "
         "m/s^2 of | |a| - g |", _nonneg),
    Spec("gate", _CFG.gate, float, "", "innovation gate (sigma) for de-weighting the tilt", _pos),
    Spec("reject_gate", _CFG.reject_gate, float, "", "innovation (sigma) beyond which the "
         "tilt measurement is dropped", _pos),
    Spec("orientation_std", _CFG.orientation_std, float, "rad", "noise of the input's "
         "orientation tilt", _pos),
    Spec("max_dt", _CFG.max_dt, float, "s", "longer steps are gaps (rates re-acquired)", _pos),
    Spec("lever_arm.x", 0.0, float, "m", "IMU position ahead of the tilt reference point "
         "(the CoG for the model filter)", _finite),
    Spec("lever_arm.y", 0.0, float, "m", "IMU position left of the reference point", _finite),
    Spec("lever_arm.z", 0.0, float, "m", "IMU position above the reference point", _finite),
    Spec("diagnostics_period", 1.0, float, "s", "period of /diagnostics", _pos, read_only=True),
] + [Spec(f"vehicle.{n}", float(getattr(_VEHICLE, n)), float, PARAM_UNITS[n],
          f"model filter: {PARAM_DESCRIPTIONS[n]} (Table 3 SUV default)", _pos, read_only=True)
     for n in PARAM_NAMES]

SCHEMA = Schema("estimator", SPECS)
SPEC_BY_NAME: dict[str, Spec] = SCHEMA.by_name
defaults = SCHEMA.defaults
coerce = SCHEMA.coerce


@dataclass(frozen=True)
class NodeConfig:
    """A validated set of values and the core objects built from them."""

    values: Mapping[str, object]
    estimator: EstimatorConfig
    mount: Rotation
    model: ModelFilterConfig
    vehicle: VehicleParams

    @property
    def filter_config(self):
        """The config of the chosen filter (:data:`halfcar.estimation.FILTERS`)."""
        return self.model if self.values["filter"] == "model" else self.estimator

    @property
    def position(self) -> tuple[float, float, float]:
        return tuple(self.values[f"lever_arm.{a}"] for a in "xyz")

    def __getitem__(self, name):
        return self.values[name]


def build(values: Mapping[str, object]) -> NodeConfig:
    """Validate a full or partial set of values (missing ones take defaults)."""
    merged = defaults()
    unknown = set(values) - set(merged)
    if unknown:
        raise ConfigError(f"unknown estimator parameter(s) {sorted(unknown)}")
    for name, value in values.items():
        merged[name] = coerce(name, value)
    try:
        est = EstimatorConfig(
            gyro_std=merged["gyro_std"], accel_std=merged["accel_std"],
            jerk_psd=merged["jerk_psd"], bias_psd=merged["bias_psd"],
            magnitude_gain=merged["magnitude_gain"], gate=merged["gate"],
            reject_gate=merged["reject_gate"], orientation_std=merged["orientation_std"],
            max_dt=merged["max_dt"],
            lever_arm=tuple(merged[f"lever_arm.{a}"] for a in "xyz"))
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    try:
        model = ModelFilterConfig(
            gyro_std=merged["gyro_std"], accel_std=merged["accel_std"],
            road_slope_std=merged["road_slope_std"],
            road_feature_slope_std=merged["road_feature_slope_std"], speed=merged["speed"],
            max_dt=merged["max_dt"])
        vehicle = VehicleParams(**{n: merged[f"vehicle.{n}"] for n in PARAM_NAMES})
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    if merged["lost_error"] < merged["lost_warn"]:
        raise ConfigError(f"lost_error must be >= lost_warn ({merged['lost_warn']}); "
                          f"got {merged['lost_error']!r}")
    if est.reject_gate < est.gate:
        raise ConfigError(f"reject_gate must be >= gate ({est.gate}); got {est.reject_gate!r}")
    mount = Rotation.from_euler("xyz", [merged["mount.roll"], merged["mount.pitch"],
                                        merged["mount.yaw"]])
    return NodeConfig(merged, est, mount, model, vehicle)


def check_update(current: Mapping[str, object], changes: Mapping[str, object]) -> str | None:
    """Reason to reject ``changes`` on top of ``current``, or None to accept."""
    try:
        build({**current, **changes})
    except ConfigError as exc:
        return str(exc)
    return None
