"""Turn a scenario's ``effects:`` and ``effect_files:`` into effect instances.

The effect library (:mod:`halfcar.effects`) owns the :class:`Effect` base
class, its registry and the loading of user files; this module only resolves a
scenario's entries and puts the scenario's file and entry into every message.

**Trust boundary.** A scenario's ``effect_files`` are Python files: loading them *runs their
code* with the user's rights. A scenario is data someone may send you, so its code files load
only when the user opted in: ``--allow-effect-files`` on the command line, the environment
variable ``HALFCAR_ALLOW_EFFECT_FILES=1``, or ``allow_effect_files=True`` in Python. Otherwise
:func:`build_effects` refuses with one line naming the scenario and its files, before any of
them runs. (A ``--effect-file`` given on the command line is the user's own choice and loads.)
"""

from __future__ import annotations

import os

from halfcar import effects as lib

#: Environment variable that opts in to running a scenario's ``effect_files`` ("1"/"yes").
ALLOW_ENV = "HALFCAR_ALLOW_EFFECT_FILES"
_allowed = False


def allow_effect_files(allow: bool = True) -> None:
    """Opt this process in (or out) to loading scenarios' ``effect_files`` (the CLI flag)."""
    global _allowed
    _allowed = bool(allow)


def effect_files_allowed() -> bool:
    """Whether a scenario's ``effect_files`` may be run (flag or :data:`ALLOW_ENV`)."""
    return _allowed or os.environ.get(ALLOW_ENV, "").strip().lower() in ("1", "yes", "true")


def check_effect_files(scenario, allow: bool | None = None) -> None:
    """Refuse a scenario that names code files unless the user opted in (see module doc)."""
    files = tuple(getattr(scenario, "effect_files", ()) or ())
    if not files or (effect_files_allowed() if allow is None else allow):
        return
    raise ValueError(f"{scenario.source}: effect_files names Python code "
                     f"({', '.join(str(f) for f in files)}) that would run with your rights; "
                     "not loading it: if you trust it, pass --allow-effect-files (or set "
                     f"{ALLOW_ENV}=1)")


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
    check_effect_files(scenario)  # code files run only when the user opted in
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


def build_effects(scenario, *, allow_effect_files: bool | None = None) -> list:
    """Effect instances for a scenario's ``effects:`` list.

    ``effect_files`` are loaded (registered) when allowed (``allow_effect_files``, default: the
    process's opt-in, :func:`effect_files_allowed`), also without ``effects:``: their effects
    are then diagnosis candidates, not part of the model (``Scenario.notes`` says so). Not
    allowed: ValueError naming the scenario and the files, before any of them runs.
    """
    check_effect_files(scenario, allow_effect_files)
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
