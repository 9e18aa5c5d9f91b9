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


def load_namespace(scenario, effect_files=()) -> list[str]:
    """Register the scenario's ``effect_files`` and the command line's ``effect_files``.

    One namespace of effect names: call it before reading ``--candidates`` / ``--add``, so a
    name defined in a scenario's file is known there as in the scenario. Returns the names
    the user files define (scenario's first), each once.

    Raises
    ------
    ValueError
        Naming the scenario (or the command-line file) and what is wrong with the file.
    """
    names: list[str] = []
    for f in scenario.effect_files:
        try:
            names += [c.name for c in lib.load_effects_from_file(f)]
        except lib.EffectError as exc:
            raise ValueError(f"{scenario.source}: effect_files: {exc}") from None
    for f in effect_files:
        try:
            names += [c.name for c in lib.load_effects_from_file(f)]
        except lib.EffectError as exc:
            raise ValueError(f"--effect-file: {exc}") from None
    return list(dict.fromkeys(names))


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
            try:  # an opt-in family (halfcar.effects.generic) is registered when named
                known[e.name] = lib.effect_class(e.name)
            except lib.EffectError:
                pass
        if e.name not in known:
            raise ValueError(f"{scenario.source}: effects[{i}].name: unknown effect {e.name!r}; "
                             f"known: {sorted(known)}")
        try:
            out.append(known[e.name](**e.values))
        except lib.EffectError as exc:
            raise ValueError(f"{scenario.source}: effects[{i}]: {exc}") from None
    return out
