"""halfcar core: the paper's 4-DOF half-car model and everything built on it, without ROS.

Nothing in this package imports rclpy; the ROS nodes in ``halfcar_sim``,
``halfcar_estimator`` and ``halfcar_optimizer`` are thin adapters on top.

The top-level names are loaded on first use (PEP 562), so ``import halfcar`` and
``halfcar --help`` do not pay for scipy until a model is built.
"""

from importlib import import_module

_LAZY = {
    "GRAVITY": "halfcar.vehicle.params", "ParameterError": "halfcar.vehicle.params",
    "VehicleParams": "halfcar.vehicle.params",
    "ImuMount": "halfcar.sim.imu", "ImuNoise": "halfcar.sim.imu", "ImuSeries": "halfcar.sim.imu",
    "synthesize_imu": "halfcar.sim.imu",
    "Response": "halfcar.sim.response",
    "DEFAULT_SPEED": "halfcar.sim.solver", "simulate": "halfcar.sim.solver",
    "simulate_inputs": "halfcar.sim.solver",
    "CompositeRoad": "halfcar.roads.profiles", "FlatHump": "halfcar.roads.profiles",
    "ISO8608Road": "halfcar.roads.profiles", "ParabolicBump": "halfcar.roads.profiles",
    "Pothole": "halfcar.roads.profiles", "Ramp": "halfcar.roads.profiles",
    "RoundCushion": "halfcar.roads.profiles", "Sine": "halfcar.roads.profiles",
    "Step": "halfcar.roads.profiles",
}

__all__ = sorted(_LAZY)


def __getattr__(name):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'halfcar' has no attribute {name!r}")
    value = getattr(import_module(module), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_LAZY))
