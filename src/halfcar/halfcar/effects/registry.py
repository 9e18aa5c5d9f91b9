"""Registry of effects by name, and loading a user's effect from a ``.py`` file."""

from __future__ import annotations

import hashlib
import importlib.util
import inspect
import re
import sys
from collections.abc import Iterable, Mapping
from pathlib import Path

from halfcar.effects.base import Effect, EffectError

_REGISTRY: dict[str, type[Effect]] = {}
_NAME = re.compile(r"^[a-z][a-z0-9_]*$")


def register_effect(cls: type[Effect] | None = None, *, replace: bool = False):
    """Register an :class:`Effect` subclass under ``cls.name`` (usable as a decorator).

    A second class under a name already taken is an error unless ``replace``
    (re-loading the same user file replaces its classes silently).
    """
    def _register(c):
        if not (isinstance(c, type) and issubclass(c, Effect)) or c is Effect:
            raise EffectError(f"only Effect subclasses can be registered; got {c!r}")
        name = getattr(c, "name", "")
        if not isinstance(name, str) or not _NAME.match(name):
            raise EffectError(f"effect class {c.__qualname__} needs a class attribute `name` in "
                              f"snake_case (e.g. name = 'my_effect'); got {name!r}")
        if not isinstance(c.parameters, Mapping):
            raise EffectError(f"effect {name!r}: `parameters` must be a mapping name -> "
                              "EffectParameter")
        old = _REGISTRY.get(name)
        same_origin = old is not None and (old.__module__, old.__qualname__) == (
            c.__module__, c.__qualname__)
        if old is not None and old is not c and not (replace or same_origin):
            raise EffectError(f"effect name {name!r} is already registered by "
                              f"{old.__module__}.{old.__qualname__}; pick another name")
        _REGISTRY[name] = c
        return c

    return _register if cls is None else _register(cls)


def available_effects() -> list[str]:
    """Names of every registered effect, sorted."""
    return sorted(_REGISTRY)


def registry() -> dict[str, type[Effect]]:
    """A copy of the registry: name -> effect class (built-ins and loaded user effects)."""
    return dict(_REGISTRY)


def effect_class(name: str) -> type[Effect]:
    try:
        return _REGISTRY[name]
    except KeyError:
        raise EffectError(f"unknown effect {name!r}; available: {', '.join(sorted(_REGISTRY))}"
                          " (a user effect must first be loaded with "
                          "load_effects_from_file)") from None


def get_effect(name: str, **values) -> Effect:
    """An instance of the effect ``name`` with parameter ``values`` (defaults otherwise)."""
    return effect_class(name)(**values)


def load_effects_from_file(path) -> list[type[Effect]]:
    """Import a user's ``.py`` file and register every Effect subclass defined in it.

    Returns the registered classes. Loading the same file again replaces
    its classes (so an edited effect is picked up).
    """
    path = Path(path)
    if path.suffix != ".py":
        raise EffectError(f"effect file must be a .py file; got {str(path)!r}")
    if not path.is_file():
        raise EffectError(f"effect file {str(path)!r} does not exist")
    digest = hashlib.sha1(str(path.resolve()).encode()).hexdigest()[:10]
    modname = f"halfcar_user_effects_{path.stem}_{digest}"
    spec = importlib.util.spec_from_file_location(modname, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[modname] = module
    try:
        spec.loader.exec_module(module)
    except Exception as exc:
        sys.modules.pop(modname, None)
        raise EffectError(f"effect file {str(path)!r} failed to import: "
                          f"{type(exc).__name__}: {exc}") from exc
    found = [obj for _, obj in inspect.getmembers(module, inspect.isclass)
             if issubclass(obj, Effect) and obj is not Effect and obj.__module__ == modname]
    if not found:
        raise EffectError(f"effect file {str(path)!r} defines no Effect subclass "
                          "(class MyEffect(halfcar.effects.Effect): name = '...')")
    return [register_effect(c) for c in found]


#: Alias used by :mod:`halfcar.effects.loader` (returns the list of registered classes).
load_effect_file = load_effects_from_file


def effect_from_spec(spec) -> Effect:
    """Build an effect from a scenario/CLI spec.

    Accepted forms: an :class:`Effect` instance; a name ``"coulomb_friction"``;
    ``"coulomb_friction:force_front=80,force_rear=40"``; a mapping
    ``{"name": "coulomb_friction", "force_front": 80}`` or, as the scenario file
    writes it, ``{"name": "coulomb_friction", "values": {"force_front": 80}}``; or a
    one-key mapping ``{"coulomb_friction": {"force_front": 80}}``.
    """
    if isinstance(spec, Effect):
        return spec
    if isinstance(spec, str):
        name, _, rest = spec.partition(":")
        values = {}
        for item in filter(None, (s.strip() for s in rest.split(","))):
            key, eq, val = item.partition("=")
            if not eq:
                raise EffectError(f"effect spec {spec!r}: expected key=value, got {item!r}")
            try:
                values[key.strip()] = float(val)
            except ValueError:
                raise EffectError(f"effect spec {spec!r}: value of {key.strip()} must be a "
                                  f"number; got {val!r}") from None
        return get_effect(name.strip(), **values)
    if isinstance(spec, Mapping):
        spec = dict(spec)
        if "name" in spec:
            name = spec.pop("name")
            values = spec.pop("values", None) or {}
            if not isinstance(values, Mapping):
                raise EffectError(f"effect {name!r}: 'values' must be a mapping parameter -> "
                                  f"value; got {values!r}")
            return get_effect(name, **{**spec, **values})
        if len(spec) == 1:
            (name, values), = spec.items()
            return get_effect(name, **dict(values or {}))
    raise EffectError(f"cannot read an effect from {spec!r}; use a name, 'name:k=v,...' or "
                      "{'name': ..., <parameter>: <value>}")


def effects_from_specs(specs: Iterable) -> list[Effect]:
    """:func:`effect_from_spec` for each entry; duplicate names are an error."""
    out = [effect_from_spec(s) for s in specs or ()]
    names = [e.name for e in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise EffectError(f"effect(s) {dup} given more than once")
    return out
