"""halfcar core: the paper's 4-DOF half-car model and everything built on it, without ROS.

Nothing in this package imports rclpy; the ROS nodes in ``halfcar_sim``,
``halfcar_estimator`` and ``halfcar_optimizer`` are thin adapters on top.
"""

from .imu import ImuMount, ImuNoise, ImuSeries, synthesize_imu
from .params import GRAVITY, ParameterError, VehicleParams
from .response import Response
from .road import (
    CompositeRoad,
    FlatHump,
    ISO8608Road,
    ParabolicBump,
    Pothole,
    Ramp,
    RoundCushion,
    Sine,
    Step,
)
from .solver import DEFAULT_SPEED, simulate, simulate_inputs

__all__ = [
    "DEFAULT_SPEED", "GRAVITY", "CompositeRoad", "FlatHump", "ISO8608Road", "ImuMount",
    "ImuNoise", "ImuSeries", "ParabolicBump", "ParameterError", "Pothole", "Ramp", "Response",
    "RoundCushion", "Sine", "Step", "VehicleParams", "simulate", "simulate_inputs",
    "synthesize_imu",
]
