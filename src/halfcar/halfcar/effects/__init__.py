"""Library of physical effects the base half-car model lacks.

Each effect is one small :class:`Effect` subclass with named, bounded
parameters and optional hooks (forces, extra states, road transform, speed
profile, measurement terms); :func:`halfcar.sim.effects_sim.simulate_effects`
integrates the model with any set of them and :func:`halfcar.sim.effects_sim.observe`
applies the measurement side. A user adds an effect by writing one class in
their own file and loading it with :func:`load_effects_from_file`.
"""

# the built-in effects register themselves (registry.register_effect) when the library loads
from halfcar.effects import library  # noqa: E402, F401, I001
from halfcar.effects.base import (
    Context,
    Effect,
    EffectError,
    EffectParameter,
    suspension_compression,
    suspension_forces,
    tyre_compression,
    tyre_forces,
)
from halfcar.effects.registry import (
    available_effects,
    effect_class,
    effect_from_spec,
    effects_from_specs,
    get_effect,
    load_effect_file,
    load_effects_from_file,
    register_effect,
    registry,
)

__all__ = [
    "Context", "Effect", "EffectError", "EffectParameter", "available_effects", "effect_class",
    "effect_from_spec", "effects_from_specs", "get_effect", "load_effect_file",
    "load_effects_from_file", "register_effect", "registry", "suspension_compression",
    "suspension_forces", "tyre_compression", "tyre_forces",
]
