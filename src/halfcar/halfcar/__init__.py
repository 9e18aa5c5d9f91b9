"""halfcar core: the paper's 4-DOF half-car model and everything built on it, without ROS.

Nothing in this package imports rclpy; the ROS nodes in ``halfcar_sim``,
``halfcar_estimator`` and ``halfcar_optimizer`` are thin adapters on top. The
sub-packages are the layers (docs/architecture.md): ``common``, ``vehicle`` and
``roads``, ``effects``, ``sim``, ``io`` and ``estimation``, ``calibration`` and ``doe``,
``analysis``, ``loop``, ``reports``, ``cli``.

The public API, importable from ``halfcar`` itself:

=================  ==========================================  =======================
name               what                                        lives in
=================  ==========================================  =======================
VehicleParams      the vehicle's parameters (paper Table 3)    halfcar.vehicle.params
ParameterError     a non-physical or unknown parameter         halfcar.vehicle.params
GRAVITY            standard gravity (m/s^2)                    halfcar.vehicle.params
ParabolicBump      the paper's bump; FlatHump, RoundCushion,   halfcar.roads.profiles
                   Pothole, Ramp, Step, Sine, ISO8608Road and
                   CompositeRoad the other roads
simulate           the exact linear solver over a road         halfcar.sim.solver
simulate_inputs    ... over given wheel inputs                 halfcar.sim.solver
DEFAULT_SPEED      the speed of the paper's peak (m/s)         halfcar.sim.solver
Response           what a simulation returns                   halfcar.sim.response
synthesize_imu     what an IMU on the body reports             halfcar.sim.imu
ImuSeries          IMU samples (and ImuMount, ImuNoise)        halfcar.sim.imu
=================  ==========================================  =======================

Effects for the model-vs-measurement loop (and a user's own) come from
:mod:`halfcar.effects`; everything else from the module that defines it.

The names are loaded on first use (PEP 562), so ``import halfcar`` and
``halfcar --help`` do not pay for numpy or scipy until a model is built.
"""

from importlib import import_module

#: name -> the module that defines it (the table above).
_LAZY = {
    "GRAVITY": "halfcar.vehicle.params", "ParameterError": "halfcar.vehicle.params",
    "VehicleParams": "halfcar.vehicle.params",
    "CompositeRoad": "halfcar.roads.profiles", "FlatHump": "halfcar.roads.profiles",
    "ISO8608Road": "halfcar.roads.profiles", "ParabolicBump": "halfcar.roads.profiles",
    "Pothole": "halfcar.roads.profiles", "Ramp": "halfcar.roads.profiles",
    "RoundCushion": "halfcar.roads.profiles", "Sine": "halfcar.roads.profiles",
    "Step": "halfcar.roads.profiles",
    "DEFAULT_SPEED": "halfcar.sim.solver", "simulate": "halfcar.sim.solver",
    "simulate_inputs": "halfcar.sim.solver",
    "Response": "halfcar.sim.response",
    "ImuMount": "halfcar.sim.imu", "ImuNoise": "halfcar.sim.imu", "ImuSeries": "halfcar.sim.imu",
    "synthesize_imu": "halfcar.sim.imu",
}

__all__ = sorted(_LAZY)


def __getattr__(name):
    """Load a public name from its module on first use (PEP 562)."""
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'halfcar' has no attribute {name!r}")
    value = getattr(import_module(module), name)
    globals()[name] = value
    return value


def __dir__():
    """The public names with the module's own."""
    return sorted(set(globals()) | set(_LAZY))
