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
from halfcar.estimation.metrics import ErrorSummary, compare_to_truth
from halfcar.estimation.model_filter import (
    ModelEstimate,
    ModelEstimateSeries,
    ModelEstimator,
    ModelFilterConfig,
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
FILTERS = ("model", "kinematic")


def make_estimator(filter: str = "model", *, vehicle=None, config=None, mount=None,
                   position=None, convention: str = "rep103"):
    """The estimator named ``filter``: ``"model"`` (:class:`ModelEstimator`, needs the
    vehicle; Table 3 SUV by default) or ``"kinematic"`` (:class:`PitchEstimator`, no vehicle).

    ``config`` is the filter's own config class (:class:`ModelFilterConfig` or
    :class:`EstimatorConfig`); ``position`` (the IMU's lever arm from the CoG) is used by
    the model filter only.
    """
    if filter == "model":
        return ModelEstimator(vehicle, config, mount=mount, position=position,
                              convention=convention)
    if filter == "kinematic":
        return PitchEstimator(config, mount=mount, convention=convention)
    raise ValueError(f"filter must be one of {', '.join(FILTERS)}; got {filter!r}")


__all__ = [
    "CONVENTIONS", "FILTERS", "ErrorSummary", "Estimate", "EstimateSeries", "EstimatorConfig",
    "EstimatorStats", "Flags", "ModelEstimate", "ModelEstimateSeries", "ModelEstimator",
    "ModelFilterConfig", "MountCalibration", "PitchEstimator", "calibrate_mount",
    "make_estimator", "mount_from_transform",
    "check_gravity_sign", "compare_to_truth", "detect_gravity_sign", "level_rotation",
    "still_mask",
    "tilt_from_gravity", "to_rep103", "up_vector", "vertical_acceleration",
]
