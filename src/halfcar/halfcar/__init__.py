"""halfcar core: the paper's 4-DOF half-car model and everything built on it, without ROS.

Nothing in this package imports rclpy; the ROS nodes in ``halfcar_sim``,
``halfcar_estimator`` and ``halfcar_optimizer`` are thin adapters on top.

The top-level names are loaded on first use (PEP 562), so ``import halfcar`` and
``halfcar --help`` do not pay for scipy until a model is built.
"""

from importlib import import_module

_LAZY = {
    "ImuMount": ".imu", "ImuNoise": ".imu", "ImuSeries": ".imu", "synthesize_imu": ".imu",
    "GRAVITY": ".params", "ParameterError": ".params", "VehicleParams": ".params",
    "Response": ".response",
    "ISO8608Road": ".road", "ParabolicBump": ".road", "Sine": ".road", "Step": ".road",
    "CompositeRoad": ".road", "FlatHump": ".road", "Pothole": ".road", "Ramp": ".road",
    "RoundCushion": ".road",
    "DEFAULT_SPEED": ".solver", "simulate": ".solver", "simulate_inputs": ".solver",
}

__all__ = sorted(_LAZY)


def __getattr__(name):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'halfcar' has no attribute {name!r}")
    value = getattr(import_module(module, __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_LAZY))
