"""Online attitude and vertical-acceleration estimation from a body-fixed IMU (no ROS).

Two filters, chosen by :func:`make_estimator` (``filter="model"`` or ``"kinematic"``):
:class:`ModelEstimator` is a Kalman filter over the half car's own state (the vehicle
is known), :class:`PitchEstimator` a kinematic EKF for when no vehicle is known.
:class:`PitchEstimator` fuses gyro, accelerometer and (optionally) the phone's
orientation into REP-103 roll/pitch, pitch rate and the sensor point's vertical
acceleration, each with a variance. :func:`calibrate_mount` finds how the phone
lies in the car; :func:`check_gravity_sign` catches sign-convention mistakes.
"""

from halfcar.estimation.conventions import (
    CONVENTIONS,
    check_gravity_sign,
    detect_gravity_sign,
    still_mask,
    to_rep103,
)
from halfcar.estimation.guard import CheckConfig, CheckedEstimator, CheckedSeries
from halfcar.estimation.metrics import ErrorSummary, compare_to_truth
from halfcar.estimation.model_filter import (
    ModelEstimate,
    ModelEstimateSeries,
    ModelEstimator,
    ModelFilterConfig,
    lowpass_delay,
)
from halfcar.estimation.mount import (
    MountCalibration,
    calibrate_mount,
    level_rotation,
    mount_from_transform,
)
from halfcar.estimation.pitch_filter import (
    Estimate,
    EstimateSeries,
    EstimatorConfig,
    EstimatorStats,
    Flags,
    PitchEstimator,
    tilt_from_gravity,
    up_vector,
    vertical_acceleration,
)

#: The filters :func:`make_estimator` builds.
FILTERS = ("model", "kinematic", "checked")


def make_estimator(filter: str = "model", *, vehicle=None, config=None, mount=None,
                   position=None, convention: str = "rep103", kinematic_config=None):
    """The estimator named ``filter``: ``"model"`` (:class:`ModelEstimator`, needs the
    vehicle; Table 3 SUV by default), ``"kinematic"`` (:class:`PitchEstimator`, no vehicle)
    or ``"checked"`` (:class:`CheckedEstimator`: the model filter, and the kinematic one's
    output wherever the model does not explain the data, flagged).

    ``config`` is the filter's own config class (:class:`ModelFilterConfig` or
    :class:`EstimatorConfig`; the checked filter takes the model's, its fallback the
    kinematic defaults of the same noise class, or ``kinematic_config``); ``position`` (the
    IMU's lever arm from the CoG) is used by the model filter only.
    """
    if filter == "checked":
        if kinematic_config is None and config is not None and config.gyro_std < 0.003:
            kinematic_config = EstimatorConfig.for_imu()
        return CheckedEstimator(vehicle, config, kinematic_config, mount=mount,
                                position=position, convention=convention)
    if filter == "model":
        return ModelEstimator(vehicle, config, mount=mount, position=position,
                              convention=convention)
    if filter == "kinematic":
        return PitchEstimator(config, mount=mount, convention=convention)
    raise ValueError(f"filter must be one of {', '.join(FILTERS)}; got {filter!r}")


__all__ = [
    "CONVENTIONS", "FILTERS", "CheckConfig", "CheckedEstimator", "CheckedSeries",
    "ErrorSummary", "Estimate", "EstimateSeries", "EstimatorConfig",
    "EstimatorStats", "Flags", "ModelEstimate", "ModelEstimateSeries", "ModelEstimator",
    "ModelFilterConfig", "MountCalibration", "PitchEstimator", "calibrate_mount",
    "make_estimator", "mount_from_transform",
    "check_gravity_sign", "compare_to_truth", "detect_gravity_sign", "level_rotation",
    "lowpass_delay", "still_mask",
    "tilt_from_gravity", "to_rep103", "up_vector", "vertical_acceleration",
]
