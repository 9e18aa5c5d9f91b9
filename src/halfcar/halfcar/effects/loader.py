"""Turn a scenario's ``effects:`` and ``effect_files:`` into effect instances.

The effect library (:mod:`halfcar.effects`) owns the :class:`Effect` base
class, its registry and the loading of user files; this module only resolves a
scenario's entries and puts the scenario's file and entry into every message.
"""

from __future__ import annotations

from halfcar import effects as lib


def available_effects(effect_files=()) -> dict:
    """Name -> class over the library and the given user files (user files win)."""
    for f in effect_files:
        lib.load_effects_from_file(f)
    return {name: lib.effect_class(name) for name in lib.available_effects()}


def build_effects(scenario) -> list:
    """Effect instances for a scenario's ``effects:`` list.

    ``effect_files`` are always loaded (registered), also without ``effects:``: their effects
    are then diagnosis candidates, not part of the model (``Scenario.notes`` says so).
    """
    try:
        known = available_effects(scenario.effect_files)
    except lib.EffectError as exc:
        raise ValueError(f"{scenario.source}: effect_files: {exc}") from None
    if not scenario.effects:
        return []
    out = []
    for i, e in enumerate(scenario.effects):
        if e.name not in known:
            raise ValueError(f"{scenario.source}: effects[{i}].name: unknown effect {e.name!r}; "
                             f"known: {sorted(known)}")
        try:
            out.append(known[e.name](**e.values))
        except lib.EffectError as exc:
            raise ValueError(f"{scenario.source}: effects[{i}]: {exc}") from None
    return out
