"""Library of physical effects the base half-car model lacks.

Each effect is one small :class:`Effect` subclass with named, bounded
parameters and optional hooks (forces, extra states, road transform, speed
profile, measurement terms); :func:`halfcar.nonlinear.simulate_effects`
integrates the model with any set of them and :func:`halfcar.nonlinear.observe`
applies the measurement side. A user adds an effect by writing one class in
their own file and loading it with :func:`load_effects_from_file`.
"""

from .base import (
    Context,
    Effect,
    EffectError,
    EffectParameter,
    start_grid,
    suspension_compression,
    suspension_forces,
    tyre_compression,
    tyre_forces,
)
from .registry import (
    available_effects,
    effect_class,
    effect_from_spec,
    effects_from_specs,
    get_effect,
    is_user_effect,
    load_effect_file,
    load_effects_from_file,
    parse_spec_string,
    register_effect,
    registry,
    split_spec_list,
)

__all__ = [
    "Context", "Effect", "EffectError", "EffectParameter", "available_effects", "effect_class",
    "effect_from_spec", "effects_from_specs", "get_effect", "is_user_effect",
    "load_effect_file", "load_effects_from_file", "parse_spec_string", "register_effect",
    "registry", "split_spec_list", "start_grid", "suspension_compression",
    "suspension_forces", "tyre_compression", "tyre_forces",
]
