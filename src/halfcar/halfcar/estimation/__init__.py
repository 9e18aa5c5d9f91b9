"""Online attitude and vertical-acceleration estimation from a body-fixed IMU (no ROS).

:class:`PitchEstimator` fuses gyro, accelerometer and (optionally) the phone's
orientation into REP-103 roll/pitch, pitch rate and the sensor point's vertical
acceleration, each with a variance. :func:`calibrate_mount` finds how the phone
lies in the car; :func:`check_gravity_sign` catches sign-convention mistakes.
"""

from .conventions import (
    CONVENTIONS,
    check_gravity_sign,
    detect_gravity_sign,
    still_mask,
    to_rep103,
)
from .metrics import ErrorSummary, compare_to_truth
from .mount import MountCalibration, calibrate_mount, level_rotation
from .pitch_filter import (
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

__all__ = [
    "CONVENTIONS", "ErrorSummary", "Estimate", "EstimateSeries", "EstimatorConfig",
    "EstimatorStats", "Flags", "MountCalibration", "PitchEstimator", "calibrate_mount",
    "check_gravity_sign", "compare_to_truth", "detect_gravity_sign", "level_rotation",
    "still_mask",
    "tilt_from_gravity", "to_rep103", "up_vector", "vertical_acceleration",
]
